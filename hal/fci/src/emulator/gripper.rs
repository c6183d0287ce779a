//! The Franka Hand's side of its protocol version 3 on a HAL `Gripper`: TCP commands on
//! HOST:1338 answered when the fingers stop, and the hand's state over UDP at 100 Hz.

use super::packet_log::PacketLog;
use crate::error::FciError;
use crate::net::FramedTcp;
use crate::protocol::gripper::*;
use crate::protocol::Field;
use imagemanip_hal::arm::Gripper;
use imagemanip_hal::model::params::GRIPPER_MAX_WIDTH;
use std::net::{IpAddr, SocketAddr, TcpListener, UdpSocket};
use std::time::Duration;

/// The hand's state goes out every this many cycles (100 Hz at the 1 kHz clock).
const STATE_EVERY: u64 = 10;

struct Session {
    tcp: FramedTcp,
    peer: IpAddr,
    udp: Option<SocketAddr>,
}

pub struct GripperServer {
    listener: TcpListener,
    session: Option<Session>,
    udp: UdpSocket,
    version: u16,
    capture: Option<PacketLog>,
    cycles: u64,
    message_id: u32,
    grasped: bool,
    response: [u8; MAX_RESPONSE],
}

impl GripperServer {
    pub fn bind(host: IpAddr, version: u16, capture: Option<PacketLog>) -> Result<Self, FciError> {
        let at = SocketAddr::new(host, COMMAND_PORT);
        let listener =
            TcpListener::bind(at).map_err(FciError::network(format!("Franka Hand emulator: listen on {at}")))?;
        listener.set_nonblocking(true).map_err(FciError::network("listener"))?;
        let udp = UdpSocket::bind(SocketAddr::new(host, 0)).map_err(FciError::network("Franka Hand emulator: UDP"))?;
        Ok(Self {
            listener,
            session: None,
            udp,
            version,
            capture,
            cycles: 0,
            message_id: 0,
            grasped: false,
            response: [0; MAX_RESPONSE],
        })
    }

    /// One cycle: new connections, requests (a motion of the fingers runs to its end
    /// here, as the hand answers when it stops), and every tenth cycle the state.
    pub fn cycle(&mut self, hand: &mut dyn Gripper) -> Result<(), FciError> {
        self.cycles += 1;
        match self.listener.accept() {
            Ok((stream, peer)) if self.session.is_none() => {
                self.session = Some(Session { tcp: FramedTcp::new(stream, 6)?, peer: peer.ip(), udp: None })
            }
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
            Err(e) => return Err(FciError::Network { what: "Franka Hand emulator: accept".into(), source: e }),
        }
        while let Some(s) = self.session.as_mut() {
            let decoded = match s.tcp.next(Duration::ZERO) {
                Ok(None) => break,
                Ok(Some(frame)) => {
                    if let Some(c) = self.capture.as_mut() {
                        c.record("gripper-tcp", frame);
                    }
                    Request::decode(frame)
                }
                Err(_) => {
                    self.session = None;
                    break;
                }
            };
            let ok = match decoded {
                Ok((h, r)) => self.handle(hand, h.command_id, r).is_ok(),
                Err(_) => false,
            };
            if !ok {
                self.session = None;
            }
        }
        if self.cycles.is_multiple_of(STATE_EVERY) {
            self.send_state(hand);
        }
        Ok(())
    }

    fn handle(&mut self, hand: &mut dyn Gripper, id: u32, r: Request) -> Result<(), FciError> {
        let connected = self.session.as_ref().is_some_and(|s| s.udp.is_some());
        if !connected && !matches!(r, Request::Connect(_)) {
            return Err(FciError::Usage("gripper command before Connect".into()));
        }
        let status = match r {
            Request::Connect(c) => {
                let ok = c.version == VERSION && self.version == VERSION;
                self.respond(Command::Connect, id, if ok { 0 } else { 1 }, Some(self.version))?;
                if !ok {
                    return Err(FciError::Version { server: "gripper client", robot: c.version, ours: self.version });
                }
                let s = self.session.as_mut().expect("a request comes on a session");
                s.udp = Some(SocketAddr::new(s.peer, c.udp_port));
                self.send_state(hand);
                return Ok(());
            }
            Request::Homing => {
                self.grasped = false;
                status_of(hand.move_to(GRIPPER_MAX_WIDTH, 0.1).is_ok())
            }
            Request::Move(m) if valid_width(m.width) && m.speed > 0.0 && m.speed.is_finite() => {
                self.grasped = false;
                status_of(hand.move_to(m.width, m.speed).is_ok())
            }
            Request::Grasp(g)
                if valid_width(g.width)
                    && [g.epsilon_inner, g.epsilon_outer, g.speed, g.force]
                        .iter()
                        .all(|v| v.is_finite() && *v >= 0.0) =>
            {
                let held = hand.grasp(g.width, g.speed, g.force, f64::INFINITY).unwrap_or(false);
                let w = hand.width().unwrap_or(f64::NAN);
                self.grasped = held && (g.width - g.epsilon_inner..=g.width + g.epsilon_outer).contains(&w);
                if self.grasped {
                    Status::Success
                } else {
                    Status::Unsuccessful
                }
            }
            Request::Move(_) | Request::Grasp(_) => Status::Fail,
            Request::Stop => Status::Success,
        };
        self.respond(r.command(), id, status as u16, None)
    }

    fn respond(&mut self, command: Command, id: u32, status: u16, version: Option<u16>) -> Result<(), FciError> {
        let n = Response { command, command_id: id, status, version }.encode(&mut self.response);
        match self.session.as_mut() {
            Some(s) => s.tcp.send(&self.response[..n]),
            None => Ok(()),
        }
    }

    fn send_state(&mut self, hand: &mut dyn Gripper) {
        let Some(to) = self.session.as_ref().and_then(|s| s.udp) else { return };
        self.message_id = self.message_id.wrapping_add(1);
        let s = GripperState {
            message_id: self.message_id,
            width: hand.width().unwrap_or(0.0),
            max_width: GRIPPER_MAX_WIDTH,
            is_grasped: self.grasped,
            temperature: 30,
        };
        let mut out = [0u8; GRIPPER_STATE_SIZE];
        s.put(&mut out);
        let _ = self.udp.send_to(&out, to);
    }
}

fn valid_width(w: f64) -> bool {
    (0.0..=GRIPPER_MAX_WIDTH).contains(&w)
}

fn status_of(ok: bool) -> Status {
    if ok {
        Status::Success
    } else {
        Status::Fail
    }
}
