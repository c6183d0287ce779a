//! `imagemanip bench` runs and reports what it promises, with and without ONNX
//! Runtime (no timing is judged here; that is the benchmark's job).

use std::path::PathBuf;
use std::process::Command;

#[test]
fn bench_reports_stages_memory_and_the_ratio_against_onnx_runtime() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let py = std::env::var_os("IMAGEMANIP_PYTHON").map(PathBuf::from).unwrap_or_else(|| root.join(".venv/bin/python"));
    let out = Command::new(env!("CARGO_BIN_EXE_imagemanip"))
        .current_dir(&root)
        .env("IMAGEMANIP_PYTHON", &py)
        .args(["bench", "--res", "64x64", "--runs", "3", "--threads", "2", "--vs-ort", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_str(String::from_utf8(out.stdout).unwrap().trim()).unwrap();
    for k in ["encoder_ms", "decoder_ms", "heads_ms", "total_ms", "ort_ms"] {
        for q in ["median", "p90", "p99", "max"] {
            assert!(v[k][q].as_f64().unwrap() > 0.0, "{k}.{q} in {v}");
        }
    }
    for k in ["ratio_vs_ort", "arena_bytes", "packed_weight_bytes", "peak_rss_bytes", "ort_peak_rss_bytes"] {
        assert!(v[k].as_f64().unwrap() > 0.0, "{k} in {v}");
    }
    // As the README has it: from the repository root, IMAGEMANIP_PYTHON unset, the
    // default interpreter .venv/bin/python (a relative path) is found.
    let out = Command::new(env!("CARGO_BIN_EXE_imagemanip"))
        .current_dir(&root)
        .env_remove("IMAGEMANIP_PYTHON")
        .args(["bench", "--res", "64x64", "--runs", "1", "--vs-ort", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let bad = Command::new(env!("CARGO_BIN_EXE_imagemanip")).args(["bench", "--res", "64"]).output().unwrap();
    assert_eq!(bad.status.code(), Some(2));
    // The algorithm choice, by flag and by environment: refused by name, exit 2.
    let flag = Command::new(env!("CARGO_BIN_EXE_imagemanip")).args(["bench", "--conv", "fast"]).output().unwrap();
    let env = Command::new(env!("CARGO_BIN_EXE_imagemanip"))
        .env("IMAGEMANIP_CONV", "fast")
        .args(["bench", "--res", "64x64", "--runs", "1"])
        .output()
        .unwrap();
    for (what, o) in [("--conv", flag), ("IMAGEMANIP_CONV", env)] {
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{what}: {err}");
        assert!(err.contains("\"fast\": expected direct, direct-f16, winograd, winograd4 or auto"), "{what}: {err}");
    }
}

/// The two-view run's second view: view 1 shifted (every token of view 1 is seen again)
/// or the scorer's candidate, a close-up that sees part of view 1.
#[test]
fn bench_second_view_is_the_shift_or_the_selected_close_up() {
    let fused = |view: &str| {
        let out = Command::new(env!("CARGO_BIN_EXE_imagemanip"))
            .args(["bench", "--res", "64x64", "--runs", "1", "--json", "--second-view", view])
            .output()
            .unwrap();
        assert!(out.status.success(), "{view}: {}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_str(String::from_utf8(out.stdout).unwrap().trim()).unwrap();
        assert_eq!(v["second_view"], view, "{v}");
        v["fused_tokens"].as_array().unwrap().iter().map(|n| n.as_u64().unwrap()).collect::<Vec<_>>()
    };
    // 64x64: 8x8, 4x4 and 2x2 tokens at strides 8, 16, 32.
    assert_eq!(fused("shift"), [64, 16, 4]);
    let close = fused("selected");
    assert!(close[0] > 0 && close[0] < 64, "the close-up matches part of view 1: {close:?}");
    let bad = Command::new(env!("CARGO_BIN_EXE_imagemanip")).args(["bench", "--second-view", "far"]).output().unwrap();
    assert_eq!(bad.status.code(), Some(2));
}

/// `--check` judges the bars it names from the numbers it reports (the two-view bar in
/// a run without ONNX Runtime, its ratio with it), and its exit status says whether all
/// held (0) or one was missed (1); which way they go is the machine's.
#[test]
fn bench_check_judges_its_bars_from_its_own_report() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let py = std::env::var_os("IMAGEMANIP_PYTHON").map(PathBuf::from).unwrap_or_else(|| root.join(".venv/bin/python"));
    for (extra, names, limits) in [
        (None, ["two_view_over_single", "peak_rss_bytes"], [2.0, 200e6]),
        (Some("--vs-ort"), ["ratio_vs_ort", "peak_rss_bytes"], [0.60, 200e6]),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_imagemanip"))
            .current_dir(&root)
            .env("IMAGEMANIP_PYTHON", &py)
            .args(["bench", "--res", "64x64", "--runs", "3", "--json", "--check"])
            .args(extra)
            .output()
            .unwrap();
        let v: serde_json::Value = serde_json::from_str(String::from_utf8(out.stdout).unwrap().trim()).unwrap();
        let bars = v["check"].as_array().unwrap();
        assert_eq!(bars.iter().map(|b| b["bar"].as_str().unwrap()).collect::<Vec<_>>(), names, "{extra:?}");
        for (b, limit) in bars.iter().zip(limits) {
            let (value, name) = (b["value"].as_f64().unwrap(), b["bar"].as_str().unwrap());
            // The report rounds the ratios to 3 decimals.
            let reported = v[name].as_f64().unwrap();
            assert!((value - reported).abs() <= 5e-4, "{b} against the report's {reported}");
            assert_eq!(b["limit"].as_f64(), Some(limit), "{b}");
            assert_eq!(b["pass"].as_bool(), Some(value <= limit), "{b}");
        }
        let held = bars.iter().all(|b| b["pass"] == true);
        assert_eq!(out.status.code(), Some(if held { 0 } else { 1 }), "{}", String::from_utf8_lossy(&out.stderr));
    }
}
