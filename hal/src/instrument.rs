//! An `Arm` wrapper that times every control callback (into a buffer sized up front,
//! so timing allocates nothing) and calls hooks around it, e.g. to switch a counting
//! allocator on and off. Used by `control-bench` and the allocation test.

use crate::arm::{Arm, ArmError, CollisionThresholds, Torques};
use crate::state::RobotState;
use std::time::{Duration, Instant};

pub struct Instrumented<A: Arm> {
    pub inner: A,
    /// Callback durations in nanoseconds, in tick order (stops growing at capacity).
    pub ticks_ns: Vec<u32>,
    pub enter: fn(),
    pub exit: fn(),
}

impl<A: Arm> Instrumented<A> {
    pub fn new(inner: A, capacity: usize) -> Self {
        Self { inner, ticks_ns: Vec::with_capacity(capacity), enter: || {}, exit: || {} }
    }
}

impl<A: Arm> Arm for Instrumented<A> {
    fn read_once(&mut self) -> Result<RobotState, ArmError> {
        self.inner.read_once()
    }
    fn control_torques(&mut self, callback: &mut dyn FnMut(&RobotState, Duration) -> Torques) -> Result<(), ArmError> {
        let (times, enter, exit) = (&mut self.ticks_ns, self.enter, self.exit);
        self.inner.control_torques(&mut |s, p| {
            enter();
            let t = Instant::now();
            let out = callback(s, p);
            let ns = t.elapsed().as_nanos().min(u32::MAX as u128) as u32;
            exit();
            if times.len() < times.capacity() {
                times.push(ns);
            }
            out
        })
    }
    fn set_collision_behavior(&mut self, t: CollisionThresholds) -> Result<(), ArmError> {
        self.inner.set_collision_behavior(t)
    }
    fn stop(&mut self) -> Result<(), ArmError> {
        self.inner.stop()
    }
    fn automatic_error_recovery(&mut self) -> Result<(), ArmError> {
        self.inner.automatic_error_recovery()
    }
}
