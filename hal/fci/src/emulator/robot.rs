//! The robot side of FCI version 5 on a simulated plant: TCP commands on HOST:1337 and a
//! clocked 1 kHz state stream over UDP, with the robot's mode machine (Idle, Move,
//! Reflex, AutomaticErrorRecovery), the two Move responses, deadline accounting (a
//! cycle whose command did not arrive reuses the last torques; 20 in a row raise
//! `communication_constraints_violation`), and the HAL's firmware checks (limits,
//! collision reflexes) on every tick, as the robot's controller runs them.
//! `RobotServer::cycle` is one millisecond; the caller keeps the clock.

#![allow(non_snake_case)]

use super::faults::Faults;
use super::packet_log::PacketLog;
use crate::error::FciError;
use crate::net::{Datagrams, FramedTcp};
use crate::protocol::errors;
use crate::protocol::robot::*;
use crate::protocol::Field;
use imagemanip_hal::arm::{ArmError, CollisionThresholds};
use imagemanip_hal::firmware::{Firmware, Plant};
use imagemanip_hal::model::kinematics::{from_column_major, to_column_major};
use imagemanip_hal::model::params::{HAND, HAND_YAW, N, TCP_D};
use imagemanip_hal::state::{Errors, RobotState as HalState};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::net::{IpAddr, SocketAddr, TcpListener};
use std::time::Duration;

/// libfranka: about 20 consecutive missed commands stop the robot.
pub const MAX_MISSED: u32 = 20;

/// What the emulator counts, for tests and its log.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ServerStats {
    pub cycles: u64,
    /// Motion cycles whose command arrived in time, and those that reused the last one.
    pub on_time: u64,
    pub missed: u64,
    /// Commands dropped by fault injection.
    pub dropped: u64,
    /// Datagrams refused as malformed, and commands answering an older state.
    pub malformed: u64,
    pub late: u64,
    pub requests: u64,
}

struct Session {
    tcp: FramedTcp,
    peer: IpAddr,
    /// Where states go: the client's address and the UDP port it sent in Connect.
    udp: Option<SocketAddr>,
}

struct Motion {
    id: u32,
    /// Cycles since the first state that showed the motion.
    ticks: u64,
    shown: bool,
    misses: u32,
    tau: [f64; N],
    generator: MotionGeneratorMode,
}

pub struct RobotServer {
    listener: TcpListener,
    session: Option<Session>,
    udp: Datagrams<{ ROBOT_COMMAND_SIZE + 1 }>,
    pub firmware: Firmware,
    version: u16,
    pub faults: Faults,
    capture: Option<PacketLog>,
    motion: Option<Motion>,
    errors: [bool; errors::COUNT],
    reflex_reason: [bool; errors::COUNT],
    recovering: u32,
    /// Cycles the user stop stays pressed (UserStopped: motions refused).
    user_stopped: u64,
    hold: Option<[f64; N]>,
    message_id: u64,
    window: [bool; 100],
    success_rate: f64,
    tau_J_d: [f64; N],
    NE_T_EE: [f64; 16],
    EE_T_K: [f64; 16],
    load: Load,
    collision: CollisionBehavior,
    out: [u8; ROBOT_STATE_SIZE],
    response: [u8; MAX_RESPONSE],
    pub stats: ServerStats,
}

impl RobotServer {
    /// Listen on `host`:1337 (TCP) and send states from `host` (UDP).
    pub fn bind(host: IpAddr, version: u16, faults: Faults, capture: Option<PacketLog>) -> Result<Self, FciError> {
        let at = SocketAddr::new(host, COMMAND_PORT);
        let listener = TcpListener::bind(at).map_err(FciError::network(format!("FCI emulator: listen on {at}")))?;
        listener.set_nonblocking(true).map_err(FciError::network("listener"))?;
        let t = CollisionThresholds::default();
        Ok(Self {
            listener,
            session: None,
            udp: Datagrams::bind(SocketAddr::new(host, 0))?,
            firmware: Firmware::new(t),
            version,
            faults,
            capture,
            motion: None,
            errors: [false; errors::COUNT],
            reflex_reason: [false; errors::COUNT],
            recovering: 0,
            user_stopped: 0,
            hold: None,
            message_id: 0,
            window: [true; 100],
            success_rate: 1.0,
            tau_J_d: [0.0; N],
            NE_T_EE: crate::client::arm::IDENTITY,
            EE_T_K: crate::client::arm::IDENTITY,
            load: Load::default(),
            collision: crate::client::arm::collision_behavior(&t, &t),
            out: [0; ROBOT_STATE_SIZE],
            response: [0; MAX_RESPONSE],
            stats: ServerStats::default(),
        })
    }

