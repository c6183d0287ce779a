//! The PyTorch checkpoint reader against a file real `torch.save` wrote
//! (weights/fixtures, made by weights/python/make_fixtures.py), with the values
//! PyTorch itself summarised; and against crafted hostile inputs.

use imagemanip_weights::{check, checkpoint, file, pickle, Config, WeightsError};
use proptest::prelude::*;
use std::io::Write;
use std::path::Path;

fn fixture(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures").join(name)
}

fn load_fixture() -> imagemanip_weights::CheckedWeights {
    let raw = checkpoint::read(&fixture("small.pth"), &fixture("small.config.json")).unwrap();
    let mut raw = raw;
    raw.trained = Some(false);
    check::check(raw, false).unwrap_or_else(|p| panic!("{p:#?}"))
}

#[test]
fn a_torch_saved_checkpoint_loads_to_the_values_pytorch_summarised() {
    let raw = checkpoint::read(&fixture("small.pth"), &fixture("small.config.json")).unwrap();
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("small.manifest.json")).unwrap()).unwrap();
    let m = manifest.as_object().unwrap();
    assert_eq!(raw.tensors.len(), m.len());
    for (name, want) in m {
        let t = &raw.tensors[name];
        let shape: Vec<usize> =
            want["shape"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
        assert_eq!(t.shape, shape, "{name}");
        let sum: f64 = t.data.iter().map(|&v| v as f64).sum();
        let sumsq: f64 = t.data.iter().map(|&v| (v as f64) * (v as f64)).sum();
        let (ws, wq) = (want["sum"].as_f64().unwrap(), want["sumsq"].as_f64().unwrap());
        // f16 values are exact in f32; only the order of summation differs.
        assert!((sum - ws).abs() <= 1e-9 * (1.0 + wq), "{name}: sum {sum} vs {ws}");
        assert!((sumsq - wq).abs() <= 1e-9 * (1.0 + wq), "{name}: sumsq {sumsq} vs {wq}");
        // serde_json's default float parser may be one ulp off a correctly rounded one.
        for (i, f) in want["first"].as_array().unwrap().iter().enumerate() {
            let (g, w) = (t.data[i] as f64, f.as_f64().unwrap());
            assert!((g - w).abs() <= w.abs() * 4.0 * f64::EPSILON, "{name}[{i}]: {g} vs {w}");
        }
    }
}

