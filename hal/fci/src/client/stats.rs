//! What the client counts over its control loops, without allocating per tick: lost
//! states (gaps in `message_id`), malformed datagrams, the robot's command success
//! rate, and a 1 us histogram of the state-to-command turnaround.

use std::time::Duration;

/// Turnarounds beyond this land in the last bucket.
const BUCKETS: usize = 2000;

#[derive(Clone, Debug)]
pub struct LoopStats {
    pub ticks: u64,
    /// States the robot sent that this client never saw (gaps in `message_id`).
    pub lost_states: u64,
    /// Datagrams dropped as malformed (size, codes, bools, NaN or Inf).
    pub malformed: u64,
    /// Datagrams from another address than the robot's, dropped.
    pub foreign: u64,
    /// The robot's `control_command_success_rate`: the newest and the lowest seen.
    pub last_success_rate: f64,
    pub min_success_rate: f64,
    turnaround_us: Box<[u32; BUCKETS]>,
}

impl LoopStats {
    pub fn new() -> Self {
        Self {
            ticks: 0,
            lost_states: 0,
            malformed: 0,
            foreign: 0,
            last_success_rate: 1.0,
            min_success_rate: 1.0,
            turnaround_us: Box::new([0; BUCKETS]),
        }
    }

    pub fn tick(&mut self, turnaround: Duration) {
        self.ticks += 1;
        let us = (turnaround.as_micros() as usize).min(BUCKETS - 1);
        self.turnaround_us[us] += 1;
    }

    pub fn success_rate(&mut self, r: f64) {
        self.last_success_rate = r;
        self.min_success_rate = self.min_success_rate.min(r);
    }

    /// The turnaround quantile `q` (0..=1) in microseconds (an upper bound: bucket end).
    pub fn turnaround_quantile_us(&self, q: f64) -> u32 {
        let n: u64 = self.turnaround_us.iter().map(|&c| c as u64).sum();
        if n == 0 {
            return 0;
        }
        let want = ((n as f64) * q).ceil().max(1.0) as u64;
        let mut seen = 0;
        for (us, &c) in self.turnaround_us.iter().enumerate() {
            seen += c as u64;
            if seen >= want {
                return us as u32 + 1;
            }
        }
        BUCKETS as u32
    }

    pub fn reset(&mut self) {
        self.ticks = 0;
        self.lost_states = 0;
        self.malformed = 0;
        self.foreign = 0;
        self.last_success_rate = 1.0;
        self.min_success_rate = 1.0;
        self.turnaround_us.fill(0);
    }
}

impl Default for LoopStats {
    fn default() -> Self {
        Self::new()
    }
}
