//! An emulated Panda on the HAL's mock arm (free space, home posture) in a thread of
//! the test, served on its own loopback address so that tests run side by side.

use imagemanip_fci::emulator::{Clock, Faults, GripperServer, RobotServer, ServerStats};
use imagemanip_hal::mock::{world::Empty, MockArm};
use imagemanip_hal::model::params::Q_HOME;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;

pub struct Emulated {
    pub host: String,
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<ServerStats>>,
}

pub fn start(host: &str, version: u16, faults: Faults) -> Emulated {
    start_with(host, version, faults, |_| {})
}

/// As `start`, with `setup` applied to the robot server before it serves.
pub fn start_with(host: &str, version: u16, faults: Faults, setup: fn(&mut RobotServer)) -> Emulated {
    let stop = Arc::new(AtomicBool::new(false));
    let (tx, rx) = mpsc::channel();
    let (h, s) = (host.parse().unwrap(), stop.clone());
    let handle = std::thread::spawn(move || {
        let mut arm = MockArm::new(Q_HOME, Empty);
        let mut hand = arm.gripper();
        let mut robot = RobotServer::bind(h, version, faults, None).unwrap();
        setup(&mut robot);
        let mut gripper = GripperServer::bind(h, 3, None).unwrap();
        tx.send(()).unwrap();
        let mut clock = Clock::new();
        while !s.load(Ordering::Relaxed) {
            clock.wait();
            robot.cycle(&mut arm.plant).unwrap();
            gripper.cycle(&mut hand).unwrap();
        }
        robot.stats
    });
    rx.recv().unwrap();
    Emulated { host: host.into(), stop, handle: Some(handle) }
}

impl Emulated {
    pub fn stop(mut self) -> ServerStats {
        self.stop.store(true, Ordering::Relaxed);
        self.handle.take().unwrap().join().unwrap()
    }
}

impl Drop for Emulated {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}
