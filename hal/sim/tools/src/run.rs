//! One episode in the simulator: for the model, the runtime's episode
//! (`imagemanip_runtime::episode::run`) over the simulated arm and camera, with the
//! views and maps drawn (PNG) and recorded; for the oracle and random policies, view 1
//! and their action. The outcome by the spec's success, and what each stage took.

use crate::error::ToolError;
use crate::images;
use crate::model_policy::{absrel, pose, ModelPolicy};
use imagemanip_hal::executor::{self, Action};
use imagemanip_hal::model::kinematics::from_column_major;
pub use imagemanip_runtime::episode::NextView;
use imagemanip_runtime::episode::{self, Decided, EyeInHand, Seen, Shot, Watch, WatchError};
use imagemanip_runtime::geometry::Pose;
use imagemanip_runtime::input::Frame;
use imagemanip_runtime::pipeline::Pipeline;
use imagemanip_runtime::recording::{ArmSample, RecordedView, Recording};
use imagemanip_runtime::report::{Decision, StageMs};
use imagemanip_sim::camera::Capture;
use imagemanip_sim::episode::{EpisodeResult, EpisodeSpec, SimEpisode};
use imagemanip_sim::policy;
use imagemanip_sim::scene::Rng;
use imagemanip_sim::world::Trace;
use imagemanip_sim::Split;
use nalgebra::Isometry3;
use rand::SeedableRng;
use serde::Serialize;
use std::path::Path;
use std::time::{Duration, Instant};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyKind {
    /// Ground truth: the handle, the part's face and joint.
    Oracle,
    /// A random pixel on the object, a random approach in the surface's hemisphere.
    Random,
    /// The network through the runtime's pipeline.
    Model,
}

/// Where the model's geometry (lifting, candidates, fusion, the contact point) gets
/// its depth.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum DepthSource {
    /// The network's D1 and D2.
    Network,
    /// The simulator's ground truth of view 1 in place of D1 and D2 (the paper's
    /// "w/ depth GT" row).
    Truth,
}

/// The model's ablations: which next view, which depth.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct ModelOptions {
    pub next_view: NextView,
    pub depth: DepthSource,
}

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub category: &'static str,
    pub split: Split,
    pub task: &'static str,
    pub seed: u64,
    pub long: bool,
    pub policy: PolicyKind,
    /// The spec's verdict on the action, from the simulator.
    #[serde(flatten)]
    pub result: EpisodeResult,
    /// The model's decision (the runtime's episode).
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub decision: Option<Decision>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub absrel_d1: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub absrel_d2: Option<f64>,
    /// The camera's distance from the global view's pose when the approach began (m).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub approach_offset_m: Option<f64>,
    /// Building the scene (ms).
    pub setup_ms: f64,
    pub ms: StageMs,
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn view<'a>(c: &'a Capture) -> Result<RecordedView<'a>, ToolError> {
    Ok(RecordedView { rgb: &c.rgb, width: c.info.width, height: c.info.height, k: c.info.intrinsics, pose: pose(c)? })
}

/// The simulator's clock (s).
fn sim_time(e: &SimEpisode) -> f64 {
    e.world.borrow().sense().time.as_secs_f64()
}

/// The arm's trajectory as the world traced it; `t0`: the episode's start.
fn record_trace(rec: &mut Recording, trace: &Trace, t0: f64) -> Result<(), ToolError> {
    for s in &trace.samples {
        let t = s.time.as_secs_f64() - t0;
        rec.arm(&ArmSample { t, q: &s.q, o_t_ee: &s.O_T_EE, o_f_ext_hat_k: &s.O_F_ext_hat_K })?;
    }
    Ok(())
}

/// The simulated arm and wrist camera, as the runtime's episode drives them.
struct SimArm<'a> {
    e: SimEpisode,
    /// The newest view, and whether a camera motion has completed since.
    last: Option<Capture>,
    moved: bool,
    /// Views handed over (view1.png, view2.png).
    handed: u32,
    t0: f64,
    /// View 1's camera pose.
    cam1: Option<Isometry3<f64>>,
    /// Its `out` is where the views are saved too.
    watch: Sheet<'a>,
}

