//! The two-view pipeline for the robot loop: `global_prior` (view 1), `candidates`,
//! `refine` (view 2 at the pose actually reached, token-wise fusion, the refined
//! prior), `act` (the contact point, the actor's proposals, the critic's choice).
//! Everything is allocated in `new`; the calls allocate nothing.

use crate::fusion::Fusion;
use crate::geometry::{self, Candidate, Intrinsics, Pose};
use crate::input::{Frame, Preprocess};
use crate::plan::{features_at, Stage, TwoViewPlan};
use crate::prior::{check_pose, GlobalPrior, Prior, PriorError};
use imagemanip_kernels::rotation_from_6d;
use nalgebra::{Matrix3, Vector3};

/// The chosen action: contact point and gripper rotation [forward, left, up] in the
/// world frame, and the critic's score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChosenAction {
    pub point: Vector3<f64>,
    pub rotation: Matrix3<f64>,
    pub score: f32,
    pub proposal: usize,
    /// The contact pixel p on A2.
    pub pixel: (usize, usize),
}

pub struct Pipeline {
    pub prior: Prior,
    pub fusion: Fusion,
    pre2: Preprocess,
    /// D2's map when computed (D1 stays in the plan's depth map).
    d2: Vec<f32>,
    pose1: Pose,
    pose2: Pose,
    /// View 1's intrinsics at the network's size.
    kn: Intrinsics,
    /// num_proposals, z_dim, network input width.
    dims: (usize, usize, usize),
    has_prior: bool,
    refined: bool,
    /// `d2` holds all of D2 (a known map, or `map_depth2` computed it); otherwise the
    /// decision computes D2 at its contact pixel only.
    d2_map: bool,
    /// The actor's or critic's first layer's shared part.
    shared: Vec<f32>,
    actor_h: Vec<f32>,
    six: Vec<f32>,
    /// The critic's own inputs per proposal: [up, forward].
    critic_in: Vec<f32>,
    critic_h: Vec<f32>,
    scores: Vec<f32>,
    z: Vec<f32>,
    /// P2 at the contact pixel.
    pix: Vec<f32>,
}

impl Pipeline {
    pub fn new(plan: TwoViewPlan, max_depth: f32) -> Self {
        let c = plan.model().config.clone();
        let (h, w) = (c.input_hw[0], c.input_hw[1]);
        let chans: Vec<usize> = plan.model().topology.fusion.iter().map(|f| f.channels).collect();
        let (n, f, ph) = (c.num_proposals, c.feature_dim(), c.policy_hidden);
        Self {
            fusion: Fusion::new(h, w, &c.fusion_strides, &chans, plan.pool().threads()),
            pre2: Preprocess::new(c.input_hw, c.mean, c.std),
            d2: vec![0.0; h * w],
            pose1: Pose::identity(),
            pose2: Pose::identity(),
            kn: Intrinsics { fx: 1.0, fy: 1.0, cx: 0.0, cy: 0.0 },
            dims: (n, c.z_dim, w),
            has_prior: false,
            refined: false,
            d2_map: false,
            shared: vec![0.0; ph],
            actor_h: vec![0.0; n * ph],
            six: vec![0.0; n * 6],
            critic_in: vec![0.0; n * 6],
            critic_h: vec![0.0; n * ph],
            scores: vec![0.0; n],
            z: vec![0.0; n * c.z_dim],
            pix: vec![0.0; f],
            prior: Prior::new(plan, max_depth),
        }
    }

    fn config(&self) -> &imagemanip_weights::Config {
        &self.prior.plan.model().config
    }

    /// View 1: D1, A1, p1, X1, n1 and the scored candidates.
    pub fn global_prior(&mut self, frame: &Frame<'_>, k: &Intrinsics, pose1: &Pose) -> Result<GlobalPrior, PriorError> {
        self.global_prior_with_depth(frame, k, pose1, None)
    }

    /// As `global_prior` with a known depth map for D1 (`Prior::global_prior_with_depth`).
    pub fn global_prior_with_depth(
        &mut self,
        frame: &Frame<'_>,
        k: &Intrinsics,
        pose1: &Pose,
        depth: Option<&[f32]>,
    ) -> Result<GlobalPrior, PriorError> {
        let g = self.prior.global_prior_with_depth(frame, k, pose1, depth)?;
        // View 1's levels stay in their slots (view 2's encoder has its own), and D1 in
        // the plan's depth map (D2's map has its own).
        self.pose1 = *pose1;
        self.kn = g.k;
        self.has_prior = true;
        self.refined = false;
        Ok(g)
    }

    pub fn candidates(&self) -> &[Candidate] {
        &self.prior.candidates
    }

