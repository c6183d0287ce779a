//! The robot server's messages, protocol version 5: `research_interface/robot/`
//! `service_types.h` (TCP, port 1337) and `rbk_types.h` (UDP, 1 kHz).

#![allow(non_snake_case)] // the C field names (O_T_EE, tau_J_d, K_theta)

use super::wire::{exact_size, wire_enum, wire_struct, Field, WireError};

/// The robot protocol this build speaks (libfranka 0.9.x, Panda system >= 4.2.1).
/// FR3 is 6 and later: v6 renumbers the commands, v7 grows the command datagram.
pub const VERSION: u16 = 5;
pub const COMMAND_PORT: u16 = 1337;

wire_enum!(
    /// `Command`: the TCP request kinds, numbered as in version 5.
    Command: u32 {
        Connect = 0,
        Move = 1,
        StopMove = 2,
        GetCartesianLimit = 3,
        SetCollisionBehavior = 4,
        SetJointImpedance = 5,
        SetCartesianImpedance = 6,
        SetGuidingMode = 7,
        SetEEToK = 8,
        SetNEToEE = 9,
        SetLoad = 10,
        SetFilters = 11,
        AutomaticErrorRecovery = 12,
        LoadModelLibrary = 13,
    }
);

wire_struct!(
    /// `CommandHeader`: every TCP message starts with it; `size` is the whole message.
    Header { command: Command, command_id: u32, size: u32 }
);
pub const HEADER_SIZE: usize = <Header as Field>::SIZE;

// ---- Move's codes (u32 in the request) and the state's modes (u8) ----

wire_enum!(
    /// `Move::ControllerMode`.
    MoveControllerMode: u32 { JointImpedance = 0, CartesianImpedance = 1, ExternalController = 2 }
);
wire_enum!(
    /// `Move::MotionGeneratorMode`.
    MoveMotionGeneratorMode: u32 { JointPosition = 0, JointVelocity = 1, CartesianPosition = 2, CartesianVelocity = 3 }
);
wire_enum!(
    /// `MotionGeneratorMode` of the state.
    MotionGeneratorMode: u8 { Idle = 0, JointPosition = 1, JointVelocity = 2, CartesianPosition = 3, CartesianVelocity = 4 }
);
wire_enum!(
    /// `ControllerMode` of the state.
    ControllerMode: u8 { JointImpedance = 0, CartesianImpedance = 1, ExternalController = 2, Other = 3 }
);
wire_enum!(
    /// `RobotMode` of the state.
    RobotMode: u8 { Other = 0, Idle = 1, Move = 2, Guiding = 3, Reflex = 4, UserStopped = 5, AutomaticErrorRecovery = 6 }
);

// ---- response status codes: each command has its own set ----

wire_enum!(
    /// `Connect::Status`.
    ConnectStatus: u8 { Success = 0, IncompatibleLibraryVersion = 1 }
);
wire_enum!(
    /// `Move::Status`: a Move is answered twice on its id, `MotionStarted` and then the end.
    MoveStatus: u8 {
        Success = 0,
        MotionStarted = 1,
        Preempted = 2,
        CommandNotPossibleRejected = 3,
        StartAtSingularPoseRejected = 4,
        InvalidArgumentRejected = 5,
        ReflexAborted = 6,
        EmergencyAborted = 7,
        InputErrorAborted = 8,
        Aborted = 9,
    }
);
wire_enum!(
    /// `StopMove::Status`.
    StopMoveStatus: u8 { Success = 0, CommandNotPossibleRejected = 1, EmergencyAborted = 2, ReflexAborted = 3, Aborted = 4 }
);
wire_enum!(
    /// `GetterSetterCommandBase::Status`: every setter and GetCartesianLimit.
    SetterStatus: u8 { Success = 0, CommandNotPossibleRejected = 1, InvalidArgumentRejected = 2 }
);
wire_enum!(
    /// `AutomaticErrorRecovery::Status`.
    RecoveryStatus: u8 {
        Success = 0,
        CommandNotPossibleRejected = 1,
        ManualErrorRecoveryRequiredRejected = 2,
        ReflexAborted = 3,
        EmergencyAborted = 4,
        Aborted = 5,
    }
);
wire_enum!(
    /// `LoadModelLibrary::Status`.
    LoadModelLibraryStatus: u8 { Success = 0, Error = 1 }
);

// ---- request payloads ----

wire_struct!(Deviation { translation: f64, rotation: f64, elbow: f64 });

/// libfranka's `ControlLoop::kDefaultDeviation`.
pub const DEFAULT_DEVIATION: Deviation =
    Deviation { translation: 10.0, rotation: 3.12, elbow: 2.0 * std::f64::consts::PI };

