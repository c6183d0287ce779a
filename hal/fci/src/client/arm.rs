//! `FciArm`: the Panda over FCI version 5, behind the HAL's `Arm`, as libfranka 0.9.2's
//! `Robot` runs it: Connect with the version check, `read_once`, and the 1 kHz torque
//! loop (Move with the external controller and the joint-velocity generator at
//! `dq_c = 0`, each command echoing the newest state's `message_id`, libfranka's
//! low-pass and rate limit against the robot's `tau_J_d`, the finish handshake and
//! the Move's second response). Nothing is allocated per tick.

#![allow(non_snake_case)]

use super::stats::LoopStats;
use crate::error::FciError;
use crate::net::{Datagrams, FramedTcp};
use crate::protocol::errors::{self, Names};
use crate::protocol::robot::*;
use crate::protocol::Field;
use crate::realtime::{self, RealtimeConfig};
use imagemanip_hal::arm::{Arm, ArmError, CollisionThresholds, Torques};
use imagemanip_hal::state::{RobotMode as HalMode, RobotState as HalState};
use imagemanip_hal::BackendError;
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

/// A motion's states come every millisecond: this long without one, the robot is gone
/// (it stops itself after 20 missed commands).
const STATE_TIMEOUT: Duration = Duration::from_millis(100);
/// Between motions, how long the robot may be silent before it counts as gone
/// (libfranka's UDP receive timeout).
const IDLE_STATE_TIMEOUT: Duration = Duration::from_secs(1);
/// How long a command's response may take (libfranka waits for TCP up to 60 s; the
/// robot answers setters within milliseconds).
const RESPONSE_TIMEOUT: Duration = Duration::from_secs(5);
/// libfranka's `kMaxTorqueRate` (Nm/s) and `kMaxCutoffFrequency`.
const MAX_TORQUE_RATE: f64 = 1000.0 - 1e-3;
const MAX_CUTOFF_HZ: f64 = 1000.0;
const DT: f64 = 1e-3;

/// What the client sets on the robot after connecting (the TOML config's `[arm.fci]`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Setup {
    pub collision: CollisionBehavior,
    pub joint_impedance: [f64; 7],
    pub cartesian_impedance: [f64; 6],
    /// The end effector in the nominal EE frame (identity: O_T_EE is the Franka Hand's TCP).
    pub NE_T_EE: [f64; 16],
    /// The stiffness frame in the EE frame.
    pub EE_T_K: [f64; 16],
    pub load: Load,
}

pub const IDENTITY: [f64; 16] = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];

/// `setCollisionBehavior`'s four-array form: one level for both phases.
pub fn collision_behavior(lower: &CollisionThresholds, upper: &CollisionThresholds) -> CollisionBehavior {
    CollisionBehavior {
        lower_torque_thresholds_acceleration: lower.joint_torque,
        upper_torque_thresholds_acceleration: upper.joint_torque,
        lower_torque_thresholds_nominal: lower.joint_torque,
        upper_torque_thresholds_nominal: upper.joint_torque,
        lower_force_thresholds_acceleration: lower.cartesian_force,
        upper_force_thresholds_acceleration: upper.cartesian_force,
        lower_force_thresholds_nominal: lower.cartesian_force,
        upper_force_thresholds_nominal: upper.cartesian_force,
    }
}

impl Default for Setup {
    /// libfranka's examples' values (`setDefaultBehavior` and the impedances).
    fn default() -> Self {
        let t = CollisionThresholds::default();
        Self {
            collision: collision_behavior(&t, &t),
            joint_impedance: [3000.0, 3000.0, 3000.0, 2500.0, 2500.0, 2000.0, 2000.0],
            cartesian_impedance: [3000.0, 3000.0, 3000.0, 300.0, 300.0, 300.0],
            NE_T_EE: IDENTITY,
            EE_T_K: IDENTITY,
            load: Load::default(),
        }
    }
}

pub struct FciArm {
    tcp: FramedTcp,
    udp: Datagrams<{ ROBOT_STATE_SIZE + 1 }>,
    robot_udp: SocketAddr,
    next_id: u32,
    /// Responses read while waiting for another (a Move's end arrives any time).
    pending: [Option<Response>; 8],
    state: RobotState,
    state_at: Instant,
    out: [u8; ROBOT_COMMAND_SIZE],
    request: [u8; MAX_REQUEST],
    server_version: u16,
    /// libfranka's `control(..., limit_rate, cutoff_frequency)`.
    pub limit_rate: bool,
    pub cutoff_hz: f64,
    pub realtime: RealtimeConfig,
    realtime_entered: bool,
    pub stats: LoopStats,
}

