//! One manipulation episode on the world: set-up at a global view, camera moves,
//! captures, execution of an action, and the outcome by the spec's definition of
//! success (Where2Act's: the part's joint moved more than 0.01, 0.1 in long-horizon
//! mode; a pull also needs the contact point to move along -up).

use crate::backend::{sim_arm, Shared, SimArm, SimCamera, SimGripper};
use crate::camera::Capture;
use crate::objects::Category;
use crate::scene::{Rng, SceneSpec};
use crate::world::{SimError, World, WorldState};
use imagemanip_hal::camera::HandEye;
use imagemanip_hal::executor::{Action, ExecConfig, ExecError, Executor, Outcome, Primitive};
use imagemanip_hal::firmware::Firmware;
use imagemanip_hal::ik;
use imagemanip_hal::model::Vector7;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use serde::Serialize;
use std::cell::RefCell;
use std::rc::Rc;

#[derive(Clone, Copy, Debug)]
pub struct EpisodeSpec {
    pub task: Primitive,
    pub category: Category,
    pub seed: u64,
    pub long: bool,
    /// Rendered image size (square).
    pub image: u32,
}

#[derive(Clone, Debug, Serialize)]
pub struct EpisodeResult {
    pub success: bool,
    /// The part joint's motion (rad or m).
    pub displacement: f64,
    pub contact: bool,
    /// Control ticks (1 ms) the robot ran.
    pub steps: u64,
    pub stop: String,
    /// The robot itself ended the action: a collision reflex or a limit.
    pub robot_abort: bool,
}

/// An episode's state at one instant (`SimEpisode::snapshot`): the world, the robot's
/// firmware and the executor, and the ticks spent so far.
pub struct Snapshot {
    world: WorldState,
    firmware: Firmware,
    executor: Executor,
    steps: u64,
}

pub struct SimEpisode {
    pub spec: EpisodeSpec,
    pub world: Shared,
    pub arm: SimArm,
    pub gripper: SimGripper,
    pub camera: SimCamera,
    pub executor: Executor,
    /// Control ticks spent on camera moves and the action.
    pub steps: u64,
}

/// A camera pose looking at `target` from `eye` (OpenCV axes, image "down" = world
/// down as far as the view direction allows).
pub fn look_at(eye: &Vector3<f64>, target: &Vector3<f64>) -> Isometry3<f64> {
    let z = (target - eye).normalize();
    let up = Vector3::z();
    let mut x = z.cross(&up);
    if x.norm() < 1e-6 {
        x = Vector3::y();
    }
    let x = x.normalize();
    let y = z.cross(&x);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(Translation3::from(*eye), UnitQuaternion::from_rotation_matrix(&r))
}

impl SimEpisode {
    pub fn new(spec: EpisodeSpec) -> Result<Self, SimEpisodeError> {
        let scene = SceneSpec::generate(spec.category, spec.task, spec.seed, spec.image);
        let hand_eye = HandEye::wrist_default();
        let world = Rc::new(RefCell::new(World::new(scene, hand_eye)?));
        let e = Self {
            spec,
            arm: sim_arm(world.clone()),
            gripper: SimGripper(world.clone()),
            camera: SimCamera::new(world.clone()),
            world,
            executor: Executor::new(ExecConfig::default()),
            steps: 0,
        };
        // A view the arm cannot reach is redrawn (deterministically from the seed).
        let mut attempt = 0;
        let q = loop {
            match e.camera_ik(&e.global_view(attempt)) {
                Ok(q) => break q,
                Err(SimEpisodeError::Exec(ExecError::Unreachable(err))) if attempt >= 16 => {
                    return Err(SimEpisodeError::NoGlobalView(err))
                }
                Err(err) if attempt >= 16 => return Err(err),
                Err(_) => attempt += 1,
            }
        };
        e.world.borrow_mut().set_arm(q.into());
        // Let the part and the hold settle before the first frame.
        e.world.borrow_mut().idle(&q, 200);
        Ok(e)
    }

    /// The global view: 0.55-0.65 m from the object's front, 15-30 degrees above it,
    /// up to 15 degrees to either side (drawn from the episode's seed).
    pub fn global_view(&self, attempt: u64) -> Isometry3<f64> {
        let w = self.world.borrow();
        let o = &w.spec.object;
        // The salt spells a word; its grouping is the word's.
        #[allow(clippy::unusual_byte_groupings)]
        let mut rng = Rng::seed_from_u64(self.spec.seed ^ 0x5EED_0F_F1E1D ^ attempt.wrapping_mul(0x9E37_79B9));
        let dist = rng.random_range(0.55..0.65);
        let el = rng.random_range(15f64..30.0).to_radians();
        let az = rng.random_range(-15f64..15.0).to_radians() + o.yaw;
        let target = Vector3::new(o.front[0], o.front[1], o.front[2]);
        let dir = Vector3::new(-(az.cos()), -(az.sin()), 0.0) * el.cos() + Vector3::z() * el.sin();
        look_at(&(target + dir * dist), &target)
    }

