//! `imagemanip run`: the runtime process. Per episode: the global view from
//! `camera/frames` (used in shared memory, no copy), the prior and the next-view
//! candidates, a MoveCamera goal for the best the arm accepts (none: view 1 again, as
//! the evaluation does), the second view, refine and act (the decision, published on
//! `runtime/decisions`), a MoveCamera goal back to the global view's pose, an Execute
//! goal; one JSON line per episode with what each stage took. A camera silent past its
//! deadline makes the runtime send STOP (the arm safe-stops) and end the episode as
//! failed; its heartbeat lets the arm notice when the runtime itself dies.

use crate::run_error::{Dropped, During, RunError, StopAnswer, StopCause};
use clap::Args;
use imagemanip_hal::executor::{self, Primitive};
use imagemanip_hal::model::kinematics::{rotation_to_column_major, to_column_major};
use imagemanip_kernels::Isa;
use imagemanip_link::config::DeployConfig;
use imagemanip_link::messages::{self, *};
use imagemanip_link::services::{Receiver, Sender, DECISIONS, GOALS, HEARTBEAT, STATE, STATUS};
use imagemanip_link::{LinkError, Links, Wait};
use imagemanip_runtime::episode::{self, Decided, EyeInHand, NextView, Seen, Shot, Watch, WatchError};
use imagemanip_runtime::geometry::{pose_from_column_major, Intrinsics, Pose};
use imagemanip_runtime::input::Frame;
use imagemanip_runtime::pipeline::Pipeline;
use imagemanip_runtime::plan::TwoViewPlan;
use imagemanip_runtime::recording::{ArmSample, Recording, RecordingError};
use imagemanip_runtime::report::{ArmOutcome, EpisodeReport};
use imagemanip_weights::PrimitiveWeights;
use nalgebra::Isometry3;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct RunArgs {
    /// The deployed processes' TOML file (default: the bundled one, against the simulator).
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long)]
    prefix: Option<String>,
    /// Episodes to run (each: two views, one action).
    #[arg(long, default_value_t = 1, value_parser = imagemanip_runtime::cli::between::<u64>(1, 1_000_000))]
    episodes: u64,
    /// Push or pull: the weights file serving it is the one loaded.
    #[arg(long, value_enum, default_value = "pull")]
    task: Primitive,
    /// The weights, one file per primitive (repeat the option); default: the config's
    /// `runtime.weights`.
    #[arg(long, value_name = "FILE")]
    weights: Vec<PathBuf>,
    #[arg(long)]
    long: bool,
    /// Before the first episode, clear a standing reflex of the arm (a RECOVER goal):
    /// after a reflex the arm refuses motions until someone decides this.
    #[arg(long)]
    recover: bool,
    /// Record every episode for the Rerun viewer (views, maps, candidates, action, the
    /// arm's trajectory); needs a build with `--features rerun`.
    #[arg(long, value_name = "FILE.rrd")]
    rerun: Option<PathBuf>,
}

/// What watches the runtime's episodes: the decision's subscribers and the recording.
struct Published {
    decisions: Sender<messages::DecisionMsg>,
    /// `--rerun`.
    recording: Option<Recording>,
}

impl Published {
    /// Log to the recording; a recording that fails is closed with a warning, and the
    /// robot goes on (it is for people looking at the run, not for the robot).
    fn record(&mut self, f: impl FnOnce(&mut Recording) -> Result<(), RecordingError>) {
        if let Some(r) = self.recording.as_mut() {
            if let Err(e) = f(r) {
                eprintln!("imagemanip run: warning: recording ended: {e}");
                self.recording = None;
            }
        }
    }
}

impl Watch for Published {
    fn prior(&mut self, s: &Seen) -> Result<(), WatchError> {
        self.record(|r| episode::record_prior(r, s));
        Ok(())
    }

    /// The decision goes out first: the robot does not wait for the recording.
    fn decided(&mut self, d: &mut Decided) -> Result<(), WatchError> {
        let (act, pipe) = (d.action, &*d.pipe);
        let mut scores = [0.0f32; 9];
        for (s, c) in scores.iter_mut().zip(pipe.candidates()) {
            *s = c.score;
        }
        let decided_ns = now_ns();
        let _ = self.decisions.send(messages::DecisionMsg {
            layout: LAYOUT,
            chosen_view: d.view.map_or(NO_VIEW, |v| v as u32),
            frame_sequence: 0,
            capture_ns: d.view2.capture_ns,
            decided_ns,
            candidate_scores: scores,
            action_score: act.score,
            contact_pixel: [act.pixel.0 as u32, act.pixel.1 as u32],
            contact: act.point.into(),
            rotation: rotation_to_column_major(&act.rotation),
        });
        self.record(|r| episode::record_decision(r, d));
        Ok(())
    }
}

