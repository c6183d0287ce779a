//! The whole pipeline against the oracle's (weights/python/imagemanip_ref/pipeline.py),
//! on the checkpoint fixture, random weights and the bundled trained weights, on u8 frames of another size than the network's, two views at different poses:
//! D1, A1, D2, A2 within 1e-4 of their scale; p1 and p exactly (when the oracle's
//! margin between its best and second pixel exceeds the tolerance); X1, n1, every
//! candidate's pose, encoding and score, the chosen view; the token matches of every
//! fused level; the contact point, every proposal's critic score, the chosen proposal
//! and the action's rotation. On every ISA path, with every conv direct, with direct-f16
//! and with each Winograd tile (F(2x2, 3x3), F(4x4, 3x3)) wherever it applies.

use imagemanip_kernels::{ConvAlgo, ConvChoice, Isa};
use imagemanip_runtime::geometry::{pose_from_matrix, Intrinsics};
use imagemanip_runtime::input::Frame;
use imagemanip_runtime::pipeline::Pipeline;
use imagemanip_runtime::plan::TwoViewPlan;
use nalgebra::Matrix4;
use std::path::Path;

mod support;
use support::{oracle, read, write_npy_f32, write_npy_u8};

#[test]
fn pipeline_matches_the_oracle() {
    let dir = std::env::temp_dir().join(format!("imagemanip-prior-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // The checkpoint fixture (small weights: nearly flat maps) and a He-style random
    // initialisation of the same config (maps with structure, so argmax means something).
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/fixtures/small.safetensors");
    let cfg = imagemanip_weights::load(&fixture, false).unwrap().config;
    let random = dir.join("random.safetensors");
    imagemanip_weights::file::write(&random, &cfg, false, "test", &imagemanip_weights::init::random(&cfg, 11), false)
        .unwrap();
    // And the bundled trained weights (docs/TRAINING.md), f16 on disk, f32 in memory.
    // train.sh checks a new export here before it replaces the bundled file.
    let trained = std::env::var_os("IMAGEMANIP_TRAINED_WEIGHTS").map(std::path::PathBuf::from).unwrap_or_else(|| {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/trained/imagemanip-v1-128.safetensors")
    });
    assert!(imagemanip_weights::load(&trained, false).unwrap().trained, "{}: not marked trained", trained.display());
    let mut compared = 0;
    // The random file is f32, the other two hold their conv weights in f16.
    for (wpath, f16) in [(fixture, true), (random, false), (trained, true)] {
        compared += case(&dir, &wpath, f16);
    }
    let runs = 3 * 3 * Isa::available().len();
    println!("p1 compared exactly in {compared} of {runs} runs (the rest were ties within tolerance)");
    assert!(compared >= 3, "the random weights must give an argmax with a margin");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A path and an algorithm choice, named in what the test prints.
#[derive(Clone, Copy)]
struct Named(Isa, ConvChoice);

impl Named {
    fn name(&self) -> String {
        format!("{} {:?}", self.0.name(), self.1)
    }
}

/// View 1, a textured pattern, and view 2: the same scene shifted by 3 px (a different
/// image), as if from a moved camera.
fn views(fw: usize, fh: usize) -> (Vec<u8>, Vec<u8>) {
    let img: Vec<u8> = (0..fw * fh * 3)
        .map(|i| {
            let (y, x, c) = (i / (3 * fw), (i / 3) % fw, i % 3);
            (128.0 + 80.0 * ((x as f64 * 0.3 + c as f64).sin() * (y as f64 * 0.2).cos()) + ((i * 7919) % 37) as f64)
                as u8
        })
        .collect();
    let img2: Vec<u8> = (0..fw * fh * 3).map(|i| img[(i + 9) % img.len()]).collect();
    (img, img2)
}

/// The numpy pipeline on the two views, its results in `out`.
fn run_oracle(wpath: &Path, [i1, i2]: [&Path; 2], pose_s: &str, pose2_s: &str, zf: &Path, out: &Path) {
    oracle(
        "pipeline",
        &[
            "--weights".as_ref(),
            wpath.as_os_str(),
            "--image1".as_ref(),
            i1.as_os_str(),
            "--image2".as_ref(),
            i2.as_os_str(),
            "--intrinsics".as_ref(),
            "70,70,40,24".as_ref(),
            "--pose1".as_ref(),
            pose_s.as_ref(),
            "--pose2".as_ref(),
            pose2_s.as_ref(),
            "--z".as_ref(),
            zf.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
        ],
    );
}

/// p1 is exact whenever the oracle's best pixel wins by more than the tolerance;
/// whether it was compared.
fn p1_matches(o: &safetensors::SafeTensors<'_>, p1_got: (usize, usize), isa: Named) -> bool {
    let a1 = read(o, "A1");
    let mut sorted = a1.clone();
    sorted.sort_by(|a, b| b.total_cmp(a));
    let margin = sorted[0] - sorted[1];
    let p1 = read(o, "p1");
    if margin > 1e-4 * sorted[0] {
        assert_eq!((p1_got.0 as f64, p1_got.1 as f64), (p1[0], p1[1]), "{}: p1", isa.name());
        true
    } else {
        println!("{}: p1 margin {margin:e} below tolerance, p1 not compared", isa.name());
        false
    }
}

/// A candidate's camera pose as a row-major 4x4 (the oracle's form).
fn row_major_pose(c: &imagemanip_runtime::geometry::Candidate) -> Vec<f64> {
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&c.rotation);
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&c.centre);
    m.transpose().iter().copied().collect()
}

/// One weights file on every ISA path; returns how many runs compared p1 exactly.
/// `f16`: the file stores its conv weights in f16 (direct-f16 then packs every conv
/// without an upsampled source).
fn case(dir: &Path, wpath: &Path, f16: bool) -> usize {
    let w = imagemanip_weights::load(wpath, false).unwrap();
    let mut compared = 0;
    let (fw, fh) = (80usize, 48usize);
    let (img, img2) = views(fw, fh);
    let (i1, i2, out, zf) = (dir.join("i1.npy"), dir.join("i2.npy"), dir.join("out.safetensors"), dir.join("z.npy"));
    write_npy_u8(&i1, &[fh, fw, 3], &img);
    write_npy_u8(&i2, &[fh, fw, 3], &img2);
    let cfg = w.config.clone();
    let mut rng = imagemanip_weights::init::SplitMix::new(5);
    let z: Vec<f32> = (0..cfg.num_proposals * cfg.z_dim).map(|_| rng.normal() as f32).collect();
    write_npy_f32(&zf, &[cfg.num_proposals, cfg.z_dim], &z);
    let k = Intrinsics { fx: 70.0, fy: 70.0, cx: 40.0, cy: 24.0 };
    // Camera looking along world +x from 0.5 m up.
    let pose = [0.0, 0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0];
    let pose_s = pose.map(|v| v.to_string()).join(",");
    // View 2: 3 cm to the side and turned 2 degrees about world z.
    let (c, sn) = (2f64.to_radians().cos(), 2f64.to_radians().sin());
    let rz = Matrix4::new(c, -sn, 0.0, 0.0, sn, c, 0.0, 0.03, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let pose2 = rz * Matrix4::from_row_slice(&pose);
    let pose2_s = pose2.transpose().iter().map(|v| v.to_string()).collect::<Vec<_>>().join(",");
    run_oracle(wpath, [&i1, &i2], &pose_s, &pose2_s, &zf, &out);
    let bytes = std::fs::read(&out).unwrap();
    let o = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let pose1 = Matrix4::from_row_slice(&pose);
    let frame = Frame::new(&img, fw, fh, 3 * fw).unwrap();
    let frame2 = Frame::new(&img2, fw, fh, 3 * fw).unwrap();
    let runs = Isa::available().into_iter().flat_map(|isa| {
        [ConvChoice::Direct, ConvChoice::DirectF16, ConvChoice::Winograd, ConvChoice::Winograd4].map(|c| (isa, c))
    });
    for (isa, choice) in runs {
        let packed = imagemanip_weights::pack::pack_with(&w, isa, choice).unwrap();
        if choice == ConvChoice::DirectF16 {
            let got = packed.all_convs().filter(|c| c.algo() == ConvAlgo::DirectF16).count();
            let eligible = packed.all_convs().filter(|c| !c.spec().has_upsample()).count();
            assert_eq!(got, if f16 { eligible } else { 0 }, "{} {}: direct-f16 convs", wpath.display(), isa.name());
        }
        let mut pipe = Pipeline::new(TwoViewPlan::from_packed(packed, 2).unwrap(), 5.0);
        let isa = Named(isa, choice);
        let g = pipe.global_prior(&frame, &k, &pose_from_matrix(&pose1).unwrap()).unwrap();
        let close = |name: &str, got: &[f64], tol: f64| {
            let want = read(&o, name);
            assert_eq!(got.len(), want.len(), "{name}");
            let scale = want.iter().fold(0.0f64, |a, v| a.max(v.abs())).max(1e-9);
            let err = got.iter().zip(&want).fold(0.0f64, |a, (g, w)| a.max((g - w).abs()));
            println!("{} {name}: max error {err:.2e} (scale {scale:.3})", isa.name());
            assert!(err <= tol * scale, "{}: {name} differs by {err:e} (scale {scale})", isa.name());
        };
        let f64s = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
        // The resize and the normalisation, held to f32 rounding (the oracle's are f64).
        let mut input = || {
            let t = pipe.prior.plan.take_input();
            let x = f64s(&t.to_chw());
            pipe.prior.plan.put_input(t);
            x
        };
        close("x1", &input(), 1e-6);
        let prior = &pipe.prior;
        close("D1", &f64s(prior.plan.depth()), 1e-4);
        close("A1", &f64s(prior.plan.affordance()), 1e-4);
        compared += p1_matches(&o, g.p1, isa) as usize;
        // X1 is D1 at p1 along p1's ray: it carries D1's relative error, so D1's bound.
        close("X1", g.x1.as_slice(), 1e-4);
        close("n1", g.n1.as_slice(), 1e-4);
        let poses: Vec<f64> = prior.candidates.iter().flat_map(row_major_pose).collect();
        close("candidate_poses", &poses, 1e-4);
        close("candidate_encodings", &prior.candidates.iter().flat_map(|c| c.encoding).collect::<Vec<_>>(), 1e-4);
        close("candidate_scores", &prior.candidates.iter().map(|c| c.score as f64).collect::<Vec<_>>(), 1e-4);
        assert_eq!(g.best as f64, read(&o, "best_view")[0], "{}: best view", isa.name());

        pipe.refine(&frame2, &k, &pose_from_matrix(&pose2).unwrap()).unwrap();
        let t = pipe.prior.plan.take_input();
        close("x2", &f64s(&t.to_chw()), 1e-6);
        pipe.prior.plan.put_input(t);
        let mut fused_tokens = 0;
        for (li, s) in cfg.fusion_strides.iter().enumerate() {
            let want = read(&o, &format!("matches_s{s}"));
            let got: Vec<f64> = pipe.fusion.matches[li].iter().map(|&m| m as f64).collect();
            let differ = got.iter().zip(&want).filter(|(a, b)| a != b).count();
            let fused = got.iter().filter(|&&m| m >= 0.0).count();
            fused_tokens += fused;
            println!("{} matches s{s}: {differ} of {} tokens differ, {fused} fused", isa.name(), want.len());
            assert_eq!(differ, 0, "{}: token matches at s{s}", isa.name());
        }
        assert!(fused_tokens > 0, "no token was fused: the test would not test fusion");
        close("A2", &f64s(pipe.affordance()), 1e-4);
        // The decision computes D2 at its contact pixel only; X is lifted with it.
        let act = pipe.act_with(&z).unwrap();
        close("X", act.point.as_slice(), 1e-4);
        pipe.map_depth2().unwrap();
        close("D2", &f64s(pipe.depth2().unwrap()), 1e-4);
        close("proposal_scores", &f64s(pipe.proposal_scores()), 1e-4);
        let ps = read(&o, "proposal_scores");
        let mut sorted = ps.clone();
        sorted.sort_by(|a, b| b.total_cmp(a));
        if sorted[0] - sorted[1] > 1e-4 {
            assert_eq!(act.proposal as f64, read(&o, "best_proposal")[0], "{}: best proposal", isa.name());
            close("action_rotation", &act.rotation.transpose().iter().copied().collect::<Vec<_>>(), 1e-4);
        }
    }
    compared
}