    /// Where the camera is now (base frame): the arm's forward kinematics at its measured
    /// joints, through the hand-eye mount.
    pub fn camera_pose(&self) -> Isometry3<f64> {
        let w = self.world.borrow();
        self.executor.model.o_t_ee(&w.q()) * w.hand_eye.0
    }

    /// Joint angles that put the camera at `cam`.
    pub fn camera_ik(&self, cam: &Isometry3<f64>) -> Result<Vector7, SimEpisodeError> {
        let w = self.world.borrow();
        let ee = cam * w.hand_eye.0.inverse();
        let q0 = w.q();
        ik::solve_comfortable(&self.executor.model, &ee, &q0).map_err(|e| SimEpisodeError::Exec(e.into()))
    }

    /// Move the camera to `cam` with a real arm motion (IK + joint impedance).
    pub fn move_camera(&mut self, cam: &Isometry3<f64>) -> Result<(), SimEpisodeError> {
        let ee = cam * self.world.borrow().hand_eye.0.inverse();
        let mut ticks = 0;
        let r = self.executor.move_to(&mut self.arm, &ee, &mut ticks);
        self.steps += ticks;
        if let Err(ExecError::Arm { .. }) = &r {
            // A reflex stops the move where it is; recover so that the episode goes on.
            let _ = imagemanip_hal::Arm::automatic_error_recovery(&mut self.arm);
        }
        r.map_err(SimEpisodeError::Exec)
    }

    /// The episode now, to try several actions from the same views (`restore` before
    /// each): physics steps instead of new scenes and renders.
    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            world: self.world.borrow().state(),
            firmware: self.arm.firmware.clone(),
            executor: self.executor.clone(),
            steps: self.steps,
        }
    }

    /// Back to `s`, taken from this episode.
    pub fn restore(&mut self, s: &Snapshot) {
        self.world.borrow_mut().restore(&s.world);
        self.arm.firmware = s.firmware.clone();
        self.executor = s.executor.clone();
        self.steps = s.steps;
    }

    pub fn capture(&mut self) -> Result<Capture, SimEpisodeError> {
        Ok(self.world.borrow_mut().capture()?)
    }

    /// Execute `action` and judge it.
    pub fn execute(&mut self, action: &Action) -> Result<(Option<Outcome>, EpisodeResult), SimEpisodeError> {
        // The contact point as a point of the part, to follow it as the part moves.
        let part_start = self.world.borrow().truth().part_pose;
        let on_part = part_start.inverse_transform_point(&action.contact.into());
        let outcome = match self.executor.execute(&mut self.arm, &mut self.gripper, action) {
            Ok(o) => o,
            Err(e) => {
                // What stopped the attempt (a reflex, an unreachable pre-contact pose, an
                // invalid action) makes it a failed one; after a reflex the robot recovers.
                if let ExecError::Arm { .. } = e {
                    let _ = imagemanip_hal::Arm::automatic_error_recovery(&mut self.arm);
                }
                let w = self.world.borrow();
                let result = EpisodeResult {
                    success: false,
                    displacement: w.part_displacement(),
                    contact: w.touching_object(),
                    steps: self.steps,
                    stop: e.to_string(),
                    robot_abort: matches!(e, ExecError::Arm { source: imagemanip_hal::ArmError::Reflex { .. }, .. }),
                };
                return Ok((None, result));
            }
        };
        self.steps += outcome.ticks;
        let w = self.world.borrow();
        let displacement = w.part_displacement();
        let threshold = if action.long { 0.1 } else { 0.01 };
        let up: Vector3<f64> = action.rotation.column(2).into();
        let part_end = w.truth().part_pose;
        let pulled_back = (part_end * on_part - part_start * on_part).dot(&-up) > 0.0;
        let moved = displacement.abs() > threshold;
        let success = moved && (action.primitive == Primitive::Push || pulled_back);
        let result = EpisodeResult {
            success,
            displacement,
            contact: outcome.contact,
            steps: self.steps,
            stop: format!("{:?}", outcome.stop),
            robot_abort: false,
        };
        Ok((Some(outcome), result))
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SimEpisodeError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("execution: {0}")]
    Exec(ExecError),
    #[error("no global view the arm can reach after 17 draws: {0}")]
    NoGlobalView(imagemanip_hal::ik::IkError),
}
