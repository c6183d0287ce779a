//! Reference manipulation episodes on the mock world (door pull in long-horizon mode,
//! drawer push, drawer pull, a miss), shared by the benchmark and the tests.

use crate::executor::{Action, Primitive};
use crate::mock::world::{Door, Drawer, Empty, MockWorld};
use crate::mock::MockArm;
use crate::model::params::Q_HOME;
use nalgebra::{Matrix3, Vector3};

/// Approach along +x (into a part facing the robot), fingers closing along y. Parts
/// stand where a cabinet in front of a Panda would: 0.8-0.9 m out, handles at 0.6 m
/// (a horizontal approach low and close to the base is outside joint 6's range).
pub fn facing_plus_x() -> Matrix3<f64> {
    let up = Vector3::x();
    let forward = -Vector3::z();
    Matrix3::from_columns(&[forward, up.cross(&forward), up])
}

pub fn door() -> Door {
    Door::new(Vector3::new(0.85, -0.2, 0.4), 0.4, 0.4, 0.0)
}

pub fn drawer(opening: f64) -> Drawer {
    Drawer::new(Vector3::new(0.9, 0.0, 0.6), opening)
}

/// A named scenario: the world, the action, and how to read the part's motion.
pub enum Scenario {
    DoorPullLong,
    DrawerPush,
    DrawerPull,
    Miss,
}

impl Scenario {
    pub const ALL: [Scenario; 4] = [Scenario::DoorPullLong, Scenario::DrawerPush, Scenario::DrawerPull, Scenario::Miss];

    pub fn name(&self) -> &'static str {
        match self {
            Scenario::DoorPullLong => "door pull (long horizon)",
            Scenario::DrawerPush => "drawer push",
            Scenario::DrawerPull => "drawer pull",
            Scenario::Miss => "miss (nothing there)",
        }
    }

    /// A fresh arm at home in this episode's world, and the action to execute.
    pub fn setup(&self) -> (MockArm<Box<dyn MockWorld>>, Action) {
        let rotation = facing_plus_x();
        let act = |contact, primitive, long| Action { contact, rotation, primitive, long };
        match self {
            Scenario::DoorPullLong => {
                let d = door();
                let h = d.handle_point();
                (MockArm::new(Q_HOME, Box::new(d)), act(h, Primitive::Pull, true))
            }
            Scenario::DrawerPush => {
                (MockArm::new(Q_HOME, Box::new(drawer(0.1))), act(Vector3::new(0.8, 0.0, 0.6), Primitive::Push, false))
            }
            Scenario::DrawerPull => {
                let d = drawer(0.05);
                let h = d.handle_point();
                (MockArm::new(Q_HOME, Box::new(d)), act(h, Primitive::Pull, false))
            }
            Scenario::Miss => {
                (MockArm::new(Q_HOME, Box::new(Empty)), act(Vector3::new(0.75, 0.1, 0.6), Primitive::Push, false))
            }
        }
    }
}

impl MockWorld for Box<dyn MockWorld> {
    fn step(&mut self, p: &Vector3<f64>, v: &Vector3<f64>, dt: f64) -> Vector3<f64> {
        (**self).step(p, v, dt)
    }
    fn grasp(&mut self) -> bool {
        (**self).grasp()
    }
    fn release(&mut self) {
        (**self).release()
    }
    fn joint_position(&self) -> f64 {
        (**self).joint_position()
    }
}