struct Io {
    frames: imagemanip_link::services::FrameReceiver,
    goals: Sender<ArmGoal>,
    status: Receiver<ArmStatus>,
    heartbeat: Sender<Heartbeat>,
    watch: Published,
    arm_state: Receiver<RobotStateMsg>,
    /// When an arm state last arrived (the arm process alive), and when the newest was
    /// measured (its robot alive: a republished state keeps its age).
    last_arm: Instant,
    arm_measured_ns: u64,
    last_beat: Instant,
    goal_id: u64,
    camera_deadline: Duration,
    arm_deadline: Duration,
    /// The camera process (from its frames' header), to notice its death at once.
    camera: Option<imagemanip_link::process_watch::ProcessWatch>,
    /// Bad frames in a row (dropped).
    bad_frames: u32,
    /// A STOP was sent for SIGTERM/SIGINT.
    stopped_for_signal: bool,
    /// When the current episode began (its time 0), and the newest frame's capture
    /// time: the next view must be newer.
    episode_start_ns: u64,
    after_ns: u64,
}

/// The arm process ends a motion when its robot's states stop for 20 ms, and stops
/// when they stop for 1 s between motions: a state older than this means it did not.
const ARM_STATE_MAX_AGE: Duration = Duration::from_millis(1500);

/// How long a shutting-down runtime waits for the arm to confirm its STOP (a safe stop
/// holds at most 40 ms).
const STOP_CONFIRM: Duration = Duration::from_secs(1);

/// A second of bad frames at 30 Hz ends the episode.
const MAX_BAD_FRAMES: u32 = 30;

impl Io {
    fn beat(&mut self) {
        if self.last_beat.elapsed() >= Duration::from_millis(50) {
            let _ = self.heartbeat.send(Heartbeat { layout: LAYOUT, pid: std::process::id(), stamp_ns: now_ns() });
            self.last_beat = Instant::now();
        }
    }

    /// Watch the process that sends the frames (a new camera process: a new watch).
    fn watch_camera(&mut self, pid: u32) {
        if pid != 0 && self.camera.as_ref().map(|c| c.pid) != Some(pid) {
            self.camera = imagemanip_link::process_watch::ProcessWatch::open(pid).ok();
        }
    }

    /// SIGTERM/SIGINT: the arm is stopped and the episode ends; `run` then exits 0.
    fn shutdown(&mut self, during: During) -> Option<RunError> {
        let signal = imagemanip_link::shutdown::requested()?;
        self.stopped_for_signal = true;
        Some(RunError::Signal { signal, during, stop: self.stop_arm() })
    }

    /// Send STOP (the arm holds, then stops) and await the arm's word that it stopped
    /// (at most `STOP_CONFIRM`): the episode ends here, and the process may end next,
    /// and a sample leaves with its publisher, so an unconfirmed goal may never be read.
    fn stop_arm(&mut self) -> StopAnswer {
        let goal = self.send(ArmGoal::new(GoalKind::Stop));
        let t = Instant::now();
        loop {
            match self.status.wait(Duration::from_millis(5), Duration::from_secs(60)) {
                // Mid-motion the arm names the motion's goal: any stop is the one asked for.
                Ok(Wait::Message(s)) if s.status() == Ok(GoalStatus::Stopped) => {
                    return StopAnswer { goal, unanswered: None }
                }
                Ok(_) if t.elapsed() < STOP_CONFIRM => {}
                _ => return StopAnswer { goal, unanswered: Some(STOP_CONFIRM) },
            }
        }
    }

    /// Stop the arm for `cause`: the episode's error.
    fn stop_for(&mut self, cause: StopCause) -> RunError {
        RunError::Stopped { cause, stop: self.stop_arm() }
    }

    /// The camera process has exited: as a silent camera, at once.
    fn camera_died(&mut self, during: During) -> Option<RunError> {
        let pid = self.camera.as_ref().filter(|c| c.exited())?.pid;
        self.camera = None;
        Some(self.stop_for(StopCause::CameraExited { pid, during }))
    }

