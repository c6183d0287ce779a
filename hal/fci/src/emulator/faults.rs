//! Faults the emulator can inject, for tests: lost commands (a share, or a run),
//! late states, a closed connection, and the protocol version it claims.

use std::time::Duration;

#[derive(Clone, Debug, Default, PartialEq)]
pub struct Faults {
    /// This share of the commands is lost (a fixed pseudo-random sequence).
    pub drop_share: f64,
    /// From this motion cycle on (counted over all motions since the start), this many
    /// commands in a row are lost.
    pub drop_run: Option<(u64, u64)>,
    /// Each state leaves this late (the client's window shrinks by as much).
    pub delay: Option<Duration>,
    /// The TCP connection is closed at this motion cycle (counted over all motions).
    pub close_tcp_at: Option<u64>,
    /// Every this many cycles a malformed datagram goes out before the state: in turn
    /// short, oversize, one byte off, NaN in `dq`, Inf in `O_T_EE`, a bool of 2.
    pub garbage_every: Option<u64>,
    /// The user stop is pressed at this motion cycle and released this many cycles later.
    pub user_stop: Option<(u64, u64)>,
}

/// A `--fault` value that names no fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("--fault {spec}: {what}")]
pub struct FaultSpecError {
    pub spec: String,
    pub what: String,
}

impl Faults {
    /// Parse one `--fault` value: `drop-share=0.02`, `drop-run=AT:COUNT`,
    /// `delay-us=300`, `close-tcp=CYCLE`, `garbage=EVERY`, `user-stop=AT:CYCLES`.
    pub fn add(&mut self, spec: &str) -> Result<(), FaultSpecError> {
        let bad = |what: String| FaultSpecError { spec: spec.to_string(), what };
        let (k, v) = spec.split_once('=').ok_or_else(|| bad("expected KEY=VALUE".into()))?;
        let num = |s: &str| s.parse::<u64>().map_err(|e| bad(e.to_string()));
        match k {
            "drop-share" => {
                let share: f64 = v.parse().map_err(|e: std::num::ParseFloatError| bad(e.to_string()))?;
                if !(0.0..=1.0).contains(&share) {
                    return Err(bad("a share in 0..=1".into()));
                }
                self.drop_share = share;
            }
            "drop-run" => {
                let (at, n) = v.split_once(':').ok_or_else(|| bad("expected AT:COUNT".into()))?;
                self.drop_run = Some((num(at)?, num(n)?));
            }
            "delay-us" => {
                let us = num(v)?;
                if us >= 1000 {
                    return Err(bad("a delay under 1000 us (one cycle)".into()));
                }
                self.delay = Some(Duration::from_micros(us));
            }
            "close-tcp" => self.close_tcp_at = Some(num(v)?),
            "garbage" => self.garbage_every = Some(num(v)?.max(1)),
            "user-stop" => {
                let (at, n) = v.split_once(':').ok_or_else(|| bad("expected AT:CYCLES".into()))?;
                self.user_stop = Some((num(at)?, num(n)?));
            }
            _ => {
                return Err(bad(format!(
                    "unknown fault {k} (drop-share, drop-run, delay-us, close-tcp, garbage, user-stop)"
                )))
            }
        }
        Ok(())
    }

    /// Whether the command of motion cycle `tick` (over all motions) is lost.
    pub fn drops(&self, tick: u64) -> bool {
        if let Some((at, n)) = self.drop_run {
            if (at..at + n).contains(&tick) {
                return true;
            }
        }
        if self.drop_share > 0.0 {
            // splitmix64 of the cycle: the same cycles drop on every run.
            let mut z = tick.wrapping_add(0x9e37_79b9_7f4a_7c15);
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^= z >> 31;
            return (z as f64 / u64::MAX as f64) < self.drop_share;
        }
        false
    }
}