impl FciArm {
    /// Connect to the robot at `host` (port 1337), check its protocol version, and
    /// take its first state.
    pub fn connect(host: &str) -> Result<Self, FciError> {
        let addr = (host, COMMAND_PORT)
            .to_socket_addrs()
            .map_err(FciError::network(format!("robot address {host}")))?
            .next()
            .ok_or_else(|| FciError::Usage(format!("robot address {host}: no address")))?;
        let stream = TcpStream::connect_timeout(&addr, Duration::from_secs(5)).map_err(|e| FciError::Network {
            what: format!(
                "connect to FCI at {addr} (is the robot's FCI mode on, or `imagemanip-sim serve --fci` running?)"
            ),
            source: e,
        })?;
        let udp = Datagrams::bind("0.0.0.0:0".parse().expect("address"))?;
        let udp_port = udp.socket.local_addr().map_err(FciError::network("UDP"))?.port();
        let mut arm = Self {
            tcp: FramedTcp::new(stream, 8)?,
            udp,
            robot_udp: addr,
            next_id: 0,
            pending: [None; 8],
            state: RobotState::default(),
            state_at: Instant::now(),
            out: [0; ROBOT_COMMAND_SIZE],
            request: [0; MAX_REQUEST],
            server_version: 0,
            limit_rate: true,
            cutoff_hz: 100.0,
            realtime: RealtimeConfig::default(),
            realtime_entered: false,
            stats: LoopStats::new(),
        };
        let id = arm.send(Request::Connect(ConnectRequest { version: VERSION, udp_port }))?;
        let r = arm.await_response(id, RESPONSE_TIMEOUT)?;
        let ResponseBody::Version(robot) = r.body else { unreachable!("Connect responses carry a version") };
        match ConnectStatus::try_from(r.status)? {
            ConnectStatus::Success if robot == VERSION => {}
            _ => return Err(FciError::Version { server: "robot", robot, ours: VERSION }),
        }
        arm.server_version = robot;
        arm.receive_state(Duration::from_secs(1))?;
        Ok(arm)
    }

    pub fn server_version(&self) -> u16 {
        self.server_version
    }

    /// The local UDP port the robot sends states to.
    pub fn udp_port(&self) -> u16 {
        self.udp.socket.local_addr().map(|a| a.port()).unwrap_or(0)
    }

    /// The newest state as the robot sent it (every field of version 5).
    pub fn wire_state(&self) -> &RobotState {
        &self.state
    }

    /// The setters, in libfranka's order of a typical set-up.
    pub fn apply(&mut self, s: &Setup) -> Result<(), FciError> {
        self.setter(Request::SetCollisionBehavior(s.collision), "SetCollisionBehavior")?;
        self.setter(Request::SetJointImpedance(JointImpedance { K_theta: s.joint_impedance }), "SetJointImpedance")?;
        self.setter(
            Request::SetCartesianImpedance(CartesianImpedance { K_x: s.cartesian_impedance }),
            "SetCartesianImpedance",
        )?;
        self.setter(Request::SetNEToEE(NEToEE { NE_T_EE: s.NE_T_EE }), "SetNEToEE")?;
        self.setter(Request::SetEEToK(EEToK { EE_T_K: s.EE_T_K }), "SetEEToK")?;
        self.setter(Request::SetLoad(s.load), "SetLoad")
    }

    fn setter(&mut self, r: Request, name: &'static str) -> Result<(), FciError> {
        let id = self.send(r)?;
        let resp = self.await_response(id, RESPONSE_TIMEOUT)?;
        match SetterStatus::try_from(resp.status)? {
            SetterStatus::Success => Ok(()),
            s => Err(FciError::Refused {
                command: name,
                status: format!("{s:?} (robot mode {:?})", self.state.robot_mode),
            }),
        }
    }

    fn send(&mut self, r: Request) -> Result<u32, FciError> {
        let id = self.next_id;
        self.next_id += 1;
        let n = r.encode(id, &mut self.request);
        self.tcp.send(&self.request[..n])?;
        Ok(id)
    }

