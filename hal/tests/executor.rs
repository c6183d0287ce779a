//! The executor against the mock arm and its world, end to end: free move, approach,
//! contact detection from the external-force estimate, push, pull, the long-horizon
//! force-feedback loop, and a miss reported as a miss.

use imagemanip_hal::arm::{Arm, ArmError, CollisionThresholds, Torques};
use imagemanip_hal::control::{LimitGuard, TorqueShaper};
use imagemanip_hal::executor::{Action, ExecConfig, ExecError, Executor, Phase, Primitive, Stop};
use imagemanip_hal::ik::{self, IkError, IkOptions};
use imagemanip_hal::mock::world::Empty;
use imagemanip_hal::mock::MockArm;
use imagemanip_hal::model::params::Q_HOME;
use imagemanip_hal::scenarios::{door, drawer, facing_plus_x};
use imagemanip_hal::{Errors, RobotMode, RobotState};
use imagemanip_hal::{Panda, Vector7};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

#[test]
fn long_horizon_pull_opens_a_hinged_door() {
    let mut arm = MockArm::new(Q_HOME, door());
    let mut gripper = arm.gripper();
    let handle = arm.world().handle_point();
    let ex = Executor::new(ExecConfig::default());
    let a = Action { contact: handle, rotation: facing_plus_x(), primitive: Primitive::Pull, long: true };
    let out = ex.execute(&mut arm, &mut gripper, &a).expect("execution");
    let angle = arm.world().angle();
    println!("door: {out:?}, angle {angle:.3} rad");
    assert!(out.contact, "{out:?}");
    assert_eq!(out.stop, Stop::Completed);
    assert!(angle >= 0.1, "door opened only {angle} rad");
}

#[test]
fn push_moves_a_drawer() {
    let mut arm = MockArm::new(Q_HOME, drawer(0.1));
    let mut gripper = arm.gripper();
    let ex = Executor::new(ExecConfig::default());
    let a = Action {
        contact: Vector3::new(0.8, 0.0, 0.6),
        rotation: facing_plus_x(),
        primitive: Primitive::Push,
        long: false,
    };
    let out = ex.execute(&mut arm, &mut gripper, &a).expect("execution");
    let moved = 0.1 - arm.world().opening();
    println!("drawer: {out:?}, pushed in {moved:.4} m");
    assert!(out.contact && out.stop == Stop::Completed, "{out:?}");
    assert!(moved >= 0.01, "drawer moved {moved} m");
}

#[test]
fn short_pull_opens_a_drawer() {
    let mut arm = MockArm::new(Q_HOME, drawer(0.05));
    let mut gripper = arm.gripper();
    let handle = arm.world().handle_point();
    let ex = Executor::new(ExecConfig { pull_distance: 0.08, ..ExecConfig::default() });
    // Aim at the handle: contact comes from the face just behind it.
    let a = Action { contact: handle, rotation: facing_plus_x(), primitive: Primitive::Pull, long: false };
    let out = ex.execute(&mut arm, &mut gripper, &a).expect("execution");
    let opened = arm.world().opening() - 0.05;
    println!("drawer pull: {out:?}, opened {opened:.4} m");
    assert!(out.contact && out.stop == Stop::Completed, "{out:?}");
    assert!(opened >= 0.01, "drawer opened {opened} m");
}

#[test]
fn nothing_there_is_a_miss() {
    let mut arm = MockArm::new(Q_HOME, Empty);
    let mut gripper = arm.gripper();
    let ex = Executor::new(ExecConfig::default());
    let a = Action {
        contact: Vector3::new(0.75, 0.1, 0.6),
        rotation: facing_plus_x(),
        primitive: Primitive::Push,
        long: false,
    };
    let out = ex.execute(&mut arm, &mut gripper, &a).expect("execution");
    assert_eq!((out.contact, out.stop.clone()), (false, Stop::NoContact), "{out:?}");
    // It did go the whole way: 0.10 pre-contact + 0.05 past X.
    let x = arm.read_once().unwrap().O_T_EE[12];
    assert!(x > 0.75 + 0.04, "stopped at x = {x}");
}

#[test]
fn an_unreachable_contact_is_an_error_saying_how_far() {
    let mut arm = MockArm::new(Q_HOME, Empty);
    let mut gripper = arm.gripper();
    let ex = Executor::new(ExecConfig::default());
    let a = Action {
        contact: Vector3::new(1.6, 0.0, 0.4),
        rotation: facing_plus_x(),
        primitive: Primitive::Push,
        long: false,
    };
    let e = ex.execute(&mut arm, &mut gripper, &a).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("unreachable") && msg.contains(" m "), "{msg}");
}

