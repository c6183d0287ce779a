//! The `imagemanip-v1` pipeline on the kernels. So far: the single-view network
//! (encoder, decoder, pixel heads) as an allocation-free plan (`plan`). The global
//! prior, candidates, fusion and the policy come with the rest of issue 4.

pub mod plan;
