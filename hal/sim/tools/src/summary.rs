//! What a person reads at the end of the main job: one row per episode of the deployed
//! loop (`mock_loop`), and the headline figures of the benchmarks beside it. The
//! episode line is the type `mock_loop` writes; the benchmark reports are read for the
//! few fields the headline needs, so that a report that lost one fails by name.

use crate::error::ToolError;
use imagemanip_runtime::report::EpisodeReport;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::Path;

/// One episode of the deployed processes, as `mock_loop` prints it (one JSON line).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct EpisodeLine {
    pub episode: u64,
    pub category: String,
    pub task: String,
    pub seed: u64,
    /// The part's joint motion (rad or m), from the simulator's ground truth.
    pub displacement: f64,
    /// Success by the spec: an executed action that moved the part (a pull towards the camera).
    pub success: bool,
    /// `imagemanip run`'s report of the episode.
    #[serde(default)]
    pub run: Option<EpisodeReport>,
    /// Why `imagemanip run` gave no report.
    #[serde(default)]
    pub error: Option<String>,
}

/// The table of episodes.
pub fn episode_table(lines: &[EpisodeLine]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:>3}  {:<4}  {:<13}  {:<7}  {:>11}  {:>13}  what the arm did",
        "ep", "task", "category", "result", "decision ms", "perception ms"
    );
    for l in lines {
        let (decision, perception) = match l.run.as_ref().and_then(|r| r.ms.as_ref()) {
            Some(m) => (format!("{:.0}", m.decision_latency), format!("{:.0}", m.capture_to_prior + m.refine_act)),
            None => ("-".into(), "-".into()),
        };
        let _ = writeln!(
            s,
            "{:>3}  {:<4}  {:<13}  {:<7}  {decision:>11}  {perception:>13}  {}",
            l.episode,
            l.task,
            l.category,
            if l.success { "success" } else { "failure" },
            arm_did(l)
        );
    }
    let ok = lines.iter().filter(|l| l.success).count();
    let _ = writeln!(s, "{ok} of {} episodes succeeded", lines.len());
    s
}

fn arm_did(l: &EpisodeLine) -> String {
    if let Some(e) = &l.error {
        return format!("no report: {}", first_line(e, 60));
    }
    let Some(run) = &l.run else {
        return "?".into();
    };
    let view = match run.decision.as_ref().and_then(|d| d.view) {
        Some(v) => format!("view {v}"),
        None => "no next view".to_string(),
    };
    let arm = format!("{:?}", run.arm).to_lowercase();
    let contact = if run.contact { ", contact" } else { "" };
    let moved = format!(", part moved {:.3}", l.displacement);
    match Some(run.reason.as_str()).filter(|r| !r.is_empty()) {
        Some(r) => format!("{view}, {arm}{contact}{moved}: {}", first_line(r, 60)),
        None => format!("{view}, {arm}{contact}{moved}"),
    }
}

fn first_line(s: &str, max: usize) -> String {
    let line = s.lines().next().unwrap_or("");
    match line.char_indices().nth(max) {
        Some((i, _)) => format!("{}...", &line[..i]),
        None => line.to_string(),
    }
}

#[derive(Deserialize)]
struct Quantiles {
    median: f64,
}

#[derive(Deserialize)]
struct TwoView {
    total_ms: Quantiles,
}

/// `imagemanip bench --vs-ort` (runtime/src/bin/imagemanip/bench.rs).
#[derive(Deserialize)]
struct PipelineBench {
    res: String,
    threads: usize,
    isa: String,
    total_ms: Quantiles,
    two_view: TwoView,
    ort_ms: Option<Quantiles>,
    ratio_vs_ort: Option<f64>,
}

/// `control-bench` (hal/src/bin/control-bench.rs).
#[derive(Deserialize)]
struct ControlBench {
    ticks: u64,
    p999_us: f64,
    allocations_in_callback: u64,
}

#[derive(Deserialize)]
struct Turnaround {
    p99: u64,
}

#[derive(Deserialize)]
struct FciRun {
    client: String,
    on_time_mean: f64,
    lost_states: u64,
    turnaround_us: Option<Turnaround>,
}

/// `imagemanip-sim fci-bench` (hal/sim/tools/src/fci_bench.rs).
#[derive(Deserialize)]
struct FciBench {
    seconds: u64,
    runs: Vec<FciRun>,
}

