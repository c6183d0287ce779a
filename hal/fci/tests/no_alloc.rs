//! The FCI control loop allocates nothing per tick: `FciArm`'s torque loop (receive and
//! decode the state, the callback, shape, encode and send the command, the checks)
//! over 2000 ticks against the emulator, counting every allocation and free in this
//! process from the second tick to the last. The emulator runs in a child process (this
//! binary again) so that only the client is counted. `harness = false`: no test
//! threads exist here to allocate while the counter is on.

use imagemanip_fci::emulator::{Clock, Faults, GripperServer, RobotServer};
use imagemanip_fci::FciArm;
use imagemanip_hal::arm::{Arm, Torques};
use imagemanip_hal::mock::{world::Empty, MockArm};
use imagemanip_hal::model::params::Q_HOME;
use imagemanip_tests::alloc_count::{self, CountingAlloc};
use std::time::{Duration, Instant};

#[global_allocator]
static A: CountingAlloc = CountingAlloc;

const HOST: &str = "127.0.2.50";

fn emulator(seconds: u64) {
    let mut arm = MockArm::new(Q_HOME, Empty);
    let mut hand = arm.gripper();
    let h = HOST.parse().unwrap();
    let mut robot = RobotServer::bind(h, 5, Faults::default(), None).unwrap();
    let mut gripper = GripperServer::bind(h, 3, None).unwrap();
    let mut clock = Clock::new();
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(seconds) {
        clock.wait();
        robot.cycle(&mut arm.plant).unwrap();
        gripper.cycle(&mut hand).unwrap();
    }
}

fn main() {
    if std::env::var_os("FCI_NO_ALLOC_EMULATOR").is_some() {
        return emulator(20);
    }
    let mut child =
        std::process::Command::new(std::env::current_exe().unwrap()).env("FCI_NO_ALLOC_EMULATOR", "1").spawn().unwrap();
    let t = Instant::now();
    let mut arm = loop {
        match FciArm::connect(HOST) {
            Ok(a) => break a,
            Err(e) if t.elapsed() > Duration::from_secs(10) => panic!("no emulator: {e}"),
            Err(_) => std::thread::sleep(Duration::from_millis(50)),
        }
    };
    let q0 = arm.read_once().unwrap().q;
    let (k, d) = ([300.0, 300.0, 300.0, 300.0, 125.0, 75.0, 25.0], [25.0, 25.0, 25.0, 25.0, 15.0, 12.0, 7.0]);
    let mut ticks = 0;
    arm.control_torques(&mut |s, _| {
        ticks += 1;
        if ticks == 2 {
            alloc_count::start();
        }
        let tau: [f64; 7] = std::array::from_fn(|i| k[i] * (q0[i] - s.q[i]) - d[i] * s.dq[i]);
        if ticks == 2000 {
            alloc_count::stop();
            Torques::finished(tau)
        } else {
            Torques::new(tau)
        }
    })
    .unwrap();
    let _ = child.kill();
    let _ = child.wait();
    assert_eq!(ticks, 2000);
    assert_eq!(alloc_count::count(), 0, "allocations or frees in the FCI loop over {} ticks", ticks - 2);
    // The summary line in libtest's format, so that scripts/test.sh counts it.
    println!("test fci_torque_loop_allocates_nothing ... ok");
    println!("test result: ok. 1 passed; 0 failed; 0 ignored; 0 measured; 0 filtered out");
}
