//! `imagemanip-sim serve`: the simulated world as hardware for the deployed processes.
//! It serves what a Panda and a camera would: the arm and the hand, and camera frames at
//! a set rate over iceoryx2. The arm and hand are served one of two ways:
//! * over the links (`imagemanip-arm --backend sim`): the sensed state at 1 kHz, a step
//!   of physics per torque command while a control loop runs (lock-step), the robot's
//!   idle hold at wall-clock 1 kHz between loops;
//! * over FCI version 5 (`--fci HOST`, `imagemanip-arm --backend fci`): the robot on
//!   HOST:1337 and the hand on HOST:1338, a clocked 1 kHz state stream, the robot's
//!   mode machine, deadline accounting and firmware (`imagemanip_fci::emulator`).
//!
//! The mock loop resets episodes through `sim/control` and reads the ground truth on
//! `sim/report`.

use crate::error::ToolError;
use imagemanip_fci::emulator::{Clock, Faults, GripperServer, PacketLog, RobotServer};
use imagemanip_hal::model::kinematics::to_column_major;
use imagemanip_hal::model::Vector7;
use imagemanip_link::convert::to_msg;
use imagemanip_link::messages::*;
use imagemanip_link::services::*;
use imagemanip_link::{Links, Wait};
use imagemanip_sim::backend::{SimGripper, WorldPlant};
use imagemanip_sim::episode::{EpisodeSpec, SimEpisode};
use imagemanip_sim::{Category, Primitive};
use std::net::IpAddr;
use std::time::{Duration, Instant};

fn spec_of(c: &SimControl, image: u32) -> Result<EpisodeSpec, ToolError> {
    let category = *Category::ALL.get(c.category as usize).ok_or_else(|| {
        ToolError::Peer(format!("sim/control: category index {} (0..{})", c.category, Category::ALL.len()))
    })?;
    let task =
        Primitive::try_from(c.task).map_err(|t| ToolError::Peer(format!("sim/control: task {t} (1 push, 2 pull)")))?;
    Ok(EpisodeSpec { task, category, seed: c.seed, long: c.long_horizon != 0, image })
}

/// Serving the arm and the hand over FCI instead of the links.
pub struct FciOptions {
    pub host: IpAddr,
    /// The protocol version the emulated robot speaks (5; another to test refusal).
    pub version: u16,
    pub faults: Faults,
    pub capture: Option<std::path::PathBuf>,
    /// Virtual walls the robot enforces every tick (a Panda's are set in Desk).
    pub walls: Option<([f64; 3], [f64; 3])>,
}

/// The arm and the hand as `serve` offers them.
// One per process, for its whole life.
#[allow(clippy::large_enum_variant)]
enum Hardware {
    Links(LinkHardware),
    Fci { robot: RobotServer, hand: GripperServer, clock: Clock },
}

/// The lock-step link hardware: state out, a torque command in, one step of physics.
struct LinkHardware {
    state_tx: Sender<RobotStateMsg>,
    cmd_rx: Receiver<TorqueCommand>,
    grip_rx: Receiver<GripperCommand>,
    grip_tx: Sender<GripperStatus>,
    hold: Vector7,
    seq: u64,
    // A command stepped the physics since the last idle tick: the next idle tick takes
    // the hold where the arm is then. Not a wall-clock window: a simulator descheduled
    // for a few ms after a loop's last command held a stale pose, and the hold dragged
    // the arm back toward it at ~1 rad/s (the next motion then started moving and hit
    // joint 6's torque limit in its first ticks).
    commanded: bool,
    next_tick: Instant,
}

impl LinkHardware {
    fn new(links: &Links, ep: &SimEpisode) -> Result<Self, ToolError> {
        let hw = Self {
            state_tx: links.sender::<RobotStateMsg>(&SIM_STATE)?,
            cmd_rx: links.receiver::<TorqueCommand>(&SIM_COMMAND)?,
            grip_rx: links.receiver::<GripperCommand>(&SIM_GRIPPER)?,
            grip_tx: links.sender::<GripperStatus>(&SIM_GRIPPER_STATUS)?,
            hold: ep.world.borrow().q(),
            seq: 0,
            commanded: false,
            next_tick: Instant::now(),
        };
        hw.state_tx.send(to_msg(&ep.world.borrow().sense(), 0, now_ns()))?;
        Ok(hw)
    }

    fn step(&mut self, ep: &SimEpisode) -> Result<(), ToolError> {
        while let Some(g) = self.grip_rx.next()? {
            let mut w = ep.world.borrow_mut();
            // Checked on receipt: a command of another kind never arrives.
            let held = match g.action() {
                Ok(GripperAction::Grasp) => w.grasp(g.force),
                Ok(GripperAction::Move) | Err(_) => {
                    w.move_fingers(g.width, g.force);
                    false
                }
            };
            self.hold = w.q();
            let status = GripperStatus { layout: LAYOUT, held: held as u32, id: g.id, width: w.finger_width() };
            self.grip_tx.send(status)?;
        }
        // A command answering the latest state steps the physics now (lock-step).
        let wait = self.next_tick.saturating_duration_since(Instant::now()).min(Duration::from_millis(1));
        let stepped = match self.cmd_rx.wait(wait, Duration::from_secs(3600))? {
            Wait::Message(c) if c.brake != 0 && c.layout == LAYOUT => {
                // Brakes: the arm stays where it is now, whatever the last loop did.
                self.hold = ep.world.borrow().q();
                self.commanded = false;
                false
            }
            Wait::Message(c) if c.answers == self.seq && c.layout == LAYOUT => {
                ep.world.borrow_mut().step(&c.tau_J);
                self.commanded = true;
                true
            }
            _ => false,
        };
        let idle = !stepped && Instant::now() >= self.next_tick;
        if idle {
            let mut w = ep.world.borrow_mut();
            // Commands stopped: the robot holds where the last loop left it.
            if std::mem::take(&mut self.commanded) {
                self.hold = w.q();
            }
            w.idle(&self.hold, 1);
        }
        if stepped || idle {
            self.seq += 1;
            self.state_tx.send(to_msg(&ep.world.borrow().sense(), self.seq, now_ns()))?;
            self.next_tick = Instant::now() + Duration::from_millis(1);
        }
        Ok(())
    }
}