    /// A frame captured after `after_ns`, handed to `f` in shared memory with the watch.
    fn frame<R>(
        &mut self,
        after_ns: u64,
        mut f: impl FnMut(&FrameHeader, &[u8], &mut Published) -> R,
    ) -> Result<R, RunError> {
        loop {
            self.beat();
            if let Some(e) = self.camera_died(During(None)) {
                return Err(e);
            }
            if let Some(e) = self.shutdown(During(None)) {
                return Err(e);
            }
            let mut sender = 0;
            // The header was checked on receipt (`FrameHeader::check`).
            let watch = &mut self.watch;
            let got = self.frames.wait_with(Duration::from_millis(20), self.camera_deadline, |h, px| {
                sender = h.pid;
                (h.capture_ns > after_ns).then(|| f(h, px, watch))
            });
            self.watch_camera(sender);
            let a_frame = matches!(got, Ok(Wait::Message(_)));
            let bad = match got {
                Ok(Wait::Message(Some(r))) => return Ok(r),
                Ok(Wait::Message(None) | Wait::Nothing) => None,
                Ok(Wait::Silent(silent)) => {
                    return Err(self.stop_for(StopCause::CameraSilent { silent, during: During(None) }))
                }
                Err(e @ LinkError::Malformed { .. }) => Some(e),
                Err(e) => return Err(e.into()),
            };
            // A bad frame is dropped, counted and reported; a stream of them ends the
            // episode as a silent camera would, not the process.
            if let Some(why) = bad {
                self.bad_frames += 1;
                eprintln!("imagemanip run: frame dropped ({} in a row): {why}", self.bad_frames);
                if self.bad_frames >= MAX_BAD_FRAMES {
                    self.bad_frames = 0;
                    return Err(self.stop_for(StopCause::BadFrames { count: MAX_BAD_FRAMES, last: why }));
                }
            } else if a_frame {
                self.bad_frames = 0;
            }
        }
    }

    fn send(&mut self, mut g: ArmGoal) -> u64 {
        self.goal_id += 1;
        g.id = self.goal_id;
        g.layout = LAYOUT;
        g.stamp_ns = now_ns();
        g.pid = std::process::id();
        let _ = self.goals.send(g);
        g.id
    }

    /// The arm's final status for goal `id`. Meanwhile the camera must stay alive: a
    /// camera silent past its deadline during a motion makes the runtime safe-stop the arm.
    fn outcome(&mut self, id: u64, timeout: Duration) -> Result<ArmStatus, RunError> {
        let t = Instant::now();
        let during = During(Some(id));
        while t.elapsed() < timeout {
            self.beat();
            // Only the camera's liveness matters here; a malformed frame is not silence.
            let seen = match self.frames.wait_with(Duration::ZERO, self.camera_deadline, |_, _| ()) {
                Ok(w) => w,
                Err(LinkError::Malformed { .. }) => Wait::Nothing,
                Err(e) => return Err(e.into()),
            };
            if let Wait::Silent(silent) = seen {
                return Err(self.stop_for(StopCause::CameraSilent { silent, during }));
            }
            if let Some(e) = self.camera_died(during) {
                return Err(e);
            }
            if let Some(e) = self.shutdown(during) {
                return Err(e);
            }
            // The arm publishes its state at 1 kHz, idle or moving, stamped when measured:
            // silence means the arm process is gone; only old states, that its robot is
            // and the arm process did not say so.
            if let Some(s) = self.arm_state.latest()? {
                self.last_arm = Instant::now();
                self.arm_measured_ns = self.arm_measured_ns.max(s.stamp_ns);
                let t = s.stamp_ns.saturating_sub(self.episode_start_ns) as f64 / 1e9;
                self.watch
                    .record(|r| r.arm(&ArmSample { t, q: &s.q, o_t_ee: &s.O_T_EE, o_f_ext_hat_k: &s.O_F_ext_hat_K }));
            } else if self.last_arm.elapsed() > self.arm_deadline {
                let dropped = Dropped(self.arm_state.rejected().map(|(_, why)| (self.arm_state.malformed(), why)));
                return Err(RunError::ArmSilent { silent: self.last_arm.elapsed(), goal: id, dropped });
            }
            let age = Duration::from_nanos(now_ns().saturating_sub(self.arm_measured_ns));
            if age > ARM_STATE_MAX_AGE {
                return Err(RunError::RobotSilent { age, goal: id });
            }
            // 5 ms: a dead camera is noticed (and the arm stopped) within a few ms.
            if let Wait::Message(s) = self.status.wait(Duration::from_millis(5), timeout)? {
                if s.goal_id == id && !matches!(s.status(), Ok(GoalStatus::Running | GoalStatus::Accepted)) {
                    return Ok(s);
                }
            }
        }
        Err(RunError::NoFinalStatus { goal: id, timeout })
    }
}

