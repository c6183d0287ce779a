//! Portable path: plain Rust on `[f32; 16]`, written so that LLVM vectorises it for
//! NEON on aarch64 (4 q-registers per block, FMA via `mul_add`) and for SSE2 on any
//! x86-64. It is also the fallback on any other target.

use crate::simd::{Simd16, F16};

/// The portable arithmetic with a choice of kernel shapes: the path itself is
/// [`Portable`]; the tests also run it with AVX-512's shapes (`avx512_shapes` below).
#[derive(Clone, Copy)]
pub struct PortableWith<const UP_SHARED: bool, const HEAD_STEP: usize>;

pub type Portable = PortableWith<false, 2>;

#[derive(Clone, Copy)]
#[repr(C, align(64))]
pub struct Lanes(pub [f32; 16]);

#[inline(always)]
fn map2(a: Lanes, b: Lanes, f: impl Fn(f32, f32) -> f32) -> Lanes {
    let mut o = [0.0; 16];
    for i in 0..16 {
        o[i] = f(a.0[i], b.0[i]);
    }
    Lanes(o)
}

impl<const UP_SHARED: bool, const HEAD_STEP: usize> Simd16 for PortableWith<UP_SHARED, HEAD_STEP> {
    type V = Lanes;
    const NAME: &'static str = if UP_SHARED { "portable-avx512-shapes" } else { "portable" };
    const REGS_PER_V: usize = 4;
    const UP_SHARED_BROADCAST: bool = UP_SHARED;
    // The path's: 2 x 4 registers of accumulators beside the input.
    const HEAD_HIDDEN_STEP: usize = HEAD_STEP;
    // On x86 (SSE2, no FMA) LLVM builds these chains with shuffles and spills, so the
    // probe under-reads this path's peak (kernels at 120-200% of it); no bar uses it.
    const PROBE_CHAINS: usize = 4;

    #[inline(always)]
    unsafe fn load(p: *const f32) -> Lanes {
        Lanes(std::ptr::read_unaligned(p as *const [f32; 16]))
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: Lanes) {
        std::ptr::write_unaligned(p as *mut [f32; 16], v.0)
    }
    #[inline(always)]
    unsafe fn bcast(p: *const f32) -> Lanes {
        Lanes([*p; 16])
    }
    #[inline(always)]
    unsafe fn load_f16(p: *const F16) -> Lanes {
        let h = std::ptr::read_unaligned(p as *const [F16; 16]);
        Lanes(h.map(F16::to_f32))
    }
    #[inline(always)]
    unsafe fn gather(p: *const f32, stride: usize) -> Lanes {
        let mut o = [0.0; 16];
        for (i, v) in o.iter_mut().enumerate() {
            *v = *p.add(i * stride);
        }
        Lanes(o)
    }
    #[inline(always)]
    fn splat(x: f32) -> Lanes {
        Lanes([x; 16])
    }
    #[inline(always)]
    fn zero() -> Lanes {
        Lanes([0.0; 16])
    }
    #[inline(always)]
    fn add(a: Lanes, b: Lanes) -> Lanes {
        map2(a, b, |x, y| x + y)
    }
    #[inline(always)]
    fn sub(a: Lanes, b: Lanes) -> Lanes {
        map2(a, b, |x, y| x - y)
    }
    #[inline(always)]
    fn mul(a: Lanes, b: Lanes) -> Lanes {
        map2(a, b, |x, y| x * y)
    }
    #[inline(always)]
    fn div(a: Lanes, b: Lanes) -> Lanes {
        map2(a, b, |x, y| x / y)
    }
    #[inline(always)]
    fn max(a: Lanes, b: Lanes) -> Lanes {
        // Not f32::max: this form lowers to maxps / fmax without NaN fix-ups.
        map2(a, b, |x, y| if x > y { x } else { y })
    }
    #[inline(always)]
    fn min(a: Lanes, b: Lanes) -> Lanes {
        map2(a, b, |x, y| if x < y { x } else { y })
    }
    #[inline(always)]
    fn fma(a: Lanes, b: Lanes, c: Lanes) -> Lanes {
        let mut o = [0.0; 16];
        for i in 0..16 {
            // aarch64 always has FMA; baseline x86-64 does not, where mul_add would be
            // a libm call per lane.
            #[cfg(target_arch = "aarch64")]
            {
                o[i] = a.0[i].mul_add(b.0[i], c.0[i]);
            }
            #[cfg(not(target_arch = "aarch64"))]
            {
                o[i] = a.0[i] * b.0[i] + c.0[i];
            }
        }
        Lanes(o)
    }
    #[inline(always)]
    fn round(a: Lanes) -> Lanes {
        let mut o = [0.0; 16];
        for i in 0..16 {
            o[i] = a.0[i].round_ties_even();
        }
        Lanes(o)
    }
    #[inline(always)]
    fn pow2(n: Lanes) -> Lanes {
        let mut o = [0.0; 16];
        for i in 0..16 {
            o[i] = f32::from_bits(((n.0[i] as i32 + 127) as u32) << 23);
        }
        Lanes(o)
    }
    #[inline(always)]
    fn to_array(a: Lanes) -> [f32; 16] {
        a.0
    }
}

