//! The robot's 41 error bits (`research_interface/robot/error.h`), with libfranka's
//! names, and how they map onto the HAL's [`Errors`].

use imagemanip_hal::state::Errors;

pub const COUNT: usize = 41;

/// libfranka's names, by bit index (`getErrorName`).
pub const NAMES: [&str; COUNT] = [
    "joint_position_limits_violation",
    "cartesian_position_limits_violation",
    "self_collision_avoidance_violation",
    "joint_velocity_violation",
    "cartesian_velocity_violation",
    "force_control_safety_violation",
    "joint_reflex",
    "cartesian_reflex",
    "max_goal_pose_deviation_violation",
    "max_path_pose_deviation_violation",
    "cartesian_velocity_profile_safety_violation",
    "joint_position_motion_generator_start_pose_invalid",
    "joint_motion_generator_position_limits_violation",
    "joint_motion_generator_velocity_limits_violation",
    "joint_motion_generator_velocity_discontinuity",
    "joint_motion_generator_acceleration_discontinuity",
    "cartesian_position_motion_generator_start_pose_invalid",
    "cartesian_motion_generator_elbow_limit_violation",
    "cartesian_motion_generator_velocity_limits_violation",
    "cartesian_motion_generator_velocity_discontinuity",
    "cartesian_motion_generator_acceleration_discontinuity",
    "cartesian_motion_generator_elbow_sign_inconsistent",
    "cartesian_motion_generator_start_elbow_invalid",
    "force_controller_desired_force_tolerance_violation",
    "start_elbow_sign_inconsistent",
    "communication_constraints_violation",
    "power_limit_violation",
    "cartesian_motion_generator_joint_position_limits_violation",
    "cartesian_motion_generator_joint_velocity_limits_violation",
    "cartesian_motion_generator_joint_velocity_discontinuity",
    "cartesian_motion_generator_joint_acceleration_discontinuity",
    "cartesian_position_motion_generator_invalid_frame_flag",
    "controller_torque_discontinuity",
    "joint_p2p_insufficient_torque_for_planning",
    "tau_J_range_violation",
    "instability_detected",
    "joint_move_in_wrong_direction",
    "cartesian_spline_motion_generator_violation",
    "joint_via_motion_generator_planning_joint_limit_violation",
    "base_acceleration_initialization_timeout",
    "base_acceleration_invalid_reading",
];

pub const JOINT_POSITION_LIMITS_VIOLATION: usize = 0;
pub const CARTESIAN_POSITION_LIMITS_VIOLATION: usize = 1;
pub const JOINT_VELOCITY_VIOLATION: usize = 3;
pub const JOINT_REFLEX: usize = 6;
pub const CARTESIAN_REFLEX: usize = 7;
pub const COMMUNICATION_CONSTRAINTS_VIOLATION: usize = 25;
pub const POWER_LIMIT_VIOLATION: usize = 26;
pub const CONTROLLER_TORQUE_DISCONTINUITY: usize = 32;
pub const TAU_J_RANGE_VIOLATION: usize = 34;

/// The HAL's errors from the robot's bits; a bit the HAL has no name for sets `other`
/// (its libfranka name is in [`Names`]).
pub fn to_hal(bits: &[bool; COUNT]) -> Errors {
    Errors {
        joint_position_limits_violation: bits[JOINT_POSITION_LIMITS_VIOLATION],
        joint_velocity_violation: bits[JOINT_VELOCITY_VIOLATION],
        joint_torque_limits_violation: bits[TAU_J_RANGE_VIOLATION] || bits[POWER_LIMIT_VIOLATION],
        torque_rate_limits_violation: bits[CONTROLLER_TORQUE_DISCONTINUITY],
        cartesian_reflex: bits[CARTESIAN_REFLEX],
        joint_reflex: bits[JOINT_REFLEX],
        communication_constraints_violation: bits[COMMUNICATION_CONSTRAINTS_VIOLATION],
        unreachable_target: false,
        cartesian_position_limits_violation: bits[CARTESIAN_POSITION_LIMITS_VIOLATION],
        other: bits.iter().enumerate().any(|(i, &b)| {
            b && ![
                JOINT_POSITION_LIMITS_VIOLATION,
                CARTESIAN_POSITION_LIMITS_VIOLATION,
                JOINT_VELOCITY_VIOLATION,
                TAU_J_RANGE_VIOLATION,
                POWER_LIMIT_VIOLATION,
                CONTROLLER_TORQUE_DISCONTINUITY,
                CARTESIAN_REFLEX,
                JOINT_REFLEX,
                COMMUNICATION_CONSTRAINTS_VIOLATION,
            ]
            .contains(&i)
        }),
    }
}

/// The robot's bits for what the HAL's firmware raised (the emulator's side).
pub fn from_hal(e: &Errors) -> [bool; COUNT] {
    let mut b = [false; COUNT];
    b[JOINT_POSITION_LIMITS_VIOLATION] = e.joint_position_limits_violation;
    b[CARTESIAN_POSITION_LIMITS_VIOLATION] = e.cartesian_position_limits_violation;
    b[JOINT_VELOCITY_VIOLATION] = e.joint_velocity_violation;
    b[TAU_J_RANGE_VIOLATION] = e.joint_torque_limits_violation;
    b[CONTROLLER_TORQUE_DISCONTINUITY] = e.torque_rate_limits_violation;
    b[CARTESIAN_REFLEX] = e.cartesian_reflex;
    b[JOINT_REFLEX] = e.joint_reflex;
    b[COMMUNICATION_CONSTRAINTS_VIOLATION] = e.communication_constraints_violation;
    b
}

/// The set bits by libfranka's names, as libfranka prints `Errors`: `["a", "b"]`.
pub struct Names<'a>(pub &'a [bool; COUNT]);

impl std::fmt::Display for Names<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "[")?;
        let mut first = true;
        for (i, _) in self.0.iter().enumerate().filter(|(_, &b)| b) {
            write!(f, "{}\"{}\"", if first { "" } else { ", " }, NAMES[i])?;
            first = false;
        }
        write!(f, "]")
    }
}
