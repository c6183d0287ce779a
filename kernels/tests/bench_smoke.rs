//! The benchmark binary runs and prints what it promises (one well-formed JSON object
//! per line with every field). No timing is judged here: thresholds live in
//! `kernel-bench --check`, never in a test.

use std::process::Command;

#[test]
fn kernel_bench_prints_one_json_object_per_shape() {
    let out = Command::new(env!("CARGO_BIN_EXE_kernel-bench"))
        .args(["--json", "--res", "64", "--seconds", "0.002", "--rounds", "1", "--threads", "1,2"])
        .output()
        .expect("run kernel-bench");
    assert!(out.status.success(), "kernel-bench failed: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    let mut rows: Vec<serde_json::Value> =
        text.lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}"))).collect();
    // First the CPU the table is measured on, as the OS describes it.
    let cpu = rows.remove(0);
    let want = imagemanip_kernels::CpuInfo::get();
    assert_eq!(cpu["cpu"].as_str(), Some(want.model.as_str()), "{cpu}");
    assert_eq!(cpu["l1d_bytes"].as_u64().map(|b| b as usize), want.l1d, "{cpu}");
    assert_eq!(cpu["l2_bytes"].as_u64().map(|b| b as usize), want.l2, "{cpu}");
    // And the tile cost model's step cost as fitted on it, per path.
    for isa in imagemanip_kernels::Isa::available() {
        assert!(cpu["step_overhead"][isa.name()].is_u64(), "{cpu}");
    }
    let paths = imagemanip_kernels::Isa::available().len();
    // 21 conv shapes, the 3 fusion convs and the fused heads direct, and the 13 3x3
    // stride-1 shapes (9 of one source, 4 up+cat) with each Winograd tile too, per
    // thread count, per ISA path.
    let algo = |a: &str| rows.iter().filter(|r| r["algo"] == a).count();
    let counts = (algo("direct"), algo("winograd"), algo("winograd4"));
    assert_eq!(counts, (25 * 2 * paths, 13 * 2 * paths, 13 * 2 * paths), "{text}");
    for r in &rows {
        for f in ["name", "shape", "isa", "algo"] {
            assert!(r[f].is_string(), "{f} missing in {r}");
        }
        assert!(r["auto"].is_boolean(), "auto missing in {r}");
        for f in ["threads", "ms", "ms_best", "gflops", "gflops_executed", "peak_gflops", "fraction_of_peak"] {
            let v = r[f].as_f64().unwrap_or_else(|| panic!("{f} missing in {r}"));
            assert!(v.is_finite() && v > 0.0, "{f} = {v} in {r}");
        }
    }
}

#[test]
fn kernel_bench_refuses_bad_arguments() {
    for args in [&["--res", "100"][..], &["--isa", "nonsense"][..], &["--conv", "fast"][..]] {
        let out = Command::new(env!("CARGO_BIN_EXE_kernel-bench")).args(args).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(String::from_utf8_lossy(&out.stderr).contains("error"), "{args:?}");
    }
}