// NEON has 32 q-registers (a block is 4): tiles up to 24 registers of accumulators.
#[cfg(target_arch = "aarch64")]
crate::isa::entry_points!(
    Portable,
    ,
    conv: [(1, 6), (1, 4), (1, 2), (1, 1), (2, 3), (2, 2), (2, 1)],
    conv_up: [(1, 4), (1, 2), (1, 1)],
    flat: [],
    prefer: [1, 2],
    overhead: 4
);

// SSE2 has 16 xmm registers: larger tiles spill (measured: 1x4 runs at half of 1x2).
#[cfg(not(target_arch = "aarch64"))]
crate::isa::entry_points!(
    Portable,
    ,
    conv: [(2, 1), (1, 2), (1, 1)],
    conv_up: [(1, 2), (1, 1)],
    flat: [],
    prefer: [2, 1],
    overhead: 4
);

/// The kernels' generic code that only the AVX-512 path instantiates (upsampling tiles
/// holding both column parities, with shared broadcasts; 8 hidden units per head step),
/// run on the portable arithmetic so that a CPU without AVX-512 tests it too.
#[cfg(test)]
mod avx512_shapes {
    use super::PortableWith;
    use crate::isa::{Isa, IsaEntry};
    use crate::reference::{self as r, data};
    use crate::{Act, ConvAlgo, ConvSpec, HeadAct, HeadWeights, Kernels, PackedConv, PackedPixelMlp, SourceSpec};
    use crate::{Tensor, ThreadPool};

    crate::isa::entry_points!(
        PortableWith<true, 8>,
        ,
        conv: [(2, 2), (1, 4), (1, 2), (1, 1)],
        conv_up: [(2, 2), (1, 4), (1, 2)],
        flat: [],
        prefer: [1, 2],
        overhead: 4
    );

    static SHAPES: IsaEntry = IsaEntry { name: "portable-avx512-shapes", available: || true, table: &entry::TABLE };