/// The report's word for the arm's final status.
fn outcome_of(s: &ArmStatus) -> ArmOutcome {
    match s.status() {
        Ok(GoalStatus::Done) => ArmOutcome::Done,
        Ok(GoalStatus::Failed) => ArmOutcome::Failed,
        Ok(GoalStatus::Refused) => ArmOutcome::Refused,
        Ok(GoalStatus::Holding) => ArmOutcome::Holding,
        _ => ArmOutcome::Stopped,
    }
}

/// The frame as the pipeline takes it: pixels in place, intrinsics, O_T_cam.
fn frame_of<'a>(h: &FrameHeader, px: &'a [u8]) -> Result<(Intrinsics, Pose, Frame<'a>), RunError> {
    let [fx, fy, cx, cy] = h.intrinsics;
    let f = Frame::new(px, h.width as usize, h.height as usize, h.stride as usize)?;
    let o_t_cam =
        pose_from_column_major(&h.o_t_cam).map_err(|source| RunError::FramePose { sequence: h.sequence, source })?;
    Ok((Intrinsics { fx, fy, cx, cy }, o_t_cam, f))
}

/// A camera motion the arm refused or failed, in its status's words: the episode tries
/// the next candidate.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Refused(String);

impl EyeInHand for Io {
    type Error = RunError;
    /// The arm's final status of the Execute goal.
    type Outcome = ArmStatus;
    type Watch = Published;
    type Refusal = Refused;

    fn begin(&mut self) {
        self.episode_start_ns = now_ns();
        self.after_ns = self.episode_start_ns;
    }

