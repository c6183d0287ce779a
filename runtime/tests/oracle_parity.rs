//! The single-view plan (folded, packed network on the kernels) against the ONNX Runtime oracle
//! (weights/python/imagemanip_ref/oracle.py: BatchNorm unfolded, onnxruntime), on the
//! weights of a real PyTorch checkpoint (weights/fixtures/small.pth): encoder levels,
//! pixel features and both maps within 1e-4 of their scale, on every ISA path.
//!
//! Needs the oracle's venv, which `scripts/test.sh` sets up (`IMAGEMANIP_PYTHON`).

use imagemanip_kernels::Isa;
use imagemanip_runtime::plan::TwoViewPlan;
use imagemanip_weights::file;
use std::collections::BTreeMap;

mod support;
use support::{oracle, write_npy_f32};

/// One view through the plan, with its outputs as CHW arrays by the oracle's names.
fn forward(plan: &mut TwoViewPlan, img: &[f32]) -> BTreeMap<&'static str, Vec<f32>> {
    plan.set_input(img).unwrap();
    plan.forward().unwrap();
    let mut out = BTreeMap::new();
    out.insert("D", plan.depth().to_vec());
    out.insert("A", plan.affordance().to_vec());
    out.insert("P", plan.features().to_chw());
    for (i, n) in ["s2", "s4", "s8", "s16", "s32"].into_iter().enumerate() {
        out.insert(n, plan.level(i).to_chw());
    }
    out
}

#[test]
fn packed_network_matches_the_onnx_runtime_oracle() {
    let w = support::fixture_weights();
    let dir = std::env::temp_dir().join(format!("imagemanip-oracle-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let wpath = dir.join("small.safetensors");
    file::write(&wpath, &w.config, false, "fixture", &w.tensors, false).unwrap();
    let h = w.config.input_hw[0];
    // A smooth image with texture, normalised like a real frame (values in about [-2, 2]).
    let img: Vec<f32> = (0..3 * h * h)
        .map(|i| {
            let (c, y, x) = (i / (h * h), (i / h) % h, i % h);
            ((x as f32 * 0.21 + c as f32).sin() + (y as f32 * 0.13 - c as f32).cos())
                + ((i * 2654435761) % 1000) as f32 * 1e-3
                - 0.5
        })
        .collect();
    let xin = dir.join("x.npy");
    write_npy_f32(&xin, &[3, h, h], &img);
    let oout = dir.join("oracle.safetensors");
    oracle(
        "oracle",
        &[
            "single".as_ref(),
            "--weights".as_ref(),
            wpath.as_os_str(),
            "--input".as_ref(),
            xin.as_os_str(),
            "--out".as_ref(),
            oout.as_os_str(),
        ],
    );
    let bytes = std::fs::read(&oout).unwrap();
    let oracle = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    for isa in Isa::available() {
        let mut plan = TwoViewPlan::new(&w, isa, 2).unwrap();
        // Twice: a reused plan must give the same answer.
        forward(&mut plan, &img);
        let ours = forward(&mut plan, &img);
        for (name, got) in &ours {
            let t = oracle.tensor(name).unwrap();
            let want: Vec<f32> = t.data().chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
            assert_eq!(got.len(), want.len(), "{name}");
            let scale = want.iter().fold(0.0f32, |a, v| a.max(v.abs())).max(1e-6);
            let err = got.iter().zip(&want).fold(0.0f32, |a, (g, w)| a.max((g - w).abs()));
            println!("{} {name}: max |ours - oracle| = {:.2e} of scale {scale:.3}", isa.name(), err);
            assert!(err <= 1e-4 * scale, "{}: {name} differs by {err} (scale {scale})", isa.name());
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
