//! The shared kernel suite: every kernel family against the naive loops of
//! `imagemanip_kernels::reference`, instantiated once per ISA path (`kernel_suite!`:
//! `avx2::linear_matches`, skipped and reported where the CPU lacks the path), over random shapes
//! (odd sizes, channel counts that are not multiples of 16, 1x1 maps, borders,
//! channel sub-range views, every tile variant of the ISA's menu).
//!
//! Tolerances. The reference accumulates in f64, so its own error is negligible. An
//! f32 sum of n terms, accumulated in any order with or without FMA, is within
//! 2 n u sum|terms| of the exact sum (u = 2^-24; Higham, "Accuracy and Stability of
//! Numerical Algorithms", 3.1; 2 n rather than n covers the portable path's separate
//! multiply and add). The pre-summed weights of a fused upsample (up to 4 weights per
//! tap) and the bias/residual/activation epilogue add a few roundings more, hence the
//! `+ 8`. The bound is rigorous, so a failure is a bug, not bad luck.
//!
//! Winograd F(2x2, 3x3) (`winograd_bound`) computes y = A^T [sum_c U_c (.) V_c] A with
//! U = G g G^T rounded once from f64 (relative error u), V = B^T d B in two stages of
//! one add or subtract (error gamma_2 |B^T| |d| |B|), C products summed (gamma_C), the
//! output transform in two stages of two adds (gamma_4) and the epilogue (3 roundings).
//! So |y - exact| <= gamma_(C + 10) S, where S is the same expression in absolute
//! values, |A^T| [sum_c (|G| |g_c| |G^T|) (.) (|B^T| |d_c| |B|)] |A| + |bias| + |residual|,
//! computed here in f64 from the matrices of Lavin and Gray (2016), written out below
//! rather than taken from the kernels. S exceeds the direct sum of |w| |x| by a few
//! times at most (the transforms' entries are 0, 1/2 and 1). On a decoder's
//! [upsampled, skip] pair the upsampled source is direct: its bound on the whole
//! conv's |w| |x| sum is added, and that sum joins S as an addend of the epilogue.
//!
//! F(4x4, 3x3) has the same form with its own matrices (entries up to 5 in B^T, 8 in
//! A^T, 1/4 .. 1/24 in G, which is what makes S, and so the error, larger): V in two
//! stages of at most two roundings each (the kernels' factored B^T: a fused
//! multiply-add into a fused multiply-add, or two into a sum), gamma_4; the output
//! transform in two stages of at most three (an add, a fused multiply-add, an add),
//! gamma_6; so |y - exact| <= gamma_(C + 14) S, with 2 u per rounding again for the
//! portable path's separate multiply and add.

use imagemanip_kernels::reference::{self as r, data, Chw};
use imagemanip_kernels::simd::F16;
use imagemanip_kernels::*;
use proptest::prelude::*;

const U: f64 = 1.0 / (1u64 << 24) as f64;

/// The path `name`, or none where this CPU lacks it: the test is then skipped, and says so.
fn path(name: &str, test: &str) -> Option<Isa> {
    match Isa::by_name(name) {
        Ok(isa) => Some(isa),
        Err(e) => {
            eprintln!("skipped {name}::{test}: {e}");
            None
        }
    }
}

fn cases(cases: u32) -> ProptestConfig {
    ProptestConfig { cases, ..ProptestConfig::default() }
}

fn chw(c: usize, h: usize, w: usize, seed: u64) -> Chw {
    Chw { c, h, w, data: data(c * h * w, seed) }
}

#[derive(Clone, Debug)]
struct ConvCase {
    sources: Vec<(usize, bool)>,
    oc: usize,
    k: usize,
    stride: usize,
    h: usize,
    w: usize,
    residual: bool,
    act: Act,
    in_pad_extra: usize,
    out_pad: usize,
    out_offset_blocks: usize,
    nb_pick: usize,
    /// Force this tile width (must be on the menu) instead of the cost model's choice.
    nw: Option<usize>,
    /// Force flat (or row) tiles instead of the cost model's choice.
    flat: Option<bool>,
    algo: ConvAlgo,
    /// The one source stored compact (4 floats a pixel, at most 4 channels; stride 2),
    /// as the network's input is for the stem.
    compact: bool,
    seed: u64,
}

fn act_strategy() -> impl Strategy<Value = Act> {
    prop_oneof![Just(Act::None), Just(Act::Relu), (0.0f32..1.0).prop_map(Act::Leaky)]
}

fn conv_case() -> impl Strategy<Value = ConvCase> {
    // (k, stride): the network's shapes and their stride variants.
    let ks = prop_oneof![Just((3, 1)), Just((3, 2)), Just((1, 1)), Just((1, 2)), Just((7, 2)), Just((3, 1))];
    (ks, 1usize..=3, any::<bool>(), any::<bool>()).prop_flat_map(|((k, stride), n_src, up, compact)| {
        // Fused upsample only on 3x3 stride-1 convs, on the first source (the decoder's shape).
        let up = up && k == 3 && stride == 1;
        // A compact source: the stem's (one source, stride 2, at most 4 channels).
        let compact = compact && stride == 2 && n_src == 1;
        let max_c = if compact {
            COMPACT_LANES
        } else if k == 7 {
            8
        } else {
            40
        };
        (
            proptest::collection::vec(1usize..=max_c, n_src),
            1usize..=70,
            1usize..=if up { 9 } else { 18 },
            1usize..=if up { 9 } else { 18 },
            any::<bool>(),
            act_strategy(),
            0usize..=1,
            0usize..=2,
            0usize..=1,
            0usize..8,
            any::<u64>(),
        )
            .prop_map(move |(chans, oc, h, w, residual, act, in_pad_extra, out_pad, off, nb_pick, seed)| {
                ConvCase {
                    sources: chans.iter().enumerate().map(|(i, &c)| (c, up && i == 0)).collect(),
                    oc,
                    k,
                    stride,
                    h,
                    w,
                    residual,
                    act,
                    in_pad_extra,
                    out_pad,
                    out_offset_blocks: off,
                    nb_pick,
                    nw: None,
                    flat: None,
                    algo: ConvAlgo::Direct,
                    compact,
                    seed,
                }
            })
    })
}

/// Shapes Winograd (`algo`: either tile) takes: 3x3 stride 1, one source or a decoder's
/// [upsampled, skip] pair (the skip by Winograd), odd and even sizes, sizes that are
/// not multiples of the tile.
fn winograd_case(algo: ConvAlgo) -> impl Strategy<Value = ConvCase> {
    (
        (1usize..=40, proptest::option::of(1usize..=24)),
        1usize..=40,
        1usize..=14,
        1usize..=14,
        any::<bool>(),
        act_strategy(),
        0usize..=1,
        0usize..=2,
        0usize..=1,
        0usize..8,
        any::<u64>(),
    )
        .prop_map(move |((ic, up), oc, h, w, residual, act, in_pad_extra, out_pad, off, nb_pick, seed)| ConvCase {
            // With an upsampled source, h and w are its size: the output is twice that.
            sources: up.map_or(vec![(ic, false)], |c0| vec![(c0, true), (ic, false)]),
            oc,
            k: 3,
            stride: 1,
            h: if up.is_some() { h.div_ceil(2) } else { h },
            w: if up.is_some() { w.div_ceil(2) } else { w },
            residual,
            act,
            in_pad_extra,
            out_pad,
            out_offset_blocks: off,
            nb_pick,
            nw: None,
            flat: None,
            algo,
            compact: false,
            seed,
        })
}

/// F(M x M, 3x3)'s matrices B^T (T x T), G (T x 3) and A^T (M x T), T = M + 2 (Lavin
/// and Gray 2016: eq. 7 for M = 2, section 4.2 for M = 4), written out here rather than
/// taken from the kernels.
struct WinoMatrices {
    m: usize,
    bt: &'static [&'static [f64]],
    g: &'static [[f64; 3]],
    at: &'static [&'static [f64]],
}

const F2: WinoMatrices = WinoMatrices {
    m: 2,
    bt: &[&[1.0, 0.0, -1.0, 0.0], &[0.0, 1.0, 1.0, 0.0], &[0.0, -1.0, 1.0, 0.0], &[0.0, 1.0, 0.0, -1.0]],
    g: &[[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0]],
    at: &[&[1.0, 1.0, 1.0, 0.0], &[0.0, 1.0, -1.0, -1.0]],
};

