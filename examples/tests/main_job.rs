//! The main job as `scripts/run.sh` runs it: `mock_loop --arm fci` (the deployed
//! processes, the arm over FCI version 5 against the simulated robot with its virtual
//! walls), its JSON lines read back as the summary's type, and the summary printed.

use imagemanip_runtime::report::ArmOutcome;
use imagemanip_sim_tools::processes::bin_dir;
use imagemanip_sim_tools::summary;
use std::process::Command;

#[test]
fn mock_loop_over_fci_reports_every_episode_and_the_summary_reads_them() {
    let dir = std::env::temp_dir().join(format!("main-job-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut mock_loop = Command::new(bin_dir().join("examples").join("mock_loop"));
    mock_loop.args(["--episodes", "2", "--arm", "fci", "--json", "--no-build", "--logs"]).arg(dir.join("logs"));
    if cfg!(feature = "rerun") {
        mock_loop.arg("--rerun").arg(dir.join("rrd"));
    }
    let o = mock_loop.output().unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    std::fs::write(dir.join("episodes.jsonl"), stdout.as_bytes()).unwrap();
    let episodes = summary::episodes(&dir.join("episodes.jsonl")).unwrap();
    assert_eq!(episodes.len(), 2, "{stdout}");
    for e in &episodes {
        // Every episode ran to an arm outcome, with its decision timed.
        let run = e.run.as_ref().filter(|_| e.error.is_none());
        assert!(run.is_some_and(|r| r.arm != ArmOutcome::Ended), "{e:?}");
        assert!(run.and_then(|r| r.ms.as_ref()).is_some_and(|m| m.decision_latency > 0.0), "{e:?}");
    }
    assert_eq!((episodes[0].task.as_str(), episodes[1].task.as_str()), ("pull", "push"));
    let last: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(last["summary"]["episodes"], 2, "{last}");
    assert!(last["summary"]["arm_link"].as_str().unwrap().starts_with("FCI v5"), "{last}");

    let o = Command::new(imagemanip_sim_tools::processes::binary("imagemanip-sim").unwrap())
        .arg("summary")
        .arg(&dir)
        .output()
        .unwrap();
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{table}{}", String::from_utf8_lossy(&o.stderr));
    let rows: Vec<&str> = table.lines().collect();
    assert_eq!(rows.len(), 4, "{table}");
    assert!(rows[0].contains("decision ms") && rows[0].contains("what the arm did"), "{table}");
    assert!(rows[1].contains("pull") && rows[2].contains("push"), "{table}");
    assert!(rows[3].ends_with("of 2 episodes succeeded"), "{table}");
    #[cfg(feature = "rerun")]
    recordings_of_the_deployed_run(&dir.join("rrd"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `imagemanip run --rerun`: each episode's views, maps, candidates, action and the
/// arm's states as the runtime received them, read back with rerun-sdk.
#[cfg(feature = "rerun")]
fn recordings_of_the_deployed_run(dir: &std::path::Path) {
    for ep in 0..2 {
        let rrd = dir.join(format!("episode-{ep}.rrd"));
        let script =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../hal/sim/tools/tests/python/read_recording.py");
        let python = std::env::var_os("IMAGEMANIP_PYTHON")
            .map(std::path::PathBuf::from)
            .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python"));
        let o = Command::new(python).arg(script).arg(&rrd).output().unwrap();
        assert!(o.status.success(), "{}: {}", rrd.display(), String::from_utf8_lossy(&o.stderr));
        let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let e = &r["entities"];
        for (entity, component) in [
            ("/world/view1/rgb", "Image:buffer"),
            ("/world/view2/rgb", "Image:buffer"),
            ("/D2", "DepthImage:buffer"),
            ("/A2", "Image:buffer"),
            ("/world/contact", "Points3D:positions"),
            ("/world/gripper", "Transform3D:mat3x3"),
        ] {
            assert_eq!(e[entity][component], 1, "{entity} in {}: {r}", rrd.display());
        }
        assert_eq!(e["/world/candidates/centres"]["Points3D:positions"], 9, "{r}");
        // The arm's states during the episode's motions (the runtime polls every few ms).
        let arm = &r["arm"];
        assert!(arm["q"].as_u64().unwrap() > 100 && arm["q_width"] == serde_json::json!([7]), "{r}");
    }
}
