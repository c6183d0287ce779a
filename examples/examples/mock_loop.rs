//! mock_loop: the deployed processes against the simulated robot, for N episodes.
//!
//! Starts `imagemanip-sim serve` (the hardware), `imagemanip-arm`, `imagemanip-camera`
//! and, per episode, `imagemanip run`, all on one service prefix; resets the simulator
//! to each episode's object; prints one JSON object per episode (success by the spec,
//! displacement, the arm's outcome, per-stage milliseconds) and a summary. The
//! in-process variant, for debugging, is `imagemanip-sim episode --policy model`.
//! Without `--json` it ends with a table of the episodes.
//!
//!   cargo run --release -p imagemanip-examples --example mock_loop -- --episodes 5 --json

use imagemanip_examples::processes::{binary, ensure_built, start, SimHandle};
use imagemanip_examples::summary::{self, EpisodeLine};
use imagemanip_link::Links;
use imagemanip_runtime::report::{ArmOutcome, EpisodeReport};
use imagemanip_sim::{Category, Split, Task};
use nalgebra::{Matrix4, Point3, Vector3};
use std::path::PathBuf;
use std::process::{Command, ExitCode};
use std::time::{Duration, Instant};

struct Args {
    episodes: u64,
    json: bool,
    seed_base: u64,
    config: Option<String>,
    logs: PathBuf,
    /// The arm's link to the simulated robot: iceoryx2 (`sim`) or FCI version 5 (`fci`).
    arm: String,
    /// Run the binaries as they are (a test, after cargo has built them) instead of
    /// bringing them up to date first.
    no_build: bool,
    /// Record each episode for the Rerun viewer: DIR/episode-N.rrd (`imagemanip run --rerun`).
    rerun: Option<PathBuf>,
}

fn args() -> Result<Args, String> {
    let mut a = Args {
        episodes: 5,
        json: false,
        seed_base: 2_000_000,
        config: None,
        logs: PathBuf::from("runs/mock_loop"),
        arm: "sim".into(),
        no_build: false,
        rerun: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut val = || it.next().ok_or_else(|| format!("{k} needs a value"));
        match k.as_str() {
            "--episodes" => a.episodes = val()?.parse().map_err(|e| format!("--episodes: {e}"))?,
            "--seed-base" => a.seed_base = val()?.parse().map_err(|e| format!("--seed-base: {e}"))?,
            "--config" => a.config = Some(val()?),
            "--logs" => a.logs = PathBuf::from(val()?),
            "--rerun" => a.rerun = Some(PathBuf::from(val()?)),
            "--arm" => {
                a.arm = val()?;
                if a.arm != "sim" && a.arm != "fci" {
                    return Err(format!("--arm {}: sim or fci", a.arm));
                }
            }
            "--json" => a.json = true,
            "--no-build" => a.no_build = true,
            "-h" | "--help" => {
                println!(
                    "mock_loop [--episodes N] [--json] [--seed-base S] [--config FILE] [--logs DIR] [--arm sim|fci] [--no-build] [--rerun DIR]"
                );
                std::process::exit(0);
            }
            other => return Err(format!("unknown argument {other}")),
        }
    }
    Ok(a)
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> ExitCode {
    match run() {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("mock_loop: error: {e}");
            ExitCode::from(2)
        }
    }
}

