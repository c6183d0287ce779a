//! The mock's world: articulated parts that push back on the TCP. Contacts are
//! penalty springs with damping (pushing only); a grasp is a stiff spring-damper
//! between the TCP and the part's handle. Each part integrates its own joint with
//! damping and Coulomb friction, between its joint limits.

use nalgebra::Vector3;

/// What the mock arm needs from a world.
pub trait MockWorld {
    /// Advance by `dt` with the TCP at `p` moving at `v`; returns the force on the TCP.
    fn step(&mut self, p: &Vector3<f64>, v: &Vector3<f64>, dt: f64) -> Vector3<f64>;
    /// Close the gripper at the TCP: attaches to a handle within reach. True if held.
    fn grasp(&mut self) -> bool;
    fn release(&mut self);
    /// The part's joint position (rad or m).
    fn joint_position(&self) -> f64;
}

/// Contact and grasp parameters shared by the parts.
#[derive(Clone, Copy, Debug)]
pub struct Contact {
    /// TCP (fingertip) radius for contacts (m).
    pub tcp_radius: f64,
    pub stiffness: f64,
    pub damping: f64,
    pub grasp_stiffness: f64,
    pub grasp_damping: f64,
    /// A grasp holds a handle within this distance of the TCP (m).
    pub grasp_reach: f64,
}

impl Default for Contact {
    fn default() -> Self {
        Self {
            tcp_radius: 0.01,
            stiffness: 3000.0,
            damping: 30.0,
            grasp_stiffness: 3000.0,
            grasp_damping: 40.0,
            grasp_reach: 0.02,
        }
    }
}

/// A part's one joint (rad or m): inertia, viscous damping, Coulomb friction that
/// holds it until the applied force exceeds it, and hard stops at its limits.
#[derive(Clone, Copy, Debug)]
pub struct PartJoint {
    pub position: f64,
    pub velocity: f64,
    pub inertia: f64,
    pub damping: f64,
    pub friction: f64,
    pub max: f64,
}

impl PartJoint {
    fn step(&mut self, force: f64, dt: f64) {
        let fric = if self.velocity.abs() > 1e-4 {
            self.friction * self.velocity.signum()
        } else {
            force.clamp(-self.friction, self.friction)
        };
        self.velocity += (force - self.damping * self.velocity - fric) / self.inertia * dt;
        self.position += self.velocity * dt;
        if self.position <= 0.0 || self.position >= self.max {
            self.position = self.position.clamp(0.0, self.max);
            self.velocity = 0.0;
        }
    }
}

/// Whether the gripper holds the part's handle, and where the TCP last was.
#[derive(Clone, Copy, Debug, Default)]
struct Grip {
    held: bool,
    tcp: Vector3<f64>,
}

impl Grip {
    fn close(&mut self, handle: &Vector3<f64>, reach: f64) -> bool {
        self.held = (handle - self.tcp).norm() <= reach;
        self.held
    }
}

fn penalty(c: &Contact, gap: f64, closing_speed: f64) -> f64 {
    if gap >= c.tcp_radius {
        0.0
    } else {
        (c.stiffness * (c.tcp_radius - gap) + c.damping * closing_speed).max(0.0)
    }
}

/// A cabinet door on a vertical hinge, facing the robot (-x) when closed, opening
/// toward the robot as its angle grows.
#[derive(Clone, Debug)]
pub struct Door {
    pub hinge: Vector3<f64>,
    pub width: f64,
    pub height: f64,
    pub thickness: f64,
    /// Handle: distance from the hinge along the plate, height above the hinge point,
    /// and how far it stands off the plate.
    pub handle: (f64, f64, f64),
    /// The hinge angle (0 = closed, growing toward the robot).
    pub joint: PartJoint,
    pub contact: Contact,
    grip: Grip,
}

impl Door {
    pub fn new(hinge: Vector3<f64>, width: f64, height: f64, angle: f64) -> Self {
        Self {
            hinge,
            width,
            height,
            thickness: 0.02,
            // A bar handle: the fingertips close around it when they touch the plate.
            handle: (width - 0.05, height / 2.0, 0.015),
            joint: PartJoint { position: angle, velocity: 0.0, inertia: 0.3, damping: 0.5, friction: 0.2, max: 1.8 },
            contact: Contact::default(),
            grip: Grip::default(),
        }
    }
    pub fn angle(&self) -> f64 {
        self.joint.position
    }
    /// Along the plate, away from the hinge.
    fn u(&self) -> Vector3<f64> {
        Vector3::new(-self.angle().sin(), self.angle().cos(), 0.0)
    }
    /// The plate's outward normal (toward the robot when closed).
    fn n(&self) -> Vector3<f64> {
        Vector3::new(-self.angle().cos(), -self.angle().sin(), 0.0)
    }
    /// The handle's grasp point in the base frame.
    pub fn handle_point(&self) -> Vector3<f64> {
        let (a, h, off) = self.handle;
        self.hinge + self.u() * a + self.n() * (self.thickness / 2.0 + off) + Vector3::z() * h
    }
    fn point_velocity(&self, p: &Vector3<f64>) -> Vector3<f64> {
        Vector3::z().cross(&(p - self.hinge)) * self.joint.velocity
    }
}

