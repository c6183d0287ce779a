//! The `imagemanip-v1` pipeline on the kernels.
//!
//! * [`input`]: u8 RGB frames of any size to the network's normalised input.
//! * [`plan`]: encoder, decoder and pixel heads as an allocation-free plan.
//! * [`geometry`]: unprojection, normals, next-view candidates.
//! * [`prior`]: the global visual prior and the scored candidates.
//!
//! Still to come (issue 4): token-wise fusion with view 2, the refined prior, the
//! actor/critic and the action; `imagemanip infer`.

pub mod geometry;
pub mod input;
pub mod plan;
pub mod prior;
