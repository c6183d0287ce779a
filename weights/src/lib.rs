//! Weights for `imagemanip-v1`: loading what was trained elsewhere (safetensors,
//! PyTorch checkpoints), the contract check against `shared/spec/model-v1.md`,
//! BatchNorm folding, and prepacking through `imagemanip-kernels`.
//!
//! Not built yet: issue 3. The crate exists so that the workspace has the layout the
//! user fixed.
