//! What every torque command passes through, as libfranka and the robot apply it:
//! a first-order low-pass (100 Hz by default), a torque-rate limit (1000 Nm/s, i.e.
//! 1 Nm per 1 kHz tick), and the joint limits checked each tick (a violation ends the
//! motion with an error, like the robot's reflex).

use crate::arm::ArmError;
use crate::model::params::{DQ_MAX, DTAU_MAX, N, Q_MAX, Q_MIN, TAU_MAX};
use crate::state::{Errors, RobotState};

/// libfranka's `lowpassFilter` followed by `limitRate` on torques.
#[derive(Clone, Debug)]
pub struct TorqueShaper {
    dt: f64,
    cutoff_hz: f64,
    last: Option<[f64; N]>,
}

impl TorqueShaper {
    pub fn new(dt: f64, cutoff_hz: f64) -> Self {
        Self { dt, cutoff_hz, last: None }
    }
    /// libfranka's defaults: 1 kHz, 100 Hz cut-off.
    pub fn libfranka() -> Self {
        Self::new(1e-3, 100.0)
    }
    /// Start from the given torques (the first command of a motion is not filtered
    /// against an older motion's last one).
    pub fn reset(&mut self, last: Option<[f64; N]>) {
        self.last = last;
    }
    pub fn shape(&mut self, tau: [f64; N]) -> [f64; N] {
        let Some(last) = self.last else {
            self.last = Some(tau);
            return tau;
        };
        let gain = self.dt / (self.dt + 1.0 / (2.0 * std::f64::consts::PI * self.cutoff_hz));
        let step = DTAU_MAX * self.dt;
        let mut out = [0.0; N];
        for i in 0..N {
            let filtered = gain * tau[i] + (1.0 - gain) * last[i];
            out[i] = last[i] + (filtered - last[i]).clamp(-step, step);
        }
        self.last = Some(out);
        out
    }
}

/// The robot's limits, checked on every state and command.
#[derive(Clone, Copy, Debug, Default)]
pub struct LimitGuard;

impl LimitGuard {
    /// Ok, or the reflex the robot would raise, naming the joint and the value. Every
    /// comparison is written so that NaN trips it (`contains`, `!(x <= limit)`).
    pub fn check(&self, s: &RobotState, tau: &[f64; N]) -> Result<(), ArmError> {
        let mut e = Errors::default();
        let mut what = String::new();
        for i in 0..N {
            if !(Q_MIN[i]..=Q_MAX[i]).contains(&s.q[i]) {
                e.joint_position_limits_violation = true;
                what = format!("joint {} at {:.4} rad outside [{}, {}]", i + 1, s.q[i], Q_MIN[i], Q_MAX[i]);
            } else if !(s.dq[i].abs() <= DQ_MAX[i]) {
                e.joint_velocity_violation = true;
                what = format!("joint {} at {:.3} rad/s beyond {}", i + 1, s.dq[i], DQ_MAX[i]);
            } else if !tau[i].is_finite() || tau[i].abs() > TAU_MAX[i] {
                e.joint_torque_limits_violation = true;
                what = format!("joint {} commanded {:.2} Nm beyond {}", i + 1, tau[i], TAU_MAX[i]);
            }
            if e.any() {
                // Only a failing tick formats (allocates): the motion ends here anyway.
                return Err(ArmError::Reflex { errors: e, what });
            }
        }
        Ok(())
    }
}