    fn take_pending(&mut self, id: u32) -> Option<Response> {
        self.pending.iter_mut().find(|p| p.is_some_and(|r| r.command_id == id)).and_then(Option::take)
    }

    /// The response to `id` if it has arrived; others are kept for later.
    fn try_response(&mut self, id: u32, wait: Duration) -> Result<Option<Response>, FciError> {
        if let Some(r) = self.take_pending(id) {
            return Ok(Some(r));
        }
        let start = Instant::now();
        loop {
            let Some(frame) = self.tcp.next(wait.saturating_sub(start.elapsed()))? else { return Ok(None) };
            let r = Response::decode(frame)?;
            if r.command_id == id {
                return Ok(Some(r));
            }
            match self.pending.iter_mut().find(|p| p.is_none()) {
                Some(slot) => *slot = Some(r),
                None => return Err(FciError::Timeout("more than 8 unclaimed responses from the robot".into())),
            }
        }
    }

    fn await_response(&mut self, id: u32, timeout: Duration) -> Result<Response, FciError> {
        self.try_response(id, timeout)?
            .ok_or_else(|| FciError::Timeout(format!("no response to command {id} within {timeout:?}")))
    }

    /// The newest state: drain what has arrived, else wait up to `timeout` for one
    /// newer than the last. Malformed datagrams are dropped and counted.
    fn receive_state(&mut self, timeout: Duration) -> Result<(), FciError> {
        let last = self.state.message_id;
        let start = Instant::now();
        let mut wait = Duration::ZERO;
        loop {
            match self.udp.recv(wait)? {
                // Only the robot's address speaks for the robot.
                Some((_, from)) if from.ip() != self.robot_udp.ip() => self.stats.foreign += 1,
                Some((n, from)) => match RobotState::decode(&self.udp.buf[..n]) {
                    Ok(s) if s.message_id > self.state.message_id => {
                        self.state = s;
                        self.state_at = Instant::now();
                        self.robot_udp = from;
                    }
                    Ok(_) => {}
                    Err(_) => self.stats.malformed += 1,
                },
                None if self.state.message_id > last => return Ok(()),
                None if start.elapsed() >= timeout => {
                    return Err(FciError::Timeout(format!("no robot state for {timeout:?}")));
                }
                None => wait = timeout.saturating_sub(start.elapsed()).min(Duration::from_millis(5)),
            }
            if self.state.message_id > last {
                wait = Duration::ZERO;
            }
        }
    }

    /// Take the states that have arrived, without waiting (between motions, where
    /// nothing waits for them). A robot silent for 1 s (libfranka's UDP timeout), or a
    /// closed connection, is an error: the robot is gone.
    /// How long ago the newest state arrived: the age of what `state` says.
    pub fn state_age(&self) -> Duration {
        self.state_at.elapsed()
    }

    pub fn poll(&mut self) -> Result<(), FciError> {
        if self.tcp.closed() {
            return Err(FciError::Closed);
        }
        match self.receive_state(Duration::ZERO) {
            Ok(()) => Ok(()),
            Err(FciError::Timeout(_)) if self.state_at.elapsed() < IDLE_STATE_TIMEOUT => Ok(()),
            Err(FciError::Timeout(_)) => {
                Err(FciError::Timeout(format!("no robot state for {:?}", self.state_at.elapsed())))
            }
            Err(e) => Err(e),
        }
    }

    /// The newest state, in the HAL's terms.
    pub fn state(&self) -> HalState {
        to_hal(&self.state)
    }

    fn running(&self) -> bool {
        self.state.motion_generator_mode != MotionGeneratorMode::Idle
            || self.state.controller_mode == ControllerMode::ExternalController
    }

    /// libfranka's `throwOnMotionError`: a state that no longer shows our motion means
    /// the Move has ended; its response says how.
    fn check_motion(&mut self, move_id: u32) -> Result<(), ArmError> {
        let s = &self.state;
        if s.robot_mode == RobotMode::Move
            && s.motion_generator_mode == MotionGeneratorMode::JointVelocity
            && s.controller_mode == ControllerMode::ExternalController
        {
            return Ok(());
        }
        let r = self.await_response(move_id, Duration::from_secs(1))?;
        Err(self.move_ended(r.status))
    }

