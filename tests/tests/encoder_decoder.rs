//! A miniature imagemanip-v1 (stem, max pool, a residual block, a stride-2 block with
//! a 1x1 downsample, a U-Net block with fused upsample and skip, both pixel heads)
//! chained through the kernels with the buffer hand-offs a runtime uses, against the
//! same chain in the naive reference. Errors compound through the layers here, so
//! the tolerance is relative to each map's scale rather than the per-kernel bound.

use imagemanip_kernels::reference::{self as r, Chw};
use imagemanip_kernels::*;

fn data(n: usize, seed: u64, scale: f32) -> Vec<f32> {
    let mut s = seed | 1;
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0) * scale
        })
        .collect()
}

struct Layer {
    spec: ConvSpec,
    w: Vec<f32>,
    b: Vec<f32>,
}

fn layer(sources: &[(usize, bool)], oc: usize, k: usize, s: usize, act: Act, seed: u64) -> Layer {
    let spec = ConvSpec {
        sources: sources.iter().map(|&(c, u)| SourceSpec { channels: c, upsample: u }).collect(),
        out_channels: oc,
        kernel: k,
        stride: s,
        pad: k / 2,
        act,
    };
    let fan_in = spec.in_channels() * k * k;
    // He-like scale keeps activations O(1) through the chain.
    let w = data(oc * fan_in, seed, (3.0 / fan_in as f32).sqrt());
    let b = data(oc, seed ^ 99, 0.1);
    Layer { spec, w, b }
}

fn reference(l: &Layer, x: &Chw, res: Option<&Chw>) -> Chw {
    let s = &l.spec;
    r::conv2d(x, &l.w, Some(&l.b), s.out_channels, s.kernel, s.stride, s.pad, res, s.act).0
}

fn max_rel_err(got: &[f32], want: &[f32]) -> f64 {
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs() as f64)).max(1e-12);
    got.iter().zip(want).map(|(g, w)| (g - w).abs() as f64 / scale).fold(0.0, f64::max)
}

