//! Many seeds per category and task: the success table per category and split (the
//! paper's Tables I and II), and the depth AbsRel of D1 and D2 when a model runs.

use crate::error::ToolError;
use crate::model_policy::ModelPolicy;
use crate::run::{episode, ModelOptions, PolicyKind, Report};
use imagemanip_runtime::recording::Recording;
use imagemanip_sim::episode::EpisodeSpec;
use imagemanip_sim::{Category, Primitive, Split};
use serde::Serialize;
use std::path::PathBuf;

#[derive(Clone, Debug)]
pub struct EvalConfig {
    pub policy: PolicyKind,
    pub model: ModelOptions,
    /// The model's files, loaded once; each job makes its own pipelines on them.
    pub weights: Option<std::sync::Arc<imagemanip_weights::PrimitiveWeights>>,
    pub episodes: u64,
    /// First seed; evaluation seeds are held out from collection's by default.
    pub seed_base: u64,
    pub jobs: usize,
    pub categories: Vec<Category>,
    pub tasks: Vec<Primitive>,
    pub long: bool,
    pub image: u32,
    /// Print each failed episode's report (JSON) on stderr.
    pub show_failures: bool,
    /// Episodes recorded for the viewer.
    pub rerun: Option<Recordings>,
}

/// Recordings of evaluated episodes: the failed ones, or `all`.
#[derive(Clone, Debug)]
pub struct Recordings {
    pub dir: PathBuf,
    pub all: bool,
}

/// One episode, recorded when asked: kept if it failed (or all are wanted), dropped if not.
fn recorded_episode(cfg: &EvalConfig, spec: EpisodeSpec, model: Option<&mut ModelPolicy>) -> Result<Report, ToolError> {
    let Some(r) = &cfg.rerun else {
        return episode(spec, cfg.policy, cfg.model, model, None, None);
    };
    let path = r.dir.join(format!("{}-{}-{}.rrd", spec.category.name(), spec.task.name(), spec.seed));
    let mut rec = Recording::create(&path, "imagemanip-sim eval")?;
    let report = episode(spec, cfg.policy, cfg.model, model, None, Some(&mut rec));
    let keep = r.all || !report.as_ref().is_ok_and(|r| r.result.success);
    if keep { rec.finish() } else { rec.discard() }?;
    report
}

