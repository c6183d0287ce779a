//! Inverse kinematics for camera and pre-contact poses: damped least squares on the
//! EE pose error, joint limits enforced each step, and a nullspace pull toward a
//! comfortable posture (the home pose by default). A target it cannot reach is an
//! error that says how far off the best attempt is.

use crate::model::kinematics::RobotFrame;
use crate::model::params::{N, Q_FORWARD, Q_HOME, Q_MAX, Q_MIN};
use crate::model::{Panda, Vector6, Vector7};
use nalgebra::{Isometry3, Matrix6, SMatrix};

#[derive(Clone, Copy, Debug)]
pub struct IkOptions {
    pub max_iterations: usize,
    /// Damping lambda of (J J^T + lambda^2 I).
    pub damping: f64,
    pub position_tolerance: f64,
    pub orientation_tolerance: f64,
    /// Gain of the nullspace pull toward `posture`.
    pub posture_gain: f64,
    pub posture: Vector7,
    /// Distance kept from each joint limit (rad).
    pub limit_margin: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            max_iterations: 300,
            damping: 0.05,
            position_tolerance: 1e-4,
            orientation_tolerance: 1e-3,
            posture_gain: 0.1,
            posture: Vector7::from(Q_HOME),
            limit_margin: 0.05,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IkError {
    #[error(
        "pose unreachable: best attempt is {position:.4} m and {orientation:.4} rad off after {iterations} iterations"
    )]
    Unreachable { position: f64, orientation: f64, iterations: usize },
    #[error("IK target is not finite")]
    NotFinite,
}

/// How uncomfortable a posture is: how far it reaches into the 0.3 rad band inside
/// each joint limit, and into the 0.3 rad band around the shoulder singularity (q2 = 0,
/// where q1 and q3 align and their counter-rotation is uncontrolled), summed.
pub fn crowding(q: &Vector7) -> f64 {
    let limits: f64 = (0..N).map(|i| (0.3 - (q[i] - Q_MIN[i]).min(Q_MAX[i] - q[i])).max(0.0)).sum();
    limits + (0.3 - q[1].abs()).max(0.0)
}

/// The best of several IK solutions for `target`: from `q0` and from each of the
/// comfortable postures (pulled toward that posture), the solution that keeps farthest
/// from the joint limits and nearest `q0`. A posture at a limit leaves no room to move.
pub fn solve_comfortable(model: &Panda, target: &Isometry3<f64>, q0: &Vector7) -> Result<Vector7, IkError> {
    let seeds = [*q0, Vector7::from(Q_HOME), Vector7::from(Q_FORWARD)];
    let mut best: Option<(f64, Vector7)> = None;
    let mut err = None;
    for (k, seed) in seeds.iter().enumerate() {
        let opt = IkOptions { posture: if k == 0 { Vector7::from(Q_HOME) } else { *seed }, ..IkOptions::default() };
        match solve_from(model, target, seed, &opt) {
            Ok(q) => {
                let cost = (q - q0).norm() + 20.0 * crowding(&q);
                if best.as_ref().is_none_or(|b| cost < b.0) {
                    best = Some((cost, q));
                }
            }
            Err(e) => err = Some(e),
        }
    }
    match (best, err) {
        (Some((_, q)), _) => Ok(q),
        (None, Some(e)) => Err(e),
        (None, None) => unreachable!("three attempts made"),
    }
}

/// Solve for joint angles that put the EE at `target`, starting from `q0` and, if that
/// fails, from the comfortable posture.
pub fn solve(model: &Panda, target: &Isometry3<f64>, q0: &Vector7, opt: &IkOptions) -> Result<Vector7, IkError> {
    match solve_from(model, target, q0, opt) {
        Err(first @ IkError::Unreachable { .. }) if (q0 - opt.posture).norm() > 1e-6 => {
            solve_from(model, target, &opt.posture, opt).map_err(|second| match (&first, &second) {
                (IkError::Unreachable { position: p1, .. }, IkError::Unreachable { position: p2, .. }) if p1 < p2 => {
                    first
                }
                _ => second,
            })
        }
        r => r,
    }
}

/// Pose error target - current: [position; rotation vector], base frame.
fn pose_error(current: &Isometry3<f64>, target: &Isometry3<f64>) -> Vector6 {
    let mut e = Vector6::zeros();
    e.fixed_rows_mut::<3>(0).copy_from(&(target.translation.vector - current.translation.vector));
    e.fixed_rows_mut::<3>(3).copy_from(&(target.rotation * current.rotation.inverse()).scaled_axis());
    e
}

fn solve_from(model: &Panda, target: &Isometry3<f64>, q0: &Vector7, opt: &IkOptions) -> Result<Vector7, IkError> {
    if !target.translation.vector.iter().chain(target.rotation.coords.iter()).all(|v| v.is_finite()) {
        return Err(IkError::NotFinite);
    }
    let clamp = |q: &mut Vector7| {
        for i in 0..N {
            q[i] = q[i].clamp(Q_MIN[i] + opt.limit_margin, Q_MAX[i] - opt.limit_margin);
        }
    };
    let mut q = *q0;
    clamp(&mut q);
    let mut best = (f64::INFINITY, f64::INFINITY, q);
    for _ in 0..opt.max_iterations {
        let e = pose_error(&model.o_t_ee(&q), target);
        let (ep, er) = (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm());
        if ep + er < best.0 + best.1 {
            best = (ep, er, q);
        }
        if ep < opt.position_tolerance && er < opt.orientation_tolerance {
            return Ok(q);
        }
        let j = model.zero_jacobian(&q, RobotFrame::EndEffector);
        // Limit the step so that the linearisation holds.
        let e = if e.norm() > 0.2 { e * (0.2 / e.norm()) } else { e };
        // Active set: a joint that would leave its range is locked (its column zeroed)
        // and the step recomputed, so the other joints take over its share.
        let (lo, hi) = (|i: usize| Q_MIN[i] + opt.limit_margin, |i: usize| Q_MAX[i] - opt.limit_margin);
        let mut locked = [false; N];
        let mut step = Vector7::zeros();
        for _ in 0..N {
            let mut jl = j;
            for (i, &l) in locked.iter().enumerate() {
                if l {
                    jl.column_mut(i).fill(0.0);
                }
            }
            let jjt = jl * jl.transpose() + Matrix6::identity() * (opt.damping * opt.damping);
            let Some(inv) = jjt.try_inverse() else { break };
            let j_pinv: SMatrix<f64, 7, 6> = jl.transpose() * inv;
            // The posture pull goes through the exact nullspace (a projector stays
            // bounded without damping): built from the damped inverse it would leak
            // into the task.
            let exact =
                (jl * jl.transpose() + Matrix6::identity() * 1e-10).try_inverse().unwrap_or_else(Matrix6::zeros);
            let null = SMatrix::<f64, 7, 7>::identity() - jl.transpose() * exact * jl;
            let mut pull = (opt.posture - q) * opt.posture_gain;
            for (i, &l) in locked.iter().enumerate() {
                if l {
                    pull[i] = 0.0;
                }
            }
            step = j_pinv * e + null * pull;
            let mut changed = false;
            for i in 0..N {
                if !locked[i] && (q[i] + step[i] < lo(i) || q[i] + step[i] > hi(i)) {
                    locked[i] = true;
                    changed = true;
                }
            }
            if !changed {
                break;
            }
        }
        for i in 0..N {
            if locked[i] {
                step[i] = 0.0;
            }
        }
        q += step;
        clamp(&mut q);
    }
    Err(IkError::Unreachable { position: best.0, orientation: best.1, iterations: opt.max_iterations })
}
