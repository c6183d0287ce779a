//! Episodes recorded for the Rerun viewer (`--rerun FILE.rrd`): the two views, their
//! depth and affordance maps, the nine candidate views as camera frusta with their
//! scores, the fused depth as 3D points, the contact, its normal, the gripper pose,
//! and the arm's joint and Cartesian trajectory with the contact force over time.
//!
//! Entities (world frame: the robot base, z up):
//! * `world/view{1,2}` the camera (transform, pinhole) and `world/view{1,2}/rgb`;
//! * `D1`, `A1`, `D2`, `A2` the maps at the network's size (one view each), `A{1,2}/pixel`
//!   the chosen pixel;
//! * `world/candidates/{i}` a frustum each, `world/candidates/centres` labelled with the
//!   scores, `world/chosen_view` the one the camera moved to;
//! * `world/fused_depth` D2 lifted to 3D, coloured by A2;
//! * `world/contact`, `world/contact/normal`, `world/gripper` (the action's frame);
//! * `arm/q` (7 series), `arm/force` (the EE wrench's force, 3 series), `world/ee` and
//!   `world/ee_path`.
//!
//! Two timelines: `episode`, and `time` since the episode began (the views at their
//! capture, the arm's states as measured). Without the `rerun` feature the type
//! cannot be made: [`Recording::create`] says how to build it.

use crate::geometry::{Candidate, Intrinsics, Pose};
use crate::prior::GlobalPrior;
#[cfg(feature = "rerun")]
use nalgebra::Matrix4;
use nalgebra::{Matrix3, Vector3};
use std::path::Path;
#[cfg(feature = "rerun")]
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("--rerun: this build has no recording; build with `--features rerun`")]
    NotBuilt,
    #[error("recording: D2 could not be computed: {0}")]
    Depth2(#[source] crate::prior::PriorError),
    #[cfg(feature = "rerun")]
    #[error("{path}: {source}")]
    Create { path: PathBuf, source: rerun::RecordingStreamError },
    #[cfg(feature = "rerun")]
    #[error("recording: {0}")]
    Log(#[from] rerun::RecordingStreamError),
    #[cfg(feature = "rerun")]
    #[error("recording: flushing {path}: {source}")]
    Flush { path: PathBuf, source: rerun::sink::SinkFlushError },
    #[cfg(feature = "rerun")]
    #[error("recording: {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
}

/// One camera view as captured: RGB at its own size and intrinsics, its pose in the base frame.
pub struct RecordedView<'a> {
    pub rgb: &'a [u8],
    pub width: u32,
    pub height: u32,
    pub k: Intrinsics,
    pub pose: Pose,
}

/// One sample of the arm's state.
pub struct ArmSample<'a> {
    /// Since the episode began (s).
    pub t: f64,
    pub q: &'a [f64; 7],
    /// The EE pose, column-major (libfranka's `O_T_EE`).
    pub o_t_ee: &'a [f64; 16],
    /// The estimated external wrench on the EE in the base frame (`O_F_ext_hat_K`).
    pub o_f_ext_hat_k: &'a [f64; 6],
}

pub struct Recording {
    #[cfg(feature = "rerun")]
    rec: rerun::RecordingStream,
    #[cfg(feature = "rerun")]
    path: PathBuf,
    #[cfg(feature = "rerun")]
    ee_path: Vec<[f32; 3]>,
    #[cfg(not(feature = "rerun"))]
    never: std::convert::Infallible,
}

