//! The view scorer's training data (docs/DATA.md, "View outcomes"): per scene, view 1
//! and its prior through a weights file, then the episode finished once per next view
//! (the 9 candidates and none) from the state view 1 was taken in. A record holds the
//! scorer's input and what each next view gave the robot: the label a next view earns
//! is the episode it leads to.

use crate::error::ToolError;
use crate::model_policy::ModelPolicy;
use crate::records;
use crate::run::every_next_view;
use imagemanip_sim::episode::EpisodeSpec;
use imagemanip_sim::scene::Rng;
use imagemanip_sim::{Category, Primitive};
use imagemanip_weights::PrimitiveWeights;
use rand::{RngExt, SeedableRng};
use serde_json::json;
use std::path::PathBuf;
use std::sync::Arc;

pub const FORMAT: &str = "imagemanip-view-outcomes-v1";

#[derive(Clone, Debug)]
pub struct ViewOutcomesConfig {
    pub out: PathBuf,
    pub scenes: u64,
    pub seed_base: u64,
    pub categories: Vec<Category>,
    pub task: Primitive,
    pub long: bool,
    pub jobs: usize,
    /// The file whose features the records hold (its SHA-256 is in the manifest).
    pub weights: PathBuf,
}

/// One scene: its category drawn from the seed, the scorer's input, every next view's
/// outcome.
pub fn one(cfg: &ViewOutcomesConfig, model: &mut ModelPolicy, index: u64) -> Result<serde_json::Value, ToolError> {
    let seed = cfg.seed_base + index;
    let mut rng = Rng::seed_from_u64(seed ^ 0x71E3_5C0E);
    let category = cfg.categories[rng.random_range(0..cfg.categories.len())];
    let spec = EpisodeSpec { task: cfg.task, category, seed, long: cfg.long, image: model.size };
    let all = every_next_view(spec, model.pipeline(cfg.task)?)?;
    // Rows differ only in the candidate's encoding (the last 8): the rest once.
    let shared = all.width - 8;
    let cells: Vec<_> = all
        .outcomes
        .iter()
        .map(|o| {
            let encoding = o.candidate.map(|i| &all.scorer_input[i * all.width + shared..(i + 1) * all.width]);
            let score = o.candidate.map(|i| all.scores[i]);
            json!({"encoding": encoding, "score": score, "outcome": o})
        })
        .collect();
    Ok(json!({
        "index": index, "seed": seed, "category": category.name(), "split": category.split(),
        "task": cfg.task.name(), "long": cfg.long, "absrel_d1": all.absrel_d1,
        "features": &all.scorer_input[..shared], "next_views": cells,
    }))
}

/// What the folder holds after the run: scenes, and scenes where some next view
/// succeeded and some failed (the ones a scorer can learn from).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Tally {
    pub scenes: usize,
    pub mixed: usize,
}

impl Tally {
    fn add(&mut self, v: &serde_json::Value) {
        self.scenes += 1;
        let all = v["next_views"].as_array().map_or(&[][..], |a| a.as_slice());
        let ok: Vec<bool> = all.iter().map(|c| c["outcome"]["success"].as_bool() == Some(true)).collect();
        self.mixed += (ok.iter().any(|&s| s) && !ok.iter().all(|&s| s)) as usize;
    }
}

/// Scenes `0..scenes` into `out/outcomes.jsonl`, `jobs` at a time; a folder holding an
/// earlier run of the same configuration is resumed (its complete records kept).
pub fn run(cfg: &ViewOutcomesConfig, weights: Arc<PrimitiveWeights>) -> Result<Tally, ToolError> {
    std::fs::create_dir_all(&cfg.out).map_err(ToolError::at(&cfg.out))?;
    let manifest = manifest_json(cfg)?;
    let manifest_path = cfg.out.join("manifest.json");
    let keys = ["format", "seed_base", "categories", "task", "long", "weights_sha256"];
    records::same_manifest(&manifest_path, &manifest, &keys)?;
    imagemanip_weights::atomic::write(&manifest_path, serde_json::to_string_pretty(&manifest).unwrap().as_bytes())
        .map_err(ToolError::at(&manifest_path))?;
    let path = cfg.out.join("outcomes.jsonl");
    let this_run = |v: &serde_json::Value| {
        let index = v["index"].as_u64()?;
        (v["seed"].as_u64() != Some(cfg.seed_base + index))
            .then(|| format!("scene {index}: seed {} is not this run's", v["seed"]))
    };
    let kept = records::resume(&path, "view-outcomes", this_run)?;
    let mut tally = Tally::default();
    kept.values().for_each(|v| tally.add(v));
    let todo: Vec<u64> = (0..cfg.scenes).filter(|i| !kept.contains_key(i)).collect();
    let job_state = || ModelPolicy::sharing(weights.clone(), 1);
    let one_scene = |model: &mut ModelPolicy, i| one(cfg, model, i);
    records::append_scenes(&path, &todo, cfg.jobs, "view outcomes", job_state, one_scene, |v| tally.add(v))?;
    Ok(tally)
}

fn manifest_json(cfg: &ViewOutcomesConfig) -> Result<serde_json::Value, ToolError> {
    let sha = records::sha256_of(&cfg.weights)?;
    Ok(json!({"format": FORMAT, "seed_base": cfg.seed_base, "scenes": cfg.scenes,
              "categories": cfg.categories.iter().map(|c| c.name()).collect::<Vec<_>>(),
              "task": cfg.task.name(), "long": cfg.long,
              "weights": cfg.weights.display().to_string(), "weights_sha256": sha}))
}
