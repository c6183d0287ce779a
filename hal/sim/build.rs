//! Binaries and tests find libmujoco.so through their run path, so that nothing needs
//! LD_LIBRARY_PATH. The folder (vendor/mujoco-3.17.0/lib at the workspace root) is
//! filled by scripts/setup.sh. Shared by every crate whose binaries link MuJoCo.
fn main() {
    let here = std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets it"));
    let lib = here.ancestors().map(|a| a.join("vendor/mujoco-3.17.0/lib")).find(|d| d.join("libmujoco.so").exists());
    // This script itself, by an absolute path (`file!()` is relative to the workspace,
    // and the examples crate borrows it), so that a build without changes neither runs
    // it nor re-links; and the library it points at.
    let script = here.ancestors().map(|a| a.join(file!())).find(|p| p.exists()).expect("the build script");
    println!("cargo::rerun-if-changed={}", script.display());
    let Some(dir) = lib else {
        panic!("no vendor/mujoco-3.17.0/lib/libmujoco.so above {}: run ./scripts/setup.sh", here.display());
    };
    let dir = dir.canonicalize().expect("vendor folder");
    println!("cargo::rerun-if-changed={}", dir.join("libmujoco.so").display());
    println!("cargo::rustc-link-arg=-Wl,-rpath,{}", dir.display());
}
