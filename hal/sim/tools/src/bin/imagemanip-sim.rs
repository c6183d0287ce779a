//! imagemanip-sim: the simulated robot's command line.
//!   episode  one episode with a policy; one JSON object; views and maps as PNG
//!   eval     many seeds: success per category and split (the paper's Tables I, II)
//!   collect  training data (docs/DATA.md)
//!   view-outcomes  the view scorer's data: every next view's episode per scene
//!   bench    render time and physics speed against its bars
//!   summary  the main job's table and headline figures, from its report folder

use clap::{Args, Parser, Subcommand};
use imagemanip_runtime::recording::Recording;
use imagemanip_sim::episode::{EpisodeSpec, SimEpisode};
use imagemanip_sim::{policy, Category, Primitive};
use imagemanip_sim_tools::collect::{self, CollectConfig};
use imagemanip_sim_tools::eval::{self, EvalConfig};
use imagemanip_sim_tools::model_policy::ModelPolicy;
use imagemanip_sim_tools::run::{self, DepthSource, ModelOptions, NextView, PolicyKind};
use imagemanip_sim_tools::view_outcomes::{self, ViewOutcomesConfig};
use imagemanip_weights::PrimitiveWeights;
use std::path::PathBuf;
use std::process::ExitCode;

/// What ends a subcommand: any error, said on stderr with exit 2.
type BoxError = Box<dyn std::error::Error>;
use std::time::Instant;

#[derive(Parser)]
#[command(name = "imagemanip-sim", about = "The simulated Panda with generated articulated objects")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

fn parse_category(s: &str) -> Result<Category, String> {
    Category::parse(s)
        .ok_or_else(|| format!("unknown category '{s}' (one of: {})", Category::ALL.map(|c| c.name()).join(", ")))
}

#[derive(Subcommand)]
enum Cmd {
    /// One episode; prints one JSON object (success, displacement, contact, steps, ...).
    Episode(EpisodeArgs),
    /// Many seeds per category and task; a success table per category and split.
    Eval(EvalArgs),
    /// Training data: views, ground-truth depth, poses, actions, outcomes.
    Collect(CollectArgs),
    /// The view scorer's data: per scene, the model's view 1 and prior, then the episode
    /// once per next view (9 candidates and none) from the same state.
    ViewOutcomes(ViewOutcomesArgs),
    /// Serve the world as hardware (arm state and commands, hand, camera) on the links.
    Serve(ServeArgs),
    /// Our FCI client against the emulator for N s of 1 kHz torque control: commands on
    /// time, lost states, turnaround; JSON; --check applies the bars.
    FciBench(FciBenchArgs),
    /// The main job's summary for a person: one row per episode of `DIR/episodes.jsonl`
    /// (`mock_loop --json`) and the headline figures of the reports beside it.
    Summary(SummaryArgs),
    /// Render time of a frame and physics speed in contact; JSON; --check applies the bars.
    Bench(BenchArgs),
}

/// Which policy acts, and for the model its weights and ablations.
#[derive(Args)]
struct PolicyArgs {
    #[arg(long, value_enum, default_value = "oracle")]
    policy: PolicyKind,
    /// The model's weights, one file per primitive (repeat the option); a file without
    /// `primitive` in its config serves both tasks.
    #[arg(long, value_name = "FILE")]
    weights: Vec<PathBuf>,
    #[arg(long, value_enum, default_value = "selected")]
    next_view: NextView,
    /// The model's depth: the network's, or the simulator's ground truth.
    #[arg(long, value_enum, default_value = "network")]
    depth: DepthSource,
}

impl PolicyArgs {
    fn model(&self) -> ModelOptions {
        ModelOptions { next_view: self.next_view, depth: self.depth }
    }
}

