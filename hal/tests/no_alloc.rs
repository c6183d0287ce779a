//! The control tick allocates nothing: every episode of the executor on the mock arm,
//! counting every allocation and free made anywhere inside `control_torques` (the
//! controller callbacks and the mock backend's loop). Built with `harness = false`:
//! no test harness threads exist in this process to allocate while the counter is on.

use imagemanip_hal::arm::{Arm, ArmError, CollisionThresholds, Torques};
use imagemanip_hal::executor::{ExecConfig, Executor};
use imagemanip_hal::scenarios::Scenario;
use imagemanip_hal::RobotState;
use imagemanip_tests::alloc_count::{self, CountingAlloc};
use std::time::Duration;

#[global_allocator]
static A: CountingAlloc = CountingAlloc;

/// Counts through each whole control loop.
struct Counted<A: Arm>(A, usize);

impl<A: Arm> Arm for Counted<A> {
    fn read_once(&mut self) -> Result<RobotState, ArmError> {
        self.0.read_once()
    }
    fn control_torques(&mut self, cb: &mut dyn FnMut(&RobotState, Duration) -> Torques) -> Result<(), ArmError> {
        let mut ticks = 0;
        alloc_count::start();
        let r = self.0.control_torques(&mut |s, p| {
            ticks += 1;
            cb(s, p)
        });
        alloc_count::stop();
        self.1 += ticks;
        r
    }
    fn set_collision_behavior(&mut self, t: CollisionThresholds) -> Result<(), ArmError> {
        self.0.set_collision_behavior(t)
    }
    fn stop(&mut self) -> Result<(), ArmError> {
        self.0.stop()
    }
    fn automatic_error_recovery(&mut self) -> Result<(), ArmError> {
        self.0.automatic_error_recovery()
    }
}

fn control_loops_allocate_nothing() {
    let ex = Executor::new(ExecConfig::default());
    let mut ticks = 0;
    for ep in Scenario::ALL {
        let (arm, action) = ep.setup();
        let mut gripper = arm.gripper();
        let mut arm = Counted(arm, 0);
        ex.execute(&mut arm, &mut gripper, &action).unwrap_or_else(|e| panic!("{}: {e}", ep.name()));
        ticks += arm.1;
    }
    assert!(ticks > 30_000, "only {ticks} ticks ran");
    assert_eq!(alloc_count::count(), 0, "allocations or frees inside control loops over {ticks} ticks");
}

fn main() {
    control_loops_allocate_nothing();
    // The summary line in libtest's format, so that scripts/test.sh counts it.
    println!("test control_loops_allocate_nothing ... ok");
    println!("test result: ok. 1 passed; 0 failed; 0 ignored; 0 measured; 0 filtered out");
}
