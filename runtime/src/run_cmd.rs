//! `imagemanip run`: the runtime process. Per episode: the global view from
//! `camera/frames` (used in shared memory, no copy), the prior and the next-view
//! candidates, a MoveCamera goal for the best the arm accepts (none: view 1 again, as
//! the evaluation does), the second view, refine and act (the decision, published on
//! `runtime/decisions`), a MoveCamera goal back to the global view's pose, an Execute
//! goal; one JSON line per episode with what each stage took. A camera silent past its
//! deadline makes the runtime send STOP (the arm safe-stops) and end the episode as
//! failed; its heartbeat lets the arm notice when the runtime itself dies.

use clap::Args;
use imagemanip_hal::executor::Primitive;
use imagemanip_kernels::Isa;
use imagemanip_link::config::Config;
use imagemanip_link::messages::*;
use imagemanip_link::services::{Receiver, Sender, DECISIONS, GOALS, HEARTBEAT, STATE, STATUS};
use imagemanip_link::{LinkError, Links, Wait};
use imagemanip_runtime::geometry::Intrinsics;
use imagemanip_runtime::input::Frame;
use imagemanip_runtime::pipeline::{Action, Pipeline};
use imagemanip_runtime::plan::SingleViewPlan;
use imagemanip_runtime::prior::GlobalPrior;
use imagemanip_runtime::recording::{ArmSample, Recording, RecordingError, View};
use imagemanip_runtime::report::{ArmOutcome, EpisodeReport, StageMs};
use nalgebra::{Matrix4, Vector3};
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
    /// Push or pull.
    #[arg(long, value_enum, default_value = "pull")]
    task: Primitive,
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

/// A view as captured, copied out of shared memory for the recording.
struct Captured {
    rgb: Vec<u8>,
    width: u32,
    height: u32,
    k: Intrinsics,
    pose: Matrix4<f64>,
}

impl Captured {
    fn of(f: &Frame, k: Intrinsics, pose: Matrix4<f64>) -> Self {
        Self { rgb: f.packed_rgb(), width: f.width as u32, height: f.height as u32, k, pose }
    }

    fn view(&self) -> View<'_> {
        View { rgb: &self.rgb, width: self.width, height: self.height, k: self.k, pose: self.pose }
    }
}

struct Io {
    frames: imagemanip_link::services::FrameReceiver,
    goals: Sender<ArmGoal>,
    status: Receiver<ArmStatus>,
    heartbeat: Sender<Heartbeat>,
    decisions: Sender<Decision>,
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
    /// `--rerun`: the recording, and when the current episode began (its arm time 0).
    recording: Option<Recording>,
    episode_start_ns: u64,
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
    fn shutdown(&mut self, during: &str) -> Option<String> {
        let sig = imagemanip_link::shutdown::requested()?;
        self.stopped_for_signal = true;
        Some(format!("{sig}{during}: {}; shutting down", self.stop_arm()))
    }

    /// Send STOP (the arm holds, then stops) and await the arm's word that it stopped
    /// (at most `STOP_CONFIRM`): the episode ends here, and the process may end next,
    /// and a sample leaves with its publisher, so an unconfirmed goal may never be read.
    fn stop_arm(&mut self) -> String {
        let id = self.send(ArmGoal { kind: GOAL_STOP, ..ArmGoal::default() });
        let t = Instant::now();
        let answer = loop {
            match self.status.wait(Duration::from_millis(5), Duration::from_secs(60)) {
                // Mid-motion the arm names the motion's goal: any stop is the one asked for.
                Ok(Wait::Message(s)) if s.state == STATUS_STOPPED => break "the arm stopped".to_string(),
                Ok(_) if t.elapsed() < STOP_CONFIRM => {}
                _ => break format!("no answer from the arm within {STOP_CONFIRM:?}"),
            }
        };
        format!("STOP sent to the arm (goal {id}): {answer}")
    }

    /// The camera process has exited: as a silent camera, at once.
    fn camera_died(&mut self, during: &str) -> Option<String> {
        let pid = self.camera.as_ref().filter(|c| c.exited())?.pid;
        self.camera = None;
        Some(format!("camera silent: its process (pid {pid}) exited{during}: {}", self.stop_arm()))
    }