#[derive(Args)]
struct EpisodeArgs {
    #[arg(long, value_parser = parse_task)]
    task: Primitive,
    /// Long-horizon mode (force-feedback loop; success needs 0.1 of motion).
    #[arg(long)]
    long: bool,
    #[arg(long, value_parser = parse_category)]
    category: Category,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    policy: PolicyArgs,
    #[arg(long, default_value_t = 2, value_parser = imagemanip_runtime::cli::between::<usize>(1, 64))]
    threads: usize,
    /// Folder for the views and maps (PNG); default runs/<category>-<task>-<seed>.
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long, default_value_t = 256)]
    image: u32,
    /// Print the JSON object only (this is the default output; kept for scripts).
    #[arg(long)]
    json: bool,
    /// Record the episode for the Rerun viewer (views, maps, candidates, action,
    /// trajectory); needs a build with `--features rerun`.
    #[arg(long, value_name = "FILE.rrd")]
    rerun: Option<PathBuf>,
}

#[derive(Args)]
struct EvalArgs {
    #[command(flatten)]
    policy: PolicyArgs,
    /// Episodes per category and task.
    #[arg(long, default_value_t = 20, value_parser = imagemanip_runtime::cli::between::<u64>(1, 1_000_000))]
    episodes: u64,
    /// First seed (collection uses 0.. by default; evaluation is held out above).
    #[arg(long, default_value_t = 1_000_000)]
    seed_base: u64,
    #[arg(long, default_value_t = 2, value_parser = imagemanip_runtime::cli::between::<usize>(1, 64))]
    jobs: usize,
    #[arg(long, value_parser = parse_category, value_delimiter = ',')]
    categories: Vec<Category>,
    #[arg(long, value_parser = parse_task, value_delimiter = ',')]
    tasks: Vec<Primitive>,
    #[arg(long)]
    long: bool,
    #[arg(long, default_value_t = 256)]
    image: u32,
    #[arg(long)]
    json: bool,
    /// Print each failed episode's report on stderr.
    #[arg(long)]
    failures: bool,
    /// Record the failed episodes for the Rerun viewer, one DIR/CATEGORY-TASK-SEED.rrd
    /// each; needs a build with `--features rerun`.
    #[arg(long, value_name = "DIR")]
    rerun: Option<PathBuf>,
    /// With --rerun: record every episode, not only the failed ones.
    #[arg(long, requires = "rerun")]
    rerun_all: bool,
}

#[derive(Args)]
struct ViewOutcomesArgs {
    /// The folder (resumed when it holds this run).
    #[arg(long)]
    out: PathBuf,
    /// The weights file of the task: the records hold its features.
    #[arg(long)]
    weights: PathBuf,
    #[arg(long, value_parser = parse_task)]
    task: Primitive,
    #[arg(long)]
    long: bool,
    #[arg(long, value_parser = imagemanip_runtime::cli::between::<u64>(1, 10_000_000))]
    scenes: u64,
    /// First seed: apart from collection's (0..) and evaluation's (1 000 000..), since
    /// the networks know their training scenes better than new ones.
    #[arg(long, default_value_t = 500_000)]
    seed_base: u64,
    /// Categories (default: the seen ones).
    #[arg(long, value_parser = parse_category, value_delimiter = ',')]
    categories: Vec<Category>,
    #[arg(long, default_value_t = 2, value_parser = imagemanip_runtime::cli::between::<usize>(1, 64))]
    jobs: usize,
}

