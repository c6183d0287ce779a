//! The Franka Control Interface (FCI) research protocol, version 5: the Panda's wire
//! protocol, as libfranka 0.9.x speaks it.
//!
//! * [`protocol`]: codecs for every message, robot and hand, both directions.
//! * [`client`]: `FciArm: Arm` and `FciGripper: Gripper`, libfranka's client loop.
//! * [`emulator`]: the robot's side on a simulated plant, for tests and the simulator.
//! * [`realtime`]: SCHED_FIFO, mlockall and a pinned core, as libfranka sets them.
//!
//! Byte layouts: libfranka-common's `research_interface` headers, Copyright 2017
//! Franka Emika GmbH, Apache-2.0 (see `c/NOTICE`).

pub mod client;
pub mod emulator;
pub mod error;
pub mod net;
pub mod protocol;
pub mod realtime;

pub use client::{FciArm, FciGripper, Setup};
pub use error::FciError;
