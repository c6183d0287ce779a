//! The manipulation primitives (spec "Execution") and the long-horizon force-feedback
//! loop ("Force-feedback loop"), on the `Arm` and `Gripper` traits only.
//!
//! 1. Free move to the pre-contact pose, hand at X - 0.10 m * up (IK + joint impedance
//!    along a minimum-jerk trajectory).
//! 2. Approach along `up` (Cartesian impedance, set-point advancing at constant speed)
//!    until the estimated external force against `up` exceeds the contact threshold,
//!    or `approach_past` (0.15 m) past X: no contact is a miss, reported as such
//!    (self-correction).
//! 3. Push: a further 0.05 m along up. Pull: grasp, then back along -up.
//! 4. Long horizon: every tick the set-point advances by at most `long_speed * dt`
//!    along the blend of the target direction and the observed motion direction
//!    (current - previous), at most `lead` ahead of the hand, so a door's arc is
//!    followed without a model of its hinge; it ends after `long_distance` of path, or
//!    when the part stops moving or pushes back beyond `stall_force` (at its stop).
//!
//! An arm error names the `Phase` it ended: a reflex in the transit is the arm meeting
//! something on its way, not the contact.

use crate::arm::{Arm, ArmError, Gripper, GripperError, Torques};
use crate::control::{pose_of, q_dq, CartesianImpedance, JointImpedance, MinJerk};
use crate::ik::{self, IkError};
use crate::model::{Panda, Vector7};
use crate::state::RobotState;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use std::time::Duration;

/// The two primitives; the discriminants are the wire codes of the process links.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize), serde(rename_all = "kebab-case"))]
#[repr(u32)]
pub enum Primitive {
    Push = 1,
    Pull = 2,
}

impl Primitive {
    pub fn name(self) -> &'static str {
        match self {
            Primitive::Push => "push",
            Primitive::Pull => "pull",
        }
    }
}

impl TryFrom<u32> for Primitive {
    type Error = u32;
    /// A wire code; an unknown one is given back.
    fn try_from(code: u32) -> Result<Self, u32> {
        match code {
            1 => Ok(Primitive::Push),
            2 => Ok(Primitive::Pull),
            other => Err(other),
        }
    }
}

/// What the policy chose: where and how to touch.
#[derive(Clone, Copy, Debug)]
pub struct Action {
    /// Contact point X in the base frame.
    pub contact: Vector3<f64>,
    /// Gripper rotation [forward, left, up] as columns; `up` is the approach axis.
    pub rotation: Matrix3<f64>,
    pub primitive: Primitive,
    /// Long-horizon mode (force-feedback loop until `long_distance`).
    pub long: bool,
}

#[derive(Clone, Copy, Debug)]
pub struct ExecConfig {
    pub pre_contact: f64,
    /// How far past X the guarded approach may go looking for contact (m). X comes from
    /// a depth network whose error at 0.6 m is about 0.1-0.2 m (AbsRel 0.2-0.3): at
    /// 0.05 m most misses were approaches that stopped short of the surface.
    pub approach_past: f64,
    pub approach_speed: f64,
    /// Force against the approach direction that counts as contact (N).
    pub contact_force: f64,
    pub push_distance: f64,
    pub pull_distance: f64,
    /// EE path length of the long-horizon loop (m).
    pub long_distance: f64,
    /// How far ahead of the EE the long-horizon set-point may lead (m): the most force
    /// the loop asks for when the part is blocked is `k_t * lead`.
    pub lead: f64,
    /// Fastest the long-horizon set-point advances (m/s). A set-point always `lead`
    /// ahead of the hand accelerates it to ~0.4 m/s, and a part slammed into its stop
    /// at that speed tripped the 60 N reflex.
    pub long_speed: f64,
    /// The long-horizon loop ends when the hand has moved less than `stall_distance` in
    /// the last `stall_time`: the part is at its limit or blocked.
    pub stall_distance: f64,
    pub stall_time: Duration,
    /// It also ends when the part resists harder than this (N): it has hit its stop.
    /// Below the collision reflex (60 N), which would otherwise end the motion.
    pub stall_force: f64,
    /// Weight of the target direction against the observed motion (0..1).
    pub blend: f64,
    pub grasp_force: f64,
    /// Peak joint speed of free moves, as a fraction of each joint's limit.
    pub free_speed: f64,
    pub impedance: CartesianImpedance,
    /// Longest any one phase may take.
    pub phase_timeout: Duration,
}