#[derive(Deserialize)]
struct SplitRow {
    split: String,
    task: String,
    episodes: usize,
    successes: usize,
}

/// `imagemanip-sim eval --json` (hal/sim/tools/src/eval.rs).
#[derive(Deserialize)]
struct EvalTable {
    splits: Vec<SplitRow>,
}

#[derive(Deserialize)]
struct RenderTimes {
    p50: f64,
}

#[derive(Deserialize)]
struct Physics {
    real_time_factor: f64,
}

/// `imagemanip-sim bench` (hal/sim/tools/src/bin/imagemanip-sim.rs).
#[derive(Deserialize)]
struct SimBench {
    image: u32,
    render_rgb_depth_ms: RenderTimes,
    physics: Physics,
}

/// The last line of a file that is a JSON object of type `T` (the tools print JSON last).
fn report<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ToolError> {
    let text = std::fs::read_to_string(path).map_err(ToolError::at(path))?;
    let line = text
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .ok_or_else(|| ToolError::Peer(format!("{}: no JSON report", path.display())))?;
    serde_json::from_str(line).map_err(ToolError::at(path))
}

/// The episode lines of a `mock_loop --json` log (its closing summary line is skipped).
pub fn episodes(path: &Path) -> Result<Vec<EpisodeLine>, ToolError> {
    let text = std::fs::read_to_string(path).map_err(ToolError::at(path))?;
    text.lines()
        .filter(|l| l.trim_start().starts_with('{') && !l.contains("\"summary\""))
        .enumerate()
        .map(|(i, l)| serde_json::from_str(l).map_err(|e| ToolError::at(path)(format!("episode line {}: {e}", i + 1))))
        .collect()
}

/// What the main job leaves in its report folder (`scripts/run.sh`).
pub const REPORTS: [&str; 6] =
    ["episodes.jsonl", "bench.json", "control.json", "fci.json", "eval-model.json", "sim-bench.json"];

