//! `imagemanip bench`: the single-view network after warm-up, per stage and in total,
//! and with `--vs-ort` ONNX Runtime on the oracle's graph of the same weights in the
//! same run, alternating one run of ours with one of theirs.

use crate::BoxError;
use clap::Args;
use imagemanip_kernels::{ConvAlgo, ConvChoice, Isa};
use imagemanip_runtime::geometry::{pose_from_matrix, Intrinsics, Pose};
use imagemanip_runtime::input::Frame;
use imagemanip_runtime::pipeline::Pipeline;
use imagemanip_runtime::plan::{ProfiledOp, Stage, TwoViewPlan};
use nalgebra::{Matrix4, Rotation3};
use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Instant;

#[derive(Args)]
pub struct BenchArgs {
    /// Worker threads (the robot computer has 2).
    #[arg(long, default_value_t = 2, value_parser = imagemanip_runtime::cli::between::<usize>(1, 64))]
    threads: usize,
    /// ISA path (default: IMAGEMANIP_ISA or the best this CPU has).
    #[arg(long)]
    isa: Option<String>,
    /// Convolution algorithm: direct, direct-f16 (wherever the weights are f16), winograd
    /// or winograd4 (F(2x2, 3x3) or F(4x4, 3x3) wherever it applies) or auto (default:
    /// IMAGEMANIP_CONV, else auto).
    #[arg(long)]
    conv: Option<ConvChoice>,
    /// Input resolution HxW (multiples of 32).
    #[arg(long, default_value = "256x256")]
    res: String,
    /// Weights file (default: a random initialisation made for the run, stored in f16
    /// as the bundled weights are).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Timed runs (after 5 warm-up runs).
    #[arg(long, default_value_t = 40, value_parser = imagemanip_runtime::cli::between::<usize>(1, 100_000))]
    runs: usize,
    /// Also run ONNX Runtime (the oracle's graph, same weights), alternating.
    #[arg(long)]
    vs_ort: bool,
    /// Per-layer time and GFLOP/s of the single view (10 profiled runs, medians).
    #[arg(long)]
    profile: bool,
    #[arg(long)]
    json: bool,
    /// View 2's pose in the two-view run: view 1's moved 3 cm sideways (`shift`: every
    /// token matches, the fusion's most work), or the candidate the scorer picks
    /// (`selected`: a close-up as on the robot, where part of view 1 matches).
    #[arg(long, value_enum, default_value_t = SecondView::Shift)]
    second_view: SecondView,
    /// Judge the bars (docs/PERFORMANCE.md): the two-view decision at most 2.0x the
    /// single view (without `--vs-ort`: ONNX Runtime's run just before ours leaves the
    /// caches full of its weights, and the two-view run read 1-3% slower after it);
    /// with `--vs-ort`, the single view at most 0.60x ONNX Runtime's; peak RSS at most
    /// 200 MB up to 256x256. Each is this process's medians; exit 1 if one is missed.
    #[arg(long)]
    check: bool,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum SecondView {
    Shift,
    Selected,
}

fn stats(mut v: Vec<f64>) -> serde_json::Value {
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    serde_json::json!({"median": r3(q(0.5)), "p90": r3(q(0.9)), "p99": r3(q(0.99)), "max": r3(*v.last().unwrap())})
}

/// A relative path as an absolute one: against the working directory if it is there,
/// else against the folders above this binary (a checkout's `.venv` from any folder in
/// it). Not canonicalised: a venv's interpreter is a symlink that must stay one.
fn located(p: PathBuf) -> PathBuf {
    if p.is_absolute() {
        return p;
    }
    if p.exists() {
        return std::path::absolute(&p).unwrap_or(p);
    }
    let exe = std::env::current_exe().unwrap_or_default();
    exe.ancestors().map(|a| a.join(&p)).find(|c| c.exists()).unwrap_or(p)
}

fn r3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

fn peak_rss() -> u64 {
    proc_self_bytes("status", "VmHWM:")
}

/// The process's memory on transparent huge pages: the large weight buffers ask for
/// them (`AlignedBuf::zeroed_for_weights`), and whether the system grants them shows
/// in the speed of the deep layers.
fn huge_page_bytes() -> u64 {
    proc_self_bytes("smaps_rollup", "AnonHugePages:")
}

/// A `key: N kB` line of `/proc/self/<file>`, in bytes (0 where there is none).
fn proc_self_bytes(file: &str, key: &str) -> u64 {
    std::fs::read_to_string(format!("/proc/self/{file}"))
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with(key)).and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

struct Ort {
    child: std::process::Child,
    out: BufReader<std::process::ChildStdout>,
}

impl Ort {
    fn ask(&mut self, cmd: &str) -> Result<String, BoxError> {
        let stdin = self.child.stdin.as_mut().ok_or("ort helper has no stdin")?;
        writeln!(stdin, "{cmd}").map_err(|e| format!("ort helper: {e}"))?;
        let mut line = String::new();
        self.out.read_line(&mut line).map_err(|e| format!("ort helper: {e}"))?;
        if line.is_empty() {
            return Err("the ONNX Runtime helper exited".into());
        }
        Ok(line.trim().to_string())
    }
}

impl Ort {
    /// The oracle's graph of `weights` in ONNX Runtime, in a helper process.
    fn start(threads: usize, weights: &std::path::Path) -> Result<Ort, BoxError> {
        let py = located(std::env::var_os("IMAGEMANIP_PYTHON").map_or(".venv/bin/python".into(), PathBuf::from));
        let dir = located(std::env::var_os("IMAGEMANIP_PYREF").map_or("weights/python".into(), PathBuf::from));
        let mut child = Command::new(&py)
            .current_dir(&dir)
            .args(["-m", "imagemanip_ref.ort_bench", "--threads", &threads.to_string(), "--weights"])
            .arg(std::fs::canonicalize(weights)?)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .map_err(|e| format!("{} (set IMAGEMANIP_PYTHON; ./scripts/test.sh makes .venv): {e}", py.display()))?;
        let mut out = BufReader::new(child.stdout.take().ok_or("no stdout")?);
        let mut ready = String::new();
        out.read_line(&mut ready)?;
        if ready.trim() != "ready" {
            return Err("the ONNX Runtime helper did not start (see its error above)".into());
        }
        Ok(Ort { child, out })
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Its peak RSS (bytes), and the helper ended.
    fn finish(mut self) -> Result<u64, BoxError> {
        let rss: u64 = self.ask("rss")?.parse()?;
        let _ = self.ask("quit");
        let _ = self.child.wait();
        Ok(rss)
    }
}

/// Busy-waits until no thread of this process but the caller, and none of `helper`'s,
/// is running (at least 1 ms, at most 1 s: a thread that never parks bounds the wait,
/// not the bench).
fn until_quiet(helper: Option<u32>) {
    let me = own_tid();
    let t = Instant::now();
    while t.elapsed().as_millis() < 1000 {
        let busy = running_threads("self", &me) + helper.map_or(0, |p| running_threads(&p.to_string(), ""));
        if busy == 0 && t.elapsed().as_micros() >= 1000 {
            return;
        }
        std::hint::spin_loop();
    }
}

/// The calling thread's id, as `/proc/self/task` names it.
fn own_tid() -> String {
    std::fs::read_link("/proc/thread-self")
        .ok()
        .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
        .unwrap_or_default()
}

/// How many threads of `/proc/<pid>` other than `except` are running (state R).
fn running_threads(pid: &str, except: &str) -> usize {
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else { return 0 };
    tasks
        .flatten()
        .filter(|t| t.file_name() != except)
        .filter(|t| {
            let stat = std::fs::read_to_string(t.path().join("stat")).unwrap_or_default();
            stat.rfind(')').and_then(|i| stat[i + 1..].trim_start().chars().next()) == Some('R')
        })
        .count()
}

/// The weights to time: `--weights`, or a random initialisation at `hw` made by a child
/// process in `tmp`, so that this one's peak RSS is load + run only; in f16, as the
/// deployed files are (the packing takes f16 weights where that pays).
fn weights_file(a: &BenchArgs, [h, w]: [usize; 2], tmp: &std::path::Path) -> Result<PathBuf, BoxError> {
    if let Some(p) = &a.weights {
        return Ok(p.clone());
    }
    std::fs::create_dir_all(tmp)?;
    let cfg = tmp.join("config.json");
    let c = imagemanip_weights::Config { input_hw: [h, w], ..Default::default() };
    std::fs::write(&cfg, c.to_json())?;
    let p = tmp.join("random.safetensors");
    let st = Command::new(std::env::current_exe()?)
        .args(["weights", "init", "--f16", "--seed", "1", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&p)
        .stdout(Stdio::null())
        .status()?;
    if !st.success() {
        return Err("could not make the benchmark's weights".into());
    }
    Ok(p)
}

/// Two views the pipeline takes from start to action, with their camera and the actor's
/// noise. View 1's depth is a known plane (the prior's known-depth path): a random
/// network's depth is noise, whose pixels scatter over view 2 so that no token was
/// matched, and the fusion then did less than it does in a real scene.
struct Scene {
    views: [Vec<u8>; 2],
    hw: [usize; 2],
    k: Intrinsics,
    poses: [Pose; 2],
    z: Vec<f32>,
    depth1: Vec<f32>,
}

impl Scene {
    /// Random weights can put the contact pixel where depth underflows to 0 (no normal):
    /// the first of a few seeded scenes the whole pipeline accepts.
    fn accepted_by(pipe: &mut Pipeline, [h, w]: [usize; 2], second: SecondView) -> Result<Scene, BoxError> {
        let cfg = pipe.prior.plan.model().config.clone();
        let k = Intrinsics { fx: 0.9 * w as f64, fy: 0.9 * w as f64, cx: w as f64 / 2.0, cy: h as f64 / 2.0 };
        let pose1 = Matrix4::new(0.0, 0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0);
        let mut pose2 = pose1;
        pose2[(1, 3)] = 0.03;
        let to_pose = |m| pose_from_matrix(&m);
        let (pose1, pose2) = (to_pose(pose1)?, to_pose(pose2)?);
        let mut z: Vec<f32> =
            (0..cfg.num_proposals * cfg.z_dim).map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0).collect();
        // A plane 0.6-0.8 m away, tilted along the rows.
        let mut depth1: Vec<f32> = (0..h * w).map(|i| 0.6 + 0.2 * (i / w) as f32 / h as f32).collect();
        for seed in 0..20 {
            let a: Vec<u8> = (0..w * h * 3).map(|i| (((i + seed * 7777) * 2654435761) >> 9) as u8).collect();
            let b = (0..a.len()).map(|i| a[(i + 12) % a.len()]).collect();
            let mut s = Scene { views: [a, b], hw: [h, w], k, poses: [pose1, pose2], z, depth1 };
            if s.run(pipe).is_ok() {
                let SecondView::Selected = second else { return Ok(s) };
                // The prior ran last on view 1: its best candidate (the first of the
                // highest score, as `GlobalPrior::best`), where the arm would go.
                let cands = pipe.candidates();
                let best = (0..cands.len()).fold(0, |b, i| if cands[i].score > cands[b].score { i } else { b });
                if let Some(&c) = cands.get(best) {
                    s.poses[1] = Pose::from_parts(c.centre.into(), Rotation3::from_matrix_unchecked(c.rotation));
                    if s.run(pipe).is_ok() {
                        return Ok(s);
                    }
                }
            }
            (z, depth1) = (s.z, s.depth1);
        }
        Err("no scene of 20 gave the random weights a valid contact point".into())
    }

    fn frame(&self, i: usize) -> Result<Frame<'_>, BoxError> {
        let [h, w] = self.hw;
        Ok(Frame::new(&self.views[i], w, h, 3 * w)?)
    }

