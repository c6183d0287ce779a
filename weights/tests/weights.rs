//! Loading, the contract check and folding, against files this test writes.

use imagemanip_kernels::reference::{self as r, Chw};
use imagemanip_kernels::{Act, Isa};
use imagemanip_weights::file::{self, StoredTensor};
use imagemanip_weights::pack::{fold, pack, BN_EPS};
use imagemanip_weights::{contract, init, Config, WeightsError};
use proptest::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// A file in the temp dir, removed when dropped (a full ResNet-18 is ~45 MB).
struct TmpFile(PathBuf);

impl Drop for TmpFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

impl AsRef<std::path::Path> for TmpFile {
    fn as_ref(&self) -> &std::path::Path {
        &self.0
    }
}

impl std::ops::Deref for TmpFile {
    type Target = std::path::Path;
    fn deref(&self) -> &std::path::Path {
        &self.0
    }
}

fn tmp(name: &str) -> TmpFile {
    let d = std::env::temp_dir().join(format!("imagemanip-weights-test-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    TmpFile(d.join(name))
}

/// A small config: input 64x64 and a narrow decoder (the encoder is always ResNet-18).
fn small() -> Config {
    Config {
        input_hw: [64, 64],
        decoder_channels: [32, 16, 16, 8, 8],
        head_hidden: 16,
        policy_hidden: 32,
        ..Config::default()
    }
}

fn write(name: &str, c: &Config, t: &BTreeMap<String, StoredTensor>) -> TmpFile {
    let p = tmp(name);
    file::write(&p, c, false, "test", t, false).unwrap();
    p
}

fn problems(p: &std::path::Path) -> Vec<String> {
    match imagemanip_weights::load(p, false) {
        Err(WeightsError::Contract(v)) => v,
        Err(e) => vec![e.to_string()],
        Ok(_) => vec![],
    }
}

#[test]
fn the_default_network_has_the_anchored_parameter_count() {
    // anchors.md: encoder + decoder + pixel heads = 14.3 M parameters.
    let c = Config::default();
    let n: usize = contract::expected(&c)
        .iter()
        .filter(|t| t.name.starts_with("encoder.") || t.name.starts_with("decoder.") || t.name.contains("_head."))
        .map(|t| t.shape.iter().product::<usize>())
        .sum();
    assert!((14_200_000..14_400_000).contains(&n), "{n}");
}

/// The contract and the layers come from one topology: every tensor a file must hold
/// is read by exactly one layer, and every layer's tensors are in the contract.
#[test]
fn every_contract_tensor_belongs_to_exactly_one_layer() {
    use imagemanip_weights::contract::BN_PARTS;
    for c in [Config::default(), small()] {
        let net = imagemanip_weights::Topology::of(&c);
        let mut read: Vec<String> = Vec::new();
        for conv in &net.convs {
            read.push(format!("{}.weight", conv.weight));
            match &conv.bn {
                Some(bn) => read.extend(BN_PARTS.iter().map(|p| format!("{bn}.{p}"))),
                None => read.push(format!("{}.bias", conv.weight)),
            }
        }
        for h in &net.heads {
            read.extend([&h.hidden, &h.out].iter().flat_map(|l| [format!("{l}.weight"), format!("{l}.bias")]));
        }
        for l in net.view_scorer.iter().chain(&net.actor).chain(&net.critic) {
            read.extend([format!("{}.weight", l.name), format!("{}.bias", l.name)]);
        }
        let mut expected: Vec<String> = contract::expected(&c).into_iter().map(|t| t.name).collect();
        assert_eq!(expected.len(), 172 + 2 * c.fusion_strides.len(), "178 with the default three fusion levels");
        read.sort();
        expected.sort();
        assert_eq!(read, expected);
    }
}

#[test]
fn init_then_load_round_trips_in_f32_and_f16() {
    let c = small();
    let t = init::random(&c, 7);
    let p = write("ok.safetensors", &c, &t);
    let w = imagemanip_weights::load(&p, false).unwrap();
    assert_eq!(w.config, c);
    assert!(!w.trained);
    assert_eq!(w.tensors, t);
    let h = tmp("half.safetensors");
    file::write(&h, &c, true, "half", &t, true).unwrap();
    let wh = imagemanip_weights::load(&h, false).unwrap();
    assert!(wh.trained);
    for (n, a) in &t {
        for (x, y) in a.data.iter().zip(&wh.tensors[n].data) {
            // f16 keeps 11 significant bits.
            assert!((x - y).abs() <= x.abs() * 1e-3 + 1e-7, "{n}: {x} vs {y}");
        }
    }
    assert!(std::fs::metadata(&h).unwrap().len() < std::fs::metadata(&p).unwrap().len() * 6 / 10);
}

#[test]
fn each_defect_is_refused_with_a_message_naming_it() {
    let c = small();
    let good = init::random(&c, 1);
    let mut cases: Vec<(&str, TmpFile, &str)> = Vec::new();

    let mut t = good.clone();
    t.remove("decoder.blocks.2.conv2.0.weight");
    cases.push(("missing", write("missing.safetensors", &c, &t), "decoder.blocks.2.conv2.0.weight: missing"));

    let mut t = good.clone();
    t.insert("actor.2.weight".into(), StoredTensor { shape: vec![7, 32], data: vec![0.0; 224] });
    cases.push(("shape", write("shape.safetensors", &c, &t), "actor.2.weight: shape [7, 32], expected [6, 32]"));

    let mut t = good.clone();
    t.get_mut("encoder.layer3.1.conv2.weight").unwrap().data[5] = f32::NAN;
    cases.push(("nan", write("nan.safetensors", &c, &t), "encoder.layer3.1.conv2.weight: value NaN at index 5"));

    let mut t = good.clone();
    t.get_mut("encoder.bn1.running_var").unwrap().data[3] = 0.0;
    cases.push(("var", write("var.safetensors", &c, &t), "encoder.bn1.running_var: variance 0 at index 3"));

    let mut t = good.clone();
    t.insert("encoder.fc.weight".into(), StoredTensor { shape: vec![2, 2], data: vec![0.0; 4] });
    cases.push(("extra", write("extra.safetensors", &c, &t), "encoder.fc.weight: unexpected tensor"));

    let v2 = Config { version: "imagemanip-v2".into(), ..c.clone() };
    let p = tmp("version.safetensors");
    // Write by hand: the writer's Config would refuse nothing, the reader must.
    file::write(&p, &v2, false, "", &good, false).unwrap();
    cases.push(("version", p, "version \"imagemanip-v2\" is not one this runtime knows (imagemanip-v1)"));

    let ok = write("trunc-src.safetensors", &c, &good);
    let bytes = std::fs::read(&ok).unwrap();
    let tr = tmp("truncated.safetensors");
    std::fs::write(&tr, &bytes[..bytes.len() / 2]).unwrap();
    cases.push(("truncated", tr, "not a readable weights file"));

    let rb = tmp("random.safetensors");
    std::fs::write(&rb, (0..4096u32).map(|i| (i.wrapping_mul(2654435761) >> 13) as u8).collect::<Vec<_>>()).unwrap();
    cases.push(("random bytes", rb, "not a readable weights file"));

    for (what, path, want) in cases {
        let p = problems(&path);
        assert!(p.iter().any(|m| m.contains(want)), "{what}: {p:?}");
    }
}

#[test]
fn all_problems_are_reported_at_once() {
    let c = small();
    let mut t = init::random(&c, 2);
    t.remove("critic.0.bias");
    t.get_mut("view_scorer.0.weight").unwrap().data[0] = f32::INFINITY;
    t.insert("junk".into(), StoredTensor { shape: vec![1], data: vec![1.0] });
    let p = problems(&write("many.safetensors", &c, &t));
    assert_eq!(p.len(), 3, "{p:?}");
}

#[test]
fn pytorch_batchnorm_counters_are_accepted_and_dropped() {
    let c = small();
    let mut t = init::random(&c, 3);
    t.insert("encoder.bn1.num_batches_tracked".into(), StoredTensor { shape: vec![], data: vec![100.0] });
    let w = imagemanip_weights::load(&write("nbt.safetensors", &c, &t), false).unwrap();
    assert!(!w.tensors.contains_key("encoder.bn1.num_batches_tracked"));
}

#[test]
fn folding_equals_conv_then_batchnorm() {
    let (oc, ic, k, h) = (5, 3, 3, 6);
    let mut rng = init::SplitMix::new(9);
    let mut v = |n: usize, a: f64, b: f64| (0..n).map(|_| (a + b * rng.uniform()) as f32).collect::<Vec<f32>>();
    let w = StoredTensor { shape: vec![oc, ic, k, k], data: v(oc * ic * k * k, -1.0, 2.0) };
    let (g, b, m, var) = (v(oc, 0.5, 1.0), v(oc, -0.3, 0.6), v(oc, -0.2, 0.4), v(oc, 0.3, 1.0));
    let x = Chw { c: ic, h, w: h, data: v(ic * h * h, -1.0, 2.0) };
    let (conv, _) = r::conv2d(&x, &w.data, None, oc, k, 1, 1, None, Act::None);
    let f = fold(&w, &g, &b, &m, &var);
    let (got, _) = r::conv2d(&x, &f.weight, Some(&f.bias), oc, k, 1, 1, None, Act::None);
    for o in 0..oc {
        for i in 0..h * h {
            let y = conv.data[o * h * h + i];
            let bn = (y - m[o]) / (var[o] + BN_EPS).sqrt() * g[o] + b[o];
            assert!((got.data[o * h * h + i] - bn).abs() < 1e-5, "channel {o}");
        }
    }
}

#[test]
fn the_whole_model_packs_on_every_path() {
    let c = small();
    let w = imagemanip_weights::load(&write("pack.safetensors", &c, &init::random(&c, 4)), false).unwrap();
    for isa in Isa::available() {
        let m = pack(&w, isa).unwrap();
        // 20 encoder convs (incl. 3 downsamples), 10 decoder convs, 3 fusion convs.
        assert_eq!(m.convs.len(), 20 + 10 + 3, "{}", isa.name());
        // The MLPs' first layers split after the view's features (s32 mean, P).
        let f = c.feature_dim();
        let firsts = [&m.view_scorer.0, &m.actor.0, &m.critic.0].map(|l| (l.in_features(), l.shared_features()));
        assert_eq!(firsts, [(512 + f + 8, 512 + f), (f + c.z_dim, f), (f + 6, f)], "{}", isa.name());
        assert_eq!(m.heads.heads(), 2);
        assert!(m.packed_bytes() > 4 * 11_000_000);
    }
}

/// Auto's Winograd weights stay within the budget given: none at 0, all of auto's
/// choice without one, and at half of what that choice adds, at most half.
#[test]
fn auto_keeps_its_winograd_weights_within_the_budget() {
    use imagemanip_kernels::{ConvAlgo, ConvChoice};
    use imagemanip_weights::pack::{pack_within, PackedModel};
    let c = small();
    // Stored in f16 as the bundled weights are: direct-f16 is direct's packing.
    let p = tmp("budget.safetensors");
    file::write(&p, &c, false, "test", &init::random(&c, 5), true).unwrap();
    let w = imagemanip_weights::load(&p, false).unwrap();
    let winograd = |m: &PackedModel| {
        m.all_convs().filter(|c| matches!(c.algo(), ConvAlgo::Winograd | ConvAlgo::Winograd4)).count()
    };
    for isa in Isa::available() {
        let free = pack_within(&w, isa, ConvChoice::Auto, usize::MAX).unwrap();
        let none = pack_within(&w, isa, ConvChoice::Auto, 0).unwrap();
        assert_eq!(winograd(&none), 0, "{}: a budget of 0 leaves no Winograd conv", isa.name());
        // Over direct's packing of the same conv (convs and skip sums in one order).
        let extra = |m: &PackedModel| -> usize {
            m.all_convs().zip(none.all_convs()).map(|(a, b)| a.packed_bytes().saturating_sub(b.packed_bytes())).sum()
        };
        let all = extra(&free);
        println!("{}: {} Winograd convs add {all} bytes", isa.name(), winograd(&free));
        if all > 0 {
            let half = pack_within(&w, isa, ConvChoice::Auto, all / 2).unwrap();
            assert!(extra(&half) <= all / 2, "{}: {} bytes over a budget of {}", isa.name(), extra(&half), all / 2);
        }
    }
}

/// A small, valid safetensors image for the fuzzer (the parser path is the same).
fn small_image() -> Vec<u8> {
    let mut t = BTreeMap::new();
    t.insert("a".to_string(), StoredTensor { shape: vec![2, 3], data: vec![1.0; 6] });
    t.insert("encoder.bn1.running_var".to_string(), StoredTensor { shape: vec![4], data: vec![0.5; 4] });
    let p = tmp("fuzz-seed.safetensors");
    file::write(&p, &small(), false, "fuzz", &t, true).unwrap();
    std::fs::read(p).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    /// Mutated files: flipped bytes, truncation, lying lengths. Never a panic.
    #[test]
    fn mutated_files_are_errors_not_panics(flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8), cut in any::<usize>(), len in any::<u64>(), lie in any::<bool>()) {
        let mut b = small_image();
        for (i, v) in flips {
            let n = b.len();
            b[i % n] ^= v;
        }
        if lie {
            b[..8].copy_from_slice(&len.to_le_bytes());
        }
        let n = b.len();
        b.truncate(cut % (n + 1));
        if let Ok(raw) = file::parse(&b) {
            let _ = imagemanip_weights::check::check(raw, false);
        }
    }
}

#[test]
fn finite_weights_that_overflow_when_folded_are_refused_naming_the_tensor() {
    let c = small();
    let mut t = init::random(&c, 7);
    // Finite and positive, so the contract check passes; folded, gamma / sqrt(var + eps)
    // is 3e38 / 3.2e-3, past f32.
    t.get_mut("encoder.bn1.weight").unwrap().data[0] = 3.0e38;
    t.get_mut("encoder.bn1.running_var").unwrap().data[0] = 1e-30;
    let p = write("overflow.safetensors", &c, &t);
    let w = imagemanip_weights::load(&p, false).expect("each value is finite: the contract passes it");
    let e = pack(&w, Isa::from_env().unwrap()).err().expect("refused").to_string();
    assert!(e.contains("encoder.conv1.weight folded with encoder.bn1") && e.contains("not finite"), "{e}");
}

mod primitives {
    use super::*;
    use imagemanip_weights::config::Primitive;
    use imagemanip_weights::primitives::PrimitiveWeightsError as E;
    use imagemanip_weights::PrimitiveWeights;

    fn file_for(name: &str, primitive: Option<Primitive>, hw: usize) -> TmpFile {
        let c = Config { primitive, input_hw: [hw, hw], ..small() };
        write(name, &c, &init::random(&c, 3))
    }

    #[test]
    fn the_key_round_trips_and_an_unknown_primitive_is_refused() {
        let c = Config { primitive: Some(Primitive::Pull), ..small() };
        assert!(c.to_json().contains(r#""primitive":"pull""#), "{}", c.to_json());
        assert_eq!(Config::from_json(&c.to_json()).unwrap(), c);
        // Files without the key stay valid and serve both tasks.
        assert!(!small().to_json().contains("primitive"));
        assert!(small().serves(Primitive::Push) && small().serves(Primitive::Pull));
        let err = Config::from_json(r#"{"primitive": "shove"}"#).unwrap_err().to_string();
        assert!(err.contains("unknown variant `shove`"), "{err}");
    }

    #[test]
    fn each_task_gets_its_file_and_a_task_no_file_serves_is_named() {
        let (push, pull) = (
            file_for("p-push.safetensors", Some(Primitive::Push), 64),
            file_for("p-pull.safetensors", Some(Primitive::Pull), 64),
        );
        let set = PrimitiveWeights::load(&[pull.to_path_buf(), push.to_path_buf()]).unwrap();
        assert_eq!(set.for_task(Primitive::Push).unwrap().0, &*push);
        assert_eq!(set.for_task(Primitive::Pull).unwrap().0, &*pull);
        assert_eq!(set.for_task(Primitive::Pull).unwrap().1.config.primitive, Some(Primitive::Pull));
        set.check_tasks(&[Primitive::Push, Primitive::Pull]).unwrap();

        let only_push = PrimitiveWeights::load(&[push.to_path_buf()]).unwrap();
        let err = only_push.check_tasks(&[Primitive::Push, Primitive::Pull]).unwrap_err();
        assert!(matches!(err, E::NoneServes { task: Primitive::Pull, .. }), "{err}");
        let msg = err.to_string();
        assert!(
            msg.contains("no weights file serves the pull task") && msg.contains("p-push.safetensors (push)"),
            "{msg}"
        );

        let both = file_for("p-both.safetensors", None, 64);
        let set = PrimitiveWeights::load(&[both.to_path_buf()]).unwrap();
        assert_eq!(set.for_task(Primitive::Pull).unwrap().0, &*both);
        assert!(set.describe().contains("(push and pull)"), "{}", set.describe());
    }

    #[test]
    fn two_files_for_one_task_or_two_sizes_are_refused() {
        let (a, b) = (
            file_for("q-a.safetensors", Some(Primitive::Push), 64),
            file_for("q-b.safetensors", Some(Primitive::Push), 64),
        );
        let err = PrimitiveWeights::load(&[a.to_path_buf(), b.to_path_buf()]).unwrap_err();
        assert!(matches!(err, E::TwoServe { task: Primitive::Push, .. }), "{err}");
        assert!(err.to_string().contains("both serve the push task"), "{err}");
        // A file for both tasks beside one for pull: which answers a pull is ambiguous.
        let both = file_for("q-both.safetensors", None, 64);
        let pull = file_for("q-pull.safetensors", Some(Primitive::Pull), 64);
        let err = PrimitiveWeights::load(&[both.to_path_buf(), pull.to_path_buf()]).unwrap_err();
        assert!(matches!(err, E::TwoServe { task: Primitive::Pull, .. }), "{err}");
        let big = file_for("q-big.safetensors", Some(Primitive::Pull), 96);
        let err = PrimitiveWeights::load(&[a.to_path_buf(), big.to_path_buf()]).unwrap_err();
        assert!(matches!(err, E::Sizes { .. }) && err.to_string().contains("one input size"), "{err}");
        assert!(matches!(PrimitiveWeights::load(&[]).unwrap_err(), E::NoFiles));
        let err = PrimitiveWeights::load(&[a.to_path_buf(), tmp("absent.safetensors").to_path_buf()]).unwrap_err();
        assert!(matches!(err, E::Load { .. }) && err.to_string().contains("absent.safetensors"), "{err}");
    }
}
