//! A network whose finite weights overflow in the forward pass gives NaN maps (the
//! SIMD math propagates them on every path), and the pipeline refuses a NaN map by
//! name instead of taking its argmax as a confident contact.

mod support;
use imagemanip_kernels::Isa;
use imagemanip_runtime::geometry::{pose_from_matrix, Intrinsics};
use imagemanip_runtime::input::Frame;
use imagemanip_runtime::pipeline::Pipeline;
use imagemanip_runtime::plan::TwoViewPlan;
use imagemanip_runtime::prior::PriorError;
use nalgebra::Matrix4;

#[test]
fn an_overflowing_affordance_head_is_a_named_error_not_a_contact() {
    let mut w = support::fixture_weights();
    // Finite, so every file check passes; the hidden layer and then the logit overflow
    // to +-inf (or NaN).
    for (name, big) in [("affordance_head.0.weight", 1.0e30f32), ("affordance_head.2.weight", 3.0e38)] {
        for v in &mut w.tensors.get_mut(name).unwrap().data {
            *v = big;
        }
    }
    let [h, wd] = w.config.input_hw;
    let img: Vec<u8> = (0..h * wd * 3).map(|i| (i * 37 % 251) as u8).collect();
    let frame = Frame::new(&img, wd, h, 3 * wd).unwrap();
    let k = Intrinsics { fx: 70.0, fy: 70.0, cx: wd as f64 / 2.0, cy: h as f64 / 2.0 };
    let pose = Matrix4::new(0.0, 0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0);
    for isa in Isa::available() {
        let mut pipe = Pipeline::new(TwoViewPlan::new(&w, isa, 1).unwrap(), 5.0);
        match pipe.global_prior(&frame, &k, &pose_from_matrix(&pose).unwrap()) {
            Err(PriorError::NonFinite { map, count, .. }) => {
                assert_eq!(map, "affordance map A1", "{}", isa.name());
                assert!(count > 0);
            }
            other => panic!("{}: {other:?}", isa.name()),
        }
    }
}
