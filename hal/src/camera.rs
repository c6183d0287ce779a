//! The eye-in-hand camera: the `Camera` trait and its frames' metadata; the camera's
//! pose O_T_cam = O_T_EE * EE_T_cam from the arm's state at capture time and the
//! hand-eye calibration; and a mock camera for tests.

use crate::control::pose_of;
use crate::model::kinematics::to_column_major;
use crate::state::RobotState;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use std::time::Duration;

/// Pinhole intrinsics, in pixels, OpenCV convention (pixel centres at +0.5).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    pub fn scaled(&self, sx: f64, sy: f64) -> Self {
        Self { fx: self.fx * sx, fy: self.fy * sy, cx: self.cx * sx, cy: self.cy * sy }
    }
    /// The point at depth `d` (along the camera z) seen at pixel row `v`, column `u`.
    pub fn unproject(&self, v: usize, u: usize, d: f64) -> Vector3<f64> {
        Vector3::new((u as f64 + 0.5 - self.cx) / self.fx * d, (v as f64 + 0.5 - self.cy) / self.fy * d, d)
    }
    /// Where a point in the camera frame lands: (column, row), continuous; z must be positive.
    #[inline]
    pub fn project(&self, x: &Vector3<f64>) -> (f64, f64) {
        (self.fx * x.x / x.z + self.cx, self.fy * x.y / x.z + self.cy)
    }
}

/// A camera frame's metadata; the pixels go into a caller's buffer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameInfo {
    pub capture_time: Duration,
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    /// Camera pose in the base frame (OpenCV camera axes), column-major 4x4.
    pub o_t_cam: [f64; 16],
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    #[error("camera: {0}")]
    Backend(#[source] crate::BackendError),
    #[error("frame buffer of {have} bytes, the frame needs {need}")]
    Buffer { have: usize, need: usize },
}

/// The eye-in-hand RGB camera.
pub trait Camera {
    /// Capture one u8 RGB frame (row-major, 3 bytes a pixel) into `rgb`.
    fn capture(&mut self, rgb: &mut [u8]) -> Result<FrameInfo, CameraError>;
}

/// The camera's pose in the EE frame (OpenCV axes: x right, y down, z forward).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandEye(pub Isometry3<f64>);

impl HandEye {
    /// A wrist camera looking along the approach axis (EE z), 6 cm off it along the
    /// EE x axis and 5 cm behind the TCP: the layout of a RealSense D415 on a Franka
    /// Hand mount. Real robots load their calibrated transform from the config.
    pub fn wrist_default() -> Self {
        // Camera z = EE z; camera x = -EE y; camera y = EE x.
        let r = Matrix3::new(0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
        Self(Isometry3::from_parts(
            Translation3::new(0.06, 0.0, -0.05),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
        ))
    }
}

/// O_T_cam for a frame captured at `state`.
pub fn camera_pose(state: &RobotState, hand_eye: &HandEye) -> Isometry3<f64> {
    pose_of(state) * hand_eye.0
}

/// A camera that paints a fixed test pattern and reports its pose from a state source
/// (for tests and examples without a simulator).
pub struct MockCamera<F: FnMut() -> RobotState> {
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    pub hand_eye: HandEye,
    pub state: F,
}

impl<F: FnMut() -> RobotState> Camera for MockCamera<F> {
    fn capture(&mut self, rgb: &mut [u8]) -> Result<FrameInfo, CameraError> {
        let (w, h) = (self.width as usize, self.height as usize);
        let need = w * h * 3;
        if rgb.len() != need {
            return Err(CameraError::Buffer { have: rgb.len(), need });
        }
        for (i, px) in rgb.chunks_exact_mut(3).enumerate() {
            let (x, y) = (i % w, i / w);
            px.copy_from_slice(&[
                (x * 255 / w.max(1)) as u8,
                (y * 255 / h.max(1)) as u8,
                (((x / 16) + (y / 16)) % 2 * 255) as u8,
            ]);
        }
        let s = (self.state)();
        Ok(FrameInfo {
            capture_time: s.time,
            width: self.width,
            height: self.height,
            intrinsics: self.intrinsics,
            o_t_cam: to_column_major(&camera_pose(&s, &self.hand_eye)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::params::Q_HOME;
    use crate::{Panda, Vector7};

    #[test]
    fn camera_looks_along_the_approach_axis_from_its_mount() {
        let model = Panda::new();
        let ee = model.o_t_ee(&Vector7::from(Q_HOME));
        let state = RobotState { q: Q_HOME, O_T_EE: to_column_major(&ee), ..RobotState::default() };
        let cam = camera_pose(&state, &HandEye::wrist_default());
        let z_cam = cam.rotation * Vector3::z();
        let z_ee = ee.rotation * Vector3::z();
        assert!((z_cam - z_ee).norm() < 1e-12);
        let offset = cam.translation.vector - ee.translation.vector;
        assert!((offset - ee.rotation * Vector3::new(0.06, 0.0, -0.05)).norm() < 1e-12);
    }

    #[test]
    fn mock_camera_refuses_a_wrong_buffer_and_fills_a_right_one() {
        let intr = Intrinsics { fx: 100.0, fy: 100.0, cx: 32.0, cy: 24.0 };
        let mut cam = MockCamera {
            width: 64,
            height: 48,
            intrinsics: intr,
            hand_eye: HandEye::wrist_default(),
            state: RobotState::default,
        };
        assert_eq!(cam.capture(&mut [0u8; 10]), Err(CameraError::Buffer { have: 10, need: 64 * 48 * 3 }));
        let mut buf = vec![0u8; 64 * 48 * 3];
        let info = cam.capture(&mut buf).unwrap();
        assert_eq!(info.intrinsics, intr);
        assert!(buf.iter().any(|&b| b > 0));
    }
}