    fn move_ended(&self, status: u8) -> ArmError {
        match MoveStatus::try_from(status) {
            Ok(MoveStatus::ReflexAborted) => ArmError::Reflex {
                errors: errors::to_hal(&self.state.reflex_reason),
                what: format!("Move command aborted: motion aborted by reflex! {}", Names(&self.state.reflex_reason)),
            },
            Ok(status) => FciError::MoveEnded { status, mode: self.state.robot_mode }.into(),
            Err(e) => FciError::from(e).into(),
        }
    }

    /// libfranka's `spinControl`: low-pass, rate limit against the robot's last
    /// commanded torques, finiteness.
    fn shape(&self, tau: [f64; 7]) -> Result<[f64; 7], ArmError> {
        let last = self.state.tau_J_d;
        let mut out = tau;
        for i in 0..7 {
            if !tau[i].is_finite() {
                return Err(ArmError::NonFiniteTorque { joint: i + 1, value: tau[i] });
            }
            if self.cutoff_hz < MAX_CUTOFF_HZ {
                let gain = DT / (DT + 1.0 / (2.0 * std::f64::consts::PI * self.cutoff_hz));
                out[i] = gain * out[i] + (1.0 - gain) * last[i];
            }
            if self.limit_rate {
                out[i] = last[i] + ((out[i] - last[i]) / DT).clamp(-MAX_TORQUE_RATE, MAX_TORQUE_RATE) * DT;
            }
        }
        Ok(out)
    }

    fn send_command(&mut self, tau: &[f64; 7], finished: bool) -> Result<(), FciError> {
        let c = RobotCommand {
            message_id: self.state.message_id,
            motion: MotionGeneratorCommand { motion_generation_finished: finished, ..Default::default() },
            tau_J_d: *tau,
        };
        c.put(&mut self.out);
        self.udp.socket.send_to(&self.out, self.robot_udp).map_err(FciError::network("UDP send"))?;
        Ok(())
    }

    fn start_motion(&mut self) -> Result<u32, ArmError> {
        let m = MoveRequest {
            controller_mode: MoveControllerMode::ExternalController,
            motion_generator_mode: MoveMotionGeneratorMode::JointVelocity,
            maximum_path_deviation: DEFAULT_DEVIATION,
            maximum_goal_pose_deviation: DEFAULT_DEVIATION,
        };
        let id = self.send(Request::Move(m))?;
        let r = self.await_response(id, RESPONSE_TIMEOUT)?;
        match MoveStatus::try_from(r.status).map_err(FciError::from)? {
            MoveStatus::MotionStarted => {}
            _ if self.state.robot_mode == RobotMode::Reflex => return Err(ArmError::NeedsRecovery),
            _ => return Err(self.move_ended(r.status)),
        }
        let t = Instant::now();
        while !(self.state.motion_generator_mode == MotionGeneratorMode::JointVelocity
            && self.state.controller_mode == ControllerMode::ExternalController)
        {
            if let Some(r) = self.try_response(id, Duration::ZERO)? {
                return Err(self.move_ended(r.status));
            }
            if t.elapsed() > STATE_TIMEOUT {
                return Err(FciError::Timeout(
                    "the robot said MotionStarted but its state never showed the motion".into(),
                )
                .into());
            }
            self.receive_state(STATE_TIMEOUT)?;
        }
        Ok(id)
    }

    /// The torque loop proper: from the first state of the motion to the finish.
    fn spin(&mut self, id: u32, callback: &mut dyn FnMut(&HalState, Duration) -> Torques) -> Result<(), ArmError> {
        let mut prev = self.state.message_id;
        let mut period = Duration::ZERO;
        loop {
            let arrived = Instant::now();
            self.check_motion(id)?;
            self.stats.success_rate(self.state.control_command_success_rate);
            let out = callback(&to_hal(&self.state), period);
            let tau = self.shape(out.tau_J)?;
            self.send_command(&tau, out.finished)?;
            self.stats.tick(arrived.elapsed());
            if out.finished {
                return self.finish(id, &tau);
            }
            if self.tcp.closed() {
                return Err(FciError::Closed.into());
            }
            self.receive_state(STATE_TIMEOUT)?;
            let gap = self.state.message_id - prev;
            self.stats.lost_states += gap - 1;
            period = Duration::from_millis(gap);
            prev = self.state.message_id;
        }
    }