impl<'a> SimArm<'a> {
    /// The arm of episode `e` as it starts, its views going to `watch`.
    fn new(e: SimEpisode, watch: Sheet<'a>) -> Self {
        let t0 = sim_time(&e);
        Self { e, last: None, moved: false, handed: 0, t0, cam1: None, watch }
    }

    /// The next view into `last`: rendered after a completed camera motion, else the
    /// last one again (the camera has not moved); view N is saved as viewN.png.
    fn capture(&mut self) -> Result<(), ToolError> {
        if self.moved || self.last.is_none() {
            self.last = Some(self.e.capture()?);
            self.moved = false;
        }
        self.handed += 1;
        let c = self.last.as_ref().ok_or(ToolError::Episode("no view".into()))?;
        if self.handed == 1 {
            self.cam1 = Some(
                from_column_major(&c.info.o_t_cam)
                    .ok_or(ToolError::Episode("view 1's camera pose is not rigid".into()))?,
            );
        }
        if let Some(dir) = self.watch.out.filter(|_| self.handed <= 2) {
            let (w, h) = (c.info.width, c.info.height);
            images::rgb_png(&dir.join(format!("view{}.png", self.handed)), &c.rgb, w, h)?;
            if self.handed == 1 {
                images::labels_png(&dir.join("labels1.png"), &c.labels, w, h)?;
            }
        }
        Ok(())
    }
}

impl<'a> EyeInHand for SimArm<'a> {
    type Error = ToolError;
    /// The spec's verdict, and the camera's distance from view 1's pose as the approach
    /// began (m).
    type Outcome = (EpisodeResult, f64);
    type Watch = Sheet<'a>;
    type Refusal = imagemanip_sim::episode::SimEpisodeError;

    fn begin(&mut self) {}

    fn view<T>(&mut self, f: impl FnOnce(&Shot<'_>, &mut Sheet<'a>) -> T) -> Result<T, ToolError> {
        let now = sim_time(&self.e);
        self.capture()?;
        let c = self.last.as_ref().ok_or(ToolError::Episode("no view".into()))?;
        let w = c.info.width as usize;
        let frame = Frame::new(&c.rgb, w, c.info.height as usize, 3 * w)?;
        let (capture_ns, t) = ((now * 1e9) as u64, now - self.t0);
        let shot = Shot {
            frame,
            k: c.info.intrinsics,
            o_t_cam: pose(c)?,
            depth: Some(&c.depth),
            capture_ns,
            t,
            age: Duration::ZERO,
        };
        Ok(f(&shot, &mut self.watch))
    }

    fn move_camera(&mut self, o_t_cam: &Isometry3<f64>) -> Result<Result<(), Self::Refusal>, ToolError> {
        let r = self.e.move_camera(o_t_cam);
        self.moved |= r.is_ok();
        Ok(r)
    }

    fn execute(&mut self, a: &executor::Action) -> Result<(EpisodeResult, f64), ToolError> {
        let cam1 = self.cam1.ok_or(ToolError::Episode("no view 1".into()))?;
        let offset = (self.e.camera_pose().translation.vector - cam1.translation.vector).norm();
        Ok((self.e.execute(a)?.1, offset))
    }
}

/// What the simulator keeps of the model's episode: the depth error of D1 and D2
/// against the truth, the maps and the sheet (PNG), the recording.
#[derive(Default)]
struct Sheet<'a> {
    out: Option<&'a Path>,
    rec: Option<&'a mut Recording>,
    depth1: Vec<f32>,
    /// View 1 at the network's size and its maps, for the sheet.
    view1: Option<(image::RgbImage, [image::RgbImage; 2])>,
    absrel_d1: Option<f64>,
    absrel_d2: Option<f64>,
}

