//! Hardware abstraction for the Franka Emika Panda, its gripper and the wrist camera:
//! small traits, the arm's model, impedance control and the force-feedback executor.
//!
//! Not built yet: issue 5. The crate exists so that the workspace has the layout the
//! user fixed.