    /// libfranka's `finishMotion`: `motion_generation_finished` until the state shows
    /// the motion gone, then the Move's second response.
    fn finish(&mut self, id: u32, tau: &[f64; 7]) -> Result<(), ArmError> {
        loop {
            self.receive_state(STATE_TIMEOUT)?;
            if !self.running() {
                break;
            }
            self.send_command(tau, true)?;
        }
        let r = self.await_response(id, Duration::from_secs(1))?;
        match MoveStatus::try_from(r.status).map_err(FciError::from)? {
            MoveStatus::Success => Ok(()),
            _ => Err(self.move_ended(r.status)),
        }
    }

    /// libfranka's `cancelMotion`: StopMove, wait for the motion to leave the state,
    /// consume the Move's response if it came.
    fn cancel(&mut self, id: u32) {
        let Ok(stop) = self.send(Request::StopMove) else { return };
        let _ = self.await_response(stop, Duration::from_secs(1));
        let t = Instant::now();
        while self.running() && t.elapsed() < Duration::from_millis(200) {
            if self.receive_state(STATE_TIMEOUT).is_err() {
                break;
            }
        }
        let _ = self.try_response(id, Duration::from_millis(10));
    }
}

impl From<FciError> for ArmError {
    fn from(e: FciError) -> Self {
        ArmError::Backend(BackendError::new(e))
    }
}

/// The HAL's state from the robot's.
pub fn to_hal(s: &RobotState) -> HalState {
    HalState {
        q: s.q,
        dq: s.dq,
        tau_J: s.tau_J,
        tau_ext_hat_filtered: s.tau_ext_hat_filtered,
        O_T_EE: s.O_T_EE,
        O_F_ext_hat_K: s.O_F_ext_hat_K,
        K_F_ext_hat_K: s.K_F_ext_hat_K,
        time: Duration::from_millis(s.message_id),
        robot_mode: match s.robot_mode {
            RobotMode::Other => HalMode::Other,
            RobotMode::Idle => HalMode::Idle,
            RobotMode::Move => HalMode::Move,
            RobotMode::Guiding => HalMode::Guiding,
            RobotMode::Reflex => HalMode::Reflex,
            RobotMode::UserStopped => HalMode::UserStopped,
            RobotMode::AutomaticErrorRecovery => HalMode::AutomaticErrorRecovery,
        },
        current_errors: errors::to_hal(&s.errors),
        control_command_success_rate: s.control_command_success_rate,
    }
}

impl Arm for FciArm {
    fn read_once(&mut self) -> Result<HalState, ArmError> {
        self.receive_state(Duration::from_secs(1))?;
        Ok(to_hal(&self.state))
    }

    fn control_torques(&mut self, callback: &mut dyn FnMut(&HalState, Duration) -> Torques) -> Result<(), ArmError> {
        // Once, on the thread that runs the loops (libfranka does it per loop).
        if !self.realtime_entered {
            for w in realtime::enter(&self.realtime)? {
                eprintln!("fci: real time not fully set up: {w}");
            }
            self.realtime_entered = true;
        }
        self.receive_state(STATE_TIMEOUT)?;
        let id = self.start_motion()?;
        let r = self.spin(id, callback);
        if r.is_err() && self.running() {
            self.cancel(id);
        }
        r
    }

    fn set_collision_behavior(&mut self, t: CollisionThresholds) -> Result<(), ArmError> {
        Ok(self.setter(Request::SetCollisionBehavior(collision_behavior(&t, &t)), "SetCollisionBehavior")?)
    }

    fn stop(&mut self) -> Result<(), ArmError> {
        let id = self.send(Request::StopMove)?;
        let r = self.await_response(id, RESPONSE_TIMEOUT)?;
        match StopMoveStatus::try_from(r.status).map_err(FciError::from)? {
            StopMoveStatus::Success => Ok(()),
            s => Err(FciError::Refused { command: "StopMove", status: format!("{s:?}") }.into()),
        }
    }

    fn automatic_error_recovery(&mut self) -> Result<(), ArmError> {
        let id = self.send(Request::AutomaticErrorRecovery)?;
        let r = self.await_response(id, RESPONSE_TIMEOUT)?;
        match RecoveryStatus::try_from(r.status).map_err(FciError::from)? {
            RecoveryStatus::Success => Ok(()),
            s => Err(FciError::Refused { command: "AutomaticErrorRecovery", status: format!("{s:?}") }.into()),
        }
    }
}
