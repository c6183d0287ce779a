//! The simulator as the arm's and hand's hardware, over the links (as libfranka talks
//! to the robot over UDP): each control tick sends one torque command answering the
//! latest state and waits for the next state. The firmware (shaping, limits, reflexes)
//! runs here, on the client, as libfranka's does; the simulator holds the arm between
//! control loops as the robot does.

use imagemanip_hal::arm::{CollisionThresholds, Gripper, GripperError};
use imagemanip_hal::firmware::{Firmware, Plant, SimulatedArm};
use imagemanip_hal::model::params::{GRIPPER_MAX_WIDTH, N};
use imagemanip_hal::state::{Errors, RobotState};
use imagemanip_hal::BackendError;
use imagemanip_link::convert::from_msg;
use imagemanip_link::messages::{GripperAction, GripperCommand, GripperStatus, RobotStateMsg, TorqueCommand};
use imagemanip_link::services::{Receiver, Sender, SIM_COMMAND, SIM_GRIPPER, SIM_GRIPPER_STATUS, SIM_STATE};
use imagemanip_link::{LinkError, Links, Wait};
use std::time::{Duration, Instant};

/// How long a tick may wait for the simulator's state before the link counts as lost
/// (libfranka: 20 lost packets in a row stop the robot).
const TICK_TIMEOUT: Duration = Duration::from_millis(20);
/// Between control loops the simulator publishes at 1 kHz; silent this long, it is gone
/// (libfranka's UDP receive timeout).
const IDLE_STATE_TIMEOUT: Duration = Duration::from_secs(1);

/// The simulator gone, as the arm process sees it between control loops.
#[derive(Debug, thiserror::Error)]
pub enum SimLost {
    #[error(transparent)]
    Link(#[from] LinkError),
    /// `dropped` says what malformed states were dropped meanwhile, if any.
    #[error("no simulator state for {silent:?}{dropped}")]
    Silent { silent: Duration, dropped: String },
}

pub struct LinkPlant {
    state: Receiver<RobotStateMsg>,
    command: Sender<TorqueCommand>,
    last: RobotStateMsg,
    /// When `last` arrived.
    last_at: Instant,
    t0: Instant,
    lost: Option<String>,
    /// The last malformed state dropped, for the reason a loss gives.
    malformed: Option<imagemanip_link::received::Malformed>,
}

impl LinkPlant {
    pub fn connect(links: &Links, wait: Duration) -> Result<Self, LinkError> {
        let mut state = links.receiver::<RobotStateMsg>(&SIM_STATE)?;
        let command = links.sender::<TorqueCommand>(&SIM_COMMAND)?;
        let t = Instant::now();
        let last = loop {
            match state.wait(Duration::from_millis(50), wait)? {
                Wait::Message(m) => break m,
                _ if t.elapsed() > wait => {
                    return Err(LinkError::Iceoryx {
                        service: SIM_STATE.name.into(),
                        what: format!(
                            "no state from the simulator within {wait:?} (is `imagemanip-sim serve` running?)"
                        ),
                    })
                }
                _ => {}
            }
        };
        Ok(Self { state, command, last, last_at: Instant::now(), t0: Instant::now(), lost: None, malformed: None })
    }

    /// Take the newest state (between control loops, when nothing waits for it); an
    /// error when none came for `IDLE_STATE_TIMEOUT`: the simulator is gone.
    pub fn refresh(&mut self) -> Result<(), SimLost> {
        let newest = self.state.latest()?;
        self.note_malformed();
        if let Some(m) = newest {
            self.take(m);
            // States flow again: a loss ended the motion it happened in (a reflex the
            // arm recovers from), not every later one.
            self.lost = None;
        } else if self.last_at.elapsed() > IDLE_STATE_TIMEOUT {
            return Err(SimLost::Silent { silent: self.last_at.elapsed(), dropped: self.dropped() });
        }
        Ok(())
    }

    /// When the newest state was measured (the simulator's stamp).
    pub fn measured_ns(&self) -> u64 {
        self.last.stamp_ns
    }

    fn take(&mut self, m: RobotStateMsg) {
        self.last = m;
        self.last_at = Instant::now();
    }

