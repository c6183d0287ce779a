//! `imagemanip-arm`: owns the arm backend (the simulator over the links, or a Panda over
//! FCI) and the 1 kHz loop; executes goals with the HAL's executor; publishes state and
//! status. Whatever a goal says, the HAL's limits apply, and a goal whose motion would
//! leave the configured workspace, stale, or sent while another runs is refused with a
//! reason; after a reflex, motions wait for an explicit RECOVER. A HOLD ends the motion
//! under way within a few ticks and the arm holds (the robot's own hold between control
//! loops). A STOP, the hand leaving the workspace, SIGTERM/SIGINT, or the served runtime
//! gone (its process exited, or no heartbeat within its deadline) safe-stops it: the
//! motion ends, the arm holds until it is at rest (at most `SAFE_STOP_HOLD`), then stops
//! (brakes), and says why and how long each took. The arm is never left without a
//! controller: either a control loop runs, the robot holds, or the brakes are on.

use crate::sim_hw::{link_arm, LinkArm, LinkGripper, SimLost};
use imagemanip_fci::realtime::{RealtimeConfig, RealtimePolicy};
use imagemanip_fci::{FciArm, FciError, FciGripper, Setup};
use imagemanip_hal::arm::Gripper;
use imagemanip_hal::arm::{Abort, Arm, ArmError, CollisionThresholds, Torques};
use imagemanip_hal::executor::{Action, ExecConfig, ExecError, Executor, Primitive};
use imagemanip_hal::model::kinematics::from_column_major;
use imagemanip_hal::state::RobotState;
use imagemanip_link::config::{ArmBackend, DeployConfig, FciConfig, Realtime};
use imagemanip_link::convert::to_msg;
use imagemanip_link::messages::*;
use imagemanip_link::services::{Receiver, Sender, GOALS, HEARTBEAT, STATE, STATUS};
use imagemanip_link::{LinkError, Links};
use nalgebra::{Isometry3, Matrix3, Matrix4, Vector3};
use std::time::{Duration, Instant};

/// A safe stop holds at most this long to bring the arm to rest before the brakes.
const SAFE_STOP_HOLD: Duration = Duration::from_millis(40);
/// At rest: every joint slower than this (rad/s).
const AT_REST: f64 = 0.02;

