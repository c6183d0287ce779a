//! The messages every process exchanges, in one place. Each is `#[repr(C)]`, holds no
//! pointers, has an explicit iceoryx2 type name with the layout version in it (a peer
//! built against another layout cannot open the service), and a `layout` field checked
//! on receipt. Times are CLOCK_MONOTONIC nanoseconds: one clock for every process on
//! the robot computer.

#![allow(non_snake_case)] // libfranka's field names (tau_J, O_T_EE)

use iceoryx2::prelude::ZeroCopySend;

/// Bumped with any change of any message's layout.
pub const LAYOUT: u32 = 2;

/// CLOCK_MONOTONIC now, in nanoseconds.
pub fn now_ns() -> u64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes the timespec it is given; CLOCK_MONOTONIC exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut t) };
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

/// The wire code of an enum: `#[repr(u32)]`, and `TryFrom<u32>` refusing any other value,
/// named as the field that carries it.
macro_rules! wire_code {
    ($(#[$m:meta])* $name:ident ($field:literal) { $($(#[$vm:meta])* $v:ident = $code:literal),* $(,)? }) => {
        $(#[$m])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq)]
        #[repr(u32)]
        pub enum $name { $($(#[$vm])* $v = $code),* }

        impl TryFrom<u32> for $name {
            type Error = crate::received::Malformed;
            fn try_from(code: u32) -> Result<Self, Self::Error> {
                match code {
                    $($code => Ok(Self::$v),)*
                    _ => Err(crate::received::Malformed::Code { field: $field, value: code as u64 }),
                }
            }
        }
    };
}

wire_code!(
    /// How a frame's pixels are stored (`FrameHeader::pixel_format`).
    PixelFormat("pixel format") {
        /// 3 bytes per pixel, R G B.
        Rgb8 = 1,
    }
);

/// The identity transform, column-major: a default pose that is a pose.
pub const IDENTITY: [f64; 16] = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];

/// The user header of a camera frame; the pixels are the sample's `[u8]` payload, which
/// the driver writes in place (row-major, `stride` bytes per row).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("imagemanip/FrameHeader/2")]
#[repr(C)]
pub struct FrameHeader {
    pub layout: u32,
    pub pixel_format: u32,
    pub sequence: u64,
    pub capture_ns: u64,
    pub width: u32,
    pub height: u32,
    pub stride: u32,
    /// The sending process (its death is noticed through a pidfd, not a deadline).
    pub pid: u32,
    /// fx, fy, cx, cy in pixels.
    pub intrinsics: [f64; 4],
    /// World (robot base) from camera, column-major 4x4, OpenCV camera axes.
    pub o_t_cam: [f64; 16],
}

impl Default for FrameHeader {
    fn default() -> Self {
        Self {
            layout: LAYOUT,
            pixel_format: PixelFormat::Rgb8 as u32,
            sequence: 0,
            capture_ns: 0,
            width: 0,
            height: 0,
            stride: 0,
            pid: 0,
            intrinsics: [0.0; 4],
            o_t_cam: IDENTITY,
        }
    }
}

/// The arm's state at 1 kHz (libfranka's names).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("imagemanip/RobotStateMsg/2")]
#[repr(C)]
pub struct RobotStateMsg {
    pub layout: u32,
    pub robot_mode: u32,
    pub sequence: u64,
    /// When the state was measured (a republished state keeps it): its true age.
    pub stamp_ns: u64,
    pub q: [f64; 7],
    pub dq: [f64; 7],
    pub tau_J: [f64; 7],
    pub tau_ext_hat_filtered: [f64; 7],
    pub O_T_EE: [f64; 16],
    pub O_F_ext_hat_K: [f64; 6],
    /// `Errors` as bits, in the order of its fields.
    pub errors: u32,
    pub _pad: u32,
}

impl Default for RobotStateMsg {
    fn default() -> Self {
        Self {
            layout: LAYOUT,
            robot_mode: 0,
            sequence: 0,
            stamp_ns: 0,
            q: [0.0; 7],
            dq: [0.0; 7],
            tau_J: [0.0; 7],
            tau_ext_hat_filtered: [0.0; 7],
            O_T_EE: IDENTITY,
            O_F_ext_hat_K: [0.0; 6],
            errors: 0,
            _pad: 0,
        }
    }
}

/// `ArmGoal::primitive` and `SimControl::task` carry its wire code.
pub use imagemanip_hal::executor::Primitive;

wire_code!(
    /// What a goal asks (`ArmGoal::kind`).
    GoalKind("goal kind") {
        MoveCamera = 1,
        Execute = 2,
        Hold = 3,
        Stop = 4,
        /// Clear a reflex (libfranka's automatic error recovery): after a reflex the arm
        /// refuses motions until it is asked for this explicitly.
        Recover = 5,
    }
);

/// What the runtime asks of the arm.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("imagemanip/ArmGoal/2")]
#[repr(C)]
pub struct ArmGoal {
    pub layout: u32,
    pub kind: u32,
    pub id: u64,
    pub stamp_ns: u64,
    /// MoveCamera: O_T_cam wanted, column-major 4x4.
    pub pose: [f64; 16],
    /// Execute: contact point (base frame), rotation [forward, left, up] column-major.
    pub contact: [f64; 3],
    pub rotation: [f64; 9],
    pub primitive: u32,
    pub long_horizon: u32,
    /// The sending process: the runtime the arm then serves (only its heartbeats count).
    pub pid: u32,
    pub _pad: u32,
}

impl ArmGoal {
    /// A goal of `kind`, everything else at its default.
    pub fn new(kind: GoalKind) -> Self {
        Self { kind: kind as u32, ..Self::default() }
    }
    pub fn goal_kind(&self) -> Result<GoalKind, crate::received::Malformed> {
        GoalKind::try_from(self.kind)
    }
}

impl Default for ArmGoal {
    fn default() -> Self {
        Self {
            layout: LAYOUT,
            kind: 0,
            id: 0,
            stamp_ns: 0,
            pose: [0.0; 16],
            contact: [0.0; 3],
            rotation: [0.0; 9],
            primitive: 0,
            long_horizon: 0,
            pid: std::process::id(),
            _pad: 0,
        }
    }
}

wire_code!(
    /// Where a goal stands (`ArmStatus::state`).
    GoalStatus("status") {
        Accepted = 1,
        Running = 2,
        Done = 3,
        Refused = 4,
        Failed = 5,
        Holding = 6,
        Stopped = 7,
    }
);

/// What the arm says about a goal; `reason` is UTF-8, NUL-padded.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("imagemanip/ArmStatus/2")]
#[repr(C)]
pub struct ArmStatus {
    pub layout: u32,
    pub state: u32,
    pub goal_id: u64,
    pub stamp_ns: u64,
    pub progress: f64,
    pub contact: u32,
    pub success: u32,
    pub moved: f64,
    pub reason: [u8; 160],
}

impl Default for ArmStatus {
    fn default() -> Self {
        Self {
            layout: LAYOUT,
            state: 0,
            goal_id: 0,
            stamp_ns: 0,
            progress: 0.0,
            contact: 0,
            success: 0,
            moved: 0.0,
            reason: [0; 160],
        }
    }
}

impl ArmStatus {
    /// `status` of goal `goal_id` now, with `reason`.
    pub fn new(status: GoalStatus, goal_id: u64, reason: &str) -> Self {
        let mut s = Self { state: status as u32, goal_id, stamp_ns: now_ns(), ..Self::default() };
        s.set_reason(reason);
        s
    }
    pub fn status(&self) -> Result<GoalStatus, crate::received::Malformed> {
        GoalStatus::try_from(self.state)
    }
    /// Store `text`, cut at a character boundary to fit.
    pub fn set_reason(&mut self, text: &str) {
        let mut n = text.len().min(self.reason.len());
        while !text.is_char_boundary(n) {
            n -= 1;
        }
        self.reason = [0; 160];
        self.reason[..n].copy_from_slice(&text.as_bytes()[..n]);
    }
    pub fn reason(&self) -> &str {
        let n = self.reason.iter().position(|&b| b == 0).unwrap_or(self.reason.len());
        std::str::from_utf8(&self.reason[..n]).unwrap_or("(reason not UTF-8)")
    }
}

/// `DecisionMsg::chosen_view` when no candidate view was reachable (view 1 was used again).
pub const NO_VIEW: u32 = u32::MAX;

/// The runtime's decisions of one episode, for monitoring.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("imagemanip/Decision/2")]
#[repr(C)]
pub struct DecisionMsg {
    pub layout: u32,
    /// The candidate view taken (0..9), or `NO_VIEW`.
    pub chosen_view: u32,
    pub frame_sequence: u64,
    pub capture_ns: u64,
    pub decided_ns: u64,
    pub candidate_scores: [f32; 9],
    pub action_score: f32,
    pub contact_pixel: [u32; 2],
    pub contact: [f64; 3],
    pub rotation: [f64; 9],
}

impl Default for DecisionMsg {
    fn default() -> Self {
        Self {
            layout: LAYOUT,
            chosen_view: 0,
            frame_sequence: 0,
            capture_ns: 0,
            decided_ns: 0,
            candidate_scores: [0.0; 9],
            action_score: 0.0,
            contact_pixel: [0; 2],
            contact: [0.0; 3],
            rotation: [0.0; 9],
        }
    }
}

/// The simulator as hardware (`imagemanip-sim serve`): what libfranka's UDP command
/// packet carries, one per 1 ms tick of a control loop. The simulator steps its
/// physics once per command (lock-step) and holds the arm between control loops.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("imagemanip/TorqueCommand/2")]
#[repr(C)]
pub struct TorqueCommand {
    pub layout: u32,
    /// 1: the brakes engage (the arm stops where it is; `tau_J` is ignored) until the
    /// next torque command. 0 before the field had a meaning, so old peers agree.
    pub brake: u32,
    /// The state sequence this command answers.
    pub answers: u64,
    pub tau_J: [f64; 7],
}

impl Default for TorqueCommand {
    fn default() -> Self {
        Self { layout: LAYOUT, brake: 0, answers: 0, tau_J: [0.0; 7] }
    }
}

wire_code!(
    /// What a gripper command asks (`GripperCommand::kind`).
    GripperAction("gripper command") {
        /// Open or close to a width, no force.
        Move = 1,
        /// Close on the part with a force.
        Grasp = 2,
    }
);

#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("imagemanip/GripperCommand/2")]
#[repr(C)]
pub struct GripperCommand {
    pub layout: u32,
    pub kind: u32,
    pub id: u64,
    pub width: f64,
    pub force: f64,
}

impl GripperCommand {
    pub fn new(action: GripperAction, id: u64, width: f64, force: f64) -> Self {
        Self { layout: LAYOUT, kind: action as u32, id, width, force }
    }
    pub fn action(&self) -> Result<GripperAction, crate::received::Malformed> {
        GripperAction::try_from(self.kind)
    }
}

impl Default for GripperCommand {
    fn default() -> Self {
        Self { layout: LAYOUT, kind: 0, id: 0, width: 0.0, force: 0.0 }
    }
}

#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("imagemanip/GripperStatus/2")]
#[repr(C)]
pub struct GripperStatus {
    pub layout: u32,
    pub held: u32,
    pub id: u64,
    pub width: f64,
}

impl Default for GripperStatus {
    fn default() -> Self {
        Self { layout: LAYOUT, held: 0, id: 0, width: 0.0 }
    }
}

wire_code!(
    /// What a simulator control asks (`SimControl::kind`).
    SimCommand("control kind") {
        /// Start episode `episode`: a new object of `category` for `task` from `seed`.
        Reset = 1,
    }
);

/// Simulator control (episodes), for the mock loop only; hardware has none.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("imagemanip/SimControl/2")]
#[repr(C)]
pub struct SimControl {
    pub layout: u32,
    pub kind: u32,
    pub episode: u64,
    pub seed: u64,
    /// Index into `imagemanip_sim::Category::ALL`; task 1 push, 2 pull.
    pub category: u32,
    pub task: u32,
    pub long_horizon: u32,
    pub _pad: u32,
}

impl SimControl {
    pub fn new(command: SimCommand) -> Self {
        Self { kind: command as u32, ..Self::default() }
    }
    pub fn command(&self) -> Result<SimCommand, crate::received::Malformed> {
        SimCommand::try_from(self.kind)
    }
}

impl Default for SimControl {
    fn default() -> Self {
        Self { layout: LAYOUT, kind: 0, episode: 0, seed: 0, category: 0, task: 0, long_horizon: 0, _pad: 0 }
    }
}

/// The simulator's ground truth at 10 Hz: the episode, and its part's joint and pose.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("imagemanip/SimReport/2")]
#[repr(C)]
pub struct SimReport {
    pub layout: u32,
    pub ready: u32,
    pub episode: u64,
    pub stamp_ns: u64,
    pub sim_time: f64,
    pub displacement: f64,
    /// The part's pose now and at the episode's start, column-major 4x4.
    pub part_pose: [f64; 16],
    pub part_pose_start: [f64; 16],
}

impl Default for SimReport {
    fn default() -> Self {
        Self {
            layout: LAYOUT,
            ready: 0,
            episode: 0,
            stamp_ns: 0,
            sim_time: 0.0,
            displacement: 0.0,
            part_pose: IDENTITY,
            part_pose_start: IDENTITY,
        }
    }
}

/// The runtime's liveness, at 20 Hz: the arm ends a motion and holds without it.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("imagemanip/Heartbeat/2")]
#[repr(C)]
pub struct Heartbeat {
    pub layout: u32,
    pub pid: u32,
    pub stamp_ns: u64,
}

impl Default for Heartbeat {
    fn default() -> Self {
        Self { layout: LAYOUT, pid: 0, stamp_ns: 0 }
    }
}
