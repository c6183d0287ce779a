//! `imagemanip-sim collect` killed (SIGKILL) mid-way keeps every finished scene,
//! and run again resumes: it keeps those, collects the rest, and the folder ends up as
//! an uninterrupted run's; a record whose image was lost is collected again.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const EPISODES: &str = "12";

fn collect(out: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_imagemanip-sim"));
    c.args(["collect", "--episodes", EPISODES, "--jobs", "1", "--image", "64", "--out"]).arg(out);
    c
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("imagemanip-resume-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// The complete lines of interactions.jsonl, by index.
fn records(dir: &Path) -> BTreeMap<u64, String> {
    let text = std::fs::read_to_string(dir.join("interactions.jsonl")).unwrap_or_default();
    let complete = text.rfind('\n').map_or("", |i| &text[..i + 1]);
    complete
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap_or_else(|e| panic!("a torn record {l:?}: {e}"));
            (v["index"].as_u64().unwrap(), l.to_string())
        })
        .collect()
}

#[test]
fn a_killed_collection_keeps_what_it_finished_and_resumes_to_the_same_data() {
    let (killed, whole) = (tmp("killed"), tmp("whole"));
    let mut child = collect(&killed).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let t = Instant::now();
    while records(&killed).len() < 3 {
        assert!(t.elapsed() < Duration::from_secs(120), "no records after {:?}", t.elapsed());
        assert!(child.try_wait().unwrap().is_none(), "the collection ended before it was killed");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL: no chance to clean up
    child.wait().unwrap();
    let before = records(&killed);
    assert!(before.len() >= 3 && before.len() < 12, "{} records at the kill", before.len());
    // Every record kept refers to files that are all there.
    for (i, line) in &before {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        assert!(killed.join(v["view1"]["rgb"].as_str().unwrap()).exists(), "scene {i}'s view 1");
    }
    // A record whose image is gone is collected again, not trusted.
    let lost = *before.keys().next().unwrap();
    std::fs::remove_file(killed.join(format!("{lost:06}/view1.png"))).unwrap();

    let out = collect(&killed).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("resuming") && err.contains(&format!("scene {lost}: ")), "{err}");
    let after = records(&killed);
    assert_eq!(after.len(), 12, "{:?}", after.keys());
    for (i, line) in &before {
        assert_eq!(&after[i], line, "scene {i} changed on resume");
    }

    // The same as a run never interrupted.
    let out = collect(&whole).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(records(&whole), after);
    let manifest = |d: &Path| std::fs::read_to_string(d.join("manifest.json")).unwrap();
    assert_eq!(manifest(&whole), manifest(&killed));
    std::fs::remove_dir_all(&killed).unwrap();
    std::fs::remove_dir_all(&whole).unwrap();
}