    /// Set the reflex thresholds (the robot's own defaults before any client sets them).
    pub fn set_collision(&mut self, t: CollisionThresholds) {
        self.firmware.collision = t;
        self.collision = crate::client::arm::collision_behavior(&t, &t);
    }

    /// The plant was replaced (a new episode): hold it where it is now.
    pub fn reset_hold(&mut self) {
        self.hold = None;
    }

    pub fn connected(&self) -> bool {
        self.session.as_ref().is_some_and(|s| s.udp.is_some())
    }

    pub fn in_motion(&self) -> bool {
        self.motion.is_some()
    }

    /// One millisecond: new connections, TCP requests, the command answering the last
    /// state, one tick of the plant, the next state.
    pub fn cycle(&mut self, plant: &mut dyn Plant) -> Result<(), FciError> {
        self.stats.cycles += 1;
        self.accept()?;
        self.serve_requests(plant);
        let command = self.take_command();
        self.step(plant, command);
        if let Some(d) = self.faults.delay {
            std::thread::sleep(d);
        }
        self.send_state(plant);
        Ok(())
    }

    fn accept(&mut self) -> Result<(), FciError> {
        match self.listener.accept() {
            Ok((stream, peer)) if self.session.is_none() => {
                self.session = Some(Session { tcp: FramedTcp::new(stream, 8)?, peer: peer.ip(), udp: None });
            }
            // One client at a time, as the robot: a second connection is closed at once.
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
            Err(e) => return Err(FciError::Network { what: "FCI emulator: accept".into(), source: e }),
        }
        Ok(())
    }

    fn serve_requests(&mut self, plant: &mut dyn Plant) {
        loop {
            let Some(s) = self.session.as_mut() else { return };
            let decoded = match s.tcp.next(Duration::ZERO) {
                Ok(None) => return,
                Ok(Some(frame)) => {
                    if let Some(c) = self.capture.as_mut() {
                        c.record("tcp", frame);
                    }
                    Request::decode(frame)
                }
                Err(FciError::Closed) => {
                    self.lost_client(plant, "the client closed the connection");
                    return;
                }
                Err(e) => {
                    self.lost_client(plant, &e.to_string());
                    return;
                }
            };
            self.stats.requests += 1;
            match decoded {
                Ok((h, r)) => {
                    if let Err(e) = self.handle(plant, h.command_id, r) {
                        self.lost_client(plant, &e.to_string());
                        return;
                    }
                }
                // A framing the robot cannot follow ends the connection.
                Err(e) => {
                    self.lost_client(plant, &format!("malformed request: {e}"));
                    return;
                }
            }
        }
    }

    /// The client is gone (closed, malformed, or a fault): a motion under way ends and
    /// the robot holds.
    fn lost_client(&mut self, plant: &mut dyn Plant, why: &str) {
        eprintln!("fci emulator: client gone: {why}");
        if self.motion.take().is_some() {
            self.firmware.finish_motion();
            self.hold = Some(plant.sense().q);
        }
        self.session = None;
    }

    fn respond(&mut self, command: Command, id: u32, status: u8, body: ResponseBody) -> Result<(), FciError> {
        let n = Response { command, command_id: id, status, body }.encode(&mut self.response);
        match self.session.as_mut() {
            Some(s) => s.tcp.send(&self.response[..n]),
            None => Ok(()),
        }
    }