#[test]
fn mini_network_matches_the_reference_chain() {
    let (h, w) = (64, 96);
    let img = Chw { c: 3, h, w, data: data(3 * h * w, 1, 1.0) };
    let stem = layer(&[(3, false)], 32, 7, 2, Act::Relu, 2);
    let b1a = layer(&[(32, false)], 32, 3, 1, Act::Relu, 3);
    let b1b = layer(&[(32, false)], 32, 3, 1, Act::Relu, 4);
    let b2a = layer(&[(32, false)], 48, 3, 2, Act::Relu, 5);
    let b2b = layer(&[(48, false)], 48, 3, 1, Act::Relu, 6);
    let ds = layer(&[(32, false)], 48, 1, 2, Act::None, 7);
    let dec = layer(&[(48, true), (32, false)], 24, 3, 1, Act::Relu, 8);
    let (w1, b1, w2) = (data(16 * 24, 9, 0.3), data(16, 10, 0.1), data(16, 11, 0.3));
    let (v1, c1, v2) = (data(16 * 24, 12, 0.3), data(16, 13, 0.1), data(16, 14, 0.3));

    // Reference chain, materialising everything.
    let s2 = reference(&stem, &img, None);
    let s4 = r::maxpool3x3s2(&s2);
    let t = reference(&b1a, &s4, None);
    let s4b = r::conv2d(&t, &b1b.w, Some(&b1b.b), 32, 3, 1, 1, Some(&s4), Act::Relu).0;
    let idn = reference(&ds, &s4b, None);
    let t = reference(&b2a, &s4b, None);
    let s8 = r::conv2d(&t, &b2b.w, Some(&b2b.b), 48, 3, 1, 1, Some(&idn), Act::Relu).0;
    let p = reference(&dec, &r::concat(&[r::upsample2x(&s8), s4b.clone()]), None);
    let head = |w1: &[f32], b1: &[f32], w2: &[f32], b2: f32, f: fn(f64) -> f64| -> Vec<f32> {
        (0..p.h * p.w)
            .map(|i| {
                let px: Vec<f32> = (0..p.c).map(|c| p.data[c * p.h * p.w + i]).collect();
                f(r::pixel_head(&px, w1, b1, w2, b2, 0.01).0) as f32
            })
            .collect()
    };
    let want_depth = head(&w1, &b1, &w2, 0.2, r::softplus);
    let want_aff = head(&v1, &c1, &v2, -0.2, r::sigmoid);

    for isa in Isa::available() {
        let k = Kernels::new(isa);
        let pool = ThreadPool::new(2);
        let pack = |l: &Layer| PackedConv::pack(isa, &l.spec, &l.w, Some(&l.b)).unwrap();
        let (pstem, p1a, p1b, p2a, p2b, pds, pdec) =
            (pack(&stem), pack(&b1a), pack(&b1b), pack(&b2a), pack(&b2b), pack(&ds), pack(&dec));
        let x = Tensor::from_chw(&img.data, 3, h, w, 3).unwrap();
        let mut t_s2 = Tensor::zeros(Shape::new(32, h / 2, w / 2, 1));
        let mut t_s4 = Tensor::zeros(Shape::new(32, h / 4, w / 4, 1));
        let mut t_tmp = Tensor::zeros(Shape::new(32, h / 4, w / 4, 1));
        let mut t_s4b = Tensor::zeros(Shape::new(32, h / 4, w / 4, 1));
        let mut t_idn = Tensor::zeros(Shape::new(48, h / 8, w / 8, 1));
        let mut t_tmp8 = Tensor::zeros(Shape::new(48, h / 8, w / 8, 1));
        let mut t_s8 = Tensor::zeros(Shape::new(48, h / 8, w / 8, 1));
        let mut t_p = Tensor::zeros(Shape::new(24, h / 4, w / 4, 1));
        k.conv2d(&pool, &pstem, &[x.view()], None, t_s2.view_mut()).unwrap();
        k.maxpool3x3s2(&pool, t_s2.view(), t_s4.view_mut()).unwrap();
        k.conv2d(&pool, &p1a, &[t_s4.view()], None, t_tmp.view_mut()).unwrap();
        k.conv2d(&pool, &p1b, &[t_tmp.view()], Some(t_s4.view()), t_s4b.view_mut()).unwrap();
        k.conv2d(&pool, &pds, &[t_s4b.view()], None, t_idn.view_mut()).unwrap();
        k.conv2d(&pool, &p2a, &[t_s4b.view()], None, t_tmp8.view_mut()).unwrap();
        k.conv2d(&pool, &p2b, &[t_tmp8.view()], Some(t_idn.view()), t_s8.view_mut()).unwrap();
        k.conv2d(&pool, &pdec, &[t_s8.view(), t_s4b.view()], None, t_p.view_mut()).unwrap();
        let heads = [
            HeadWeights { w1: &w1, b1: &b1, w2: &w2, b2: 0.2, act: HeadAct::Softplus },
            HeadWeights { w1: &v1, b1: &c1, w2: &v2, b2: -0.2, act: HeadAct::Sigmoid },
        ];
        let mlp = PackedPixelMlp::pack(24, 16, 0.01, &heads).unwrap();
        let (mut d, mut a) = (vec![0.0; p.h * p.w], vec![0.0; p.h * p.w]);
        k.pixel_mlp(&pool, &mlp, t_p.view(), &mut [&mut d, &mut a]).unwrap();

        for (name, got, want) in [
            ("s4", t_s4b.to_chw(), s4b.data.clone()),
            ("s8", t_s8.to_chw(), s8.data.clone()),
            ("decoder", t_p.to_chw(), p.data.clone()),
            ("depth", d.clone(), want_depth.clone()),
            ("affordance", a.clone(), want_aff.clone()),
        ] {
            let e = max_rel_err(&got, &want);
            assert!(e < 1e-5, "{}: {name} differs by {e:e} of its scale", isa.name());
        }
    }
}