    /// A frame captured after `after_ns`, handed to `f` in shared memory.
    fn frame<R>(&mut self, after_ns: u64, mut f: impl FnMut(&FrameHeader, &[u8]) -> R) -> Result<R, String> {
        loop {
            self.beat();
            if let Some(e) = self.camera_died("") {
                return Err(e);
            }
            if let Some(e) = self.shutdown("") {
                return Err(e);
            }
            let mut sender = 0;
            // The header was checked on receipt (`FrameHeader::check`).
            let got = self.frames.wait_with(Duration::from_millis(20), self.camera_deadline, |h, px| {
                sender = h.pid;
                (h.capture_ns > after_ns).then(|| f(h, px))
            });
            self.watch_camera(sender);
            let a_frame = matches!(got, Ok(Wait::Message(_)));
            let bad = match got {
                Ok(Wait::Message(Some(r))) => return Ok(r),
                Ok(Wait::Message(None) | Wait::Nothing) => None,
                Ok(Wait::Silent(d)) => return Err(self.stop_for_silent_camera(d, "")),
                Err(e @ LinkError::Malformed { .. }) => Some(e.to_string()),
                Err(e) => return Err(e.to_string()),
            };
            // A bad frame is dropped, counted and reported; a stream of them ends the
            // episode as a silent camera would, not the process.
            if let Some(why) = bad {
                self.bad_frames += 1;
                eprintln!("imagemanip run: frame dropped ({} in a row): {why}", self.bad_frames);
                if self.bad_frames >= MAX_BAD_FRAMES {
                    self.bad_frames = 0;
                    return Err(format!("{MAX_BAD_FRAMES} bad frames in a row ({why}): {}", self.stop_arm()));
                }
            } else if a_frame {
                self.bad_frames = 0;
            }
        }
    }

    /// The robot must not act on a world it cannot see: STOP (the arm safe-stops), and
    /// the episode's error.
    fn stop_for_silent_camera(&mut self, silent: Duration, during: &str) -> String {
        format!("camera silent for {silent:?}{during}: {}", self.stop_arm())
    }