    fn handle(&mut self, plant: &mut dyn Plant, id: u32, r: Request) -> Result<(), FciError> {
        let c = r.command();
        let moving = self.motion.is_some();
        if !self.connected() && !matches!(r, Request::Connect(_)) {
            return Err(FciError::Usage(format!("{c:?} before Connect")));
        }
        match r {
            Request::Connect(req) => {
                let ok = req.version == VERSION && self.version == VERSION;
                let status = if ok { ConnectStatus::Success } else { ConnectStatus::IncompatibleLibraryVersion };
                self.respond(c, id, status as u8, ResponseBody::Version(self.version))?;
                if !ok {
                    return Err(FciError::Version { server: "client", robot: req.version, ours: self.version });
                }
                let s = self.session.as_mut().expect("a request comes on a session");
                s.udp = Some(SocketAddr::new(s.peer, req.udp_port));
            }
            Request::Move(m) => self.start_motion(id, &m)?,
            Request::StopMove => {
                if let Some(m) = self.motion.take() {
                    self.firmware.finish_motion();
                    self.hold = Some(plant.sense().q);
                    self.respond(Command::Move, m.id, MoveStatus::Preempted as u8, ResponseBody::None)?;
                }
                self.respond(c, id, StopMoveStatus::Success as u8, ResponseBody::None)?;
            }
            Request::AutomaticErrorRecovery => {
                let status = if moving {
                    RecoveryStatus::CommandNotPossibleRejected
                } else {
                    self.firmware.recover();
                    self.errors = [false; errors::COUNT];
                    self.recovering = 2;
                    self.hold = Some(plant.sense().q);
                    RecoveryStatus::Success
                };
                self.respond(c, id, status as u8, ResponseBody::None)?;
            }
            // The project has its own model of the arm: no library to hand out.
            Request::LoadModelLibrary(_) => {
                self.respond(c, id, LoadModelLibraryStatus::Error as u8, ResponseBody::None)?
            }
            setter => {
                let (status, body) = self.set(setter, moving);
                self.respond(c, id, status, body)?;
            }
        }
        Ok(())
    }

    /// A setter request: applied when valid and no motion runs; its status and body.
    fn set(&mut self, r: Request, moving: bool) -> (u8, ResponseBody) {
        let status = |ok: bool| {
            if moving {
                SetterStatus::CommandNotPossibleRejected as u8
            } else if ok {
                SetterStatus::Success as u8
            } else {
                SetterStatus::InvalidArgumentRejected as u8
            }
        };
        // Whether a valid value is taken: not while a motion runs.
        let take = |ok: bool| ok && !moving;
        let s = match r {
            Request::GetCartesianLimit(_) => {
                return (status(true), ResponseBody::CartesianLimit(CartesianLimit::default()))
            }
            Request::SetCollisionBehavior(b) => {
                let ok = b.check_finite().is_ok() && thresholds_valid(&b);
                if take(ok) {
                    self.collision = b;
                    self.firmware.collision = CollisionThresholds {
                        joint_torque: b.upper_torque_thresholds_nominal,
                        cartesian_force: b.upper_force_thresholds_nominal,
                    };
                }
                status(ok)
            }
            Request::SetJointImpedance(j) => status(j.K_theta.iter().all(|k| k.is_finite() && *k >= 0.0)),
            Request::SetCartesianImpedance(k) => status(k.K_x.iter().all(|k| k.is_finite() && *k >= 0.0)),
            Request::SetNEToEE(t) => {
                let ok = from_column_major(&t.NE_T_EE).is_some();
                if take(ok) {
                    self.NE_T_EE = t.NE_T_EE;
                }
                status(ok)
            }
            Request::SetEEToK(t) => {
                let ok = from_column_major(&t.EE_T_K).is_some();
                if take(ok) {
                    self.EE_T_K = t.EE_T_K;
                }
                status(ok)
            }
            Request::SetLoad(l) => {
                let ok = l.check_finite().is_ok() && l.m_load >= 0.0;
                if take(ok) {
                    self.load = l;
                }
                status(ok)
            }
            Request::SetGuidingMode(_) | Request::SetFilters(_) => status(true),
            // Not setters (`handle` answers them): refused if one ever comes here.
            Request::Connect(_)
            | Request::Move(_)
            | Request::StopMove
            | Request::AutomaticErrorRecovery
            | Request::LoadModelLibrary(_) => status(false),
        };
        (s, ResponseBody::None)
    }

