//! Torque controllers, each reading like the law it implements, and the shaping and
//! limit checks every command passes through.

pub mod cartesian;
pub mod joint;
pub mod limits;

pub use cartesian::CartesianImpedance;
pub use joint::{JointImpedance, MinJerk};
pub use limits::{LimitGuard, TorqueShaper};

use crate::model::Vector7;
use crate::state::RobotState;
use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion};

/// The state's q and dq as vectors.
pub fn q_dq(s: &RobotState) -> (Vector7, Vector7) {
    (Vector7::from(s.q), Vector7::from(s.dq))
}

/// `O_T_EE` (column-major) as an isometry.
pub fn pose_of(s: &RobotState) -> Isometry3<f64> {
    let m = Matrix4::from_column_slice(&s.O_T_EE);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from(m.fixed_view::<3, 3>(0, 0)));
    Isometry3::from_parts(Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]), UnitQuaternion::from_rotation_matrix(&r))
}