#[derive(Clone, Debug, Serialize)]
pub struct Row {
    pub category: &'static str,
    pub split: Split,
    pub task: &'static str,
    pub episodes: usize,
    pub successes: usize,
    pub success_rate: f64,
    pub errors: usize,
    /// Episodes that took a second view (the others used view 1 again).
    pub second_views: usize,
    /// Episodes whose action the robot ended (a collision reflex or a limit).
    pub robot_aborts: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub absrel_d1: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub absrel_d2: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Table {
    pub policy: PolicyKind,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<ModelOptions>,
    pub rows: Vec<Row>,
    /// Success rate per split and task, over its categories' episodes.
    pub splits: Vec<Row>,
    pub seconds: f64,
}

type Outcome = (Category, Primitive, Result<Report, ToolError>);

pub fn run(cfg: &EvalConfig) -> Result<Table, ToolError> {
    let t0 = std::time::Instant::now();
    let outcomes = episodes(cfg)?;
    let mut rows = Vec::new();
    for &c in &cfg.categories {
        for &task in &cfg.tasks {
            let picked: Vec<&Outcome> = outcomes.iter().filter(|o| o.0 == c && o.1 == task).collect();
            rows.push(row(c.name(), c.split(), task, &picked));
        }
    }
    let mut splits = Vec::new();
    for split in [Split::Seen, Split::Unseen] {
        for &task in &cfg.tasks {
            let picked: Vec<&Outcome> = outcomes.iter().filter(|o| o.0.split() == split && o.1 == task).collect();
            if !picked.is_empty() {
                splits.push(row("all", split, task, &picked));
            }
        }
    }
    for o in &outcomes {
        match &o.2 {
            Err(e) => eprintln!("warning: {} {} episode failed to run: {e}", o.0.name(), o.1.name()),
            Ok(r) if cfg.show_failures && !r.result.success => {
                eprintln!("failed: {}", serde_json::to_string(r).unwrap_or_default())
            }
            Ok(_) => {}
        }
    }
    Ok(Table {
        policy: cfg.policy,
        model: (cfg.policy == PolicyKind::Model).then_some(cfg.model),
        rows,
        splits,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// Every episode of the evaluation, spread over `cfg.jobs` threads (each with its own
/// model), with a progress bar.
fn episodes(cfg: &EvalConfig) -> Result<Vec<Outcome>, ToolError> {
    let mut work: Vec<(Category, Primitive, u64)> = Vec::new();
    for &c in &cfg.categories {
        for &task in &cfg.tasks {
            for s in 0..cfg.episodes {
                work.push((c, task, cfg.seed_base + s));
            }
        }
    }
    let jobs = cfg.jobs.max(1);
    let bar = crate::progress::bar(work.len() as u64, "eval episodes");
    let job = |mine: Vec<(Category, Primitive, u64)>| -> Result<Vec<Outcome>, ToolError> {
        let mut model = match (cfg.policy, &cfg.weights) {
            (PolicyKind::Model, Some(w)) => Some(ModelPolicy::sharing(w.clone(), 1)?),
            (PolicyKind::Model, None) => return Err(ToolError::Input("the model policy needs --weights".into())),
            _ => None,
        };
        Ok(mine
            .into_iter()
            .map(|(category, task, seed)| {
                let spec = EpisodeSpec { task, category, seed, long: cfg.long, image: cfg.image };
                let r = recorded_episode(cfg, spec, model.as_mut());
                bar.inc(1);
                (category, task, r)
            })
            .collect())
    };
    let outcomes = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..jobs)
            .map(|j| {
                let mine: Vec<_> = work.iter().copied().skip(j).step_by(jobs).collect();
                scope.spawn(|| job(mine))
            })
            .collect();
        let mut all = Vec::new();
        for h in handles {
            all.extend(h.join().map_err(|_| ToolError::Peer("an evaluation job panicked".into()))??);
        }
        Ok::<_, ToolError>(all)
    });
    bar.finish_and_clear();
    outcomes
}

/// One row of the table: the episodes `picked`.
fn row(category: &'static str, split: Split, task: Primitive, picked: &[&Outcome]) -> Row {
    let ok: Vec<&Report> = picked.iter().filter_map(|o| o.2.as_ref().ok()).collect();
    let successes = ok.iter().filter(|r| r.result.success).count();
    let mean = |f: &dyn Fn(&Report) -> Option<f64>| {
        let v: Vec<f64> = ok.iter().filter_map(|r| f(r)).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    Row {
        category,
        split,
        task: task.name(),
        episodes: picked.len(),
        successes,
        success_rate: successes as f64 / picked.len().max(1) as f64,
        errors: picked.len() - ok.len(),
        second_views: ok.iter().filter(|r| r.decision.as_ref().is_some_and(|d| d.view.is_some())).count(),
        robot_aborts: ok.iter().filter(|r| r.result.robot_abort).count(),
        absrel_d1: mean(&|r| r.absrel_d1),
        absrel_d2: mean(&|r| r.absrel_d2),
    }
}

/// The table as text: one line per category and split, push and pull side by side.
pub fn format(t: &Table) -> String {
    let mut s = format!("policy: {:?}", t.policy);
    if let Some(m) = t.model {
        s += &format!(" (next view: {:?}, depth: {:?})", m.next_view, m.depth);
    }
    s += &format!("  [{:.0} s]\n", t.seconds);
    s += &format!(
        "{:<10} {:<7} {:<5} {:>8} {:>9} {:>7} {:>7} {:>7} {:>9} {:>9}\n",
        "category", "split", "task", "episodes", "success", "errors", "view 2", "aborts", "AbsRel1", "AbsRel2"
    );
    let f = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.3}"));
    for r in t.rows.iter().chain(&t.splits) {
        let split = match r.split {
            Split::Seen => "seen",
            Split::Unseen => "unseen",
        };
        s += &format!(
            "{:<10} {:<7} {:<5} {:>8} {:>9.3} {:>7} {:>7} {:>7} {:>9} {:>9}\n",
            r.category,
            split,
            r.task,
            r.episodes,
            r.success_rate,
            r.errors,
            r.second_views,
            r.robot_aborts,
            f(r.absrel_d1),
            f(r.absrel_d2)
        );
    }
    s
}
