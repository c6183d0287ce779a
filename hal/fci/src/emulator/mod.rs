//! A Panda that speaks FCI: the robot server (version 5, port 1337) and the Franka
//! Hand's (version 3, port 1338) on any plant under the HAL's firmware, driven by a
//! clocked 1 kHz loop. `imagemanip-sim serve --fci HOST` runs it on the MuJoCo world;
//! the tests run it on the HAL's mock arm.

pub mod faults;
pub mod gripper;
pub mod packet_log;
pub mod robot;

pub use faults::Faults;
pub use gripper::GripperServer;
pub use packet_log::PacketLog;
pub use robot::{RobotServer, ServerStats};

use std::time::{Duration, Instant};

/// The 1 kHz clock: `wait` returns at the next millisecond (sleep to just before it,
/// then spin, as sleep alone overshoots). A cycle that ran long is not made up: the
/// next starts a full period later, so a client always has its millisecond.
pub struct Clock {
    next: Instant,
}

impl Clock {
    pub fn new() -> Self {
        Self { next: Instant::now() }
    }

    pub fn wait(&mut self) {
        let period = Duration::from_millis(1);
        self.next += period;
        let now = Instant::now();
        if self.next < now {
            self.next = now + period;
        }
        if self.next > now + Duration::from_micros(200) {
            std::thread::sleep(self.next - now - Duration::from_micros(150));
        }
        while Instant::now() < self.next {
            std::hint::spin_loop();
        }
    }
}

impl Default for Clock {
    fn default() -> Self {
        Self::new()
    }
}
