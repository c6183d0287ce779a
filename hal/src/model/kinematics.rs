//! Forward kinematics (modified DH: T_i = RotX(alpha_{i-1}) TransX(a_{i-1}) RotZ(q_i)
//! TransZ(d_i)) and the zero Jacobian (base frame, linear rows first, as libfranka).

use super::params::{DH, FLANGE_D, HAND_YAW, N, TCP_D};
use super::{Jacobian, Panda, Vector7};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// The frames a caller can ask for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RobotFrame {
    /// Joint frame i (1..=7) of the DH table.
    Joint(usize),
    Flange,
    /// The Franka Hand's base.
    Hand,
    /// libfranka's EE frame with the hand: the TCP between the fingertips.
    EndEffector,
}

/// Every frame's pose in the base frame for one configuration.
#[derive(Clone, Copy, Debug)]
pub struct RobotFrames {
    /// Joint frames 1..7.
    pub joints: [Isometry3<f64>; N],
    pub flange: Isometry3<f64>,
    pub hand: Isometry3<f64>,
    pub ee: Isometry3<f64>,
}

impl RobotFrames {
    pub fn get(&self, f: RobotFrame) -> Isometry3<f64> {
        match f {
            RobotFrame::Joint(i) => self.joints[i.clamp(1, N) - 1],
            RobotFrame::Flange => self.flange,
            RobotFrame::Hand => self.hand,
            RobotFrame::EndEffector => self.ee,
        }
    }
}

/// One modified-DH link transform.
pub fn dh(a: f64, d: f64, alpha: f64, theta: f64) -> Isometry3<f64> {
    let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha);
    let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta);
    Isometry3::from_parts(Translation3::new(a, 0.0, 0.0), rx)
        * Isometry3::from_parts(Translation3::identity(), rz)
        * Isometry3::translation(0.0, 0.0, d)
}

impl Panda {
    pub fn frames(&self, q: &Vector7) -> RobotFrames {
        let mut joints = [Isometry3::identity(); N];
        let mut t = Isometry3::identity();
        for i in 0..N {
            let (a, d, alpha) = DH[i];
            t *= dh(a, d, alpha, q[i]);
            joints[i] = t;
        }
        let flange = t * Isometry3::translation(0.0, 0.0, FLANGE_D);
        let hand = flange
            * Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), HAND_YAW),
            );
        let ee = hand * Isometry3::translation(0.0, 0.0, TCP_D);
        RobotFrames { joints, flange, hand, ee }
    }

    /// O_T_EE: the EE (TCP) pose in the base frame.
    pub fn o_t_ee(&self, q: &Vector7) -> Isometry3<f64> {
        self.frames(q).ee
    }

    /// Zero Jacobian of a frame's origin: [v; w] = J dq, in the base frame.
    pub fn zero_jacobian(&self, q: &Vector7, frame: RobotFrame) -> Jacobian {
        let f = self.frames(q);
        let p = f.get(frame).translation.vector;
        let last = match frame {
            RobotFrame::Joint(i) => i.clamp(1, N),
            _ => N,
        };
        let mut j = Jacobian::zeros();
        for i in 0..last {
            let z = f.joints[i].rotation * Vector3::z();
            let o = f.joints[i].translation.vector;
            let v = z.cross(&(p - o));
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
            j.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
        }
        j
    }
}

/// A column-major 4x4 (libfranka's `O_T_EE` layout) as a rigid transform; `None` when
/// it is not one (non-finite, rotation block not orthonormal within 1e-6, a reflection,
/// or a last row other than 0 0 0 1).
pub fn from_column_major(m: &[f64; 16]) -> Option<Isometry3<f64>> {
    let r = nalgebra::Matrix3::from_fn(|row, col| m[col * 4 + row]);
    if !m.iter().all(|v| v.is_finite())
        || (r.transpose() * r - nalgebra::Matrix3::identity()).norm() > 1e-6
        || r.determinant() < 0.0
        || [m[3], m[7], m[11], m[15]] != [0.0, 0.0, 0.0, 1.0]
    {
        return None;
    }
    Some(Isometry3::from_parts(
        nalgebra::Translation3::new(m[12], m[13], m[14]),
        nalgebra::UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(r)),
    ))
}

/// Column-major 4x4 (libfranka's `O_T_EE` layout).
/// A rotation as the wire carries it: column-major, 9 values.
pub fn rotation_to_column_major(r: &nalgebra::Matrix3<f64>) -> [f64; 9] {
    std::array::from_fn(|i| r.as_slice()[i])
}

pub fn to_column_major(t: &Isometry3<f64>) -> [f64; 16] {
    let m = t.to_homogeneous();
    let mut o = [0.0; 16];
    for c in 0..4 {
        for r in 0..4 {
            o[c * 4 + r] = m[(r, c)];
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn column_major_round_trips_and_refuses_what_is_not_rigid() {
        let t =
            Isometry3::from_parts(Translation3::new(0.3, -0.2, 0.5), UnitQuaternion::from_euler_angles(0.3, -1.1, 2.0));
        let m = to_column_major(&t);
        let back = from_column_major(&m).unwrap();
        assert!((back.to_homogeneous() - t.to_homogeneous()).norm() < 1e-12);
        assert_eq!(m[12..15], [0.3, -0.2, 0.5]);
        let mut bad = m;
        bad[0] *= 2.0; // scaled
        assert!(from_column_major(&bad).is_none());
        let mut bad = m;
        bad[3] = 0.1; // last row
        assert!(from_column_major(&bad).is_none());
        let mut bad = m;
        bad[13] = f64::NAN;
        assert!(from_column_major(&bad).is_none());
        let mut refl = m;
        refl[0..3].iter_mut().for_each(|v| *v = -*v); // a mirror
        assert!(from_column_major(&refl).is_none());
    }
}
