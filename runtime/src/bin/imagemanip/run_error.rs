//! Why `imagemanip run`, or one of its episodes, ended early: typed, so that the loop
//! can tell a peer that went silent from a signal, and the report says it in words.

use imagemanip_kernels::KernelError;
use imagemanip_link::config::{DeployConfigError, PrefixError};
use imagemanip_link::received::Malformed;
use imagemanip_link::LinkError;
use imagemanip_runtime::episode::EpisodeError;
use imagemanip_runtime::input::FrameError;
use imagemanip_runtime::plan::PlanError;
use imagemanip_runtime::prior::PriorError;
use imagemanip_runtime::recording::RecordingError;
use imagemanip_weights::primitives::PrimitiveWeightsError;
use std::fmt;
use std::time::Duration;

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Config(#[from] DeployConfigError),
    #[error("--prefix {0}")]
    Prefix(#[from] PrefixError),
    /// The weights files: unreadable, against the contract, or none serving the task.
    #[error(transparent)]
    Weights(#[from] PrimitiveWeightsError),
    #[error(transparent)]
    Kernel(#[from] KernelError),
    #[error(transparent)]
    Plan(#[from] PlanError),
    #[error(transparent)]
    Recording(#[from] RecordingError),
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// The runtime sent STOP: the robot must not act on a world it cannot see.
    #[error("{cause}: {stop}")]
    Stopped { cause: StopCause, stop: StopAnswer },
    /// SIGTERM/SIGINT: the arm was sent STOP, and the process ends well.
    #[error("{signal}{during}: {stop}; shutting down")]
    Signal { signal: &'static str, during: During, stop: StopAnswer },
    /// An error that a signal's wait ended, then the STOP for the signal.
    #[error("{cause}; {signal}")]
    Interrupted { cause: Box<RunError>, signal: Box<RunError> },
    #[error("arm silent for {silent:?} during goal {goal}{dropped}")]
    ArmSilent { silent: Duration, goal: u64, dropped: Dropped },
    #[error("the arm's newest state is {age:?} old during goal {goal}: its robot is silent")]
    RobotSilent { age: Duration, goal: u64 },
    #[error("no final status for goal {goal} within {timeout:?}")]
    NoFinalStatus { goal: u64, timeout: Duration },
    #[error("the arm stopped during a camera move (goal {goal}): {reason}")]
    ArmStopped { goal: u64, reason: String },
    #[error("--recover: the arm did not recover: {0}")]
    NotRecovered(String),
    #[error(transparent)]
    Frame(#[from] FrameError),
    #[error("frame {sequence}: {source}")]
    FramePose { sequence: u64, source: PriorError },
    #[error("a frame was handed over twice")]
    FrameTwice,
    #[error("episode {episode}: {source}")]
    Episode { episode: u64, source: Box<EpisodeError<RunError>> },
    #[error("{ended} of {of} episodes ended early (the last: {last})")]
    EndedEarly { ended: usize, of: u64, last: Box<RunError> },
}

/// Why the runtime sent STOP.
#[derive(Debug)]
pub enum StopCause {
    CameraSilent { silent: Duration, during: During },
    CameraExited { pid: u32, during: During },
    BadFrames { count: u32, last: LinkError },
}

impl fmt::Display for StopCause {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StopCause::CameraSilent { silent, during } => write!(f, "camera silent for {silent:?}{during}"),
            StopCause::CameraExited { pid, during } => {
                write!(f, "camera silent: its process (pid {pid}) exited{during}")
            }
            StopCause::BadFrames { count, last } => write!(f, "{count} bad frames in a row ({last})"),
        }
    }
}

/// A STOP goal and whether the arm confirmed it in time.
#[derive(Debug)]
pub struct StopAnswer {
    pub goal: u64,
    /// `None`: the arm said it stopped; `Some(wait)`: no answer within `wait`.
    pub unanswered: Option<Duration>,
}

impl fmt::Display for StopAnswer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "STOP sent to the arm (goal {}): ", self.goal)?;
        match self.unanswered {
            None => write!(f, "the arm stopped"),
            Some(wait) => write!(f, "no answer from the arm within {wait:?}"),
        }
    }
}

/// The goal a wait was for, if any (" during goal 7").
#[derive(Clone, Copy, Debug)]
pub struct During(pub Option<u64>);

impl fmt::Display for During {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(goal) => write!(f, " during goal {goal}"),
            None => Ok(()),
        }
    }
}

/// The arm states dropped as malformed while the arm seemed silent, and the last reason.
#[derive(Debug)]
pub struct Dropped(pub Option<(u64, Malformed)>);

impl fmt::Display for Dropped {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.0 {
            Some((count, why)) => write!(f, " ({count} malformed states dropped: {why})"),
            None => Ok(()),
        }
    }
}
