//! The global visual prior and the next-view candidates (spec sections "Global visual
//! prior" and "Next-view candidates and scorer"): view 1 through the network, the
//! best valid pixel of A1, its 3D point and normal, the candidates around it and the
//! scorer's verdict on each. Buffers are sized at construction: a call allocates
//! nothing.

use crate::geometry::{self, Candidate, Intrinsics, Pose};
use crate::input::{Frame, Preprocess};
use crate::plan::{features_at, TwoViewPlan};
use imagemanip_weights::topology::ENCODER_CHANNELS;
use nalgebra::Vector3;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PriorError {
    #[error("no valid pixel: every depth is non-finite or beyond {0} m")]
    NoValidPixel(f32),
    #[error("degenerate surface at the contact pixel ({0}, {1}): no normal")]
    DegenerateNormal(usize, usize),
    #[error("camera pose is not a rigid transform: {0}")]
    BadPose(String),
    #[error("{0}")]
    Input(String),
    #[error("kernel: {0}")]
    Kernel(#[from] imagemanip_kernels::KernelError),
    /// NaN or Inf in a map the network produced (the SIMD math propagates them): the map
    /// is not read, so no argmax of a broken map becomes a confident contact.
    #[error("the network's {map} has {count} non-finite values of {total}: not used")]
    NonFinite { map: &'static str, count: usize, total: usize },
}

/// A map the pipeline reads, refused if any value is NaN or Inf (depth beyond range is
/// an invalid pixel; a non-finite one is a broken network).
pub fn finite_map(map: &'static str, values: &[f32]) -> Result<(), PriorError> {
    let count = values.iter().filter(|v| !v.is_finite()).count();
    if count > 0 {
        return Err(PriorError::NonFinite { map, count, total: values.len() });
    }
    Ok(())
}

/// What view 1 says (world frame unless named otherwise).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GlobalPrior {
    /// Best valid pixel of A1 (row, column).
    pub p1: (usize, usize),
    pub x1_camera: Vector3<f64>,
    pub x1: Vector3<f64>,
    pub n1: Vector3<f64>,
    /// Intrinsics at the network's input size.
    pub k: Intrinsics,
    /// Index of the best-scoring candidate.
    pub best: usize,
}

pub struct Prior {
    pub plan: TwoViewPlan,
    pre: Preprocess,
    pub max_depth: f32,
    s32_mean: Vec<f32>,
    /// P1 at p1.
    pix: Vec<f32>,
    scorer_in: Vec<f32>,
    /// The first layer's shared part (the view's features' product).
    shared: Vec<f32>,
    h1: Vec<f32>,
    h2: Vec<f32>,
    scores: Vec<f32>,
    pub candidates: Vec<Candidate>,
}

/// Checks a camera pose (world from camera): finite, and its rotation block a rotation.
/// `Pose`'s fields are public, so one built by hand is checked where it enters.
pub fn check_pose(p: &Pose) -> Result<(), PriorError> {
    let r = p.rotation.matrix();
    let orth = (r.transpose() * r - nalgebra::Matrix3::identity()).norm();
    let finite = r.iter().chain(p.translation.vector.iter()).all(|v| v.is_finite());
    if !finite || orth > 1e-6 || (r.determinant() - 1.0).abs() > 1e-6 {
        return Err(PriorError::BadPose(format!("{}", p.to_homogeneous())));
    }
    Ok(())
}

impl Prior {
    pub fn new(plan: TwoViewPlan, max_depth: f32) -> Self {
        let c = plan.model().config.clone();
        let n = c.view_grid.cells[0] * c.view_grid.cells[1];
        let width = plan.model().view_scorer.0.in_features();
        // The contract fixes this width; the scorer's row layout in `score` follows it.
        debug_assert_eq!(width, ENCODER_CHANNELS[4] + c.feature_dim() + 8);
        Self {
            pre: Preprocess::new(c.input_hw, c.mean, c.std),
            max_depth,
            s32_mean: vec![0.0; ENCODER_CHANNELS[4]],
            pix: vec![0.0; c.feature_dim()],
            scorer_in: vec![0.0; n * width],
            shared: vec![0.0; c.policy_hidden],
            h1: vec![0.0; n * c.policy_hidden],
            h2: vec![0.0; n * (c.policy_hidden / 2)],
            scores: vec![0.0; n],
            candidates: Vec::with_capacity(n),
            plan,
        }
    }

    /// View 1 (`frame`, its intrinsics `k`, camera pose `pose1` = T_world_camera).
    pub fn global_prior(&mut self, frame: &Frame<'_>, k: &Intrinsics, pose1: &Pose) -> Result<GlobalPrior, PriorError> {
        self.global_prior_with_depth(frame, k, pose1, None)
    }

    /// As `global_prior`, with D1 replaced by a known depth map at the network's size
    /// (the paper's "w/ depth GT" ablation); `None` keeps the network's D1.
    pub fn global_prior_with_depth(
        &mut self,
        frame: &Frame<'_>,
        k: &Intrinsics,
        pose1: &Pose,
        depth: Option<&[f32]>,
    ) -> Result<GlobalPrior, PriorError> {
        check_pose(pose1)?;
        let mut input = self.plan.take_input();
        let kn = self.pre.run(frame, k, self.plan.pool(), &mut input);
        self.plan.put_input(input);
        self.plan.forward()?;
        if let Some(d) = depth {
            overwrite_depth(self.plan.depth_mut(), d)?;
        }
        let c = &self.plan.model().config;
        let (h, w) = (c.input_hw[0], c.input_hw[1]);
        let (d1, a1) = (self.plan.depth(), self.plan.affordance());
        finite_map("affordance map A1", a1)?;
        if depth.is_none() {
            finite_map("depth map D1", d1)?;
        }
        let (v, u) =
            geometry::argmax_valid(a1, d1, w, self.max_depth).ok_or(PriorError::NoValidPixel(self.max_depth))?;
        let x1c = kn.unproject(v, u, d1[v * w + u] as f64);
        let n1c = geometry::normal_at(d1, w, h, &kn, v, u).ok_or(PriorError::DegenerateNormal(v, u))?;
        let r1 = *pose1.rotation.matrix();
        let t1: Vector3<f64> = pose1.translation.vector;
        let (x1, n1) = (r1 * x1c + t1, r1 * n1c);
        geometry::candidates(&x1, &n1, &r1, &c.view_grid, &mut self.candidates);
        self.score(v, u)?;
        let best =
            (0..self.candidates.len())
                .fold(0, |b, i| if self.candidates[i].score > self.candidates[b].score { i } else { b });
        Ok(GlobalPrior { p1: (v, u), x1_camera: x1c, x1, n1, k: kn, best })
    }

    /// The view scorer's input after a prior, a row per candidate (the scorer's
    /// training data is made of it: `imagemanip-sim view-outcomes`).
    pub fn scorer_input(&self) -> (&[f32], usize) {
        let width = self.plan.model().view_scorer.0.in_features();
        (&self.scorer_in[..self.candidates.len() * width], width)
    }

    /// Scorer input per candidate: [mean over s32, P1 at p1, e_c], the widths the
    /// topology gives its first layer.
    fn score(&mut self, v: usize, u: usize) -> Result<(), PriorError> {
        let k = self.plan.kernels();
        k.global_avg_pool(self.plan.pool(), self.plan.level(4).view(), &mut self.s32_mean)?;
        features_at(self.plan.features(), v, u, &mut self.pix);
        let m = self.plan.model();
        let (l0, [l2, l4]) = &m.view_scorer;
        let width = l0.in_features();
        let (s, f) = (self.s32_mean.len(), self.pix.len());
        for (i, cand) in self.candidates.iter().enumerate() {
            let row = &mut self.scorer_in[i * width..(i + 1) * width];
            let (s32, rest) = row.split_at_mut(s);
            let (pix, encoding) = rest.split_at_mut(f);
            s32.copy_from_slice(&self.s32_mean);
            pix.copy_from_slice(&self.pix);
            for (e, c) in encoding.iter_mut().zip(&cand.encoding) {
                *e = *c as f32;
            }
        }
        let n = self.candidates.len();
        // Every row starts with the same features: their product once (bit for bit the
        // whole layer's), then each candidate's encoding.
        let (features, encodings) = self.scorer_in.split_at(l0.shared_features());
        let h1 = &mut self.h1[..n * l0.out_features()];
        k.split_linear(l0, features, encodings, width, n, &mut self.shared, h1, l0.out_features())?;
        k.linear(l2, &self.h1, l0.out_features(), n, &mut self.h2, l2.out_features())?;
        k.linear(l4, &self.h2, l2.out_features(), n, &mut self.scores, 1)?;
        for (cand, s) in self.candidates.iter_mut().zip(&self.scores) {
            cand.score = *s;
        }
        Ok(())
    }
}

/// Write a known depth map over the network's (same size; 0 or non-finite = no depth,
/// stored as infinity so that the pixel is not valid).
pub fn overwrite_depth(dst: &mut [f32], src: &[f32]) -> Result<(), PriorError> {
    if src.len() != dst.len() {
        return Err(PriorError::Input(format!(
            "the given depth map has {} pixels, the network's has {}",
            src.len(),
            dst.len()
        )));
    }
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = if s.is_finite() && s > 0.0 { s } else { f32::INFINITY };
    }
    Ok(())
}
