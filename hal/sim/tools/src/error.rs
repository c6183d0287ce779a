//! What the simulator's tools fail at: a kind, with the error below it as its source.

use std::path::{Path, PathBuf};

type Source = Box<dyn std::error::Error + Send + Sync>;

#[derive(Debug, thiserror::Error)]
pub enum ToolError {
    /// A file or folder that could not be read, parsed or written.
    #[error("{}: {source}", .path.display())]
    File {
        path: PathBuf,
        #[source]
        source: Source,
    },
    #[error(transparent)]
    Link(#[from] imagemanip_link::LinkError),
    /// The simulated world or its episode.
    #[error(transparent)]
    Sim(#[from] imagemanip_sim::episode::SimEpisodeError),
    #[error(transparent)]
    Render(#[from] imagemanip_sim::SimError),
    #[error(transparent)]
    Fci(#[from] imagemanip_fci::FciError),
    #[error(transparent)]
    Recording(#[from] imagemanip_runtime::recording::RecordingError),
    #[error(transparent)]
    Frame(#[from] imagemanip_runtime::input::FrameError),
    #[error(transparent)]
    Kernel(#[from] imagemanip_kernels::KernelError),
    #[error(transparent)]
    Arm(#[from] imagemanip_hal::ArmError),
    #[error(transparent)]
    Prior(#[from] imagemanip_runtime::prior::PriorError),
    /// The weights files of the model policy, one per primitive.
    #[error(transparent)]
    Weights(#[from] imagemanip_weights::primitives::PrimitiveWeightsError),
    #[error(transparent)]
    Png(#[from] imagemanip_runtime::viz::PngError),
    /// The runtime's episode on the simulated arm.
    #[error("{0}")]
    Episode(String),
    /// A program the tool runs (cargo, a process of the stack, Python).
    #[error("{program}: {why}")]
    Program { program: String, why: String },
    /// A peer of the tool (the simulator, an emulator, a report) did not answer as it must.
    #[error("{0}")]
    Peer(String),
    /// Arguments or inputs that do not fit together.
    #[error("{0}")]
    Input(String),
}

impl ToolError {
    /// `path` with what went wrong with it (`map_err(ToolError::at(&path))`).
    pub fn at<E: Into<Source>>(path: &Path) -> impl FnOnce(E) -> ToolError + '_ {
        move |e| ToolError::File { path: path.to_path_buf(), source: e.into() }
    }
}
