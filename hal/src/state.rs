//! The robot state a controller sees each tick, with libfranka's field names.

use std::time::Duration;

/// libfranka's `RobotMode`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum RobotMode {
    #[default]
    Idle,
    Move,
    Guiding,
    Reflex,
    UserStopped,
    AutomaticErrorRecovery,
    Other,
}

/// The reflexes and violations that stop a motion (a subset of libfranka's `Errors`,
/// the ones this project's controllers and backends can trip).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Errors {
    pub joint_position_limits_violation: bool,
    pub joint_velocity_violation: bool,
    pub joint_torque_limits_violation: bool,
    pub torque_rate_limits_violation: bool,
    pub cartesian_reflex: bool,
    pub joint_reflex: bool,
    pub communication_constraints_violation: bool,
    pub unreachable_target: bool,
    /// The hand left the virtual walls (a Cartesian box the robot enforces every tick).
    pub cartesian_position_limits_violation: bool,
    /// A robot error the HAL has no name for; the backend's message names it (FCI:
    /// libfranka's name of the bit).
    pub other: bool,
}

impl Errors {
    pub fn any(&self) -> bool {
        *self != Errors::default()
    }
}

impl std::fmt::Display for Errors {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let names = [
            (self.joint_position_limits_violation, "joint_position_limits_violation"),
            (self.joint_velocity_violation, "joint_velocity_violation"),
            (self.joint_torque_limits_violation, "joint_torque_limits_violation"),
            (self.torque_rate_limits_violation, "torque_rate_limits_violation"),
            (self.cartesian_reflex, "cartesian_reflex"),
            (self.joint_reflex, "joint_reflex"),
            (self.communication_constraints_violation, "communication_constraints_violation"),
            (self.unreachable_target, "unreachable_target"),
            (self.cartesian_position_limits_violation, "cartesian_position_limits_violation"),
            (self.other, "other"),
        ];
        let mut first = true;
        for (on, n) in names {
            if on {
                write!(f, "{}{n}", if first { "" } else { ", " })?;
                first = false;
            }
        }
        if first {
            write!(f, "none")?;
        }
        Ok(())
    }
}

/// What a torque controller reads each tick (libfranka's `RobotState`, the fields a
/// Cartesian controller and a force loop need).
#[allow(non_snake_case)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RobotState {
    /// Measured joint positions (rad).
    pub q: [f64; 7],
    /// Measured joint velocities (rad/s).
    pub dq: [f64; 7],
    /// Measured link-side joint torques (Nm).
    pub tau_J: [f64; 7],
    /// Filtered external torque estimate (Nm), gravity and model removed.
    pub tau_ext_hat_filtered: [f64; 7],
    /// EE pose in the base frame, column-major 4x4.
    pub O_T_EE: [f64; 16],
    /// Estimated external wrench on the EE, in the base frame (N, Nm).
    pub O_F_ext_hat_K: [f64; 6],
    /// The same wrench in the EE (stiffness) frame.
    pub K_F_ext_hat_K: [f64; 6],
    /// Time since the backend started.
    pub time: Duration,
    pub robot_mode: RobotMode,
    pub current_errors: Errors,
    /// Fraction of the last 100 control commands that arrived in time.
    pub control_command_success_rate: f64,
}

impl Default for RobotState {
    fn default() -> Self {
        let mut t = [0.0; 16];
        for i in 0..4 {
            t[i * 5] = 1.0;
        }
        Self {
            q: [0.0; 7],
            dq: [0.0; 7],
            tau_J: [0.0; 7],
            tau_ext_hat_filtered: [0.0; 7],
            O_T_EE: t,
            O_F_ext_hat_K: [0.0; 6],
            K_F_ext_hat_K: [0.0; 6],
            time: Duration::ZERO,
            robot_mode: RobotMode::Idle,
            current_errors: Errors::default(),
            control_command_success_rate: 1.0,
        }
    }
}