impl Watch for Sheet<'_> {
    fn prior(&mut self, s: &Seen) -> Result<(), WatchError> {
        self.depth1 = s.view1.depth.map(<[f32]>::to_vec).unwrap_or_default();
        self.absrel_d1 = absrel(s.pipe.depth1(), &self.depth1);
        if let Some(dir) = self.out {
            let base = network_sized(s.view1, s.pipe.input_hw()[1])?;
            let maps1 = maps(dir, "1", (s.pipe, s.pipe.depth1()), &base, s.prior.p1)?;
            self.view1 = Some((base, maps1));
        }
        if let Some(r) = self.rec.as_deref_mut() {
            episode::record_prior(r, s)?;
        }
        Ok(())
    }

    fn decided(&mut self, d: &mut Decided) -> Result<(), WatchError> {
        // D2 is a map of view 1 (fusion keeps view 1's tokens).
        d.pipe.map_depth2()?;
        self.absrel_d2 = absrel(d.pipe.depth2()?, &self.depth1);
        if let (Some(dir), Some((base1, maps1))) = (self.out, self.view1.take()) {
            let maps2 = maps(dir, "2", (d.pipe, d.pipe.depth2()?), &base1, d.action.pixel)?;
            let view2 = network_sized(d.view2, d.pipe.input_hw()[1])?;
            sheet(dir, *d.pose1, [base1, view2], maps1, maps2, d.action, &d.prior.k)?;
        }
        if let Some(r) = self.rec.as_deref_mut() {
            episode::record_decision(r, d)?;
        }
        Ok(())
    }
}

/// What an episode gives its report.
struct Ran {
    result: EpisodeResult,
    decision: Option<Decision>,
    absrel: (Option<f64>, Option<f64>),
    approach_offset_m: Option<f64>,
    ms: StageMs,
}

/// Run one episode. `out`: a folder for the views and maps (PNG); `rec`: a recording
/// for the viewer.
pub fn episode(
    spec: EpisodeSpec,
    kind: PolicyKind,
    opts: ModelOptions,
    model: Option<&mut ModelPolicy>,
    out: Option<&Path>,
    rec: Option<&mut Recording>,
) -> Result<Report, ToolError> {
    let t = Instant::now();
    let e = SimEpisode::new(spec)?;
    let setup_ms = ms(t);
    let mut rec = rec;
    if let Some(r) = rec.as_deref_mut() {
        // One episode per recording: episode 0 on its timeline.
        r.episode(0)?;
        // 100 Hz of the 1 kHz loop: the motion's shape, at a tenth of the samples.
        e.world.borrow_mut().trace = Some(Trace::every(10));
    }
    if let Some(dir) = out {
        std::fs::create_dir_all(dir).map_err(ToolError::at(dir))?;
    }
    let watch = Sheet { out, rec, ..Sheet::default() };
    let mut arm = SimArm::new(e, watch);
    let ran = match kind {
        PolicyKind::Model => {
            let m = model.ok_or(ToolError::Input("the model policy needs --weights".into()))?;
            if m.size != spec.image {
                return Err(ToolError::Input(format!(
                    "the camera renders {0}x{0}, the network takes {1}x{1}",
                    spec.image, m.size
                )));
            }
            model_episode(&mut arm, m.pipeline(spec.task)?, spec, opts)?
        }
        PolicyKind::Oracle | PolicyKind::Random => scripted_episode(&mut arm, kind, spec)?,
    };
    if let Some(r) = arm.watch.rec.as_deref_mut() {
        if let Some(trace) = arm.e.world.borrow_mut().trace.take() {
            record_trace(r, &trace, arm.t0)?;
        }
    }
    Ok(Report {
        category: spec.category.name(),
        split: spec.category.split(),
        task: spec.task.name(),
        seed: spec.seed,
        long: spec.long,
        policy: kind,
        result: ran.result,
        decision: ran.decision,
        absrel_d1: ran.absrel.0,
        absrel_d2: ran.absrel.1,
        approach_offset_m: ran.approach_offset_m,
        setup_ms,
        ms: ran.ms,
    })
}

