//! The paper's episode, once, over any eye-in-hand robot: view 1 and its prior, the
//! next view (the scorer's best candidate the arm reaches, a random one, or none: view 1
//! again), view 2, refine and act, the camera back to view 1's pose, the action.
//! `imagemanip run` runs it over the processes, `imagemanip-sim episode/eval` over the
//! simulator; what each does besides (publish the decision, draw the sheet, record) it
//! does in its [`Watch`].

use crate::geometry::{to_isometry, Intrinsics, Pose};
use crate::input::Frame;
use crate::pipeline::{ChosenAction, Pipeline};
use crate::prior::{GlobalPrior, PriorError};
use crate::recording::{RecordedView, Recording, RecordingError};
use crate::report::{Decision, StageMs};
use imagemanip_hal::executor::{self, Primitive};
use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use std::time::{Duration, Instant};

/// A view as the robot hands it over: valid for the call it is handed to (the pixels
/// may be in shared memory).
pub struct Shot<'a> {
    pub frame: Frame<'a>,
    /// At the frame's own size.
    pub k: Intrinsics,
    /// O_T_cam when captured.
    pub o_t_cam: Pose,
    /// The view's true depth (m), where the robot knows it (the simulator).
    pub depth: Option<&'a [f32]>,
    /// When it was captured, on the robot's clock (ns).
    pub capture_ns: u64,
    /// Seconds since the episode began, on the robot's clock.
    pub t: f64,
    /// How old the view was when handed over.
    pub age: Duration,
}

/// What the episode needs of the robot: views, camera motions, the action.
pub trait EyeInHand {
    /// What ends the episode early: a silent or dead peer, a safe stop, a signal.
    type Error: std::fmt::Display + std::fmt::Debug;
    /// How the action went, in the robot's words.
    type Outcome;
    type Watch: Watch;
    /// Why the arm refused or failed a camera motion (the episode goes on).
    type Refusal: std::fmt::Display;

    /// A new episode: its time 0.
    fn begin(&mut self);
    /// Hand `f` a view captured after the last camera motion the robot completed (or
    /// after `begin`), and the watch.
    fn view<T>(&mut self, f: impl FnOnce(&Shot<'_>, &mut Self::Watch) -> T) -> Result<T, Self::Error>;
    /// `Ok(Err(why))`: the arm refused or failed the motion, and the episode goes on.
    fn move_camera(&mut self, o_t_cam: &Isometry3<f64>) -> Result<Result<(), Self::Refusal>, Self::Error>;
    fn execute(&mut self, action: &executor::Action) -> Result<Self::Outcome, Self::Error>;
}

/// View 1's prior, as the watch sees it.
pub struct Seen<'a> {
    pub view1: &'a Shot<'a>,
    pub pipe: &'a Pipeline,
    pub prior: &'a GlobalPrior,
}

/// The decision, as the watch sees it (before the arm moves back).
pub struct Decided<'a> {
    pub view2: &'a Shot<'a>,
    /// Mutable: D2's map is computed when a watcher asks for it (`Pipeline::map_depth2`).
    pub pipe: &'a mut Pipeline,
    pub prior: &'a GlobalPrior,
    pub action: &'a ChosenAction,
    /// The candidate taken; none when view 2 is view 1 again.
    pub view: Option<usize>,
    pub pose1: &'a Pose,
}

pub type WatchError = Box<dyn std::error::Error + Send + Sync>;

/// Whoever watches an episode: the decision's publisher, a recording, the sheet.
pub trait Watch {
    fn prior(&mut self, _s: &Seen) -> Result<(), WatchError> {
        Ok(())
    }
    fn decided(&mut self, _d: &mut Decided) -> Result<(), WatchError> {
        Ok(())
    }
}

/// Which second view the episode takes (the ablations of the paper's Table I).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum NextView {
    /// The view scorer's best reachable candidate.
    Selected,
    /// A random reachable candidate.
    Random,
    /// None: view 1 again (the global view only).
    None,
}

pub struct Options {
    pub next_view: NextView,
    /// The robot's true depth of view 1 in place of D1 and D2 (the paper's "w/ depth
    /// GT" row).
    pub true_depth: bool,
    pub primitive: Primitive,
    pub long: bool,
    /// The actor's noise.
    pub seed: u64,
    /// The order of the candidates for `NextView::Random`.
    pub view_seed: u64,
}

