//! Rigid-body dynamics in the base frame: M(q) ddq + c(q, dq) + g(q) = tau.
//! RNEA for inverse dynamics, CRBA for the mass matrix. No joint friction (the real
//! robot compensates it; libfranka's model omits it too).

use super::params::N;
use super::{Matrix7, Panda, Vector7};
use nalgebra::{Matrix3, Vector3};

impl Panda {
    /// Recursive Newton-Euler: tau = M ddq + c(q, dq) [+ g(q) if `with_gravity`].
    pub fn rnea(&self, q: &Vector7, dq: &Vector7, ddq: &Vector7, with_gravity: bool) -> Vector7 {
        let f = self.frames(q);
        let mut z = [Vector3::zeros(); N];
        let mut o = [Vector3::zeros(); N];
        let mut c = [Vector3::zeros(); N];
        let mut inertia = [Matrix3::zeros(); N];
        for i in 0..N {
            let r = f.joints[i].rotation.to_rotation_matrix();
            z[i] = r * Vector3::z();
            o[i] = f.joints[i].translation.vector;
            c[i] = (f.joints[i] * nalgebra::Point3::from(self.bodies()[i].com)).coords;
            inertia[i] = r.matrix() * self.bodies()[i].inertia * r.matrix().transpose();
        }
        // Forward: angular velocity/acceleration, linear acceleration of each origin and
        // centre of mass. Gravity enters as an upward acceleration of the base.
        let mut w = Vector3::zeros();
        let mut dw = Vector3::zeros();
        let mut a = if with_gravity { -self.gravity_vector() } else { Vector3::zeros() };
        let mut o_prev = Vector3::zeros();
        let mut acc_c = [Vector3::zeros(); N];
        let mut ws = [Vector3::zeros(); N];
        let mut dws = [Vector3::zeros(); N];
        for i in 0..N {
            let d = o[i] - o_prev;
            a += dw.cross(&d) + w.cross(&w.cross(&d));
            let w_new = w + z[i] * dq[i];
            dw += z[i] * ddq[i] + w.cross(&(z[i] * dq[i]));
            w = w_new;
            let r = c[i] - o[i];
            acc_c[i] = a + dw.cross(&r) + w.cross(&w.cross(&r));
            ws[i] = w;
            dws[i] = dw;
            o_prev = o[i];
        }
        // Backward: forces and moments about each joint origin.
        let mut tau = Vector7::zeros();
        let mut f_next = Vector3::zeros();
        let mut n_next = Vector3::zeros();
        for i in (0..N).rev() {
            let m = self.bodies()[i].mass;
            let force = acc_c[i] * m;
            let moment = inertia[i] * dws[i] + ws[i].cross(&(inertia[i] * ws[i]));
            let p_next = if i + 1 < N { o[i + 1] } else { o[i] };
            let n = moment + n_next + (c[i] - o[i]).cross(&force) + (p_next - o[i]).cross(&f_next);
            f_next += force;
            n_next = n;
            tau[i] = n.dot(&z[i]);
        }
        tau
    }

    /// Gravity torques g(q).
    pub fn gravity(&self, q: &Vector7) -> Vector7 {
        self.rnea(q, &Vector7::zeros(), &Vector7::zeros(), true)
    }

    /// Coriolis and centrifugal torques c(q, dq).
    pub fn coriolis(&self, q: &Vector7, dq: &Vector7) -> Vector7 {
        self.rnea(q, dq, &Vector7::zeros(), false)
    }

    /// Joint-space mass matrix by the composite-rigid-body algorithm.
    pub fn mass_matrix(&self, q: &Vector7) -> Matrix7 {
        let f = self.frames(q);
        let mut m = Matrix7::zeros();
        // Composite of bodies i..N: mass, centre of mass, inertia about it (base axes).
        let mut cm = 0.0;
        let mut cc = Vector3::zeros();
        let mut ci = Matrix3::zeros();
        for i in (0..N).rev() {
            let b = &self.bodies()[i];
            let r = f.joints[i].rotation.to_rotation_matrix();
            let bc = (f.joints[i] * nalgebra::Point3::from(b.com)).coords;
            let bi = r.matrix() * b.inertia * r.matrix().transpose();
            let mass = cm + b.mass;
            let com = (cc * cm + bc * b.mass) / mass;
            let shift = |i_: Matrix3<f64>, m_: f64, c_: Vector3<f64>| {
                let d = c_ - com;
                i_ + (Matrix3::identity() * d.norm_squared() - d * d.transpose()) * m_
            };
            ci = shift(ci, cm, cc) + shift(bi, b.mass, bc);
            cm = mass;
            cc = com;
            // Unit acceleration of joint i moves the composite about z_i through o_i.
            let zi = r * Vector3::z();
            let oi = f.joints[i].translation.vector;
            let force = zi.cross(&(cc - oi)) * cm;
            let moment_c = ci * zi;
            for j in 0..=i {
                let zj = f.joints[j].rotation * Vector3::z();
                let oj = f.joints[j].translation.vector;
                let n = moment_c + (cc - oj).cross(&force);
                m[(j, i)] = n.dot(&zj);
                m[(i, j)] = m[(j, i)];
            }
        }
        m
    }

    /// Kinetic energy 1/2 dq^T M dq.
    pub fn kinetic_energy(&self, q: &Vector7, dq: &Vector7) -> f64 {
        0.5 * dq.dot(&(self.mass_matrix(q) * dq))
    }

    /// Potential energy in gravity, zero at base height.
    pub fn potential_energy(&self, q: &Vector7) -> f64 {
        let f = self.frames(q);
        (0..N)
            .map(|i| {
                let c = f.joints[i] * nalgebra::Point3::from(self.bodies()[i].com);
                -self.bodies()[i].mass * self.gravity_vector().dot(&c.coords)
            })
            .sum()
    }
}
