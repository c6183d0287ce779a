//! The convolution micro-kernel, written once over [`Simd16`].
//!
//! One call computes one task: one output row of one group of `NB` output channel
//! blocks, as tiles of `NW` consecutive output pixels. A tile keeps `NW x NB`
//! accumulators in registers; for every input channel of every tap it loads `NB`
//! weight vectors and broadcasts one input value per pixel (an embedded broadcast on
//! AVX-512), so each weight load feeds `NW` FMAs and each broadcast feeds `NB`.
//!
//! A source marked `up` is read through a nearest x2 upsample that is never
//! materialised: for an output pixel of parity (dy, dx) the 3x3 taps on the upsampled
//! image fall on a 2x2 window of the small image, with the weights pre-summed at pack
//! time. That is 4 taps instead of 9 (and no full-resolution pass to upsample).

use crate::simd::{math, Simd16};

pub(crate) const MAX_SOURCES: usize = 4;
pub(crate) const MAX_TAPS: usize = 49;

#[derive(Clone, Copy)]
pub(crate) struct SrcArgs {
    /// Interior pixel (0, 0) of the source's block 0.
    pub base: *const f32,
    pub block_stride: usize,
    pub row_stride: usize,
    pub cblocks: usize,
    /// Real channels in the last block (1..=16); the rest are skipped, not multiplied.
    pub last_ic: usize,
    pub up: bool,
    /// Offset of this source's weights inside one group's weights.
    pub w_off: usize,
    /// Up sources: weights per output-row parity.
    pub dy_stride: usize,
    pub n_taps: usize,
    /// Normal sources: offset of each tap relative to the input pixel under the output pixel.
    pub taps: [isize; MAX_TAPS],
}

pub(crate) struct ConvRowArgs {
    pub srcs: [SrcArgs; MAX_SOURCES],
    pub n_src: usize,
    pub w: *const f32,
    pub group_stride: usize,
    pub bias: *const f32,
    pub out: *mut f32,
    pub out_bs: usize,
    pub out_rs: usize,
    /// Null when there is no residual.
    pub res: *const f32,
    pub res_bs: usize,
    pub res_rs: usize,
    pub oh: usize,
    pub ow: usize,
    pub act: u8,
    pub slope: f32,
}

// SAFETY: the pointers are read (and `out` written at disjoint rows) by the pool's
// threads while the caller of `conv2d` holds the borrows they came from.
unsafe impl Sync for ConvRowArgs {}
unsafe impl Send for ConvRowArgs {}

pub(crate) const ACT_NONE: u8 = 0;
pub(crate) const ACT_RELU: u8 = 1;
pub(crate) const ACT_LEAKY: u8 = 2;

/// Entry point body: task = group * oh + row.
#[inline(always)]
pub(crate) unsafe fn conv_row<
    S: Simd16,
    const NW: usize,
    const NB: usize,
    const ST: usize,
    const UP: bool,
>(
    a: &ConvRowArgs,
    task: usize,
) {
    let g = task / a.oh;
    let oh = task % a.oh;
    let mut ow0 = 0;
    while ow0 + NW <= a.ow {
        tile::<S, NW, NB, ST, UP>(a, g, oh, ow0, 0);
        ow0 += NW;
    }
    if ow0 < a.ow {
        // The last tile overlaps the previous one and stores only its new pixels.
        let start = a.ow - NW;
        tile::<S, NW, NB, ST, UP>(a, g, oh, start, ow0 - start);
    }
}

#[inline(always)]
unsafe fn tile<S: Simd16, const NW: usize, const NB: usize, const ST: usize, const UP: bool>(
    a: &ConvRowArgs,
    g: usize,
    oh: usize,
    ow0: usize,
    skip: usize,
) {
    let mut acc = [[S::zero(); NB]; NW];
    let wg = a.w.add(g * a.group_stride);
    for src in &a.srcs[..a.n_src] {
        if UP && src.up {
            up_source::<S, NW, NB>(&mut acc, src, wg.add(src.w_off), oh, ow0);
        } else {
            normal_source::<S, NW, NB, ST>(&mut acc, src, wg.add(src.w_off), oh, ow0);
        }
    }
    epilogue::<S, NW, NB>(a, &acc, g, oh, ow0, skip);
}