/// The robot gone: its link ended or its states stopped.
#[derive(Debug, thiserror::Error)]
pub enum RobotLost {
    #[error(transparent)]
    Fci(#[from] FciError),
    #[error(transparent)]
    Sim(#[from] SimLost),
}

/// What ends the arm process.
#[derive(Debug, thiserror::Error)]
pub enum ArmProcessError {
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error("robot {robot}: {source}")]
    Robot {
        robot: String,
        #[source]
        source: FciError,
    },
    #[error("robot lost: {0}")]
    Lost(#[from] RobotLost),
    #[error("camera.hand_eye is not a rigid transform")]
    HandEye,
}

/// The arm process's backend: the HAL's `Arm`, plus the newest state without waiting
/// (between motions the process republishes it at 1 kHz).
pub trait Backend: Arm {
    /// Take the states that have arrived; an error means the robot is gone.
    fn refresh(&mut self) -> Result<(), RobotLost>;
    fn state(&self) -> RobotState;
    /// When `state` was measured (`now_ns`'s clock): published states carry their age.
    fn measured_ns(&self) -> u64;
}

impl Backend for LinkArm {
    fn refresh(&mut self) -> Result<(), RobotLost> {
        Ok(self.plant.refresh()?)
    }
    fn state(&self) -> RobotState {
        LinkArm::state(self)
    }
    fn measured_ns(&self) -> u64 {
        self.plant.measured_ns()
    }
}

impl Backend for FciArm {
    fn refresh(&mut self) -> Result<(), RobotLost> {
        Ok(self.poll()?)
    }
    fn state(&self) -> RobotState {
        FciArm::state(self)
    }
    fn measured_ns(&self) -> u64 {
        now_ns().saturating_sub(self.state_age().as_nanos() as u64)
    }
}

/// What `[arm.fci]` sets on the robot (the TOML is row-major, the wire column-major).
pub fn fci_setup(f: &FciConfig) -> Setup {
    use imagemanip_fci::protocol::robot::{CollisionBehavior, Load};
    let col = |t: &[f64; 16]| -> [f64; 16] { std::array::from_fn(|i| t[(i % 4) * 4 + i / 4]) };
    let col3 = |t: &[f64; 9]| -> [f64; 9] { std::array::from_fn(|i| t[(i % 3) * 3 + i / 3]) };
    Setup {
        collision: CollisionBehavior {
            lower_torque_thresholds_acceleration: f.lower_torque_thresholds,
            upper_torque_thresholds_acceleration: f.upper_torque_thresholds,
            lower_torque_thresholds_nominal: f.lower_torque_thresholds,
            upper_torque_thresholds_nominal: f.upper_torque_thresholds,
            lower_force_thresholds_acceleration: f.lower_force_thresholds,
            upper_force_thresholds_acceleration: f.upper_force_thresholds,
            lower_force_thresholds_nominal: f.lower_force_thresholds,
            upper_force_thresholds_nominal: f.upper_force_thresholds,
        },
        joint_impedance: f.joint_impedance,
        cartesian_impedance: f.cartesian_impedance,
        NE_T_EE: col(&f.ne_t_ee),
        EE_T_K: col(&f.ee_t_k),
        load: Load { m_load: f.load_mass, F_x_Cload: f.load_com, I_load: col3(&f.load_inertia) },
    }
}

/// An Execute goal as the executor's action (validated before).
fn action_of(g: &ArmGoal) -> Action {
    Action {
        contact: Vector3::from(g.contact),
        rotation: Matrix3::from_column_slice(&g.rotation),
        primitive: Primitive::try_from(g.primitive).unwrap_or(Primitive::Pull),
        long: g.long_horizon != 0,
    }
}

/// A motion goal older than this is refused: the world it was computed for has moved on.
const GOAL_MAX_AGE: Duration = Duration::from_secs(1);

/// The runtime this arm serves: the sender of the last goal (or, before any goal, of
/// the first heartbeat). Beats from any other process do not keep the arm alive.
struct Served {
    pid: Option<u32>,
    /// The served runtime's process, to notice its death at once (SIGKILL included).
    process: Option<imagemanip_link::process_watch::ProcessWatch>,
    last_beat: Instant,
    foreign: u64,
}

impl Served {
    /// Take the heartbeats that have arrived; true if one came from the served runtime.
    /// A beat older than `deadline` (the stream's history, kept for late subscribers,
    /// may hold one of a runtime long gone) says nothing about now.
    fn beat(&mut self, rx: &mut Receiver<Heartbeat>, deadline: Duration) -> bool {
        let mut ours = false;
        while let Ok(Some(h)) = rx.next() {
            if Duration::from_nanos(now_ns().saturating_sub(h.stamp_ns)) > deadline {
                continue;
            }
            match self.pid {
                None => self.pid = Some(h.pid),
                Some(p) if p != h.pid => {
                    self.foreign += 1;
                    continue;
                }
                _ => {}
            }
            self.last_beat = Instant::now();
            ours = true;
        }
        ours
    }

    /// The served runtime went silent: the next runtime to beat is served.
    fn lost(&mut self) {
        self.pid = None;
        self.process = None;
    }

    /// A goal's sender is the runtime served from now on; its goal counts as a beat.
    fn goal_from(&mut self, pid: u32) {
        if self.process.as_ref().map(|p| p.pid) != Some(pid) {
            self.process = imagemanip_link::process_watch::ProcessWatch::open(pid).ok();
        }
        self.pid = Some(pid);
        self.last_beat = Instant::now();
    }

    /// The served runtime's process has exited, by its pid.
    fn died(&self) -> Option<u32> {
        self.process.as_ref().filter(|p| p.exited()).map(|p| p.pid)
    }
}

/// Why a motion goal is too old to obey, if it is (one from the future was dropped on
/// receipt).
fn stale(g: &ArmGoal) -> Option<String> {
    let age = Duration::from_nanos(now_ns().saturating_sub(g.stamp_ns));
    (age > GOAL_MAX_AGE).then(|| format!("stale goal: {:.3} s old (at most {GOAL_MAX_AGE:?})", age.as_secs_f64()))
}

/// What the arm watches on every tick of a motion: it publishes the state, reads the
/// goal stream (HOLD, STOP; any other goal is answered busy) and the served runtime's
/// heartbeat; an abort ends the loop.
struct Watch<'a> {
    state_tx: &'a Sender<RobotStateMsg>,
    status_tx: &'a Sender<ArmStatus>,
    busy_with: u64,
    goals: &'a mut Receiver<ArmGoal>,
    heartbeat: &'a mut Receiver<Heartbeat>,
    runtime: &'a mut Served,
    runtime_deadline: Duration,
    seq: &'a mut u64,
    /// The configured workspace: the hand leaving it ends the motion (virtual walls).
    workspace: ([f64; 3], [f64; 3]),
    abort: Option<Abort>,
    tick: u64,
}

impl Watch<'_> {
    fn tick(&mut self, s: &RobotState) {
        *self.seq += 1;
        // A control callback runs on a state that has just arrived.
        let _ = self.state_tx.send(to_msg(s, *self.seq, now_ns()));
        self.tick += 1;
        // Every tick: the hand inside the workspace (NaN is outside).
        let hand = [s.O_T_EE[12], s.O_T_EE[13], s.O_T_EE[14]];
        let (min, max) = &self.workspace;
        if self.abort.is_none() && !(0..3).all(|i| hand[i] >= min[i] && hand[i] <= max[i]) {
            self.abort = Some(Abort::LeftWorkspace { hand });
        }
        if let (None, Some(sig)) = (&self.abort, imagemanip_link::shutdown::requested()) {
            self.abort = Some(Abort::Shutdown { signal: sig });
        }
        // Every 5 ms: an abort takes effect within a few ticks, the loop stays cheap.
        if !self.tick.is_multiple_of(5) || self.abort.is_some() {
            return;
        }
        self.runtime.beat(self.heartbeat, self.runtime_deadline);
        let silent = self.runtime.last_beat.elapsed();
        if let Some(pid) = self.runtime.died() {
            self.abort = Some(Abort::RuntimeExited { pid });
        } else if silent > self.runtime_deadline {
            self.abort = Some(Abort::RuntimeSilent { silent });
        }
        while let Ok(Some(g)) = self.goals.next() {
            match g.goal_kind() {
                Ok(GoalKind::Hold) => self.abort = Some(Abort::Hold { goal: g.id }),
                Ok(GoalKind::Stop) => self.abort = Some(Abort::Stop { goal: g.id }),
                // One motion at a time: another is answered, not dropped.
                _ => send_status(
                    self.status_tx,
                    GoalStatus::Refused,
                    g.id,
                    &format!("busy with goal {}", self.busy_with),
                ),
            }
        }
        if let Some((bad, why)) = self.goals.rejected() {
            send_status(self.status_tx, GoalStatus::Refused, bad.id, &format!("malformed goal dropped: {why}"));
        }
    }
}

