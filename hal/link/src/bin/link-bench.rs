//! link-bench: one-way latency of the links between two real processes, from a
//! CLOCK_MONOTONIC stamp written by the sender to the receiver's clock on receipt.
//!
//!   robot state, 1 KiB-class message at 1 kHz, event mode (listener wake-up)
//!   robot state at 1 kHz, receiver busy-spinning
//!   camera frames, 640x480 RGB written in place, 30 Hz, event mode
//!
//! The receiver is this binary started again as a child (`--role receiver`). JSON on
//! stdout; `--check` applies the bars (event mode p99: frames <= 0.5 ms,
//! state <= 0.2 ms) and exits 1 when one fails.

use clap::Parser;
use imagemanip_link::messages::{now_ns, PixelFormat, RobotStateMsg};
use imagemanip_link::services::{FRAMES, STATE};
use imagemanip_link::{Links, Wait};
use std::io::{BufRead, BufReader};
use std::process::{Command, ExitCode, Stdio};

/// What ends the benchmark: any error, said on stderr with exit 2.
type BoxError = Box<dyn std::error::Error>;
use std::time::{Duration, Instant};

#[derive(Parser)]
struct Args {
    /// Seconds per stream.
    #[arg(long, default_value_t = 10.0, value_parser = seconds)]
    seconds: f64,
    #[arg(long)]
    check: bool,
    #[arg(long, hide = true)]
    role: Option<String>,
    #[arg(long, hide = true)]
    stream: Option<String>,
    #[arg(long, hide = true)]
    prefix: Option<String>,
}

const STOP: u64 = u64::MAX;

/// A duration in seconds within (0, 3600]: clap refuses anything else (exit 2).
fn seconds(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("{e}"))?;
    if !(v > 0.0 && v <= 3600.0) {
        return Err(format!("{v} s: within (0, 3600]"));
    }
    Ok(v)
}

