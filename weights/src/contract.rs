//! Every tensor of imagemanip-v1, by its PyTorch `state_dict` name and shape, as
//! the spec fixes them from the configuration (the layers that hold them are
//! [`crate::topology`]'s).

use crate::config::Config;
use crate::topology::Topology;

/// What a tensor is for (drives folding and packing).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    ConvWeight,
    /// BatchNorm weight, bias, running_mean, running_var.
    BatchNorm,
    Weight,
    Bias,
}

#[derive(Clone, Debug, PartialEq)]
pub struct TensorSpec {
    pub name: String,
    pub shape: Vec<usize>,
    pub role: Role,
}

/// BatchNorm's buffer that PyTorch saves and inference ignores.
pub const IGNORED_SUFFIX: &str = ".num_batches_tracked";
pub const BN_PARTS: [&str; 4] = ["weight", "bias", "running_mean", "running_var"];

/// Every expected tensor, in `state_dict` order.
pub fn expected(c: &Config) -> Vec<TensorSpec> {
    Topology::of(c).tensors
}

/// Parameter count of a configuration.
pub fn parameter_count(c: &Config) -> usize {
    expected(c).iter().map(|t| t.shape.iter().product::<usize>()).sum()
}