    /// Up+cat convs (the decoder's shape, odd sizes, two tile widths, 1 and 2 threads)
    /// against the f64 reference, within the direct kernel's rounding bound.
    #[test]
    fn upsampling_tiles_of_both_parities_match_the_reference() {
        let isa = Isa(&SHAPES);
        let k = Kernels::new(isa);
        for (c_up, c_skip, oc, h, w, nw) in
            [(20, 5, 16, 3, 5, None), (7, 0, 32, 2, 3, Some(2)), (33, 16, 32, 4, 4, Some(4))]
        {
            let mut sources = vec![SourceSpec { channels: c_up, upsample: true }];
            let (oh, ow) = (2 * h, 2 * w);
            let up = r::Chw { c: c_up, h, w, data: data(c_up * h * w, 1) };
            let mut ins = vec![Tensor::from_chw(&up.data, c_up, h, w, 1).unwrap()];
            let mut cat = vec![r::upsample2x(&up)];
            if c_skip > 0 {
                sources.push(SourceSpec { channels: c_skip, upsample: false });
                let skip = r::Chw { c: c_skip, h: oh, w: ow, data: data(c_skip * oh * ow, 2) };
                ins.push(Tensor::from_chw(&skip.data, c_skip, oh, ow, 1).unwrap());
                cat.push(skip);
            }
            let spec = ConvSpec { sources, out_channels: oc, kernel: 3, stride: 1, pad: 1, act: Act::Leaky(0.1) };
            let ic = c_up + c_skip;
            let (wts, bias) = (data(oc * ic * 9, 3), data(oc, 4));
            let (want, mag) = r::conv2d(&r::concat(&cat), &wts, Some(&bias), oc, 3, 1, 1, None, Act::Leaky(0.1));
            let mut conv =
                PackedConv::pack_inner(isa, &spec, &wts, (None, Some(&bias)), None, ConvAlgo::Direct, 4).unwrap();
            if let Some(nw) = nw {
                conv = conv.with_tile_width(nw).unwrap();
            }
            let views: Vec<_> = ins.iter().map(|t| t.view()).collect();
            for threads in [1, 2] {
                let mut out = Tensor::zeros(crate::Shape::new(oc, oh, ow, 1));
                k.conv2d(&ThreadPool::new(threads), &conv, &views, None, out.view_mut()).unwrap();
                let got = out.to_chw();
                let u = 1.0 / (1u64 << 24) as f64;
                for (i, (&g, &w)) in got.iter().zip(&want.data).enumerate() {
                    let tol = (2.0 * (ic * 9 + 2) as f64 + 8.0) * u * mag[i] + 1e-30;
                    assert!(
                        (g as f64 - w as f64).abs() <= tol,
                        "{c_up}+{c_skip}->{oc} {oh}x{ow} t{threads}: [{i}] {g} vs {w}"
                    );
                }
            }
        }
    }

    /// Two heads with 8 hidden units a step (and a remainder) against the reference.
    #[test]
    fn heads_of_eight_hidden_units_a_step_match_the_reference() {
        let isa = Isa(&SHAPES);
        let (f, hidden, h, w, slope) = (19, 22, 3, 21, 0.01);
        let ws: Vec<_> =
            (0..2).map(|i| (data(hidden * f, 10 + i), data(hidden, 20 + i), data(hidden, 30 + i))).collect();
        let heads: Vec<_> = ws
            .iter()
            .zip([HeadAct::Softplus, HeadAct::Sigmoid])
            .map(|((w1, b1, w2), act)| HeadWeights { w1, b1, w2, b2: 0.3, act })
            .collect();
        let mlp = PackedPixelMlp::pack(f, hidden, slope, &heads).unwrap();
        let x = data(f * h * w, 5);
        let t = Tensor::from_chw(&x, f, h, w, 1).unwrap();
        let mut maps = vec![vec![f32::NAN; h * w]; 2];
        let mut refs: Vec<&mut [f32]> = maps.iter_mut().map(|m| m.as_mut_slice()).collect();
        Kernels::new(isa).pixel_mlp(&ThreadPool::new(2), &mlp, t.view(), &mut refs).unwrap();
        for (hw, map) in heads.iter().zip(&maps) {
            for p in 0..h * w {
                let px: Vec<f32> = (0..f).map(|c| x[c * h * w + p]).collect();
                let (z, m) = r::pixel_head(&px, hw.w1, hw.b1, hw.w2, hw.b2, slope);
                let want = match hw.act {
                    HeadAct::Softplus => r::softplus(z),
                    HeadAct::Sigmoid => r::sigmoid(z),
                    HeadAct::Identity => z,
                };
                // The suite's bound: two layers of sums, then the activation's own error.
                let tol = (2.0 * (f + hidden) as f64 + 8.0) * m / (1u64 << 24) as f64 + 2e-6 * want.abs().max(1.0);
                assert!((map[p] as f64 - want).abs() <= tol, "{:?} pixel {p}: {} vs {want}", hw.act, map[p]);
            }
        }
    }
}