#[derive(Args)]
struct CollectArgs {
    #[arg(long)]
    out: PathBuf,
    #[arg(long, value_parser = imagemanip_runtime::cli::between::<u64>(1, 10_000_000))]
    episodes: u64,
    #[arg(long, default_value_t = 0)]
    seed_base: u64,
    /// Categories to collect on (default: the seen ones).
    #[arg(long, value_parser = parse_category, value_delimiter = ',')]
    categories: Vec<Category>,
    #[arg(long, default_value_t = 0.3)]
    oracle_mix: f64,
    #[arg(long, default_value_t = 2, value_parser = imagemanip_runtime::cli::between::<usize>(1, 64))]
    jobs: usize,
    #[arg(long, default_value_t = 256)]
    image: u32,
    /// Actions tried per scene from the same views (the physics state restored before
    /// each): K labels per image at the cost of physics steps, not renders.
    #[arg(long, default_value_t = 1, value_parser = imagemanip_runtime::cli::between::<usize>(1, 64))]
    interactions_per_scene: usize,
    /// The tasks scenes are set up for (default both, push or pull at random).
    #[arg(long, value_parser = parse_task, value_delimiter = ',')]
    tasks: Vec<Primitive>,
    /// Place the next view as the runtime would: around view 1's best A1 pixel lifted
    /// with D1 by this weights file, repeated one per primitive as --weights (default:
    /// around the first action's true contact).
    #[arg(long)]
    next_view_from: Vec<PathBuf>,
}

#[derive(Args)]
struct ServeArgs {
    /// Service-name prefix of this instance (the deployed processes use the same).
    #[arg(long, default_value = "imagemanip")]
    prefix: String,
    #[arg(long, default_value_t = 256)]
    image: u32,
    #[arg(long, default_value_t = 30.0, value_parser = imagemanip_runtime::cli::positive_up_to(240.0, "Hz"))]
    frame_hz: f64,
    /// Serve the arm and the hand over FCI version 5 on HOST:1337 and HOST:1338 (any
    /// loopback address, so that instances run side by side) instead of the links.
    #[arg(long, value_name = "HOST")]
    fci: Option<std::net::IpAddr>,
    /// The FCI protocol version the emulated robot claims (a test of refusal).
    #[arg(long, default_value_t = 5, requires = "fci")]
    fci_version: u16,
    /// Inject a fault: drop-share=S, drop-run=AT:COUNT, delay-us=US, close-tcp=CYCLE,
    /// garbage=EVERY (repeatable).
    #[arg(long, requires = "fci")]
    fault: Vec<String>,
    /// Log what the robot and hand servers receive (FILE.robot.log, FILE.gripper.log).
    #[arg(long, value_name = "FILE", requires = "fci")]
    fci_capture: Option<PathBuf>,
    /// Virtual walls the robot enforces every tick: the box's min and max corners (m).
    #[arg(long, value_name = "X0,Y0,Z0,X1,Y1,Z1", value_parser = walls, allow_hyphen_values = true, requires = "fci")]
    walls: Option<([f64; 3], [f64; 3])>,
}

#[derive(Args)]
struct FciBenchArgs {
    #[arg(long, default_value_t = 10, value_parser = imagemanip_runtime::cli::between::<u64>(1, 3600))]
    seconds: u64,
    #[arg(long, default_value_t = 1, value_parser = imagemanip_runtime::cli::between::<usize>(1, 100))]
    runs: usize,
    #[arg(long, default_value = "127.0.6.1")]
    host: std::net::IpAddr,
    /// Alternate with libfranka 0.9.2 through this Python (with panda-python).
    #[arg(long, value_name = "PYTHON")]
    vs_libfranka: Option<PathBuf>,
    #[arg(long)]
    check: bool,
}

#[derive(Args)]
struct SummaryArgs {
    #[arg(value_name = "DIR")]
    dir: PathBuf,
}

#[derive(Args)]
struct BenchArgs {
    #[arg(long, default_value_t = 200, value_parser = imagemanip_runtime::cli::between::<usize>(1, 1_000_000))]
    frames: usize,
    #[arg(long, default_value_t = 5, value_parser = imagemanip_runtime::cli::between::<u64>(1, 100_000))]
    episodes: u64,
    #[arg(long, default_value_t = 256)]
    image: u32,
    #[arg(long)]
    check: bool,
}

/// `--task`: the primitive's own clap names, refused in the episode's words.
fn parse_task(s: &str) -> Result<Primitive, String> {
    clap::ValueEnum::from_str(s, false).map_err(|_| format!("unknown task '{s}' (push or pull)"))
}

