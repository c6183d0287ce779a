//! What a received message must be before anything uses it: this build's layout, its
//! codes in range, its floats finite, its transforms rigid, its stamps not in the
//! future. A receiver drops a message that fails, counts it and keeps the reason
//! (`services::Receiver::rejected`); nothing downstream sees it.

use crate::messages::*;
use imagemanip_hal::executor::Primitive;
use imagemanip_hal::model::kinematics::from_column_major;

/// Why a message was dropped.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Malformed {
    #[error("layout {0} (this build speaks {LAYOUT})")]
    Layout(u32),
    #[error("{0} not finite")]
    NonFinite(&'static str),
    #[error("{field} {value} out of range")]
    Code { field: &'static str, value: u64 },
    #[error("{0} not a rigid transform")]
    NotRigid(&'static str),
    #[error("{0} not a rotation (orthonormal, det 1)")]
    NotRotation(&'static str),
    #[error("{field} {value} out of range ({range})")]
    Range { field: &'static str, value: f64, range: &'static str },
    #[error("{field} stamped {ms:.1} ms in the future")]
    Future { field: &'static str, ms: f64 },
    #[error("frame of {len} bytes does not hold {width}x{height} with stride {stride}")]
    Size { len: usize, width: u32, height: u32, stride: u32 },
}

/// A message's own rules, checked on receipt.
pub trait Checked {
    fn check(&self) -> Result<(), Malformed>;
}

/// Clocks of processes on one computer agree; this much slack covers the read order.
const FUTURE_SLACK_NS: u64 = 1_000_000;
/// The biggest frame side a camera of this stack sends (the RealSense's is 1920).
pub const MAX_FRAME_SIDE: u32 = 8192;

fn layout(l: u32) -> Result<(), Malformed> {
    (l == LAYOUT).then_some(()).ok_or(Malformed::Layout(l))
}

fn finite(field: &'static str, v: &[f64]) -> Result<(), Malformed> {
    v.iter().all(|x| x.is_finite()).then_some(()).ok_or(Malformed::NonFinite(field))
}

fn code(field: &'static str, value: u32, valid: std::ops::RangeInclusive<u32>) -> Result<(), Malformed> {
    valid.contains(&value).then_some(()).ok_or(Malformed::Code { field, value: value as u64 })
}

fn primitive(field: &'static str, code: u32) -> Result<Primitive, Malformed> {
    Primitive::try_from(code).map_err(|value| Malformed::Code { field, value: value as u64 })
}

fn not_future(field: &'static str, stamp_ns: u64) -> Result<(), Malformed> {
    let now = now_ns();
    if stamp_ns > now.saturating_add(FUTURE_SLACK_NS) {
        return Err(Malformed::Future { field, ms: (stamp_ns - now) as f64 / 1e6 });
    }
    Ok(())
}

fn rigid(field: &'static str, m: &[f64; 16]) -> Result<(), Malformed> {
    finite(field, m)?;
    from_column_major(m).map(|_| ()).ok_or(Malformed::NotRigid(field))
}

/// A column-major 3x3 rotation: orthonormal with determinant 1 (a reflection is not one).
pub fn rotation(field: &'static str, r: &[f64; 9]) -> Result<(), Malformed> {
    finite(field, r)?;
    let m = nalgebra::Matrix3::from_column_slice(r);
    let orthonormal = (m.transpose() * m - nalgebra::Matrix3::identity()).norm() <= 1e-3;
    (orthonormal && (m.determinant() - 1.0).abs() < 1e-3).then_some(()).ok_or(Malformed::NotRotation(field))
}

impl Checked for RobotStateMsg {
    fn check(&self) -> Result<(), Malformed> {
        layout(self.layout)?;
        code("robot_mode", self.robot_mode, 0..=6)?;
        code("errors", self.errors, 0..=(1 << 10) - 1)?;
        not_future("state", self.stamp_ns)?;
        finite("q", &self.q)?;
        finite("dq", &self.dq)?;
        finite("tau_J", &self.tau_J)?;
        finite("tau_ext_hat_filtered", &self.tau_ext_hat_filtered)?;
        finite("O_F_ext_hat_K", &self.O_F_ext_hat_K)?;
        rigid("O_T_EE", &self.O_T_EE)
    }
}

impl Checked for ArmGoal {
    /// The goal's own form; whether its motion stays in the workspace, and its age, are
    /// the arm process's to judge.
    fn check(&self) -> Result<(), Malformed> {
        layout(self.layout)?;
        let kind = self.goal_kind()?;
        not_future("goal", self.stamp_ns)?;
        match kind {
            GoalKind::MoveCamera => rigid("camera pose", &self.pose),
            GoalKind::Execute => {
                finite("contact point", &self.contact)?;
                rotation("rotation", &self.rotation)?;
                primitive("primitive", self.primitive)?;
                code("long_horizon", self.long_horizon, 0..=1)
            }
            GoalKind::Hold | GoalKind::Stop | GoalKind::Recover => Ok(()),
        }
    }
}

impl Checked for ArmStatus {
    fn check(&self) -> Result<(), Malformed> {
        layout(self.layout)?;
        self.status()?;
        finite("progress", &[self.progress])?;
        finite("moved", &[self.moved])?;
        code("contact", self.contact, 0..=1)
    }
}

impl Checked for Heartbeat {
    fn check(&self) -> Result<(), Malformed> {
        layout(self.layout)?;
        code("pid", self.pid, 1..=u32::MAX)?;
        not_future("heartbeat", self.stamp_ns)
    }
}

impl Checked for DecisionMsg {
    fn check(&self) -> Result<(), Malformed> {
        layout(self.layout)?;
        if self.chosen_view != NO_VIEW {
            code("chosen_view", self.chosen_view, 0..=8)?;
        }
        if !self.candidate_scores.iter().chain([&self.action_score]).all(|s| s.is_finite()) {
            return Err(Malformed::NonFinite("scores"));
        }
        finite("contact", &self.contact)?;
        rotation("rotation", &self.rotation)
    }
}

impl Checked for TorqueCommand {
    fn check(&self) -> Result<(), Malformed> {
        layout(self.layout)?;
        code("brake", self.brake, 0..=1)?;
        finite("tau_J", &self.tau_J)
    }
}

impl Checked for GripperCommand {
    fn check(&self) -> Result<(), Malformed> {
        layout(self.layout)?;
        self.action()?;
        finite("width and force", &[self.width, self.force])
    }
}

impl Checked for GripperStatus {
    fn check(&self) -> Result<(), Malformed> {
        layout(self.layout)?;
        code("held", self.held, 0..=1)?;
        finite("width", &[self.width])
    }
}

impl Checked for SimControl {
    fn check(&self) -> Result<(), Malformed> {
        layout(self.layout)?;
        self.command()?;
        primitive("task", self.task)?;
        code("long_horizon", self.long_horizon, 0..=1)
    }
}

impl Checked for SimReport {
    fn check(&self) -> Result<(), Malformed> {
        layout(self.layout)?;
        finite("sim_time and displacement", &[self.sim_time, self.displacement])?;
        rigid("part_pose", &self.part_pose)?;
        rigid("part_pose_start", &self.part_pose_start)
    }
}

impl FrameHeader {
    /// What the pipeline relies on in a frame: the layout, RGB8, a size its `len` bytes
    /// hold, intrinsics finite and positive with the principal point inside, a capture
    /// time not in the future, a finite rigid camera pose.
    pub fn check(&self, len: usize) -> Result<(), Malformed> {
        layout(self.layout)?;
        PixelFormat::try_from(self.pixel_format)?;
        let size = Malformed::Size { len, width: self.width, height: self.height, stride: self.stride };
        let (w, h, stride) = (self.width as usize, self.height as usize, self.stride as usize);
        if w == 0 || h == 0 || self.width.max(self.height) > MAX_FRAME_SIDE || stride < 3 * w {
            return Err(size);
        }
        match stride.checked_mul(h - 1).and_then(|n| n.checked_add(3 * w)) {
            Some(need) if len >= need => {}
            _ => return Err(size),
        }
        let [fx, fy, cx, cy] = self.intrinsics;
        finite("intrinsics", &self.intrinsics)?;
        if !(fx > 0.0 && fy > 0.0) {
            return Err(Malformed::Range { field: "focal length", value: fx.min(fy), range: "> 0" });
        }
        for (field, c, n) in [("cx", cx, w), ("cy", cy, h)] {
            if !(0.0..=n as f64).contains(&c) {
                return Err(Malformed::Range { field, value: c, range: "inside the image" });
            }
        }
        not_future("frame", self.capture_ns)?;
        rigid("camera pose", &self.o_t_cam)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state() -> RobotStateMsg {
        let mut s = RobotStateMsg { stamp_ns: now_ns(), ..RobotStateMsg::default() };
        s.O_T_EE = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.3, 0.0, 0.5, 1.0];
        s
    }

    #[test]
    fn a_state_is_dropped_for_each_thing_wrong_with_it_by_name() {
        assert_eq!(state().check(), Ok(()));
        let bad = |f: &dyn Fn(&mut RobotStateMsg)| {
            let mut s = state();
            f(&mut s);
            s.check().unwrap_err().to_string()
        };
        assert!(bad(&|s| s.layout = 1).contains("layout 1"));
        assert!(bad(&|s| s.q[3] = f64::NAN).contains("q not finite"));
        assert!(bad(&|s| s.O_F_ext_hat_K[5] = f64::INFINITY).contains("O_F_ext_hat_K"));
        assert!(bad(&|s| s.O_T_EE[0] = 2.0).contains("O_T_EE not a rigid"));
        assert!(bad(&|s| s.robot_mode = 9).contains("robot_mode 9"));
        assert!(bad(&|s| s.stamp_ns += 5_000_000_000).contains("future"));
    }

    #[test]
    fn a_goal_is_checked_by_its_kind() {
        let mut g =
            ArmGoal { stamp_ns: now_ns(), primitive: Primitive::Pull as u32, ..ArmGoal::new(GoalKind::Execute) };
        g.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        assert_eq!(g.check(), Ok(()));
        let mirror = ArmGoal { rotation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0], ..g };
        assert_eq!(mirror.check(), Err(Malformed::NotRotation("rotation")));
        assert!(ArmGoal { kind: 9, ..g }.check().unwrap_err().to_string().contains("goal kind 9"));
        // A HOLD carries no pose: nothing else about it matters.
        assert_eq!(ArmGoal { kind: GoalKind::Hold as u32, contact: [f64::NAN; 3], ..g }.check(), Ok(()));
    }

    #[test]
    fn a_frame_header_is_checked_against_its_payload() {
        let good = FrameHeader {
            width: 4,
            height: 2,
            stride: 12,
            pid: 1,
            intrinsics: [5.0, 5.0, 2.0, 1.0],
            o_t_cam: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            ..FrameHeader::default()
        };
        assert_eq!(good.check(24), Ok(()));
        assert!(matches!(good.check(23), Err(Malformed::Size { .. })));
        let cases: [(FrameHeader, &str); 6] = [
            (FrameHeader { pixel_format: 7, ..good }, "pixel format 7"),
            (FrameHeader { intrinsics: [f64::NAN, 5.0, 2.0, 1.0], ..good }, "intrinsics not finite"),
            (FrameHeader { intrinsics: [5.0, -5.0, 2.0, 1.0], ..good }, "focal length"),
            (FrameHeader { intrinsics: [5.0, 5.0, 9.0, 1.0], ..good }, "cx 9"),
            (FrameHeader { capture_ns: now_ns() + 1_000_000_000, ..good }, "in the future"),
            (FrameHeader { o_t_cam: [0.0; 16], ..good }, "camera pose not a rigid"),
        ];
        for (h, want) in cases {
            let e = h.check(24).unwrap_err().to_string();
            assert!(e.contains(want), "{e} (wanted {want})");
        }
        let huge = FrameHeader { width: u32::MAX, height: u32::MAX, stride: u32::MAX, ..good };
        assert!(matches!(huge.check(24), Err(Malformed::Size { .. })));
    }
}