#[inline(always)]
unsafe fn normal_source<S: Simd16, const NW: usize, const NB: usize, const ST: usize>(
    acc: &mut [[S::V; NB]; NW],
    src: &SrcArgs,
    mut wp: *const f32,
    oh: usize,
    ow0: usize,
) {
    let pix = src.base.add(oh * ST * src.row_stride + ow0 * ST * 16);
    for cb in 0..src.cblocks {
        let icn = if cb + 1 == src.cblocks {
            src.last_ic
        } else {
            16
        };
        let pb = pix.add(cb * src.block_stride);
        for t in 0..src.n_taps {
            let p = pb.offset(src.taps[t]);
            for ic in 0..icn {
                let mut w = [S::zero(); NB];
                for nb in 0..NB {
                    w[nb] = S::load(wp.add(nb * 16));
                }
                for j in 0..NW {
                    let x = S::bcast(p.add(j * ST * 16 + ic));
                    for nb in 0..NB {
                        acc[j][nb] = S::fma(x, w[nb], acc[j][nb]);
                    }
                }
                wp = wp.add(NB * 16);
            }
            wp = wp.add((16 - icn) * NB * 16);
        }
    }
}

#[inline(always)]
unsafe fn up_source<S: Simd16, const NW: usize, const NB: usize>(
    acc: &mut [[S::V; NB]; NW],
    src: &SrcArgs,
    wsrc: *const f32,
    oh: usize,
    ow0: usize,
) {
    let dy = oh & 1;
    let i = (oh >> 1) as isize;
    let mut wp = wsrc.add(dy * src.dy_stride);
    // Small-image column k0 - 1, where k0 = ow0 / 2 (ow0 is even).
    let col = (ow0 / 2) as isize - 1;
    for cb in 0..src.cblocks {
        let icn = if cb + 1 == src.cblocks {
            src.last_ic
        } else {
            16
        };
        for a in 0..2isize {
            let r = i + dy as isize - 1 + a;
            let row = src
                .base
                .add(cb * src.block_stride)
                .offset(r * src.row_stride as isize + col * 16);
            wp = up_parity::<S, NW, NB, 0>(acc, row, wp, icn);
            wp = up_parity::<S, NW, NB, 1>(acc, row, wp, icn);
        }
    }
}

/// Output pixels 2k + PAR of the tile read small columns k + PAR and k + PAR + 1
/// (relative to `row`, which points at column k0 - 1).
#[inline(always)]
unsafe fn up_parity<S: Simd16, const NW: usize, const NB: usize, const PAR: usize>(
    acc: &mut [[S::V; NB]; NW],
    row: *const f32,
    mut wp: *const f32,
    icn: usize,
) -> *const f32 {
    for ic in 0..icn {
        let mut w0 = [S::zero(); NB];
        let mut w1 = [S::zero(); NB];
        for nb in 0..NB {
            w0[nb] = S::load(wp.add(nb * 16));
            w1[nb] = S::load(wp.add((NB + nb) * 16));
        }
        for k in 0..NW / 2 {
            let x0 = S::bcast(row.add((k + PAR) * 16 + ic));
            let x1 = S::bcast(row.add((k + PAR + 1) * 16 + ic));
            for nb in 0..NB {
                acc[2 * k + PAR][nb] = S::fma(x0, w0[nb], acc[2 * k + PAR][nb]);
                acc[2 * k + PAR][nb] = S::fma(x1, w1[nb], acc[2 * k + PAR][nb]);
            }
        }
        wp = wp.add(2 * NB * 16);
    }
    wp.add((16 - icn) * 2 * NB * 16)
}

#[inline(always)]
unsafe fn epilogue<S: Simd16, const NW: usize, const NB: usize>(
    a: &ConvRowArgs,
    acc: &[[S::V; NB]; NW],
    g: usize,
    oh: usize,
    ow0: usize,
    skip: usize,
) {
    let mut bias = [S::zero(); NB];
    for (nb, b) in bias.iter_mut().enumerate() {
        *b = S::load(a.bias.add((g * NB + nb) * 16));
    }
    let slope = S::splat(a.slope);
    for nb in 0..NB {
        let ob = g * NB + nb;
        let out = a.out.add(ob * a.out_bs + oh * a.out_rs + ow0 * 16);
        let res = if a.res.is_null() {
            a.res
        } else {
            a.res.add(ob * a.res_bs + oh * a.res_rs + ow0 * 16)
        };
        for (j, accj) in acc.iter().enumerate() {
            if j < skip {
                continue;
            }
            let mut v = S::add(accj[nb], bias[nb]);
            if !res.is_null() {
                v = S::add(v, S::load(res.add(j * 16)));
            }
            v = match a.act {
                ACT_RELU => S::max(v, S::zero()),
                ACT_LEAKY => math::leaky::<S>(v, slope),
                _ => v,
            };
            S::store(out.add(j * 16), v);
        }
    }
}