#[cfg(not(feature = "rerun"))]
impl Recording {
    pub fn create(_path: &Path, _application: &'static str) -> Result<Self, RecordingError> {
        Err(RecordingError::NotBuilt)
    }
    pub fn episode(&mut self, _n: u64) -> Result<(), RecordingError> {
        match self.never {}
    }
    pub fn at(&mut self, _t: f64) {
        match self.never {}
    }
    pub fn view(&mut self, _which: u8, _v: &RecordedView) -> Result<(), RecordingError> {
        match self.never {}
    }
    pub fn maps(
        &mut self,
        _which: u8,
        _hw: [usize; 2],
        _d: &[f32],
        _a: &[f32],
        _p: (usize, usize),
    ) -> Result<(), RecordingError> {
        match self.never {}
    }
    pub fn candidates(
        &mut self,
        _c: &[Candidate],
        _k: &Intrinsics,
        _hw: [usize; 2],
        _chosen: Option<usize>,
    ) -> Result<(), RecordingError> {
        match self.never {}
    }
    pub fn prior(&mut self, _g: &GlobalPrior) -> Result<(), RecordingError> {
        match self.never {}
    }
    pub fn fused_depth(
        &mut self,
        _d: &[f32],
        _a: &[f32],
        _hw: [usize; 2],
        _k: &Intrinsics,
        _pose: &Pose,
    ) -> Result<(), RecordingError> {
        match self.never {}
    }
    pub fn action(
        &mut self,
        _point: &Vector3<f64>,
        _rotation: &Matrix3<f64>,
        _label: &str,
    ) -> Result<(), RecordingError> {
        match self.never {}
    }
    pub fn arm(&mut self, _s: &ArmSample) -> Result<(), RecordingError> {
        match self.never {}
    }
    pub fn finish(self) -> Result<(), RecordingError> {
        match self.never {}
    }
    pub fn discard(self) -> Result<(), RecordingError> {
        match self.never {}
    }
}

