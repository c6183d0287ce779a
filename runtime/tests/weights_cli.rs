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
    assert!(out.contains("primitive: push and pull"), "{out}");
    // A summary to read; the tensors only when asked.
    assert!(out.lines().count() < 10 && !out.contains("encoder.layer4.1.conv2.weight"), "{out}");
    let (code, out, err) = run(&["weights", "inspect", "--tensors", fs]);
    assert_eq!(code, 0, "{err}");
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

/// A file per primitive (spec "Primitives"): `inspect` names it, and `run` refuses a
/// task no given file serves, by name, before it touches the links.
#[test]
fn a_file_names_its_primitive_and_run_refuses_a_task_it_does_not_serve() {
    let dir = std::env::temp_dir().join(format!("imagemanip-primitive-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("pull.json");
    std::fs::write(&config, r#"{"input_hw": [64, 64], "decoder_channels": [32, 16, 16, 8, 8], "primitive": "pull"}"#)
        .unwrap();
    let f = dir.join("pull.safetensors");
    let fs = f.to_str().unwrap();
    let (code, _, err) = run(&["weights", "init", "--seed", "1", "--config", config.to_str().unwrap(), "--out", fs]);
    assert_eq!(code, 0, "{err}");
    let (code, out, err) = run(&["weights", "inspect", fs]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("primitive: pull") && out.contains(r#""primitive":"pull""#), "{out}");

    let (code, _, err) = run(&["run", "--task", "push", "--weights", fs, "--prefix", "primitive-refusal"]);
    assert_ne!(code, 0, "{err}");
    assert!(err.contains("no weights file serves the push task") && err.contains("pull.safetensors (pull)"), "{err}");
    let (code, _, err) = run(&["run", "--task", "pull", "--weights", fs, "--weights", fs]);
    assert_ne!(code, 0, "{err}");
    assert!(err.contains("both serve the pull task"), "{err}");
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
    let (code, o, err) = run(&["weights", "inspect", "--tensors", out.to_str().unwrap()]);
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

/// Each defect of a weights file: exit 2, one line naming it, never a panic.
#[test]
fn every_named_defect_is_one_line_and_exit_2() {
    use imagemanip_weights::{file, init, Config};
    let dir = std::env::temp_dir().join(format!("imagemanip-defects-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let c = Config {
        input_hw: [64, 64],
        decoder_channels: [32, 16, 16, 8, 8],
        head_hidden: 16,
        policy_hidden: 32,
        ..Config::default()
    };
    let good = init::random(&c, 5);
    let mut cases: Vec<(&str, std::path::PathBuf, &str)> = Vec::new();
    let mut put = |name: &'static str,
                   cfg: &Config,
                   t: &std::collections::BTreeMap<String, file::StoredTensor>,
                   want: &'static str| {
        let p = dir.join(format!("{name}.safetensors"));
        file::write(&p, cfg, false, "", t, false).unwrap();
        cases.push((name, p, want));
    };
    let mut t = good.clone();
    t.remove("actor.0.weight");
    put("missing", &c, &t, "actor.0.weight: missing");
    let mut t = good.clone();
    t.get_mut("critic.2.weight").unwrap().shape = vec![32, 1];
    put("shape", &c, &t, "critic.2.weight: shape [32, 1], expected [1, 32]");
    put("version", &Config { version: "imagemanip-v7".into(), ..c.clone() }, &good, "version \"imagemanip-v7\"");
    let mut t = good.clone();
    t.get_mut("encoder.conv1.weight").unwrap().data[0] = f32::NAN;
    put("nan", &c, &t, "encoder.conv1.weight: value NaN");
    let mut t = good.clone();
    t.insert("extra.weight".into(), file::StoredTensor { shape: vec![1], data: vec![0.0] });
    put("extra", &c, &t, "extra.weight: unexpected tensor");
    let truncated = dir.join("truncated.safetensors");
    std::fs::write(&truncated, &std::fs::read(&cases[0].1).unwrap()[..5000]).unwrap();
    cases.push(("truncated", truncated, "not a readable weights file"));
    let random = dir.join("random.safetensors");
    std::fs::write(&random, (0..5000u32).map(|i| (i.wrapping_mul(2246822519) >> 11) as u8).collect::<Vec<u8>>())
        .unwrap();
    cases.push(("random bytes", random, "not a readable weights file"));
    for (what, path, want) in &cases {
        let (code, _, err) = run(&["weights", "inspect", path.to_str().unwrap()]);
        assert_eq!(code, 2, "{what}: {err}");
        assert_eq!(err.lines().count(), 1, "{what}: {err}");
        assert!(err.contains(want) && !err.contains("panicked"), "{what}: {err}");
    }
    // A checkpoint whose pickle calls os.system.
    let ckpt = dir.join("evil.pth");
    {
        use std::io::Write;
        let mut z = zip::ZipWriter::new(std::fs::File::create(&ckpt).unwrap());
        z.start_file("evil/data.pkl", zip::write::SimpleFileOptions::default()).unwrap();
        z.write_all(b"\x80\x02cos\nsystem\nX\x02\x00\x00\x00ls\x85R.").unwrap();
        z.finish().unwrap();
    }
    let cfg = dir.join("c.json");
    std::fs::write(&cfg, c.to_json()).unwrap();
    let out = dir.join("o.safetensors");
    let (code, _, err) = run(&[
        "weights",
        "convert",
        ckpt.to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("global os.system") && err.contains("refused"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_reader_that_closes_stdout_ends_the_command_quietly() {
    use std::io::Read;
    use std::os::unix::process::ExitStatusExt;
    let w = concat!(env!("CARGO_MANIFEST_DIR"), "/../weights/trained/imagemanip-v1-128.safetensors");
    let mut child = Command::new(env!("CARGO_BIN_EXE_imagemanip"))
        .args(["weights", "inspect", w])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The reader hangs up before the first line (as `| head -0`): the process has not
    // even loaded the file yet.
    drop(child.stdout.take());
    let mut err = String::new();
    child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    let status = child.wait().unwrap();
    assert!(!err.contains("panicked"), "{err}");
    // Ended by SIGPIPE (13 on Linux), as a C tool is.
    assert_eq!(status.signal(), Some(13), "{status:?}: {err}");
}
