//! The links between the deployed processes (camera driver, runtime, arm controller,
//! simulator): iceoryx2 shared memory.
//!
//! * [`messages`]: every message type, `#[repr(C)]`, with its type name and layout.
//! * [`services`]: the streams (each paired with an event service), their sizes, the
//!   instance prefix, and receivers with deadlines.

pub mod messages;
pub mod services;

pub use services::{LinkError, Links, Wait};
