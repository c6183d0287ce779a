//! The Panda's public parameters (`../shared/anchors.md`): modified DH (Craig), flange,
//! Franka Hand, limits, and the link inertials of franka_description's
//! `robots/common/inertial.yaml` (Gaz et al. 2019, "Dynamic Identification of the
//! Franka Emika Panda Robot With Retrieval of Feasible Parameters Using Penalty-Based
//! Optimization"). One source for the HAL's model and the simulator's MJCF.

/// Joints.
pub const N: usize = 7;

/// Modified DH per joint: (a_{i-1}, d_i, alpha_{i-1}); joint angle is theta_i.
pub const DH: [(f64, f64, f64); N] = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.316, std::f64::consts::FRAC_PI_2),
    (0.0825, 0.0, std::f64::consts::FRAC_PI_2),
    (-0.0825, 0.384, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.0, std::f64::consts::FRAC_PI_2),
    (0.088, 0.0, std::f64::consts::FRAC_PI_2),
];

/// Flange along link 7's z.
pub const FLANGE_D: f64 = 0.107;
/// The Franka Hand is mounted at Rz(-pi/4) on the flange.
pub const HAND_YAW: f64 = -std::f64::consts::FRAC_PI_4;
/// TCP (libfranka's EE frame with the hand) along the hand's z.
pub const TCP_D: f64 = 0.1034;

pub const Q_MIN: [f64; N] = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973];
pub const Q_MAX: [f64; N] = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973];
pub const DQ_MAX: [f64; N] = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61];
pub const TAU_MAX: [f64; N] = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0];
/// libfranka's torque-rate limit.
pub const DTAU_MAX: f64 = 1000.0;
/// The robot's own position hold between motions (joint PD, Nm/rad and Nm s/rad;
/// libfranka's joint impedance example gains).
pub const HOLD_K: [f64; N] = [600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0];
pub const HOLD_D: [f64; N] = [50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0];
/// Reflected rotor inertia of each joint's drive (kg m^2), as MuJoCo Menagerie's Panda
/// models it. It adds to the mass matrix's diagonal, not to the bias forces. The rigid-
/// body model (`Panda`) leaves it out; the simulator's arm has it, as the real one does.
pub const ARMATURE: [f64; N] = [0.1; N];

/// Home pose (libfranka's examples).
pub const Q_HOME: [f64; N] = [
    0.0,
    -std::f64::consts::FRAC_PI_4,
    0.0,
    -3.0 * std::f64::consts::FRAC_PI_4,
    0.0,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_4,
];
/// A posture with the hand pointing forward, level (EE at x 0.59 m, z 0.78 m), clear
/// of the shoulder singularity (q2 = 0) and of q6's upper limit: the seed for
/// approaches to vertical faces. (The EE's pitch from pointing down is q6 + q4 - q2.)
pub const Q_FORWARD: [f64; N] = [0.0, -0.3, 0.0, -2.0, 0.0, 3.27, std::f64::consts::FRAC_PI_4];

pub const GRAVITY: f64 = 9.81;

/// A rigid body in its link frame: mass, centre of mass, inertia about the centre of
/// mass in link-frame axes (xx, yy, zz, xy, xz, yz).
#[derive(Clone, Copy, Debug)]
pub struct Inertial {
    pub mass: f64,
    pub com: [f64; 3],
    pub inertia: [f64; 6],
}

/// Links 1..7 in their DH frames.
pub const LINKS: [Inertial; N] = [
    Inertial {
        mass: 4.970684,
        com: [0.003875, 0.002081, -0.04762],
        inertia: [0.70337, 0.70661, 0.009117, -0.000139, 0.006772, 0.019169],
    },
    Inertial {
        mass: 0.646926,
        com: [-0.003141, -0.02872, 0.003495],
        inertia: [0.007962, 0.02811, 0.025995, -0.003925, 0.010254, 0.000704],
    },
    Inertial {
        mass: 3.228604,
        com: [0.027518, 0.039252, -0.066502],
        inertia: [0.037242, 0.036155, 0.01083, -0.004761, -0.011396, -0.012805],
    },
    Inertial {
        mass: 3.587895,
        com: [-0.05317, 0.104419, 0.027454],
        inertia: [0.025853, 0.019552, 0.028323, 0.007796, -0.001332, 0.008641],
    },
    Inertial {
        mass: 1.225946,
        com: [-0.011953, 0.041065, -0.038437],
        inertia: [0.035549, 0.029474, 0.008627, -0.002117, -0.004037, 0.000229],
    },
    Inertial {
        mass: 1.666555,
        com: [0.060149, -0.014117, -0.010517],
        inertia: [0.001964, 0.004354, 0.005433, 0.000109, -0.001158, 0.000341],
    },
    Inertial {
        mass: 0.735522,
        com: [0.010517, -0.004252, 0.061597],
        inertia: [0.012516, 0.010027, 0.004815, -0.000428, -0.001196, -0.000741],
    },
];

/// The Franka Hand body in the hand frame (franka_description).
pub const HAND: Inertial =
    Inertial { mass: 0.73, com: [-0.01, 0.0, 0.03], inertia: [0.001, 0.0025, 0.0017, 0.0, 0.0, 0.0] };
/// Each finger: mass, its inertia about its centre of mass (xx, yy, zz; franka_description),
/// and its frame's offset in the hand frame (at zero opening). The fingers slide
/// along the hand's y axis, symmetrically.
pub const FINGER_MASS: f64 = 0.015;
pub const FINGER_INERTIA: [f64; 3] = [2.375e-6, 2.375e-6, 7.5e-7];
pub const FINGER_Z: f64 = 0.0584;
/// Gripper opening range (m) and grasp force limit (N) of the Franka Hand.
pub const GRIPPER_MAX_WIDTH: f64 = 0.08;
pub const GRIPPER_MAX_FORCE: f64 = 70.0;
