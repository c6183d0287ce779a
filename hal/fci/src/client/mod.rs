//! The client side: the robot and the hand over FCI, behind the HAL's traits.

pub mod arm;
pub mod gripper;
pub mod stats;

pub use arm::{FciArm, Setup};
pub use gripper::FciGripper;
pub use stats::LoopStats;
