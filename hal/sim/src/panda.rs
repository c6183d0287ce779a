//! The Panda as MJCF, generated from the HAL's parameter source (`hal::model::params`):
//! the same modified-DH kinematics, inertials, limits and hand, so that MuJoCo's bias
//! forces equal the HAL model's RNEA. Torque actuators on the seven joints (the HAL
//! adds gravity as the robot does), two slide fingers driven by the simulated hand's
//! own force-limited controller, and the eye-in-hand camera at the hand-eye transform.

use crate::xml::{f, quat, v3};
use imagemanip_hal::camera::HandEye;
use imagemanip_hal::model::params::{
    Inertial, ARMATURE, DH, FINGER_INERTIA, FINGER_MASS, FINGER_Z, FLANGE_D, GRIPPER_MAX_WIDTH, HAND, HAND_YAW, LINKS,
    N, Q_MAX, Q_MIN, TAU_MAX, TCP_D,
};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::fmt::Write;

/// Collision classes: the robot touches the world, never itself; world bodies do not
/// collide with each other (their joints' ranges hold them).
pub const ROBOT_CONTYPE: u32 = 2;
pub const ROBOT_CONAFFINITY: u32 = 1;
pub const WORLD_CONTYPE: u32 = 1;
pub const WORLD_CONAFFINITY: u32 = 2;

/// Geom group of the hand and fingers: the wrist camera does not render it, as a real
/// D415 mounted on the hand sees past the fingertips.
pub const HAND_GROUP: u32 = 3;

/// Finger pad half-sizes (x along the hand's x, y = thickness, z along the finger) and
/// the pad centre's height above the finger frame: the pads end at the TCP + 5 mm.
const PAD: [f64; 3] = [0.0095, 0.006, 0.022];
const PAD_Z: f64 = TCP_D + 0.005 - FINGER_Z - 0.022;

/// The camera's field of view: a RealSense D415 colour stream's vertical 42.5 degrees,
/// rendered square.
pub const FOVY_DEG: f64 = 42.5;

/// One link's collision capsules, in its DH frame: (from, to, radius). Coarse shapes
/// around the public meshes; enough to stop the arm passing through a cabinet.
fn link_capsules(i: usize) -> &'static [([f64; 3], [f64; 3], f64)] {
    match i {
        0 => &[([0.0, 0.0, -0.19], [0.0, 0.0, -0.05], 0.06)],
        1 => &[([0.0, 0.0, -0.06], [0.0, 0.0, 0.06], 0.06), ([0.0, -0.02, 0.0], [0.0, -0.14, 0.0], 0.055)],
        2 => &[([0.0, 0.0, -0.14], [0.0, 0.0, -0.05], 0.055)],
        3 => &[([0.0, 0.0, -0.05], [0.0, 0.0, 0.05], 0.055), ([-0.08, 0.02, 0.0], [-0.08, 0.12, 0.0], 0.05)],
        4 => &[([0.0, 0.0, -0.25], [0.0, 0.0, -0.14], 0.05), ([0.0, 0.06, -0.1], [0.0, 0.08, -0.02], 0.03)],
        5 => &[([0.0, 0.0, -0.03], [0.0, 0.0, 0.03], 0.05), ([0.08, 0.0, 0.0], [0.09, 0.0, 0.0], 0.05)],
        _ => &[([0.0, 0.0, 0.0], [0.0, 0.0, 0.08], 0.045)],
    }
}

/// An `<inertial>` from the HAL's parameters (inertia about the centre of mass).
fn inertial(p: &Inertial) -> String {
    let [xx, yy, zz, xy, xz, yz] = p.inertia.map(f);
    let [x, y, z] = p.com.map(f);
    format!("<inertial pos=\"{x} {y} {z}\" mass=\"{}\" fullinertia=\"{xx} {yy} {zz} {xy} {xz} {yz}\"/>\n", f(p.mass))
}

