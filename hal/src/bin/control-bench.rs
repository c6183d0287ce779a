//! The 1 kHz control callback against the mock arm: 60 s of robot time (60 000 ticks)
//! of real manipulation episodes (long-horizon door pull, drawer push and pull, a
//! miss), every callback timed and its allocations counted.
//!
//! `cargo run --release -p imagemanip-hal --bin control-bench -- --json [--check]`
//! `--check` exits 1 unless p99.9 <= 50 us and no callback allocated.

use clap::Parser;
use imagemanip_hal::executor::{ExecConfig, Executor};
use imagemanip_hal::instrument::Instrumented;
use imagemanip_hal::scenarios::Scenario;
use imagemanip_tests::alloc_count::{self, CountingAlloc};

#[global_allocator]
static A: CountingAlloc = CountingAlloc;

#[derive(Parser)]
#[command(about = "Time the 1 kHz control callback against the mock arm")]
struct Args {
    /// Robot time to run, in seconds (1000 ticks each).
    #[arg(long, default_value_t = 60.0, value_parser = seconds)]
    seconds: f64,
    #[arg(long)]
    json: bool,
    /// Exit 1 unless p99.9 <= 50 us and the callback never allocated.
    #[arg(long)]
    check: bool,
    /// Pace the mock to wall-clock 1 kHz (60 s take 60 s) instead of running flat out.
    #[arg(long)]
    realtime: bool,
}

/// A duration in seconds within (0, 3600]: clap refuses anything else (exit 2).
fn seconds(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("{e}"))?;
    if !(v > 0.0 && v <= 3600.0) {
        return Err(format!("{v} s: within (0, 3600]"));
    }
    Ok(v)
}

fn main() {
    let a = Args::parse();
    if a.seconds.is_nan() || a.seconds <= 0.0 {
        eprintln!("error: --seconds must be positive");
        std::process::exit(2);
    }
    let want = (a.seconds * 1000.0) as usize;
    let ex = Executor::new(ExecConfig::default());
    let mut all: Vec<u32> = Vec::with_capacity(want + 20_000);
    let mut episodes = 0;
    'outer: loop {
        for ep in Scenario::ALL {
            let (mut arm, action) = ep.setup();
            arm.set_realtime(a.realtime);
            let mut gripper = arm.gripper();
            let mut arm = Instrumented::new(arm, 30_000);
            arm.enter = alloc_count::start;
            arm.exit = alloc_count::stop;
            match ex.execute(&mut arm, &mut gripper, &action) {
                Ok(out) if !a.json => println!("{}: {out:?}", ep.name()),
                Ok(_) => {}
                Err(e) => {
                    eprintln!("error: episode {} failed: {e}", ep.name());
                    std::process::exit(1);
                }
            }
            episodes += 1;
            all.extend_from_slice(&arm.ticks_ns);
            if all.len() >= want {
                break 'outer;
            }
        }
    }
    all.truncate(want);
    all.sort_unstable();
    let q = |p: f64| all[((all.len() - 1) as f64 * p).round() as usize] as f64 / 1e3;
    let (p50, p99, p999, max) = (q(0.5), q(0.99), q(0.999), *all.last().unwrap() as f64 / 1e3);
    let allocs = alloc_count::count();
    let json = format!(
        "{{\"bench\":\"control_callback\",\"realtime\":{},\"ticks\":{},\"episodes\":{episodes},\"p50_us\":{p50:.2},\"p99_us\":{p99:.2},\"p999_us\":{p999:.2},\"max_us\":{max:.2},\"allocations_in_callback\":{allocs}}}",
        a.realtime,
        all.len()
    );
    println!("{json}");
    if a.check {
        let ok = p999 <= 50.0 && allocs == 0;
        println!("{} p99.9 {p999:.2} us (bar 50), {allocs} allocations (bar 0)", if ok { "PASS" } else { "FAIL" });
        if !ok {
            std::process::exit(1);
        }
    }
}
