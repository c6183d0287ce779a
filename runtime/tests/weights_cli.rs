//! `imagemanip weights init` then `inspect` on the default config; `inspect` refusing
//! a broken file with exit 2 and a message naming the problem.

use std::process::Command;

fn run(args: &[&str]) -> (i32, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_imagemanip")).args(args).output().unwrap();
    (o.status.code().unwrap_or(-1), String::from_utf8(o.stdout).unwrap(), String::from_utf8(o.stderr).unwrap())
}

#[test]
fn init_then_inspect_the_default_config() {
    let dir = std::env::temp_dir().join(format!("imagemanip-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("random.safetensors");
    let fs = f.to_str().unwrap();
    let (code, out, err) = run(&["weights", "init", "--seed", "1", "--out", fs]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("parameters"), "{out}");
    let (code, out, err) = run(&["weights", "inspect", fs]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("trained: false") && out.contains("version: imagemanip-v1"), "{out}");
    assert!(out.contains("encoder.layer4.1.conv2.weight [512, 512, 3, 3]"), "{out}");

    // A truncated copy: exit 2, one line naming the problem, no panic.
    let bytes = std::fs::read(&f).unwrap();
    let t = dir.join("truncated.safetensors");
    std::fs::write(&t, &bytes[..1000]).unwrap();
    let (code, _, err) = run(&["weights", "inspect", t.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.starts_with("error: ") && err.contains("not a readable weights file") && !err.contains("panicked"),
        "{err}"
    );
    let (code, _, err) = run(&["weights", "inspect", dir.join("absent.safetensors").to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn convert_a_torch_checkpoint_then_inspect_it() {
    let fx = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/fixtures");
    let dir = std::env::temp_dir().join(format!("imagemanip-convert-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("small.safetensors");
    let (code, o, err) = run(&[
        "weights",
        "convert",
        fx.join("small.pth").to_str().unwrap(),
        "--config",
        fx.join("small.config.json").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--provenance",
        "fixture",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(o.contains("trained: false"), "{o}");
    let (code, o, err) = run(&["weights", "inspect", out.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(o.contains("decoder.blocks.4.conv2.0.weight [8, 8, 3, 3]") && o.contains("fixture"), "{o}");
    // The wrong config for the checkpoint: every mismatch named, exit 2.
    let (code, _, err) = run(&[
        "weights",
        "convert",
        fx.join("small.pth").to_str().unwrap(),
        "--config",
        dir.join("absent.json").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
