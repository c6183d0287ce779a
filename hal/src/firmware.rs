//! What the robot's controller does around a user's 1 kHz torque callback, shared by
//! every simulated backend (the mock arm, the MuJoCo arm): libfranka's torque shaping,
//! the per-tick limit guard, the collision reflexes on the estimated external torques
//! and wrench, wall-clock pacing, and the robot mode. A backend supplies only its plant.

use crate::arm::{Arm, ArmError, CollisionThresholds, Torques};
use crate::control::{LimitGuard, TorqueShaper};
use crate::model::params::N;
use crate::state::{Errors, RobotMode, RobotState};
use std::time::{Duration, Instant};

/// A simulated robot body: it senses and it takes one tick of motor torques.
pub trait Plant {
    /// The sensed state; mode and errors are the firmware's and are overwritten.
    fn sense(&self) -> RobotState;
    /// One 1 ms tick with joint torques `tau` (gravity excluded: the plant adds the
    /// robot's gravity compensation).
    fn actuate(&mut self, tau: &[f64; N]);
    /// The brakes after a reflex: the arm stops where it is.
    fn brake(&mut self);
    /// A fault of the plant itself (for a remote one: the link lost), which ends a
    /// motion like the robot's own reflexes do.
    fn fault(&self) -> Option<(Errors, String)> {
        None
    }
    /// One 1 ms tick of the robot's own hold at `q` (between motions the robot holds
    /// position): a joint PD through the motors.
    fn hold(&mut self, q: &[f64; N]) {
        use crate::model::params::{HOLD_D, HOLD_K};
        let s = self.sense();
        let tau: [f64; N] = std::array::from_fn(|i| HOLD_K[i] * (q[i] - s.q[i]) - HOLD_D[i] * s.dq[i]);
        self.actuate(&tau);
    }
}

#[derive(Clone)]
pub struct Firmware {
    pub collision: CollisionThresholds,
    /// Virtual walls: the box (base frame, min and max corners) the hand must stay in,
    /// checked every tick; None: no walls.
    pub walls: Option<([f64; 3], [f64; 3])>,
    /// Pace the control loop to wall-clock 1 kHz, as the real robot does.
    pub realtime: bool,
    shaper: TorqueShaper,
    mode: RobotMode,
    errors: Errors,
}

impl Firmware {
    pub fn new(collision: CollisionThresholds) -> Self {
        Self {
            collision,
            walls: None,
            realtime: false,
            shaper: TorqueShaper::libfranka(),
            mode: RobotMode::Idle,
            errors: Errors::default(),
        }
    }

    pub fn state(&self, plant: &dyn Plant) -> RobotState {
        RobotState { robot_mode: self.mode, current_errors: self.errors, ..plant.sense() }
    }

    pub fn mode(&self) -> RobotMode {
        self.mode
    }

    /// libfranka's `control(torque_callback)`: until the callback says finished or a
    /// reflex ends the motion.
    pub fn control(
        &mut self,
        plant: &mut dyn Plant,
        callback: &mut dyn FnMut(&RobotState, Duration) -> Torques,
    ) -> Result<(), ArmError> {
        self.begin_motion()?;
        // libfranka shapes against the last commanded torque: zero when idle.
        self.shaper.reset(Some([0.0; N]));
        let mut period = Duration::ZERO;
        let mut deadline = Instant::now();
        loop {
            if self.realtime {
                // Sleep to just before the tick, then spin (sleep alone overshoots).
                deadline += Duration::from_millis(1);
                let now = Instant::now();
                if deadline > now + Duration::from_micros(200) {
                    std::thread::sleep(deadline - now - Duration::from_micros(150));
                }
                while Instant::now() < deadline {
                    std::hint::spin_loop();
                }
            }
            let s = self.state(plant);
            let out = callback(&s, period);
            let tau = self.shaper.shape(out.tau_J);
            self.tick(plant, &s, &tau)?;
            period = Duration::from_millis(1);
            if out.finished {
                self.finish_motion();
                return Ok(());
            }
        }
    }

    /// A motion starts (the robot's Move): refused while a reflex stands.
    pub fn begin_motion(&mut self) -> Result<(), ArmError> {
        if self.mode == RobotMode::Reflex {
            return Err(ArmError::NeedsRecovery);
        }
        self.mode = RobotMode::Move;
        Ok(())
    }

    /// The motion ended as asked: the robot is idle (and holds).
    pub fn finish_motion(&mut self) {
        if self.mode == RobotMode::Move {
            self.mode = RobotMode::Idle;
        }
    }