/// An episode run through.
pub struct Episode<O> {
    pub decision: Decision,
    pub outcome: O,
    pub ms: StageMs,
}

#[derive(Debug, thiserror::Error)]
pub enum EpisodeError<E: std::fmt::Display> {
    #[error("{0}")]
    Robot(E),
    #[error("view {view}: {source}")]
    Pipeline { view: u8, source: PriorError },
    #[error("the true depth was asked for and the robot has none")]
    NoTrueDepth,
    #[error("{0}")]
    Watch(WatchError),
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn camera_pose(rotation: &nalgebra::Matrix3<f64>, centre: &Vector3<f64>) -> Isometry3<f64> {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*rotation));
    Isometry3::from_parts(Translation3::from(*centre), q)
}

/// Run one episode.
pub fn run<R: EyeInHand>(
    robot: &mut R,
    pipe: &mut Pipeline,
    o: &Options,
) -> Result<Episode<R::Outcome>, EpisodeError<R::Error>> {
    let mut seen = perceive(robot, pipe, o)?;
    let t = Instant::now();
    let order = candidate_order(pipe, o.next_view, o.view_seed);
    seen.stage.view_selection = ms(t);
    act_from(robot, pipe, o, &seen, &order)
}

/// What the episode knows after view 1.
pub struct Perceived {
    pub prior: GlobalPrior,
    /// View 1's camera pose.
    pub pose1: Pose,
    /// View 1's true depth, when the options ask for it.
    depth1: Option<Vec<f32>>,
    stage: StageMs,
}

/// The episode up to view 1's prior: the first half of [`run`].
pub fn perceive<R: EyeInHand>(
    robot: &mut R,
    pipe: &mut Pipeline,
    o: &Options,
) -> Result<Perceived, EpisodeError<R::Error>> {
    use EpisodeError::{Pipeline as Net, Robot};
    robot.begin();
    let mut stage = StageMs::default();
    let t = Instant::now();
    let (prior, pose1, depth1) = robot
        .view(|shot, watch| {
            let handed = Instant::now();
            let depth = if o.true_depth { Some(shot.depth.ok_or(EpisodeError::NoTrueDepth)?) } else { None };
            let g = pipe
                .global_prior_with_depth(&shot.frame, &shot.k, &shot.o_t_cam, depth)
                .map_err(|source| Net { view: 1, source })?;
            stage.capture_to_prior = ms(t);
            stage.frame_age_at_prior = (shot.age + handed.elapsed()).as_secs_f64() * 1e3;
            watch.prior(&Seen { view1: shot, pipe, prior: &g }).map_err(EpisodeError::Watch)?;
            Ok((g, shot.o_t_cam, depth.map(<[f32]>::to_vec)))
        })
        .map_err(Robot)??;
    Ok(Perceived { prior, pose1, depth1, stage })
}

/// The episode from view 1's prior on: the first candidate of `order` the arm reaches
/// (none reached, or `order` empty: view 1 again), view 2, refine and act, back to view
/// 1's pose, the action. The second half of [`run`]; called again after the robot is
/// put back as it was at `seen`, it tries another next view from the same prior.
pub fn act_from<R: EyeInHand>(
    robot: &mut R,
    pipe: &mut Pipeline,
    o: &Options,
    seen: &Perceived,
    order: &[usize],
) -> Result<Episode<R::Outcome>, EpisodeError<R::Error>> {
    use EpisodeError::{Pipeline as Net, Robot};
    let (prior, pose1) = (&seen.prior, seen.pose1);
    let mut stage = seen.stage.clone();
    let t = Instant::now();
    let (view, refused_views) = move_to_first_reachable(robot, pipe, order).map_err(Robot)?;
    stage.camera_move = ms(t);
    let t = Instant::now();
    let action = robot
        .view(|shot, watch| {
            let handed = Instant::now();
            pipe.refine_with_depth(&shot.frame, &shot.k, &shot.o_t_cam, seen.depth1.as_deref())
                .map_err(|source| Net { view: 2, source })?;
            let act = pipe.act(o.seed).map_err(|source| Net { view: 2, source })?;
            stage.decision_latency = (shot.age + handed.elapsed()).as_secs_f64() * 1e3;
            stage.refine_act = ms(t);
            let mut d = Decided { view2: shot, pipe, prior, action: &act, view, pose1: &pose1 };
            watch.decided(&mut d).map_err(EpisodeError::Watch)?;
            Ok(act)
        })
        .map_err(Robot)??;
    // The approach starts from the global view's pose whatever the second view was:
    // from a close-up pose it can sweep the arm into the object. A failed move back
    // leaves the approach to start where the arm is.
    let mut retreat_error = None;
    if view.is_some() {
        let t = Instant::now();
        let cam1 =
            to_isometry(&pose1).ok_or_else(|| Net { view: 1, source: PriorError::BadPose(format!("{pose1}")) })?;
        retreat_error = robot.move_camera(&cam1).map_err(Robot)?.err().map(|e| e.to_string());
        stage.retreat = ms(t);
    }
    let t = Instant::now();
    let a = executor::Action { contact: action.point, rotation: action.rotation, primitive: o.primitive, long: o.long };
    let outcome = robot.execute(&a).map_err(Robot)?;
    stage.execute = ms(t);
    let up: Vector3<f64> = action.rotation.column(2).into();
    let decision = Decision {
        view,
        p1: [prior.p1.0, prior.p1.1],
        pixel: [action.pixel.0, action.pixel.1],
        point: action.point.into(),
        up: up.into(),
        score: action.score,
        refused_views,
        retreat_error,
    };
    Ok(Episode { decision, outcome, ms: stage })
}