/// Say `state` of goal `id` with `reason`. A failed send is not an error: what the arm
/// does never waits on its statuses being read.
fn send_status(tx: &Sender<ArmStatus>, state: GoalStatus, id: u64, reason: &str) {
    let _ = tx.send(ArmStatus::new(state, id, reason));
}

/// The arm as the executor sees it: the backend under the watch. After an abort every
/// later control loop is refused, so the executor's remaining phases end at once.
struct Supervised<'a, B: Backend> {
    arm: &'a mut B,
    watch: Watch<'a>,
}

impl<B: Backend> Arm for Supervised<'_, B> {
    fn read_once(&mut self) -> Result<RobotState, ArmError> {
        self.arm.refresh().map_err(|e| ArmError::Backend(imagemanip_hal::BackendError::new(e)))?;
        Ok(self.arm.state())
    }
    fn control_torques(&mut self, callback: &mut dyn FnMut(&RobotState, Duration) -> Torques) -> Result<(), ArmError> {
        if let Some(a) = &self.watch.abort {
            return Err(ArmError::Aborted(a.clone()));
        }
        let watch = &mut self.watch;
        self.arm.control_torques(&mut |s, dt| {
            watch.tick(s);
            if watch.abort.is_some() {
                return Torques::finished([0.0; 7]);
            }
            callback(s, dt)
        })?;
        match &self.watch.abort {
            Some(a) => Err(ArmError::Aborted(a.clone())),
            None => Ok(()),
        }
    }
    fn set_collision_behavior(&mut self, t: CollisionThresholds) -> Result<(), ArmError> {
        self.arm.set_collision_behavior(t)
    }
    fn stop(&mut self) -> Result<(), ArmError> {
        self.arm.stop()
    }
    fn automatic_error_recovery(&mut self) -> Result<(), ArmError> {
        self.arm.automatic_error_recovery()
    }
}

