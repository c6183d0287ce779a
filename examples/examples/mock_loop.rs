//! mock_loop: the deployed processes against the simulated robot, for N episodes.
//!
//! Starts `imagemanip-sim serve` (the hardware), `imagemanip-arm`, `imagemanip-camera`
//! and, per episode, `imagemanip run`, all on one service prefix; resets the simulator
//! to each episode's object; prints one JSON object per episode (success by the spec,
//! displacement, the runtime's report of the episode) and a summary. The in-process
//! variant, for debugging, is `imagemanip-sim episode --policy model`. Without `--json`
//! it ends with a table of the episodes.
//!
//!   cargo run --release -p imagemanip-examples --example mock_loop -- --episodes 5 --json

use clap::{Parser, ValueEnum};
use imagemanip_link::messages::SimReport;
use imagemanip_link::Links;
use imagemanip_runtime::report::{ArmOutcome, EpisodeReport};
use imagemanip_sim::{Category, Primitive, Split};
use imagemanip_sim_tools::processes::{binary, ensure_built, start, Proc, SimHandle};
use imagemanip_sim_tools::summary::{self, EpisodeLine};
use nalgebra::{Matrix4, Point3, Vector3};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::{Command, ExitCode};
use std::time::{Duration, Instant};

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ArmLink {
    /// The arm process on the simulator's links (iceoryx2).
    Sim,
    /// The arm process driving the simulated robot over FCI version 5.
    Fci,
}

#[derive(Parser)]
#[command(name = "mock_loop", about = "The deployed processes against the simulated robot")]
struct Args {
    #[arg(long, default_value_t = 5)]
    episodes: u64,
    /// One JSON object per episode and a summary object, instead of the table.
    #[arg(long)]
    json: bool,
    #[arg(long, default_value_t = 2_000_000)]
    seed_base: u64,
    /// The deployed processes' TOML file (default: the bundled one).
    #[arg(long)]
    config: Option<String>,
    #[arg(long, default_value = "runs/mock_loop")]
    logs: PathBuf,
    #[arg(long, value_enum, default_value = "sim")]
    arm: ArmLink,
    /// Run the binaries as they are (a test, after cargo has built them) instead of
    /// bringing them up to date first.
    #[arg(long)]
    no_build: bool,
    /// Record each episode for the Rerun viewer: DIR/episode-N.rrd (`imagemanip run --rerun`).
    #[arg(long, value_name = "DIR")]
    rerun: Option<PathBuf>,
}

/// The processes of the deployment, on one service prefix; they stop when dropped.
struct Deployment {
    /// `--prefix P [--config FILE]`: what every process of the run is given.
    common: Vec<String>,
    sim: SimHandle,
    /// The FCI robot's address, when the arm drives it over FCI.
    fci_host: Option<String>,
    _procs: [Proc; 3],
}

/// Any error: said on stderr, exit 2.
type BoxError = Box<dyn std::error::Error>;

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("mock_loop: error: {e}");
            ExitCode::from(2)
        }
    }
}

fn run(a: Args) -> Result<bool, BoxError> {
    if !a.no_build {
        ensure_built()?;
    }
    // What the runtime will load: the summary says whether it has learned anything.
    let config = imagemanip_link::config::DeployConfig::load(a.config.as_deref().map(std::path::Path::new))?;
    let paths: Vec<_> = config.runtime.weights.iter().map(|p| config.resolve(p)).collect();
    let files = imagemanip_weights::PrimitiveWeights::load(&paths)?;
    // The loop alternates pulls and pushes: refused now if a task has no file.
    files.check_tasks(&[Primitive::Pull, Primitive::Push])?;
    let (weights, trained) = (files.describe(), files.trained());
    drop(files);
    let mut d = deploy(&a, &config)?;
    let t0 = Instant::now();
    let mut lines = Vec::new();
    for ep in 0..a.episodes {
        let line = episode(&a, &mut d, ep)?;
        if a.json {
            println!("{}", serde_json::to_string(&line)?);
        } else {
            let result = if line.success { "success" } else { "failure" };
            eprintln!("episode {ep}: {} {} seed {}: {result}", line.category, line.task, line.seed);
        }
        lines.push(line);
    }
    let failed_to_run = lines.iter().filter(|l| l.run.is_none()).count();
    let arm_link = match &d.fci_host {
        Some(host) => format!("FCI v5 at {host}"),
        None => "iceoryx2".to_string(),
    };
    let summary = serde_json::json!({
        "summary": {"episodes": a.episodes, "successes": lines.iter().filter(|l| l.success).count(),
                    "success_rate": lines.iter().filter(|l| l.success).count() as f64 / a.episodes.max(1) as f64,
                    "episodes_that_failed_to_run": failed_to_run,
                    "seconds": t0.elapsed().as_secs_f64(),
                    "median_ms": stage_medians(&lines)?,
                    "arm_link": arm_link,
                    "weights": weights, "weights_trained": trained, "logs": a.logs.display().to_string()}
    });
    if a.json {
        println!("{summary}");
    } else {
        print!("{}", summary::episode_table(&lines));
        let untrained = if trained { "" } else { " (untrained)" };
        let seconds = t0.elapsed().as_secs_f64();
        println!("{seconds:.0} s; arm link {arm_link}; weights {weights}{untrained}; logs in {}", a.logs.display());
    }
    Ok(failed_to_run == 0)
}

