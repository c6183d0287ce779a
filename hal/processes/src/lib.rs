//! The deployed hardware processes, over the links (`imagemanip-link`):
//!
//! * [`arm`]: `imagemanip-arm`, the arm controller process.
//! * [`camera`]: `imagemanip-camera`, the camera driver process.
//! * [`sim_hw`]: the simulator as the arm's and hand's hardware, over the links.
//! * [`v4l2`]: the camera process's V4L2 device (RealSense colour, UVC cameras).

pub mod arm;
pub mod camera;
pub mod sim_hw;
pub mod v4l2;
