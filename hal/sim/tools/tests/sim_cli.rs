//! imagemanip-sim's commands as a user runs them: outputs, files, and refusals.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The simulator with the convolution algorithm fixed: these tests compare runs of
/// separate processes to the bit, and auto's load-time timing may choose Winograd in
/// one and direct in the other where the two are within the timing noise (their
/// results then differ by rounding). Auto itself is the kernels' and runtime's tests'.
fn sim() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_imagemanip-sim"));
    c.env("IMAGEMANIP_CONV", "direct-f16");
    c
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("imagemanip-sim-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn json_of(out: &std::process::Output) -> serde_json::Value {
    assert!(out.status.success(), "failed: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.lines().last().expect("a line")).unwrap_or_else(|e| panic!("{e}: {text}"))
}

#[test]
fn an_oracle_episode_prints_its_outcome_and_writes_its_views() {
    let out = tmp("episode");
    let o = sim()
        .args(["episode", "--task", "pull", "--category", "drawer", "--seed", "3", "--policy", "oracle", "--json"])
        .args(["--image", "96", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let v = json_of(&o);
    assert_eq!(v["success"], true, "{v}");
    assert!(v["displacement"].as_f64().unwrap() > 0.01);
    assert_eq!(v["contact"], true);
    assert!(v["steps"].as_u64().unwrap() > 1000);
    for f in ["view1.png", "labels1.png"] {
        let img = image::open(out.join(f)).unwrap();
        assert_eq!((img.width(), img.height()), (96, 96));
    }
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn the_model_policy_runs_the_pipeline_and_measures_depth() {
    let out = tmp("model");
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../weights/fixtures/small.safetensors");
    let o = sim()
        .args(["episode", "--task", "push", "--category", "door", "--seed", "1", "--policy", "model"])
        .arg("--weights")
        .arg(&weights)
        .args(["--threads", "1", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let v = json_of(&o);
    // Untrained weights: the outcome is whatever it is, but every stage ran.
    for k in ["absrel_d1", "absrel_d2"] {
        let a = v[k].as_f64().unwrap_or_else(|| panic!("{k} missing: {v}"));
        assert!(a.is_finite() && a >= 0.0, "{k} {a}");
    }
    assert!(v["ms"]["capture_to_prior"].as_f64().unwrap() > 0.0 && v["ms"]["refine_act"].as_f64().unwrap() > 0.0);
    // This seed's second view is reachable; the approach still starts from the global view.
    assert!(v["view"].as_u64().is_some(), "{v}");
    assert!(v["ms"]["retreat"].as_f64().unwrap() > 0.0 && v.get("retreat_error").is_none(), "{v}");
    assert!(v["approach_offset_m"].as_f64().unwrap() < 0.01, "{v}");
    for f in ["view1.png", "d1.png", "a1.png", "view2.png", "d2.png", "a2.png"] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    let _ = std::fs::remove_dir_all(&out);
}

/// A random file at 64x64 for `primitive` ("both": no key), made by `imagemanip weights init`.
fn weights_for(dir: &Path, primitive: &str, seed: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let config = dir.join(format!("{primitive}.json"));
    let key = if primitive == "both" { String::new() } else { format!(r#", "primitive": "{primitive}""#) };
    let json = format!(r#"{{"input_hw": [64, 64], "decoder_channels": [32, 16, 16, 8, 8]{key}}}"#);
    std::fs::write(&config, json).unwrap();
    let out = dir.join(format!("{primitive}.safetensors"));
    let exe = imagemanip_sim_tools::processes::binary("imagemanip").unwrap();
    let o = Command::new(exe)
        .args(["weights", "init", "--seed", seed, "--config"])
        .arg(&config)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    out
}

/// One file per primitive: each task runs on its own file, and a task no file serves
/// is refused by name before any episode runs.
#[test]
fn the_model_policy_takes_one_weights_file_per_primitive() {
    let dir = tmp("primitives");
    let (push, pull) = (weights_for(&dir, "push", "1"), weights_for(&dir, "pull", "2"));
    let episode = |files: &[&PathBuf]| {
        let mut c = sim();
        c.args([
            "episode",
            "--task",
            "pull",
            "--category",
            "drawer",
            "--seed",
            "3",
            "--policy",
            "model",
            "--image",
            "64",
        ]);
        for f in files {
            c.arg("--weights").arg(f);
        }
        let o = c.args(["--next-view", "none", "--threads", "1", "--out"]).arg(dir.join("out")).output().unwrap();
        let v = json_of(&o);
        ["p1", "pixel", "point", "score", "up"].map(|k| v[k].clone())
    };
    // The pull episode decides the same with the pull file alone as with both.
    let (alone, both) = (episode(&[&pull]), episode(&[&push, &pull]));
    assert!(alone.iter().all(|v| !v.is_null()), "{alone:?}");
    assert_eq!(alone, both);
    // Not as the push file's networks (the same seed, for both tasks) decide it.
    let push_networks = weights_for(&dir, "both", "1");
    assert_ne!(alone, episode(&[&push_networks]), "the two random files decided alike");
    let o = sim()
        .args(["eval", "--policy", "model", "--episodes", "1", "--tasks", "push,pull", "--weights"])
        .arg(&push)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("no weights file serves the pull task") && err.contains("push.safetensors (push)"), "{err}");
    assert!(!err.contains("eval episodes"), "refused after starting: {err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_ground_truth_depth_ablation_replaces_d1_and_d2() {
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../weights/fixtures/small.safetensors");
    let run = |depth: &str| {
        let out = tmp(&format!("depth-{depth}"));
        let o = sim()
            .args(["episode", "--task", "push", "--category", "drawer", "--seed", "2", "--policy", "model"])
            .arg("--weights")
            .arg(&weights)
            .args(["--next-view", "none", "--depth", depth, "--threads", "1", "--out"])
            .arg(&out)
            .output()
            .unwrap();
        let _ = std::fs::remove_dir_all(&out);
        json_of(&o)
    };
    let (net, truth) = (run("network"), run("truth"));
    // The maps the geometry used are the simulator's: no error against it at all.
    assert_eq!(truth["absrel_d1"].as_f64(), Some(0.0), "{truth}");
    assert_eq!(truth["absrel_d2"].as_f64(), Some(0.0), "{truth}");
    assert!(net["absrel_d1"].as_f64().unwrap() > 0.01, "the network's depth is not the truth: {net}");
    assert!(net["view"].is_null() && truth["view"].is_null(), "no next view was asked for");
    assert_eq!(net["ms"]["retreat"].as_f64(), Some(0.0), "the camera never left the global view: {net}");
}

#[test]
fn collect_output_loads_in_python_with_numpy_alone() {
    let out = tmp("collect");
    let o = sim()
        .args(["collect", "--episodes", "3", "--image", "64", "--interactions-per-scene", "4", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let v = json_of(&o);
    assert_eq!((v["scenes"].as_u64(), v["interactions"].as_u64()), (Some(3), Some(12)), "{v}");
    let py = std::env::var_os("IMAGEMANIP_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../.venv/bin/python"));
    let check = r#"
import sys, numpy as np
from imagemanip_ref import data
m, recs = data.load(sys.argv[1])
assert m["episodes"] == 3 and len(recs) == 3 and m["interactions_per_scene"] == 4, m
for r in recs:
    assert len(r["interactions"]) == 4 and r["task"] in ("push", "pull")
    v = r["view1_arrays"]
    assert v["rgb"].shape == (64, 64, 3) and v["rgb"].dtype == np.uint8
    assert v["depth"].shape == (64, 64) and v["depth"].dtype == np.float32
    assert (v["depth"] > 0).mean() > 0.9, "depth mostly empty"
    assert v["labels"].max() >= 2, "no part pixel labelled"
    R = v["pose"][:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.allclose(v["pose"][3], [0, 0, 0, 1])
    fx, fy, cx, cy = r["intrinsics"]
    for i in r["interactions"]:
        assert i["action"]["primitive"] == r["task"]
        if i["contact_pixel"] is not None:
            # The contact point projects to the recorded pixel.
            row, col = i["contact_pixel"]
            X = np.linalg.inv(v["pose"]) @ np.append(i["contact_point"], 1.0)
            assert int(fx * X[0] / X[2] + cx) == col and int(fy * X[1] / X[2] + cy) == row, (row, col, X)
        up = np.asarray(i["action"]["up"])
        assert abs(np.linalg.norm(up) - 1) < 1e-9
        assert i["outcome"]["success"] in (True, False)
    # Different actions from the same views.
    assert len({tuple(i["contact_point"]) for i in r["interactions"]}) == 4
print("ok")
"#;
    let o = Command::new(&py)
        .current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../weights/python"))
        .args(["-c", check])
        .arg(&out)
        .output()
        .unwrap_or_else(|e| panic!("{} (run ./scripts/test.sh, which sets up .venv): {e}", py.display()));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let _ = std::fs::remove_dir_all(&out);
}

/// Collection's next view looks at the first action's true contact point, or with
/// `--next-view-from` at the point the file's prior lifts from D1, as the runtime's
/// (the grid's cells are 0.40 m from the point they look at).
#[test]
fn collect_places_the_next_view_around_the_contact_or_where_the_prior_puts_it() {
    let dir = tmp("collect-prior");
    let push = weights_for(&dir, "push", "1");
    let collect = |out: &Path, extra: &[&std::ffi::OsStr]| {
        let mut c = sim();
        c.args(["collect", "--episodes", "4", "--image", "64", "--interactions-per-scene", "2", "--tasks", "push"]);
        c.args(extra).arg("--out").arg(out).output().unwrap()
    };
    let records = |out: &Path| -> Vec<serde_json::Value> {
        let text = std::fs::read_to_string(out.join("interactions.jsonl")).unwrap();
        text.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
    };
    let v3 = |v: &serde_json::Value| -> [f64; 3] { [0, 1, 2].map(|i| v[i].as_f64().unwrap()) };
    // The camera's distance from `x` and x's distance from its optical axis.
    let looks_at = |pose: &serde_json::Value, x: [f64; 3]| -> (f64, f64) {
        let m: Vec<f64> = pose.as_array().unwrap().iter().map(|a| a.as_f64().unwrap()).collect();
        let (c, z) = ([m[3], m[7], m[11]], [m[2], m[6], m[10]]);
        let d: Vec<f64> = (0..3).map(|i| x[i] - c[i]).collect();
        let along: f64 = (0..3).map(|i| d[i] * z[i]).sum();
        let off = (0..3).map(|i| (d[i] - along * z[i]).powi(2)).sum::<f64>().sqrt();
        ((0..3).map(|i| d[i] * d[i]).sum::<f64>().sqrt(), off)
    };
    let (truth, prior) = (dir.join("truth"), dir.join("prior"));
    json_of(&collect(&truth, &[]));
    json_of(&collect(&prior, &["--next-view-from".as_ref(), push.as_os_str()]));
    let (mut reached, mut d1_not_truth) = (0, false);
    for (out, from_prior) in [(&truth, false), (&prior, true)] {
        for r in records(out) {
            assert_eq!(r["next_view_prior"].is_null(), !from_prior, "{r}");
            let Some(pose) = r.get("view2").filter(|v| !v.is_null()).map(|v| &v["pose"]) else { continue };
            let x =
                if from_prior { v3(&r["next_view_prior"]["x1"]) } else { v3(&r["interactions"][0]["contact_point"]) };
            let (dist, off) = looks_at(pose, x);
            assert!((dist - 0.40).abs() < 0.01 && off < 0.01, "scene {}: {dist} m away, {off} m off axis", r["index"]);
            if from_prior {
                let p = &r["next_view_prior"];
                d1_not_truth |= (p["depth_d1"].as_f64().unwrap() - p["depth_true"].as_f64().unwrap()).abs() > 0.01;
            }
            reached += 1;
        }
    }
    assert!(reached >= 4 && d1_not_truth, "{reached} next views reached; D1 at p1 the truth everywhere");
    // A folder of one placement is not resumed with the other, and the file's size is the image's.
    let err = |o: std::process::Output| (o.status.code(), String::from_utf8_lossy(&o.stderr).into_owned());
    let (code, msg) = err(collect(&prior, &[]));
    assert!(code == Some(2) && msg.contains("next_view_from_sha256"), "{code:?} {msg}");
    let mut c = sim();
    c.args(["collect", "--episodes", "1", "--image", "96", "--tasks", "push", "--next-view-from"]).arg(&push);
    let (code, msg) = err(c.arg("--out").arg(dir.join("96")).output().unwrap());
    assert!(code == Some(2) && msg.contains("collect with --image 64"), "{code:?} {msg}");
    let mut c = sim();
    c.args(["collect", "--episodes", "1", "--image", "64", "--tasks", "push,pull", "--next-view-from"]).arg(&push);
    let (code, msg) = err(c.arg("--out").arg(dir.join("pull")).output().unwrap());
    assert!(code == Some(2) && msg.contains("no weights file serves the pull task"), "{code:?} {msg}");
    assert!(!dir.join("pull/interactions.jsonl").exists(), "refused before any scene");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn eval_prints_a_row_per_category_and_task_and_one_per_split() {
    let o = sim()
        .args(["eval", "--policy", "random", "--episodes", "2", "--categories", "door,oven", "--tasks", "push"])
        .args(["--image", "64", "--json"])
        .output()
        .unwrap();
    let v = json_of(&o);
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0]["category"], "door");
    assert_eq!(rows[0]["split"], "seen");
    assert_eq!(rows[1]["split"], "unseen");
    assert_eq!(rows[0]["episodes"], 2);
    // The random policy never takes a second view; aborts are counted, at most one per episode.
    for r in rows {
        assert_eq!(r["second_views"], 0, "{r}");
        assert!(r["robot_aborts"].as_u64().unwrap() <= 2, "{r}");
    }
    assert_eq!(v["splits"].as_array().unwrap().len(), 2);
}

#[test]
fn bench_reports_render_and_physics_figures() {
    let o = sim().args(["bench", "--frames", "10", "--episodes", "1", "--image", "64"]).output().unwrap();
    let v = json_of(&o);
    assert!(v["render_rgb_depth_ms"]["p50"].as_f64().unwrap() > 0.0);
    assert!(v["physics"]["real_time_factor"].as_f64().unwrap() > 0.0);
    assert_eq!(v["physics"]["oracle_successes"], 1);
}

#[test]
fn bad_arguments_are_refused_with_a_reason() {
    let cases: [(&[&str], &str); 4] = [
        (&["episode", "--task", "pull", "--category", "sofa"], "unknown category 'sofa'"),
        (&["episode", "--task", "twist", "--category", "door"], "unknown task 'twist'"),
        (&["episode", "--task", "pull", "--category", "door", "--policy", "model"], "needs --weights"),
        (&["collect", "--out", "/tmp/x", "--episodes", "1", "--oracle-mix", "1.5"], "--oracle-mix 1.5 outside"),
    ];
    for (args, why) in cases {
        let o = sim().args(args).output().unwrap();
        assert!(!o.status.success(), "{args:?} succeeded");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(why), "{args:?}: {err}");
    }
}

/// Counts of zero, durations of inf, rates of NaN, prefixes that name nothing: each
/// command line refuses them with exit 2 and the argument's name, never a panic.
#[test]
fn extreme_values_are_refused_by_name_with_exit_2() {
    let cases: &[(&str, &[&str], &str)] = &[
        ("imagemanip-sim", &["bench", "--frames", "0"], "--frames"),
        ("imagemanip-sim", &["eval", "--jobs", "0"], "--jobs"),
        ("imagemanip-sim", &["eval", "--episodes", "0"], "--episodes"),
        ("imagemanip-sim", &["collect", "--out", "/tmp/x", "--episodes", "0"], "--episodes"),
        ("imagemanip-sim", &["episode", "--task", "push", "--category", "door", "--threads", "0"], "--threads"),
        ("imagemanip-sim", &["serve", "--frame-hz", "nan"], "--frame-hz"),
        ("imagemanip-sim", &["serve", "--prefix", ""], "--prefix"),
        ("imagemanip-sim", &["fci-bench", "--seconds", "0"], "--seconds"),
        ("imagemanip-sim", &["serve", "--fci", "127.0.9.1", "--walls", "0,0,0,1,1"], "--walls"),
        ("imagemanip-sim", &["serve", "--fci", "127.0.9.1", "--walls", "0,0,0,1,-1,1"], "--walls"),
        ("imagemanip-sim", &["serve", "--fci", "127.0.9.1", "--walls=-1,-1,0,1,1,nan"], "--walls"),
        ("imagemanip", &["bench", "--runs", "0"], "--runs"),
        ("imagemanip", &["bench", "--threads", "0"], "--threads"),
        ("imagemanip", &["run", "--episodes", "0"], "--episodes"),
        ("imagemanip", &["run", "--task", "shove"], "--task"),
        ("imagemanip", &["run", "--prefix", "a/b"], "--prefix"),
        ("imagemanip", &["infer", "--max-depth=-1"], "--max-depth"),
        ("imagemanip-arm", &["--prefix", ""], "--prefix"),
        ("imagemanip-camera", &["--prefix", "x".repeat(65).leak()], "--prefix"),
        ("control-bench", &["--seconds", "inf"], "--seconds"),
        ("kernel-bench", &["--rounds", "0"], "--rounds"),
        ("kernel-bench", &["--nb", "0"], "--nb"),
        ("kernel-bench", &["--res", "100"], "--res"),
        ("link-bench", &["--seconds", "nan"], "--seconds"),
    ];
    for (bin, args, name) in cases {
        let exe = imagemanip_sim_tools::processes::binary(bin).unwrap();
        let o = std::process::Command::new(exe).args(*args).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{bin} {args:?}: {err}");
        assert!(err.contains(name) && !err.contains("panicked"), "{bin} {args:?}: {err}");
    }
}

/// On a terminal, long work shows a bar with its rate and time left; piped, there is
/// none, and `--json` output is one JSON document.
#[test]
fn long_work_shows_progress_on_a_terminal_and_keeps_json_pure_elsewhere() {
    let args = ["eval", "--policy", "random", "--episodes", "3", "--categories", "door", "--tasks", "push"];
    let args = [&args[..], &["--image", "64", "--jobs", "1", "--json"]].concat();
    // `script` runs the command on a pseudo-terminal (stdout and stderr both go to it).
    let line = format!("{} {}", env!("CARGO_BIN_EXE_imagemanip-sim"), args.join(" "));
    let o = Command::new("script").args(["-qec", &line, "/dev/null"]).output().unwrap();
    let tty = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{tty}");
    assert!(tty.contains("eval episodes") && tty.contains("ETA"), "no progress on a terminal: {tty}");
    let o = sim().args(&args).output().unwrap();
    assert!(o.status.success());
    assert!(!String::from_utf8_lossy(&o.stderr).contains("ETA"), "a bar on a pipe");
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("stdout is one JSON document");
    assert_eq!(v["rows"][0]["episodes"], 3);
}

/// The view scorer's data: each next view's episode from the restored state is the
/// episode a fresh run with that next view gives, and a rerun resumes its folder, with
/// the same weights only.
#[test]
fn view_outcomes_finish_the_episode_once_per_next_view_as_a_fresh_episode_would() {
    let dir = tmp("view-outcomes");
    // Trained networks: a random file's depth sends every candidate out of reach.
    let trained = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../weights/trained");
    let (pull, other) =
        (trained.join("imagemanip-v1-128-pull.safetensors"), trained.join("imagemanip-v1-128.safetensors"));
    let out = dir.join("views");
    let run = |scenes: &str, w: &Path| {
        sim()
            .args(["view-outcomes", "--task", "pull", "--scenes", scenes, "--jobs", "1", "--out"])
            .arg(&out)
            .arg("--weights")
            .arg(w)
            .output()
            .unwrap()
    };
    assert_eq!(json_of(&run("1", &pull))["scenes"], 1);
    let text = std::fs::read_to_string(out.join("outcomes.jsonl")).unwrap();
    let r: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    let views = r["next_views"].as_array().unwrap();
    assert_eq!(views.len(), 10, "{r}");
    assert_eq!(r["features"].as_array().unwrap().len(), 512 + 16, "s32 mean and P1 at p1 (F = 16)");
    let fresh = |next: &str| {
        let o = sim()
            .args(["episode", "--task", "pull", "--policy", "model", "--threads", "1"])
            .args(["--category", r["category"].as_str().unwrap(), "--seed", &r["seed"].to_string()])
            .args(["--next-view", next, "--out"])
            .arg(dir.join("fresh"))
            .arg("--weights")
            .arg(&pull)
            .output()
            .unwrap();
        json_of(&o)
    };
    let same = |a: &serde_json::Value, b: &serde_json::Value| {
        for k in ["success", "displacement", "steps", "stop", "robot_abort"] {
            assert_eq!(a[k], b[k], "{k}: {a} against {b}");
        }
    };
    same(&fresh("none"), &views[9]["outcome"]);
    assert!(views[9]["outcome"]["candidate"].is_null() && views[9]["score"].is_null());
    let selected = fresh("selected");
    assert!(selected["refused_views"].as_array().is_none_or(|v| v.is_empty()), "{selected}");
    let best = selected["view"].as_u64().expect("a second view") as usize;
    let top = (0..9).max_by(|&a, &b| views[a]["score"].as_f64().partial_cmp(&views[b]["score"].as_f64()).unwrap());
    assert_eq!(top, Some(best), "the scorer's best candidate");
    assert_eq!(views[best]["outcome"]["reached"], true);
    same(&selected, &views[best]["outcome"]);
    // Resumed: the first scene kept as it was, the second added.
    assert_eq!(json_of(&run("2", &pull))["scenes"], 2);
    let resumed = std::fs::read_to_string(out.join("outcomes.jsonl")).unwrap();
    assert!(resumed.starts_with(&text) && resumed.lines().count() == 2);
    // Other weights' features would mix two encoders: refused.
    let o = run("3", &other);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("weights_sha256"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