const F4: WinoMatrices = WinoMatrices {
    m: 4,
    bt: &[
        &[4.0, 0.0, -5.0, 0.0, 1.0, 0.0],
        &[0.0, -4.0, -4.0, 1.0, 1.0, 0.0],
        &[0.0, 4.0, -4.0, -1.0, 1.0, 0.0],
        &[0.0, -2.0, -1.0, 2.0, 1.0, 0.0],
        &[0.0, 2.0, -1.0, -2.0, 1.0, 0.0],
        &[0.0, 4.0, 0.0, -5.0, 0.0, 1.0],
    ],
    g: &[
        [0.25, 0.0, 0.0],
        [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
        [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
        [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
        [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
        [0.0, 0.0, 1.0],
    ],
    at: &[
        &[1.0, 1.0, 1.0, 1.0, 1.0, 0.0],
        &[0.0, 1.0, -1.0, 2.0, -2.0, 0.0],
        &[0.0, 1.0, 1.0, 4.0, 4.0, 0.0],
        &[0.0, 1.0, -1.0, 8.0, -8.0, 1.0],
    ],
};

/// The matrices, and the bound's roundings besides the C products' (U 1, V and the
/// output transform, the epilogue 3), for a Winograd algorithm.
fn wino_of(algo: ConvAlgo) -> (&'static WinoMatrices, usize) {
    match algo {
        ConvAlgo::Winograd4 => (&F4, 1 + 4 + 6 + 3),
        _ => (&F2, 10),
    }
}

/// The absolute sum S of the module's Winograd bound, per output [o][y][x] (without
/// bias and residual), for a 3x3 pad-1 conv of `x` with OIHW `wts`.
#[allow(clippy::needless_range_loop)] // index loops read like the matrix products
fn winograd_bound(f: &WinoMatrices, x: &Chw, wts: &[f32], oc: usize) -> Vec<f64> {
    let (ic, h, w) = (x.c, x.h, x.w);
    let (m, t) = (f.m, f.m + 2);
    // |G| |g| |G^T| per (o, c), and |B^T| |d| |B| per (c, tile).
    let gg: Vec<Vec<f64>> = (0..oc * ic)
        .map(|oi| {
            let mut u = vec![0.0; t * t];
            for (xi, nu) in (0..t * t).map(|k| (k / t, k % t)) {
                for kh in 0..3 {
                    for kw in 0..3 {
                        u[xi * t + nu] +=
                            f.g[xi][kh].abs() * (wts[oi * 9 + kh * 3 + kw] as f64).abs() * f.g[nu][kw].abs();
                    }
                }
            }
            u
        })
        .collect();
    let (th, tw) = (h.div_ceil(m), w.div_ceil(m));
    let at = |y: isize, xx: isize, c: usize| {
        if y < 0 || xx < 0 || y >= h as isize || xx >= w as isize {
            0.0
        } else {
            (x.data[(c * h + y as usize) * w + xx as usize] as f64).abs()
        }
    };
    let bd: Vec<Vec<f64>> = (0..ic * th * tw)
        .map(|k| {
            let (c, ty, tx) = (k / (th * tw), (k / tw) % th, k % tw);
            let mut v = vec![0.0; t * t];
            for (xi, nu) in (0..t * t).map(|k| (k / t, k % t)) {
                for p in 0..t {
                    for q in 0..t {
                        let d = at((m * ty + p) as isize - 1, (m * tx + q) as isize - 1, c);
                        v[xi * t + nu] += f.bt[xi][p].abs() * d * f.bt[nu][q].abs();
                    }
                }
            }
            v
        })
        .collect();
    let mut s = vec![0.0; oc * h * w];
    for o in 0..oc {
        for (ty, tx) in (0..th * tw).map(|k| (k / tw, k % tw)) {
            let mut prod = vec![0.0; t * t];
            for c in 0..ic {
                let (g, v) = (&gg[o * ic + c], &bd[(c * th + ty) * tw + tx]);
                for k in 0..t * t {
                    prod[k] += g[k] * v[k];
                }
            }
            for (i, j) in (0..m * m).map(|k| (k / m, k % m)) {
                let (y, xx) = (m * ty + i, m * tx + j);
                if y < h && xx < w {
                    let mut sum = 0.0;
                    for k in 0..t * t {
                        sum += f.at[i][k / t].abs() * prod[k] * f.at[j][k % t].abs();
                    }
                    s[(o * h + y) * w + xx] = sum;
                }
            }
        }
    }
    s
}

const SENTINEL: f32 = 12345.0;

/// A case's inputs at their own resolution, the reference's materialised concat, and
/// the output size (twice an upsampled source's).
fn conv_inputs(case: &ConvCase) -> (Vec<Chw>, Chw, usize, usize) {
    let pad = case.k / 2;
    let up = case.sources.iter().any(|s| s.1);
    // Output resolution: with an upsampled source it is twice that source's size.
    let (oh, ow) = if up {
        (2 * case.h, 2 * case.w)
    } else {
        ((case.h + 2 * pad - case.k) / case.stride + 1, (case.w + 2 * pad - case.k) / case.stride + 1)
    };
    // Inputs at their own resolution, and the reference's materialised concat.
    let ins: Vec<Chw> = case
        .sources
        .iter()
        .enumerate()
        .map(|(i, &(c, u))| {
            if u {
                chw(c, case.h, case.w, case.seed + i as u64)
            } else if up {
                chw(c, oh, ow, case.seed + i as u64)
            } else {
                chw(c, case.h, case.w, case.seed + i as u64)
            }
        })
        .collect();
    let cat = r::concat(
        &ins.iter()
            .map(|x| {
                if x.h == oh && x.w == ow && up {
                    x.clone()
                } else if up {
                    r::upsample2x(x)
                } else {
                    x.clone()
                }
            })
            .collect::<Vec<_>>(),
    );
    (ins, cat, oh, ow)
}

/// Nothing outside the output view's interior was written (`SENTINEL` stays), and its
/// padded lanes are zero.
fn only_the_view_written(
    out: &Tensor,
    off: usize,
    oc: usize,
    (oh, ow): (usize, usize),
    isa: Isa,
) -> Result<(), TestCaseError> {
    let (s, data) = (out.shape(), out.data());
    let first = off / BLOCK;
    let last = first + oc.div_ceil(BLOCK);
    for (idx, &v) in data.iter().enumerate() {
        let block = idx / s.block_stride();
        let within = idx % s.block_stride();
        let (py, px, lane) = (within / s.row_stride(), (within % s.row_stride()) / BLOCK, within % BLOCK);
        let interior = py >= s.pad && py < s.pad + oh && px >= s.pad && px < s.pad + ow;
        let in_view = block >= first && block < last && interior;
        if !in_view {
            prop_assert_eq!(v, SENTINEL, "{} wrote outside its view at block {} ({},{})", isa.name(), block, py, px);
        } else if (block - first) * BLOCK + lane >= oc {
            prop_assert_eq!(v, 0.0, "{} left a non-zero padded lane", isa.name());
        }
    }
    Ok(())
}

/// The error bound per output, (factor, absolute sum) of the module's notes, given the
/// case's inputs, OIHW weights, bias, residual and the reference's sum of |terms|.
fn error_bound(
    case: &ConvCase,
    ins: &[Chw],
    wts: &[f32],
    bias: &[f32],
    res: Option<&Chw>,
    mag: &[f64],
) -> Vec<(f64, f64)> {
    let ic: usize = case.sources.iter().map(|s| s.0).sum();
    match case.algo {
        ConvAlgo::Direct | ConvAlgo::DirectF16 => {
            mag.iter().map(|&m| (2.0 * (ic * case.k * case.k + 2) as f64 + 8.0, m)).collect()
        }
        ConvAlgo::Winograd | ConvAlgo::Winograd4 => {
            // Winograd computes the last source; an upsampled one before it is direct
            // (its own bound on `mag`), its sums an addend of Winograd's epilogue.
            let (skip, c0) = (ins.last().unwrap(), ic - case.sources.last().unwrap().0);
            let w_skip: Vec<f32> =
                (0..case.oc).flat_map(|o| wts[(o * ic + c0) * 9..(o * ic + ic) * 9].iter().copied()).collect();
            let (f, roundings) = wino_of(case.algo);
            let s = winograd_bound(f, skip, &w_skip, case.oc);
            let (up, plane) = (c0 > 0, skip.h * skip.w);
            let extra = |i: usize| {
                let partial = if up { mag[i] } else { 0.0 };
                bias[i / plane].abs() as f64 + res.map_or(0.0, |r| r.data[i].abs() as f64) + partial
            };
            let direct = |i: usize| if up { (2.0 * (c0 * 9 + 2) as f64 + 8.0) * mag[i] } else { 0.0 };
            let f = 2.0 * (skip.c + roundings) as f64 + 8.0;
            s.iter().enumerate().map(|(i, &s)| (1.0, f * (s + extra(i)) + direct(i))).collect()
        }
    }
}

/// An f16 near `x`: its mantissa cut to 10 bits (x of the test data's range; one
/// below f16's normal range becomes 0).
fn f16_nearby(x: f32) -> f32 {
    let v = f32::from_bits(x.to_bits() & !0x1fff);
    if F16::exact(v).is_some() {
        v
    } else {
        0.0
    }
}

fn run_conv_case(case: &ConvCase, isa: Isa) -> Result<(), TestCaseError> {
    let pad = case.k / 2;
    let (ins, cat, oh, ow) = conv_inputs(case);
    let spec = ConvSpec {
        sources: case.sources.iter().map(|&(c, u)| SourceSpec { channels: c, upsample: u }).collect(),
        out_channels: case.oc,
        kernel: case.k,
        stride: case.stride,
        pad,
        act: case.act,
    };
    let ic = spec.in_channels();
    let mut wts = data(case.oc * ic * case.k * case.k, case.seed ^ 0xabc);
    let bias = data(case.oc, case.seed ^ 0xdef);
    let res = case.residual.then(|| chw(case.oc, oh, ow, case.seed ^ 0x123));
    // Direct-f16: weights an f16 holds, and a BatchNorm scale of powers of two, so that
    // the reference's folded weights are exact.
    let f16 = case.algo == ConvAlgo::DirectF16;
    let scale: Vec<f32> =
        (0..case.oc).map(|o| 2.0f32.powi(((o * 7 + (case.seed % 5) as usize) % 7) as i32 - 3)).collect();
    if f16 {
        wts.iter_mut().for_each(|w| *w = f16_nearby(*w));
    }
    let folded: Vec<f32> = if f16 {
        wts.iter().enumerate().map(|(i, w)| w * scale[i / (ic * case.k * case.k)]).collect()
    } else {
        wts.clone()
    };
    let (want, mag) = r::conv2d(&cat, &folded, Some(&bias), case.oc, case.k, case.stride, pad, res.as_ref(), case.act);
    prop_assert_eq!((want.h, want.w), (oh, ow));
    let bound = error_bound(case, &ins, &folded, &bias, res.as_ref(), &mag);

    let opts = PackedConv::block_options(isa, &spec);
    let nb = opts[case.nb_pick % opts.len()];
    let mut packed = if f16 {
        PackedConv::pack_f16(isa, &spec, &wts, Some(&scale), Some(&bias), Some(nb)).unwrap()
    } else {
        PackedConv::pack_with(isa, &spec, &wts, Some(&bias), Some(nb), case.algo).unwrap()
    };
    prop_assert_eq!(packed.algo(), case.algo);
    if let Some(nw) = case.nw {
        packed = packed.with_tile_width(nw).unwrap();
    }
    if let Some(flat) = case.flat {
        packed = packed.with_flat_tiles(flat).unwrap();
    }
    let k = Kernels::new(isa);
    let tensors: Vec<Tensor> = ins
        .iter()
        .zip(&case.sources)
        .map(|(x, s)| {
            let pad = if s.1 { 1 } else { pad } + case.in_pad_extra;
            let shape =
                if case.compact { Shape::compact(x.c, x.h, x.w, pad).unwrap() } else { Shape::new(x.c, x.h, x.w, pad) };
            Tensor::from_chw_as(&x.data, shape).unwrap()
        })
        .collect();
    let views: Vec<View> = tensors.iter().map(|t| t.view()).collect();
    let res_t = res.as_ref().map(|x| Tensor::from_chw(&x.data, x.c, oh, ow, 1).unwrap());
    // The output is a channel sub-range of a larger, sentinel-filled buffer.
    let off = case.out_offset_blocks * BLOCK;
    let total = off + case.oc.div_ceil(BLOCK) * BLOCK + BLOCK;
    let mut out = Tensor::zeros(Shape::new(total, oh, ow, case.out_pad));
    out.data_mut().fill(SENTINEL);
    let mut one_thread: Option<Vec<f32>> = None;
    for threads in [1, 2] {
        let pool = ThreadPool::new(threads);
        let view = out.view_mut().channels(off, case.oc).unwrap();
        k.conv2d(&pool, &packed, &views, res_t.as_ref().map(|t| t.view()), view).unwrap();
        let s = out.shape();
        for o in 0..case.oc {
            for y in 0..oh {
                for x in 0..ow {
                    let got = out.data()[s.index(off + o, y, x)] as f64;
                    let i = (o * oh + y) * ow + x;
                    let tol = bound[i].0 * U * bound[i].1 + 1e-30;
                    prop_assert!(
                        (got - want.data[i] as f64).abs() <= tol,
                        "{} {:?} nb{nb} t{threads}: out[{o},{y},{x}] = {got}, reference {} (tol {tol:e})",
                        isa.name(),
                        case.algo,
                        want.data[i]
                    );
                }
            }
        }
        // Nothing outside the view's interior was written; its padded lanes are zero.
        only_the_view_written(&out, off, case.oc, (oh, ow), isa)?;
        let data = out.data();
        // Every output is computed by one task in a fixed order: the thread count
        // cannot change a bit.
        match &one_thread {
            None => one_thread = Some(data.to_vec()),
            Some(o) => prop_assert!(
                o.iter().zip(data).all(|(a, b)| a.to_bits() == b.to_bits()),
                "{} differs between 1 and 2 threads",
                isa.name()
            ),
        }
    }
    Ok(())
}

/// Every test of the suite on one ISA path, in a module named for it (`cargo test avx2`
/// selects that path's tests; a failure shrinks on its own path).
macro_rules! kernel_suite {
    ($($module:ident => $name:literal),* $(,)?) => {$(
        mod $module {
            use super::*;

            fn isa(test: &str) -> Option<Isa> {
                path($name, test)
            }

            #[test]
            fn conv2d_matches_reference() {
                let Some(isa) = isa("conv2d_matches_reference") else { return };
                proptest!(cases(160), |(case in conv_case())| {
                    run_conv_case(&case, isa)?;
                });
            }

            #[test]
            fn conv2d_f16_matches_reference() {
                let Some(isa) = isa("conv2d_f16_matches_reference") else { return };
                proptest!(cases(96), |(case in conv_case())| {
                    let mut case = case;
                    case.sources.iter_mut().for_each(|s| s.1 = false);
                    case.algo = ConvAlgo::DirectF16;
                    run_conv_case(&case, isa)?;
                });
            }

            #[test]
            fn conv2d_winograd_matches_reference() {
                let Some(isa) = isa("conv2d_winograd_matches_reference") else { return };
                proptest!(cases(96), |(case in winograd_case(ConvAlgo::Winograd))| {
                    run_conv_case(&case, isa)?;
                });
            }

            #[test]
            fn conv2d_winograd4_matches_reference() {
                let Some(isa) = isa("conv2d_winograd4_matches_reference") else { return };
                proptest!(cases(96), |(case in winograd_case(ConvAlgo::Winograd4))| {
                    run_conv_case(&case, isa)?;
                });
            }

            #[test]
            fn up_taps_match_the_conv_of_the_upsampled_source() {
                let Some(isa) = isa("up_taps_match_the_conv_of_the_upsampled_source") else { return };
                proptest!(cases(64), |(cup in 1usize..40, oc in 1usize..40, h in 1usize..9, w in 1usize..9, residual in any::<bool>(), act in act_strategy(), f16 in any::<bool>(), seed in any::<u64>())| {
                    check_up_taps(isa, (cup, oc), (h, w), residual, act, f16, seed)?;
                });
            }

            #[test]
            fn maxpool_is_exact() {
                let Some(isa) = isa("maxpool_is_exact") else { return };
                proptest!(cases(160), |(c in 1usize..40, h in 1usize..20, w in 1usize..20, pad in 0usize..2, seed in any::<u64>())| {
                    check_maxpool(isa, c, h, w, pad, seed)?;
                });
            }

            #[test]
            fn upsample_is_exact() {
                let Some(isa) = isa("upsample_is_exact") else { return };
                proptest!(cases(160), |(c in 1usize..40, h in 1usize..12, w in 1usize..12, seed in any::<u64>())| {
                    check_upsample(isa, c, h, w, seed)?;
                });
            }

            #[test]
            fn global_avg_pool_matches() {
                let Some(isa) = isa("global_avg_pool_matches") else { return };
                proptest!(cases(160), |(c in 1usize..70, h in 1usize..12, w in 1usize..12, seed in any::<u64>())| {
                    check_global_avg_pool(isa, c, h, w, seed)?;
                });
            }

            #[test]
            fn pixel_mlp_matches() {
                let Some(isa) = isa("pixel_mlp_matches") else { return };
                proptest!(cases(160), |(f in 1usize..40, hidden in 1usize..70, h in 1usize..6, w in 1usize..40,
                                        two in any::<bool>(), acts in (0usize..3, 0usize..3), seed in any::<u64>())| {
                    check_pixel_mlp(isa, PixelMlpCase { f, hidden, h, w, two, acts, seed })?;
                });
            }

            #[test]
            fn pixel_mlp_one_head_or_one_pixel_is_the_full_pass_bit_for_bit() {
                let Some(isa) = isa("pixel_mlp_one_head_or_one_pixel_is_the_full_pass_bit_for_bit") else { return };
                proptest!(cases(60), |(f in 1usize..40, hidden in 1usize..70, h in 1usize..5, w in 1usize..40,
                                        two in any::<bool>(), acts in (0usize..3, 0usize..3), seed in any::<u64>())| {
                    check_pixel_mlp_parts(isa, PixelMlpCase { f, hidden, h, w, two, acts, seed })?;
                });
            }

            #[test]
            fn pixel_mlp_turns_a_non_finite_input_into_nan_never_a_confident_value() {
                let Some(isa) = isa("pixel_mlp_turns_a_non_finite_input_into_nan_never_a_confident_value") else { return };
                proptest!(cases(160), |(f in 1usize..20, w in 2usize..20, bad in 0usize..3, seed in any::<u64>())| {
                    check_pixel_mlp_non_finite(isa, f, w, bad, seed)?;
                });
            }

            #[test]
            fn linear_matches() {
                let Some(isa) = isa("linear_matches") else { return };
                proptest!(cases(160), |(m in 1usize..12, kin in 1usize..60, n in 1usize..70, act in 0usize..4, seed in any::<u64>())| {
                    check_linear(isa, m, kin, n, act, seed)?;
                });
            }

            #[test]
            fn split_linear_is_the_whole_layer_bit_for_bit() {
                let Some(isa) = isa("split_linear_is_the_whole_layer_bit_for_bit") else { return };
                proptest!(cases(160), |(m in 1usize..12, shared in 1usize..40, own in 1usize..20, n in 1usize..70, act in 0usize..4, seed in any::<u64>())| {
                    check_split_linear(isa, m, (shared, own), n, act, seed)?;
                });
            }

            #[test]
            fn activations_match() {
                let Some(isa) = isa("activations_match") else { return };
                proptest!(cases(160), |(xs in proptest::collection::vec(-100.0f32..100.0, 1..100))| {
                    check_activations(isa, &xs)?;
                });
            }

            #[test]
            fn the_network_shapes_match() {
                let Some(isa) = isa("the_network_shapes_match") else { return };
                check_network_shapes(isa);
            }

            #[test]
            fn every_tile_of_the_menu_is_correct() {
                let Some(isa) = isa("every_tile_of_the_menu_is_correct") else { return };
                check_every_tile(isa);
            }
        }
    )*};
}

kernel_suite!(avx512 => "avx512", avx2 => "avx2", portable => "portable");

#[test]
fn the_fitted_step_cost_is_read_once_and_in_range() {
    // The start-up probe's value only picks tile widths (results do not depend on
    // them: every_tile_of_the_menu_is_correct); it must be a sane, stable number.
    for isa in Isa::available() {
        let o = isa.step_overhead();
        assert!(o <= 64, "{}: {o}", isa.name());
        assert_eq!(isa.step_overhead(), o, "{}: fitted twice", isa.name());
    }
}

#[test]
fn the_suite_covers_every_registered_path() {
    // A new path in `isa::REGISTRY` needs its line in `kernel_suite!` above.
    let covered = ["avx512", "avx2", "portable"];
    assert!(Isa::known().all(|n| covered.contains(&n)), "{:?}", Isa::known().collect::<Vec<_>>());
}

fn check_maxpool(isa: Isa, c: usize, h: usize, w: usize, pad: usize, seed: u64) -> Result<(), TestCaseError> {
    let x = chw(c, h, w, seed);
    let want = r::maxpool3x3s2(&x);
    let t = Tensor::from_chw(&x.data, c, h, w, pad).unwrap();
    let mut o = Tensor::zeros(Shape::new(c, want.h, want.w, 1));
    Kernels::new(isa).maxpool3x3s2(&ThreadPool::new(2), t.view(), o.view_mut()).unwrap();
    prop_assert_eq!(o.to_chw(), want.data);
    Ok(())
}

/// The up taps (1x1 conv of the taps, then the gather) against the reference 3x3 conv of
/// the materialised upsample, with bias, residual and activation; in f16 with a scale
/// (weights an f16 holds), or f32. The bound is the direct conv's over the 9 cup taps
/// plus the gather's 9 adds and the scale's rounding (the module notes' form).
fn check_up_taps(
    isa: Isa,
    (cup, oc): (usize, usize),
    (h, w): (usize, usize),
    residual: bool,
    act: Act,
    f16: bool,
    seed: u64,
) -> Result<(), TestCaseError> {
    let x = chw(cup, h, w, seed);
    let mut wts = data(oc * cup * 9, seed ^ 1);
    if f16 {
        wts.iter_mut().for_each(|v| *v = f16_nearby(*v));
    }
    let bias = data(oc, seed ^ 2);
    let scale: Option<Vec<f32>> = f16.then(|| data(oc, seed ^ 3).iter().map(|v| 0.5 + v.abs()).collect());
    let res = residual.then(|| chw(oc, 2 * h, 2 * w, seed ^ 4));
    // The reference takes the scale in its weights (each product then rounded once more).
    let eff: Vec<f32> = match &scale {
        Some(s) => wts.iter().enumerate().map(|(i, v)| v * s[i / (cup * 9)]).collect(),
        None => wts.clone(),
    };
    let (want, mag) = r::conv2d(&r::upsample2x(&x), &eff, Some(&bias), oc, 3, 1, 1, res.as_ref(), act);
    let t = PackedUpTaps::pack(isa, (cup, oc), &wts, (scale.as_deref(), &bias), act, f16)
        .map_err(|e| TestCaseError::fail(e.to_string()))?;
    prop_assert_eq!(t.weights_in_f16(), f16);
    let xt = Tensor::from_chw(&x.data, cup, h, w, 1).unwrap();
    let mut z = Tensor::zeros(Shape::new(t.z_channels(), h, w, 0));
    let mut o = Tensor::zeros(Shape::new(oc, 2 * h, 2 * w, 1));
    let rt = res.as_ref().map(|r| Tensor::from_chw(&r.data, oc, 2 * h, 2 * w, 1).unwrap());
    Kernels::new(isa)
        .up_taps(&ThreadPool::new(2), &t, xt.view(), z.view_mut(), rt.as_ref().map(|r| r.view()), o.view_mut())
        .map_err(|e| TestCaseError::fail(e.to_string()))?;
    let f = 2.0 * (9 * cup + 9 + 4) as f64 + 8.0;
    for (i, (g, wv)) in o.to_chw().iter().zip(&want.data).enumerate() {
        let bound = f * U * mag[i] + 1e-30;
        prop_assert!((*g as f64 - *wv as f64).abs() <= bound, "[{i}] {g} vs {wv} (bound {bound:e})");
    }
    Ok(())
}

fn check_upsample(isa: Isa, c: usize, h: usize, w: usize, seed: u64) -> Result<(), TestCaseError> {
    let x = chw(c, h, w, seed);
    let want = r::upsample2x(&x);
    let t = Tensor::from_chw(&x.data, c, h, w, 0).unwrap();
    let mut o = Tensor::zeros(Shape::new(c, 2 * h, 2 * w, 1));
    Kernels::new(isa).upsample2x(&ThreadPool::new(2), t.view(), o.view_mut()).unwrap();
    prop_assert_eq!(o.to_chw(), want.data);
    Ok(())
}

fn check_global_avg_pool(isa: Isa, c: usize, h: usize, w: usize, seed: u64) -> Result<(), TestCaseError> {
    let x = chw(c, h, w, seed);
    let want = r::global_avg_pool(&x);
    let t = Tensor::from_chw(&x.data, c, h, w, 1).unwrap();
    let mut o = vec![0.0; c];
    Kernels::new(isa).global_avg_pool(&ThreadPool::new(2), t.view(), &mut o).unwrap();
    for (g, wv) in o.iter().zip(&want) {
        // Mean of values in [-1, 1]: n terms of magnitude <= 1, divided by n.
        prop_assert!((g - wv).abs() as f64 <= (2.0 * (h * w) as f64 + 4.0) * U, "{g} vs {wv}");
    }
    Ok(())
}

#[derive(Debug)]
struct PixelMlpCase {
    f: usize,
    hidden: usize,
    h: usize,
    w: usize,
    two: bool,
    acts: (usize, usize),
    seed: u64,
}

/// The case's input, and (w1, b1, w2, b2, act) per head.
type PixelMlpSetup = (Chw, Vec<(Vec<f32>, Vec<f32>, Vec<f32>, f32, HeadAct)>);

fn pixel_mlp_setup(c: &PixelMlpCase) -> PixelMlpSetup {
    let &PixelMlpCase { f, hidden, h, w, two, acts, seed } = c;
    let pick = |a: usize| [HeadAct::Identity, HeadAct::Sigmoid, HeadAct::Softplus][a];
    let ws = (0..if two { 2 } else { 1 })
        .map(|i| {
            let act = pick(if i == 0 { acts.0 } else { acts.1 });
            (
                data(hidden * f, seed ^ (i + 1)),
                data(hidden, seed ^ (i + 7)),
                data(hidden, seed ^ (i + 13)),
                0.25 - i as f32 * 0.5,
                act,
            )
        })
        .collect();
    (chw(f, h, w, seed), ws)
}

/// One head over the map, and one head at one pixel, write what the pass of all the
/// heads writes, to the bit; a head or a pixel that is not there is an error.
fn check_pixel_mlp_parts(isa: Isa, c: PixelMlpCase) -> Result<(), TestCaseError> {
    let (f, hidden, h, w) = (c.f, c.hidden, c.h, c.w);
    let (x, ws) = pixel_mlp_setup(&c);
    let heads: Vec<HeadWeights> =
        ws.iter().map(|(w1, b1, w2, b2, a)| HeadWeights { w1, b1, w2, b2: *b2, act: *a }).collect();
    let mlp = PackedPixelMlp::pack(f, hidden, 0.01, &heads).unwrap();
    let t = Tensor::from_chw(&x.data, f, h, w, 1).unwrap();
    let (k, pool) = (Kernels::new(isa), ThreadPool::new(2));
    let mut maps: Vec<Vec<f32>> = heads.iter().map(|_| vec![f32::NAN; h * w]).collect();
    let mut refs: Vec<&mut [f32]> = maps.iter_mut().map(|m| m.as_mut_slice()).collect();
    k.pixel_mlp(&pool, &mlp, t.view(), &mut refs).unwrap();
    let bits = |m: &[f32]| m.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    for (hd, full) in maps.iter().enumerate() {
        let mut one = vec![f32::NAN; h * w];
        k.pixel_mlp_head(&pool, &mlp, t.view(), hd, &mut one).unwrap();
        prop_assert_eq!(bits(&one), bits(full), "head {} alone", hd);
        for (p, want) in full.iter().enumerate() {
            let at = k.pixel_mlp_head_at(&mlp, t.view(), hd, (p / w, p % w)).unwrap();
            prop_assert_eq!(at.to_bits(), want.to_bits(), "head {} at pixel {}", hd, p);
        }
    }
    let n = heads.len();
    prop_assert!(k.pixel_mlp_head(&pool, &mlp, t.view(), n, &mut vec![0.0; h * w]).is_err());
    prop_assert!(k.pixel_mlp_head(&pool, &mlp, t.view(), 0, &mut vec![0.0; h * w + 1]).is_err());
    prop_assert!(k.pixel_mlp_head_at(&mlp, t.view(), n, (0, 0)).is_err());
    prop_assert!(k.pixel_mlp_head_at(&mlp, t.view(), 0, (h, 0)).is_err());
    prop_assert!(k.pixel_mlp_head_at(&mlp, t.view(), 0, (0, w)).is_err());
    Ok(())
}

fn check_pixel_mlp(isa: Isa, c: PixelMlpCase) -> Result<(), TestCaseError> {
    let PixelMlpCase { f, hidden, h, w, .. } = c;
    let (x, ws) = pixel_mlp_setup(&c);
    let heads: Vec<HeadWeights> =
        ws.iter().map(|(w1, b1, w2, b2, a)| HeadWeights { w1, b1, w2, b2: *b2, act: *a }).collect();
    let slope = 0.01;
    let mlp = PackedPixelMlp::pack(f, hidden, slope, &heads).unwrap();
    let t = Tensor::from_chw(&x.data, f, h, w, 1).unwrap();
    let mut maps: Vec<Vec<f32>> = heads.iter().map(|_| vec![f32::NAN; h * w]).collect();
    let mut refs: Vec<&mut [f32]> = maps.iter_mut().map(|m| m.as_mut_slice()).collect();
    Kernels::new(isa).pixel_mlp(&ThreadPool::new(2), &mlp, t.view(), &mut refs).unwrap();
    for (hw, map) in heads.iter().zip(&maps) {
        for (p, &got) in map.iter().enumerate() {
            let px: Vec<f32> = (0..f).map(|c| x.data[c * h * w + p]).collect();
            let (z, m) = r::pixel_head(&px, hw.w1, hw.b1, hw.w2, hw.b2, slope);
            let want = match hw.act {
                HeadAct::Identity => z,
                HeadAct::Sigmoid => r::sigmoid(z),
                HeadAct::Softplus => r::softplus(z),
            };
            // Two layers of sums (f + hidden + 4 roundings, 2u each), then a
            // 1-Lipschitz activation with its own ~2e-7 relative error.
            let tol = (2.0 * (f + hidden) as f64 + 8.0) * U * m + 2e-6 * want.abs().max(1.0);
            prop_assert!((got as f64 - want).abs() <= tol, "pixel {p}: {got} vs {want}");
        }
    }
    Ok(())
}

fn check_pixel_mlp_non_finite(isa: Isa, f: usize, w: usize, bad: usize, seed: u64) -> Result<(), TestCaseError> {
    let x = chw(f, 1, w, seed);
    let mut data_in = x.data.clone();
    data_in[w / 2] = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][bad];
    let (w1, b1, w2) = (data(8 * f, seed ^ 3), data(8, seed ^ 5), data(8, seed ^ 9));
    let heads = [
        HeadWeights { w1: &w1, b1: &b1, w2: &w2, b2: 0.1, act: HeadAct::Sigmoid },
        HeadWeights { w1: &w1, b1: &b1, w2: &w2, b2: 0.1, act: HeadAct::Softplus },
    ];
    let mlp = PackedPixelMlp::pack(f, 8, 0.01, &heads).unwrap();
    let t = Tensor::from_chw(&data_in, f, 1, w, 1).unwrap();
    let mut maps = vec![vec![0.0f32; w]; 2];
    let mut refs: Vec<&mut [f32]> = maps.iter_mut().map(|m| m.as_mut_slice()).collect();
    Kernels::new(isa).pixel_mlp(&ThreadPool::new(1), &mlp, t.view(), &mut refs).unwrap();
    for (k, map) in maps.iter().enumerate() {
        prop_assert!(map[w / 2].is_nan(), "head {k}: {} from a non-finite input", map[w / 2]);
        prop_assert!(map.iter().enumerate().all(|(p, v)| p == w / 2 || v.is_finite()));
    }
    Ok(())
}

fn check_linear(isa: Isa, m: usize, kin: usize, n: usize, act: usize, seed: u64) -> Result<(), TestCaseError> {
    let x = data(m * kin, seed);
    let w = data(n * kin, seed ^ 1);
    let b = data(n, seed ^ 2);
    let la = [LinearAct::Identity, LinearAct::Relu, LinearAct::Leaky(0.01), LinearAct::Sigmoid][act];
    let l = PackedLinear::pack(kin, n, &w, &b, la).unwrap();
    let (want, mag) = r::linear(&x, m, kin, &w, &b);
    // Output rows padded by 3 columns to exercise ldy; pad must stay untouched.
    let ldy = n + 3;
    let mut y = vec![SENTINEL; m * ldy];
    Kernels::new(isa).linear(&l, &x, kin, m, &mut y, ldy).unwrap();
    for row in 0..m {
        for o in 0..n {
            let z = want[row * n + o];
            let v = match la {
                LinearAct::Identity => z,
                LinearAct::Relu => z.max(0.0),
                LinearAct::Leaky(s) => r::leaky(z, s as f64),
                LinearAct::Sigmoid => r::sigmoid(z),
            };
            let tol = (2.0 * kin as f64 + 8.0) * U * mag[row * n + o] + 2e-7;
            prop_assert!((y[row * ldy + o] as f64 - v).abs() <= tol, "y[{row},{o}] {} vs {v}", y[row * ldy + o]);
        }
        for o in n..ldy {
            prop_assert_eq!(y[row * ldy + o], SENTINEL);
        }
    }
    Ok(())
}

/// The rows [s; o[r]] through the whole layer, against the split layer on s and o.
fn check_split_linear(
    isa: Isa,
    m: usize,
    (shared, own): (usize, usize),
    n: usize,
    act: usize,
    seed: u64,
) -> Result<(), TestCaseError> {
    let kin = shared + own;
    let (s, o) = (data(shared, seed), data(m * (own + 2), seed ^ 3));
    let (w, b) = (data(n * kin, seed ^ 1), data(n, seed ^ 2));
    let la = [LinearAct::Identity, LinearAct::Relu, LinearAct::Leaky(0.01), LinearAct::Sigmoid][act];
    let whole = PackedLinear::pack(kin, n, &w, &b, la).unwrap();
    let split = SplitLinear::pack(kin, n, shared, &w, &b, la).unwrap();
    prop_assert_eq!((split.in_features(), split.shared_features(), split.out_features()), (kin, shared, n));
    // Own rows `own + 2` apart, to exercise their stride.
    let x: Vec<f32> =
        (0..m).flat_map(|r| s.iter().chain(&o[r * (own + 2)..][..own]).copied().collect::<Vec<_>>()).collect();
    let k = Kernels::new(isa);
    let (mut want, mut got, mut scratch) = (vec![SENTINEL; m * n], vec![SENTINEL; m * n], vec![0.0; n]);
    k.linear(&whole, &x, kin, m, &mut want, n).unwrap();
    k.split_linear(&split, &s, &o, own + 2, m, &mut scratch, &mut got, n).unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    prop_assert_eq!(bits(&got), bits(&want));
    prop_assert!(k.split_linear(&split, &s[1..], &o, own + 2, m, &mut scratch, &mut got, n).is_err());
    prop_assert!(k.split_linear(&split, &s, &o, own + 2, m, &mut scratch[1..], &mut got, n).is_err());
    let short = &o[..(m - 1) * (own + 2) + own - 1];
    prop_assert!(k.split_linear(&split, &s, short, own + 2, m, &mut scratch, &mut got, n).is_err());
    prop_assert!(SplitLinear::pack(kin, n, kin, &w, &b, la).is_err());
    prop_assert!(SplitLinear::pack(kin, n, 0, &w, &b, la).is_err());
    Ok(())
}

fn check_activations(isa: Isa, xs: &[f32]) -> Result<(), TestCaseError> {
    let k = Kernels::new(isa);
    let (mut s, mut p, mut l) = (xs.to_vec(), xs.to_vec(), xs.to_vec());
    k.sigmoid(&mut s);
    k.softplus(&mut p);
    k.leaky_relu(&mut l, 0.01);
    for i in 0..xs.len() {
        let x = xs[i] as f64;
        let (ws, wp) = (r::sigmoid(x), r::softplus(x));
        prop_assert!((s[i] as f64 - ws).abs() <= 1e-6 * ws + 1e-7, "sigmoid({x}) = {} vs {ws}", s[i]);
        prop_assert!((p[i] as f64 - wp).abs() <= 2e-6 * wp + 1e-7, "softplus({x}) = {} vs {wp}", p[i]);
        prop_assert_eq!(l[i], if xs[i] >= 0.0 { xs[i] } else { xs[i] * 0.01 });
    }
    Ok(())
}

fn check_network_shapes(isa: Isa) {
    // A decoder block 0 and an encoder stride-2 conv at the default 256 input's sizes
    // (16x16 output, 768 = 512 upsampled + 256 skip channels), beyond proptest's range;
    // and Winograd on the 3x3 stride-1 shapes of the encoder's ends (512 channels: the
    // fewest tiles per chunk) and of the decoder's last block.
    let (direct, wino, wino4) = (ConvAlgo::Direct, ConvAlgo::Winograd, ConvAlgo::Winograd4);
    let f16 = ConvAlgo::DirectF16;
    let blocked = [
        (vec![(512, true), (256, false)], 256, 3, 1, 8, direct),
        (vec![(256, false)], 512, 3, 2, 16, direct),
        (vec![(3, false)], 64, 7, 2, 32, direct),
        (vec![(32, true)], 16, 3, 1, 20, direct),
        (vec![(512, false)], 512, 3, 1, 8, wino),
        (vec![(64, false)], 64, 3, 1, 24, wino),
        (vec![(16, false)], 16, 3, 1, 66, wino),
        (vec![(512, true), (256, false)], 256, 3, 1, 8, wino),
        (vec![(64, true), (64, false)], 32, 3, 1, 33, wino),
        (vec![(512, false)], 512, 3, 1, 8, wino4),
        (vec![(64, false)], 64, 3, 1, 26, wino4),
        (vec![(16, false)], 16, 3, 1, 66, wino4),
        (vec![(512, true), (256, false)], 256, 3, 1, 8, wino4),
        (vec![(64, true), (64, false)], 32, 3, 1, 35, wino4),
    ];
    // The stem on the network's compact input.
    let compact = [(vec![(3, false)], 64, 7, 2, 40, direct), (vec![(3, false)], 64, 7, 2, 40, f16)];
    let cases = blocked.into_iter().map(|c| (c, false)).chain(compact.into_iter().map(|c| (c, true)));
    for ((sources, oc, k, s, h, algo), compact) in cases {
        let case = ConvCase {
            sources,
            oc,
            k,
            stride: s,
            h,
            w: h,
            residual: true,
            act: Act::Relu,
            in_pad_extra: 0,
            out_pad: 1,
            out_offset_blocks: 0,
            nb_pick: 0,
            nw: None,
            flat: None,
            algo,
            compact,
            seed: 7,
        };
        run_conv_case(&case, isa).unwrap();
    }
}

/// A case that runs the `nb` x `nw` micro-kernel of `algo` on `sources` (the first
/// one's channels pick the block options), leaky, with a residual and an offset output.
fn tile_case(
    isa: Isa,
    sources: Vec<(usize, bool)>,
    (nb, nw): (usize, usize),
    stride: usize,
    hw: (usize, usize),
    algo: ConvAlgo,
) -> ConvCase {
    let ic = sources[0].0;
    ConvCase {
        sources,
        oc: 16 * nb,
        k: 3,
        stride,
        h: hw.0,
        w: hw.1,
        residual: true,
        act: Act::Leaky(0.1),
        in_pad_extra: 0,
        out_pad: 1,
        out_offset_blocks: 1,
        nb_pick: PackedConv::block_options(isa, &ConvSpec::new(ic, 16 * nb, 3, 1, 1, Act::None))
            .iter()
            .position(|&b| b == nb)
            .unwrap_or(0),
        nw: Some(nw),
        flat: None,
        algo,
        compact: false,
        seed: (nb * 100 + nw) as u64,
    }
}

fn check_every_tile(isa: Isa) {
    // Each (blocks, pixels) micro-kernel, at a width of two full tiles plus a
    // remainder (so the overlapping last tile runs), with stride 1 and 2.
    for up in [false, true] {
        for &(nb, nw) in PackedConv::tile_menu(isa, up) {
            for stride in if up { vec![1] } else { vec![1, 2] } {
                let ow = 2 * nw + if up { 2 } else { 1 };
                let hw = if up { (2, ow / 2) } else { (3, (ow - 1) * stride + 1) };
                let sources = if up { vec![(20, true), (5, false)] } else { vec![(20, false)] };
                let algos = if up { vec![ConvAlgo::Direct] } else { vec![ConvAlgo::Direct, ConvAlgo::DirectF16] };
                for algo in algos {
                    let case = tile_case(isa, sources.clone(), (nb, nw), stride, hw, algo);
                    run_conv_case(&case, isa).unwrap_or_else(|e| panic!("up={up} {nb}x{nw} s{stride} {algo:?}: {e}"));
                    // Stride 2 has its kernels for the compact input (3 channels, the stem's).
                    if stride == 2 {
                        let case = ConvCase { sources: vec![(3, false)], compact: true, ..case };
                        run_conv_case(&case, isa).unwrap_or_else(|e| panic!("compact {nb}x{nw} {algo:?}: {e}"));
                    }
                }
            }
        }
    }
    // Each flat micro-kernel, stride 1 and 2, on 4 groups and 40 input channels (3
    // passes of partial sums): a task of several rows whose last tile overlaps the rows
    // before it (5x3 on one thread: 15 pixels), tasks of 6 and 4 pixels on two threads
    // (5x2: the second task's one tile starts in the first task's rows), one row, and
    // exactly one tile. (A task's first run needs a tile's pixels.)
    for &(nb, nw) in PackedConv::flat_menu(isa) {
        for stride in [1, 2] {
            for ((oh, ow), algo) in [(5, 3), (5, 2), (1, nw + 3), (1, nw)]
                .into_iter()
                .flat_map(|s| [(s, ConvAlgo::Direct), (s, ConvAlgo::DirectF16)])
            {
                let mut case = tile_case(isa, vec![(40, false)], (nb, nw), stride, (1, 1), algo);
                (case.oc, case.h, case.w, case.flat) =
                    (64 * nb, (oh - 1) * stride + 1, (ow - 1) * stride + 1, Some(true));
                run_conv_case(&case, isa)
                    .unwrap_or_else(|e| panic!("flat {nb}x{nw} s{stride} {oh}x{ow} {algo:?}: {e}"));
                if stride == 2 {
                    let case = ConvCase { sources: vec![(3, false)], compact: true, ..case };
                    run_conv_case(&case, isa)
                        .unwrap_or_else(|e| panic!("compact flat {nb}x{nw} {oh}x{ow} {algo:?}: {e}"));
                }
            }
        }
    }
    // Winograd's, with 300 input channels: a chunk of at most 6 tiles, so that a row of
    // 14 tiles (27 pixels) takes three chunks, the last one short, the last tile half.
    // Wider micro-kernels need a chunk of their width: 128 / nw input blocks (the chunk
    // buffer holds 128 tiles of one block), the last block partial, and a row of
    // 2 nw + 2 tiles, three chunks again.
    for &(nb, nw) in PackedConv::tile_menu(isa, false) {
        let (ic, w) = if nw <= 6 { (300, 27) } else { (16 * (128 / nw) - 4, 4 * nw + 3) };
        let case = tile_case(isa, vec![(ic, false)], (nb, nw), 1, (3, w), ConvAlgo::Winograd);
        run_conv_case(&case, isa).unwrap_or_else(|e| panic!("winograd {nb}x{nw}: {e}"));
    }
    // F(4x4)'s: its buffers hold 113 tiles of one input block (64 Ki floats over 36
    // products of 16 lanes) and 28 tiles of one output block; with 113 / nw input
    // blocks, the last partial, a chunk holds nw or a few more tiles, and a row of
    // 2 chunks + 1 tiles (the last a quarter) takes three. Tiles wider than the
    // products' buffer allows have no F(4x4) kernel and are not asked for.
    for &(nb, nw) in PackedConv::tile_menu(isa, false).iter().filter(|&&(nb, nw)| nb * nw <= 28) {
        let cb = 113 / nw;
        let chunk = (113 / cb).min(28 / nb) / nw * nw;
        let (ic, w) = (16 * cb - 4, 4 * (2 * chunk + 1) - 3);
        let case = tile_case(isa, vec![(ic, false)], (nb, nw), 1, (5, w), ConvAlgo::Winograd4);
        run_conv_case(&case, isa).unwrap_or_else(|e| panic!("winograd4 {nb}x{nw}: {e}"));
    }
}

proptest! {
    #![proptest_config(cases(160))]

    // The 6-D rotation is scalar code, the same on every path.
    #[test]
    fn gram_schmidt_gives_a_rotation(a in proptest::array::uniform3(-1.0f32..1.0), b in proptest::array::uniform3(-1.0f32..1.0)) {
        let dot = |x: [f32; 3], y: [f32; 3]| x[0] * y[0] + x[1] * y[1] + x[2] * y[2];
        let na = dot(a, a).sqrt();
        let cross_norm = {
            let c = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
            dot(c, c).sqrt()
        };
        // f32 Gram-Schmidt loses orthogonality in proportion to the pair's conditioning
        // |b| / |b's part normal to a|: a flat bound fails near-parallel pairs.
        let kappa = (dot(b, b).sqrt() * na / cross_norm.max(f32::MIN_POSITIVE)).max(1.0);
        match rotation_from_6d(a, b) {
            Ok([f, l, u]) => {
                for (x, y, want) in [(f, f, 1.0), (l, l, 1.0), (u, u, 1.0), (f, l, 0.0), (f, u, 0.0), (l, u, 0.0)] {
                    prop_assert!((dot(x, y) - want).abs() < 1e-5 * kappa, "{x:?} . {y:?}, kappa {kappa}");
                }
                // Right-handed: forward x left = up; up is a's direction.
                let c = [f[1] * l[2] - f[2] * l[1], f[2] * l[0] - f[0] * l[2], f[0] * l[1] - f[1] * l[0]];
                prop_assert!((dot(c, u) - 1.0).abs() < 1e-5);
                prop_assert!((dot(u, a) - na).abs() < 1e-4 * na.max(1.0));
            }
            Err(_) => prop_assert!(na <= 1e-5 || cross_norm <= 1e-5 * na.max(1e-3), "refused a well-conditioned pair"),
        }
    }
}

#[test]
fn bad_calls_are_errors_not_panics() {
    let isa = Isa::best();
    let k = Kernels::new(isa);
    let pool = ThreadPool::new(2);
    let spec = ConvSpec::new(16, 16, 3, 1, 1, Act::Relu);
    assert!(PackedConv::pack(isa, &spec, &[0.0; 10], None).is_err(), "short weights");
    assert!(PackedConv::pack(isa, &ConvSpec::new(16, 16, 3, 3, 1, Act::Relu), &[0.0; 2304], None).is_err(), "stride 3");
    let up = ConvSpec {
        sources: vec![SourceSpec { channels: 16, upsample: true }],
        ..ConvSpec::new(16, 16, 1, 1, 0, Act::Relu)
    };
    assert!(PackedConv::pack(isa, &up, &[0.0; 256], None).is_err(), "upsample on a 1x1");
    let p = PackedConv::pack(isa, &spec, &vec![0.0; 16 * 16 * 9], None).unwrap();
    let a = Tensor::zeros(Shape::new(16, 8, 8, 1));
    let no_pad = Tensor::zeros(Shape::new(16, 8, 8, 0));
    let mut o = Tensor::zeros(Shape::new(16, 8, 8, 1));
    let mut wrong = Tensor::zeros(Shape::new(16, 7, 8, 1));
    assert!(k.conv2d(&pool, &p, &[a.view()], None, wrong.view_mut()).is_err(), "output size");
    assert!(k.conv2d(&pool, &p, &[no_pad.view()], None, o.view_mut()).is_err(), "missing border");
    assert!(k.conv2d(&pool, &p, &[a.view(), a.view()], None, o.view_mut()).is_err(), "two inputs");
    assert!(k.conv2d(&pool, &p, &[a.view()], Some(wrong.view()), o.view_mut()).is_err(), "residual shape");
    if let Some(other) = Isa::available().into_iter().find(|&i| i != isa) {
        assert!(Kernels::new(other).conv2d(&pool, &p, &[a.view()], None, o.view_mut()).is_err(), "ISA mismatch");
    }
    assert!(o.view_mut().channels(8, 8).is_err(), "unaligned channel range");
    assert!(View::new(&[0.0; 10], Shape::new(16, 8, 8, 1)).is_err(), "short buffer");
    assert!(Isa::by_name("sse9").is_err());
    assert!(rotation_from_6d([0.0; 3], [1.0, 0.0, 0.0]).is_err());
    assert!(rotation_from_6d([1.0, 0.0, 0.0], [2.0, 0.0, 0.0]).is_err());
}

/// A compact tensor (the network's input) is read by stride-2 direct convs only.
#[test]
fn compact_tensors_are_refused_where_they_are_not_read() {
    let isa = Isa::best();
    let k = Kernels::new(isa);
    let pool = ThreadPool::new(2);
    let mut o = Tensor::zeros(Shape::new(16, 8, 8, 1));
    let a = Tensor::zeros(Shape::new(16, 8, 8, 1));
    assert!(Shape::compact(5, 8, 8, 1).is_err() && Shape::compact(0, 8, 8, 1).is_err(), "compact channels");
    let rgb = Tensor::zeros(Shape::compact(3, 8, 8, 1).unwrap());
    let mut rgb_out = Tensor::zeros(Shape::compact(3, 4, 4, 1).unwrap());
    let s1 = PackedConv::pack(isa, &ConvSpec::new(3, 16, 3, 1, 1, Act::Relu), &[0.0; 432], None).unwrap();
    assert!(k.conv2d(&pool, &s1, &[rgb.view()], None, o.view_mut()).is_err(), "compact input at stride 1");
    let s2 = PackedConv::pack(isa, &ConvSpec::new(16, 3, 3, 2, 1, Act::Relu), &[0.0; 432], None).unwrap();
    let mut small = Tensor::zeros(Shape::new(16, 4, 4, 1));
    assert!(k.conv2d(&pool, &s2, &[a.view()], None, rgb_out.view_mut()).is_err(), "compact output");
    let two = ConvSpec {
        sources: vec![SourceSpec { channels: 3, upsample: false }; 2],
        ..ConvSpec::new(6, 16, 3, 2, 1, Act::Relu)
    };
    let p2 = PackedConv::pack(isa, &two, &[0.0; 864], None).unwrap();
    let blocked3 = Tensor::zeros(Shape::new(3, 8, 8, 1));
    assert!(k.conv2d(&pool, &p2, &[rgb.view(), blocked3.view()], None, small.view_mut()).is_err(), "mixed layouts");
    let mut pooled = Tensor::zeros(Shape::new(3, 4, 4, 1));
    assert!(k.maxpool3x3s2(&pool, rgb.view(), pooled.view_mut()).is_err(), "compact max pool");
    assert!(k.global_avg_pool(&pool, rgb.view(), &mut [0.0; 16]).is_err(), "compact average pool");
}

/// Winograd where it does not apply is refused, not run wrong; on a conv it takes,
/// the same bad calls as the direct path's are refused.
#[test]
fn winograd_is_refused_where_it_does_not_apply_and_checks_its_calls() {
    let isa = Isa::best();
    let k = Kernels::new(isa);
    let pool = ThreadPool::new(2);
    let spec = ConvSpec::new(16, 16, 3, 1, 1, Act::Relu);
    let a = Tensor::zeros(Shape::new(16, 8, 8, 1));
    let no_pad = Tensor::zeros(Shape::new(16, 8, 8, 0));
    let mut o = Tensor::zeros(Shape::new(16, 8, 8, 1));
    let mut wrong = Tensor::zeros(Shape::new(16, 7, 8, 1));
    let wino = |spec: &ConvSpec| {
        let n = spec.out_channels * spec.in_channels() * spec.kernel * spec.kernel;
        PackedConv::pack_with(isa, spec, &vec![0.0; n], None, None, ConvAlgo::Winograd)
    };
    assert!(wino(&ConvSpec::new(16, 16, 1, 1, 0, Act::Relu)).is_err(), "Winograd on a 1x1");
    assert!(wino(&ConvSpec::new(16, 16, 3, 2, 1, Act::Relu)).is_err(), "Winograd at stride 2");
    let up3 = ConvSpec { sources: vec![SourceSpec { channels: 16, upsample: true }], ..spec.clone() };
    assert!(wino(&up3).is_err(), "Winograd through an upsample");
    let wino4 = |spec: &ConvSpec| {
        let n = spec.out_channels * spec.in_channels() * spec.kernel * spec.kernel;
        PackedConv::pack_with(isa, spec, &vec![0.0; n], None, None, ConvAlgo::Winograd4)
    };
    assert!(wino4(&ConvSpec::new(16, 16, 3, 2, 1, Act::Relu)).is_err(), "F(4x4) at stride 2");
    assert!(wino4(&up3).is_err(), "F(4x4) through an upsample");
    let pw4 = wino4(&spec).unwrap();
    assert!(k.conv2d(&pool, &pw4, &[no_pad.view()], None, o.view_mut()).is_err(), "F(4x4) missing border");
    let pw = wino(&spec).unwrap();
    assert!(k.conv2d(&pool, &pw, &[a.view()], None, wrong.view_mut()).is_err(), "Winograd output size");
    assert!(k.conv2d(&pool, &pw, &[no_pad.view()], None, o.view_mut()).is_err(), "Winograd missing border");
    assert!(k.conv2d(&pool, &pw, &[a.view()], Some(wrong.view()), o.view_mut()).is_err(), "Winograd residual");
}

#[test]
fn the_conv_choice_takes_winograd_only_where_it_applies() {
    let isa = Isa::best();
    let spec = ConvSpec::new(16, 16, 3, 1, 1, Act::Relu);
    // The choice: Winograd only where it applies, whatever was asked; auto only where
    // its weights fit half the L3, and then as timed at load (`conv::choice`'s own
    // tests check the rule; which way a timing goes is no unit test's business), once
    // per shape and size: a second pack of the same layer gets the same algorithm.
    let (big, one_by_one) = ((256, 256), ConvSpec::new(16, 16, 1, 1, 0, Act::Relu));
    assert_eq!(ConvChoice::Winograd.resolve(isa, &one_by_one, big), ConvAlgo::Direct);
    assert_eq!(ConvChoice::Auto.resolve(isa, &one_by_one, big), ConvAlgo::Direct);
    assert_eq!(ConvChoice::Winograd.resolve(isa, &spec, (2, 2)), ConvAlgo::Winograd);
    assert_eq!(ConvChoice::Winograd4.resolve(isa, &spec, (2, 2)), ConvAlgo::Winograd4);
    assert_eq!(ConvChoice::Winograd4.resolve(isa, &one_by_one, big), ConvAlgo::Direct);
    assert_eq!(ConvChoice::Direct.resolve(isa, &spec, big), ConvAlgo::Direct);
    let timed = ConvChoice::Auto.resolve(isa, &spec, big);
    assert_eq!(ConvChoice::Auto.resolve(isa, &spec, big), timed, "timed once per shape and size");
    let huge = ConvSpec::new(2048, 2048, 3, 1, 1, Act::Relu); // 256 MiB of Winograd weights
    assert_eq!(ConvChoice::Auto.resolve(isa, &huge, big), ConvAlgo::Direct);
}

#[test]
fn every_isa_path_is_reachable_by_name() {
    for isa in Isa::available() {
        assert_eq!(Isa::by_name(isa.name()).unwrap(), isa);
    }
    assert!(Isa::known().any(|n| n == "portable"));
}