    /// Move the camera to `pose` (column-major O_T_cam): `Ok(Ok(when done, ns))`;
    /// `Ok(Err(why))` when the arm refused or failed it (the episode goes on); `Err`
    /// when the arm stopped (a safe stop: the episode ends).
    fn move_camera(&mut self, pose: [f64; 16], episode: u64, what: &str) -> Result<Result<u64, String>, String> {
        let id = self.send(ArmGoal { kind: GOAL_MOVE_CAMERA, pose, ..ArmGoal::default() });
        let s = self.outcome(id, Duration::from_secs(30))?;
        match s.state {
            STATUS_DONE => Ok(Ok(s.stamp_ns)),
            STATUS_REFUSED | STATUS_FAILED => Ok(Err(s.reason().to_string())),
            _ => Err(format!("episode {episode}: the arm stopped {what}: {}", s.reason())),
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
    fn outcome(&mut self, id: u64, timeout: Duration) -> Result<ArmStatus, String> {
        let t = Instant::now();
        while t.elapsed() < timeout {
            self.beat();
            // Only the camera's liveness matters here; a malformed frame is not silence.
            let seen = match self.frames.wait_with(Duration::ZERO, self.camera_deadline, |_, _| ()) {
                Ok(w) => w,
                Err(LinkError::Malformed { .. }) => Wait::Nothing,
                Err(e) => return Err(e.to_string()),
            };
            if let Wait::Silent(d) = seen {
                return Err(self.stop_for_silent_camera(d, &format!(" during goal {id}")));
            }
            if let Some(e) = self.camera_died(&format!(" during goal {id}")) {
                return Err(e);
            }
            if let Some(e) = self.shutdown(&format!(" during goal {id}")) {
                return Err(e);
            }
            // The arm publishes its state at 1 kHz, idle or moving, stamped when measured:
            // silence means the arm process is gone; only old states, that its robot is
            // and the arm process did not say so.
            if let Some(s) = self.arm_state.latest().map_err(|e| e.to_string())? {
                self.last_arm = Instant::now();
                self.arm_measured_ns = self.arm_measured_ns.max(s.stamp_ns);
                let t = s.stamp_ns.saturating_sub(self.episode_start_ns) as f64 / 1e9;
                self.record(|r| r.arm(&ArmSample { t, q: &s.q, o_t_ee: &s.O_T_EE, o_f_ext_hat_k: &s.O_F_ext_hat_K }));
            } else if self.last_arm.elapsed() > self.arm_deadline {
                let dropped = match self.arm_state.rejected() {
                    Some((_, why)) => format!(" ({} malformed states dropped: {why})", self.arm_state.malformed()),
                    None => String::new(),
                };
                return Err(format!("arm silent for {:?} during goal {id}{dropped}", self.last_arm.elapsed()));
            }
            let age = Duration::from_nanos(now_ns().saturating_sub(self.arm_measured_ns));
            if age > ARM_STATE_MAX_AGE {
                return Err(format!("the arm's newest state is {age:?} old during goal {id}: its robot is silent"));
            }
            // 5 ms: a dead camera is noticed (and the arm stopped) within a few ms.
            if let Wait::Message(s) = self.status.wait(Duration::from_millis(5), timeout).map_err(|e| e.to_string())? {
                if s.goal_id == id && s.state != STATUS_RUNNING && s.state != STATUS_ACCEPTED {
                    return Ok(s);
                }
            }
        }
        Err(format!("no final status for goal {id} within {timeout:?}"))
    }
}

/// View 1, D1, A1 and the prior's contact.
fn record_prior(
    r: &mut Recording,
    v1: &Captured,
    pipe: &Pipeline,
    g: &GlobalPrior,
    hw: [usize; 2],
) -> Result<(), RecordingError> {
    r.view(1, &v1.view())?;
    r.maps(1, hw, pipe.depth(), pipe.affordance(), g.p1)?;
    r.prior(g)
}

/// The candidates, view 2, D2, A2 lifted to 3D, and the action.
fn record_decision(
    r: &mut Recording,
    [v1, v2]: [&Captured; 2],
    pipe: &Pipeline,
    g: &GlobalPrior,
    act: &Action,
    chosen: Option<usize>,
    hw: [usize; 2],
) -> Result<(), RecordingError> {
    let (d, a) = (pipe.depth(), pipe.affordance());
    r.candidates(pipe.candidates(), &g.k, hw, chosen)?;
    r.view(2, &v2.view())?;
    r.maps(2, hw, d, a, act.pixel)?;
    // D2 is a map of view 1 (fusion keeps view 1's tokens).
    r.fused_depth(d, a, hw, &g.k, &v1.pose)?;
    r.action(&act.point, &act.rotation, &format!("critic {:.3}", act.score))
}

/// The report's word for the arm's final status.
fn outcome_of(state: u32) -> ArmOutcome {
    match state {
        STATUS_DONE => ArmOutcome::Done,
        STATUS_FAILED => ArmOutcome::Failed,
        STATUS_REFUSED => ArmOutcome::Refused,
        STATUS_HOLDING => ArmOutcome::Holding,
        _ => ArmOutcome::Stopped,
    }
}

/// The frame as the pipeline takes it: pixels in place, intrinsics, O_T_cam.
fn frame_of<'a>(h: &FrameHeader, px: &'a [u8]) -> Result<(Intrinsics, Matrix4<f64>, Frame<'a>), String> {
    let [fx, fy, cx, cy] = h.intrinsics;
    let f = Frame::new(px, h.width as usize, h.height as usize, h.stride as usize)?;
    Ok((Intrinsics { fx, fy, cx, cy }, Matrix4::from_column_slice(&h.o_t_cam), f))
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// `imagemanip run`: SIGTERM/SIGINT end it with 0 once the arm has been sent STOP.
pub fn run(a: RunArgs) -> Result<(), String> {
    imagemanip_link::shutdown::until_signal("imagemanip run", || run_episodes(a))
}

fn run_episodes(a: RunArgs) -> Result<(), String> {
    let mut config = Config::load(a.config.as_deref()).map_err(|e| e.to_string())?;
    if let Some(p) = &a.prefix {
        imagemanip_link::config::check_prefix(p).map_err(|e| format!("--prefix {e}"))?;
        config.prefix = p.clone();
    }
    let primitive = a.task as u32;
    let weights = config.resolve(&config.runtime.weights);
    let w8 = imagemanip_weights::load(&weights, false).map_err(|e| format!("{}: {e}", weights.display()))?;
    let plan = SingleViewPlan::new(&w8, Isa::from_env().map_err(|e| e.to_string())?, config.runtime.threads)?;
    let [h, w] = w8.config.input_hw;
    drop(w8);
    let recording = match &a.rerun {
        Some(path) => Some(Recording::create(path, "imagemanip run").map_err(|e| e.to_string())?),
        None => None,
    };
    let mut pipe = Pipeline::new(plan, 5.0);
    let e = |x: LinkError| x.to_string();
    let links = Links::new(&config.prefix, "runtime").map_err(e)?;
    let mut io = Io {
        frames: links.frame_receiver().map_err(e)?,
        goals: links.sender(&GOALS).map_err(e)?,
        status: links.receiver(&STATUS).map_err(e)?,
        heartbeat: links.sender(&HEARTBEAT).map_err(e)?,
        decisions: links.sender(&DECISIONS).map_err(e)?,
        arm_state: links.receiver(&STATE).map_err(e)?,
        last_arm: Instant::now(),
        arm_measured_ns: now_ns(),
        last_beat: Instant::now() - Duration::from_secs(1),
        goal_id: now_ns() % 1_000_000_000,
        camera_deadline: Duration::from_millis(config.camera.deadline_ms),
        arm_deadline: Duration::from_millis(config.runtime.arm_deadline_ms),
        camera: None,
        bad_frames: 0,
        stopped_for_signal: false,
        recording,
        episode_start_ns: 0,
    };
    let result = episodes(&mut io, &mut pipe, &config, &a, primitive, [h, w]);
    // The recording is closed whatever ended the run, so that the file is whole; the
    // run's own error comes first.
    let finished = io.recording.take().map_or(Ok(()), |r| r.finish().map_err(|e| e.to_string()));
    result.and(finished)
}

fn episodes(
    io: &mut Io,
    pipe: &mut Pipeline,
    config: &Config,
    a: &RunArgs,
    primitive: u32,
    hw: [usize; 2],
) -> Result<(), String> {
    if a.recover {
        let id = io.send(ArmGoal { kind: GOAL_RECOVER, ..ArmGoal::default() });
        let s = io.outcome(id, Duration::from_secs(10))?;
        if s.state != STATUS_DONE {
            return Err(format!("--recover: the arm did not recover: {}", s.reason()));
        }
        eprintln!("imagemanip run: {}", s.reason());
    }
    // An episode the arm or the camera ended early (a safe stop, bad frames, a silent
    // peer) is reported, and the next one runs; the process ends only on a signal.
    let mut ended = Vec::new();
    for episode in 0..a.episodes {
        match run_episode(io, pipe, config, a, primitive, episode, hw) {
            Ok(report) => println!("{}", serde_json::to_string(&report).map_err(|e| e.to_string())?),
            // The signal may have ended a wait with an error before any check saw it:
            // then the arm is stopped here.
            Err(why) if imagemanip_link::shutdown::requested().is_some() => {
                if io.stopped_for_signal {
                    return Err(why);
                }
                return Err(format!("{why}; {}", io.shutdown("").unwrap_or_default()));
            }
            Err(why) => {
                eprintln!("imagemanip run: episode {episode} ended early: {why}");
                let report = EpisodeReport::ended(episode, why.clone());
                println!("{}", serde_json::to_string(&report).map_err(|e| e.to_string())?);
                ended.push(why);
            }
        }
    }
    match ended.last() {
        None => Ok(()),
        Some(last) => Err(format!("{} of {} episodes ended early (the last: {last})", ended.len(), a.episodes)),
    }
}

/// One episode of the paper (view 1, the next view, refine, act, execute) over the
/// processes; its report, or why it ended early.
fn run_episode(
    io: &mut Io,
    pipe: &mut Pipeline,
    config: &Config,
    a: &RunArgs,
    primitive: u32,
    episode: u64,
    hw: [usize; 2],
) -> Result<EpisodeReport, String> {
    let started = now_ns();
    let t = Instant::now();
    let recording = io.recording.is_some();
    io.episode_start_ns = started;
    io.record(|r| r.episode(episode));
    // View 1 and the prior, on the frame in shared memory.
    let (g, capture1, view1_pose, view1) = io.frame(started, |h, px| {
        let (k, pose, f) = frame_of(h, px)?;
        let captured = recording.then(|| Captured::of(&f, k, pose));
        pipe.global_prior(&f, &k, &pose).map(|g| (g, h.capture_ns, h.o_t_cam, captured)).map_err(|e| e.to_string())
    })??;
    let prior_ms = ms(t);
    let capture_age_ms = (now_ns().saturating_sub(capture1)) as f64 / 1e6;
    if let Some(v) = &view1 {
        io.record(|r| {
            r.at(capture1.saturating_sub(started) as f64 / 1e9);
            record_prior(r, v, pipe, &g, hw)
        });
    }
    let t = Instant::now();
    let mut order: Vec<usize> = (0..pipe.candidates().len()).collect();
    order.sort_by(|&x, &y| pipe.candidates()[y].score.total_cmp(&pipe.candidates()[x].score));
    let select_ms = ms(t);
    let t = Instant::now();
    let mut chosen = None;
    let mut refusals = Vec::new();
    for &i in &order {
        let c = pipe.candidates()[i];
        let mut pose = [0.0; 16];
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&c.rotation);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&c.centre);
        pose.copy_from_slice(m.as_slice());
        match io.move_camera(pose, episode, "the camera move")? {
            Ok(done_ns) => {
                chosen = Some((i, done_ns));
                break;
            }
            Err(why) => refusals.push(format!("candidate {i}: {why}")),
        }
    }
    let move_ms = ms(t);
    // No candidate the arm can take: view 2 is view 1 again (a fresh frame from where
    // the camera still is), as `imagemanip-sim eval` does; the pipeline then runs
    // as the model without a next view.
    let (view, after) = match chosen {
        Some((i, moved_at)) => (Some(i), moved_at),
        None => (None, now_ns()),
    };
    // View 2 (captured after the move), refine, act.
    let t = Instant::now();
    let (act, capture2, view2) = io.frame(after, |h, px| {
        let (k, pose, f) = frame_of(h, px)?;
        let captured = recording.then(|| Captured::of(&f, k, pose));
        pipe.refine(&f, &k, &pose).map_err(|e| e.to_string())?;
        pipe.act(config.runtime.seed + episode).map(|a| (a, h.capture_ns, captured)).map_err(|e| e.to_string())
    })??;
    let refine_act_ms = ms(t);
    let decided = now_ns();
    let mut rotation = [0.0; 9];
    rotation.copy_from_slice(act.rotation.as_slice());
    let mut scores = [0.0f32; 9];
    for (s, c) in scores.iter_mut().zip(pipe.candidates()) {
        *s = c.score;
    }
    let _ = io.decisions.send(Decision {
        layout: LAYOUT,
        chosen_view: view.map_or(NO_VIEW, |v| v as u32),
        frame_sequence: 0,
        capture_ns: capture2,
        decided_ns: decided,
        candidate_scores: scores,
        action_score: act.score,
        contact_pixel: [act.pixel.0 as u32, act.pixel.1 as u32],
        contact: act.point.into(),
        rotation,
    });
    // Recorded once the decision is out: the robot does not wait for the recording.
    if let (Some(v1), Some(v2)) = (&view1, &view2) {
        io.record(|r| {
            r.at(capture2.saturating_sub(started) as f64 / 1e9);
            record_decision(r, [v1, v2], pipe, &g, &act, view, hw)
        });
    }
    // The approach starts from the global view's pose whatever the second view was:
    // from a close-up pose it can sweep the arm into the object. A failed move back
    // leaves the approach to start where the arm is.
    let t = Instant::now();
    let mut retreat_error = None;
    if view.is_some() {
        retreat_error = io.move_camera(view1_pose, episode, "the move back")?.err();
    }
    let retreat_ms = ms(t);
    let id = io.send(ArmGoal {
        kind: GOAL_EXECUTE,
        contact: act.point.into(),
        rotation,
        primitive,
        long_horizon: a.long as u32,
        ..ArmGoal::default()
    });
    let t = Instant::now();
    let s = io.outcome(id, Duration::from_secs(90))?;
    let up: Vector3<f64> = act.rotation.column(2).into();
    let report = EpisodeReport {
        episode,
        arm: outcome_of(s.state),
        reason: s.reason().to_string(),
        contact: s.contact != 0,
        moved: s.moved,
        view,
        p1: Some([g.p1.0, g.p1.1]),
        pixel: Some([act.pixel.0, act.pixel.1]),
        point: Some(act.point.into()),
        up: Some(up.into()),
        score: Some(act.score),
        refused_views: refusals,
        retreat_error,
        ms: Some(StageMs {
            capture_to_prior: prior_ms,
            frame_age_at_prior: capture_age_ms,
            view_selection: select_ms,
            camera_move: move_ms,
            refine_act: refine_act_ms,
            retreat: retreat_ms,
            execute: ms(t),
            decision_latency: (decided - capture2) as f64 / 1e6,
        }),
    };
    Ok(report)
}