    /// The robot's side of one tick under a user's torque `tau` (already shaped): the
    /// limit guard on the state `s` and on `tau`, the collision reflexes, the plant's
    /// own fault; then the plant actuates. A trip ends the motion in Reflex, braked.
    pub fn tick(&mut self, plant: &mut dyn Plant, s: &RobotState, tau: &[f64; N]) -> Result<(), ArmError> {
        if let Err(e) = LimitGuard.check(s, tau) {
            let errors = match &e {
                ArmError::Reflex { errors, .. } => *errors,
                _ => Errors::default(),
            };
            return Err(self.reflex(plant, errors, e.to_string()));
        }
        self.collision_reflex(plant, s)?;
        if let Some((min, max)) = self.walls {
            let hand = [s.O_T_EE[12], s.O_T_EE[13], s.O_T_EE[14]];
            if !(0..3).all(|i| hand[i] >= min[i] && hand[i] <= max[i]) {
                let what = format!("hand at {hand:.3?} outside the virtual walls {min:?}..{max:?}");
                let e = Errors { cartesian_position_limits_violation: true, ..Errors::default() };
                return Err(self.reflex(plant, e, what));
            }
        }
        if let Some((errors, what)) = plant.fault() {
            return Err(self.reflex(plant, errors, what));
        }
        plant.actuate(tau);
        Ok(())
    }

    /// A reflex raised from outside the tick (the FCI emulator's communication
    /// constraints): Reflex mode, brakes, the error.
    pub fn trip(&mut self, plant: &mut dyn Plant, errors: Errors, what: String) -> ArmError {
        self.reflex(plant, errors, what)
    }

    /// The wrench (all six components: forces, then moments) and the joint torques
    /// against their thresholds. Written `!(x <= limit)`: NaN is a trip, never a pass.
    fn collision_reflex(&mut self, plant: &mut dyn Plant, s: &RobotState) -> Result<(), ArmError> {
        const AXES: [&str; 6] = ["force x", "force y", "force z", "moment x", "moment y", "moment z"];
        for (i, axis) in AXES.iter().enumerate() {
            let f = s.O_F_ext_hat_K[i];
            if !(f.abs() <= self.collision.cartesian_force[i]) {
                let unit = if i < 3 { "N" } else { "Nm" };
                let what =
                    format!("contact {axis} {f:.1} {unit} (base frame) beyond {}", self.collision.cartesian_force[i]);
                return Err(self.reflex(plant, Errors { cartesian_reflex: true, ..Errors::default() }, what));
            }
        }
        for i in 0..N {
            let t = s.tau_ext_hat_filtered[i];
            if !(t.abs() <= self.collision.joint_torque[i]) {
                let what =
                    format!("external torque {t:.1} Nm on joint {} beyond {}", i + 1, self.collision.joint_torque[i]);
                return Err(self.reflex(plant, Errors { joint_reflex: true, ..Errors::default() }, what));
            }
        }
        Ok(())
    }

    fn reflex(&mut self, plant: &mut dyn Plant, e: Errors, what: String) -> ArmError {
        self.mode = RobotMode::Reflex;
        self.errors = e;
        plant.brake();
        ArmError::Reflex { errors: e, what }
    }

    pub fn stop(&mut self, plant: &mut dyn Plant) {
        if self.mode == RobotMode::Move {
            self.mode = RobotMode::Idle;
        }
        plant.brake();
    }

    pub fn recover(&mut self) {
        self.mode = RobotMode::Idle;
        self.errors = Errors::default();
    }
}

/// A simulated arm: a plant under the firmware, as the `Arm` trait sees a robot.
pub struct SimulatedArm<P: Plant> {
    pub plant: P,
    pub firmware: Firmware,
}

impl<P: Plant> SimulatedArm<P> {
    pub fn state(&self) -> RobotState {
        self.firmware.state(&self.plant)
    }
}

impl<P: Plant> Arm for SimulatedArm<P> {
    fn read_once(&mut self) -> Result<RobotState, ArmError> {
        Ok(self.state())
    }

    fn control_torques(&mut self, callback: &mut dyn FnMut(&RobotState, Duration) -> Torques) -> Result<(), ArmError> {
        self.firmware.control(&mut self.plant, callback)
    }

    fn set_collision_behavior(&mut self, thresholds: CollisionThresholds) -> Result<(), ArmError> {
        self.firmware.collision = thresholds;
        Ok(())
    }

    fn stop(&mut self) -> Result<(), ArmError> {
        self.firmware.stop(&mut self.plant);
        Ok(())
    }

    fn automatic_error_recovery(&mut self) -> Result<(), ArmError> {
        self.firmware.recover();
        Ok(())
    }
}
