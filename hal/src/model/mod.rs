//! The Panda's rigid-body model from public parameters, in f64, allocation-free:
//! forward kinematics of every frame, the zero Jacobian, recursive Newton-Euler
//! (Coriolis, gravity, inverse dynamics) and the composite-rigid-body mass matrix.
//! World frame = robot base frame, z up.

pub mod dynamics;
pub mod kinematics;
pub mod params;

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

pub type Vector7 = SVector<f64, 7>;
pub type Matrix7 = SMatrix<f64, 7, 7>;
pub type Jacobian = SMatrix<f64, 6, 7>;
pub type Vector6 = SVector<f64, 6>;

/// A body for the dynamics: mass, centre of mass and inertia about it, in its link frame.
#[derive(Clone, Copy, Debug)]
pub struct Body {
    pub mass: f64,
    pub com: Vector3<f64>,
    pub inertia: Matrix3<f64>,
}

impl Body {
    fn from(p: &params::Inertial) -> Self {
        let [xx, yy, zz, xy, xz, yz] = p.inertia;
        Self { mass: p.mass, com: Vector3::from(p.com), inertia: Matrix3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz) }
    }

    /// This body and `other` (given in this body's frame) as one rigid body.
    pub fn combined(&self, other: &Body) -> Body {
        let mass = self.mass + other.mass;
        if mass <= 0.0 {
            return *self;
        }
        let com = (self.com * self.mass + other.com * other.mass) / mass;
        // Parallel-axis theorem: I_about_c = I_com + m (|d|^2 1 - d d^T).
        let shift = |b: &Body| {
            let d = b.com - com;
            b.inertia + (Matrix3::identity() * d.norm_squared() - d * d.transpose()) * b.mass
        };
        Body { mass, com, inertia: shift(self) + shift(other) }
    }
}

/// A load rigidly attached to the flange (expressed in the flange frame).
#[derive(Clone, Copy, Debug)]
pub struct Load(pub Body);

impl Load {
    /// The Franka Hand with both fingers, at zero opening.
    pub fn franka_hand() -> Self {
        Self::franka_hand_opened(0.0)
    }

    /// The Franka Hand with its fingers `width` apart (each at +-width/2 along the
    /// hand's y): the fingers' symmetric motion moves the inertia, not the mass centre.
    pub fn franka_hand_opened(width: f64) -> Self {
        let (c, s) = (params::HAND_YAW.cos(), params::HAND_YAW.sin());
        let r = Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0);
        let hand = Body::from(&params::HAND);
        let [ixx, iyy, izz] = params::FINGER_INERTIA;
        let finger = |y: f64| Body {
            mass: params::FINGER_MASS,
            com: Vector3::new(0.0, y, params::FINGER_Z),
            inertia: Matrix3::from_diagonal(&Vector3::new(ixx, iyy, izz)),
        };
        let in_hand = hand.combined(&finger(width / 2.0)).combined(&finger(-width / 2.0));
        Load(Body { mass: in_hand.mass, com: r * in_hand.com, inertia: r * in_hand.inertia * r.transpose() })
    }
    pub fn none() -> Self {
        Load(Body { mass: 0.0, com: Vector3::zeros(), inertia: Matrix3::zeros() })
    }
}

/// The arm's model: links 1..7, the last one carrying the load.
#[derive(Clone, Debug)]
pub struct Panda {
    bodies: [Body; params::N],
    gravity: Vector3<f64>,
}

impl Panda {
    /// The Panda with a Franka Hand.
    pub fn new() -> Self {
        Self::with_load(Load::franka_hand())
    }

    pub fn with_load(load: Load) -> Self {
        let mut bodies = params::LINKS.map(|l| Body::from(&l));
        // Flange frame = link 7 frame moved by FLANGE_D along z.
        let l = Body { com: load.0.com + Vector3::new(0.0, 0.0, params::FLANGE_D), ..load.0 };
        bodies[6] = bodies[6].combined(&l);
        Self { bodies, gravity: Vector3::new(0.0, 0.0, -params::GRAVITY) }
    }

    pub fn bodies(&self) -> &[Body; params::N] {
        &self.bodies
    }

    pub fn gravity_vector(&self) -> Vector3<f64> {
        self.gravity
    }
}

impl Default for Panda {
    fn default() -> Self {
        Self::new()
    }
}
