//! The decision computes D2 at its contact pixel only (p = argmax of A2 over pixels of
//! valid D2): the action is the one the whole D2 map gives, where A2's best pixel has a
//! valid D2 and where it has not (then D2 is computed over the map), and a non-finite D2
//! there is a trip by name, as D1's is.

mod support;
use imagemanip_kernels::Isa;
use imagemanip_runtime::geometry::{argmax_valid, pose_from_matrix, Intrinsics, Pose};
use imagemanip_runtime::input::Frame;
use imagemanip_runtime::pipeline::{ChosenAction, Pipeline};
use imagemanip_runtime::plan::TwoViewPlan;
use imagemanip_runtime::prior::PriorError;
use imagemanip_weights::CheckedWeights;
use nalgebra::Matrix4;

struct Scene {
    views: [Vec<u8>; 2],
    hw: [usize; 2],
    k: Intrinsics,
    poses: [Pose; 2],
    z: Vec<f32>,
}

fn scene(w: &CheckedWeights) -> Scene {
    let [h, wd] = w.config.input_hw;
    let a: Vec<u8> = (0..h * wd * 3).map(|i| (i * 37 % 251) as u8).collect();
    let b = (0..a.len()).map(|i| a[(i + 6) % a.len()]).collect();
    let k = Intrinsics { fx: 0.9 * wd as f64, fy: 0.9 * wd as f64, cx: wd as f64 / 2.0, cy: h as f64 / 2.0 };
    let pose1 = Matrix4::new(0.0, 0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0);
    let mut pose2 = pose1;
    pose2[(1, 3)] = 0.03;
    let n = w.config.num_proposals * w.config.z_dim;
    let z = (0..n).map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0).collect();
    let poses = [pose_from_matrix(&pose1).unwrap(), pose_from_matrix(&pose2).unwrap()];
    Scene { views: [a, b], hw: [h, wd], k, poses, z }
}

impl Scene {
    fn frame(&self, i: usize) -> Frame<'_> {
        let [h, w] = self.hw;
        Frame::new(&self.views[i], w, h, 3 * w).unwrap()
    }

    /// View 1 (with D1 given where `depth1` is) and view 2.
    fn refine(&self, pipe: &mut Pipeline, depth1: Option<&[f32]>) {
        pipe.global_prior_with_depth(&self.frame(0), &self.k, &self.poses[0], depth1).unwrap();
        pipe.refine(&self.frame(1), &self.k, &self.poses[1]).unwrap();
    }
}

fn same(a: &ChosenAction, b: &ChosenAction) -> bool {
    a.pixel == b.pixel && a.point == b.point && a.rotation == b.rotation && a.proposal == b.proposal
}

#[test]
fn the_action_from_d2_at_one_pixel_is_the_action_from_the_map() {
    let w = support::fixture_weights();
    let s = scene(&w);
    let width = s.hw[1];
    for isa in Isa::available() {
        let name = isa.name();
        let mut pipe = Pipeline::new(TwoViewPlan::new(&w, isa, 2).unwrap(), 100.0);
        s.refine(&mut pipe, None);
        assert!(pipe.depth2().is_err(), "{name}: D2's map before it was computed");
        let at_pixel = pipe.act_with(&s.z).unwrap();
        pipe.map_depth2().unwrap();
        let from_map = pipe.act_with(&s.z).unwrap();
        assert!(same(&at_pixel, &from_map), "{name}: {at_pixel:?} against {from_map:?}");
        let (d2, a2) = (pipe.depth2().unwrap().to_vec(), pipe.affordance().to_vec());
        let p = at_pixel.pixel;
        assert_eq!(argmax_valid(&a2, &d2, width, 100.0), Some(p), "{name}");

        // A max_depth at D2 of A2's best pixel makes that pixel invalid: the decision
        // then takes the best pixel of valid D2 over the map.
        let max_depth = d2[p.0 * width + p.1];
        let want = argmax_valid(&a2, &d2, width, max_depth);
        assert!(want.is_some_and(|q| q != p), "{name}: the scene has no other valid pixel");
        pipe.prior.max_depth = max_depth;
        s.refine(&mut pipe, None);
        let fallen_back = pipe.act_with(&s.z).unwrap();
        assert_eq!(Some(fallen_back.pixel), want, "{name}");
        assert_eq!(pipe.depth2().unwrap(), &d2[..], "{name}: the fall-back computed the map");
        pipe.prior.max_depth = 100.0;
    }
}

#[test]
fn a_non_finite_d2_at_the_contact_pixel_is_a_named_error_not_a_contact() {
    let mut w = support::fixture_weights();
    // Finite weights whose depth head overflows to +-inf or NaN; D1 is given, so only
    // D2 comes from that head.
    for (name, big) in [("depth_head.0.weight", 1.0e30f32), ("depth_head.2.weight", 3.0e38)] {
        for v in &mut w.tensors.get_mut(name).unwrap().data {
            *v = big;
        }
    }
    let s = scene(&w);
    let [h, wd] = s.hw;
    let depth1: Vec<f32> = (0..h * wd).map(|i| 0.6 + 0.2 * (i / wd) as f32 / h as f32).collect();
    for isa in Isa::available() {
        let mut pipe = Pipeline::new(TwoViewPlan::new(&w, isa, 1).unwrap(), 5.0);
        s.refine(&mut pipe, Some(&depth1));
        match pipe.act_with(&s.z) {
            Err(PriorError::NonFinite { map, .. }) => assert_eq!(map, "depth map D2", "{}", isa.name()),
            other => panic!("{}: {other:?}", isa.name()),
        }
    }
}