#[cfg(feature = "rerun")]
fn v3(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

#[cfg(feature = "rerun")]
fn translation(m: &Matrix4<f64>) -> [f32; 3] {
    [m[(0, 3)] as f32, m[(1, 3)] as f32, m[(2, 3)] as f32]
}

#[cfg(feature = "rerun")]
fn mat3(r: &Matrix3<f64>) -> rerun::datatypes::Mat3x3 {
    // Rerun's Mat3x3 is column-major, as nalgebra's storage.
    rerun::datatypes::Mat3x3(std::array::from_fn(|i| r.as_slice()[i] as f32))
}

#[cfg(feature = "rerun")]
fn transform(m: &Matrix4<f64>) -> rerun::Transform3D {
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into();
    rerun::Transform3D::from_translation_mat3x3(translation(m), mat3(&r))
}

#[cfg(feature = "rerun")]
fn pinhole(k: &Intrinsics, width: u32, height: u32) -> rerun::Pinhole {
    rerun::Pinhole::from_focal_length_and_resolution([k.fx as f32, k.fy as f32], [width as f32, height as f32])
        .with_principal_point([k.cx as f32, k.cy as f32])
}

/// The affordance (a probability) on the PNGs' colour ramp, as it is: not stretched to
/// its own range, so that a map that is low everywhere looks low.
#[cfg(feature = "rerun")]
fn ramp_image(a: &[f32], [h, w]: [usize; 2]) -> rerun::Image {
    let rgb: Vec<u8> = a.iter().flat_map(|&x| crate::viz::ramp(if x.is_finite() { x } else { 0.0 })).collect();
    rerun::Image::from_rgb24(rgb, [w as u32, h as u32])
}

#[cfg(feature = "rerun")]
impl Recording {
    /// A recording that becomes `path` at [`Recording::finish`]: until then it is
    /// `path.partial`, so that the file is whole or absent.
    pub fn create(path: &Path, application: &'static str) -> Result<Self, RecordingError> {
        let rec = rerun::RecordingStreamBuilder::new(application)
            .save(partial(path))
            .map_err(|source| RecordingError::Create { path: path.to_path_buf(), source })?;
        rec.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP())?;
        Ok(Self { rec, path: path.to_path_buf(), ee_path: Vec::new() })
    }

    /// What follows belongs to episode `n` (its arm time starts at 0).
    pub fn episode(&mut self, n: u64) -> Result<(), RecordingError> {
        self.ee_path_done()?;
        self.rec.reset_time();
        self.rec.set_time_sequence("episode", n as i64);
        Ok(())
    }

    /// What follows happened `t` s after the episode began.
    pub fn at(&mut self, t: f64) {
        self.rec.set_time("time", std::time::Duration::from_secs_f64(t.max(0.0)));
    }

    /// The EE's path so far as one line, at the time of its last sample.
    fn ee_path_done(&mut self) -> Result<(), RecordingError> {
        if !self.ee_path.is_empty() {
            self.rec.log("world/ee_path", &rerun::LineStrips3D::new([std::mem::take(&mut self.ee_path)]))?;
        }
        Ok(())
    }

    pub fn view(&mut self, which: u8, v: &RecordedView) -> Result<(), RecordingError> {
        let e = format!("world/view{which}");
        self.rec.log(e.as_str(), &transform(&v.pose.to_homogeneous()))?;
        self.rec.log(e.as_str(), &pinhole(&v.k, v.width, v.height).with_image_plane_distance(0.1))?;
        self.rec.log(format!("{e}/rgb"), &rerun::Image::from_rgb24(v.rgb.to_vec(), [v.width, v.height]))?;
        Ok(())
    }

    /// D and A of view `which` at the network's size `hw`, the chosen pixel (row, column) marked.
    pub fn maps(
        &mut self,
        which: u8,
        hw: [usize; 2],
        d: &[f32],
        a: &[f32],
        p: (usize, usize),
    ) -> Result<(), RecordingError> {
        let dimg = rerun::DepthImage::from_data_type_and_bytes(
            bytemuck_f32(d),
            [hw[1] as u32, hw[0] as u32],
            rerun::datatypes::ChannelDatatype::F32,
        )
        .with_meter(1.0);
        self.rec.log(format!("D{which}"), &dimg)?;
        self.rec.log(format!("A{which}"), &ramp_image(a, hw))?;
        let pixel =
            rerun::Points2D::new([(p.1 as f32 + 0.5, p.0 as f32 + 0.5)]).with_radii([2.0]).with_colors([[255, 0, 0]]);
        self.rec.log(format!("A{which}/pixel"), &pixel)?;
        Ok(())
    }

    /// The candidate views as frusta (intrinsics `k` at `hw`), their scores, the chosen one.
    pub fn candidates(
        &mut self,
        c: &[Candidate],
        k: &Intrinsics,
        hw: [usize; 2],
        chosen: Option<usize>,
    ) -> Result<(), RecordingError> {
        for (i, cand) in c.iter().enumerate() {
            let e = format!("world/candidates/{i}");
            let t = rerun::Transform3D::from_translation_mat3x3(v3(&cand.centre), mat3(&cand.rotation));
            let colour = if Some(i) == chosen { [255, 80, 40] } else { [120, 160, 255] };
            self.rec.log(e.as_str(), &t)?;
            self.rec.log(
                e.as_str(),
                &pinhole(k, hw[1] as u32, hw[0] as u32).with_image_plane_distance(0.05).with_color(colour),
            )?;
        }
        let centres = rerun::Points3D::new(c.iter().map(|x| v3(&x.centre)))
            .with_labels(c.iter().enumerate().map(|(i, x)| format!("{i}: {:.3}", x.score)))
            .with_radii([0.008]);
        self.rec.log("world/candidates/centres", &centres)?;
        if let Some(i) = chosen {
            let p = rerun::Points3D::new([v3(&c[i].centre)])
                .with_labels([format!("chosen: {i}")])
                .with_colors([[255, 80, 40]])
                .with_radii([0.015]);
            self.rec.log("world/chosen_view", &p)?;
        }
        Ok(())
    }

    /// The global prior's contact point x1 and its normal n1.
    pub fn prior(&mut self, g: &GlobalPrior) -> Result<(), RecordingError> {
        let x1 = v3(&g.x1);
        self.rec
            .log("world/prior_contact", &rerun::Points3D::new([x1]).with_radii([0.01]).with_colors([[255, 220, 0]]))?;
        let n = rerun::Arrows3D::from_vectors([v3(&(g.n1 * 0.1))]).with_origins([x1]).with_colors([[255, 220, 0]]);
        self.rec.log("world/prior_contact/normal", &n)?;
        Ok(())
    }

    /// D (a map of view 1, intrinsics `k` at `hw`, camera at `pose`) lifted to 3D and
    /// coloured by A.
    pub fn fused_depth(
        &mut self,
        d: &[f32],
        a: &[f32],
        hw: [usize; 2],
        k: &Intrinsics,
        pose: &Pose,
    ) -> Result<(), RecordingError> {
        let (mut points, mut colours) = (Vec::with_capacity(d.len()), Vec::with_capacity(d.len()));
        for (i, (&z, &s)) in d.iter().zip(a).enumerate() {
            if !(z.is_finite() && z > 0.0) {
                continue;
            }
            let x = k.unproject(i / hw[1], i % hw[1], z as f64);
            let w = pose.transform_point(&x.into());
            points.push([w.x as f32, w.y as f32, w.z as f32]);
            colours.push(crate::viz::ramp(s));
        }
        self.rec.log("world/fused_depth", &rerun::Points3D::new(points).with_colors(colours).with_radii([0.002]))?;
        Ok(())
    }

    /// The action: the contact point, its approach direction (the gripper frame's z),
    /// the gripper's frame; `label` says whose action it is (the critic's score, the oracle).
    pub fn action(&mut self, point: &Vector3<f64>, rotation: &Matrix3<f64>, label: &str) -> Result<(), RecordingError> {
        let p = v3(point);
        let contact = rerun::Points3D::new([p]).with_radii([0.01]).with_colors([[255, 0, 0]]).with_labels([label]);
        self.rec.log("world/contact", &contact)?;
        let up: Vector3<f64> = rotation.column(2).into();
        let normal = rerun::Arrows3D::from_vectors([v3(&(up * 0.1))]).with_origins([p]).with_colors([[255, 0, 0]]);
        self.rec.log("world/contact/normal", &normal)?;
        self.rec.log("world/gripper", &rerun::Transform3D::from_translation_mat3x3(p, mat3(rotation)))?;
        self.rec.log("world/gripper", &rerun::TransformAxes3D::new(0.08))?;
        Ok(())
    }

    pub fn arm(&mut self, s: &ArmSample) -> Result<(), RecordingError> {
        self.at(s.t);
        self.rec.log("arm/q", &rerun::Scalars::new(s.q.iter().copied()))?;
        self.rec.log("arm/force", &rerun::Scalars::new(s.o_f_ext_hat_k[..3].iter().copied()))?;
        let m = Matrix4::from_column_slice(s.o_t_ee);
        self.rec.log("world/ee", &transform(&m))?;
        self.ee_path.push(translation(&m));
        Ok(())
    }

    /// Everything written, then the file renamed into place.
    pub fn finish(mut self) -> Result<(), RecordingError> {
        self.ee_path_done()?;
        self.close()?;
        let io = |source| RecordingError::Io { path: self.path.clone(), source };
        std::fs::rename(partial(&self.path), &self.path).map_err(io)
    }

    /// The recording dropped (an episode not worth keeping).
    pub fn discard(self) -> Result<(), RecordingError> {
        self.close()?;
        std::fs::remove_file(partial(&self.path))
            .map_err(|source| RecordingError::Io { path: self.path.clone(), source })
    }

    fn close(&self) -> Result<(), RecordingError> {
        self.rec.flush_blocking().map_err(|source| RecordingError::Flush { path: self.path.clone(), source })?;
        // The file sink writes from its own thread: only a disconnected stream has closed it.
        self.rec.disconnect();
        Ok(())
    }
}

#[cfg(feature = "rerun")]
fn partial(path: &Path) -> PathBuf {
    let mut p = path.as_os_str().to_owned();
    p.push(".partial");
    PathBuf::from(p)
}

#[cfg(feature = "rerun")]
fn bytemuck_f32(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}
