//! MuJoCo's bias forces (gravity + Coriolis + centrifugal, qfrc_bias) on the generated
//! Panda against the HAL model's RNEA, on random states: the two are built from one
//! parameter source, so they must agree to rounding.

use imagemanip_hal::camera::HandEye;
use imagemanip_hal::model::params::{Q_MAX, Q_MIN};
use imagemanip_hal::model::{Load, Panda, Vector7};
use imagemanip_sim::{Category, Primitive, SceneSpec, World};
use proptest::prelude::*;

fn world() -> World {
    World::new(SceneSpec::generate(Category::Door, Primitive::Pull, 0, 64), HandEye::wrist_default()).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]
    #[test]
    fn bias_forces_match_rnea(
        u in proptest::array::uniform7(0.0f64..1.0),
        dq in proptest::array::uniform7(-2.0f64..2.0),
        width in 0.0f64..0.08,
    ) {
        thread_local!(static W: std::cell::RefCell<World> = std::cell::RefCell::new(world()));
        let q: [f64; 7] = std::array::from_fn(|i| Q_MIN[i] + u[i] * (Q_MAX[i] - Q_MIN[i]));
        let bias = W.with(|w| w.borrow_mut().bias_forces(&q, &dq, width));
        let hal = Panda::with_load(Load::franka_hand_opened(width));
        let expect = hal.rnea(&Vector7::from(q), &Vector7::from(dq), &Vector7::zeros(), true);
        let diff = (Vector7::from(bias) - expect).norm();
        let rel = diff / expect.norm().max(1e-9);
        prop_assert!(rel <= 1e-6, "q {q:?} dq {dq:?} width {width}: MuJoCo {bias:?} vs RNEA {expect:?}: rel {rel:e}");
    }
}