    fn start_motion(&mut self, id: u32, m: &MoveRequest) -> Result<(), FciError> {
        let deviations_ok = [m.maximum_path_deviation, m.maximum_goal_pose_deviation]
            .iter()
            .all(|d| d.check_finite().is_ok() && d.translation > 0.0 && d.rotation > 0.0 && d.elbow > 0.0);
        let status = if self.motion.is_some() || self.user_stopped > 0 || self.firmware.begin_motion().is_err() {
            MoveStatus::CommandNotPossibleRejected
        } else if m.controller_mode != MoveControllerMode::ExternalController || !deviations_ok {
            // The emulator runs the torque interface only (any generator, commands ignored).
            self.firmware.finish_motion();
            MoveStatus::InvalidArgumentRejected
        } else {
            MoveStatus::MotionStarted
        };
        self.respond(Command::Move, id, status as u8, ResponseBody::None)?;
        if status == MoveStatus::MotionStarted {
            let generator = match m.motion_generator_mode {
                MoveMotionGeneratorMode::JointPosition => MotionGeneratorMode::JointPosition,
                MoveMotionGeneratorMode::JointVelocity => MotionGeneratorMode::JointVelocity,
                MoveMotionGeneratorMode::CartesianPosition => MotionGeneratorMode::CartesianPosition,
                MoveMotionGeneratorMode::CartesianVelocity => MotionGeneratorMode::CartesianVelocity,
            };
            self.window = [true; 100];
            self.tau_J_d = [0.0; N];
            self.motion = Some(Motion { id, ticks: 0, shown: false, misses: 0, tau: [0.0; N], generator });
        }
        Ok(())
    }

    /// The newest command that answers the last state sent; others are late or malformed.
    fn take_command(&mut self) -> Option<RobotCommand> {
        let mut found = None;
        while let Ok(Some((n, _))) = self.udp.recv(Duration::ZERO) {
            if let Some(c) = self.capture.as_mut() {
                c.record("udp", &self.udp.buf[..n]);
            }
            match RobotCommand::decode(&self.udp.buf[..n]) {
                Ok(c) if c.message_id == self.message_id => found = Some(c),
                Ok(_) => self.stats.late += 1,
                Err(_) => self.stats.malformed += 1,
            }
        }
        let m = self.motion.as_ref()?;
        if found.is_some() && m.shown && self.faults.drops(self.motion_cycles() + 1) {
            self.stats.dropped += 1;
            return None;
        }
        found
    }

    /// Motion cycles since the emulator started, over all motions (where faults count).
    fn motion_cycles(&self) -> u64 {
        self.stats.on_time + self.stats.missed
    }

    fn step(&mut self, plant: &mut dyn Plant, command: Option<RobotCommand>) {
        let Some(m) = self.motion.as_mut() else {
            let q = *self.hold.get_or_insert_with(|| plant.sense().q);
            plant.hold(&q);
            self.recovering = self.recovering.saturating_sub(1);
            self.user_stopped = self.user_stopped.saturating_sub(1);
            return;
        };
        if !m.shown {
            // No state has shown the motion yet: nothing to answer, the robot holds.
            let q = *self.hold.get_or_insert_with(|| plant.sense().q);
            plant.hold(&q);
            return;
        }
        m.ticks += 1;
        let on_time = command.is_some();
        self.window[(m.ticks % 100) as usize] = on_time;
        self.success_rate = self.window.iter().filter(|&&b| b).count() as f64 / 100.0;
        match command {
            Some(c) => {
                self.stats.on_time += 1;
                m.misses = 0;
                m.tau = c.tau_J_d;
                if c.motion.motion_generation_finished {
                    let id = m.id;
                    self.motion = None;
                    self.firmware.finish_motion();
                    self.hold = Some(plant.sense().q);
                    plant.hold(&self.hold.expect("set"));
                    let _ = self.respond(Command::Move, id, MoveStatus::Success as u8, ResponseBody::None);
                    return;
                }
            }
            None => {
                self.stats.missed += 1;
                m.misses += 1;
                if m.misses >= MAX_MISSED {
                    let what = format!("{} commands missed in a row", m.misses);
                    let e = Errors { communication_constraints_violation: true, ..Errors::default() };
                    self.firmware.trip(plant, e, what);
                    self.reflex(plant, e);
                    return;
                }
            }
        }
        let tau = m.tau;
        let cycle = self.stats.on_time + self.stats.missed;
        if let Some((_, cycles)) = self.faults.user_stop.filter(|(at, _)| *at == cycle) {
            // The user stop: the motion ends at once, the robot holds, Move says why.
            let id = m.id;
            self.motion = None;
            self.firmware.finish_motion();
            self.user_stopped = cycles.max(1);
            self.hold = Some(plant.sense().q);
            let _ = self.respond(Command::Move, id, MoveStatus::EmergencyAborted as u8, ResponseBody::None);
            return;
        }
        if self.faults.close_tcp_at == Some(cycle) {
            self.lost_client(plant, "fault injection: TCP closed");
            return;
        }
        let s = self.firmware.state(plant);
        self.tau_J_d = tau;
        if let Err(ArmError::Reflex { errors: e, .. }) = self.firmware.tick(plant, &s, &tau) {
            self.reflex(plant, e);
        }
    }

