//! Shared by the runtime's tests: the checkpoint fixture, the oracle's Python and .npy
//! files for it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// weights/fixtures/small.pth (real `torch.save` output) with its config, checked.
pub fn fixture_weights() -> imagemanip_weights::CheckedWeights {
    let fx = Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/fixtures");
    let mut raw = imagemanip_weights::checkpoint::read(&fx.join("small.pth"), &fx.join("small.config.json")).unwrap();
    raw.trained = Some(false);
    imagemanip_weights::check::check(raw, false).unwrap()
}

pub fn python() -> PathBuf {
    let p = std::env::var_os("IMAGEMANIP_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python"));
    assert!(p.exists(), "the oracle's Python ({}) is missing: run ./scripts/test.sh, which sets it up", p.display());
    p
}

/// Run `python -m imagemanip_ref.<module> args...` in weights/python; panics with its stderr.
pub fn oracle(module: &str, args: &[&std::ffi::OsStr]) {
    let st = std::process::Command::new(python())
        .current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/python"))
        .arg("-m")
        .arg(format!("imagemanip_ref.{module}"))
        .args(args)
        .output()
        .unwrap();
    assert!(st.status.success(), "oracle failed: {}", String::from_utf8_lossy(&st.stderr));
}

pub fn write_npy_f32(path: &Path, shape: &[usize], data: &[f32]) {
    imagemanip_runtime::npy::write_f32(path, shape, data).unwrap();
}

pub fn write_npy_u8(path: &Path, shape: &[usize], data: &[u8]) {
    imagemanip_runtime::npy::write_u8(path, shape, data).unwrap();
}

/// A tensor of an oracle output file as f64.
pub fn read(st: &safetensors::SafeTensors<'_>, name: &str) -> Vec<f64> {
    let t = st.tensor(name).unwrap_or_else(|_| panic!("oracle output has no {name}"));
    let b = t.data();
    match t.dtype() {
        safetensors::Dtype::F32 => {
            b.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64).collect()
        }
        safetensors::Dtype::F64 => b.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect(),
        safetensors::Dtype::I64 => {
            b.chunks_exact(8).map(|c| i64::from_le_bytes(c.try_into().unwrap()) as f64).collect()
        }
        d => panic!("{name}: dtype {d:?}"),
    }
}