impl Default for ExecConfig {
    fn default() -> Self {
        Self {
            pre_contact: 0.10,
            approach_past: 0.15,
            approach_speed: 0.05,
            contact_force: 5.0,
            push_distance: 0.05,
            pull_distance: 0.05,
            long_distance: 0.25,
            lead: 0.03,
            long_speed: 0.05,
            stall_distance: 0.002,
            stall_time: Duration::from_millis(500),
            stall_force: 40.0,
            blend: 0.5,
            grasp_force: 20.0,
            free_speed: 0.3,
            impedance: CartesianImpedance {
                k_t: 600.0,
                k_r: 30.0,
                k_null: 0.5,
                q_null: Vector7::from(crate::model::params::Q_HOME),
            },
            phase_timeout: Duration::from_secs(20),
        }
    }
}

/// Why execution stopped.
#[derive(Clone, Debug, PartialEq)]
pub enum Stop {
    /// The primitive ran to its end.
    Completed,
    /// No contact within `approach_past` beyond X.
    NoContact,
    /// The grasp closed on nothing.
    GraspFailed,
    /// A phase ran past its timeout.
    Timeout(Phase),
    /// The long-horizon loop stopped making progress before its distance: the part is
    /// at its limit or blocked (the hand stops instead of pressing on to a reflex).
    Stalled,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    pub contact: bool,
    /// EE displacement from the contact position to the end (m).
    pub moved: f64,
    pub stop: Stop,
    /// Control ticks run.
    pub ticks: u64,
}

/// The part of a motion under way when the arm stopped it: a reflex in the transit to
/// the pre-contact pose is the arm meeting something on the way, one in the approach or
/// the primitive is the contact itself.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// A free joint move: to the pre-contact pose, or the camera to a view.
    Transit,
    /// Along `up` toward contact.
    Approach,
    /// The short push or pull after contact.
    Primitive,
    /// The long-horizon force-feedback loop after contact.
    ForceFeedback,
}

impl Phase {
    pub fn name(self) -> &'static str {
        match self {
            Phase::Transit => "transit",
            Phase::Approach => "approach",
            Phase::Primitive => "primitive",
            Phase::ForceFeedback => "force-feedback loop",
        }
    }
}

