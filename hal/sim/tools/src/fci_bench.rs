//! `imagemanip-sim fci-bench`: our FCI client against the emulator, both processes on
//! this machine's cores, for N seconds of 1 kHz torque control (a joint hold): the
//! robot's own accounting of commands on time (`control_command_success_rate`, the
//! share of the last 100 cycles whose command arrived), states lost, and the client's
//! state-to-command turnaround. With `--vs-libfranka`, libfranka 0.9.2 (panda-python,
//! a Python callback) runs the same hold against the same emulator in the same run.
//! `--check` applies the bars: >= 99% on time, turnaround p99 <= 100 us.

use crate::error::ToolError;
use imagemanip_fci::FciArm;
use imagemanip_hal::arm::{Arm, Torques};
use std::net::IpAddr;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const K: [f64; 7] = [300.0, 300.0, 300.0, 300.0, 125.0, 75.0, 25.0];
const D: [f64; 7] = [25.0, 25.0, 25.0, 25.0, 15.0, 12.0, 7.0];

struct Emulator(Child);

impl Drop for Emulator {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `imagemanip-sim serve --fci HOST` (this binary), frames rendering at 30 Hz as in the
/// deployed stack, up once its ports take connections.
fn emulator(host: IpAddr) -> Result<Emulator, ToolError> {
    let exe = std::env::current_exe().map_err(ToolError::at(std::path::Path::new("/proc/self/exe")))?;
    let prefix = format!("fcibench-{}", std::process::id());
    let child = Command::new(exe)
        .args(["serve", "--prefix", &prefix, "--image", "128", "--fci", &host.to_string()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .map_err(|e| ToolError::Program { program: "imagemanip-sim serve".into(), why: e.to_string() })?;
    let e = Emulator(child);
    let t = Instant::now();
    while std::net::TcpStream::connect((host, 1338)).is_err() {
        if t.elapsed() > Duration::from_secs(30) {
            return Err(ToolError::Peer(format!("the emulator did not come up on {host}")));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(e)
}

fn ours(host: IpAddr, seconds: u64) -> Result<serde_json::Value, ToolError> {
    let mut arm = FciArm::connect(&host.to_string())?;
    let q0 = arm.read_once()?.q;
    let ticks_wanted = seconds * 1000;
    let (mut ticks, mut rate_sum, mut rate_n) = (0u64, 0.0, 0u64);
    let t = Instant::now();
    arm.control_torques(&mut |s, _| {
        ticks += 1;
        // The window's first 100 cycles include the start; count from a full window.
        if ticks > 100 {
            rate_sum += s.control_command_success_rate;
            rate_n += 1;
        }
        let tau: [f64; 7] = std::array::from_fn(|i| K[i] * (q0[i] - s.q[i]) - D[i] * s.dq[i]);
        if ticks >= ticks_wanted {
            Torques::finished(tau)
        } else {
            Torques::new(tau)
        }
    })?;
    let st = &arm.stats;
    Ok(serde_json::json!({
        "client": "imagemanip-fci FciArm",
        "ticks": ticks,
        "wall_s": t.elapsed().as_secs_f64(),
        "on_time_mean": rate_sum / rate_n.max(1) as f64,
        "on_time_min": st.min_success_rate,
        "lost_states": st.lost_states,
        "malformed": st.malformed,
        "turnaround_us": {"p50": st.turnaround_quantile_us(0.5), "p99": st.turnaround_quantile_us(0.99),
                          "p999": st.turnaround_quantile_us(0.999), "max": st.turnaround_quantile_us(1.0)},
    }))
}

fn libfranka(host: IpAddr, seconds: u64, python: &PathBuf) -> Result<serde_json::Value, ToolError> {
    let script = r#"
import json, sys, time
import numpy as np
import panda_py.libfranka as lf
host, seconds = sys.argv[1], int(sys.argv[2])
robot = lf.Robot(host)
q0 = np.array(robot.read_once().q)
k = np.array([300.0, 300.0, 300.0, 300.0, 125.0, 75.0, 25.0]); d = np.array([25.0, 25.0, 25.0, 25.0, 15.0, 12.0, 7.0])
n = [0]; rates = []; ids = []
def cb(s, dt):
    n[0] += 1
    ids.append(s.time.to_msec())
    if n[0] > 100: rates.append(s.control_command_success_rate)
    t = lf.Torques((k * (q0 - np.array(s.q)) - d * np.array(s.dq)).tolist())
    t.motion_finished = n[0] >= seconds * 1000
    return t
t0 = time.time(); robot.control(cb)
gaps = np.diff(np.array(ids))
print(json.dumps({"client": "libfranka 0.9.2 (panda-python, Python callback)", "ticks": n[0], "wall_s": time.time() - t0,
                  "on_time_mean": float(np.mean(rates)), "on_time_min": float(np.min(rates)),
                  "lost_states": int(np.sum(gaps - 1))}))
"#;
    let out = Command::new(python)
        .args(["-c", script, &host.to_string(), &seconds.to_string()])
        .output()
        .map_err(ToolError::at(python))?;
    if !out.status.success() {
        return Err(ToolError::Program {
            program: "libfranka".into(),
            why: String::from_utf8_lossy(&out.stderr).into(),
        });
    }
    serde_json::from_slice(&out.stdout)
        .map_err(|e| ToolError::Program { program: "libfranka".into(), why: format!("printed no JSON: {e}") })
}

/// Alternating runs (ours, libfranka, ours, ...), each against a fresh emulator.
pub fn run(
    seconds: u64,
    runs: usize,
    host: IpAddr,
    vs_libfranka: Option<PathBuf>,
    check: bool,
) -> Result<bool, ToolError> {
    if !(1..=600).contains(&seconds) || !(1..=20).contains(&runs) {
        return Err(ToolError::Input("--seconds 1..=600, --runs 1..=20".into()));
    }
    let mut results = Vec::new();
    for _ in 0..runs {
        let _e = emulator(host)?;
        results.push(ours(host, seconds)?);
        drop(_e);
        if let Some(py) = &vs_libfranka {
            let _e = emulator(host)?;
            results.push(libfranka(host, seconds, py)?);
        }
    }
    let ok = results.iter().filter(|r| r["client"].as_str().unwrap_or("").starts_with("imagemanip")).all(|r| {
        r["on_time_mean"].as_f64().unwrap_or(0.0) >= 0.99
            && r["turnaround_us"]["p99"].as_u64().unwrap_or(u64::MAX) <= 100
    });
    println!(
        "{}",
        serde_json::json!({"bench": "fci", "seconds": seconds, "host": host.to_string(), "cpus": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0),
                           "runs": results, "bars": {"on_time_mean_min": 0.99, "turnaround_p99_us_max": 100}, "within_bars": ok})
    );
    Ok(!check || ok)
}