/// The headline figures from the main job's report folder: each present file adds its
/// line (`bench.json`, `control.json`, `fci.json`, `eval-model.json`, `sim-bench.json`).
pub fn headline(dir: &Path) -> Result<String, ToolError> {
    let mut s = String::new();
    let has = |f: &str| dir.join(f).is_file();
    if !REPORTS.iter().any(|f| has(f)) {
        return Err(ToolError::Peer(format!(
            "{}: none of {} (./scripts/run.sh writes them)",
            dir.display(),
            REPORTS.join(", ")
        )));
    }
    if has("bench.json") {
        let b: PipelineBench = report(&dir.join("bench.json"))?;
        let ort = match (&b.ort_ms, b.ratio_vs_ort) {
            (Some(o), Some(r)) => format!(", ONNX Runtime {:.1} ms: ratio {r:.2}", o.median),
            _ => ", ONNX Runtime not run".into(),
        };
        let _ = writeln!(
            s,
            "perception ({} {}, {} threads): one view {:.1} ms{ort}; the two-view decision {:.1} ms",
            b.res, b.isa, b.threads, b.total_ms.median, b.two_view.total_ms.median
        );
    }
    if has("control.json") {
        let c: ControlBench = report(&dir.join("control.json"))?;
        let _ = writeln!(
            s,
            "control tick (1 kHz, {} ticks): p99.9 {:.1} us, {} allocations",
            c.ticks, c.p999_us, c.allocations_in_callback
        );
    }
    if has("fci.json") {
        let f: FciBench = report(&dir.join("fci.json"))?;
        for r in &f.runs {
            let turnaround =
                r.turnaround_us.as_ref().map_or(String::new(), |t| format!(", turnaround p99 {} us", t.p99));
            let _ = writeln!(
                s,
                "FCI link ({}, {} s): {:.2}% of commands on time, {} states lost{turnaround}",
                r.client,
                f.seconds,
                100.0 * r.on_time_mean,
                r.lost_states
            );
        }
    }
    if has("eval-model.json") {
        let t: EvalTable = report(&dir.join("eval-model.json"))?;
        let rows: Vec<String> =
            t.splits.iter().map(|r| format!("{} {} {}/{}", r.split, r.task, r.successes, r.episodes)).collect();
        let _ = writeln!(s, "trained model in simulation: {}", rows.join(", "));
    }
    if has("sim-bench.json") {
        let b: SimBench = report(&dir.join("sim-bench.json"))?;
        let _ = writeln!(
            s,
            "simulator: a {0}x{0} frame in {1:.1} ms, physics {2:.0}x real time",
            b.image, b.render_rgb_depth_ms.p50, b.physics.real_time_factor
        );
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use imagemanip_runtime::report::{ArmOutcome, Decision, StageMs};

    fn line(ep: u64, success: bool) -> EpisodeLine {
        let decision = Decision {
            view: Some(3),
            p1: [1, 2],
            pixel: [3, 4],
            point: [0.5, 0.0, 0.4],
            up: [0.0, 0.0, 1.0],
            score: 0.9,
            refused_views: Vec::new(),
            retreat_error: None,
        };
        let ms = StageMs { decision_latency: 41.6, capture_to_prior: 30.0, refine_act: 12.4, ..Default::default() };
        let run = EpisodeReport {
            episode: 0,
            arm: ArmOutcome::Done,
            reason: String::new(),
            contact: true,
            moved: 0.1,
            decision: Some(decision),
            ms: Some(ms),
        };
        EpisodeLine {
            episode: ep,
            category: "door".into(),
            task: "pull".into(),
            success,
            displacement: 0.2,
            run: Some(run),
            ..Default::default()
        }
    }

    #[test]
    fn the_table_has_one_row_per_episode_with_its_latency_and_the_arms_outcome() {
        let mut failed = line(1, false);
        let run = failed.run.as_mut().unwrap();
        run.arm = ArmOutcome::Failed;
        run.reason = "cartesian_reflex: contact force 31 N".into();
        run.decision.as_mut().unwrap().view = None;
        let t = episode_table(&[line(0, true), failed]);
        let rows: Vec<&str> = t.lines().collect();
        assert_eq!(rows.len(), 4, "{t}");
        assert!(
            rows[1].contains("success") && rows[1].contains(" 42 ") && rows[1].contains("view 3, done, contact"),
            "{t}"
        );
        assert!(
            rows[2].contains("failure") && rows[2].contains("no next view, failed") && rows[2].contains("reflex"),
            "{t}"
        );
        assert_eq!(rows[3], "1 of 2 episodes succeeded");
    }

    #[test]
    fn the_headline_reads_each_report_and_names_a_report_that_lost_a_field() {
        let dir = std::env::temp_dir().join(format!("summary-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bench = r#"{"bench":"single_view","res":"128x128","threads":2,"isa":"avx512","total_ms":{"median":9.5},
            "two_view":{"total_ms":{"median":24.0}},"ort_ms":{"median":13.0},"ratio_vs_ort":0.731}"#;
        std::fs::write(dir.join("bench.json"), bench.replace('\n', "")).unwrap();
        std::fs::write(
            dir.join("control.json"),
            "{\"bench\":\"control_callback\",\"ticks\":60000,\"p999_us\":7.25,\"allocations_in_callback\":0}\nPASS\n",
        )
        .unwrap();
        let h = headline(&dir).unwrap();
        assert!(h.contains("one view 9.5 ms, ONNX Runtime 13.0 ms: ratio 0.73; the two-view decision 24.0 ms"), "{h}");
        assert!(h.contains("p99.9 7.2 us, 0 allocations"), "{h}");
        std::fs::write(dir.join("fci.json"), "{\"bench\":\"fci\",\"runs\":[]}").unwrap();
        let e = headline(&dir).unwrap_err().to_string();
        assert!(e.contains("fci.json") && e.contains("seconds"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
        let e = headline(&dir).unwrap_err().to_string();
        assert!(e.contains("none of episodes.jsonl"), "{e}");
    }

    #[test]
    fn episode_lines_round_trip_and_the_summary_line_is_skipped() {
        let dir = std::env::temp_dir().join(format!("summary-ep-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let text = format!(
            "{}\n{}\n{{\"summary\":{{\"episodes\":2}}}}\n",
            serde_json::to_string(&line(0, true)).unwrap(),
            serde_json::to_string(&line(1, false)).unwrap()
        );
        std::fs::write(dir.join("episodes.jsonl"), text).unwrap();
        let eps = episodes(&dir.join("episodes.jsonl")).unwrap();
        assert_eq!(eps.iter().map(|e| (e.episode, e.success)).collect::<Vec<_>>(), [(0, true), (1, false)]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