impl std::fmt::Display for Phase {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExecError {
    #[error("target pose: {0}")]
    Unreachable(#[from] IkError),
    #[error("{phase}: {source}")]
    Arm { phase: Phase, source: ArmError },
    #[error(transparent)]
    Gripper(#[from] GripperError),
    #[error("invalid action: {0}")]
    Action(String),
}

#[derive(Clone)]
pub struct Executor {
    pub model: Panda,
    pub config: ExecConfig,
    /// The nullspace posture of the Cartesian phases: the pre-contact posture of the
    /// action under way (the configured one until the first action).
    q_null: std::cell::Cell<Vector7>,
}

/// `map_err` for an arm error in `phase`.
fn during(phase: Phase) -> impl FnOnce(ArmError) -> ExecError {
    move |source| ExecError::Arm { phase, source }
}

fn pos(s: &RobotState) -> Vector3<f64> {
    Vector3::new(s.O_T_EE[12], s.O_T_EE[13], s.O_T_EE[14])
}

fn force(s: &RobotState) -> Vector3<f64> {
    Vector3::new(s.O_F_ext_hat_K[0], s.O_F_ext_hat_K[1], s.O_F_ext_hat_K[2])
}

/// Where the hand may go while an action executes: the segment along `up` from the
/// farthest back it retreats to the farthest forward it pushes, and for a long-horizon
/// action the path length it may then cover from anywhere on it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Envelope {
    /// (what, point): the pre-contact pose's hand, the pull's farthest retreat, the
    /// approach's and the push's farthest reach.
    pub points: [(&'static str, Vector3<f64>); 4],
    /// The long-horizon loop's path length (0 for a short action).
    pub radius: f64,
}

impl Envelope {
    /// The first point (with the ball of `radius` around it) that leaves the box
    /// `min..max`, by name; every comparison fails on NaN.
    pub fn outside(&self, min: &[f64; 3], max: &[f64; 3]) -> Option<(&'static str, Vector3<f64>)> {
        let r = self.radius;
        self.points.iter().copied().find(|(_, p)| !(0..3).all(|i| p[i] - r >= min[i] && p[i] + r <= max[i]))
    }
}

impl Executor {
    pub fn new(config: ExecConfig) -> Self {
        Self { model: Panda::new(), q_null: std::cell::Cell::new(config.impedance.q_null), config }
    }

    /// Every hand position executing `a` may command, for a whole-motion workspace check
    /// before anything moves. The contact can come anywhere from the pre-contact pose to
    /// `approach_past` beyond X; a pull then retreats `pull_distance` from there, a push
    /// advances `push_distance`, and a long-horizon loop covers `long_distance` more.
    pub fn envelope(&self, a: &Action) -> Envelope {
        let c = &self.config;
        let up: Vector3<f64> = a.rotation.column(2).into();
        let x = a.contact;
        Envelope {
            points: [
                ("pre-contact pose", x - up * c.pre_contact),
                ("pull's retreat", x - up * (c.pre_contact + c.pull_distance)),
                ("approach's end", x + up * c.approach_past),
                ("push's end", x + up * (c.approach_past + c.push_distance)),
            ],
            radius: if a.long { c.long_distance } else { 0.0 },
        }
    }

    /// Run one action to its outcome. Errors are what prevented an attempt (an
    /// unreachable pose, a reflex); a miss is an `Outcome`, not an error.
    pub fn execute(&self, arm: &mut dyn Arm, gripper: &mut dyn Gripper, a: &Action) -> Result<Outcome, ExecError> {
        let r = Rotation3::from_matrix(&a.rotation);
        if !a.contact.iter().all(|v| v.is_finite()) || (r.matrix() - a.rotation).norm() > 1e-3 {
            return Err(ExecError::Action("contact point not finite or rotation not orthonormal".into()));
        }
        let up: Vector3<f64> = a.rotation.column(2).into();
        let q_now = q_dq(&arm.read_once().map_err(during(Phase::Transit))?).0;
        let (rot, q_pre) = self.pre_contact_posture(&r, a.contact - up * self.config.pre_contact, &q_now)?;
        self.q_null.set(q_pre);
        let mut ticks = 0u64;
        gripper.move_to(crate::model::params::GRIPPER_MAX_WIDTH, 0.1)?;
        self.move_to_joints(arm, q_pre, &mut ticks)?;

        // Approach until contact or past X.
        let start = pos(&arm.read_once().map_err(during(Phase::Approach))?);
        let limit = self.config.pre_contact + self.config.approach_past;
        let mut contact = None;
        self.cartesian(arm, &mut ticks, Phase::Approach, |s, t| {
            let travelled = (pos(s) - start).dot(&up);
            if -force(s).dot(&up) > self.config.contact_force {
                contact = Some(pos(s));
                return None;
            }
            if travelled > limit {
                return None;
            }
            let ahead = (self.config.approach_speed * t).min(limit + 0.02);
            Some(Isometry3::from_parts(Translation3::from(start + up * ahead), rot))
        })?;
        let Some(touch) = contact else {
            return Ok(Outcome { contact: false, moved: 0.0, stop: Stop::NoContact, ticks });
        };

        let dir = match a.primitive {
            Primitive::Push => up,
            Primitive::Pull => {
                if !gripper.grasp(0.0, 0.05, self.config.grasp_force, 0.08)? {
                    return Ok(Outcome { contact: true, moved: 0.0, stop: Stop::GraspFailed, ticks });
                }
                -up
            }
        };
        let stop = if a.long {
            self.force_feedback(arm, &mut ticks, dir, rot)?
        } else {
            self.straight(arm, &mut ticks, touch, dir, rot, a.primitive)?
        };
        let end =
            pos(&arm.read_once().map_err(during(if a.long { Phase::ForceFeedback } else { Phase::Primitive }))?);
        Ok(Outcome { contact: true, moved: (end - touch).norm(), stop, ticks })
    }

    /// A short push or pull: the set-point moves `distance` along `dir` from contact.
    fn straight(
        &self,
        arm: &mut dyn Arm,
        ticks: &mut u64,
        touch: Vector3<f64>,
        dir: Vector3<f64>,
        rot: UnitQuaternion<f64>,
        p: Primitive,
    ) -> Result<Stop, ExecError> {
        let distance = if p == Primitive::Push { self.config.push_distance } else { self.config.pull_distance };
        let speed = self.config.approach_speed;
        let settle = 0.5;
        let timed_out = self.cartesian(arm, ticks, Phase::Primitive, |_, t| {
            if t > distance / speed + settle {
                return None;
            }
            Some(Isometry3::from_parts(Translation3::from(touch + dir * (speed * t).min(distance)), rot))
        })?;
        Ok(if timed_out { Stop::Timeout(Phase::Primitive) } else { Stop::Completed })
    }

    /// The long-horizon loop: the set-point advances at most `long_speed * dt` along
    /// normalise(blend * target + (1 - blend) * observed motion), never more than `lead`
    /// ahead of the hand; orientation following the EE's own; until `long_distance` of
    /// path or a stall.
    fn force_feedback(
        &self,
        arm: &mut dyn Arm,
        ticks: &mut u64,
        target: Vector3<f64>,
        rot: UnitQuaternion<f64>,
    ) -> Result<Stop, ExecError> {
        let c = self.config;
        let mut prev = pos(&arm.read_once().map_err(during(Phase::ForceFeedback))?);
        let mut set_point = prev;
        let mut motion = target;
        let mut path = 0.0;
        let (mut last_sample, mut last_t) = (0.0, 0.0);
        let (mut progress_path, mut progress_t) = (0.0, 0.0);
        let mut stalled = false;
        let mut orientation = rot;
        let timed_out = self.cartesian(arm, ticks, Phase::ForceFeedback, |s, t| {
            let x = pos(s);
            let dt = t - last_t;
            last_t = t;
            // Sample the motion direction every 20 ms: per-tick differences are noise.
            if t - last_sample >= 0.02 {
                let d = x - prev;
                if d.norm() > 1e-4 {
                    motion = d.normalize();
                    path += d.norm();
                }
                prev = x;
                last_sample = t;
                // Let the hand turn with the part (a door's handle rotates).
                orientation = pose_of(s).rotation;
            }
            if path >= c.long_distance {
                return None;
            }
            if path - progress_path >= c.stall_distance {
                (progress_path, progress_t) = (path, t);
            }
            if t - progress_t >= c.stall_time.as_secs_f64() || -force(s).dot(&target) > c.stall_force {
                stalled = true;
                return None;
            }
            let blend = target * c.blend + motion * (1.0 - c.blend);
            let dir = if blend.norm() > 1e-6 { blend.normalize() } else { target };
            let ahead = set_point + dir * (c.long_speed * dt) - x;
            set_point = x + ahead * (c.lead / ahead.norm().max(c.lead));
            Some(Isometry3::from_parts(Translation3::from(set_point), orientation))
        })?;
        Ok(match (timed_out, stalled) {
            (true, _) => Stop::Timeout(Phase::ForceFeedback),
            (false, true) => Stop::Stalled,
            (false, false) => Stop::Completed,
        })
    }

    /// Run Cartesian impedance toward `setpoint(state, t)` until it returns None.
    /// Returns whether the phase timed out.
    fn cartesian(
        &self,
        arm: &mut dyn Arm,
        ticks: &mut u64,
        phase: Phase,
        mut setpoint: impl FnMut(&RobotState, f64) -> Option<Isometry3<f64>>,
    ) -> Result<bool, ExecError> {
        let mut t = 0.0;
        let mut timed_out = false;
        let limit = self.config.phase_timeout.as_secs_f64();
        let imp = CartesianImpedance { q_null: self.q_null.get(), ..self.config.impedance };
        let model = &self.model;
        arm.control_torques(&mut |s, period| {
            t += period.as_secs_f64();
            *ticks += 1;
            let (q, dq) = q_dq(s);
            let hold = || Torques::finished(model.coriolis(&q, &dq).into());
            if t > limit {
                timed_out = true;
                return hold();
            }
            match setpoint(s, t) {
                Some(target) => Torques::new(imp.torque(model, &q, &dq, &target).into()),
                None => hold(),
            }
        })
        .map_err(during(phase))?;
        Ok(timed_out)
    }

    /// The parallel gripper is symmetric about its approach axis: R and R Rz(pi) grasp
    /// alike. Of the two, the one whose IK posture keeps clear of the limits, nearest now.
    fn pre_contact_posture(
        &self,
        r: &Rotation3<f64>,
        at: Vector3<f64>,
        q_now: &Vector7,
    ) -> Result<(UnitQuaternion<f64>, Vector7), ExecError> {
        let flipped = r * Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI);
        let mut best: Option<(f64, UnitQuaternion<f64>, Vector7)> = None;
        let mut err = None;
        for rot in [r, &flipped].map(UnitQuaternion::from_rotation_matrix) {
            match ik::solve_comfortable(&self.model, &Isometry3::from_parts(Translation3::from(at), rot), q_now) {
                Ok(q) => {
                    let cost = (q - q_now).norm() + 20.0 * ik::crowding(&q);
                    if best.as_ref().is_none_or(|b| cost < b.0) {
                        best = Some((cost, rot, q));
                    }
                }
                Err(e) => err = Some(e),
            }
        }
        match (best, err) {
            (Some((_, rot, q)), _) => Ok((rot, q)),
            (None, Some(e)) => Err(e.into()),
            (None, None) => unreachable!("two attempts made"),
        }
    }

    /// Free move: IK to `target`, then joint impedance along a min-jerk trajectory.
    pub fn move_to(&self, arm: &mut dyn Arm, target: &Isometry3<f64>, ticks: &mut u64) -> Result<(), ExecError> {
        let (q0, _) = q_dq(&arm.read_once().map_err(during(Phase::Transit))?);
        let q1 = ik::solve_comfortable(&self.model, target, &q0)?;
        self.move_to_joints(arm, q1, ticks)
    }

    fn move_to_joints(&self, arm: &mut dyn Arm, q1: Vector7, ticks: &mut u64) -> Result<(), ExecError> {
        let (q0, _) = q_dq(&arm.read_once().map_err(during(Phase::Transit))?);
        let traj = MinJerk::new(q0, q1, self.config.free_speed, 0.5);
        let imp = JointImpedance::libfranka();
        let model = &self.model;
        let settle = traj.duration + 0.5;
        let mut t = 0.0;
        arm.control_torques(&mut |s, period| {
            t += period.as_secs_f64();
            *ticks += 1;
            let (q, dq) = q_dq(s);
            let (qd, dqd, ddqd) = traj.sample(t);
            let tau = imp.torque(model, &q, &dq, &qd, &dqd, &ddqd);
            if t >= settle {
                Torques::finished(tau.into())
            } else {
                Torques::new(tau.into())
            }
        })
        .map_err(during(Phase::Transit))
    }
}

#[cfg(test)]
mod primitive_tests {
    use super::Primitive;

    #[test]
    fn wire_codes_round_trip_and_an_unknown_one_is_refused() {
        for p in [Primitive::Push, Primitive::Pull] {
            assert_eq!(Primitive::try_from(p as u32), Ok(p));
        }
        assert_eq!(Primitive::try_from(0), Err(0));
        assert_eq!(Primitive::try_from(3), Err(3));
    }
}
