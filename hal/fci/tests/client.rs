//! `FciArm` and `FciGripper` against the emulator (on the mock arm), over real sockets
//! on the loopback: the handshake, states, setters, torque control, the reflex and
//! its recovery, and each fault a robot link can have.

mod support;

use imagemanip_fci::emulator::Faults;
use imagemanip_fci::{FciArm, FciGripper, Setup};
use imagemanip_hal::arm::{Arm, ArmError, Gripper, Torques};
use imagemanip_hal::model::kinematics::from_column_major;
use imagemanip_hal::model::params::Q_HOME;
use imagemanip_hal::model::{Panda, Vector7};
use imagemanip_hal::state::{RobotMode, RobotState};
use std::time::Duration;

/// Hold `q0` with a joint PD (libfranka's joint impedance example gains, halved).
fn hold(q0: [f64; 7]) -> impl FnMut(&RobotState) -> [f64; 7] {
    let k = [300.0, 300.0, 300.0, 300.0, 125.0, 75.0, 25.0];
    let d = [25.0, 25.0, 25.0, 25.0, 15.0, 12.0, 7.0];
    move |s| std::array::from_fn(|i| k[i] * (q0[i] - s.q[i]) - d[i] * s.dq[i])
}

/// `ticks` of torque control holding `q0`, the last one finishing the motion.
fn hold_for(arm: &mut FciArm, q0: [f64; 7], ticks: u32) -> Result<(), ArmError> {
    let mut law = hold(q0);
    let mut n = 0;
    arm.control_torques(&mut |s, _| {
        n += 1;
        if n < ticks {
            Torques::new(law(s))
        } else {
            Torques::finished(law(s))
        }
    })
}

#[test]
fn handshake_state_setters_and_two_seconds_of_torque_control() {
    let emu = support::start("127.0.2.1", 5, Faults::default());
    let mut arm = FciArm::connect(&emu.host).unwrap();
    assert_eq!(arm.server_version(), 5);
    arm.apply(&Setup::default()).unwrap();
    let s = arm.read_once().unwrap();
    assert_eq!(s.robot_mode, RobotMode::Idle);
    let fk = Panda::new().o_t_ee(&Vector7::from(s.q));
    let o_t_ee = from_column_major(&s.O_T_EE).unwrap();
    assert!((fk.inverse() * o_t_ee).translation.vector.norm() < 1e-12, "O_T_EE is FK(q) with the Franka Hand");
    assert!(s.q.iter().zip(Q_HOME).all(|(a, b)| (a - b).abs() < 1e-3));

    let mut law = hold(s.q);
    let mut ticks = 0u64;
    let mut last_period = Duration::ZERO;
    arm.control_torques(&mut |s, period| {
        ticks += 1;
        last_period = period;
        let tau = law(s);
        if ticks == 2000 {
            Torques::finished(tau)
        } else {
            Torques::new(tau)
        }
    })
    .unwrap();
    assert_eq!(ticks, 2000);
    assert!(last_period >= Duration::from_millis(1));
    let after = arm.read_once().unwrap();
    assert_eq!(after.robot_mode, RobotMode::Idle, "the finish handshake left the robot idle");
    assert!(after.q.iter().zip(s.q).all(|(a, b)| (a - b).abs() < 0.01), "the hold held");
    assert_eq!(arm.stats.ticks, 2000);
    assert_eq!(arm.stats.malformed, 0);
    // A second motion on the same connection (the Move ids go on).
    arm.control_torques(&mut |s, _| Torques::finished(law(s))).unwrap();
    let stats = emu.stop();
    assert!(stats.on_time > 1900, "{stats:?}");
}

#[test]
fn a_reflex_ends_the_motion_by_name_and_needs_recovery() {
    let emu = support::start("127.0.2.2", 5, Faults::default());
    let mut arm = FciArm::connect(&emu.host).unwrap();
    // 5 Nm on the light last joint with nothing holding it: past 2.61 rad/s in ~0.2 s.
    let e = arm.control_torques(&mut |_, _| Torques::new([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 5.0])).unwrap_err();
    match &e {
        ArmError::Reflex { errors, what } => {
            assert!(errors.joint_velocity_violation, "{e}");
            assert!(
                what.contains("motion aborted by reflex!") && what.contains("\"joint_velocity_violation\""),
                "{what}"
            );
        }
        _ => panic!("not a reflex: {e}"),
    }
    assert_eq!(arm.read_once().unwrap().robot_mode, RobotMode::Reflex);
    assert_eq!(arm.control_torques(&mut |_, _| Torques::finished([0.0; 7])).unwrap_err(), ArmError::NeedsRecovery);
    arm.automatic_error_recovery().unwrap();
    let mut s = arm.read_once().unwrap();
    for _ in 0..20 {
        if s.robot_mode == RobotMode::Idle {
            break;
        }
        s = arm.read_once().unwrap();
    }
    assert_eq!(s.robot_mode, RobotMode::Idle);
    assert!(!s.current_errors.any());
    hold_for(&mut arm, s.q, 200).unwrap();
}

