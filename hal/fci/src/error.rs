//! What can go wrong between this client and a robot, by kind.

use crate::protocol::robot::{MoveStatus, RobotMode};
use crate::protocol::WireError;

#[derive(Debug, thiserror::Error)]
pub enum FciError {
    #[error("{what}: {source}")]
    Network { what: String, source: std::io::Error },
    #[error("FCI protocol: {0}")]
    Protocol(#[from] WireError),
    /// The robot answered Connect with another protocol version.
    #[error("the {server} speaks FCI protocol version {robot}, this build speaks {ours}")]
    Version { server: &'static str, robot: u16, ours: u16 },
    #[error("{command} refused by the robot: {status}")]
    Refused { command: &'static str, status: String },
    #[error("{0}")]
    Timeout(String),
    #[error("the robot closed the command connection")]
    Closed,
    #[error("real time: {0}")]
    Realtime(String),
    #[error("{0}")]
    Usage(String),
    /// The robot ended a Move other than by a reflex (those are the HAL's `Reflex`).
    #[error("{}", move_ended(*status, *mode))]
    MoveEnded { status: MoveStatus, mode: RobotMode },
    #[error("gripper Move to {width} m: unsuccessful")]
    GripperMoveFailed { width: f64 },
}

/// libfranka's words for how a Move ended.
fn move_ended(status: MoveStatus, mode: RobotMode) -> String {
    match status {
        MoveStatus::Success => "the robot ended the motion unasked (Move: Success)".into(),
        MoveStatus::EmergencyAborted => "Move command aborted: User Stop pressed!".into(),
        s => format!("Move: {s:?} (robot mode {mode:?})"),
    }
}

impl FciError {
    /// `map_err(FciError::network("what"))`: the text becomes a String only on error
    /// (the hot paths use it, and must not allocate).
    pub fn network<W: Into<String>>(what: W) -> impl FnOnce(std::io::Error) -> FciError {
        move |source| FciError::Network { what: what.into(), source }
    }
}