impl Hardware {
    fn new(links: &Links, ep: &SimEpisode, fci: Option<FciOptions>) -> Result<Self, ToolError> {
        let Some(o) = fci else { return Ok(Hardware::Links(LinkHardware::new(links, ep)?)) };
        let capture = |suffix: &str| -> Result<Option<PacketLog>, ToolError> {
            o.capture
                .as_ref()
                .map(|p| {
                    let p = p.with_extension(suffix);
                    PacketLog::create(&p).map_err(ToolError::at(&p))
                })
                .transpose()
        };
        let mut robot = RobotServer::bind(o.host, o.version, o.faults, capture("robot.log")?)?;
        // The simulator's reflexes sit above the manipulation forces until a client sets its own.
        robot.set_collision(imagemanip_sim::backend::COLLISION);
        robot.firmware.walls = o.walls;
        let hand = GripperServer::bind(o.host, imagemanip_fci::protocol::gripper::VERSION, capture("gripper.log")?)?;
        Ok(Hardware::Fci { robot, hand, clock: Clock::new() })
    }

    /// The new episode's arm is held where it starts.
    fn reset(&mut self, ep: &SimEpisode) {
        match self {
            Hardware::Links(l) => l.hold = ep.world.borrow().q(),
            Hardware::Fci { robot, .. } => robot.reset_hold(),
        }
    }

    fn step(&mut self, ep: &SimEpisode) -> Result<(), ToolError> {
        match self {
            Hardware::Links(l) => l.step(ep),
            Hardware::Fci { robot, hand, clock } => {
                clock.wait();
                robot.cycle(&mut WorldPlant(ep.world.clone()))?;
                Ok(hand.cycle(&mut SimGripper(ep.world.clone()))?)
            }
        }
    }
}

pub fn serve(prefix: &str, image: u32, frame_hz: f64, fci: Option<FciOptions>) -> Result<(), ToolError> {
    let links = Links::new(prefix, "sim")?;
    let mut ctl_rx = links.receiver::<SimControl>(&SIM_CONTROL)?;
    let report_tx = links.sender::<SimReport>(&SIM_REPORT)?;
    let px = (image * image * 3) as usize;
    let mut frames = links.frame_sender_on(&SIM_FRAMES, px)?;

    let first = SimControl { category: 0, task: 2, ..SimControl::default() };
    let mut ep = SimEpisode::new(spec_of(&first, image)?)?;
    let mut episode = 0u64;
    let mut part_start = ep.world.borrow().truth().part_pose;
    let over = fci.as_ref().map_or("the links".to_string(), |o| format!("FCI on {}:1337 (hand :1338)", o.host));
    let mut hw = Hardware::new(&links, &ep, fci)?;
    let mut next_frame = Instant::now();
    let mut next_report = Instant::now();
    let frame_period = Duration::from_secs_f64(1.0 / frame_hz.max(0.1));
    let mut cap = ep.world.borrow_mut().capture()?;
    eprintln!(
        "imagemanip-sim serve: prefix {prefix}, arm and hand over {over}, {image}x{image} frames at {frame_hz} Hz"
    );
    loop {
        while let Some(c) = ctl_rx.next()? {
            if c.command() == Ok(SimCommand::Reset) {
                match spec_of(&c, image).and_then(|s| Ok(SimEpisode::new(s)?)) {
                    Ok(new) => {
                        ep = new;
                        // The new world's renderer starts now, not in the middle of a motion.
                        ep.world.borrow_mut().render_into(&mut cap)?;
                        episode = c.episode;
                        part_start = ep.world.borrow().truth().part_pose;
                        hw.reset(&ep);
                    }
                    Err(why) => eprintln!("sim: reset refused: {why}"),
                }
                next_report = Instant::now();
            }
        }
        hw.step(&ep)?;
        if Instant::now() >= next_frame {
            next_frame += frame_period;
            // A camera gives RGB: render without the ground-truth labels.
            // The frame shows the world as it is now; the render takes a while after.
            let capture_ns = now_ns();
            ep.world.borrow_mut().render_into(&mut cap)?;
            let c = &cap;
            let (k, w) = (c.info.intrinsics, c.info.width);
            frames.send_with(c.rgb.len(), |h, out| {
                out.copy_from_slice(&c.rgb);
                h.width = w;
                h.height = c.info.height;
                h.stride = 3 * w;
                h.capture_ns = capture_ns;
                h.intrinsics = [k.fx, k.fy, k.cx, k.cy];
                h.o_t_cam = c.info.o_t_cam;
            })?;
        }
        if Instant::now() >= next_report {
            next_report += Duration::from_millis(100);
            let w = ep.world.borrow();
            let truth = w.truth();
            report_tx.send(SimReport {
                layout: LAYOUT,
                ready: 1,
                episode,
                stamp_ns: now_ns(),
                sim_time: w.time(),
                displacement: w.part_displacement(),
                part_pose: to_column_major(&truth.part_pose),
                part_pose_start: to_column_major(&part_start),
            })?;
        }
    }
}
