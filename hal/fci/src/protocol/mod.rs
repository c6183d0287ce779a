//! The FCI research protocol's messages, version 5 for the robot and 3 for the hand,
//! as codecs over byte slices: nothing allocates, every decode checks sizes, codes,
//! bools and (for states) finiteness, and names what it refused.
//!
//! The byte layouts follow libfranka-common's `include/research_interface/` headers
//! (Copyright 2017 Franka Emika GmbH, Apache-2.0; commit e6aa0fc2 of
//! frankaemika/libfranka-common, the submodule of libfranka 0.9.2). The headers are
//! kept in `hal/fci/c/` with their NOTICE; `tests/layout.rs` compiles them and checks
//! every size and offset used here against the C compiler's.

pub mod errors;
pub mod gripper;
pub mod robot;
pub mod wire;

pub use wire::{Field, WireError};
