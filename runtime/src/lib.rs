//! The `imagemanip-v1` pipeline on the kernels.
//!
//! * [`input`]: u8 RGB frames of any size to the network's normalised input.
//! * [`plan`]: encoder, decoder and pixel heads as an allocation-free plan.
//! * [`geometry`]: unprojection, normals, next-view candidates.
//! * [`prior`]: the global visual prior and the scored candidates.
//! * [`fusion`]: token-wise fusion of view 2 into view 1's encoder levels.
//! * [`pipeline`]: the robot loop's calls: global prior, refine, act.
//! * [`episode`]: the paper's episode over any eye-in-hand robot.
//! * [`cli`]: value parsers the command lines share.
//! * [`npy`]: writing NumPy arrays (`imagemanip infer`, the oracle tests).
//! * [`recording`]: episodes for the Rerun viewer (the `rerun` feature).
//! * [`report`]: `imagemanip run`'s per-episode report, as a type.
//!
//! The `imagemanip` binary (`src/bin/imagemanip/`: the command line, apart from the
//! library) adds `run`, `infer`, `bench`, `weights` and `robot`.

// NaN must fail every check: `!(x <= limit)` is true for NaN where `x > limit` is not.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod cli;
pub mod episode;
pub mod fusion;
pub mod geometry;
pub mod input;
pub mod npy;
pub mod pipeline;
pub mod plan;
pub mod prior;
pub mod recording;
pub mod report;
pub mod viz;
