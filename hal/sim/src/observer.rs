//! The external-torque estimate as a torque-sensing robot makes it: a generalised-
//! momentum observer on the measured joint torques and the robot's own model
//! (De Luca et al.), never the simulator's contact list. The wrench follows from the
//! torques through the damped pseudo-inverse of J^T, as O_F_ext_hat_K does.
//!
//!   p = M(q) dq,  dp/dt = tau_J + tau_ext + C^T(q, dq) dq - g(q)
//!   r = K_O (p - p0 - integral(tau_J + C^T dq - g + r) dt)  ->  tau_ext

use imagemanip_hal::model::params::ARMATURE;
use imagemanip_hal::model::{Jacobian, Matrix7, Panda, Vector6, Vector7};
use imagemanip_hal::RobotFrame;
use nalgebra::Matrix6;

#[derive(Clone)]
pub struct MomentumObserver {
    gain: f64,
    dt: f64,
    integral: Vector7,
    p0: Option<Vector7>,
    m_prev: Option<Matrix7>,
    r: Vector7,
}

impl MomentumObserver {
    /// `gain` 1/s: the estimate's bandwidth (a first-order response to tau_ext).
    pub fn new(gain: f64, dt: f64) -> Self {
        Self { gain, dt, integral: Vector7::zeros(), p0: None, m_prev: None, r: Vector7::zeros() }
    }

    pub fn reset(&mut self) {
        self.integral = Vector7::zeros();
        self.p0 = None;
        self.m_prev = None;
        self.r = Vector7::zeros();
    }

    /// One tick: the state after it and the joint torques applied during it.
    pub fn update(&mut self, model: &Panda, q: &Vector7, dq: &Vector7, tau_j: &Vector7) -> Vector7 {
        // The drives' rotor inertia is part of the momentum the joints carry.
        let m = model.mass_matrix(q) + Matrix7::from_diagonal(&Vector7::from(ARMATURE));
        let p = m * dq;
        let m_dot = self.m_prev.map_or(Matrix7::zeros(), |prev| (m - prev) / self.dt);
        self.m_prev = Some(m);
        // C^T dq = (dM/dt) dq - C dq, with C dq = Coriolis and centrifugal torques.
        let ct_dq = m_dot * dq - model.coriolis(q, dq);
        let beta = model.gravity(q) - ct_dq;
        let p0 = *self.p0.get_or_insert(p);
        self.integral += (tau_j - beta + self.r) * self.dt;
        self.r = (p - p0 - self.integral) * self.gain;
        self.r
    }

    pub fn tau_ext(&self) -> Vector7 {
        self.r
    }
}

/// The wrench on the EE (force, torque; base frame) that explains `tau_ext`.
pub fn wrench(model: &Panda, q: &Vector7, tau_ext: &Vector7) -> Vector6 {
    let j: Jacobian = model.zero_jacobian(q, RobotFrame::EndEffector);
    let jjt: Matrix6<f64> = j * j.transpose() + Matrix6::identity() * 1e-8;
    match jjt.cholesky() {
        Some(c) => c.solve(&(j * tau_ext)),
        None => Vector6::zeros(),
    }
}