#[test]
fn a_robot_speaking_version_4_or_6_is_refused_by_name() {
    for (v, host) in [(4, "127.0.2.3"), (6, "127.0.2.4")] {
        let _emu = support::start(host, v, Faults::default());
        let e = FciArm::connect(host).err().expect("refused").to_string();
        assert_eq!(e, format!("the robot speaks FCI protocol version {v}, this build speaks 5"));
    }
}

#[test]
fn twenty_five_lost_commands_raise_communication_constraints_violation() {
    let faults = Faults { drop_run: Some((300, 25)), ..Faults::default() };
    let emu = support::start("127.0.2.5", 5, faults);
    let mut arm = FciArm::connect(&emu.host).unwrap();
    let s = arm.read_once().unwrap();
    let mut law = hold(s.q);
    let e = arm.control_torques(&mut |s, _| Torques::new(law(s))).unwrap_err();
    match &e {
        ArmError::Reflex { errors, what } => {
            assert!(errors.communication_constraints_violation, "{e}");
            assert!(what.contains("\"communication_constraints_violation\""), "{what}");
        }
        _ => panic!("{e}"),
    }
    let stats = emu.stop();
    assert_eq!(stats.dropped, 20, "the robot stops at the 20th lost command: {stats:?}");
}

#[test]
fn a_share_of_lost_commands_is_survived_and_reported() {
    let faults = Faults { drop_share: 0.05, ..Faults::default() };
    let emu = support::start("127.0.2.6", 5, faults);
    let mut arm = FciArm::connect(&emu.host).unwrap();
    let s = arm.read_once().unwrap();
    hold_for(&mut arm, s.q, 1000).unwrap();
    assert!(arm.stats.min_success_rate < 0.99 && arm.stats.min_success_rate > 0.8, "{:?}", arm.stats);
    let stats = emu.stop();
    assert!(stats.dropped > 20 && stats.dropped < 100, "{stats:?}");
}

#[test]
fn the_connection_closed_mid_motion_is_a_clear_error() {
    let faults = Faults { close_tcp_at: Some(200), ..Faults::default() };
    let emu = support::start("127.0.2.7", 5, faults);
    let mut arm = FciArm::connect(&emu.host).unwrap();
    let s = arm.read_once().unwrap();
    let mut law = hold(s.q);
    let e = arm.control_torques(&mut |s, _| Torques::new(law(s))).unwrap_err().to_string();
    assert!(e.contains("closed the command connection") || e.contains("no robot state"), "{e}");
}

#[test]
fn malformed_datagrams_are_dropped_and_counted() {
    let faults = Faults { garbage_every: Some(7), ..Faults::default() };
    let emu = support::start("127.0.2.8", 5, faults);
    let mut arm = FciArm::connect(&emu.host).unwrap();
    let s = arm.read_once().unwrap();
    let mut law = hold(s.q);
    let mut n = 0;
    arm.control_torques(&mut |s, _| {
        n += 1;
        assert!(s.dq.iter().all(|v| v.is_finite()));
        if n < 700 {
            Torques::new(law(s))
        } else {
            Torques::finished(law(s))
        }
    })
    .unwrap();
    assert!(arm.stats.malformed >= 90, "{:?}", arm.stats);
    assert!(arm.stats.lost_states < 50, "no garbage was taken for a state: {:?}", arm.stats);
}

