//! Training data as the paper collects it (docs/DATA.md): per interaction a global
//! view with ground-truth depth and labels, intrinsics and camera pose, the contact
//! pixel and the action, its outcome, and a second view from one of the 9 candidate
//! cells around the contact point (or, with `next_view_from`, around the point a
//! weights file's prior lifts from D1, as at run time), with its pose.
//!
//! Actions are random (Where2Act's exploration) with a fraction drawn near the
//! oracle's (jittered contact and approach), so that successes are not too rare.

use crate::error::ToolError;
use crate::images;
use crate::model_policy::{pose, ModelPolicy};
use crate::records;
use imagemanip_hal::executor::Action;
use imagemanip_runtime::geometry::{candidates, normal_at, Candidate};
use imagemanip_runtime::input::Frame;
use imagemanip_sim::camera::Capture;
use imagemanip_sim::episode::{EpisodeResult, EpisodeSpec, SimEpisode};
use imagemanip_sim::policy;
use imagemanip_sim::scene::Rng;
use imagemanip_sim::{Category, Primitive};
use imagemanip_weights::PrimitiveWeights;
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The layout docs/DATA.md describes: one record per scene, its interactions inside.
pub const FORMAT: &str = "imagemanip-collect-v2";

#[derive(Clone, Debug)]
pub struct CollectConfig {
    pub out: PathBuf,
    pub episodes: u64,
    pub seed_base: u64,
    pub categories: Vec<Category>,
    /// Fraction of interactions near the oracle's action.
    pub oracle_mix: f64,
    pub jobs: usize,
    pub image: u32,
    /// Actions tried per scene, each from the state its views were taken in.
    pub interactions_per_scene: usize,
    /// The tasks scenes are set up for (push or pull at random when both).
    pub tasks: Vec<Primitive>,
    /// Weights (one file per primitive) whose global prior places the next view as the
    /// runtime does; without, it is placed around the first action's true contact point.
    pub next_view_from: Vec<PathBuf>,
}

fn row_major(t: &[f64; 16]) -> Vec<f64> {
    (0..16).map(|i| t[(i % 4) * 4 + i / 4]).collect()
}

fn camera(c: &Capture) -> Isometry3<f64> {
    // The simulator builds the pose from an isometry: it is rigid.
    imagemanip_hal::model::kinematics::from_column_major(&c.info.o_t_cam).expect("a rigid camera pose")
}

/// The pixel (row, col) where the world point `x` projects in view `c`.
fn project(c: &Capture, x: &Vector3<f64>) -> Option<(usize, usize)> {
    let k = c.info.intrinsics;
    let p = camera(c).inverse_transform_point(&Point3::from(*x));
    if p.z <= 1e-6 {
        return None;
    }
    let (u, v) = (k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy);
    let (w, h) = (c.info.width as f64, c.info.height as f64);
    ((0.0..w).contains(&u) && (0.0..h).contains(&v)).then_some((v as usize, u as usize))
}

/// Near the oracle: contact moved up to 2 cm along the face, approach tilted up to 20
/// degrees, fingers turned up to 30 degrees about it.
fn jittered(a: Action, rng: &mut Rng) -> Action {
    let mut r = || rng.random_range(-1.0..1.0);
    let up: Vector3<f64> = a.rotation.column(2).into();
    let t = Vector3::new(r(), r(), r());
    let contact = a.contact + (t - up * up.dot(&t)) * 0.02;
    let tilt = Rotation3::from_scaled_axis(Vector3::new(r(), r(), 0.0) * 20f64.to_radians());
    let spin = Rotation3::from_axis_angle(&Vector3::z_axis(), r() * 30f64.to_radians());
    Action { contact, rotation: a.rotation * tilt.matrix() * spin.matrix(), ..a }
}

/// The surface normal (world, toward the camera) at `pixel` of view 1's ground-truth
/// depth; without one, against the approach.
fn normal(view1: &Capture, action: &Action, pixel: Option<(usize, usize)>) -> Vector3<f64> {
    let (k, width, height) = (view1.info.intrinsics, view1.info.width as usize, view1.info.height as usize);
    pixel
        .and_then(|(v, u)| normal_at(&view1.depth, width, height, &k, v, u))
        .map(|n| camera(view1).rotation * n)
        .unwrap_or(-Vector3::from(action.rotation.column(2)))
}

/// The 9 cells around the first action's contact point and view 1's true normal there.
fn cells_around_contact(view1: &Capture, action: &Action, n1: &Vector3<f64>) -> Vec<Candidate> {
    let mut cands: Vec<Candidate> = Vec::new();
    let grid = imagemanip_weights::config::ViewGrid::default();
    let cam1 = camera(view1);
    candidates(&action.contact, n1, cam1.rotation.to_rotation_matrix().matrix(), &grid, &mut cands);
    cands
}