/// The arm's `<body>` tree, rooted at the base on the world origin.
pub fn arm_body(hand_eye: &HandEye) -> String {
    let mut s = String::new();
    let class = format!(
        "contype=\"{ROBOT_CONTYPE}\" conaffinity=\"{ROBOT_CONAFFINITY}\" rgba=\"0.95 0.95 0.95 1\" condim=\"3\""
    );
    writeln!(s, "<body name=\"link0\" pos=\"0 0 0\">").unwrap();
    writeln!(s, "<geom type=\"cylinder\" size=\"0.07 0.07\" pos=\"0 0 0.07\" {class}/>").unwrap();
    for i in 0..N {
        let (a, d, alpha) = DH[i];
        // Modified DH: RotX(alpha) TransX(a) RotZ(q) TransZ(d) = [pos, RotX(alpha)] RotZ(q).
        let pos = Vector3::new(a, -d * alpha.sin(), d * alpha.cos());
        let q = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha);
        let l = LINKS[i];
        writeln!(s, "<body name=\"link{}\" pos=\"{}\" quat=\"{}\">", i + 1, v3(&pos), quat(&q)).unwrap();
        writeln!(
            s,
            "<joint name=\"joint{}\" type=\"hinge\" axis=\"0 0 1\" range=\"{} {}\" limited=\"true\" armature=\"{}\" damping=\"0\" frictionloss=\"0\"/>",
            i + 1,
            f(Q_MIN[i]),
            f(Q_MAX[i]),
            f(ARMATURE[i])
        )
        .unwrap();
        s.push_str(&inertial(&l));
        for (from, to, r) in link_capsules(i) {
            writeln!(
                s,
                "<geom type=\"capsule\" fromto=\"{} {} {} {} {} {}\" size=\"{r}\" {class}/>",
                from[0], from[1], from[2], to[0], to[1], to[2]
            )
            .unwrap();
        }
    }
    s.push_str(&hand(hand_eye));
    for _ in 0..=N {
        s.push_str("</body>\n");
    }
    s
}

/// The Franka Hand at Rz(HAND_YAW) on the flange, its fingers and the wrist camera.
fn hand(hand_eye: &HandEye) -> String {
    let mut s = String::new();
    let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), HAND_YAW);
    let hand_class = format!(
        "contype=\"{ROBOT_CONTYPE}\" conaffinity=\"{ROBOT_CONAFFINITY}\" group=\"{HAND_GROUP}\" rgba=\"0.9 0.9 0.9 1\""
    );
    writeln!(s, "<body name=\"hand\" pos=\"0 0 {}\" quat=\"{}\">", f(FLANGE_D), quat(&q)).unwrap();
    s.push_str(&inertial(&HAND));
    writeln!(s, "<geom name=\"palm\" type=\"box\" size=\"0.02 0.1 0.025\" pos=\"0 0 0.035\" {hand_class}/>").unwrap();
    writeln!(s, "<site name=\"tcp\" pos=\"0 0 {}\" size=\"0.004\" rgba=\"1 0 0 0\"/>", f(TCP_D)).unwrap();
    // The wrist camera: EE_T_cam in OpenCV axes; MuJoCo's camera looks along -z, y up.
    let ee_t_cam = Isometry3::from_parts(Translation3::new(0.0, 0.0, TCP_D), UnitQuaternion::identity()) * hand_eye.0;
    let cv_to_gl = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let cam_q = ee_t_cam.rotation * cv_to_gl;
    writeln!(
        s,
        "<camera name=\"wrist\" pos=\"{}\" quat=\"{}\" fovy=\"{}\"/>",
        v3(&ee_t_cam.translation.vector),
        quat(&cam_q),
        f(FOVY_DEG)
    )
    .unwrap();
    let [ixx, iyy, izz] = FINGER_INERTIA;
    for (name, sign) in [("finger_left", 1.0), ("finger_right", -1.0)] {
        writeln!(s, "<body name=\"{name}\" pos=\"0 0 {}\">", f(FINGER_Z)).unwrap();
        writeln!(
            s,
            "<joint name=\"{name}\" type=\"slide\" axis=\"0 {sign} 0\" range=\"0 {}\" limited=\"true\" damping=\"2\" armature=\"0.05\"/>",
            f(GRIPPER_MAX_WIDTH / 2.0)
        )
        .unwrap();
        writeln!(s, "<inertial pos=\"0 0 0\" mass=\"{}\" diaginertia=\"{} {} {}\"/>", f(FINGER_MASS), ixx, iyy, izz)
            .unwrap();
        writeln!(
            s,
            "<geom name=\"{name}_pad\" type=\"box\" size=\"{} {} {}\" pos=\"0 {} {}\" friction=\"1.2 0.02 0.001\" {hand_class}/>",
            PAD[0],
            PAD[1],
            PAD[2],
            f(sign * PAD[1]),
            f(PAD_Z)
        )
        .unwrap();
        s.push_str("</body>\n");
    }
    s.push_str("</body>\n");
    s
}

/// Motors on the seven joints (ctrl = torque in Nm, clamped at tau_max) and on the
/// fingers (the hand's controller sets their force).
pub fn actuators() -> String {
    let mut s = String::new();
    for (i, &tau) in TAU_MAX.iter().enumerate() {
        writeln!(
            s,
            "<motor name=\"motor{}\" joint=\"joint{}\" gear=\"1\" ctrllimited=\"true\" ctrlrange=\"{} {}\"/>",
            i + 1,
            i + 1,
            f(-tau),
            f(tau)
        )
        .unwrap();
    }
    for name in ["finger_left", "finger_right"] {
        writeln!(s, "<motor name=\"{name}\" joint=\"{name}\" gear=\"1\" ctrllimited=\"true\" ctrlrange=\"-100 100\"/>")
            .unwrap();
    }
    s
}
