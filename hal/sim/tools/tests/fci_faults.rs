//! The deployed arm process over FCI (`imagemanip-arm --robot HOST` against
//! `imagemanip-sim serve --fci HOST`), with faults injected at the emulator in the
//! middle of a camera move: 25 lost commands end the motion with
//! `communication_constraints_violation` by name, the arm refuses motions until an
//! explicit RECOVER, then takes the next goal; a TCP connection closed mid-motion is a clear error, and the process stops
//! safely (it reports STOPPED and exits non-zero) instead of running on without a robot.

mod support;

use imagemanip_link::messages::*;
use std::time::Duration;
use support::stack;

#[test]
fn twenty_five_lost_commands_end_the_motion_by_name_and_the_arm_goes_on() {
    let mut s = stack("drop", "127.0.5.1", &["drop-run=300:25"]);
    let g = s.camera_up(1);
    let seen = s.run(g, &[GoalStatus::Done as u32, GoalStatus::Failed as u32]);
    let last = seen.last().unwrap();
    assert_eq!(last.state, GoalStatus::Failed as u32, "{}", last.reason());
    assert!(last.reason().contains("communication_constraints_violation"), "{}", last.reason());
    // The reflex stands: a motion is refused until an explicit RECOVER.
    let g = s.camera_up(2);
    let seen = s.run(g, &[GoalStatus::Done as u32, GoalStatus::Failed as u32, GoalStatus::Refused as u32]);
    let last = seen.last().unwrap();
    assert_eq!(last.state, GoalStatus::Refused as u32, "{}", last.reason());
    assert!(last.reason().contains("send RECOVER"), "{}", last.reason());
    let recover = ArmGoal { kind: GoalKind::Recover as u32, id: 3, stamp_ns: now_ns(), ..ArmGoal::default() };
    let seen = s.run(recover, &[GoalStatus::Done as u32, GoalStatus::Failed as u32]);
    assert_eq!(seen.last().unwrap().state, GoalStatus::Done as u32, "{}", seen.last().unwrap().reason());
    // Recovered: the next goal (the run of lost commands is over) runs to the end.
    let g = s.camera_up(4);
    let seen = s.run(g, &[GoalStatus::Done as u32, GoalStatus::Failed as u32, GoalStatus::Refused as u32]);
    let last = seen.last().unwrap();
    assert_eq!(last.state, GoalStatus::Done as u32, "{}", last.reason());
}

#[test]
fn a_connection_closed_mid_motion_is_a_clear_error_and_a_safe_stop() {
    let mut s = stack("close", "127.0.5.2", &["close-tcp=300"]);
    let g = s.camera_up(1);
    let seen = s.run(g, &[GoalStatus::Done as u32, GoalStatus::Failed as u32, GoalStatus::Stopped as u32]);
    let last = seen.last().unwrap();
    assert_ne!(last.state, GoalStatus::Done as u32);
    let reasons: Vec<String> = seen.iter().map(|x| x.reason().to_string()).collect();
    assert!(
        reasons.iter().any(|r| r.contains("closed the command connection") || r.contains("no robot state")),
        "{reasons:?}"
    );
    // The process does not run on without its robot: STOPPED, then a non-zero exit.
    assert_eq!(s.arm_exit(Duration::from_secs(10)), Some(2));
}
