//! The wrist camera on the world: u8 RGB for the policy; ground-truth depth and part
//! segmentation for evaluation and data collection only.
//!
//! Segmentation comes from the rendered depth: each pixel is lifted to 3D and labelled
//! by the object geometry it lies on (handle, moving part, carcass), within 3 mm. The
//! objects are boxes and capsules, so this is exact up to the depth precision, and it
//! needs no second render pass.

use crate::world::{SimError, World};
use imagemanip_hal::camera::{FrameInfo, Intrinsics};
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use std::time::Duration;

/// Segmentation labels.
pub const BACKGROUND: u8 = 0;
pub const CARCASS: u8 = 1;
pub const PART: u8 = 2;
pub const HANDLE: u8 = 3;

/// One capture: RGB row-major HxWx3, depth in metres along the camera z (0 where
/// nothing was hit within the clip range), labels per pixel.
pub struct Capture {
    pub info: FrameInfo,
    pub rgb: Vec<u8>,
    pub depth: Vec<f32>,
    pub labels: Vec<u8>,
}

pub fn intrinsics(size: u32) -> Intrinsics {
    let f = (size as f64 / 2.0) / (crate::panda::FOVY_DEG.to_radians() / 2.0).tan();
    Intrinsics { fx: f, fy: f, cx: size as f64 / 2.0, cy: size as f64 / 2.0 }
}

impl World {
    /// O_T_cam in OpenCV axes, from the simulator's camera frame.
    pub fn camera_pose(&self) -> Isometry3<f64> {
        let cam = self.camera_id();
        let p = self.data().cam_xpos()[cam];
        let m = self.data().cam_xmat()[cam];
        let gl = Matrix3::new(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8]);
        let cv = gl * Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
        Isometry3::from_parts(
            Translation3::new(p[0], p[1], p[2]),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(cv)),
        )
    }

    /// Render the wrist camera's view now into `capture` (buffers reused), with labels.
    pub fn capture_into(&mut self, c: &mut Capture) -> Result<(), SimError> {
        self.render_into(c)?;
        let pose = self.camera_pose();
        let mut labels = std::mem::take(&mut c.labels);
        self.label(&c.depth, &pose, &c.info, &mut labels);
        c.labels = labels;
        Ok(())
    }

    /// RGB and depth only (what a camera gives; the labels stay as they were).
    #[cfg(feature = "render")]
    pub fn render_into(&mut self, c: &mut Capture) -> Result<(), SimError> {
        let size = self.spec.image as usize;
        let time = Duration::from_secs_f64(self.time());
        let pose = self.camera_pose();
        let (r, data) = self.renderer_and_data()?;
        r.sync_data(data).map_err(|e| SimError::Render(e.to_string()))?;
        r.render().map_err(|e| SimError::Render(e.to_string()))?;
        let rgb = r.rgb_flat().ok_or_else(|| SimError::Render("no RGB buffer".into()))?;
        let depth = r.depth_flat().ok_or_else(|| SimError::Render("no depth buffer".into()))?;
        c.rgb.clear();
        c.rgb.extend_from_slice(rgb);
        c.depth.clear();
        // Beyond the far plane (5 m x extent) nothing was hit.
        c.depth.extend(depth.iter().map(|&d| if d >= 9.9 { 0.0 } else { d }));
        debug_assert_eq!(c.depth.len(), size * size);
        c.info = FrameInfo {
            capture_time: time,
            width: size as u32,
            height: size as u32,
            intrinsics: intrinsics(size as u32),
            o_t_cam: imagemanip_hal::model::kinematics::to_column_major(&pose),
        };
        Ok(())
    }

    #[cfg(not(feature = "render"))]
    pub fn render_into(&mut self, _c: &mut Capture) -> Result<(), SimError> {
        Err(SimError::NoRenderer)
    }

    pub fn capture(&mut self) -> Result<Capture, SimError> {
        let mut c = Capture {
            info: FrameInfo {
                capture_time: Duration::ZERO,
                width: self.spec.image,
                height: self.spec.image,
                intrinsics: intrinsics(self.spec.image),
                o_t_cam: [0.0; 16],
            },
            rgb: Vec::new(),
            depth: Vec::new(),
            labels: Vec::new(),
        };
        self.capture_into(&mut c)?;
        Ok(c)
    }

    /// Label each pixel by the object geometry its depth point lies on.
    fn label(&self, depth: &[f32], pose: &Isometry3<f64>, info: &FrameInfo, out: &mut Vec<u8>) {
        let k = &info.intrinsics;
        let (handle, part, carcass) = self.geoms();
        let d = self.data();
        let m = self.model();
        let shape = |g: usize| {
            let p = d.geom_xpos()[g];
            let r = d.geom_xmat()[g];
            let rot = Matrix3::new(r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8]);
            let size = m.geom_size()[g];
            let capsule = m.geom_type()[g] as i32 == mujoco_rs::mujoco_c::mjtGeom::mjGEOM_CAPSULE as i32;
            (Vector3::new(p[0], p[1], p[2]), rot, size, capsule)
        };
        let groups: Vec<(u8, Vec<_>)> = vec![
            (HANDLE, handle.iter().map(|&g| shape(g)).collect()),
            (PART, part.iter().map(|&g| shape(g)).collect()),
            (CARCASS, carcass.iter().map(|&g| shape(g)).collect()),
        ];
        let tol = 0.003;
        let w = info.width as usize;
        out.clear();
        out.extend(depth.iter().enumerate().map(|(i, &z)| {
            if z <= 0.0 {
                return BACKGROUND;
            }
            let (u, v) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            let z = z as f64;
            let x = pose * Point3::new((u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z);
            for (label, shapes) in &groups {
                for (c, rot, size, capsule) in shapes {
                    let l = rot.transpose() * (x.coords - c);
                    let dist = if *capsule {
                        // Capsule along local z: radius size[0], half-length size[1].
                        let zc = l.z.clamp(-size[1], size[1]);
                        (l - Vector3::new(0.0, 0.0, zc)).norm() - size[0]
                    } else {
                        let q = l.abs() - Vector3::new(size[0], size[1], size[2]);
                        q.map(|v| v.max(0.0)).norm() + q.max().min(0.0)
                    };
                    if dist < tol {
                        return *label;
                    }
                }
            }
            BACKGROUND
        }));
    }
}