fn run() -> Result<bool, String> {
    let a = args()?;
    if !a.no_build {
        ensure_built()?;
    }
    // What the runtime will load: the summary says whether it has learned anything.
    let config = imagemanip_link::config::Config::load(a.config.as_deref().map(std::path::Path::new))
        .map_err(|e| e.to_string())?;
    let weights = config.resolve(&config.runtime.weights);
    let trained = imagemanip_weights::load(&weights, false).map_err(|e| format!("{}: {e}", weights.display()))?.trained;
    let prefix = format!("mockloop-{}", std::process::id());
    let mut common = vec!["--prefix".to_string(), prefix.clone()];
    if let Some(c) = &a.config {
        common.extend(["--config".to_string(), c.clone()]);
    }
    // Over FCI the robot listens on port 1337 of a loopback address of this run's own,
    // so that two runs (or tests) side by side do not meet.
    let pid = std::process::id();
    let host = format!("127.0.{}.{}", 1 + (pid >> 8) % 250, 1 + pid % 250);
    let mut sim_args = vec!["serve".to_string(), "--prefix".into(), prefix.clone()];
    let mut arm_args = common.clone();
    if a.arm == "fci" {
        // The robot's virtual walls: the configured workspace, as Desk would set them.
        let (lo, hi) = (config.arm.workspace_min, config.arm.workspace_max);
        let walls = format!("{},{},{},{},{},{}", lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]);
        sim_args.extend(["--fci".into(), host.clone(), format!("--walls={walls}")]);
        arm_args.extend(["--robot".into(), host.clone()]);
    }
    let common: Vec<&str> = common.iter().map(String::as_str).collect();
    let sim_args: Vec<&str> = sim_args.iter().map(String::as_str).collect();
    let arm_args: Vec<&str> = arm_args.iter().map(String::as_str).collect();
    let _sim = start("sim", "imagemanip-sim", &sim_args, &a.logs)?;
    let links = Links::new(&prefix, "mock-loop").map_err(|e| e.to_string())?;
    let mut sim = SimHandle::connect(&links)?;
    sim.wait_for(Duration::from_secs(20), |r| r.ready == 1)?;
    let _arm = start("arm", "imagemanip-arm", &arm_args, &a.logs)?;
    let _camera = start("camera", "imagemanip-camera", &common, &a.logs)?;
    let seen: Vec<Category> = Category::ALL.into_iter().filter(|c| c.split() == Split::Seen).collect();
    let mut successes = 0;
    let mut stages: std::collections::BTreeMap<String, Vec<f64>> = Default::default();
    let t0 = Instant::now();
    let mut failures_to_run = 0;
    let mut lines = Vec::new();
    for ep in 0..a.episodes {
        let category = seen[(ep as usize / 2) % seen.len()];
        let task = if ep % 2 == 0 { Task::Pull } else { Task::Push };
        let seed = a.seed_base + ep;
        let cat_index = Category::ALL.iter().position(|&c| c == category).expect("listed") as u32;
        let start_report = sim.reset(ep + 1, seed, cat_index, if task == Task::Push { 1 } else { 2 }, false)?;
        // Each episode starts from a recovered arm: an earlier episode's reflex is cleared
        // here, explicitly (the arm itself never recovers on its own).
        let mut run_args: Vec<String> =
            ["run", "--episodes", "1", "--recover", "--task", task.name()].map(String::from).to_vec();
        run_args.extend(common.iter().map(|s| s.to_string()));
        if let Some(dir) = &a.rerun {
            std::fs::create_dir_all(dir).map_err(|e| format!("--rerun {}: {e}", dir.display()))?;
            run_args.extend(["--rerun".to_string(), dir.join(format!("episode-{ep}.rrd")).display().to_string()]);
        }
        let out =
            Command::new(binary("imagemanip")?).args(&run_args).output().map_err(|e| format!("imagemanip run: {e}"))?;
        let text = String::from_utf8_lossy(&out.stdout);
        let report: Option<EpisodeReport> = text.lines().last().and_then(|l| serde_json::from_str(l).ok());
        // Ground truth after the arm is done: the part's joint, and for a pull the
        // contact point's motion along -up (the spec's success).
        std::thread::sleep(Duration::from_millis(250));
        let end =
            sim.wait_for(Duration::from_secs(5), |r| r.episode == ep + 1 && r.stamp_ns > start_report.stamp_ns)?;
        let mut line = EpisodeLine {
            episode: ep,
            category: category.name().into(),
            task: task.name().into(),
            seed,
            displacement: end.displacement,
            ..Default::default()
        };
        line.success = match &report {
            Some(r) => {
                // Only an executed action can succeed (a camera move that bumps a part does not count).
                let ok = r.arm == ArmOutcome::Done && {
                    match (r.point.map(Vector3::from), r.up.map(Vector3::from)) {
                        (Some(point), Some(up)) => {
                            let p0 = Matrix4::from_column_slice(&end.part_pose_start);
                            let p1 = Matrix4::from_column_slice(&end.part_pose);
                            let inv = p0.try_inverse().unwrap_or_else(Matrix4::identity);
                            let local = inv.transform_point(&Point3::from(point));
                            let moved = p1.transform_point(&local) - p0.transform_point(&local);
                            end.displacement.abs() > 0.01 && (task == Task::Push || moved.dot(&-up) > 0.0)
                        }
                        _ => false,
                    }
                };
                line.arm = Some(r.arm);
                line.reason = Some(r.reason.clone());
                line.contact = Some(r.contact);
                line.view = r.view;
                line.retreat_error = r.retreat_error.clone();
                line.ms = r.ms.clone();
                // Each stage's times, for the medians of the closing line.
                let stage_ms = serde_json::to_value(&r.ms).map_err(|e| e.to_string())?;
                for (k, v) in stage_ms.as_object().into_iter().flatten() {
                    stages.entry(k.clone()).or_default().extend(v.as_f64());
                }
                ok
            }
            None => {
                failures_to_run += 1;
                line.error = Some(String::from_utf8_lossy(&out.stderr).trim().to_string());
                false
            }
        };
        successes += line.success as u64;
        if a.json {
            println!("{}", serde_json::to_string(&line).map_err(|e| e.to_string())?);
        } else {
            eprintln!(
                "episode {ep}: {} {} seed {seed}: {}",
                category.name(),
                task.name(),
                if line.success { "success" } else { "failure" }
            );
        }
        lines.push(line);
    }
    let summary = serde_json::json!({
        "summary": {"episodes": a.episodes, "successes": successes,
                    "success_rate": successes as f64 / a.episodes.max(1) as f64,
                    "episodes_that_failed_to_run": failures_to_run,
                    "seconds": t0.elapsed().as_secs_f64(),
                    "median_ms": stages.into_iter().map(|(k, v)| (k, serde_json::json!(median(v)))).collect::<serde_json::Map<_, _>>(),
                    "arm_link": if a.arm == "fci" { format!("FCI v5 at {host}") } else { "iceoryx2".to_string() },
                    "weights": weights.display().to_string(), "weights_trained": trained, "logs": a.logs.display().to_string()}
    });
    if a.json {
        println!("{summary}");
    } else {
        print!("{}", summary::episode_table(&lines));
        let s = &summary["summary"];
        println!(
            "{:.0} s; arm link {}; weights {}{}; logs in {}",
            s["seconds"].as_f64().unwrap_or(0.0),
            s["arm_link"].as_str().unwrap_or(""),
            s["weights"].as_str().unwrap_or(""),
            if trained { "" } else { " (untrained)" },
            a.logs.display()
        );
    }
    Ok(failures_to_run == 0)
}