    /// A reflex ended the motion: the robot is in Reflex with its reasons, braked, and
    /// the Move is answered ReflexAborted.
    fn reflex(&mut self, plant: &mut dyn Plant, e: Errors) {
        let bits = errors::from_hal(&e);
        self.errors = bits;
        self.reflex_reason = bits;
        self.success_rate = 0.0;
        self.hold = Some(plant.sense().q);
        if let Some(m) = self.motion.take() {
            let _ = self.respond(Command::Move, m.id, MoveStatus::ReflexAborted as u8, ResponseBody::None);
        }
    }

    fn send_state(&mut self, plant: &mut dyn Plant) {
        self.message_id += 1;
        if let Some(m) = self.motion.as_mut() {
            m.shown = true;
        }
        let s = self.wire_state(&self.firmware.state(plant));
        s.put(&mut self.out);
        if let Some(to) = self.session.as_ref().and_then(|s| s.udp) {
            if let Some(every) = self.faults.garbage_every.filter(|e| self.stats.cycles.is_multiple_of(*e)) {
                self.send_garbage(to, self.stats.cycles / every);
            }
            // A client whose socket is gone surfaces as ICMP errors here: ignored, the
            // TCP side notices.
            let _ = self.udp.socket.send_to(&self.out, to);
        }
    }

    /// A malformed datagram of kind `k % 6`, with a newer `message_id` than any state.
    fn send_garbage(&mut self, to: SocketAddr, k: u64) {
        let at = |f: &str| RobotState::layout().into_iter().find(|(n, _, _)| *n == f).map_or(0, |x| x.1);
        let mut b = [0u8; ROBOT_STATE_SIZE + 8];
        b[..ROBOT_STATE_SIZE].copy_from_slice(&self.out);
        b[..8].copy_from_slice(&(self.message_id + 1000).to_le_bytes());
        let n = match k % 6 {
            0 => 100,
            1 => ROBOT_STATE_SIZE + 8,
            2 => ROBOT_STATE_SIZE - 1,
            3 => {
                b[at("dq")..at("dq") + 8].copy_from_slice(&f64::NAN.to_le_bytes());
                ROBOT_STATE_SIZE
            }
            4 => {
                b[at("O_T_EE")..at("O_T_EE") + 8].copy_from_slice(&f64::INFINITY.to_le_bytes());
                ROBOT_STATE_SIZE
            }
            _ => {
                b[at("errors")] = 2;
                ROBOT_STATE_SIZE
            }
        };
        let _ = self.udp.socket.send_to(&b[..n], to);
    }