    /// The view scorer's input after `global_prior`, a row per candidate, and the width.
    pub fn scorer_input(&self) -> (&[f32], usize) {
        self.prior.scorer_input()
    }

    /// The network's input size [h, w]: the size of D and A.
    pub fn input_hw(&self) -> [usize; 2] {
        self.pre2.hw()
    }

    /// View 2 (`frame`, intrinsics for its size, T_world_camera as measured): token-wise
    /// fusion with view 1 and the refined A2 (`affordance()`); D2 is computed where the
    /// action needs it, and over the map on request (`map_depth2`).
    pub fn refine(&mut self, frame: &Frame<'_>, k: &Intrinsics, pose2: &Pose) -> Result<(), PriorError> {
        self.refine_with_depth(frame, k, pose2, None)
    }

    /// As `refine`, with D2 replaced by a known depth map of view 1 at the network's
    /// size (the contact point is lifted with it).
    pub fn refine_with_depth(
        &mut self,
        frame: &Frame<'_>,
        k: &Intrinsics,
        pose2: &Pose,
        depth: Option<&[f32]>,
    ) -> Result<(), PriorError> {
        if !self.has_prior {
            return Err(PriorError::Input("refine needs a global prior first".into()));
        }
        check_pose(pose2)?;
        let mut input = self.prior.plan.take_input();
        let kn = self.pre2.run(frame, k, self.prior.plan.pool(), &mut input);
        self.prior.plan.put_input(input);
        let kn1 = self.kn;
        let off = |a: f64, b: f64| (a - b).abs() > 1e-9 * b.abs().max(1.0);
        if off(kn.fx, kn1.fx) || off(kn.fy, kn1.fy) || off(kn.cx, kn1.cx) || off(kn.cy, kn1.cy) {
            return Err(PriorError::Input(
                "view 2's intrinsics at network size differ from view 1's (one camera, one size)".into(),
            ));
        }
        let t21 = pose2.inverse() * self.pose1;
        let max_depth = self.prior.max_depth;
        self.fusion.project(self.prior.plan.depth(), max_depth, &kn, &t21, self.prior.plan.pool());
        let min_votes = self.config().fusion_min_votes;
        let plan = &mut self.prior.plan;
        let levels = plan.model().topology.fusion.len();
        for li in 0..levels {
            self.fusion.match_level(li, plan.model().topology.fusion[li].stride, min_votes, plan.pool());
        }
        plan.run_stage(Stage::Encoder2)?;
        // Fuse view 2's coarse levels in place; Decoder2 reads view 1's fine levels.
        for li in 0..levels {
            let f = plan.model().topology.fusion[li];
            let mut t = plan.take_level2(f.level);
            let r = self.fusion.fuse(
                li,
                &plan.kernels(),
                plan.pool(),
                plan.model().conv(f.conv),
                plan.level(f.level),
                &mut t,
            );
            plan.put_level2(f.level, t);
            r?;
        }
        plan.run_stage(Stage::Decoder2)?;
        plan.run_stage(Stage::Affordance2)?;
        self.d2_map = false;
        if let Some(d) = depth {
            crate::prior::overwrite_depth(&mut self.d2, d)?;
            self.d2_map = true;
        }
        self.pose2 = *pose2;
        self.refined = true;
        Ok(())
    }

    /// D1 after `global_prior` (the known map where one was given).
    pub fn depth1(&self) -> &[f32] {
        self.prior.plan.depth()
    }

    /// Compute D2 over the map after `refine` (once; nothing to do where a known map
    /// was given). The decision itself needs D2 at one pixel, so `refine` leaves it.
    pub fn map_depth2(&mut self) -> Result<(), PriorError> {
        if !self.refined {
            return Err(PriorError::Input("D2 needs refine first".into()));
        }
        if !self.d2_map {
            self.prior.plan.depth2_map(&mut self.d2)?;
            self.d2_map = true;
        }
        Ok(())
    }

    /// D2 over the map, once `map_depth2` computed it.
    pub fn depth2(&self) -> Result<&[f32], PriorError> {
        if !(self.refined && self.d2_map) {
            return Err(PriorError::Input("D2's map is computed by map_depth2 after refine".into()));
        }
        Ok(&self.d2)
    }

    /// A1 after `global_prior`, A2 after `refine`.
    pub fn affordance(&self) -> &[f32] {
        self.prior.plan.affordance()
    }