    fn note_malformed(&mut self) {
        if let Some((_, why)) = self.state.rejected() {
            self.malformed = Some(why);
        }
    }

    /// What a loss report adds about malformed states dropped meanwhile.
    fn dropped(&self) -> String {
        match &self.malformed {
            Some(why) => format!(" ({} malformed dropped: {why})", self.state.malformed()),
            None => String::new(),
        }
    }
}

impl Plant for LinkPlant {
    fn sense(&self) -> RobotState {
        from_msg(&self.last, self.t0.elapsed())
    }

    fn actuate(&mut self, tau: &[f64; N]) {
        let answered = self.last.sequence;
        let cmd = TorqueCommand { answers: answered, tau_J: *tau, ..TorqueCommand::default() };
        if let Err(e) = self.command.send(cmd) {
            self.lost = Some(e.to_string());
            return;
        }
        let t = Instant::now();
        while t.elapsed() < TICK_TIMEOUT {
            let got = self.state.wait(Duration::from_millis(2), TICK_TIMEOUT);
            self.note_malformed();
            match got {
                Ok(Wait::Message(m)) if m.sequence > answered => {
                    self.take(m);
                    return;
                }
                Ok(_) => {}
                Err(e) => {
                    self.lost = Some(e.to_string());
                    return;
                }
            }
        }
        self.lost = Some(format!("no simulator state for {TICK_TIMEOUT:?} after a command{}", self.dropped()));
    }

    fn brake(&mut self) {
        let cmd = TorqueCommand { answers: self.last.sequence, brake: 1, ..TorqueCommand::default() };
        if let Err(e) = self.command.send(cmd) {
            self.lost = Some(e.to_string());
        }
    }

    fn fault(&self) -> Option<(Errors, String)> {
        self.lost.clone().map(|w| (Errors { communication_constraints_violation: true, ..Errors::default() }, w))
    }
}

pub type LinkArm = SimulatedArm<LinkPlant>;

pub fn link_arm(links: &Links, thresholds: CollisionThresholds) -> Result<LinkArm, LinkError> {
    Ok(SimulatedArm { plant: LinkPlant::connect(links, Duration::from_secs(10))?, firmware: Firmware::new(thresholds) })
}

pub struct LinkGripper {
    command: Sender<GripperCommand>,
    status: Receiver<GripperStatus>,
    id: u64,
    width: f64,
}

impl LinkGripper {
    pub fn connect(links: &Links) -> Result<Self, LinkError> {
        Ok(Self {
            command: links.sender(&SIM_GRIPPER)?,
            status: links.receiver(&SIM_GRIPPER_STATUS)?,
            id: 0,
            width: GRIPPER_MAX_WIDTH,
        })
    }

    fn request(&mut self, action: GripperAction, width: f64, force: f64) -> Result<GripperStatus, GripperError> {
        self.id += 1;
        let id = self.id;
        self.command
            .send(GripperCommand::new(action, id, width, force))
            .map_err(|e| GripperError::Backend(BackendError::new(e)))?;
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(5) {
            match self.status.wait(Duration::from_millis(20), Duration::from_secs(5)) {
                Ok(Wait::Message(s)) if s.id == id => {
                    self.width = s.width;
                    return Ok(s);
                }
                Ok(_) => {}
                Err(e) => return Err(GripperError::Backend(BackendError::new(e))),
            }
        }
        Err(GripperError::Backend(BackendError::msg("the simulated hand did not answer within 5 s")))
    }
}

impl Gripper for LinkGripper {
    fn move_to(&mut self, width: f64, _speed: f64) -> Result<(), GripperError> {
        imagemanip_hal::arm::check_width(width)?;
        self.request(GripperAction::Move, width, 20.0).map(|_| ())
    }
    fn grasp(&mut self, width: f64, _speed: f64, force: f64, epsilon: f64) -> Result<bool, GripperError> {
        imagemanip_hal::arm::check_grasp(width, force)?;
        let s = self.request(GripperAction::Grasp, width, force)?;
        Ok(s.held != 0 && (s.width - width).abs() <= epsilon)
    }
    fn width(&mut self) -> Result<f64, GripperError> {
        Ok(self.width)
    }
}