#[test]
fn checkpoint_and_its_safetensors_conversion_load_identically_and_pack() {
    let w = load_fixture();
    let dir = std::env::temp_dir().join(format!("imagemanip-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("small.safetensors");
    file::write(&out, &w.config, false, "converted", &w.tensors, false).unwrap();
    let back = imagemanip_weights::load(&out, false).unwrap();
    assert_eq!(back.tensors, w.tensors);
    std::fs::remove_dir_all(&dir).unwrap();
    let m = imagemanip_weights::pack::pack(&w, imagemanip_kernels::Isa::best()).unwrap();
    assert_eq!(m.convs.len(), 33);
}

fn zip_with(entries: &[(&str, &[u8])], deflate: bool) -> Vec<u8> {
    let mut buf = std::io::Cursor::new(Vec::new());
    {
        let mut z = zip::ZipWriter::new(&mut buf);
        let method = if deflate { zip::CompressionMethod::Deflated } else { zip::CompressionMethod::Stored };
        let opt = zip::write::SimpleFileOptions::default().compression_method(method);
        for (n, b) in entries {
            z.start_file(*n, opt).unwrap();
            z.write_all(b).unwrap();
        }
        z.finish().unwrap();
    }
    buf.into_inner()
}

fn err(bytes: &[u8]) -> String {
    match checkpoint::parse(bytes, Ok(Config::default())) {
        Err(WeightsError::Format(m)) => m,
        other => panic!("expected a format error, got {other:?}"),
    }
}

#[test]
fn a_global_outside_the_allowed_set_is_refused_by_name() {
    // GLOBAL os.system, the classic pickle exploit.
    let pkl = b"\x80\x02cos\nsystem\nq\x00X\x02\x00\x00\x00lsq\x01\x85q\x02Rq\x03.";
    let m = err(&zip_with(&[("a/data.pkl", pkl)], false));
    assert!(m.contains("os.system") && m.contains("refused"), "{m}");
}

#[test]
fn unsupported_opcodes_truncation_and_deep_nesting_are_errors() {
    use pickle::PickleErrorKind::{Limit, Truncated, Unsupported};
    for (pkl, want, kind) in [
        (&b"\x80\x02I42\n."[..], "opcode 0x49", Unsupported),
        (&b"\x80\x02X\xff\xff\xff\x7f"[..], "truncated", Truncated),
        (&b"\x80\x09."[..], "protocol 9", Unsupported),
    ] {
        let e = pickle::load(pkl).unwrap_err();
        assert!(e.to_string().contains(want) && e.kind == kind, "{want}: {e:?}");
    }
    // 100 000 nested lists: refused at depth 64, no stack overflow.
    let mut deep = b"\x80\x02".to_vec();
    deep.extend(std::iter::repeat_n(b']', 100_000));
    deep.extend(std::iter::repeat_n(b'a', 99_999));
    deep.push(b'.');
    let e = pickle::load(&deep).unwrap_err();
    assert!(e.to_string().contains("deeper than 64") && e.kind == Limit, "{e:?}");
    // A memo bomb: a list that is fetched and doubled 40 times.
    let mut bomb = b"\x80\x02]q\x00".to_vec();
    for _ in 0..40 {
        bomb.extend(b"h\x00h\x00\x86q\x00");
    }
    bomb.push(b'.');
    assert!(pickle::load(&bomb).is_err());
}

#[test]
fn a_zip_bomb_and_random_bytes_are_refused() {
    let zeros = vec![0u8; 50 << 20];
    let z = zip_with(&[("a/data.pkl", &zeros)], true);
    assert!(z.len() < 1 << 20);
    assert!(err(&z).contains("inflates beyond"));
    let random: Vec<u8> = (0..10_000u32).map(|i| (i.wrapping_mul(2654435761) >> 7) as u8).collect();
    assert!(err(&random).contains("not a zip archive"));
    let real = std::fs::read(fixture("small.pth")).unwrap();
    assert!(checkpoint::parse(&real[..real.len() / 3], Ok(Config::default())).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 3000, ..ProptestConfig::default() })]

    /// The real data.pkl with flipped bytes and cuts: errors, never a panic.
    #[test]
    fn mutated_pickles_are_errors_not_panics(flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6), cut in any::<usize>()) {
        let real = std::fs::read(fixture("small.pth")).unwrap();
        let mut z = zip::ZipArchive::new(std::io::Cursor::new(&real[..])).unwrap();
        let mut pkl = Vec::new();
        std::io::Read::read_to_end(&mut z.by_name("small/data.pkl").unwrap(), &mut pkl).unwrap();
        for (i, v) in flips {
            let n = pkl.len();
            pkl[i % n] ^= v;
        }
        let n = pkl.len();
        pkl.truncate(cut % (n + 1));
        let _ = pickle::load(&pkl);
    }
}

#[test]
fn state_dicts_under_model_or_state_dict_keys_parameters_and_dtypes() {
    let read = |n: &str| checkpoint::parse(&std::fs::read(fixture(n)).unwrap(), Ok(Config::default())).unwrap().tensors;
    // torch.save({"epoch": 3, "lr": 1e-3, "best": None, "flags": [...], "model": sd})
    let t = read("wrapped_model.pth");
    let a: Vec<f32> = (0..6).map(|i| i as f32 / 4.0).collect();
    assert_eq!(t["a"].shape, vec![2, 3]);
    assert_eq!(t["a"].data, a);
    // `t` is a.t(): a non-contiguous view of a's storage.
    assert_eq!(t["t"].shape, vec![3, 2]);
    assert_eq!(t["t"].data, vec![a[0], a[3], a[1], a[4], a[2], a[5]]);
    assert_eq!((t["b"].shape.clone(), t["b"].data.clone()), (vec![2], vec![1.5, -2.25])); // bf16
    assert_eq!((t["c"].shape.clone(), t["c"].data.clone()), (vec![], vec![7.0])); // int64 scalar
                                                                                  // {"state_dict": {k: nn.Parameter}, "optimizer": {...}}
    let p = read("wrapped_params.pth");
    assert_eq!(p["a"].data, a);
    assert_eq!(p["b"].data, vec![1.5, -2.25]);
    assert_eq!(p.len(), 2);
}

