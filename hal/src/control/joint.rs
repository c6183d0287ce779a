//! Free moves: joint impedance along a minimum-jerk trajectory,
//!     tau = K (q_d - q) + D (dq_d - dq) + M ddq_d + c(q, dq).

use crate::model::params::{DQ_MAX, N};
use crate::model::{Panda, Vector7};

/// q(t) = q0 + (q1 - q0) s(t/T), s = 10 r^3 - 15 r^4 + 6 r^5: zero velocity and
/// acceleration at both ends.
#[derive(Clone, Copy, Debug)]
pub struct MinJerk {
    pub q0: Vector7,
    pub q1: Vector7,
    pub duration: f64,
}

impl MinJerk {
    /// A trajectory whose peak joint velocity is at most `speed` times each joint's
    /// limit (min-jerk peaks at 1.875 x the mean velocity); at least `min_duration`.
    pub fn new(q0: Vector7, q1: Vector7, speed: f64, min_duration: f64) -> Self {
        let mut t: f64 = min_duration;
        for i in 0..N {
            t = t.max(1.875 * (q1[i] - q0[i]).abs() / (speed * DQ_MAX[i]));
        }
        Self { q0, q1, duration: t }
    }
    /// (q, dq, ddq) at time t (clamped to the ends).
    pub fn sample(&self, t: f64) -> (Vector7, Vector7, Vector7) {
        let r = (t / self.duration).clamp(0.0, 1.0);
        let (s, ds, dds) = (
            r * r * r * (10.0 - 15.0 * r + 6.0 * r * r),
            30.0 * r * r * (1.0 - r) * (1.0 - r) / self.duration,
            60.0 * r * (1.0 - r) * (1.0 - 2.0 * r) / (self.duration * self.duration),
        );
        let d = self.q1 - self.q0;
        (self.q0 + d * s, d * ds, d * dds)
    }
}

#[derive(Clone, Copy, Debug)]
pub struct JointImpedance {
    pub k: Vector7,
    pub d: Vector7,
}

impl JointImpedance {
    /// libfranka's `joint_impedance_control` example gains.
    pub fn libfranka() -> Self {
        Self {
            k: Vector7::from([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0]),
            d: Vector7::from([50.0, 50.0, 50.0, 20.0, 20.0, 20.0, 10.0]),
        }
    }
    pub fn torque(
        &self,
        model: &Panda,
        q: &Vector7,
        dq: &Vector7,
        q_d: &Vector7,
        dq_d: &Vector7,
        ddq_d: &Vector7,
    ) -> Vector7 {
        self.k.component_mul(&(q_d - q))
            + self.d.component_mul(&(dq_d - dq))
            + model.mass_matrix(q) * ddq_d
            + model.coriolis(q, dq)
    }
}