fn episode_options(spec: EpisodeSpec, opts: ModelOptions) -> episode::Options {
    episode::Options {
        next_view: opts.next_view,
        true_depth: opts.depth == DepthSource::Truth,
        primitive: spec.task,
        long: spec.long,
        seed: spec.seed,
        view_seed: spec.seed ^ 0xAC7_10F,
    }
}

/// One next view's episode in [`every_next_view`].
#[derive(Clone, Debug, Serialize)]
pub struct NextViewOutcome {
    /// The candidate asked for; none: view 1 again.
    pub candidate: Option<usize>,
    /// Whether the arm reached it (an unreached candidate's episode is the none one's).
    pub reached: bool,
    #[serde(flatten)]
    pub result: EpisodeResult,
    pub absrel_d2: Option<f64>,
}

/// A scene's view 1 and prior, and the episode finished once per next view.
pub struct EveryNextView {
    /// The view scorer's input, a row per candidate, and its width.
    pub scorer_input: Vec<f32>,
    pub width: usize,
    /// The scorer's verdict per candidate.
    pub scores: Vec<f32>,
    pub absrel_d1: Option<f64>,
    /// Per candidate in order, then none.
    pub outcomes: Vec<NextViewOutcome>,
}

/// The runtime's episode on the simulated arm up to view 1's prior, then finished from
/// that state once per candidate and once with no next view (the physics, firmware and
/// executor restored before each): what each next view would have given this scene.
/// The view scorer's training data (`view_outcomes`).
pub fn every_next_view(spec: EpisodeSpec, pipe: &mut Pipeline) -> Result<EveryNextView, ToolError> {
    let mut arm = SimArm::new(SimEpisode::new(spec)?, Sheet::default());
    let options = episode_options(spec, ModelOptions { next_view: NextView::Selected, depth: DepthSource::Network });
    let failed = |e: episode::EpisodeError<ToolError>| ToolError::Episode(e.to_string());
    let seen = episode::perceive(&mut arm, pipe, &options).map_err(failed)?;
    let (rows, width) = pipe.scorer_input();
    let (scorer_input, scores) = (rows.to_vec(), pipe.candidates().iter().map(|c| c.score).collect::<Vec<_>>());
    let absrel_d1 = arm.watch.absrel_d1;
    let start = arm.e.snapshot();
    let mut outcomes = Vec::with_capacity(scores.len() + 1);
    for candidate in (0..scores.len()).map(Some).chain([None]) {
        arm.e.restore(&start);
        // View 1 is rendered again from the restored state: the camera has not moved.
        (arm.last, arm.moved, arm.handed) = (None, false, 1);
        let order: Vec<usize> = candidate.into_iter().collect();
        let ep = episode::act_from(&mut arm, pipe, &options, &seen, &order).map_err(failed)?;
        outcomes.push(NextViewOutcome {
            candidate,
            reached: ep.decision.view == candidate,
            result: ep.outcome.0,
            absrel_d2: arm.watch.absrel_d2,
        });
    }
    Ok(EveryNextView { scorer_input, width, scores, absrel_d1, outcomes })
}

/// The runtime's episode on the simulated arm.
fn model_episode(
    arm: &mut SimArm,
    pipe: &mut Pipeline,
    spec: EpisodeSpec,
    opts: ModelOptions,
) -> Result<Ran, ToolError> {
    let e = episode::run(arm, pipe, &episode_options(spec, opts)).map_err(|e| ToolError::Episode(e.to_string()))?;
    let (result, offset) = e.outcome;
    Ok(Ran {
        result,
        decision: Some(e.decision),
        absrel: (arm.watch.absrel_d1, arm.watch.absrel_d2),
        approach_offset_m: Some(offset),
        ms: e.ms,
    })
}

