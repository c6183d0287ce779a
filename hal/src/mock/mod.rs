//! A pure-Rust arm for fast in-process tests: it integrates the model's own dynamics
//! at 1 kHz (4 substeps) with the torques the real robot applies (the command, shaped
//! as libfranka shapes it, plus gravity compensation, so gravity cancels), against a
//! [`MockWorld`] that pushes back. The external-force estimate is what a torque-sensing
//! robot would see: J^T F on the joints, low-pass filtered, and the wrench recovered
//! from it.

pub mod world;

use crate::arm::{CollisionThresholds, Gripper, GripperError};
use crate::firmware::{Firmware, Plant, SimulatedArm};
use crate::model::kinematics::{to_column_major, RobotFrame};
use crate::model::params::{GRIPPER_MAX_WIDTH, N};
use crate::model::{Panda, Vector7};
use crate::state::RobotState;
use nalgebra::{Matrix3, Vector3};
use std::cell::RefCell;
use std::rc::Rc;
use std::time::Duration;
pub use world::MockWorld;

const DT: f64 = 1e-3;
const SUBSTEPS: usize = 4;

pub type MockArm<W> = SimulatedArm<MockPlant<W>>;

/// The mock's body: the model's dynamics against the world.
pub struct MockPlant<W: MockWorld> {
    model: Panda,
    world: Rc<RefCell<W>>,
    q: Vector7,
    dq: Vector7,
    time: f64,
    tau_cmd: Vector7,
    force: Vector3<f64>,
    tau_ext: Vector7,
    joint_damping: f64,
}

impl<W: MockWorld> SimulatedArm<MockPlant<W>> {
    pub fn new(q: [f64; N], world: W) -> Self {
        Self {
            plant: MockPlant {
                model: Panda::new(),
                world: Rc::new(RefCell::new(world)),
                q: Vector7::from(q),
                dq: Vector7::zeros(),
                time: 0.0,
                tau_cmd: Vector7::zeros(),
                force: Vector3::zeros(),
                tau_ext: Vector7::zeros(),
                joint_damping: 0.0,
            },
            // Manipulation pushes and pulls: the mock's reflex sits above the task forces.
            firmware: Firmware::new(CollisionThresholds { joint_torque: [60.0; 7], cartesian_force: [60.0; 6] }),
        }
    }

    /// Viscous joint friction the robot does not compensate (Nm s/rad); 0 = ideal.
    pub fn set_joint_damping(&mut self, d: f64) {
        self.plant.joint_damping = d;
    }

    /// Pace the control loop to wall-clock 1 kHz, as the real robot does (else as
    /// fast as it computes).
    pub fn set_realtime(&mut self, on: bool) {
        self.firmware.realtime = on;
    }

    /// The Franka Hand on this arm's world.
    pub fn gripper(&self) -> MockGripper<W> {
        MockGripper { world: self.plant.world.clone(), width: GRIPPER_MAX_WIDTH }
    }

    pub fn world(&self) -> std::cell::Ref<'_, W> {
        self.plant.world.borrow()
    }
}

impl<W: MockWorld> Plant for MockPlant<W> {
    fn sense(&self) -> RobotState {
        let ee = self.model.o_t_ee(&self.q);
        let r: Matrix3<f64> = *ee.rotation.to_rotation_matrix().matrix();
        let tau_j = self.tau_cmd + self.model.gravity(&self.q);
        let fk = r.transpose() * self.force;
        RobotState {
            q: self.q.into(),
            dq: self.dq.into(),
            tau_J: tau_j.into(),
            tau_ext_hat_filtered: self.tau_ext.into(),
            O_T_EE: to_column_major(&ee),
            O_F_ext_hat_K: [self.force.x, self.force.y, self.force.z, 0.0, 0.0, 0.0],
            K_F_ext_hat_K: [fk.x, fk.y, fk.z, 0.0, 0.0, 0.0],
            time: Duration::from_secs_f64(self.time),
            control_command_success_rate: 1.0,
            ..RobotState::default()
        }
    }

    /// One 1 ms tick of physics with joint torques `tau` (gravity excluded).
    fn actuate(&mut self, tau: &[f64; N]) {
        let tau = Vector7::from(*tau);
        self.tau_cmd = tau;
        let h = DT / SUBSTEPS as f64;
        let mut world = self.world.borrow_mut();
        for _ in 0..SUBSTEPS {
            let ee = self.model.o_t_ee(&self.q);
            let j = self.model.zero_jacobian(&self.q, RobotFrame::EndEffector);
            let jv = j.fixed_rows::<3>(0);
            let v = jv * self.dq;
            let f = world.step(&ee.translation.vector, &v, h);
            let tau_env = jv.transpose() * f;
            // M ddq + c + g = tau + g + J^T F - friction: the robot's gravity
            // compensation cancels g.
            let rhs = tau - self.model.coriolis(&self.q, &self.dq) + tau_env - self.dq * self.joint_damping;
            let Some(chol) = self.model.mass_matrix(&self.q).cholesky() else { return };
            let ddq = chol.solve(&rhs);
            self.dq += ddq * h;
            self.q += self.dq * h;
            self.force = f;
            // The robot's estimate: filtered joint torques from the external force.
            self.tau_ext += (tau_env - self.tau_ext) * 0.2;
        }
        self.time += DT;
    }

    fn brake(&mut self) {
        self.dq = Vector7::zeros();
    }
}

/// The mock Franka Hand: closing attaches to a handle within reach.
pub struct MockGripper<W: MockWorld> {
    world: Rc<RefCell<W>>,
    width: f64,
}

impl<W: MockWorld> Gripper for MockGripper<W> {
    fn move_to(&mut self, width: f64, _speed: f64) -> Result<(), GripperError> {
        crate::arm::check_width(width)?;
        self.world.borrow_mut().release();
        self.width = width;
        Ok(())
    }
    fn grasp(&mut self, width: f64, _speed: f64, force: f64, _epsilon: f64) -> Result<bool, GripperError> {
        crate::arm::check_grasp(width, force)?;
        let held = self.world.borrow_mut().grasp();
        self.width = if held { 0.01 } else { 0.0 };
        Ok(held)
    }
    fn width(&mut self) -> Result<f64, GripperError> {
        Ok(self.width)
    }
}
