//! Episode recordings read back with rerun-sdk's dataframe API (the reader is
//! `tests/python/read_recording.py`): what `--rerun` writes is what the viewer shows.
#![cfg(feature = "rerun")]

use std::path::{Path, PathBuf};
use std::process::Command;

fn python() -> PathBuf {
    std::env::var_os("IMAGEMANIP_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../.venv/bin/python"))
}

fn sim(args: &[&str]) -> (serde_json::Value, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_imagemanip-sim")).args(args).output().unwrap();
    let (out, err) = (String::from_utf8_lossy(&o.stdout).to_string(), String::from_utf8_lossy(&o.stderr).to_string());
    assert!(o.status.success(), "imagemanip-sim {args:?}: {err}");
    (serde_json::from_str(out.lines().last().unwrap_or("")).unwrap_or_default(), err)
}

fn read_back(rrd: &Path) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/read_recording.py");
    let o = Command::new(python()).arg(script).arg(rrd).output().unwrap();
    assert!(o.status.success(), "read_recording.py: {}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("recording-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn a_model_episode_holds_its_views_maps_candidates_action_and_trajectory() {
    let dir = tmp("episode");
    let rrd = dir.join("episode.rrd");
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../weights/trained/imagemanip-v1-128.safetensors");
    let (report, _) = sim(&[
        "episode",
        "--task",
        "push",
        "--category",
        "door",
        "--seed",
        "1000000",
        "--policy",
        "model",
        "--weights",
        weights.to_str().unwrap(),
        "--out",
        dir.join("png").to_str().unwrap(),
        "--rerun",
        rrd.to_str().unwrap(),
    ]);
    assert!(!dir.join("episode.rrd.partial").exists(), "the partial file is renamed into place");
    let r = read_back(&rrd);
    let e = &r["entities"];
    let n = |entity: &str, component: &str| e[entity][component].as_u64().unwrap_or(0);
    assert_eq!(r["episodes"], 1, "{r}");
    for v in ["/world/view1", "/world/view2"] {
        assert_eq!(n(v, "Pinhole:image_from_camera"), 1, "{v}: {r}");
        assert_eq!(n(&format!("{v}/rgb"), "Image:buffer"), 1, "{v}/rgb: {r}");
    }
    for m in ["/D1", "/D2"] {
        assert_eq!(n(m, "DepthImage:buffer"), 1, "{m}: {r}");
    }
    for m in ["/A1", "/A2"] {
        assert_eq!(n(m, "Image:buffer"), 1, "{m}: {r}");
        assert_eq!(n(&format!("{m}/pixel"), "Points2D:positions"), 1, "{m}: {r}");
    }
    // Nine candidate frusta, their centres labelled with the scores, the chosen one.
    for i in 0..9 {
        let c = format!("/world/candidates/{i}");
        assert_eq!((n(&c, "Pinhole:image_from_camera"), n(&c, "Transform3D:translation")), (1, 1), "{c}: {r}");
    }
    assert_eq!(n("/world/candidates/centres", "Points3D:labels"), 9, "{r}");
    assert_eq!(n("/world/chosen_view", "Points3D:positions"), report["view"].is_u64() as u64, "{report} {r}");
    // The fused depth as points: most of the 128x128 pixels are on something.
    assert!(n("/world/fused_depth", "Points3D:positions") > 128 * 128 / 2, "{r}");
    assert_eq!(n("/world/prior_contact", "Points3D:positions"), 1, "{r}");
    assert_eq!(n("/world/prior_contact/normal", "Arrows3D:vectors"), 1, "{r}");
    assert_eq!(n("/world/contact", "Points3D:positions"), 1, "{r}");
    assert_eq!(n("/world/contact/normal", "Arrows3D:vectors"), 1, "{r}");
    assert_eq!(n("/world/gripper", "Transform3D:mat3x3"), 1, "{r}");
    // The trajectory at 100 Hz: at least one sample per 10 control ticks the episode
    // spent moving, 7 joints and 3 force components each, one EE path through them all.
    let arm = &r["arm"];
    let samples = arm["q"].as_u64().unwrap();
    assert!(samples >= report["steps"].as_u64().unwrap() / 10, "{samples} samples for {report}");
    assert_eq!((arm["q_width"].clone(), arm["force_width"].clone()), (serde_json::json!([7]), serde_json::json!([3])));
    assert_eq!(
        (arm["force"].as_u64(), arm["ee"].as_u64(), arm["ee_path_points"].as_u64()),
        (Some(samples), Some(samples), Some(samples))
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn eval_records_the_failed_episodes_or_all_of_them() {
    let count = |d: &Path| {
        std::fs::read_dir(d)
            .unwrap()
            .filter(|f| f.as_ref().unwrap().path().extension().is_some_and(|x| x == "rrd"))
            .count()
    };
    let args = [
        "eval",
        "--policy",
        "random",
        "--episodes",
        "4",
        "--categories",
        "door",
        "--tasks",
        "pull",
        "--image",
        "64",
        "--json",
    ];
    let failed = tmp("failed");
    let (t, _) = sim(&[&args[..], &["--rerun", failed.to_str().unwrap()]].concat());
    let row = &t["rows"][0];
    let failures = row["episodes"].as_u64().unwrap() - row["successes"].as_u64().unwrap();
    assert_eq!(count(&failed) as u64, failures, "{t}");
    let all = tmp("all");
    sim(&[&args[..], &["--rerun", all.to_str().unwrap(), "--rerun-all"]].concat());
    assert_eq!(count(&all), 4);
    let leftovers = std::fs::read_dir(&all)
        .unwrap()
        .filter(|f| f.as_ref().unwrap().path().to_string_lossy().ends_with(".partial"))
        .count();
    assert_eq!(leftovers, 0);
    let one = std::fs::read_dir(&all).unwrap().next().unwrap().unwrap().path();
    let r = read_back(&one);
    assert!(r["arm"]["q"].as_u64().unwrap() > 0 && r["entities"]["/world/view1/rgb"]["Image:buffer"] == 1, "{r}");
    std::fs::remove_dir_all(&failed).unwrap();
    std::fs::remove_dir_all(&all).unwrap();
}

#[test]
fn a_recording_that_cannot_be_written_is_refused_by_name() {
    let o = Command::new(env!("CARGO_BIN_EXE_imagemanip-sim"))
        .args(["episode", "--task", "push", "--category", "door", "--image", "64", "--out", "/tmp/recording-refused"])
        .args(["--rerun", "/nonexistent/folder/episode.rrd"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("/nonexistent/folder/episode.rrd") && !err.contains("panicked"), "{err}");
}