/// The oracle's or the random policy's action on view 1.
fn scripted_episode(arm: &mut SimArm, kind: PolicyKind, spec: EpisodeSpec) -> Result<Ran, ToolError> {
    let mut stage = StageMs::default();
    let t = Instant::now();
    let at = sim_time(&arm.e) - arm.t0;
    arm.capture()?;
    let view1 = arm.last.as_ref().ok_or(ToolError::Episode("no view".into()))?;
    if let Some(r) = arm.watch.rec.as_deref_mut() {
        r.at(at);
        r.view(1, &view(view1)?)?;
    }
    let action: Option<Action> = match kind {
        PolicyKind::Random => {
            policy::random(view1, spec.task, spec.long, &mut Rng::seed_from_u64(spec.seed ^ 0xAC7_10F))
        }
        _ => Some(policy::oracle(&arm.e.world.borrow().truth(), spec.task, spec.long)),
    };
    stage.capture_to_prior = ms(t);
    if let (Some(r), Some(a)) = (arm.watch.rec.as_deref_mut(), &action) {
        let label = format!("{kind:?} {}", spec.task.name()).to_lowercase();
        r.action(&a.contact, &a.rotation, &label)?;
    }
    let t = Instant::now();
    let result = match action {
        Some(a) => arm.e.execute(&a)?.1,
        None => EpisodeResult {
            success: false,
            displacement: 0.0,
            contact: false,
            steps: arm.e.steps,
            stop: "no action (nothing on the object to choose)".into(),
            robot_abort: false,
        },
    };
    stage.execute = ms(t);
    Ok(Ran { result, decision: None, absrel: (None, None), approach_offset_m: None, ms: stage })
}

/// D and A of view `n` as pictures (written as dN.png, aN.png), the chosen pixel marked.
/// Both are maps of view 1 (fusion keeps view 1's tokens): A is drawn over view 1 at the
/// network's size (`base1`).
fn maps(
    dir: &Path,
    n: &str,
    (pipe, depth): (&Pipeline, &[f32]),
    base1: &image::RgbImage,
    p: (usize, usize),
) -> Result<[image::RgbImage; 2], ToolError> {
    let [h, w] = pipe.input_hw();
    let d = imagemanip_runtime::viz::depth_image(depth, w, h, p);
    let a = imagemanip_runtime::viz::affordance_image(pipe.affordance(), base1, p);
    imagemanip_runtime::viz::save_png(&d, &dir.join(format!("d{n}.png")))?;
    imagemanip_runtime::viz::save_png(&a, &dir.join(format!("a{n}.png")))?;
    Ok([d, a])
}

/// A view at the network's size (square).
fn network_sized(view: &Shot, s: usize) -> Result<image::RgbImage, ToolError> {
    let (w, h) = (view.frame.width as u32, view.frame.height as u32);
    let base = image::RgbImage::from_raw(w, h, view.frame.packed_rgb())
        .ok_or(ToolError::Episode("a view of another size than its frame".into()))?;
    Ok(if w as usize == s {
        base
    } else {
        image::imageops::resize(&base, s as u32, s as u32, image::imageops::FilterType::Triangle)
    })
}

/// `sheet.png`: view 1, D1, A1 above view 2, D2, A2 (the views at the network's size),
/// with the action's contact and its approach axis (10 cm, projected into view 1 from
/// its pose `pose1`) drawn on A2.
fn sheet(
    dir: &Path,
    pose1: Pose,
    [view1, view2]: [image::RgbImage; 2],
    maps1: [image::RgbImage; 2],
    maps2: [image::RgbImage; 2],
    act: &imagemanip_runtime::pipeline::ChosenAction,
    k: &imagemanip_runtime::geometry::Intrinsics,
) -> Result<(), ToolError> {
    let [d1, a1] = maps1;
    let [d2, mut a2] = maps2;
    let cam1 = pose1.inverse();
    let pixel = |x: &nalgebra::Vector3<f64>| k.project(&cam1.transform_point(&(*x).into()).coords);
    let up: nalgebra::Vector3<f64> = act.rotation.column(2).into();
    imagemanip_runtime::viz::line(&mut a2, pixel(&act.point), pixel(&(act.point + 0.1 * up)), [255, 255, 255]);
    let rows = [vec![view1, d1, a1], vec![view2, d2, a2]];
    Ok(imagemanip_runtime::viz::save_png(&imagemanip_runtime::viz::sheet(&rows), &dir.join("sheet.png"))?)
}
