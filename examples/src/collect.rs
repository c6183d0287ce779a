//! Training data as the paper collects it (docs/DATA.md): per interaction a global
//! view with ground-truth depth and labels, intrinsics and camera pose, the contact
//! pixel and the action, its outcome, and a second view from one of the 9 candidate
//! cells around the contact point, with its pose.
//!
//! Actions are random (Where2Act's exploration) with a fraction drawn near the
//! oracle's (jittered contact and approach), so that successes are not too rare.

use crate::images;
use imagemanip_hal::executor::Action;
use imagemanip_runtime::geometry::{candidates, normal_at, Candidate, Intrinsics};
use imagemanip_sim::camera::Capture;
use imagemanip_sim::episode::{Episode, EpisodeSpec};
use imagemanip_sim::policy;
use imagemanip_sim::scene::Rng;
use imagemanip_sim::{Category, Task};
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use serde_json::json;
use std::path::{Path, PathBuf};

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
    ((0.0..k.width as f64).contains(&u) && (0.0..k.height as f64).contains(&v)).then(|| (v as usize, u as usize))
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

pub fn one(cfg: &CollectConfig, index: u64) -> Result<serde_json::Value, String> {
    let seed = cfg.seed_base + index;
    let mut rng = Rng::seed_from_u64(seed ^ 0xC011_EC7);
    let category = cfg.categories[rng.random_range(0..cfg.categories.len())];
    let task = if rng.random_bool(0.5) { Task::Push } else { Task::Pull };
    let spec = EpisodeSpec { task, category, seed, long: false, image: cfg.image };
    let mut e = Episode::new(spec).map_err(|e| e.to_string())?;
    let view1 = e.capture().map_err(|e| e.to_string())?;
    let from_oracle = rng.random_bool(cfg.oracle_mix);
    let action = if from_oracle {
        Some(jittered(policy::oracle(&e.world.borrow().truth(), task, false), &mut rng))
    } else {
        policy::random(&view1, task, false, &mut rng)
    };
    let Some(action) = action else { return Err(format!("seed {seed}: no object pixel in the global view")) };
    let pixel = project(&view1, &action.contact);
    // The next view: one of the 9 cells around the contact point (as the runtime
    // builds them), the first reachable in a random order.
    let k = view1.info.intrinsics;
    let kr = Intrinsics { fx: k.fx, fy: k.fy, cx: k.cx, cy: k.cy };
    let cam1 = camera(&view1);
    let n1 = pixel
        .and_then(|(v, u)| normal_at(&view1.depth, k.width as usize, k.height as usize, &kr, v, u))
        .map(|n| cam1.rotation * n)
        .unwrap_or(-Vector3::from(action.rotation.column(2)));
    let mut cands: Vec<Candidate> = Vec::new();
    let grid = imagemanip_weights::config::ViewGrid::default();
    candidates(&action.contact, &n1, cam1.rotation.to_rotation_matrix().matrix(), &grid, &mut cands);
    let mut order: Vec<usize> = (0..cands.len()).collect();
    for i in (1..order.len()).rev() {
        order.swap(i, rng.random_range(0..=i));
    }
    let mut cell = None;
    for &i in &order {
        let c = cands[i];
        let pose = Isometry3::from_parts(
            Translation3::from(c.centre),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(c.rotation)),
        );
        if e.move_camera(&pose).is_ok() {
            cell = Some(i);
            break;
        }
    }
    let view2 = match cell {
        Some(_) => Some(e.capture().map_err(|e| e.to_string())?),
        None => None,
    };
    let (_, result) = e.execute(&action).map_err(|e| e.to_string())?;
    let dir_name = format!("{index:06}");
    let dir = cfg.out.join(&dir_name);
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    images::write_capture(&dir, "view1", &view1)?;
    let rel = |f: &str| format!("{dir_name}/{f}");
    let view2_json = match (&view2, cell) {
        (Some(v2), Some(i)) => {
            images::write_capture(&dir, "view2", v2)?;
            json!({"cell": i, "azimuth": cands[i].azimuth, "altitude": cands[i].altitude,
                   "encoding": cands[i].encoding, "pose": row_major(&v2.info.o_t_cam),
                   "rgb": rel("view2.png"), "depth": rel("view2_depth.npy"), "labels": rel("view2_labels.npy"),
                   "contact_pixel": project(v2, &action.contact).map(|(v, u)| [v, u])})
        }
        _ => serde_json::Value::Null,
    };
    let rot = action.rotation;
    Ok(json!({
        "index": index, "seed": seed, "category": category.name(), "split": category.split(), "task": task.name(),
        "source": if from_oracle { "oracle-jittered" } else { "random" },
        "image": [k.height, k.width], "intrinsics": [k.fx, k.fy, k.cx, k.cy],
        "view1": {"pose": row_major(&view1.info.o_t_cam), "rgb": rel("view1.png"),
                  "depth": rel("view1_depth.npy"), "labels": rel("view1_labels.npy")},
        "contact_pixel": pixel.map(|(v, u)| [v, u]),
        "contact_point": action.contact.as_slice(), "normal": n1.as_slice(),
        "action": {"primitive": task.name(), "up": rot.column(2).iter().copied().collect::<Vec<_>>(),
                   "forward": rot.column(0).iter().copied().collect::<Vec<_>>(),
                   "rotation_rows": (0..3).map(|r| rot.row(r).iter().copied().collect::<Vec<_>>()).collect::<Vec<_>>()},
        "view2": view2_json,
        "outcome": {"success": result.success, "displacement": result.displacement, "contact": result.contact,
                    "steps": result.steps, "stop": result.stop},
    }))
}