#[test]
fn ik_reaches_a_reachable_pose_and_measures_an_unreachable_one() {
    let p = Panda::new();
    let q_goal = Vector7::from([0.4, -0.3, 0.2, -2.2, 0.1, 2.0, 0.3]);
    let target = p.o_t_ee(&q_goal);
    let q = ik::solve(&p, &target, &Vector7::from(Q_HOME), &IkOptions::default()).unwrap();
    let got = p.o_t_ee(&q);
    assert!((got.translation.vector - target.translation.vector).norm() < 1e-4);
    assert!(got.rotation.angle_to(&target.rotation) < 1e-3);
    let far = Isometry3::from_parts(Translation3::new(2.0, 0.0, 0.5), UnitQuaternion::identity());
    match ik::solve(&p, &far, &Vector7::from(Q_HOME), &IkOptions::default()) {
        Err(IkError::Unreachable { position, .. }) => assert!(position > 0.9, "{position}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn torque_shaping_limits_the_rate_to_one_newton_metre_per_tick() {
    let mut s = TorqueShaper::libfranka();
    s.reset(Some([0.0; 7]));
    let mut last = [0.0; 7];
    for _ in 0..20 {
        let out = s.shape([50.0, -50.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        for i in 0..7 {
            assert!((out[i] - last[i]).abs() <= 1.0 + 1e-12);
        }
        last = out;
    }
    // The 100 Hz low-pass: a small step settles to within 1% in about 5 time constants.
    s.reset(Some([0.0; 7]));
    let mut y = [0.0; 7];
    for _ in 0..10 {
        y = s.shape([0.5; 7]);
    }
    assert!(y[0] > 0.45 && y[0] < 0.5, "{}", y[0]);
}

#[test]
fn each_limit_is_a_reflex_naming_the_joint() {
    let guard = LimitGuard;
    let ok = RobotState { q: Q_HOME, ..RobotState::default() };
    assert!(guard.check(&ok, &[0.0; 7]).is_ok());
    let mut s = ok;
    s.q[3] = -0.01; // joint 4's upper limit is -0.0698
    let mut dq = ok;
    dq.dq[5] = 3.0; // joint 6: 2.61 rad/s
    for (state, tau, flag, joint) in [
        (s, [0.0; 7], "joint_position_limits_violation", "joint 4"),
        (dq, [0.0; 7], "joint_velocity_violation", "joint 6"),
        (ok, [0.0, 90.0, 0.0, 0.0, 0.0, 0.0, 0.0], "joint_torque_limits_violation", "joint 2"),
        (ok, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, f64::NAN], "joint_torque_limits_violation", "joint 7"),
    ] {
        match guard.check(&state, &tau) {
            Err(ArmError::Reflex { errors, what }) => {
                assert_eq!(errors.to_string(), flag);
                assert!(what.contains(joint), "{what}");
            }
            other => panic!("{other:?}"),
        }
    }
}

#[test]
fn a_runaway_command_trips_a_reflex_and_needs_recovery() {
    let mut arm = MockArm::new(Q_HOME, Empty);
    let mut n = 0;
    let r = arm.control_torques(&mut |_, _| {
        n += 1;
        Torques::new([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 30.0])
    });
    // Joint 7 is light: it reaches its velocity limit while the rate limiter still
    // ramps the torque toward its 12 Nm limit. Either reflex ends the motion.
    match r {
        Err(ArmError::Reflex { errors, .. }) => {
            assert!(errors.joint_velocity_violation || errors.joint_torque_limits_violation, "{errors}")
        }
        other => panic!("{other:?}"),
    }
    assert!(n > 5, "the rate limiter ramps first ({n} ticks)");
    assert_eq!(arm.read_once().unwrap().robot_mode, RobotMode::Reflex);
    assert_eq!(arm.control_torques(&mut |_, _| Torques::finished([0.0; 7])), Err(ArmError::NeedsRecovery));
    arm.automatic_error_recovery().unwrap();
    assert!(arm.control_torques(&mut |_, _| Torques::finished([0.0; 7])).is_ok());
}

/// The mock arm, with its `fail_at`-th motion (counting from 1) ended by a reflex on
/// its first tick.
struct ReflexOnMotion {
    inner: MockArm<imagemanip_hal::mock::world::Drawer>,
    motions: usize,
    fail_at: usize,
}

impl Arm for ReflexOnMotion {
    fn read_once(&mut self) -> Result<RobotState, ArmError> {
        self.inner.read_once()
    }
    fn control_torques(
        &mut self,
        callback: &mut dyn FnMut(&RobotState, std::time::Duration) -> Torques,
    ) -> Result<(), ArmError> {
        self.motions += 1;
        if self.motions == self.fail_at {
            let errors = Errors { cartesian_reflex: true, ..Errors::default() };
            return Err(ArmError::Reflex { errors, what: "contact force z 60.1 N (base frame) beyond 60".into() });
        }
        self.inner.control_torques(callback)
    }
    fn set_collision_behavior(&mut self, t: CollisionThresholds) -> Result<(), ArmError> {
        self.inner.set_collision_behavior(t)
    }
    fn stop(&mut self) -> Result<(), ArmError> {
        self.inner.stop()
    }
    fn automatic_error_recovery(&mut self) -> Result<(), ArmError> {
        self.inner.automatic_error_recovery()
    }
}

#[test]
fn a_reflex_names_the_phase_it_ended() {
    // The motions of a push: the transit to the pre-contact pose, the approach, then
    // the short push or the long-horizon loop.
    for (long, fail_at, phase) in [
        (false, 1, Phase::Transit),
        (false, 2, Phase::Approach),
        (false, 3, Phase::Primitive),
        (true, 3, Phase::ForceFeedback),
    ] {
        let mock = MockArm::new(Q_HOME, drawer(0.1));
        let mut gripper = mock.gripper();
        let mut arm = ReflexOnMotion { inner: mock, motions: 0, fail_at };
        let a = Action {
            contact: Vector3::new(0.8, 0.0, 0.6),
            rotation: facing_plus_x(),
            primitive: Primitive::Push,
            long,
        };
        let err = Executor::new(ExecConfig::default()).execute(&mut arm, &mut gripper, &a).unwrap_err();
        match &err {
            ExecError::Arm { phase: p, source: ArmError::Reflex { errors, .. } } => {
                assert_eq!(*p, phase, "{err}");
                assert!(errors.cartesian_reflex, "{err}");
            }
            other => panic!("motion {fail_at}: {other:?}"),
        }
        let text = err.to_string();
        assert!(
            text.starts_with(&format!("{}: control aborted by the robot: cartesian_reflex", phase.name())),
            "{text}"
        );
    }
}
