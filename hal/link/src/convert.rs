//! RobotState (the HAL's, libfranka's names) to and from its message.

use crate::messages::{RobotStateMsg, LAYOUT};
use imagemanip_hal::state::{Errors, RobotMode, RobotState};
use std::time::Duration;

const MODES: [RobotMode; 7] = [
    RobotMode::Other,
    RobotMode::Idle,
    RobotMode::Move,
    RobotMode::Guiding,
    RobotMode::Reflex,
    RobotMode::UserStopped,
    RobotMode::AutomaticErrorRecovery,
];

fn error_bits(e: &Errors) -> u32 {
    [
        e.joint_position_limits_violation,
        e.joint_velocity_violation,
        e.joint_torque_limits_violation,
        e.torque_rate_limits_violation,
        e.cartesian_reflex,
        e.joint_reflex,
        e.communication_constraints_violation,
        e.unreachable_target,
        e.other,
        e.cartesian_position_limits_violation,
    ]
    .iter()
    .enumerate()
    .map(|(i, &b)| (b as u32) << i)
    .sum()
}

fn errors_of(bits: u32) -> Errors {
    let b = |i: u32| bits & (1 << i) != 0;
    Errors {
        joint_position_limits_violation: b(0),
        joint_velocity_violation: b(1),
        joint_torque_limits_violation: b(2),
        torque_rate_limits_violation: b(3),
        cartesian_reflex: b(4),
        joint_reflex: b(5),
        communication_constraints_violation: b(6),
        unreachable_target: b(7),
        other: b(8),
        cartesian_position_limits_violation: b(9),
    }
}

/// The state as its message, stamped with when it was measured (`messages::now_ns`'s
/// clock), not when it is sent: a republished state keeps its age.
pub fn to_msg(s: &RobotState, sequence: u64, measured_ns: u64) -> RobotStateMsg {
    RobotStateMsg {
        layout: LAYOUT,
        robot_mode: MODES.iter().position(|&m| m == s.robot_mode).unwrap_or(0) as u32,
        sequence,
        stamp_ns: measured_ns,
        q: s.q,
        dq: s.dq,
        tau_J: s.tau_J,
        tau_ext_hat_filtered: s.tau_ext_hat_filtered,
        O_T_EE: s.O_T_EE,
        O_F_ext_hat_K: s.O_F_ext_hat_K,
        errors: error_bits(&s.current_errors),
        _pad: 0,
    }
}

pub fn from_msg(m: &RobotStateMsg, time: Duration) -> RobotState {
    RobotState {
        q: m.q,
        dq: m.dq,
        tau_J: m.tau_J,
        tau_ext_hat_filtered: m.tau_ext_hat_filtered,
        O_T_EE: m.O_T_EE,
        O_F_ext_hat_K: m.O_F_ext_hat_K,
        time,
        robot_mode: MODES.get(m.robot_mode as usize).copied().unwrap_or(RobotMode::Other),
        current_errors: errors_of(m.errors),
        control_command_success_rate: 1.0,
        ..RobotState::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_state_survives_the_round_trip() {
        let s = RobotState {
            q: [0.1, 0.2, 0.3, -1.0, 0.5, 1.6, 0.7],
            robot_mode: RobotMode::Reflex,
            current_errors: Errors { cartesian_reflex: true, unreachable_target: true, ..Errors::default() },
            ..RobotState::default()
        };
        let back = from_msg(&to_msg(&s, 3, 0), s.time);
        assert_eq!(back.q, s.q);
        assert_eq!(back.robot_mode, RobotMode::Reflex);
        assert_eq!(back.current_errors, s.current_errors);
    }
}