/// The 9 cells as the runtime places them: view 1 through the file's global prior (A1's
/// best pixel lifted with D1, the normal from D1). At run time view 2 is taken where D1
/// says the surface is, so what it sees tells how wrong D1 was; cells around the true
/// contact never show that. Returns the cells and what the prior saw.
fn cells_of_prior(
    model: &mut ModelPolicy,
    task: Primitive,
    view1: &Capture,
) -> Result<(Vec<Candidate>, Value), ToolError> {
    let w = view1.info.width as usize;
    let frame = Frame::new(&view1.rgb, w, view1.info.height as usize, 3 * w)?;
    let pipe = model.pipeline(task)?;
    let g = pipe.global_prior(&frame, &view1.info.intrinsics, &pose(view1)?)?;
    let (v, u) = g.p1;
    let seen = json!({"pixel": [v, u], "x1": g.x1.as_slice(), "n1": g.n1.as_slice(),
                      "depth_d1": g.x1_camera.z, "depth_true": view1.depth[v * w + u]});
    Ok((pipe.candidates().to_vec(), seen))
}

/// The next view: the first of `cands` the arm reaches, in a random order.
fn reach_one(e: &mut SimEpisode, cands: &[Candidate], rng: &mut Rng) -> Option<usize> {
    let mut order: Vec<usize> = (0..cands.len()).collect();
    for i in (1..order.len()).rev() {
        order.swap(i, rng.random_range(0..=i));
    }
    order.into_iter().find(|&i| {
        let c = cands[i];
        let pose = Isometry3::from_parts(
            Translation3::from(c.centre),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(c.rotation)),
        );
        e.move_camera(&pose).is_ok()
    })
}

/// One action on view 1: the oracle's jittered (a fraction `oracle_mix`) or a random
/// one (Where2Act's sampling: a pixel on the object, an approach from the hemisphere
/// above its surface). Returns it and whether it came from the oracle.
fn sample_action(
    e: &SimEpisode,
    view1: &Capture,
    task: Primitive,
    cfg: &CollectConfig,
    rng: &mut Rng,
) -> Result<(Action, bool), ToolError> {
    let from_oracle = rng.random_bool(cfg.oracle_mix);
    let action = if from_oracle {
        Some(jittered(policy::oracle(&e.world.borrow().truth(), task, false), rng))
    } else {
        policy::random(view1, task, false, rng)
    };
    match action {
        Some(a) => Ok((a, from_oracle)),
        None => Err(ToolError::Input(format!("seed {}: no object pixel in the global view", e.spec.seed))),
    }
}

