//! The simulated robot: a MuJoCo world (through `mujoco-rs`) with the Panda generated
//! from the HAL's parameters, its wrist camera, and generated articulated objects; HAL
//! backends on it. Only the simulator's binaries and tests link MuJoCo; the deployed
//! binaries do not depend on this crate.
//!
//! * [`panda`], [`objects`], [`scene`]: the MJCF of the arm, the objects and the world.
//! * [`world`]: one episode's physics with the robot's firmware-side behaviour
//!   (gravity compensation, [`observer`], the hand's controller, the grasp).
//! * [`camera`]: RGB, ground-truth depth and part segmentation.
//! * [`backend`]: `Arm`, `Gripper`, `Camera` on the world.

pub mod backend;
pub mod camera;
pub mod episode;
pub mod objects;
pub mod observer;
pub mod panda;
pub mod policy;
pub mod scene;
pub mod world;
mod xml;

pub use mujoco_rs;
pub use objects::{Category, Primitive, Split};
pub use scene::SceneSpec;
pub use world::{SimError, Truth, World};