    fn wire_state(&self, h: &HalState) -> RobotState {
        let ne_t_ee = from_column_major(&self.NE_T_EE).unwrap_or_else(Isometry3::identity);
        let o_t_ne = from_column_major(&h.O_T_EE).unwrap_or_else(Isometry3::identity);
        let ee_t_k = from_column_major(&self.EE_T_K).unwrap_or_else(Isometry3::identity);
        let o_t_ee = o_t_ne * ne_t_ee;
        let r_ok = (o_t_ee * ee_t_k).rotation.to_rotation_matrix();
        let f = Vector3::new(h.O_F_ext_hat_K[0], h.O_F_ext_hat_K[1], h.O_F_ext_hat_K[2]);
        let t = Vector3::new(h.O_F_ext_hat_K[3], h.O_F_ext_hat_K[4], h.O_F_ext_hat_K[5]);
        let (fk, tk) = (r_ok.inverse() * f, r_ok.inverse() * t);
        let f_t_ne = flange_to_ne();
        let (mode, generator, controller) = match &self.motion {
            Some(m) => (RobotMode::Move, m.generator, ControllerMode::ExternalController),
            None if self.user_stopped > 0 => (RobotMode::UserStopped, MotionGeneratorMode::Idle, ControllerMode::Other),
            None if self.recovering > 0 => {
                (RobotMode::AutomaticErrorRecovery, MotionGeneratorMode::Idle, ControllerMode::JointImpedance)
            }
            None if self.errors.iter().any(|&b| b) => {
                (RobotMode::Reflex, MotionGeneratorMode::Idle, ControllerMode::JointImpedance)
            }
            None => (RobotMode::Idle, MotionGeneratorMode::Idle, ControllerMode::JointImpedance),
        };
        let lower_t = self.collision.lower_torque_thresholds_nominal;
        let lower_f = self.collision.lower_force_thresholds_nominal;
        let o_t_ee_c = to_column_major(&o_t_ee);
        RobotState {
            message_id: self.message_id,
            O_T_EE: o_t_ee_c,
            O_T_EE_d: o_t_ee_c,
            F_T_EE: to_column_major(&(f_t_ne * ne_t_ee)),
            EE_T_K: self.EE_T_K,
            F_T_NE: to_column_major(&f_t_ne),
            NE_T_EE: self.NE_T_EE,
            m_ee: HAND.mass,
            I_ee: inertia_matrix(&HAND.inertia),
            F_x_Cee: HAND.com,
            m_load: self.load.m_load,
            I_load: self.load.I_load,
            F_x_Cload: self.load.F_x_Cload,
            elbow: [h.q[2], -1.0],
            elbow_d: [h.q[2], -1.0],
            tau_J: h.tau_J,
            tau_J_d: self.tau_J_d,
            q: h.q,
            q_d: h.q,
            dq: h.dq,
            joint_contact: std::array::from_fn(|i| (h.tau_ext_hat_filtered[i].abs() > lower_t[i]) as u8 as f64),
            cartesian_contact: std::array::from_fn(|i| (h.O_F_ext_hat_K[i].abs() > lower_f[i]) as u8 as f64),
            tau_ext_hat_filtered: h.tau_ext_hat_filtered,
            O_F_ext_hat_K: h.O_F_ext_hat_K,
            K_F_ext_hat_K: [fk.x, fk.y, fk.z, tk.x, tk.y, tk.z],
            O_ddP_O: [0.0, 0.0, -imagemanip_hal::model::params::GRAVITY],
            O_T_EE_c: o_t_ee_c,
            theta: h.q,
            dtheta: h.dq,
            motion_generator_mode: generator,
            controller_mode: controller,
            errors: self.errors,
            reflex_reason: self.reflex_reason,
            robot_mode: mode,
            control_command_success_rate: self.success_rate,
            ..RobotState::default()
        }
    }
}

fn thresholds_valid(b: &CollisionBehavior) -> bool {
    let all = [
        &b.lower_torque_thresholds_acceleration[..],
        &b.upper_torque_thresholds_acceleration,
        &b.lower_torque_thresholds_nominal,
        &b.upper_torque_thresholds_nominal,
        &b.lower_force_thresholds_acceleration,
        &b.upper_force_thresholds_acceleration,
        &b.lower_force_thresholds_nominal,
        &b.upper_force_thresholds_nominal,
    ];
    all.iter().all(|a| a.iter().all(|v| *v >= 0.0))
}

/// The Franka Hand on the flange: libfranka's `F_T_NE` with the hand.
fn flange_to_ne() -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(0.0, 0.0, TCP_D), UnitQuaternion::from_euler_angles(0.0, 0.0, HAND_YAW))
}

/// Column-major 3x3 from (xx, yy, zz, xy, xz, yz).
fn inertia_matrix(i: &[f64; 6]) -> [f64; 9] {
    [i[0], i[3], i[4], i[3], i[1], i[5], i[4], i[5], i[2]]
}