/// One scene: the global view, the next view (around the first action's contact, or
/// where `model`'s prior puts it), then `interactions_per_scene` actions, each from the
/// state the views were taken in.
pub fn one(cfg: &CollectConfig, model: Option<&mut ModelPolicy>, index: u64) -> Result<Value, ToolError> {
    let seed = cfg.seed_base + index;
    // The salt spells a word; its grouping is the word's.
    #[allow(clippy::unusual_byte_groupings)]
    let mut rng = Rng::seed_from_u64(seed ^ 0xC011_EC7);
    let category = cfg.categories[rng.random_range(0..cfg.categories.len())];
    // Drawn even when one task is asked for, so that the draws after it stay the same.
    let drawn = if rng.random_bool(0.5) { Primitive::Push } else { Primitive::Pull };
    let task = if cfg.tasks.contains(&drawn) { drawn } else { cfg.tasks[0] };
    let spec = EpisodeSpec { task, category, seed, long: false, image: cfg.image };
    let mut e = SimEpisode::new(spec)?;
    let view1 = e.capture()?;
    let mut actions = vec![sample_action(&e, &view1, task, cfg, &mut rng)?];
    let pixel = project(&view1, &actions[0].0.contact);
    let n1 = normal(&view1, &actions[0].0, pixel);
    let (cands, prior) = match model {
        Some(m) => {
            let (c, seen) = cells_of_prior(m, task, &view1)?;
            (c, Some(seen))
        }
        None => (cells_around_contact(&view1, &actions[0].0, &n1), None),
    };
    let cell = reach_one(&mut e, &cands, &mut rng);
    let view2 = match cell {
        Some(_) => Some(e.capture()?),
        None => None,
    };
    for _ in 1..cfg.interactions_per_scene {
        actions.push(sample_action(&e, &view1, task, cfg, &mut rng)?);
    }
    let dir_name = format!("{index:06}");
    let dir = cfg.out.join(&dir_name);
    std::fs::create_dir_all(&dir).map_err(ToolError::at(&dir))?;
    images::write_capture(&dir, "view1", &view1)?;
    let rel = |f: &str| format!("{dir_name}/{f}");
    let view2_json = match (&view2, cell) {
        (Some(v2), Some(i)) => {
            images::write_capture(&dir, "view2", v2)?;
            json!({"cell": i, "azimuth": cands[i].azimuth, "altitude": cands[i].altitude,
                   "encoding": cands[i].encoding, "pose": row_major(&v2.info.o_t_cam),
                   "rgb": rel("view2.png"), "depth": rel("view2_depth.npy"), "labels": rel("view2_labels.npy")})
        }
        _ => Value::Null,
    };
    let start = e.snapshot();
    let mut interactions = Vec::with_capacity(actions.len());
    for (action, from_oracle) in &actions {
        e.restore(&start);
        let (_, result) = e.execute(action)?;
        let pixel = project(&view1, &action.contact);
        interactions.push(interaction(
            action,
            *from_oracle,
            pixel,
            &normal(&view1, action, pixel),
            view2.as_ref(),
            &result,
        ));
    }
    let k = view1.info.intrinsics;
    Ok(json!({
        "index": index, "seed": seed, "category": category.name(), "split": category.split(), "task": task.name(),
        "image": [view1.info.height, view1.info.width], "intrinsics": [k.fx, k.fy, k.cx, k.cy],
        "view1": {"pose": row_major(&view1.info.o_t_cam), "rgb": rel("view1.png"),
                  "depth": rel("view1_depth.npy"), "labels": rel("view1_labels.npy")},
        "view2": view2_json,
        "next_view_prior": prior,
        "interactions": interactions,
    }))
}

/// One interaction's record: where and how, and what came of it.
fn interaction(
    action: &Action,
    from_oracle: bool,
    pixel: Option<(usize, usize)>,
    n1: &Vector3<f64>,
    view2: Option<&Capture>,
    result: &EpisodeResult,
) -> Value {
    let rot = action.rotation;
    let column = |c: usize| rot.column(c).iter().copied().collect::<Vec<_>>();
    json!({
        "source": if from_oracle { "oracle-jittered" } else { "random" },
        "contact_pixel": pixel.map(|(v, u)| [v, u]),
        "view2_contact_pixel": view2.and_then(|v2| project(v2, &action.contact)).map(|(v, u)| [v, u]),
        "contact_point": action.contact.as_slice(), "normal": n1.as_slice(),
        "action": {"primitive": action.primitive.name(), "up": column(2), "forward": column(0),
                   "rotation_rows": (0..3).map(|r| rot.row(r).iter().copied().collect::<Vec<_>>()).collect::<Vec<_>>()},
        "outcome": {"success": result.success, "displacement": result.displacement, "contact": result.contact,
                    "steps": result.steps, "stop": result.stop},
    })
}

/// The files of `--next-view-from`, checked up front (every task served, the input the
/// image's size), so that no scene is skipped for them; none without.
fn prior_weights(cfg: &CollectConfig) -> Result<Option<Arc<PrimitiveWeights>>, ToolError> {
    if cfg.next_view_from.is_empty() {
        return Ok(None);
    }
    let w = PrimitiveWeights::load(&cfg.next_view_from)?;
    w.check_tasks(&cfg.tasks)?;
    let [h, wd] = w.input_hw();
    if [h, wd] != [cfg.image as usize; 2] {
        return Err(ToolError::Input(format!(
            "{}: input {h}x{wd}; the collection renders {s}x{s} (collect with --image {h})",
            w.describe(),
            s = cfg.image
        )));
    }
    Ok(Some(Arc::new(w)))
}

