//! Hardware as small traits (embedded-hal style): backends implement them, the
//! controllers and the executor depend only on them.
#![allow(non_snake_case)] // libfranka's field names (tau_J, O_T_EE)

use crate::state::{Errors, RobotState};
use crate::BackendError;
use std::time::Duration;

/// What a torque-control callback returns each tick: joint torques *without*
/// gravity (the robot adds gravity and friction compensation), and whether this is
/// the last tick of the motion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Torques {
    pub tau_J: [f64; 7],
    pub finished: bool,
}

impl Torques {
    pub fn new(tau_J: [f64; 7]) -> Self {
        Self { tau_J, finished: false }
    }
    /// The last command of a motion (libfranka's `MotionFinished`).
    pub fn finished(tau_J: [f64; 7]) -> Self {
        Self { tau_J, finished: true }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ArmError {
    /// The robot stopped the motion (a reflex or a limit), with the errors it reported.
    #[error("control aborted by the robot: {errors} ({what})")]
    Reflex { errors: Errors, what: String },
    /// Our own controller refused to send a torque that is not a number.
    #[error("controller stopped the motion: torque command for joint {joint} is {value}")]
    NonFiniteTorque { joint: usize, value: f64 },
    /// The process supervising the motion ended it, for `0`.
    #[error("motion ended: {0}")]
    Aborted(Abort),
    #[error("arm backend: {0}")]
    Backend(#[source] BackendError),
    #[error("the arm is in reflex mode; call automatic_error_recovery first")]
    NeedsRecovery,
}

/// Why the process around a motion (the arm process's watch) ended it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Abort {
    /// A HOLD goal: the robot holds where it is, ready for the next goal.
    #[error("HOLD (goal {goal})")]
    Hold { goal: u64 },
    /// A STOP goal.
    #[error("STOP (goal {goal})")]
    Stop { goal: u64 },
    /// The hand left the configured workspace (virtual walls; NaN is outside).
    #[error("hand at {hand:.3?} left the workspace")]
    LeftWorkspace { hand: [f64; 3] },
    /// SIGTERM or SIGINT asked the process to end.
    #[error("{signal}: shutting down")]
    Shutdown { signal: &'static str },
    #[error("runtime (pid {pid}) exited")]
    RuntimeExited { pid: u32 },
    #[error("runtime silent for {silent:?}")]
    RuntimeSilent { silent: std::time::Duration },
}

impl Abort {
    /// Only HOLD leaves the robot holding; every other reason is a safe stop.
    pub fn holds(&self) -> bool {
        matches!(self, Abort::Hold { .. })
    }
}

/// Joint and Cartesian contact/collision thresholds (libfranka `setCollisionBehavior`,
/// one level for acceleration and nominal phases).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CollisionThresholds {
    pub joint_torque: [f64; 7],
    pub cartesian_force: [f64; 6],
}

impl Default for CollisionThresholds {
    /// libfranka's examples' defaults.
    fn default() -> Self {
        Self {
            joint_torque: [20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0],
            cartesian_force: [20.0, 20.0, 20.0, 25.0, 25.0, 25.0],
        }
    }
}

/// The arm: libfranka's `Robot`, reduced to what this project uses.
pub trait Arm {
    /// One state, outside a control loop.
    fn read_once(&mut self) -> Result<RobotState, ArmError>;

    /// Run a 1 kHz torque loop: `callback(state, period since last tick)` returns the
    /// torques of each tick until it returns `finished`. Returns when the motion ends,
    /// or the error that ended it (the arm then holds or is in reflex).
    fn control_torques(&mut self, callback: &mut dyn FnMut(&RobotState, Duration) -> Torques) -> Result<(), ArmError>;

    fn set_collision_behavior(&mut self, thresholds: CollisionThresholds) -> Result<(), ArmError>;

    /// Stop any motion (brakes stay open, the arm holds).
    fn stop(&mut self) -> Result<(), ArmError>;

    /// Clear a reflex so that motions can run again.
    fn automatic_error_recovery(&mut self) -> Result<(), ArmError>;
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GripperError {
    #[error("gripper: {0}")]
    Backend(#[source] BackendError),
    #[error("gripper width {0} m outside 0..={1} m")]
    Width(f64, f64),
    #[error("grasp force {0} N outside 0..={1}")]
    Force(f64, f64),
}

/// The Franka Hand.
/// The Franka Hand's limits, as every backend checks them before acting.
pub fn check_width(width: f64) -> Result<(), GripperError> {
    use crate::model::params::GRIPPER_MAX_WIDTH;
    if !(0.0..=GRIPPER_MAX_WIDTH).contains(&width) {
        return Err(GripperError::Width(width, GRIPPER_MAX_WIDTH));
    }
    Ok(())
}

pub fn check_grasp(width: f64, force: f64) -> Result<(), GripperError> {
    use crate::model::params::GRIPPER_MAX_FORCE;
    check_width(width)?;
    if !(0.0..=GRIPPER_MAX_FORCE).contains(&force) {
        return Err(GripperError::Force(force, GRIPPER_MAX_FORCE));
    }
    Ok(())
}

pub trait Gripper {
    /// Move the fingers to `width` (m) at `speed` (m/s).
    fn move_to(&mut self, width: f64, speed: f64) -> Result<(), GripperError>;
    /// Close at `speed` with `force` (N); true if an object of `width +- epsilon` is held.
    fn grasp(&mut self, width: f64, speed: f64, force: f64, epsilon: f64) -> Result<bool, GripperError>;
    /// Current opening (m).
    fn width(&mut self) -> Result<f64, GripperError>;
}
