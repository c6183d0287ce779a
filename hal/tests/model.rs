//! The Panda model against independent references: finite differences of its own
//! forward kinematics, an independent DH implementation with plain arrays, inverse
//! dynamics against M ddq + c + g, the mass matrix against the unit-vector method,
//! and energy conservation of an unforced, frictionless simulation.

use imagemanip_hal::model::kinematics::to_column_major;
use imagemanip_hal::model::params::{Q_HOME, Q_MAX, Q_MIN};

#[path = "../../tests/support/dh.rs"]
mod dh;
use dh::independent_fk;
use imagemanip_hal::{Panda, RobotFrame, Vector7};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use proptest::prelude::*;

fn q_strategy() -> impl Strategy<Value = Vector7> {
    proptest::array::uniform7(0.0f64..1.0)
        .prop_map(|u| Vector7::from_fn(|i, _| Q_MIN[i] + (Q_MAX[i] - Q_MIN[i]) * u[i]))
}

fn v_strategy(scale: f64) -> impl Strategy<Value = Vector7> {
    proptest::array::uniform7(-scale..scale).prop_map(Vector7::from)
}

#[test]
fn home_pose_is_libfranka_home() {
    let p = Panda::new();
    let t = p.o_t_ee(&Vector7::from(Q_HOME));
    // libfranka's home with the Franka Hand: TCP at about (0.307, 0, 0.487), pointing
    // down, EE x along base x.
    let x = t.translation.vector;
    assert!((x - Vector3::new(0.3069, 0.0, 0.4866)).norm() < 1e-3, "{x}");
    let r = t.rotation.to_rotation_matrix();
    assert!((r.matrix() - Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0)).norm() < 1e-9, "{r}");
}

#[test]
fn mass_matrix_is_symmetric_positive_definite_at_home() {
    let m = Panda::new().mass_matrix(&Vector7::from(Q_HOME));
    assert!((m - m.transpose()).norm() < 1e-12);
    assert!(m.cholesky().is_some());
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn fk_matches_an_independent_dh_implementation(q in q_strategy()) {
        let qa: [f64; 7] = q.into();
        let want = independent_fk(&qa);
        let got = to_column_major(&Panda::new().o_t_ee(&q));
        for r in 0..4 {
            for c in 0..4 {
                prop_assert!((got[c * 4 + r] - want[r][c]).abs() < 1e-12, "({r},{c}) {} vs {}", got[c * 4 + r], want[r][c]);
            }
        }
    }

    #[test]
    fn jacobian_matches_finite_differences(q in q_strategy()) {
        let p = Panda::new();
        for frame in [RobotFrame::EndEffector, RobotFrame::Flange, RobotFrame::Joint(4)] {
            let j = p.zero_jacobian(&q, frame);
            let h = 1e-6;
            for i in 0..7 {
                let mut qp = q;
                let mut qm = q;
                qp[i] += h;
                qm[i] -= h;
                let (tp, tm) = (p.frames(&qp).get(frame), p.frames(&qm).get(frame));
                let dv = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
                // Angular velocity from the rotation's change: log(R+ R-^T) / 2h.
                let dr = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
                for k in 0..3 {
                    prop_assert!((j[(k, i)] - dv[k]).abs() < 1e-6, "{frame:?} v[{k}] col {i}: {} vs {}", j[(k, i)], dv[k]);
                    prop_assert!((j[(3 + k, i)] - dr[k]).abs() < 1e-6, "{frame:?} w[{k}] col {i}: {} vs {}", j[(3 + k, i)], dr[k]);
                }
            }
        }
    }

    #[test]
    fn rnea_is_mass_matrix_times_acceleration_plus_bias(q in q_strategy(), dq in v_strategy(2.0), ddq in v_strategy(5.0)) {
        let p = Panda::new();
        let tau = p.rnea(&q, &dq, &ddq, true);
        let want = p.mass_matrix(&q) * ddq + p.coriolis(&q, &dq) + p.gravity(&q);
        prop_assert!((tau - want).norm() < 1e-9 * (1.0 + want.norm()), "{tau} vs {want}");
    }

    #[test]
    fn crba_matches_unit_vector_method(q in q_strategy()) {
        let p = Panda::new();
        let m = p.mass_matrix(&q);
        for i in 0..7 {
            let mut e = Vector7::zeros();
            e[i] = 1.0;
            let col = p.rnea(&q, &Vector7::zeros(), &e, false);
            prop_assert!((m.column(i) - col).norm() < 1e-12, "column {i}");
        }
    }

    #[test]
    fn gravity_is_the_gradient_of_potential_energy(q in q_strategy()) {
        let p = Panda::new();
        let g = p.gravity(&q);
        for i in 0..7 {
            let h = 1e-6;
            let mut qp = q;
            let mut qm = q;
            qp[i] += h;
            qm[i] -= h;
            let d = (p.potential_energy(&qp) - p.potential_energy(&qm)) / (2.0 * h);
            prop_assert!((g[i] - d).abs() < 1e-6, "joint {i}: {} vs {d}", g[i]);
        }
    }
}

