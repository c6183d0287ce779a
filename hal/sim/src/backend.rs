//! HAL backends on the world: the arm (the 1 kHz torque loop steps the physics in
//! lock-step, under the same firmware as every simulated arm), the hand, the camera.

use crate::camera::Capture;
use crate::world::World;
use imagemanip_hal::arm::{CollisionThresholds, Gripper, GripperError};
use imagemanip_hal::camera::{Camera, CameraError, FrameInfo};
use imagemanip_hal::firmware::{Firmware, Plant, SimulatedArm};
use imagemanip_hal::model::params::N;
use imagemanip_hal::state::RobotState;
use std::cell::RefCell;
use std::rc::Rc;

pub type Shared = Rc<RefCell<World>>;

pub struct WorldPlant(pub Shared);

impl Plant for WorldPlant {
    fn sense(&self) -> RobotState {
        self.0.borrow().sense()
    }
    fn actuate(&mut self, tau: &[f64; N]) {
        self.0.borrow_mut().step(tau);
    }
    fn brake(&mut self) {
        // The brakes engage: hold where the arm is, a few ticks to come to rest.
        let mut w = self.0.borrow_mut();
        let q = w.q();
        w.idle(&q, 20);
    }
    fn hold(&mut self, q: &[f64; N]) {
        self.0.borrow_mut().idle(&(*q).into(), 1);
    }
}

pub type SimArm = SimulatedArm<WorldPlant>;

/// The arm on the world, with the collision thresholds it runs under: above the
/// manipulation forces, so that a jam trips them as on the robot.
pub fn sim_arm(world: Shared) -> SimArm {
    SimulatedArm { plant: WorldPlant(world), firmware: Firmware::new(COLLISION) }
}

/// The collision thresholds of the simulated arm: above the manipulation forces, so
/// that a jam trips them as on the robot.
pub const COLLISION: CollisionThresholds =
    CollisionThresholds { joint_torque: [40.0, 40.0, 36.0, 36.0, 24.0, 20.0, 16.0], cartesian_force: [60.0; 6] };

pub struct SimGripper(pub Shared);

impl Gripper for SimGripper {
    fn move_to(&mut self, width: f64, _speed: f64) -> Result<(), GripperError> {
        imagemanip_hal::arm::check_width(width)?;
        self.0.borrow_mut().move_fingers(width, 20.0);
        Ok(())
    }
    fn grasp(&mut self, width: f64, _speed: f64, force: f64, epsilon: f64) -> Result<bool, GripperError> {
        imagemanip_hal::arm::check_grasp(width, force)?;
        let mut w = self.0.borrow_mut();
        let held = w.grasp(force);
        // libfranka: success when the final width is within epsilon of the target.
        Ok(held && (w.finger_width() - width).abs() <= epsilon)
    }
    fn width(&mut self) -> Result<f64, GripperError> {
        Ok(self.0.borrow().finger_width())
    }
}

/// The wrist camera; the last capture's depth and labels stay readable for evaluation.
pub struct SimCamera {
    world: Shared,
    pub last: Option<Capture>,
}

impl SimCamera {
    pub fn new(world: Shared) -> Self {
        Self { world, last: None }
    }
}

impl Camera for SimCamera {
    fn capture(&mut self, rgb: &mut [u8]) -> Result<FrameInfo, CameraError> {
        let mut w = self.world.borrow_mut();
        let c = w.capture().map_err(|e| CameraError::Backend(imagemanip_hal::BackendError::new(e)))?;
        if rgb.len() < c.rgb.len() {
            return Err(CameraError::Buffer { have: rgb.len(), need: c.rgb.len() });
        }
        rgb[..c.rgb.len()].copy_from_slice(&c.rgb);
        let info = c.info;
        self.last = Some(c);
        Ok(info)
    }
}
