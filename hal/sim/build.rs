//! Binaries and tests of this crate find libmujoco.so through their run path, so
//! that nothing needs LD_LIBRARY_PATH. The folder is filled by scripts/setup.sh.
fn main() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../vendor/mujoco-3.17.0/lib");
    println!("cargo::rerun-if-changed=build.rs");
    if !dir.join("libmujoco.so").exists() {
        panic!("{} has no libmujoco.so: run ./scripts/setup.sh (it unpacks the PyPI wheel mujoco==3.17.0)", dir.display());
    }
    let dir = dir.canonicalize().expect("vendor folder");
    println!("cargo::rustc-link-arg=-Wl,-rpath,{}", dir.display());
}