wire_struct!(ConnectRequest { version: u16, udp_port: u16 });
wire_struct!(MoveRequest {
    controller_mode: MoveControllerMode,
    motion_generator_mode: MoveMotionGeneratorMode,
    maximum_path_deviation: Deviation,
    maximum_goal_pose_deviation: Deviation,
});
wire_struct!(GetCartesianLimitRequest { id: i32 });
wire_struct!(
    /// `SetCollisionBehavior::Request`: contact (lower) and collision (upper) thresholds,
    /// in the acceleration and the nominal phase.
    CollisionBehavior {
        lower_torque_thresholds_acceleration: [f64; 7],
        upper_torque_thresholds_acceleration: [f64; 7],
        lower_torque_thresholds_nominal: [f64; 7],
        upper_torque_thresholds_nominal: [f64; 7],
        lower_force_thresholds_acceleration: [f64; 6],
        upper_force_thresholds_acceleration: [f64; 6],
        lower_force_thresholds_nominal: [f64; 6],
        upper_force_thresholds_nominal: [f64; 6],
    }
);
wire_struct!(JointImpedance { K_theta: [f64; 7] });
wire_struct!(CartesianImpedance { K_x: [f64; 6] });
wire_struct!(GuidingMode { guiding_mode: [bool; 6], nullspace: bool });
wire_struct!(EEToK { EE_T_K: [f64; 16] });
wire_struct!(NEToEE { NE_T_EE: [f64; 16] });
wire_struct!(Load { m_load: f64, F_x_Cload: [f64; 3], I_load: [f64; 9] });
wire_struct!(Filters {
    joint_position_filter_frequency: f64,
    joint_velocity_filter_frequency: f64,
    cartesian_position_filter_frequency: f64,
    cartesian_velocity_filter_frequency: f64,
    controller_filter_frequency: f64,
});
wire_struct!(LoadModelLibraryRequest { architecture: u8, system: u8 });

/// A request, whole: which command and its payload.
// Decoded into on the stack, one at a time: boxing the large payloads would allocate
// per datagram.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Request {
    Connect(ConnectRequest),
    Move(MoveRequest),
    StopMove,
    GetCartesianLimit(GetCartesianLimitRequest),
    SetCollisionBehavior(CollisionBehavior),
    SetJointImpedance(JointImpedance),
    SetCartesianImpedance(CartesianImpedance),
    SetGuidingMode(GuidingMode),
    SetEEToK(EEToK),
    SetNEToEE(NEToEE),
    SetLoad(Load),
    SetFilters(Filters),
    AutomaticErrorRecovery,
    LoadModelLibrary(LoadModelLibraryRequest),
}

/// The largest request (SetCollisionBehavior).
pub const MAX_REQUEST: usize = 428;

impl Request {
    pub fn command(&self) -> Command {
        match self {
            Request::Connect(_) => Command::Connect,
            Request::Move(_) => Command::Move,
            Request::StopMove => Command::StopMove,
            Request::GetCartesianLimit(_) => Command::GetCartesianLimit,
            Request::SetCollisionBehavior(_) => Command::SetCollisionBehavior,
            Request::SetJointImpedance(_) => Command::SetJointImpedance,
            Request::SetCartesianImpedance(_) => Command::SetCartesianImpedance,
            Request::SetGuidingMode(_) => Command::SetGuidingMode,
            Request::SetEEToK(_) => Command::SetEEToK,
            Request::SetNEToEE(_) => Command::SetNEToEE,
            Request::SetLoad(_) => Command::SetLoad,
            Request::SetFilters(_) => Command::SetFilters,
            Request::AutomaticErrorRecovery => Command::AutomaticErrorRecovery,
            Request::LoadModelLibrary(_) => Command::LoadModelLibrary,
        }
    }

    /// The whole message's size for a command (header included).
    pub fn size_of(c: Command) -> usize {
        HEADER_SIZE
            + match c {
                Command::Connect => ConnectRequest::SIZE,
                Command::Move => MoveRequest::SIZE,
                Command::StopMove | Command::AutomaticErrorRecovery => 0,
                Command::GetCartesianLimit => GetCartesianLimitRequest::SIZE,
                Command::SetCollisionBehavior => CollisionBehavior::SIZE,
                Command::SetJointImpedance => JointImpedance::SIZE,
                Command::SetCartesianImpedance => CartesianImpedance::SIZE,
                Command::SetGuidingMode => GuidingMode::SIZE,
                Command::SetEEToK => EEToK::SIZE,
                Command::SetNEToEE => NEToEE::SIZE,
                Command::SetLoad => Load::SIZE,
                Command::SetFilters => Filters::SIZE,
                Command::LoadModelLibrary => LoadModelLibraryRequest::SIZE,
            }
    }