fn main() -> ExitCode {
    imagemanip_link::config::end_quietly_on_closed_stdout();
    let a = Args::parse();
    let r = match a.role.as_deref() {
        Some("receiver") => receiver(a.stream.as_deref().unwrap_or(""), a.prefix.as_deref().unwrap_or("")),
        Some("state-publisher") => state_publisher(a.prefix.as_deref().unwrap_or("")),
        _ => parent(&a),
    };
    match r {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

fn stats(mut v: Vec<f64>) -> serde_json::Value {
    if v.is_empty() {
        return serde_json::json!({"n": 0});
    }
    v.sort_by(f64::total_cmp);
    let p = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    serde_json::json!({"n": v.len(), "p50_us": p(0.5), "p99_us": p(0.99), "max_us": v[v.len() - 1]})
}

/// Receive until the stop message; print the latencies' statistics as one JSON line.
fn receiver(stream: &str, prefix: &str) -> Result<ExitCode, BoxError> {
    let links = Links::new(prefix, "bench-receiver")?;
    let mut lat = Vec::with_capacity(1 << 16);
    match stream {
        "state-event" | "state-spin" => {
            let mut rx = links.receiver::<RobotStateMsg>(&STATE)?;
            println!("ready");
            let spin = stream == "state-spin";
            loop {
                let m = if spin {
                    rx.next()?
                } else {
                    match rx.wait(Duration::from_millis(100), Duration::from_secs(5))? {
                        Wait::Message(m) => Some(m),
                        Wait::Nothing => None,
                        Wait::Silent(d) => return Err(format!("sender silent for {d:?}").into()),
                    }
                };
                if let Some(m) = m {
                    if m.sequence == STOP {
                        break;
                    }
                    lat.push((now_ns() - m.stamp_ns) as f64 / 1e3);
                } else if spin {
                    std::hint::spin_loop();
                }
            }
        }
        "frames" => {
            let mut rx = links.frame_receiver()?;
            println!("ready");
            let mut bad = 0u64;
            loop {
                let got = rx.wait_with(Duration::from_millis(200), Duration::from_secs(5), |h, px| {
                    let t = now_ns();
                    // Touch the pixels as a consumer would (a checksum of a row).
                    let row: u64 = px[..h.stride as usize].iter().map(|&b| b as u64).sum();
                    (h.sequence, t - h.capture_ns, row)
                })?;
                match got {
                    Wait::Message((seq, dt, row)) => {
                        if seq == STOP {
                            break;
                        }
                        if row != (seq % 251) * 640 * 3 {
                            bad += 1;
                        }
                        lat.push(dt as f64 / 1e3);
                    }
                    Wait::Nothing => {}
                    Wait::Silent(d) => return Err(format!("camera silent for {d:?}").into()),
                }
            }
            if bad > 0 {
                return Err(format!("{bad} frames arrived with pixels other than were written").into());
            }
        }
        s => return Err(format!("unknown stream {s}").into()),
    }
    println!("{}", stats(lat));
    Ok(ExitCode::SUCCESS)
}

/// Publish robot state at 1 kHz until killed (the peer of the fault tests).
fn state_publisher(prefix: &str) -> Result<ExitCode, BoxError> {
    let links = Links::new(prefix, "state-publisher")?;
    let tx = links.sender::<RobotStateMsg>(&STATE)?;
    println!("ready");
    let mut deadline = Instant::now();
    for seq in 1.. {
        deadline += Duration::from_millis(1);
        pace(deadline);
        tx.send(RobotStateMsg { sequence: seq, stamp_ns: now_ns(), ..RobotStateMsg::default() })?;
    }
    Ok(ExitCode::SUCCESS)
}

/// Sleep to just before `deadline`, then spin (sleep alone overshoots by ~60 us).
fn pace(deadline: Instant) {
    let now = Instant::now();
    if deadline > now + Duration::from_micros(200) {
        std::thread::sleep(deadline - now - Duration::from_micros(150));
    }
    while Instant::now() < deadline {
        std::hint::spin_loop();
    }
}

fn run_stream(stream: &str, seconds: f64) -> Result<serde_json::Value, BoxError> {
    let prefix = format!("imagemanip-bench-{}-{stream}", std::process::id());
    let links = Links::new(&prefix, "bench-sender")?;
    let mut child = Command::new(std::env::current_exe()?)
        .args(["--role", "receiver", "--stream", stream, "--prefix", &prefix])
        .stdout(Stdio::piped())
        .spawn()?;
    let mut out = BufReader::new(child.stdout.take().expect("piped"));
    let mut line = String::new();
    out.read_line(&mut line)?;
    if line.trim() != "ready" {
        return Err(format!("receiver said {line:?}").into());
    }
    let t0 = Instant::now();
    let mut deadline = t0;
    match stream {
        "frames" => {
            let (w, h) = (640u32, 480u32);
            let mut tx = links.frame_sender((w * h * 3) as usize)?;
            let mut n = 0u64;
            while t0.elapsed().as_secs_f64() < seconds {
                deadline += Duration::from_micros(33_333);
                pace(deadline);
                n += 1;
                let seq = n;
                tx.send_with((w * h * 3) as usize, |hd, px| {
                    // The driver writes the frame in place: a pattern the receiver checks.
                    px.fill((seq % 251) as u8);
                    *hd = imagemanip_link::messages::FrameHeader {
                        pixel_format: PixelFormat::Rgb8 as u32,
                        width: w,
                        height: h,
                        stride: w * 3,
                        capture_ns: now_ns(),
                        intrinsics: [500.0, 500.0, 320.0, 240.0],
                        ..*hd
                    };
                })?;
            }
            std::thread::sleep(Duration::from_millis(50));
            // The stop frame: its sequence is set by the sender; mark it by size instead.
            stop_frames(&mut tx)?;
        }
        _ => {
            let tx = links.sender::<RobotStateMsg>(&STATE)?;
            let quiet = stream == "state-spin";
            let mut seq = 0u64;
            while t0.elapsed().as_secs_f64() < seconds {
                deadline += Duration::from_millis(1);
                pace(deadline);
                seq += 1;
                let m = RobotStateMsg { sequence: seq, stamp_ns: now_ns(), ..RobotStateMsg::default() };
                if quiet { tx.send_quiet(m) } else { tx.send(m) }?;
            }
            std::thread::sleep(Duration::from_millis(20));
            tx.send(RobotStateMsg { sequence: STOP, ..RobotStateMsg::default() })?;
        }
    }
    line.clear();
    out.read_line(&mut line)?;
    let status = child.wait()?;
    if !status.success() {
        return Err(format!("receiver for {stream} exited with {status}").into());
    }
    Ok(serde_json::from_str(line.trim()).map_err(|e| format!("receiver output {line:?}: {e}"))?)
}

fn stop_frames(tx: &mut imagemanip_link::services::FrameSender) -> Result<(), BoxError> {
    // The receiver stops at sequence STOP: send frames until the counter is there is
    // not an option, so the last frame carries STOP in its header explicitly.
    tx.send_with(640 * 3, |hd, px| {
        px.fill(0);
        *hd = imagemanip_link::messages::FrameHeader {
            sequence: STOP,
            width: 640,
            height: 1,
            stride: 640 * 3,
            capture_ns: now_ns(),
            intrinsics: [500.0, 500.0, 320.0, 0.5],
            ..*hd
        };
    })?;
    Ok(())
}

fn parent(a: &Args) -> Result<ExitCode, BoxError> {
    let state_event = run_stream("state-event", a.seconds)?;
    let state_spin = run_stream("state-spin", a.seconds)?;
    let frames = run_stream("frames", a.seconds)?;
    let p99 = |v: &serde_json::Value| v["p99_us"].as_f64().unwrap_or(f64::INFINITY);
    let pass_state = p99(&state_event) <= 200.0;
    let pass_frames = p99(&frames) <= 500.0;
    let out = serde_json::json!({
        "bench": "links", "seconds_per_stream": a.seconds,
        "state_event": state_event, "state_spin": state_spin, "frames_640x480_event": frames,
        "bars": {"state_event_p99_us_max": 200.0, "frames_event_p99_us_max": 500.0,
                 "state_pass": pass_state, "frames_pass": pass_frames},
        "streams": [STATE.name, FRAMES.name],
    });
    println!("{out}");
    Ok(if a.check && !(pass_state && pass_frames) { ExitCode::from(1) } else { ExitCode::SUCCESS })
}