    /// p = argmax of A2 over pixels of valid D2, and D2 there. A2's best pixel is that
    /// argmax wherever its D2 is valid (no earlier pixel ties it), so D2 is computed at
    /// that pixel; where it is not, over the map. A non-finite D2 read is a trip, as D1's.
    fn contact_pixel(&mut self) -> Result<((usize, usize), f32), PriorError> {
        let (w, max_depth) = (self.dims.2, self.prior.max_depth);
        let plan = &self.prior.plan;
        crate::prior::finite_map("affordance map A2", plan.affordance())?;
        if !self.d2_map {
            let (v, u) = geometry::argmax(plan.affordance(), w).ok_or(PriorError::NoValidPixel(max_depth))?;
            let d = plan.depth2_at(v, u)?;
            crate::prior::finite_map("depth map D2", &[d])?;
            if geometry::valid_depth(d, max_depth) {
                return Ok(((v, u), d));
            }
            plan.depth2_map(&mut self.d2)?;
            crate::prior::finite_map("depth map D2", &self.d2)?;
            self.d2_map = true;
        }
        let (d2, a2) = (&self.d2, plan.affordance());
        let (v, u) = geometry::argmax_valid(a2, d2, w, max_depth).ok_or(PriorError::NoValidPixel(max_depth))?;
        Ok(((v, u), d2[v * w + u]))
    }

    /// The action from the refined prior, with the actor's noise `z` given
    /// (num_proposals x z_dim, row-major).
    pub fn act_with(&mut self, z: &[f32]) -> Result<ChosenAction, PriorError> {
        if !self.refined {
            return Err(PriorError::Input("act needs refine first".into()));
        }
        let (n, zd, _) = self.dims;
        if z.len() != n * zd || !z.iter().all(|v| v.is_finite()) {
            return Err(PriorError::Input(format!("z has {} values, expected {n} x {zd} finite", z.len())));
        }
        let ((v, u), d) = self.contact_pixel()?;
        let plan = &self.prior.plan;
        let xc = self.kn.unproject(v, u, d as f64);
        let point = self.pose1.rotation.matrix() * xc + self.pose1.translation.vector;
        features_at(plan.features2(), v, u, &mut self.pix);
        let k = plan.kernels();
        let m = plan.model();
        let ((a0, a2l), (c0, c2)) = (&m.actor, &m.critic);
        // The actor's and critic's rows are [f; their own]: f's product once a call.
        let ph = a0.out_features();
        k.split_linear(a0, &self.pix, z, zd, n, &mut self.shared, &mut self.actor_h, ph)?;
        k.linear(a2l, &self.actor_h, ph, n, &mut self.six, 6)?;
        for i in 0..n {
            let s6 = &self.six[i * 6..(i + 1) * 6];
            let [fwd, _, up] = rotation_from_6d([s6[0], s6[1], s6[2]], [s6[3], s6[4], s6[5]])
                .map_err(|e| PriorError::Input(format!("proposal {i}: {e}")))?;
            let row = &mut self.critic_in[i * 6..(i + 1) * 6];
            row[..3].copy_from_slice(&up);
            row[3..].copy_from_slice(&fwd);
        }
        k.split_linear(c0, &self.pix, &self.critic_in, 6, n, &mut self.shared, &mut self.critic_h, c0.out_features())?;
        k.linear(c2, &self.critic_h, c0.out_features(), n, &mut self.scores, 1)?;
        let best = (0..n).fold(0, |b, i| if self.scores[i] > self.scores[b] { i } else { b });
        let s6 = &self.six[best * 6..(best + 1) * 6];
        let [fwd, left, up] = rotation_from_6d([s6[0], s6[1], s6[2]], [s6[3], s6[4], s6[5]])
            .map_err(|e| PriorError::Input(e.to_string()))?;
        let col = |a: [f32; 3]| Vector3::new(a[0] as f64, a[1] as f64, a[2] as f64);
        // The orientation is in view 2's camera frame.
        let rotation = self.pose2.rotation.matrix() * Matrix3::from_columns(&[col(fwd), col(left), col(up)]);
        Ok(ChosenAction { point, rotation, score: self.scores[best], proposal: best, pixel: (v, u) })
    }

    /// The action with the actor's noise drawn from N(0, I) by a generator seeded with
    /// `seed` (SplitMix64, Box-Muller: reproducible across machines).
    pub fn act(&mut self, seed: u64) -> Result<ChosenAction, PriorError> {
        let mut r = imagemanip_weights::init::SplitMix::new(seed);
        let mut z = std::mem::take(&mut self.z);
        z.iter_mut().for_each(|v| *v = r.normal() as f32);
        let a = self.act_with(&z);
        self.z = z;
        a
    }

    /// The critic's score of every proposal of the last `act`.
    pub fn proposal_scores(&self) -> &[f32] {
        &self.scores
    }
    /// The actor's 6-D outputs of the last `act`.
    pub fn proposals(&self) -> &[f32] {
        &self.six
    }
}
