//! The Franka Hand's server, protocol version 3: `research_interface/gripper/types.h`
//! (TCP and UDP on port 1338).

use super::wire::{exact_size, wire_enum, wire_struct, Field, WireError};

pub const VERSION: u16 = 3;
pub const COMMAND_PORT: u16 = 1338;

wire_enum!(
    /// `gripper::Command`.
    Command: u16 { Connect = 0, Homing = 1, Grasp = 2, Move = 3, Stop = 4 }
);
wire_enum!(
    /// `CommandBase::Status`, u16 (Connect's: Success or IncompatibleLibraryVersion = 1).
    Status: u16 { Success = 0, Fail = 1, Unsuccessful = 2, Aborted = 3 }
);

wire_struct!(
    /// `gripper::CommandHeader`, 10 bytes.
    Header { command: Command, command_id: u32, size: u32 }
);
pub const HEADER_SIZE: usize = <Header as Field>::SIZE;

wire_struct!(ConnectRequest { version: u16, udp_port: u16 });
wire_struct!(
    /// `Grasp::Request`: success when the final width is in [width - inner, width + outer].
    GraspRequest { width: f64, epsilon_inner: f64, epsilon_outer: f64, speed: f64, force: f64 }
);
wire_struct!(MoveRequest { width: f64, speed: f64 });

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Request {
    Connect(ConnectRequest),
    Homing,
    Grasp(GraspRequest),
    Move(MoveRequest),
    Stop,
}

pub const MAX_REQUEST: usize = 50;

impl Request {
    pub fn command(&self) -> Command {
        match self {
            Request::Connect(_) => Command::Connect,
            Request::Homing => Command::Homing,
            Request::Grasp(_) => Command::Grasp,
            Request::Move(_) => Command::Move,
            Request::Stop => Command::Stop,
        }
    }

    pub fn size_of(c: Command) -> usize {
        HEADER_SIZE
            + match c {
                Command::Connect => ConnectRequest::SIZE,
                Command::Grasp => GraspRequest::SIZE,
                Command::Move => MoveRequest::SIZE,
                Command::Homing | Command::Stop => 0,
            }
    }

    pub fn encode(&self, command_id: u32, out: &mut [u8]) -> usize {
        let size = Self::size_of(self.command());
        Header { command: self.command(), command_id, size: size as u32 }.put(out);
        let p = &mut out[HEADER_SIZE..];
        match self {
            Request::Connect(r) => r.put(p),
            Request::Grasp(r) => r.put(p),
            Request::Move(r) => r.put(p),
            Request::Homing | Request::Stop => {}
        }
        size
    }

    pub fn decode(msg: &[u8]) -> Result<(Header, Request), WireError> {
        let h = decode_header(msg, "gripper request")?;
        let need = Self::size_of(h.command);
        exact_size("gripper request", msg.len(), h.size, need)?;
        let p = &msg[HEADER_SIZE..];
        let r = match h.command {
            Command::Connect => Request::Connect(ConnectRequest::get(p, "")?),
            Command::Homing => Request::Homing,
            Command::Grasp => Request::Grasp(GraspRequest::get(p, "")?),
            Command::Move => Request::Move(MoveRequest::get(p, "")?),
            Command::Stop => Request::Stop,
        };
        Ok((h, r))
    }
}

pub fn decode_header(msg: &[u8], what: &'static str) -> Result<Header, WireError> {
    if msg.len() < HEADER_SIZE {
        return Err(WireError::Short { what, need: HEADER_SIZE, have: msg.len() });
    }
    let h = Header::get(msg, "gripper CommandHeader")?;
    if (h.size as usize) < HEADER_SIZE {
        return Err(WireError::Short { what, need: HEADER_SIZE, have: h.size as usize });
    }
    Ok(h)
}

/// A response: header, u16 status, and Connect's server version.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Response {
    pub command: Command,
    pub command_id: u32,
    /// Raw: Connect's codes differ from the others' (1 = IncompatibleLibraryVersion).
    pub status: u16,
    pub version: Option<u16>,
}

pub const MAX_RESPONSE: usize = 14;

impl Response {
    pub fn size_of(c: Command) -> usize {
        HEADER_SIZE + 2 + if c == Command::Connect { 2 } else { 0 }
    }

    pub fn encode(&self, out: &mut [u8]) -> usize {
        let size = Self::size_of(self.command);
        Header { command: self.command, command_id: self.command_id, size: size as u32 }.put(out);
        self.status.put(&mut out[HEADER_SIZE..]);
        if self.command == Command::Connect {
            self.version.unwrap_or(VERSION).put(&mut out[HEADER_SIZE + 2..]);
        }
        size
    }

    pub fn decode(msg: &[u8]) -> Result<Response, WireError> {
        let h = decode_header(msg, "gripper response")?;
        let need = Self::size_of(h.command);
        exact_size("gripper response", msg.len(), h.size, need)?;
        let status = u16::get(&msg[HEADER_SIZE..], "")?;
        let version = if h.command == Command::Connect { Some(u16::get(&msg[HEADER_SIZE + 2..], "")?) } else { None };
        Ok(Response { command: h.command, command_id: h.command_id, status, version })
    }
}

wire_struct!(
    /// `GripperState`, 23 bytes over UDP.
    GripperState { message_id: u32, width: f64, max_width: f64, is_grasped: bool, temperature: u16 }
);
pub const GRIPPER_STATE_SIZE: usize = <GripperState as Field>::SIZE;

impl GripperState {
    pub fn decode(datagram: &[u8]) -> Result<Self, WireError> {
        let s = super::wire::decode_exact::<Self>(datagram, "GripperState")?;
        s.check_finite()?;
        Ok(s)
    }
}