    /// Write header and payload into `out` (at least [`MAX_REQUEST`] bytes); the size.
    pub fn encode(&self, command_id: u32, out: &mut [u8]) -> usize {
        let size = Self::size_of(self.command());
        Header { command: self.command(), command_id, size: size as u32 }.put(out);
        let p = &mut out[HEADER_SIZE..];
        match self {
            Request::Connect(r) => r.put(p),
            Request::Move(r) => r.put(p),
            Request::GetCartesianLimit(r) => r.put(p),
            Request::SetCollisionBehavior(r) => r.put(p),
            Request::SetJointImpedance(r) => r.put(p),
            Request::SetCartesianImpedance(r) => r.put(p),
            Request::SetGuidingMode(r) => r.put(p),
            Request::SetEEToK(r) => r.put(p),
            Request::SetNEToEE(r) => r.put(p),
            Request::SetLoad(r) => r.put(p),
            Request::SetFilters(r) => r.put(p),
            Request::LoadModelLibrary(r) => r.put(p),
            Request::StopMove | Request::AutomaticErrorRecovery => {}
        }
        size
    }

    /// A whole message (header and payload, exactly its command's size).
    pub fn decode(msg: &[u8]) -> Result<(Header, Request), WireError> {
        let header = decode_header(msg, "request")?;
        let need = Self::size_of(header.command);
        exact_size("request", msg.len(), header.size, need)?;
        let p = &msg[HEADER_SIZE..];
        let r = match header.command {
            Command::Connect => Request::Connect(ConnectRequest::get(p, "Connect")?),
            Command::Move => Request::Move(MoveRequest::get(p, "Move")?),
            Command::StopMove => Request::StopMove,
            Command::GetCartesianLimit => Request::GetCartesianLimit(GetCartesianLimitRequest::get(p, "")?),
            Command::SetCollisionBehavior => Request::SetCollisionBehavior(CollisionBehavior::get(p, "")?),
            Command::SetJointImpedance => Request::SetJointImpedance(JointImpedance::get(p, "")?),
            Command::SetCartesianImpedance => Request::SetCartesianImpedance(CartesianImpedance::get(p, "")?),
            Command::SetGuidingMode => Request::SetGuidingMode(GuidingMode::get(p, "")?),
            Command::SetEEToK => Request::SetEEToK(EEToK::get(p, "")?),
            Command::SetNEToEE => Request::SetNEToEE(NEToEE::get(p, "")?),
            Command::SetLoad => Request::SetLoad(Load::get(p, "")?),
            Command::SetFilters => Request::SetFilters(Filters::get(p, "")?),
            Command::AutomaticErrorRecovery => Request::AutomaticErrorRecovery,
            Command::LoadModelLibrary => Request::LoadModelLibrary(LoadModelLibraryRequest::get(p, "")?),
        };
        Ok((header, r))
    }
}

/// The header at the front of a TCP message, checked for a known command and a size
/// no smaller than itself.
pub fn decode_header(msg: &[u8], what: &'static str) -> Result<Header, WireError> {
    if msg.len() < HEADER_SIZE {
        return Err(WireError::Short { what, need: HEADER_SIZE, have: msg.len() });
    }
    let h = Header::get(msg, "CommandHeader")?;
    if (h.size as usize) < HEADER_SIZE {
        return Err(WireError::Short { what, need: HEADER_SIZE, have: h.size as usize });
    }
    Ok(h)
}

// ---- responses ----

wire_struct!(
    /// `GetCartesianLimit::Response`'s body: a virtual wall cuboid.
    CartesianLimit { object_world_size: [f64; 3], object_frame: [f64; 16], object_activation: bool }
);

/// A response: header, the command's status byte, and its body where it has one.
/// `LoadModelLibrary`'s success carries a binary after the status, which this
/// project never asks for (its emulator answers `Error`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Response {
    pub command: Command,
    pub command_id: u32,
    pub status: u8,
    pub body: ResponseBody,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ResponseBody {
    None,
    /// Connect: the server's protocol version.
    Version(u16),
    CartesianLimit(CartesianLimit),
}

/// The largest response this client reads (GetCartesianLimit).
pub const MAX_RESPONSE: usize = 166;

impl Response {
    pub fn size_of(c: Command) -> usize {
        HEADER_SIZE
            + 1
            + match c {
                Command::Connect => 2,
                Command::GetCartesianLimit => CartesianLimit::SIZE,
                _ => 0,
            }
    }

