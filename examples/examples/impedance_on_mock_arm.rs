//! The 1 kHz torque loop on the mock arm, as libfranka's `cartesian_impedance_control`
//! example writes it: each tick, tau = J^T (-K e - D J dq) + a nullspace posture term
//! (`CartesianImpedance`), here toward a pose 10 cm below the start; the robot adds
//! gravity. Prints the pose error every 0.5 s of the 3 s motion.
//!
//!     cargo run --release -p imagemanip-examples --example impedance_on_mock_arm
use imagemanip_hal::control::cartesian::CartesianImpedance;
use imagemanip_hal::control::{pose_of, q_dq};
use imagemanip_hal::mock::{world::Empty, MockArm};
use imagemanip_hal::{Arm, Panda, Torques};
use std::time::Duration;

/// libfranka's examples start here (rad).
const Q_START: [f64; 7] = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut arm = MockArm::new(Q_START, Empty);
    let model = Panda::new();
    let mut target = pose_of(&arm.read_once()?);
    target.translation.vector.z -= 0.10;
    let impedance = CartesianImpedance::libfranka(Q_START.into());
    let mut t = Duration::ZERO;
    arm.control_torques(&mut |state, period| {
        t += period;
        let (q, dq) = q_dq(state);
        let tau_d: [f64; 7] = impedance.torque(&model, &q, &dq, &target).into();
        if t.as_millis().is_multiple_of(500) {
            let e = CartesianImpedance::error(&pose_of(state), &target);
            println!("t = {:.1} s: position error {:5.1} mm", t.as_secs_f64(), e.fixed_rows::<3>(0).norm() * 1e3);
        }
        if t >= Duration::from_secs(3) {
            Torques::finished(tau_d)
        } else {
            Torques::new(tau_d)
        }
    })?;
    let e = CartesianImpedance::error(&pose_of(&arm.read_once()?), &target);
    println!(
        "after 3 s: {:.1} mm and {:.2} deg from the target",
        e.fixed_rows::<3>(0).norm() * 1e3,
        e.fixed_rows::<3>(3).norm().to_degrees()
    );
    Ok(())
}