#[test]
fn unforced_frictionless_motion_conserves_energy() {
    let p = Panda::new();
    let mut q = Vector7::from([0.3, -0.5, 0.2, -2.0, 0.1, 1.5, 0.4]);
    let mut dq = Vector7::from([0.5, -0.3, 0.8, 0.2, -0.6, 0.4, 1.0]);
    let energy = |q: &Vector7, dq: &Vector7| p.kinetic_energy(q, dq) + p.potential_energy(q);
    let e0 = energy(&q, &dq);
    let accel = |q: &Vector7, dq: &Vector7| {
        let rhs = -(p.coriolis(q, dq) + p.gravity(q));
        p.mass_matrix(q).cholesky().unwrap().solve(&rhs)
    };
    // RK4, 0.1 ms, 1 s of free fall and swing.
    let h = 1e-4;
    let mut worst = 0.0f64;
    for _ in 0..10_000 {
        let (k1q, k1v) = (dq, accel(&q, &dq));
        let (k2q, k2v) = (dq + k1v * (h / 2.0), accel(&(q + k1q * (h / 2.0)), &(dq + k1v * (h / 2.0))));
        let (k3q, k3v) = (dq + k2v * (h / 2.0), accel(&(q + k2q * (h / 2.0)), &(dq + k2v * (h / 2.0))));
        let (k4q, k4v) = (dq + k3v * h, accel(&(q + k3q * h), &(dq + k3v * h)));
        q += (k1q + k2q * 2.0 + k3q * 2.0 + k4q) * (h / 6.0);
        dq += (k1v + k2v * 2.0 + k3v * 2.0 + k4v) * (h / 6.0);
        worst = worst.max((energy(&q, &dq) - e0).abs());
    }
    // The arm moved: kinetic energy changed by joules, total energy by micro-joules.
    assert!(worst < 1e-6 * e0.abs().max(1.0), "energy drifted by {worst} J of {e0} J");
    assert!(
        (p.kinetic_energy(&q, &dq)
            - p.kinetic_energy(
                &Vector7::from([0.3, -0.5, 0.2, -2.0, 0.1, 1.5, 0.4]),
                &Vector7::from([0.5, -0.3, 0.8, 0.2, -0.6, 0.4, 1.0])
            ))
        .abs()
            > 0.1
    );
}

#[test]
fn the_hand_load_moves_the_last_link_centre_of_mass() {
    let with = Panda::new();
    let without = Panda::with_load(imagemanip_hal::model::Load::none());
    let b = with.bodies()[6];
    assert!((b.mass - (0.735522 + 0.76)).abs() < 1e-9);
    assert!(b.com.z > without.bodies()[6].com.z);
    let _ = UnitQuaternion::<f64>::identity();
}