/// A safe stop for `why`, once any motion has ended: say so (HOLDING), hold (the
/// robot's own hold, state still published at 1 kHz) until at rest or `SAFE_STOP_HOLD`,
/// then stop, and say how long it held and the fastest joint speed at its start and at
/// the stop (STOPPED). `report(state, reason)` publishes a status.
fn safe_stop<B: Backend>(
    arm: &mut B,
    state_tx: &Sender<RobotStateMsg>,
    seq: &mut u64,
    why: &str,
    report: &dyn Fn(GoalStatus, &str),
) {
    report(GoalStatus::Holding, &format!("{why}: holding"));
    let t = Instant::now();
    let fastest = |s: &RobotState| s.dq.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let mut first = None;
    let last = loop {
        let _ = arm.refresh();
        let s = arm.state();
        *seq += 1;
        let _ = state_tx.send(to_msg(&s, *seq, arm.measured_ns()));
        let v = fastest(&s);
        first.get_or_insert(v);
        if v < AT_REST || t.elapsed() >= SAFE_STOP_HOLD {
            break v;
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    let held = t.elapsed();
    let _ = arm.stop();
    report(
        GoalStatus::Stopped,
        &format!(
            "{why}: safe stop: held {:.1} ms (fastest joint {:.3} -> {last:.3} rad/s), then stopped",
            held.as_secs_f64() * 1e3,
            first.unwrap_or(last)
        ),
    );
}

pub fn run(config: &DeployConfig) -> Result<(), ArmProcessError> {
    imagemanip_link::shutdown::install();
    for w in imagemanip_link::config::realtime(config.arm.cpu, config.arm.priority) {
        eprintln!("imagemanip-arm: warning: {w}");
    }
    let links = Links::new(&config.prefix, "arm")?;
    let f = &config.arm.fci;
    match config.arm.backend {
        ArmBackend::Sim => {
            let thresholds = CollisionThresholds {
                joint_torque: f.upper_torque_thresholds,
                cartesian_force: f.upper_force_thresholds,
            };
            let mut arm = link_arm(&links, thresholds)?;
            // The robot's 1 kHz: the loop is paced to wall-clock time (the simulator steps in lock-step).
            arm.firmware.realtime = true;
            // This arm's firmware is ours: the workspace is its virtual walls too.
            arm.firmware.walls = Some((config.arm.workspace_min, config.arm.workspace_max));
            let gripper = LinkGripper::connect(&links)?;
            serve(config, &links, arm, gripper)
        }
        ArmBackend::Fci => {
            let robot = &config.arm.robot;
            let at = |source| ArmProcessError::Robot { robot: robot.clone(), source };
            let mut arm = FciArm::connect(robot).map_err(at)?;
            arm.apply(&fci_setup(f)).map_err(at)?;
            arm.realtime = RealtimeConfig {
                policy: match config.arm.realtime {
                    Realtime::Enforce => RealtimePolicy::Enforce,
                    Realtime::Ignore => RealtimePolicy::Ignore,
                },
                cpu: usize::try_from(config.arm.cpu).ok(),
            };
            let gripper = FciGripper::connect(robot).map_err(at)?;
            eprintln!(
                "imagemanip-arm: FCI robot {robot}: protocol {}, hand protocol {}",
                arm.server_version(),
                gripper.server_version()
            );
            serve(config, &links, arm, gripper)
        }
    }
}

/// Why motion goal `g` must not run, if it must not (its form was checked on receipt):
/// the robot in reflex (nothing moves until a RECOVER), a pose of the motion outside the
/// workspace, or the goal too old.
fn refusal(
    config: &DeployConfig,
    executor: &Executor,
    hand_eye: &Isometry3<f64>,
    now: &RobotState,
    g: &ArmGoal,
) -> Option<String> {
    if now.robot_mode == imagemanip_hal::RobotMode::Reflex {
        return Some(format!("the robot is in reflex ({}): send RECOVER first", now.current_errors));
    }
    let (min, max) = (&config.arm.workspace_min, &config.arm.workspace_max);
    let outside = match g.goal_kind() {
        Ok(GoalKind::MoveCamera) => {
            let Some(camera) = from_column_major(&g.pose) else {
                return Some("the camera pose is not a rigid transform".into());
            };
            let hand = camera * hand_eye.inverse();
            if !config.in_workspace(&camera.translation.vector.into()) {
                Some(format!("camera position {:.3?} outside the workspace", camera.translation.vector.as_slice()))
            } else if !config.in_workspace(&hand.translation.vector.into()) {
                Some(format!(
                    "hand position {:.3?} for that camera pose outside the workspace",
                    hand.translation.vector.as_slice()
                ))
            } else {
                None
            }
        }
        // The whole motion, not only X: every pose the executor will command.
        _ => executor.envelope(&action_of(g)).outside(min, max).map(|(what, p)| {
            let long = if g.long_horizon != 0 { " (with the long-horizon path around it)" } else { "" };
            format!("{what} {:.3?}{long} outside the workspace", p.as_slice())
        }),
    };
    outside.or_else(|| stale(g))
}

/// The arm process on its backend: the links, the executor, and whom it serves.
struct ArmProcess<'a, B: Backend, G: Gripper> {
    config: &'a DeployConfig,
    arm: B,
    gripper: G,
    state_tx: Sender<RobotStateMsg>,
    status_tx: Sender<ArmStatus>,
    goals: Receiver<ArmGoal>,
    heartbeat: Receiver<Heartbeat>,
    executor: Executor,
    hand_eye: Isometry3<f64>,
    /// The runtime's heartbeat deadline.
    deadline: Duration,
    seq: u64,
    runtime: Served,
    runtime_alive: bool,
}

/// The process's loop on its backend: idle publishing, goals validated and executed.
fn serve<B: Backend, G: Gripper>(
    config: &DeployConfig,
    links: &Links,
    arm: B,
    gripper: G,
) -> Result<(), ArmProcessError> {
    // DeployConfig::parse checked it is rigid.
    let mut hand_eye = [0.0; 16];
    hand_eye.copy_from_slice(Matrix4::from_row_slice(&config.camera.hand_eye).as_slice());
    let hand_eye = from_column_major(&hand_eye).ok_or(ArmProcessError::HandEye)?;
    let deadline = Duration::from_millis(config.arm.runtime_deadline_ms);
    let mut p = ArmProcess {
        config,
        arm,
        gripper,
        state_tx: links.sender::<RobotStateMsg>(&STATE)?,
        status_tx: links.sender::<ArmStatus>(&STATUS)?,
        goals: links.receiver::<ArmGoal>(&GOALS)?,
        heartbeat: links.receiver::<Heartbeat>(&HEARTBEAT)?,
        executor: Executor::new(ExecConfig::default()),
        hand_eye,
        deadline,
        seq: 0,
        runtime: Served { pid: None, process: None, last_beat: Instant::now() - deadline * 2, foreign: 0 },
        runtime_alive: false,
    };
    eprintln!("imagemanip-arm: prefix {}, backend {:?}", config.prefix, config.arm.backend);
    loop {
        if let Some(sig) = imagemanip_link::shutdown::requested() {
            let why = format!("{sig}: shutting down");
            p.safe_stop(0, &why);
            eprintln!("imagemanip-arm: {why}: held, stopped");
            return Ok(());
        }
        p.idle_tick()?;
        let next = p.goals.next()?;
        if let Some((bad, why)) = p.goals.rejected() {
            p.status(GoalStatus::Refused, bad.id, &format!("malformed goal dropped: {why}"), &|_| {});
        }
        let Some(g) = next else {
            std::thread::sleep(Duration::from_millis(1));
            continue;
        };
        // A goal is its runtime alive, and the runtime served: its first motion must not
        // be aborted for a silence that ended with this goal (a runtime whose prior took
        // longer than the deadline after its last heartbeat).
        p.runtime.goal_from(g.pid);
        p.runtime_alive = true;
        if !p.answer_at_once(&g) {
            p.motion(&g);
        }
    }
}

impl<B: Backend, G: Gripper> ArmProcess<'_, B, G> {
    /// Say `state` of goal `id`; `f` fills in the rest.
    fn status(&self, state: GoalStatus, id: u64, reason: &str, f: &dyn Fn(&mut ArmStatus)) {
        let mut s = ArmStatus::new(state, id, reason);
        f(&mut s);
        let _ = self.status_tx.send(s);
    }

    fn safe_stop(&mut self, goal: u64, why: &str) {
        let tx = &self.status_tx;
        let report = |state: GoalStatus, r: &str| send_status(tx, state, goal, r);
        safe_stop(&mut self.arm, &self.state_tx, &mut self.seq, why, &report);
    }

    /// Between motions: the robot holds; its state published at 1 kHz; the served
    /// runtime watched (gone: a safe stop). A lost robot ends the process.
    fn idle_tick(&mut self) -> Result<(), ArmProcessError> {
        if let Err(why) = self.arm.refresh() {
            let _ = self.arm.stop();
            self.status(GoalStatus::Stopped, 0, &format!("robot lost: {why}"), &|_| {});
            // A status goes with its publisher: give subscribers polling at 20 Hz or
            // faster the time to take it.
            std::thread::sleep(Duration::from_millis(100));
            return Err(why.into());
        }
        self.seq += 1;
        self.state_tx.send(to_msg(&self.arm.state(), self.seq, self.arm.measured_ns()))?;
        if self.runtime.beat(&mut self.heartbeat, self.deadline) && !self.runtime_alive {
            self.runtime_alive = true;
            self.status(GoalStatus::Holding, 0, "runtime connected", &|_| {});
        }
        let died = self.runtime.died();
        if self.runtime_alive && (died.is_some() || self.runtime.last_beat.elapsed() > self.deadline) {
            self.runtime_alive = false;
            self.runtime.lost();
            let why = match died {
                Some(pid) => format!("runtime (pid {pid}) exited"),
                None => format!("runtime silent for {:?}", self.runtime.last_beat.elapsed()),
            };
            self.safe_stop(0, &why);
        }
        Ok(())
    }

    /// HOLD, STOP and RECOVER, answered at once; false for a motion goal.
    fn answer_at_once(&mut self, g: &ArmGoal) -> bool {
        match g.goal_kind() {
            Ok(GoalKind::Hold) => self.status(GoalStatus::Holding, g.id, "holding", &|_| {}),
            Ok(GoalKind::Stop) => self.safe_stop(g.id, &format!("STOP (goal {})", g.id)),
            Ok(GoalKind::Recover) => {
                let was = self.arm.state().current_errors;
                match self.arm.automatic_error_recovery() {
                    Ok(()) => self.status(GoalStatus::Done, g.id, &format!("recovered (errors were: {was})"), &|_| {}),
                    Err(e) => self.status(GoalStatus::Failed, g.id, &format!("recovery: {e}"), &|_| {}),
                }
            }
            Ok(GoalKind::MoveCamera | GoalKind::Execute) | Err(_) => return false,
        }
        true
    }

    /// A motion goal: refused with its reason, or run under the watch to its end, a HOLD
    /// or a safe stop.
    fn motion(&mut self, g: &ArmGoal) {
        if let Some(why) = refusal(self.config, &self.executor, &self.hand_eye, &self.arm.state(), g) {
            self.status(GoalStatus::Refused, g.id, &why, &|_| {});
            return;
        }
        self.status(GoalStatus::Running, g.id, "", &|_| {});
        let mut sup = Supervised {
            arm: &mut self.arm,
            watch: Watch {
                state_tx: &self.state_tx,
                status_tx: &self.status_tx,
                busy_with: g.id,
                goals: &mut self.goals,
                heartbeat: &mut self.heartbeat,
                runtime: &mut self.runtime,
                runtime_deadline: self.deadline,
                seq: &mut self.seq,
                workspace: (self.config.arm.workspace_min, self.config.arm.workspace_max),
                abort: None,
                tick: 0,
            },
        };
        let mut ticks = 0;
        let result = match g.goal_kind() {
            Ok(GoalKind::MoveCamera) => match from_column_major(&g.pose) {
                Some(cam) => {
                    self.executor.move_to(&mut sup, &(cam * self.hand_eye.inverse()), &mut ticks).map(|_| (false, 0.0))
                }
                None => Err(ExecError::Action("the camera pose is not a rigid transform".into())),
            },
            _ => self.executor.execute(&mut sup, &mut self.gripper, &action_of(g)).map(|o| (o.contact, o.moved)),
        };
        // The executor returns its first error, so an abort comes back as the motion's
        // result; the watch's own record covers an executor that would swallow it.
        let abort = match &result {
            Err(ExecError::Arm { source: ArmError::Aborted(a), .. }) => Some(a.clone()),
            _ => sup.watch.abort.clone(),
        };
        if self.runtime.last_beat.elapsed() > self.deadline || self.runtime.died().is_some() {
            self.runtime_alive = false; // the safe stop below is the one for this silence
            self.runtime.lost();
        }
        match (result, abort) {
            (_, Some(a)) if a.holds() => self.status(GoalStatus::Holding, g.id, &format!("motion ended: {a}"), &|_| {}),
            (_, Some(a)) => self.safe_stop(g.id, &format!("motion ended: {a}")),
            (Ok((contact, moved)), None) => self.status(GoalStatus::Done, g.id, "", &|s| {
                s.contact = contact as u32;
                s.moved = moved;
                s.progress = 1.0;
            }),
            // A reflex stays until a RECOVER goal (as libfranka's recovery is an explicit call).
            (Err(err), None) => self.status(GoalStatus::Failed, g.id, &err.to_string(), &|_| {}),
        }
    }
}