    fn view<T>(&mut self, f: impl FnOnce(&Shot<'_>, &mut Published) -> T) -> Result<T, RunError> {
        let (start, mut f) = (self.episode_start_ns, Some(f));
        let (out, capture_ns) = self.frame(self.after_ns, |h, px, watch| {
            let (k, o_t_cam, frame) = frame_of(h, px)?;
            let age = Duration::from_nanos(now_ns().saturating_sub(h.capture_ns));
            let t = h.capture_ns.saturating_sub(start) as f64 / 1e9;
            let shot = Shot { frame, k, o_t_cam, depth: None, capture_ns: h.capture_ns, t, age };
            let f = f.take().ok_or(RunError::FrameTwice)?;
            Ok::<_, RunError>((f(&shot, watch), h.capture_ns))
        })??;
        self.after_ns = capture_ns;
        Ok(out)
    }

    /// `Err` when the arm stopped (a safe stop: the episode ends).
    fn move_camera(&mut self, o_t_cam: &Isometry3<f64>) -> Result<Result<(), Refused>, RunError> {
        let pose = to_column_major(o_t_cam);
        let id = self.send(ArmGoal { pose, ..ArmGoal::new(GoalKind::MoveCamera) });
        let s = self.outcome(id, Duration::from_secs(30))?;
        match s.status() {
            Ok(GoalStatus::Done) => {
                self.after_ns = s.stamp_ns;
                Ok(Ok(()))
            }
            // The camera may have moved part of the way: the next view is a fresh frame.
            Ok(GoalStatus::Refused | GoalStatus::Failed) => {
                self.after_ns = now_ns();
                Ok(Err(Refused(s.reason().to_string())))
            }
            _ => Err(RunError::ArmStopped { goal: id, reason: s.reason().to_string() }),
        }
    }

    fn execute(&mut self, a: &executor::Action) -> Result<ArmStatus, RunError> {
        let id = self.send(ArmGoal {
            contact: a.contact.into(),
            rotation: rotation_to_column_major(&a.rotation),
            primitive: a.primitive as u32,
            long_horizon: a.long as u32,
            ..ArmGoal::new(GoalKind::Execute)
        });
        self.outcome(id, Duration::from_secs(90))
    }
}

/// `imagemanip run`: SIGTERM/SIGINT end it with 0 once the arm has been sent STOP.
pub fn run(a: RunArgs) -> Result<(), crate::BoxError> {
    Ok(imagemanip_link::shutdown::until_signal("imagemanip run", || run_episodes(a))?)
}

fn run_episodes(a: RunArgs) -> Result<(), RunError> {
    let mut config = DeployConfig::load(a.config.as_deref())?;
    if let Some(p) = &a.prefix {
        imagemanip_link::config::check_prefix(p)?;
        config.prefix = p.clone();
    }
    let paths: Vec<PathBuf> = match a.weights.is_empty() {
        true => config.runtime.weights.iter().map(|p| config.resolve(p)).collect(),
        false => a.weights.clone(),
    };
    // Every file is checked; the task's is packed, and the rest let go.
    let files = PrimitiveWeights::load(&paths)?;
    let plan = TwoViewPlan::new(files.for_task(a.task)?.1, Isa::from_env()?, config.runtime.threads)?;
    drop(files);
    let recording = match &a.rerun {
        Some(path) => Some(Recording::create(path, "imagemanip run")?),
        None => None,
    };
    let mut pipe = Pipeline::new(plan, 5.0);
    let links = Links::new(&config.prefix, "runtime")?;
    let mut io = Io {
        frames: links.frame_receiver()?,
        goals: links.sender(&GOALS)?,
        status: links.receiver(&STATUS)?,
        heartbeat: links.sender(&HEARTBEAT)?,
        watch: Published { decisions: links.sender(&DECISIONS)?, recording },
        arm_state: links.receiver(&STATE)?,
        last_arm: Instant::now(),
        arm_measured_ns: now_ns(),
        last_beat: Instant::now() - Duration::from_secs(1),
        goal_id: now_ns() % 1_000_000_000,
        camera_deadline: Duration::from_millis(config.camera.deadline_ms),
        arm_deadline: Duration::from_millis(config.runtime.arm_deadline_ms),
        camera: None,
        bad_frames: 0,
        stopped_for_signal: false,
        episode_start_ns: 0,
        after_ns: 0,
    };
    let result = episodes(&mut io, &mut pipe, &config, &a);
    // The recording is closed whatever ended the run, so that the file is whole; the
    // run's own error comes first.
    let finished = io.watch.recording.take().map_or(Ok(()), |r| r.finish().map_err(RunError::from));
    result.and(finished)
}

fn episodes(io: &mut Io, pipe: &mut Pipeline, config: &DeployConfig, a: &RunArgs) -> Result<(), RunError> {
    if a.recover {
        let id = io.send(ArmGoal::new(GoalKind::Recover));
        let s = io.outcome(id, Duration::from_secs(10))?;
        if s.status() != Ok(GoalStatus::Done) {
            return Err(RunError::NotRecovered(s.reason().to_string()));
        }
        eprintln!("imagemanip run: {}", s.reason());
    }
    // An episode the arm or the camera ended early (a safe stop, bad frames, a silent
    // peer) is reported, and the next one runs; the process ends only on a signal.
    let mut ended = Vec::new();
    for episode in 0..a.episodes {
        match run_episode(io, pipe, config, a, episode) {
            Ok(report) => println!("{}", serde_json::to_string(&report)?),
            // The signal may have ended a wait with an error before any check saw it:
            // then the arm is stopped here.
            Err(why) if imagemanip_link::shutdown::requested().is_some() => {
                if io.stopped_for_signal {
                    return Err(why);
                }
                return Err(match io.shutdown(During(None)) {
                    Some(signal) => RunError::Interrupted { cause: Box::new(why), signal: Box::new(signal) },
                    None => why,
                });
            }
            Err(why) => {
                eprintln!("imagemanip run: episode {episode} ended early: {why}");
                let report = EpisodeReport::ended(episode, why.to_string());
                println!("{}", serde_json::to_string(&report)?);
                ended.push(why);
            }
        }
    }
    let count = ended.len();
    match ended.pop() {
        None => Ok(()),
        Some(last) => Err(RunError::EndedEarly { ended: count, of: a.episodes, last: Box::new(last) }),
    }
}

/// One episode of the paper over the processes; its report, or why it ended early.
fn run_episode(
    io: &mut Io,
    pipe: &mut Pipeline,
    config: &DeployConfig,
    a: &RunArgs,
    episode: u64,
) -> Result<EpisodeReport, RunError> {
    io.watch.record(|r| r.episode(episode));
    let seed = config.runtime.seed + episode;
    let options = episode::Options {
        next_view: NextView::Selected,
        true_depth: false,
        primitive: a.task,
        long: a.long,
        seed,
        view_seed: seed,
    };
    let e = episode::run(io, pipe, &options).map_err(|e| RunError::Episode { episode, source: Box::new(e) })?;
    let s = e.outcome;
    Ok(EpisodeReport {
        episode,
        arm: outcome_of(&s),
        reason: s.reason().to_string(),
        contact: s.contact != 0,
        moved: s.moved,
        decision: Some(e.decision),
        ms: Some(e.ms),
    })
}