/// The candidates in the order they are tried.
pub fn candidate_order(pipe: &Pipeline, next: NextView, seed: u64) -> Vec<usize> {
    let c = pipe.candidates();
    let mut order: Vec<usize> = (0..c.len()).collect();
    match next {
        NextView::Selected => order.sort_by(|&a, &b| c[b].score.total_cmp(&c[a].score)),
        NextView::Random => {
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
            for i in (1..order.len()).rev() {
                order.swap(i, rng.random_range(0..=i));
            }
        }
        NextView::None => order.clear(),
    }
    order
}

/// The first candidate of `order` the arm reaches, and why the ones before it failed.
fn move_to_first_reachable<R: EyeInHand>(
    robot: &mut R,
    pipe: &Pipeline,
    order: &[usize],
) -> Result<(Option<usize>, Vec<String>), R::Error> {
    let mut refused = Vec::new();
    for &i in order {
        let c = pipe.candidates()[i];
        match robot.move_camera(&camera_pose(&c.rotation, &c.centre))? {
            Ok(()) => return Ok((Some(i), refused)),
            Err(why) => refused.push(format!("candidate {i}: {why}")),
        }
    }
    Ok((None, refused))
}

/// The view as the recording takes it (its pixels packed).
fn recorded<'a>(s: &Shot, rgb: &'a [u8]) -> RecordedView<'a> {
    RecordedView { rgb, width: s.frame.width as u32, height: s.frame.height as u32, k: s.k, pose: s.o_t_cam }
}

/// View 1, D1, A1 and the prior's contact, into a recording.
pub fn record_prior(r: &mut Recording, s: &Seen) -> Result<(), RecordingError> {
    let v = s.view1;
    r.at(v.t);
    r.view(1, &recorded(v, &v.frame.packed_rgb()))?;
    r.maps(1, s.pipe.input_hw(), s.pipe.depth1(), s.pipe.affordance(), s.prior.p1)?;
    r.prior(s.prior)
}

/// The candidates, view 2, D2, A2 lifted to 3D, and the action, into a recording.
pub fn record_decision(r: &mut Recording, d: &mut Decided) -> Result<(), RecordingError> {
    d.pipe.map_depth2().map_err(RecordingError::Depth2)?;
    let pipe = &*d.pipe;
    let (depth, affordance) = (pipe.depth2().map_err(RecordingError::Depth2)?, pipe.affordance());
    let (hw, act) = (pipe.input_hw(), d.action);
    r.at(d.view2.t);
    r.candidates(pipe.candidates(), &d.prior.k, hw, d.view)?;
    r.view(2, &recorded(d.view2, &d.view2.frame.packed_rgb()))?;
    r.maps(2, hw, depth, affordance, act.pixel)?;
    // D2 is a map of view 1 (fusion keeps view 1's tokens).
    r.fused_depth(depth, affordance, hw, &d.prior.k, d.pose1)?;
    r.action(&act.point, &act.rotation, &format!("critic {:.3}", act.score))
}
