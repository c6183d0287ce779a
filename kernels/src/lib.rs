//! Hand-written f32 kernels for the ImageManip runtime (`imagemanip-v1`).
//!
//! * Layout: blocked NCHW16c with a zero border ([`tensor`]); weights are packed once
//!   ([`PackedConv::pack`], [`PackedPixelMlp::pack`], [`PackedLinear::pack`]).
//! * ISA paths: AVX-512F, AVX2+FMA and a portable path that autovectorises on aarch64,
//!   chosen once ([`Isa::from_env`]; `IMAGEMANIP_ISA` forces one) and bound into a
//!   [`Kernels`] handle. Every family is written once over [`simd::Simd16`].
//! * Threads: a persistent [`ThreadPool`]; no kernel spawns, allocates or needs scratch.
//!
//! Every kernel is tested against the naive loops in [`reference`] on every ISA path
//! this machine has (`tests/suite.rs`).

// Index loops over const-sized tiles are deliberate: iterator forms kept the
// accumulators in memory (measured, docs/PERFORMANCE.md).
#![allow(clippy::needless_range_loop)]
// NaN must fail every check: `!(x <= limit)` is true for NaN where `x > limit` is not.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod act;
pub mod conv;
pub mod cpu;
pub mod head;
pub mod isa;
pub mod linear;
pub mod pool2d;
mod probe;
pub mod reference;
pub mod rotation;
pub mod simd;
pub mod tensor;
pub mod threads;

pub use conv::choice::{auto_costs, AutoCosts, TileCost};
pub use conv::{
    input_channels, up_taps_weights, ConvAlgo, ConvChoice, ConvSpec, PackedConv, PackedUpTaps, SourceSpec, UnknownName,
    CONV_ENV,
};
pub use cpu::CpuInfo;
pub use head::{HeadAct, HeadWeights, PackedPixelMlp};
pub use isa::{Isa, ISA_ENV};
pub use linear::{LinearAct, PackedLinear, SplitLinear};
pub use probe::memory_read_gbps;
pub use rotation::{rotation_from_6d, rotations_from_6d};
pub use tensor::{Shape, Tensor, View, ViewMut, BLOCK, COMPACT_LANES};
pub use threads::ThreadPool;

/// This machine's cores as the OS reports them (1 where it does not): the deployed pool
/// runs a thread on each, and the load-time conv choice plans for that.
pub(crate) fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// What a kernel refuses, with the reason.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum KernelError {
    #[error("invalid kernel spec: {0}")]
    Spec(String),
    #[error("shape mismatch: {0}")]
    Shape(String),
    #[error("ISA: {0}")]
    Isa(String),
    #[error("degenerate input: {0}")]
    Degenerate(String),
}

/// Activation fused into a convolution's epilogue.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Act {
    None,
    Relu,
    /// Leaky ReLU with this negative slope (0..=1).
    Leaky(f32),
}

impl Act {
    pub(crate) fn code(self) -> (u8, f32) {
        use conv::kernel::{ACT_LEAKY, ACT_NONE, ACT_RELU};
        match self {
            Act::None => (ACT_NONE, 0.0),
            Act::Relu => (ACT_RELU, 0.0),
            Act::Leaky(s) => (ACT_LEAKY, s),
        }
    }
}

/// The kernels of one ISA path. Cheap to copy; choose it once per process or plan.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Kernels {
    isa: Isa,
}

impl Kernels {
    pub fn new(isa: Isa) -> Self {
        Self { isa }
    }
    /// The path `IMAGEMANIP_ISA` names, else the best this CPU runs.
    pub fn from_env() -> Result<Self, KernelError> {
        Isa::from_env().map(Self::new)
    }
    pub fn isa(&self) -> Isa {
        self.isa
    }
    pub(crate) fn table(&self) -> &'static isa::Table {
        self.isa.table()
    }
}