#[test]
fn the_user_stop_ends_the_motion_and_refuses_the_next_while_pressed() {
    let faults = Faults { user_stop: Some((200, 300)), ..Faults::default() };
    let emu = support::start("127.0.2.12", 5, faults);
    let mut arm = FciArm::connect(&emu.host).unwrap();
    let q = arm.read_once().unwrap().q;
    let mut law = hold(q);
    let e = arm.control_torques(&mut |s, _| Torques::new(law(s))).unwrap_err().to_string();
    assert!(e.contains("User Stop pressed"), "{e}");
    assert_eq!(arm.read_once().unwrap().robot_mode, RobotMode::UserStopped);
    let e = arm.control_torques(&mut |s, _| Torques::finished(law(s))).unwrap_err().to_string();
    assert!(e.contains("CommandNotPossibleRejected") && e.contains("UserStopped"), "{e}");
    std::thread::sleep(Duration::from_millis(400));
    arm.control_torques(&mut |s, _| Torques::finished(law(s))).unwrap();
}

#[test]
fn the_virtual_walls_end_a_motion_that_leaves_them_by_name() {
    let emu = support::start_with("127.0.2.13", 5, Faults::default(), |robot| {
        // A box 2 cm around the home hand (x 0.307, z 0.487).
        robot.firmware.walls = Some(([0.287, -0.02, 0.467], [0.327, 0.02, 0.507]));
    });
    let mut arm = FciArm::connect(&emu.host).unwrap();
    // Joint 1 turned: the hand swings sideways out of the box.
    let e =
        arm.control_torques(&mut |s, _| Torques::new([3.0 - 5.0 * s.dq[0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])).unwrap_err();
    match &e {
        ArmError::Reflex { errors, what } => {
            assert!(errors.cartesian_position_limits_violation, "{e}");
            assert!(what.contains("\"cartesian_position_limits_violation\""), "{what}");
        }
        _ => panic!("{e}"),
    }
}

#[test]
fn states_from_another_address_are_not_the_robot() {
    let emu = support::start("127.0.2.11", 5, Faults::default());
    let mut arm = FciArm::connect(&emu.host).unwrap();
    let port = arm.udp_port();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let s2 = stop.clone();
    // A well-formed state with a far newer id, from an address that is not the robot's.
    let spoofer = std::thread::spawn(move || {
        use imagemanip_fci::protocol::{robot::RobotState, Field};
        let sock = std::net::UdpSocket::bind("127.0.2.99:0").unwrap();
        let mut b = [0u8; 2373];
        let s = RobotState { message_id: 1 << 40, ..RobotState::default() };
        s.put(&mut b);
        while !s2.load(std::sync::atomic::Ordering::Relaxed) {
            let _ = sock.send_to(&b, ("127.0.0.1", port));
            std::thread::sleep(Duration::from_millis(3));
        }
    });
    let q = arm.read_once().unwrap().q;
    hold_for(&mut arm, q, 500).unwrap();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    spoofer.join().unwrap();
    assert!(arm.stats.foreign > 50, "{:?}", arm.stats);
    assert!(arm.wire_state().message_id < 1 << 40);
}

#[test]
fn nan_from_the_controller_ends_the_motion_and_the_robot_holds() {
    let emu = support::start("127.0.2.9", 5, Faults::default());
    let mut arm = FciArm::connect(&emu.host).unwrap();
    let mut n = 0;
    let e = arm
        .control_torques(&mut |_, _| {
            n += 1;
            Torques::new(if n > 50 { [f64::NAN; 7] } else { [0.0; 7] })
        })
        .unwrap_err();
    assert!(e.to_string().contains("is NaN"), "{e}");
    let s = arm.read_once().unwrap();
    assert_eq!(s.robot_mode, RobotMode::Idle, "cancelled with StopMove, not a reflex");
}

#[test]
fn the_hand_homes_moves_and_grasps() {
    let emu = support::start("127.0.2.10", 5, Faults::default());
    let mut hand = FciGripper::connect(&emu.host).unwrap();
    assert_eq!(hand.server_version(), 3);
    assert!(hand.homing().unwrap());
    assert!((hand.width().unwrap() - 0.08).abs() < 1e-9);
    hand.move_to(0.03, 0.1).unwrap();
    assert!((hand.width().unwrap() - 0.03).abs() < 1e-9);
    // Nothing between the mock's fingers: the grasp closes on air and is unsuccessful.
    assert!(!hand.grasp(0.02, 0.1, 20.0, 0.005).unwrap());
    assert!(!hand.read_once().unwrap().is_grasped);
    let e = hand.move_to(0.2, 0.1).unwrap_err().to_string();
    assert!(e.contains("0.2"), "{e}");
}