/// Collect `episodes` scenes into `out`, `jobs` at a time; returns what the whole
/// folder holds. Each finished scene's files are written whole first, then its record
/// is appended to `interactions.jsonl` and synced (write, flush, fsync), so a run
/// killed at any point keeps every finished scene; run again, it keeps the records
/// whose files check out and collects the rest.
pub fn run(cfg: &CollectConfig) -> Result<Tally, ToolError> {
    std::fs::create_dir_all(&cfg.out).map_err(ToolError::at(&cfg.out))?;
    let keys = [
        "format",
        "seed_base",
        "categories",
        "oracle_mix",
        "image",
        "interactions_per_scene",
        "tasks",
        "next_view_from_sha256",
    ];
    records::same_manifest(&cfg.out.join("manifest.json"), &manifest_json(cfg, 0)?, &keys)?;
    let weights = prior_weights(cfg)?;
    let path = cfg.out.join("interactions.jsonl");
    let kept = records::resume(&path, "collect", |v| record_problem(&cfg.out, cfg, v))?;
    // Said before the first record, so that a resumed run knows what it continues.
    manifest(&cfg.out.join("manifest.json"), cfg, kept.len())?;
    let mut tally = Tally { scenes: kept.len(), ..Tally::default() };
    kept.values().for_each(|v| tally.add(v));
    let todo: Vec<u64> = (0..cfg.episodes).filter(|i| !kept.contains_key(i)).collect();
    records::append_scenes(
        &path,
        &todo,
        cfg.jobs,
        "collect interactions",
        || weights.as_ref().map(|w| ModelPolicy::sharing(w.clone(), 1)).transpose(),
        |model, i| one(cfg, model.as_mut(), i),
        |v| {
            tally.scenes += 1;
            tally.add(v);
        },
    )?;
    Ok(tally)
}

/// What a collection folder holds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Tally {
    pub scenes: usize,
    pub interactions: usize,
    pub successes: usize,
}

impl Tally {
    fn add(&mut self, scene: &Value) {
        let all = scene["interactions"].as_array().map_or(&[][..], |a| a.as_slice());
        self.interactions += all.len();
        self.successes += all.iter().filter(|i| i["outcome"]["success"].as_bool() == Some(true)).count();
    }
}

/// Why a record cannot be kept: not of this collection, or its files missing or of
/// another size than it says.
fn record_problem(dir: &Path, cfg: &CollectConfig, v: &Value) -> Option<String> {
    let Some(index) = v["index"].as_u64() else { return Some("no index".into()) };
    if v["seed"].as_u64() != Some(cfg.seed_base + index) {
        return Some(format!("scene {index}: seed {} is not this collection's", v["seed"]));
    }
    let hw: Vec<u64> = v["image"].as_array().into_iter().flatten().filter_map(|x| x.as_u64()).collect();
    let [h, w] = hw[..] else { return Some(format!("scene {index}: image {}", v["image"])) };
    for view in ["view1", "view2"] {
        let rec = &v[view];
        if rec.is_null() && view == "view2" {
            continue;
        }
        let file = |k: &str| rec[k].as_str().map(|f| dir.join(f));
        match file("rgb").map(|p| image::image_dimensions(&p).map_err(ToolError::at(&p))) {
            Some(Ok(d)) if d == (w as u32, h as u32) => {}
            Some(Ok(d)) => return Some(format!("scene {index}: {view}.png is {d:?}, the record says {w}x{h}")),
            Some(Err(e)) => return Some(format!("scene {index}: {e}")),
            None => return Some(format!("scene {index}: no {view}.rgb")),
        }
        for (k, bytes) in [("depth", 4), ("labels", 1)] {
            let Some(p) = file(k) else { return Some(format!("scene {index}: no {view}.{k}")) };
            let len = std::fs::metadata(&p).map(|m| m.len()).unwrap_or(0);
            if len < h * w * bytes {
                return Some(format!("scene {index}: {} holds {len} bytes, under {h}x{w}", p.display()));
            }
        }
    }
    None
}

fn manifest_json(cfg: &CollectConfig, written: usize) -> Result<Value, ToolError> {
    // Null without, as in folders collected before the option.
    let files = &cfg.next_view_from;
    let (from, sha) = if files.is_empty() {
        (Value::Null, Value::Null)
    } else {
        let sha = files.iter().map(|p| records::sha256_of(p)).collect::<Result<Vec<_>, _>>()?;
        (json!(files.iter().map(|p| p.display().to_string()).collect::<Vec<_>>()), json!(sha))
    };
    Ok(json!({"format": FORMAT, "episodes": written, "seed_base": cfg.seed_base,
              "categories": cfg.categories.iter().map(|c| c.name()).collect::<Vec<_>>(),
              "oracle_mix": cfg.oracle_mix, "image": cfg.image, "interactions_per_scene": cfg.interactions_per_scene,
              "tasks": cfg.tasks.iter().map(|t| t.name()).collect::<Vec<_>>(),
              "next_view_from": from, "next_view_from_sha256": sha}))
}

pub fn manifest(path: &Path, cfg: &CollectConfig, written: usize) -> Result<(), ToolError> {
    let m = manifest_json(cfg, written)?;
    imagemanip_weights::atomic::write(path, serde_json::to_string_pretty(&m).unwrap().as_bytes())
        .map_err(ToolError::at(path))
}