/// Collect `episodes` interactions into `out`, `jobs` at a time; returns (written, successes).
pub fn run(cfg: &CollectConfig) -> Result<(usize, usize), String> {
    std::fs::create_dir_all(&cfg.out).map_err(|e| format!("{}: {e}", cfg.out.display()))?;
    let jobs = cfg.jobs.max(1) as u64;
    let lines: Vec<(u64, Result<serde_json::Value, String>)> = std::thread::scope(|s| {
        let hs: Vec<_> = (0..jobs)
            .map(|j| {
                s.spawn(move || (j..cfg.episodes).step_by(jobs as usize).map(|i| (i, one(cfg, i))).collect::<Vec<_>>())
            })
            .collect();
        let mut all: Vec<_> = hs.into_iter().flat_map(|h| h.join().expect("collect job")).collect();
        all.sort_by_key(|x| x.0);
        all
    });
    let path = cfg.out.join("interactions.jsonl");
    let (mut n, mut ok) = (0, 0);
    let mut text = String::new();
    for (i, l) in lines {
        match l {
            Ok(v) => {
                ok += v["outcome"]["success"].as_bool().unwrap_or(false) as usize;
                text.push_str(&v.to_string());
                text.push('\n');
                n += 1;
            }
            Err(e) => eprintln!("warning: interaction {i} skipped: {e}"),
        }
    }
    // Replaced whole (not truncated first), and a full disk is an error.
    imagemanip_weights::atomic::write(&path, text.as_bytes()).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok((n, ok))
}

pub fn manifest(path: &Path, cfg: &CollectConfig, written: usize) -> Result<(), String> {
    let m = json!({"format": "imagemanip-collect-v1", "episodes": written, "seed_base": cfg.seed_base,
                   "categories": cfg.categories.iter().map(|c| c.name()).collect::<Vec<_>>(),
                   "oracle_mix": cfg.oracle_mix, "image": cfg.image});
    imagemanip_weights::atomic::write(path, serde_json::to_string_pretty(&m).unwrap().as_bytes())
        .map_err(|e| format!("{}: {e}", path.display()))
}