    /// The two-view pipeline on the scene: the prior, refine and act times (ms).
    fn run(&self, pipe: &mut Pipeline) -> Result<[f64; 3], BoxError> {
        let (f1, f2) = (self.frame(0)?, self.frame(1)?);
        let p0 = Instant::now();
        pipe.global_prior_with_depth(&f1, &self.k, &self.poses[0], Some(&self.depth1))?;
        let p1 = Instant::now();
        pipe.refine(&f2, &self.k, &self.poses[1])?;
        let p2 = Instant::now();
        pipe.act_with(&self.z)?;
        let p3 = Instant::now();
        Ok([ms(p0, p1), ms(p1, p2), ms(p2, p3)])
    }
}

fn ms(a: Instant, b: Instant) -> f64 {
    (b - a).as_secs_f64() * 1e3
}

/// The single view's stages on `x` (encoder, decoder, heads; ms).
fn single_view(plan: &mut TwoViewPlan, x: &[f32]) -> Result<[f64; 3], BoxError> {
    plan.set_input(x)?;
    let t0 = Instant::now();
    plan.run_stage(Stage::Encoder)?;
    let t1 = Instant::now();
    plan.run_stage(Stage::Decoder)?;
    let t2 = Instant::now();
    plan.run_stage(Stage::Heads)?;
    Ok([ms(t0, t1), ms(t1, t2), ms(t2, Instant::now())])
}

/// Per-op medians of 10 profiled single-view runs: time and GFLOP/s.
fn profile(plan: &mut TwoViewPlan, x: &[f32]) -> Result<Vec<serde_json::Value>, BoxError> {
    let mut runs: Vec<Vec<ProfiledOp>> = Vec::new();
    for _ in 0..10 {
        let mut v = Vec::new();
        plan.set_input(x)?;
        for st in [Stage::Encoder, Stage::Decoder, Stage::Heads] {
            plan.run_stage_profiled(st, &mut v)?;
        }
        runs.push(v);
    }
    Ok((0..runs[0].len())
        .map(|i| {
            let op = &runs[0][i];
            let ms = median(&runs.iter().map(|r| r[i].seconds * 1e3).collect::<Vec<_>>());
            let algo = op.algo.map(|a| a.name());
            let mb = op.weight_bytes as f64 / 1e6;
            serde_json::json!({"op": op.label, "algo": algo, "ms": r3(ms), "gflops": r3(op.flops / ms / 1e6), "weight_mb": r3(mb)})
        })
        .collect())
}

/// The timed runs of each kind.
#[derive(Default)]
struct Times {
    /// Encoder, decoder, heads, and their total.
    single: [Vec<f64>; 4],
    /// Prior, refine, act, and their total.
    two_view: [Vec<f64>; 4],
    ort: Vec<f64>,
}

/// One bar of `--check`: `value <= limit`.
fn bar(name: &str, value: f64, limit: f64) -> serde_json::Value {
    serde_json::json!({"bar": name, "value": value, "limit": limit, "pass": value <= limit})
}

/// `--check`'s bars on the report (`two_over_one` unrounded), added to it as `check`;
/// whether all held.
fn judged(report: &mut serde_json::Value, two_over_one: f64, pixels: usize) -> bool {
    let mut bars = match report["ratio_vs_ort"].as_f64() {
        Some(r) => vec![bar("ratio_vs_ort", r, 0.60)],
        None => vec![bar("two_view_over_single", two_over_one, 2.0)],
    };
    if pixels <= 256 * 256 {
        bars.push(bar("peak_rss_bytes", report["peak_rss_bytes"].as_f64().unwrap_or(f64::INFINITY), 200e6));
    }
    for b in bars.iter().filter(|b| b["pass"] == false) {
        eprintln!("bench --check: {} is {:.4}, above its bar {}", b["bar"], b["value"], b["limit"]);
    }
    let held = bars.iter().all(|b| b["pass"] == true);
    report["check"] = bars.into();
    held
}

/// The bench; with `--check`, whether every bar held (the report says which did not).
pub fn run(a: BenchArgs) -> Result<bool, BoxError> {
    let (h, w) = a
        .res
        .split_once('x')
        .and_then(|(h, w)| Some((h.parse::<usize>().ok()?, w.parse::<usize>().ok()?)))
        .ok_or(format!("--res {:?} is not HxW", a.res))?;
    let isa = match &a.isa {
        Some(n) => Isa::by_name(n)?,
        None => Isa::from_env()?,
    };
    let tmp = std::env::temp_dir().join(format!("imagemanip-bench-{}", std::process::id()));
    let path = weights_file(&a, [h, w], &tmp)?;
    // Load, pack, and drop the unpacked weights before the arena exists: the peak is
    // then one copy of the weights plus the packed model, not both plus the arena.
    let model = {
        let w8 = imagemanip_weights::load(&path, false).map_err(|e| format!("{}: {e}", path.display()))?;
        if w8.config.input_hw != [h, w] {
            return Err(format!("the weights are for {:?}, --res is {h}x{w}", w8.config.input_hw).into());
        }
        let choice = match a.conv {
            Some(c) => c,
            None => ConvChoice::from_env()?,
        };
        imagemanip_weights::pack::pack_with(&w8, isa, choice)?
    };
    let winograd_convs = model.all_convs().filter(|c| c.algo() == ConvAlgo::Winograd).count();
    let winograd4_convs = model.all_convs().filter(|c| c.algo() == ConvAlgo::Winograd4).count();
    let f16_convs = model.all_convs().filter(|c| c.algo() == ConvAlgo::DirectF16).count();
    let convs = model.all_convs().count();
    let plan = TwoViewPlan::from_packed(model, a.threads)?;
    let mut ort = if a.vs_ort { Some(Ort::start(a.threads, &path)?) } else { None };
    let x: Vec<f32> = (0..3 * h * w).map(|i| ((i * 2654435761) % 2000) as f32 / 1000.0 - 1.0).collect();
    let mut pipe = Pipeline::new(plan, 5.0);
    let scene = Scene::accepted_by(&mut pipe, [h, w], a.second_view)?;
    let times = alternate(&a, &mut pipe, &scene, &x, ort.as_mut())?;
    let plan = &mut pipe.prior.plan;
    let (single, two) = (&times.single, &times.two_view);
    let mut report = serde_json::json!({
        "bench": "single_view", "res": format!("{h}x{w}"), "threads": a.threads, "isa": isa.name(), "runs": a.runs,
        "winograd_convs": winograd_convs, "winograd4_convs": winograd4_convs, "f16_convs": f16_convs, "convs": convs,
        "encoder_ms": stats(single[0].clone()), "decoder_ms": stats(single[1].clone()),
        "heads_ms": stats(single[2].clone()), "total_ms": stats(single[3].clone()),
        "arena_bytes": plan.arena_bytes(), "arena_slots": plan.slots(), "packed_weight_bytes": plan.packed_bytes(),
        "two_view": {"prior_ms": stats(two[0].clone()), "refine_ms": stats(two[1].clone()),
                     "act_ms": stats(two[2].clone()), "total_ms": stats(two[3].clone())},
        "two_view_over_single": r3(median(&two[3]) / median(&single[3])),
        "second_view": match a.second_view { SecondView::Shift => "shift", SecondView::Selected => "selected" },
        "fused_tokens": pipe.fusion.matches.iter().map(|m| m.iter().filter(|&&t| t >= 0).count()).collect::<Vec<_>>(),
        "peak_rss_bytes": peak_rss(), "huge_page_bytes": huge_page_bytes(),
    });
    if a.profile {
        report["profile"] = profile(plan, &x)?.into();
    }
    if let Some(o) = ort {
        report["ort_peak_rss_bytes"] = o.finish()?.into();
        report["ort_ms"] = stats(times.ort.clone());
        report["ratio_vs_ort"] = r3(median(&single[3]) / median(&times.ort)).into();
    }
    let _ = std::fs::remove_dir_all(&tmp);
    let held = !a.check || judged(&mut report, median(&two[3]) / median(&single[3]), h * w);
    if a.json {
        println!("{report}");
    } else {
        println!("{}", serde_json::to_string_pretty(&report).unwrap_or_default());
    }
    Ok(held)
}

/// Rounds alternate one single view, one ONNX Runtime run and one two-view pipeline,
/// so that all three see the same machine (it is shared and noisy); 5 warm-up rounds.
fn alternate(
    a: &BenchArgs,
    pipe: &mut Pipeline,
    scene: &Scene,
    x: &[f32],
    mut ort: Option<&mut Ort>,
) -> Result<Times, BoxError> {
    // Both thread pools spin for a while after a run (ours 200 us; ONNX Runtime's
    // worker 55-60 ms on this machine): back to back, each side's spinning workers
    // would steal the other's cores (a fixed 30 ms pause left the two-view run after
    // ONNX Runtime's 5-6 ms slower). So before every timed run, wait until no other
    // thread of either process is running. The wait is a busy one on this thread: a
    // sleeping one left the virtual machine's cores idle, and the run after it was
    // slow (one view at 128x128 on 2 threads: medians 6.6-11 ms against 5.6-6.4).
    let helper = ort.as_deref().map(Ort::pid);
    let settle = || {
        if a.vs_ort {
            until_quiet(helper);
        }
    };
    let mut times = Times::default();
    for round in 0..a.runs + 5 {
        let timed = round >= 5;
        settle();
        let [e, d, h] = single_view(&mut pipe.prior.plan, x)?;
        let theirs = match ort.as_deref_mut() {
            Some(o) => {
                settle();
                Some(o.ask("run")?.parse::<f64>()?)
            }
            None => None,
        };
        settle();
        let [p, r, act] = scene.run(pipe)?;
        if timed {
            for (v, t) in times.single.iter_mut().zip([e, d, h, e + d + h]) {
                v.push(t);
            }
            for (v, t) in times.two_view.iter_mut().zip([p, r, act, p + r + act]) {
                v.push(t);
            }
            times.ort.extend(theirs);
        }
    }
    Ok(times)
}