#[test]
fn the_checkpoint_and_the_reference_exports_safetensors_load_identically() {
    let pth = load_fixture();
    let st = imagemanip_weights::load(&fixture("small.safetensors"), false).unwrap();
    assert_eq!(st.config, pth.config);
    assert!(!st.trained);
    assert_eq!(st.tensors.len(), pth.tensors.len());
    for (n, t) in &pth.tensors {
        assert_eq!(&st.tensors[n], t, "{n}");
    }
}

#[test]
fn memo_puts_and_large_byte_strings_are_charged_to_the_copy_budget() {
    // A 1000-element list memoised 100 000 times: each PUT copies the list.
    let mut puts = b"\x80\x02](".to_vec();
    for _ in 0..1000 {
        puts.extend(b"K\x01");
    }
    puts.push(b'e');
    for _ in 0..100_000 {
        puts.extend(b"q\x00");
    }
    puts.push(b'.');
    let t = std::time::Instant::now();
    let e = pickle::load(&puts).unwrap_err();
    assert!(e.to_string().contains("expands far beyond") && e.kind == pickle::PickleErrorKind::Limit, "{e:?}");
    assert!(t.elapsed() < std::time::Duration::from_secs(5), "refused, but only after {:?}", t.elapsed());
    // A 1 MB byte string fetched 1000 times: a gigabyte, were a byte string one node.
    let mut gets = b"\x80\x02B".to_vec();
    gets.extend((1u32 << 20).to_le_bytes());
    gets.extend(vec![0u8; 1 << 20]);
    gets.extend(b"q\x00");
    for _ in 0..1000 {
        gets.extend(b"h\x00");
    }
    gets.push(b'.');
    let e = pickle::load(&gets).unwrap_err();
    assert!(e.to_string().contains("expands far beyond") && e.kind == pickle::PickleErrorKind::Limit, "{e:?}");
}

#[test]
fn a_pickle_past_the_size_bound_is_refused_before_its_opcodes_run() {
    // Every opcode is at least a byte: the size bound is the opcode bound.
    let mut ops = b"\x80\x02".to_vec();
    ops.resize(pickle::MAX_PICKLE_BYTES + 1, b'N'); // NONE, pushed again and again
    let e = pickle::load(&ops).unwrap_err();
    assert_eq!(e.kind, pickle::PickleErrorKind::Limit);
    let e = e.to_string();
    assert!(e.contains("at most") && e.contains(&pickle::MAX_PICKLE_BYTES.to_string()), "{e}");
}

#[test]
fn entries_that_together_inflate_beyond_the_archive_are_refused() {
    use std::io::Read;
    let real = std::fs::read(fixture("small.pth")).unwrap();
    let mut z = zip::ZipArchive::new(std::io::Cursor::new(&real[..])).unwrap();
    let mut entries = Vec::new();
    for i in 0..z.len() {
        let mut f = z.by_index(i).unwrap();
        let name = f.name().unwrap().to_string();
        let mut b = Vec::new();
        f.read_to_end(&mut b).unwrap();
        // Each storage padded with zeros (views stay inside): compressed, almost free.
        if name.contains("/data/") {
            b.resize(b.len().max(3 << 20), 0);
        }
        entries.push((name, b));
    }
    let refs: Vec<(&str, &[u8])> = entries.iter().map(|(n, b)| (n.as_str(), b.as_slice())).collect();
    let bomb = zip_with(&refs, true);
    let largest = entries.iter().map(|(_, b)| b.len()).max().unwrap();
    assert!(largest < bomb.len(), "each entry alone inflates to less than the archive ({largest} < {})", bomb.len());
    let total: usize = entries.iter().map(|(_, b)| b.len()).sum();
    assert!(total > 10 * bomb.len());
    let e = err(&bomb);
    assert!(e.contains("inflates beyond the archive") && e.contains("with the entries before it"), "{e}");
}