impl MockWorld for Door {
    fn step(&mut self, p: &Vector3<f64>, v: &Vector3<f64>, dt: f64) -> Vector3<f64> {
        self.grip.tcp = *p;
        let (u, n) = (self.u(), self.n());
        let rel = p - self.hinge;
        let mut f = Vector3::zeros();
        let mut torque = 0.0;
        let (along, gap, up) = (rel.dot(&u), rel.dot(&n) - self.thickness / 2.0, rel.z);
        if (0.0..=self.width).contains(&along) && (0.0..=self.height).contains(&up) && gap > -self.thickness {
            let closing = -(v - self.point_velocity(p)).dot(&n);
            let fc = n * penalty(&self.contact, gap, closing);
            torque += rel.cross(&-fc).z;
            f += fc;
        }
        if self.grip.held {
            let h = self.handle_point();
            let fg =
                (h - p) * self.contact.grasp_stiffness + (self.point_velocity(&h) - v) * self.contact.grasp_damping;
            torque += (h - self.hinge).cross(&-fg).z;
            f += fg;
        }
        self.joint.step(torque, dt);
        f
    }
    fn grasp(&mut self) -> bool {
        self.grip.close(&self.handle_point(), self.contact.grasp_reach)
    }
    fn release(&mut self) {
        self.grip.held = false;
    }
    fn joint_position(&self) -> f64 {
        self.angle()
    }
}

/// A drawer sliding along -x (toward the robot) as it opens.
#[derive(Clone, Debug)]
pub struct Drawer {
    /// Centre of the front face when closed.
    pub front_closed: Vector3<f64>,
    pub half_width: f64,
    pub half_height: f64,
    pub handle_offset: f64,
    /// The opening (0 = closed).
    pub joint: PartJoint,
    pub contact: Contact,
    grip: Grip,
}

impl Drawer {
    pub fn new(front_closed: Vector3<f64>, opening: f64) -> Self {
        Self {
            front_closed,
            half_width: 0.15,
            half_height: 0.06,
            handle_offset: 0.015,
            // A drawer on runners sticks: 8 N to start it (a free-sliding one would never
            // push back hard enough to register as contact).
            joint: PartJoint { position: opening, velocity: 0.0, inertia: 1.5, damping: 10.0, friction: 8.0, max: 0.3 },
            contact: Contact::default(),
            grip: Grip::default(),
        }
    }
    pub fn opening(&self) -> f64 {
        self.joint.position
    }
    const AXIS: Vector3<f64> = Vector3::new(-1.0, 0.0, 0.0);
    fn front(&self) -> Vector3<f64> {
        self.front_closed + Self::AXIS * self.opening()
    }
    pub fn handle_point(&self) -> Vector3<f64> {
        self.front() + Self::AXIS * self.handle_offset
    }
}

impl MockWorld for Drawer {
    fn step(&mut self, p: &Vector3<f64>, v: &Vector3<f64>, dt: f64) -> Vector3<f64> {
        self.grip.tcp = *p;
        let a = Self::AXIS;
        let rel = p - self.front();
        let mut f = Vector3::zeros();
        let gap = rel.dot(&a);
        if rel.y.abs() <= self.half_width && rel.z.abs() <= self.half_height && gap > -0.05 {
            let closing = -(v - a * self.joint.velocity).dot(&a);
            f += a * penalty(&self.contact, gap, closing);
        }
        if self.grip.held {
            let h = self.handle_point();
            f += (h - p) * self.contact.grasp_stiffness + (a * self.joint.velocity - v) * self.contact.grasp_damping;
        }
        self.joint.step(-f.dot(&a), dt);
        f
    }
    fn grasp(&mut self) -> bool {
        self.grip.close(&self.handle_point(), self.contact.grasp_reach)
    }
    fn release(&mut self) {
        self.grip.held = false;
    }
    fn joint_position(&self) -> f64 {
        self.opening()
    }
}

/// Nothing to touch (for misses).
#[derive(Clone, Debug, Default)]
pub struct Empty;

impl MockWorld for Empty {
    fn step(&mut self, _: &Vector3<f64>, _: &Vector3<f64>, _: f64) -> Vector3<f64> {
        Vector3::zeros()
    }
    fn grasp(&mut self) -> bool {
        false
    }
    fn release(&mut self) {}
    fn joint_position(&self) -> f64 {
        0.0
    }
}
