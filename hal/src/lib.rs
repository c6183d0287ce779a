//! Hardware abstraction for the Franka Emika Panda, its gripper and the wrist camera.
//!
//! * [`arm`]: the hardware as small traits (`Arm`, `Gripper`, `Camera`), in the shape
//!   of libfranka's API; backends implement them, controllers depend only on them.
//! * [`model`]: the arm's kinematics and dynamics from public parameters.
//! * [`ik`], [`control`], [`executor`]: inverse kinematics, impedance controllers with
//!   libfranka's torque shaping and limit checks, and the manipulation primitives with
//!   the force-feedback loop (spec "Execution").
//! * [`firmware`]: what the robot's controller does around a torque callback (shaping,
//!   limits, reflexes, pacing), shared by the simulated backends.
//! * [`mock`]: a pure-Rust arm that integrates the model's dynamics at 1 kHz against a
//!   simple world (a hinged door, a drawer), for fast in-process tests.

// NaN must fail every check: `!(x <= limit)` is true for NaN where `x > limit` is not.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod arm;
pub mod camera;
pub mod control;
pub mod error;
pub mod executor;
pub mod firmware;
pub mod ik;
pub mod instrument;
pub mod mock;
pub mod model;
pub mod scenarios;
pub mod state;

pub use arm::{Abort, Arm, ArmError, CollisionThresholds, Gripper, Torques};
pub use camera::Camera;
pub use error::BackendError;
pub use model::kinematics::RobotFrame;
pub use model::{Panda, Vector7};
pub use state::{Errors, RobotMode, RobotState};
