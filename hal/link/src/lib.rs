//! The links between the deployed processes (camera driver, runtime, arm controller,
//! simulator): iceoryx2 shared memory, and what every process shares (its config, its
//! shutdown). The processes themselves are `imagemanip-processes`.
//!
//! * [`messages`]: every message type, `#[repr(C)]`, with its type name and layout.
//! * [`process_watch`]: a peer's death noticed at once (pidfd).
//! * [`received`]: what each message must be on receipt (a malformed one is dropped).
//! * [`services`]: the streams (each paired with an event service), their sizes, the
//!   instance prefix, and receivers with deadlines.
//! * [`config`]: the one TOML file of the deployed processes, validated.
//! * [`convert`]: the HAL's `RobotState` to and from its message.
//! * [`images`]: image files read with a pixel budget checked before decoding.
//! * [`shutdown`]: SIGTERM and SIGINT as a request to end safely.

// NaN must fail every check: `!(x <= limit)` is true for NaN where `x > limit` is not.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod config;
pub mod convert;
pub mod images;
pub mod messages;
pub mod process_watch;
pub mod received;
pub mod services;
pub mod shutdown;

pub use services::{LinkError, Links, Wait};
