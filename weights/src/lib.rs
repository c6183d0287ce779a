//! Weights for `imagemanip-v1` (`../shared/spec/model-v1.md`): what was trained
//! elsewhere, loaded, checked against the contract and packed for the kernels.
//!
//! * [`config`]: the configuration every weights file carries.
//! * [`topology`]: the network's layers, stated once, with their PyTorch names.
//! * [`contract`]: every tensor's PyTorch name and shape, from the topology.
//! * [`file`]: safetensors through mmap (f32, f16, bf16 -> f32), and writing.
//! * [`checkpoint`], [`pickle`]: PyTorch checkpoints as `torch.save` writes them, read
//!   without Python by a restricted, bounded pickle machine.
//! * [`check`]: all problems of a file at once, each naming its tensor.
//! * [`pack`]: BatchNorm folding and prepacking into the kernels' layouts, once.
//! * [`budget`]: auto's Winograd weights held within a budget.
//! * [`primitives`]: a deployment's files, one per primitive, and which serves a task.
//! * [`init`]: complete random initialisations (He-style, non-trivial BN statistics).
//!
//! The independent reference (the PyTorch model, the ONNX Runtime oracle, the numpy
//! pipeline) is the Python package in `weights/python/`.

// NaN must fail every check: `!(x <= limit)` is true for NaN where `x > limit` is not.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod atomic;
pub mod budget;
pub mod check;
pub mod checkpoint;
pub mod config;
pub mod contract;
pub mod file;
pub mod init;
pub mod pack;
pub mod pickle;
pub mod primitives;
pub mod topology;

pub use check::CheckedWeights;
pub use config::Config;
pub use pack::PackedModel;
pub use primitives::PrimitiveWeights;
pub use topology::Topology;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WeightsError {
    #[error("{0}")]
    Io(String),
    #[error("not a readable weights file: {0}")]
    Format(String),
    #[error("{} problem(s): {}", .0.len(), .0.join("; "))]
    Contract(Vec<String>),
    #[error("packing {layer}: {source}")]
    Pack {
        layer: String,
        #[source]
        source: imagemanip_kernels::KernelError,
    },
}

/// Read and check a safetensors weights file.
pub fn load(path: &std::path::Path, allow_unexpected: bool) -> Result<CheckedWeights, WeightsError> {
    check::check(file::read(path)?, allow_unexpected).map_err(WeightsError::Contract)
}