/// The box of `--walls`: six finite numbers, each min below its max.
fn walls(s: &str) -> Result<([f64; 3], [f64; 3]), String> {
    let v: Vec<f64> =
        s.split(',').map(|x| x.trim().parse::<f64>().map_err(|e| format!("'{x}': {e}"))).collect::<Result<_, _>>()?;
    match v[..] {
        [x0, y0, z0, x1, y1, z1] if v.iter().all(|x| x.is_finite()) && x0 < x1 && y0 < y1 && z0 < z1 => {
            Ok(([x0, y0, z0], [x1, y1, z1]))
        }
        _ => Err(format!("{s}: six finite numbers X0,Y0,Z0,X1,Y1,Z1, each min below its max")),
    }
}

fn main() -> ExitCode {
    imagemanip_link::config::end_quietly_on_closed_stdout();
    match run_cli(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

fn run_cli(cli: Cli) -> Result<ExitCode, BoxError> {
    match cli.cmd {
        Cmd::Episode(a) => episode(a),
        Cmd::Eval(a) => eval(a),
        Cmd::Collect(a) => collect(a),
        Cmd::ViewOutcomes(a) => view_outcomes(a),
        Cmd::Serve(a) => serve(a),
        Cmd::FciBench(a) => fci_bench(a),
        Cmd::Summary(a) => summary(a),
        Cmd::Bench(a) => bench(a),
    }
}

fn episode(a: EpisodeArgs) -> Result<ExitCode, BoxError> {
    let EpisodeArgs { task, long, category, seed, policy: pa, threads, out, image, json: _, rerun } = a;
    let (policy, opts) = (pa.policy, pa.model());
    let mut model = match (policy, pa.weights.is_empty()) {
        (PolicyKind::Model, false) => Some(ModelPolicy::load(&pa.weights, threads)?),
        (PolicyKind::Model, true) => return Err("--policy model needs --weights".into()),
        _ => None,
    };
    if let Some(m) = &model {
        m.weights().check_tasks(&[task])?;
    }
    let image = model.as_ref().map_or(image, |m| m.size);
    let out = out.unwrap_or_else(|| PathBuf::from(format!("runs/{}-{}-{seed}", category.name(), task.name())));
    let spec = EpisodeSpec { task, category, seed, long, image };
    let mut rec = match &rerun {
        Some(path) => Some(Recording::create(path, "imagemanip-sim episode")?),
        None => None,
    };
    let r = run::episode(spec, policy, opts, model.as_mut(), Some(&out), rec.as_mut())?;
    if let Some(rec) = rec {
        rec.finish()?;
    }
    let mut v = serde_json::to_value(&r)?;
    v["out"] = serde_json::json!(out.display().to_string());
    if let Some(path) = &rerun {
        v["rerun"] = serde_json::json!(path.display().to_string());
    }
    println!("{v}");
    Ok(ExitCode::SUCCESS)
}

fn eval(a: EvalArgs) -> Result<ExitCode, BoxError> {
    let EvalArgs {
        policy: pa,
        episodes,
        seed_base,
        jobs,
        categories,
        tasks,
        long,
        image,
        json,
        failures,
        rerun,
        rerun_all,
    } = a;
    if let Some(dir) = &rerun {
        std::fs::create_dir_all(dir).map_err(|e| format!("--rerun {}: {e}", dir.display()))?;
        // Refuse early, not after the first episode, in a build without recordings.
        if !cfg!(feature = "rerun") {
            return Err(imagemanip_runtime::recording::RecordingError::NotBuilt.into());
        }
    }
    let (policy, model) = (pa.policy, pa.model());
    let tasks = if tasks.is_empty() { vec![Primitive::Push, Primitive::Pull] } else { tasks };
    let weights = match (policy, pa.weights.is_empty()) {
        (PolicyKind::Model, false) => Some(std::sync::Arc::new(PrimitiveWeights::load(&pa.weights)?)),
        (PolicyKind::Model, true) => return Err("--policy model needs --weights".into()),
        _ => None,
    };
    let image = match &weights {
        // Refused before the first episode: a task no file serves, a non-square input.
        Some(w) => {
            w.check_tasks(&tasks)?;
            ModelPolicy::sharing(w.clone(), 1)?.size
        }
        None => image,
    };
    let cfg = EvalConfig {
        policy,
        model,
        weights,
        episodes,
        seed_base,
        jobs,
        categories: if categories.is_empty() { Category::ALL.to_vec() } else { categories },
        tasks,
        long,
        image,
        show_failures: failures,
        rerun: rerun.map(|dir| eval::Recordings { dir, all: rerun_all }),
    };
    let t = eval::run(&cfg)?;
    if json {
        println!("{}", serde_json::to_string(&t)?);
    } else {
        print!("{}", eval::format(&t));
    }
    Ok(ExitCode::SUCCESS)
}

fn collect(a: CollectArgs) -> Result<ExitCode, BoxError> {
    if !(0.0..=1.0).contains(&a.oracle_mix) {
        return Err(format!("--oracle-mix {} outside 0..=1", a.oracle_mix).into());
    }
    let categories = if a.categories.is_empty() { seen_categories() } else { a.categories };
    // In one order, each once: the same collection however the list was written.
    let tasks: Vec<Primitive> =
        [Primitive::Push, Primitive::Pull].into_iter().filter(|t| a.tasks.is_empty() || a.tasks.contains(t)).collect();
    let cfg = CollectConfig {
        out: a.out,
        episodes: a.episodes,
        seed_base: a.seed_base,
        categories,
        oracle_mix: a.oracle_mix,
        jobs: a.jobs,
        image: a.image,
        interactions_per_scene: a.interactions_per_scene,
        tasks,
        next_view_from: a.next_view_from,
    };
    let t = Instant::now();
    let n = collect::run(&cfg)?;
    collect::manifest(&cfg.out.join("manifest.json"), &cfg, n.scenes)?;
    println!(
        "{}",
        serde_json::json!({"out": cfg.out.display().to_string(), "scenes": n.scenes, "interactions": n.interactions,
                           "successes": n.successes, "seconds": t.elapsed().as_secs_f64()})
    );
    Ok(if n.scenes as u64 == cfg.episodes { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

fn view_outcomes(a: ViewOutcomesArgs) -> Result<ExitCode, BoxError> {
    let ViewOutcomesArgs { out, weights, task, long, scenes, seed_base, categories, jobs } = a;
    let loaded = std::sync::Arc::new(PrimitiveWeights::load(std::slice::from_ref(&weights))?);
    loaded.check_tasks(&[task])?;
    let categories = if categories.is_empty() { seen_categories() } else { categories };
    let cfg = ViewOutcomesConfig { out: out.clone(), scenes, seed_base, categories, task, long, jobs, weights };
    let t = Instant::now();
    let n = view_outcomes::run(&cfg, loaded)?;
    println!(
        "{}",
        serde_json::json!({"out": out.display().to_string(), "scenes": n.scenes, "mixed": n.mixed,
                           "seconds": t.elapsed().as_secs_f64()})
    );
    Ok(if n.scenes as u64 == scenes { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

fn seen_categories() -> Vec<Category> {
    Category::ALL.into_iter().filter(|c| c.split() == imagemanip_sim::Split::Seen).collect()
}

fn serve(a: ServeArgs) -> Result<ExitCode, BoxError> {
    let ServeArgs { prefix, image, frame_hz, fci, fci_version, fault, fci_capture, walls } = a;
    imagemanip_link::config::check_prefix(&prefix).map_err(|e| format!("--prefix {e}"))?;
    let fci = match fci {
        Some(host) => {
            let mut faults = imagemanip_fci::emulator::Faults::default();
            for f in &fault {
                faults.add(f)?;
            }
            Some(imagemanip_sim_tools::serve::FciOptions {
                host,
                version: fci_version,
                faults,
                capture: fci_capture,
                walls,
            })
        }
        None => None,
    };
    imagemanip_sim_tools::serve::serve(&prefix, image, frame_hz, fci)?;
    Ok(ExitCode::SUCCESS)
}

fn fci_bench(a: FciBenchArgs) -> Result<ExitCode, BoxError> {
    let FciBenchArgs { seconds, runs, host, vs_libfranka, check } = a;
    let ok = imagemanip_sim_tools::fci_bench::run(seconds, runs, host, vs_libfranka, check)?;
    Ok(if ok { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

fn summary(a: SummaryArgs) -> Result<ExitCode, BoxError> {
    let SummaryArgs { dir } = a;
    use imagemanip_sim_tools::summary;
    let log = dir.join("episodes.jsonl");
    if log.is_file() {
        print!("{}", summary::episode_table(&summary::episodes(&log)?));
    }
    print!("{}", summary::headline(&dir)?);
    Ok(ExitCode::SUCCESS)
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// Render: `frames` RGB + depth frames of the global view (after 10 warm-up frames).
/// Physics: oracle long pulls on doors, simulated time over wall time of execution,
/// which is the arm in contact (approach, grasp, the force-feedback pull) with the
/// controller and the observer in the loop.
fn bench(a: BenchArgs) -> Result<ExitCode, BoxError> {
    let BenchArgs { frames, episodes, image, check } = a;
    let spec = EpisodeSpec { task: Primitive::Pull, category: Category::Door, seed: 0, long: true, image };
    let mut e = SimEpisode::new(spec)?;
    for _ in 0..10 {
        e.capture()?;
    }
    let mut c = e.capture()?;
    let mut render = Vec::with_capacity(frames);
    let mut world = e.world.borrow_mut();
    for _ in 0..frames {
        let t = Instant::now();
        world.render_into(&mut c)?;
        render.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let mut labelled = Vec::with_capacity(frames / 4);
    for _ in 0..frames / 4 {
        let t = Instant::now();
        world.capture_into(&mut c)?;
        labelled.push(t.elapsed().as_secs_f64() * 1e3);
    }
    drop(world);
    let (mut sim_s, mut wall_s, mut ok) = (0.0, 0.0, 0);
    for seed in 0..episodes {
        let spec = EpisodeSpec { seed, ..spec };
        let mut e = SimEpisode::new(spec)?;
        let a = policy::oracle(&e.world.borrow().truth(), Primitive::Pull, true);
        let steps0 = e.steps;
        let t = Instant::now();
        let (_, r) = e.execute(&a)?;
        wall_s += t.elapsed().as_secs_f64();
        sim_s += (r.steps - steps0) as f64 * 1e-3;
        ok += r.success as u32;
    }
    let rtf = sim_s / wall_s;
    let r50 = percentile(&mut render, 0.5);
    let r99 = percentile(&mut render, 0.99);
    let l50 = percentile(&mut labelled, 0.5);
    let pass_render = r50 <= 20.0;
    let pass_rtf = rtf >= 20.0;
    let out = serde_json::json!({
        "bench": "sim", "image": image,
        "render_rgb_depth_ms": {"p50": r50, "p99": r99, "frames": frames, "bar_p50_max": 20.0, "pass": pass_render},
        "capture_with_labels_ms": {"p50": l50},
        "physics": {"episodes": episodes, "simulated_s": sim_s, "wall_s": wall_s, "real_time_factor": rtf,
                     "bar_min": 20.0, "pass": pass_rtf, "oracle_successes": ok},
    });
    println!("{out}");
    Ok(if check && !(pass_render && pass_rtf) { ExitCode::from(1) } else { ExitCode::SUCCESS })
}