    pub fn encode(&self, out: &mut [u8]) -> usize {
        let size = Self::size_of(self.command);
        Header { command: self.command, command_id: self.command_id, size: size as u32 }.put(out);
        out[HEADER_SIZE] = self.status;
        match self.body {
            ResponseBody::None => {}
            ResponseBody::Version(v) => v.put(&mut out[HEADER_SIZE + 1..]),
            ResponseBody::CartesianLimit(l) => l.put(&mut out[HEADER_SIZE + 1..]),
        }
        size
    }

    pub fn decode(msg: &[u8]) -> Result<Response, WireError> {
        let h = decode_header(msg, "response")?;
        let need = Self::size_of(h.command);
        let whole = h.size as usize;
        if whole != msg.len() || whole < need || (whole != need && h.command != Command::LoadModelLibrary) {
            return Err(WireError::WrongSize { what: "response", expected: need, have: whole });
        }
        let status = msg[HEADER_SIZE];
        let b = &msg[HEADER_SIZE + 1..];
        let body = match h.command {
            Command::Connect => ResponseBody::Version(u16::get(b, "Connect.version")?),
            Command::GetCartesianLimit => ResponseBody::CartesianLimit(CartesianLimit::get(b, "")?),
            _ => ResponseBody::None,
        };
        Ok(Response { command: h.command, command_id: h.command_id, status, body })
    }
}

// ---- UDP ----

wire_struct!(
    /// `RobotState`, 2373 bytes, at 1 kHz from the robot. Every field of version 5, in
    /// the order of `rbk_types.h`.
    RobotState {
        message_id: u64,
        O_T_EE: [f64; 16],
        O_T_EE_d: [f64; 16],
        F_T_EE: [f64; 16],
        EE_T_K: [f64; 16],
        F_T_NE: [f64; 16],
        NE_T_EE: [f64; 16],
        m_ee: f64,
        I_ee: [f64; 9],
        F_x_Cee: [f64; 3],
        m_load: f64,
        I_load: [f64; 9],
        F_x_Cload: [f64; 3],
        elbow: [f64; 2],
        elbow_d: [f64; 2],
        tau_J: [f64; 7],
        tau_J_d: [f64; 7],
        dtau_J: [f64; 7],
        q: [f64; 7],
        q_d: [f64; 7],
        dq: [f64; 7],
        dq_d: [f64; 7],
        ddq_d: [f64; 7],
        joint_contact: [f64; 7],
        cartesian_contact: [f64; 6],
        joint_collision: [f64; 7],
        cartesian_collision: [f64; 6],
        tau_ext_hat_filtered: [f64; 7],
        O_F_ext_hat_K: [f64; 6],
        K_F_ext_hat_K: [f64; 6],
        O_dP_EE_d: [f64; 6],
        O_ddP_O: [f64; 3],
        elbow_c: [f64; 2],
        delbow_c: [f64; 2],
        ddelbow_c: [f64; 2],
        O_T_EE_c: [f64; 16],
        O_dP_EE_c: [f64; 6],
        O_ddP_EE_c: [f64; 6],
        theta: [f64; 7],
        dtheta: [f64; 7],
        motion_generator_mode: MotionGeneratorMode,
        controller_mode: ControllerMode,
        errors: [bool; 41],
        reflex_reason: [bool; 41],
        robot_mode: RobotMode,
        control_command_success_rate: f64,
    }
);
pub const ROBOT_STATE_SIZE: usize = <RobotState as Field>::SIZE;

wire_struct!(
    /// `MotionGeneratorCommand`, 306 bytes. Torque control runs the joint-velocity
    /// generator with `dq_c = 0`.
    MotionGeneratorCommand {
        q_c: [f64; 7],
        dq_c: [f64; 7],
        O_T_EE_c: [f64; 16],
        O_dP_EE_c: [f64; 6],
        elbow_c: [f64; 2],
        valid_elbow: bool,
        motion_generation_finished: bool,
    }
);
wire_struct!(
    /// `RobotCommand`, 370 bytes, one per state: `message_id` echoes the state it answers.
    RobotCommand { message_id: u64, motion: MotionGeneratorCommand, tau_J_d: [f64; 7] }
);
pub const ROBOT_COMMAND_SIZE: usize = <RobotCommand as Field>::SIZE;

impl RobotState {
    /// A datagram: exactly 2373 bytes, known modes, bools 0 or 1, every value finite.
    pub fn decode(datagram: &[u8]) -> Result<Self, WireError> {
        let s = super::wire::decode_exact::<Self>(datagram, "RobotState")?;
        s.check_finite()?;
        Ok(s)
    }
}

impl RobotCommand {
    /// A datagram: exactly 370 bytes, bools 0 or 1, every value finite.
    pub fn decode(datagram: &[u8]) -> Result<Self, WireError> {
        let c = super::wire::decode_exact::<Self>(datagram, "RobotCommand")?;
        c.check_finite()?;
        Ok(c)
    }
}