/// Start the simulator (the hardware), the arm and the camera processes.
fn deploy(a: &Args, config: &imagemanip_link::config::DeployConfig) -> Result<Deployment, BoxError> {
    let prefix = format!("mockloop-{}", std::process::id());
    let mut common = vec!["--prefix".to_string(), prefix.clone()];
    if let Some(c) = &a.config {
        common.extend(["--config".to_string(), c.clone()]);
    }
    // Over FCI the robot listens on port 1337 of a loopback address of this run's own,
    // so that two runs (or tests) side by side do not meet.
    let pid = std::process::id();
    let fci_host = (a.arm == ArmLink::Fci).then(|| format!("127.0.{}.{}", 1 + (pid >> 8) % 250, 1 + pid % 250));
    let mut sim_args = vec!["serve".to_string(), "--prefix".into(), prefix.clone()];
    let mut arm_args = common.clone();
    if let Some(host) = &fci_host {
        // The robot's virtual walls: the configured workspace, as Desk would set them.
        let (lo, hi) = (config.arm.workspace_min, config.arm.workspace_max);
        let walls = format!("{},{},{},{},{},{}", lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]);
        sim_args.extend(["--fci".into(), host.clone(), format!("--walls={walls}")]);
        arm_args.extend(["--robot".into(), host.clone()]);
    }
    let sim_proc = start("sim", "imagemanip-sim", &refs(&sim_args), &a.logs)?;
    let links = Links::new(&prefix, "mock-loop")?;
    let mut sim = SimHandle::connect(&links)?;
    sim.wait_for(Duration::from_secs(20), |r| r.ready == 1)?;
    let arm = start("arm", "imagemanip-arm", &refs(&arm_args), &a.logs)?;
    let camera = start("camera", "imagemanip-camera", &refs(&common), &a.logs)?;
    Ok(Deployment { common, sim, fci_host, _procs: [sim_proc, arm, camera] })
}

fn refs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// Episode `ep`: the simulator reset to its object, `imagemanip run` for one episode,
/// and its report judged by the simulator's ground truth.
fn episode(a: &Args, d: &mut Deployment, ep: u64) -> Result<EpisodeLine, BoxError> {
    let seen: Vec<Category> = Category::ALL.into_iter().filter(|c| c.split() == Split::Seen).collect();
    let category = seen[(ep as usize / 2) % seen.len()];
    let task = if ep.is_multiple_of(2) { Primitive::Pull } else { Primitive::Push };
    let seed = a.seed_base + ep;
    let cat_index = Category::ALL.iter().position(|&c| c == category).expect("listed") as u32;
    let start_report = d.sim.reset(ep + 1, seed, cat_index, task as u32, false)?;
    // Each episode starts from a recovered arm: an earlier episode's reflex is cleared
    // here, explicitly (the arm itself never recovers on its own).
    let mut run_args: Vec<String> =
        ["run", "--episodes", "1", "--recover", "--task", task.name()].map(String::from).to_vec();
    run_args.extend(d.common.iter().cloned());
    if let Some(dir) = &a.rerun {
        std::fs::create_dir_all(dir).map_err(|e| format!("--rerun {}: {e}", dir.display()))?;
        run_args.extend(["--rerun".to_string(), dir.join(format!("episode-{ep}.rrd")).display().to_string()]);
    }
    let out =
        Command::new(binary("imagemanip")?).args(&run_args).output().map_err(|e| format!("imagemanip run: {e}"))?;
    let text = String::from_utf8_lossy(&out.stdout);
    let report: Option<EpisodeReport> = text.lines().last().and_then(|l| serde_json::from_str(l).ok());
    // Ground truth after the arm is done.
    std::thread::sleep(Duration::from_millis(250));
    let end = d.sim.wait_for(Duration::from_secs(5), |r| r.episode == ep + 1 && r.stamp_ns > start_report.stamp_ns)?;
    let error = report.is_none().then(|| String::from_utf8_lossy(&out.stderr).trim().to_string());
    Ok(EpisodeLine {
        episode: ep,
        category: category.name().into(),
        task: task.name().into(),
        seed,
        displacement: end.displacement,
        success: report.as_ref().is_some_and(|r| succeeded(r, &end, task)),
        run: report,
        error,
    })
}

/// The spec's success: an executed action (a camera move that bumps a part does not
/// count) that moved the part's joint, and for a pull moved the contact point along -up.
fn succeeded(r: &EpisodeReport, end: &SimReport, task: Primitive) -> bool {
    let Some(d) = r.decision.as_ref().filter(|_| r.arm == ArmOutcome::Done) else {
        return false;
    };
    let (point, up) = (Vector3::from(d.point), Vector3::from(d.up));
    let p0 = Matrix4::from_column_slice(&end.part_pose_start);
    let p1 = Matrix4::from_column_slice(&end.part_pose);
    let inv = p0.try_inverse().unwrap_or_else(Matrix4::identity);
    let local = inv.transform_point(&Point3::from(point));
    let moved = p1.transform_point(&local) - p0.transform_point(&local);
    end.displacement.abs() > 0.01 && (task == Primitive::Push || moved.dot(&-up) > 0.0)
}

/// Each stage's median over the episodes that reported it.
fn stage_medians(lines: &[EpisodeLine]) -> Result<serde_json::Map<String, serde_json::Value>, BoxError> {
    let mut stages: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for ms in lines.iter().filter_map(|l| l.run.as_ref()?.ms.as_ref()) {
        let v = serde_json::to_value(ms)?;
        for (k, v) in v.as_object().into_iter().flatten() {
            stages.entry(k.clone()).or_default().extend(v.as_f64());
        }
    }
    Ok(stages.into_iter().map(|(k, v)| (k, serde_json::json!(median(v)))).collect())
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}
