//! Cartesian impedance as libfranka's `cartesian_impedance_control` example:
//!     tau = J^T (-K e - D J dq) + c(q, dq) + tau_null
//! with e the pose error (position; quaternion vector part for orientation), D = 2 sqrt(K)
//! (critically damped), and franka_ros's nullspace posture term
//!     tau_null = (I - J^T J^T+) (k_n (q_n - q) - 2 sqrt(k_n) dq),
//! plus a soft joint-limit barrier (a spring pushing out of the last LIMIT_BAND rad
//! of each range) so that a long motion does not end in the robot's position reflex.

use crate::model::kinematics::RobotFrame;
use crate::model::{Panda, Vector6, Vector7};
use nalgebra::{Isometry3, Matrix6, SMatrix};

#[derive(Clone, Copy, Debug)]
pub struct CartesianImpedance {
    /// Translational stiffness (N/m).
    pub k_t: f64,
    /// Rotational stiffness (Nm/rad).
    pub k_r: f64,
    /// Nullspace stiffness (Nm/rad) toward `q_null`.
    pub k_null: f64,
    pub q_null: Vector7,
}

impl CartesianImpedance {
    /// libfranka's example gains (K_t 150 N/m, K_r 10 Nm/rad) and franka_ros's
    /// nullspace stiffness.
    pub fn libfranka(q_null: Vector7) -> Self {
        Self { k_t: 150.0, k_r: 10.0, k_null: 0.5, q_null }
    }

    /// The pose error [position; orientation] of `pose` against `target`, base frame.
    pub fn error(pose: &Isometry3<f64>, target: &Isometry3<f64>) -> Vector6 {
        let mut e = Vector6::zeros();
        e.fixed_rows_mut::<3>(0).copy_from(&(pose.translation.vector - target.translation.vector));
        let mut q = pose.rotation;
        if target.rotation.coords.dot(&q.coords) < 0.0 {
            q = nalgebra::UnitQuaternion::new_unchecked(-q.into_inner());
        }
        let err = q.inverse() * target.rotation;
        let v = err.imag();
        e.fixed_rows_mut::<3>(3).copy_from(&(-(pose.rotation * v)));
        e
    }

    /// Joint torques (without gravity) that pull the EE toward `target`.
    pub fn torque(&self, model: &Panda, q: &Vector7, dq: &Vector7, target: &Isometry3<f64>) -> Vector7 {
        let j = model.zero_jacobian(q, RobotFrame::EndEffector);
        let e = Self::error(&model.o_t_ee(q), target);
        let (dt, dr) = (2.0 * self.k_t.sqrt(), 2.0 * self.k_r.sqrt());
        let k = Vector6::new(self.k_t, self.k_t, self.k_t, self.k_r, self.k_r, self.k_r);
        let d = Vector6::new(dt, dt, dt, dr, dr, dr);
        let v = j * dq;
        let wrench = -(k.component_mul(&e)) - d.component_mul(&v);
        let tau_task = j.transpose() * wrench;
        // J^T+ = (J J^T)^-1 J, damped slightly so that singular poses stay finite.
        let jjt = j * j.transpose() + Matrix6::identity() * 1e-4;
        let jt_pinv: SMatrix<f64, 6, 7> = jjt.try_inverse().unwrap_or_else(Matrix6::zeros) * j;
        let projector = SMatrix::<f64, 7, 7>::identity() - j.transpose() * jt_pinv;
        let tau_null = projector * ((self.q_null - q) * self.k_null - dq * (2.0 * self.k_null.sqrt()));
        // A little joint damping outside the projector: near the shoulder singularity the
        // q1/q3 self-motion is otherwise damped only through an ill-conditioned projector.
        tau_task + tau_null + limit_barrier(q) - dq * JOINT_DAMPING + model.coriolis(q, dq)
    }
}

/// Width of the band inside each joint limit where the barrier acts (rad), and its
/// stiffness (Nm/rad): at the limit it gives 4 Nm, a third of the wrist's tau_max.
pub const LIMIT_BAND: f64 = 0.2;
/// Nms/rad on every joint.
const JOINT_DAMPING: f64 = 1.0;
const LIMIT_K: f64 = 20.0;

/// Torques pushing each joint out of the band next to its limits.
pub fn limit_barrier(q: &Vector7) -> Vector7 {
    use crate::model::params::{Q_MAX, Q_MIN};
    Vector7::from_fn(|i, _| {
        let low = LIMIT_BAND - (q[i] - Q_MIN[i]);
        let high = LIMIT_BAND - (Q_MAX[i] - q[i]);
        LIMIT_K * (low.max(0.0) - high.max(0.0))
    })
}
