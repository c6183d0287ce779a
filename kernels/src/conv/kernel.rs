//! The convolution micro-kernel, written once over [`Simd16`].
//!
//! One call computes one task: output rows of one group of `NB` output channel
//! blocks, as tiles of `NW` consecutive output pixels of a row or, for maps a few
//! tiles wide (`FLAT`), of the task's rows read as one run of pixels (an 8x8 map in
//! 6-pixel tiles wastes 3% of its products, in row tiles 33%). A tile keeps `NW x NB`
//! accumulators in registers; for every input channel of every tap it loads `NB`
//! weight vectors and broadcasts one input value per pixel (an embedded broadcast on
//! AVX-512), so each weight load feeds `NW` FMAs and each broadcast feeds `NB`.
//!
//! A source marked `up` is read through a nearest x2 upsample that is never
//! materialised: for an output pixel of parity (dy, dx) the 3x3 taps on the upsampled
//! image fall on a 2x2 window of the small image, with the weights pre-summed at pack
//! time. That is 4 taps instead of 9 (and no full-resolution pass to upsample). Where
//! the path cannot share broadcasts between the column parities (AVX2), such a conv's
//! tiles hold pixels of one parity (`TilePos::parity`).
//!
//! Weights are f32, or f16 ([`Weight`]) for convs without an upsampled source whose
//! stored weights are exactly f16: each weight vector is converted as it is loaded.
//!
//! A source pixel is `PIX` floats: a block's 16, or 4 for the compact RGB input that
//! the stem reads (a constant, so the pixel offsets stay in the addressing).

use crate::simd::{math, Simd16, F16};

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

impl SrcArgs {
    /// Floats of one group's weights for one input channel block of a normal source
    /// (packed [tap][ic 16][NB * 16]): the walk's stride, and the prefetch's per block.
    #[inline(always)]
    fn block_weights<const NB: usize>(&self) -> usize {
        self.n_taps * 16 * NB * 16
    }

    /// An unused source slot.
    pub const NONE: SrcArgs = SrcArgs {
        base: std::ptr::null(),
        block_stride: 0,
        row_stride: 0,
        cblocks: 0,
        last_ic: 0,
        up: false,
        w_off: 0,
        dy_stride: 0,
        n_taps: 0,
        taps: [0; MAX_TAPS],
    };
}

pub(crate) struct ConvRowArgs {
    /// Output rows per task; tasks are (group, block of rows).
    pub rows_per_task: usize,
    /// Input channel blocks per pass when a task holds several rows: the pass's
    /// weights stay in L1 across all the task's tiles, and partial sums wait in the
    /// output. `usize::MAX`: every source in one pass (one row per task).
    pub chunk_blocks: usize,
    pub srcs: [SrcArgs; MAX_SOURCES],
    pub n_src: usize,
    /// The weights: f32, or f16 for the entry points instantiated with [`F16`]
    /// (offsets and strides count elements).
    pub w: *const u8,
    pub group_stride: usize,
    pub o: OutArgs,
}

/// A packed weight's element: f32, or f16 (converted as it is loaded; the deep layers
/// are bound by reading their weights, and f16 halves that where the weights file
/// holds them in f16).
pub(crate) trait Weight: Copy + 'static {
    const BYTES: usize;
    unsafe fn load<S: Simd16>(p: *const Self) -> S::V;
}

impl Weight for f32 {
    const BYTES: usize = 4;
    #[inline(always)]
    unsafe fn load<S: Simd16>(p: *const f32) -> S::V {
        S::load(p)
    }
}

impl Weight for F16 {
    const BYTES: usize = 2;
    #[inline(always)]
    unsafe fn load<S: Simd16>(p: *const F16) -> S::V {
        S::load_f16(p)
    }
}

// SAFETY: the pointers are read (and `out` written at disjoint rows) by the pool's
// threads while the caller of `conv2d` holds the borrows they came from.
unsafe impl Sync for ConvRowArgs {}
unsafe impl Send for ConvRowArgs {}

/// Where a conv's results go and what its epilogue applies, for both algorithms.
#[derive(Clone, Copy)]
pub(crate) struct OutArgs {
    pub bias: *const f32,
    /// Per-channel scale before the bias (direct-f16's BatchNorm), or null.
    pub scale: *const f32,
    /// Interior pixel (0, 0) of the output's block 0.
    pub out: *mut f32,
    pub out_bs: usize,
    pub out_rs: usize,
    /// What the epilogue adds: the residual (or, for Winograd on an up+cat conv, the
    /// output itself holding the upsampled source's sums), or null.
    pub res: *const f32,
    pub res_bs: usize,
    pub res_rs: usize,
    pub oh: usize,
    pub ow: usize,
    pub act: u8,
    pub slope: f32,
}

impl OutArgs {
    /// Output block `ob`, pixel (y, x).
    #[inline(always)]
    pub unsafe fn at(&self, ob: usize, y: usize, x: usize) -> *mut f32 {
        self.out.add(ob * self.out_bs + y * self.out_rs + x * 16)
    }

    /// `v` plus `bias`, plus what `res` holds there, through the activation (`slope`
    /// splatted), stored at block `ob`, pixel (y, x). A residual is read before the
    /// store, so `res` may be the output itself.
    #[inline(always)]
    pub unsafe fn finish<S: Simd16>(&self, v: S::V, bias: S::V, slope: S::V, ob: usize, y: usize, x: usize) {
        let mut v =
            if self.scale.is_null() { S::add(v, bias) } else { S::fma(v, S::load(self.scale.add(ob * 16)), bias) };
        if !self.res.is_null() {
            v = S::add(v, S::load(self.res.add(ob * self.res_bs + y * self.res_rs + x * 16)));
        }
        v = match self.act {
            ACT_RELU => S::max(v, S::zero()),
            ACT_LEAKY => math::leaky::<S>(v, slope),
            _ => v,
        };
        S::store(self.at(ob, y, x), v);
    }
}

pub(crate) const ACT_NONE: u8 = 0;
pub(crate) const ACT_RELU: u8 = 1;
pub(crate) const ACT_LEAKY: u8 = 2;

/// Entry point body: task = group * row_tasks + row block.
#[inline(always)]
pub(crate) unsafe fn conv_row<
    S: Simd16,
    const NW: usize,
    const NB: usize,
    const ST: usize,
    const UP: bool,
    const FLAT: bool,
    const PIX: usize,
    W: Weight,
>(
    a: &ConvRowArgs,
    task: usize,
) {
    let row_tasks = a.o.oh.div_ceil(a.rows_per_task);
    let g = task / row_tasks;
    let r0 = (task % row_tasks) * a.rows_per_task;
    let rows = r0..(r0 + a.rows_per_task).min(a.o.oh);
    if a.chunk_blocks == usize::MAX {
        let pass = Pass { src: 0..a.n_src, cb: 0..usize::MAX, first: true, last: true, prefetch: 0 };
        task_tiles::<S, NW, NB, ST, UP, FLAT, PIX, W>(a, g, rows, &pass);
        return;
    }
    for si in 0..a.n_src {
        let n = a.srcs[si].cblocks;
        let mut cb0 = 0;
        while cb0 < n {
            let cb1 = (cb0 + a.chunk_blocks).min(n);
            let pass = Pass {
                src: si..si + 1,
                cb: cb0..cb1,
                first: si == 0 && cb0 == 0,
                last: si + 1 == a.n_src && cb1 == n,
                prefetch: if a.srcs[si].up { 0 } else { (cb1 - cb0) * a.srcs[si].block_weights::<NB>() },
            };
            task_tiles::<S, NW, NB, ST, UP, FLAT, PIX, W>(a, g, rows.clone(), &pass);
            cb0 = cb1;
        }
    }
}

/// Output pixel (row, column) of each of a tile's accumulators.
struct TilePos<const NW: usize> {
    y: [usize; NW],
    x: [usize; NW],
}

impl<const NW: usize> TilePos<NW> {
    /// `NW` pixels of row `oh` from column `ow0`.
    #[inline(always)]
    fn row(oh: usize, ow0: usize) -> Self {
        Self { y: [oh; NW], x: std::array::from_fn(|j| ow0 + j) }
    }
    /// `NW` pixels of row `oh` of one column parity: columns `2 (m0 + j) + par`.
    #[inline(always)]
    fn parity(oh: usize, m0: usize, par: usize) -> Self {
        Self { y: [oh; NW], x: std::array::from_fn(|j| 2 * (m0 + j) + par) }
    }
    /// Pixels `q0..q0 + NW` of the map read row after row, `ow` to a row.
    #[inline(always)]
    fn flat(q0: usize, ow: usize) -> Self {
        let (y0, x0) = (q0 / ow, q0 % ow);
        let mut p = Self { y: [y0; NW], x: [x0; NW] };
        for j in 1..NW {
            let wrap = p.x[j - 1] + 1 == ow;
            p.y[j] = p.y[j - 1] + wrap as usize;
            p.x[j] = if wrap { 0 } else { p.x[j - 1] + 1 };
        }
        p
    }
}

/// Every tile of `rows` for one pass. Row (and parity) tiles: the last tile of a row
/// overlaps the previous one; flat tiles: the last tile of the run does, reaching into
/// the rows before it, which it reads but never writes (`direct_tiling` runs flat tiles
/// only where a task's first run holds a tile).
#[inline(always)]
unsafe fn task_tiles<
    S: Simd16,
    const NW: usize,
    const NB: usize,
    const ST: usize,
    const UP: bool,
    const FLAT: bool,
    const PIX: usize,
    W: Weight,
>(
    a: &ConvRowArgs,
    g: usize,
    rows: std::ops::Range<usize>,
    pass: &Pass,
) {
    let ow = a.o.ow;
    let mut pf = pass.prefetch;
    if FLAT {
        run_tiles::<S, NW, NB, ST, UP, FLAT, PIX, W>(a, g, pass, &mut pf, rows.start * ow..rows.end * ow, |q| {
            TilePos::flat(q, ow)
        });
    } else if UP && !S::UP_SHARED_BROADCAST {
        // One column parity per tile (`up_source`); an upsampled output is even wide.
        for oh in rows {
            for par in 0..2 {
                run_tiles::<S, NW, NB, ST, UP, FLAT, PIX, W>(a, g, pass, &mut pf, 0..ow / 2, |m| {
                    TilePos::parity(oh, m, par)
                });
            }
        }
    } else {
        for oh in rows {
            run_tiles::<S, NW, NB, ST, UP, FLAT, PIX, W>(a, g, pass, &mut pf, 0..ow, |x| TilePos::row(oh, x));
        }
    }
}

/// The tiles of one run of pixels, `pos` placing a tile that starts at a run index.
/// The first tile to run takes the prefetch distance `pf` (and leaves 0).
#[inline(always)]
unsafe fn run_tiles<
    S: Simd16,
    const NW: usize,
    const NB: usize,
    const ST: usize,
    const UP: bool,
    const FLAT: bool,
    const PIX: usize,
    W: Weight,
>(
    a: &ConvRowArgs,
    g: usize,
    pass: &Pass,
    pf: &mut usize,
    run: std::ops::Range<usize>,
    pos: impl Fn(usize) -> TilePos<NW>,
) {
    debug_assert!(run.end >= NW, "a run ending at {} before a tile of {NW}", run.end);
    let mut q = run.start;
    while q + NW <= run.end {
        tile::<S, NW, NB, ST, UP, FLAT, PIX, W>(a, g, &pos(q), 0, pass, std::mem::take(pf));
        q += NW;
    }
    if q < run.end {
        // Stores only its new pixels (so neither outputs nor partial sums of the
        // overlap are written twice).
        let from = run.end - NW;
        tile::<S, NW, NB, ST, UP, FLAT, PIX, W>(a, g, &pos(from), q - from, pass, std::mem::take(pf));
    }
}

/// Which sources and channel blocks one pass over a tile accumulates.
#[derive(Clone)]
struct Pass {
    src: std::ops::Range<usize>,
    cb: std::ops::Range<usize>,
    /// Start from zero (else from the partial sums in the output).
    first: bool,
    /// Apply bias, residual and activation (else store raw partial sums).
    last: bool,
    /// Floats from a weight to the same one of the next pass, which the pass's first
    /// tile prefetches as it goes (0: none). A task of several rows streams each
    /// pass's weights from memory once, and the hardware prefetcher alone left the deep
    /// layers waiting on it (enc.layer4 at 128x128: 12-17% faster in the network). Up
    /// sources do without: it measured no faster there.
    prefetch: usize,
}

#[inline(always)]
unsafe fn tile<
    S: Simd16,
    const NW: usize,
    const NB: usize,
    const ST: usize,
    const UP: bool,
    const FLAT: bool,
    const PIX: usize,
    W: Weight,
>(
    a: &ConvRowArgs,
    g: usize,
    pos: &TilePos<NW>,
    skip: usize,
    pass: &Pass,
    pf: usize,
) {
    // Pixels below `skip` are guarded inside loops over the whole tile, never by a
    // loop that starts at `skip`: a loop with a run-time start indexes the accumulators
    // at run time and keeps them in memory (the overlapping last tile ran at a third of
    // the speed of the others).
    let mut acc = [[S::zero(); NB]; NW];
    if !pass.first {
        for nb in 0..NB {
            for j in 0..NW {
                if j >= skip {
                    acc[j][nb] = S::load(a.o.at(g * NB + nb, pos.y[j], pos.x[j]));
                }
            }
        }
    }
    let wg = (a.w as *const W).add(g * a.group_stride);
    for src in &a.srcs[pass.src.clone()] {
        let cb = pass.cb.start..pass.cb.end.min(src.cblocks);
        if UP && src.up {
            // Up convs never run flat (`PackedConv::direct_tiling`): a row or parity
            // tile's first pixel places the rest. Their weights are f32 (sums of taps:
            // the entry points have no f16 up kernel).
            debug_assert_eq!(std::mem::size_of::<W>(), 4);
            up_source::<S, NW, NB>(&mut acc, src, wg.add(src.w_off) as *const f32, pos.y[0], pos.x[0], cb);
        } else {
            // Parity tiles step two pixels.
            let dx = if UP && !S::UP_SHARED_BROADCAST { 2 } else { 1 };
            normal_source::<S, NW, NB, ST, FLAT, PIX, W>(&mut acc, src, wg.add(src.w_off), pos, dx, cb, pf);
        }
    }
    if pass.last {
        epilogue::<S, NW, NB>(a, &acc, g, pos, skip);
    } else {
        for nb in 0..NB {
            for j in 0..NW {
                if j >= skip {
                    S::store(a.o.at(g * NB + nb, pos.y[j], pos.x[j]), acc[j][nb]);
                }
            }
        }
    }
}

#[inline(always)]
unsafe fn normal_source<
    S: Simd16,
    const NW: usize,
    const NB: usize,
    const ST: usize,
    const FLAT: bool,
    const PIX: usize,
    W: Weight,
>(
    acc: &mut [[S::V; NB]; NW],
    src: &SrcArgs,
    wsrc: *const W,
    pos: &TilePos<NW>,
    dx: usize,
    cbs: std::ops::Range<usize>,
    pf: usize,
) {
    // The input pixel under each output pixel: for row tiles one pointer and constant
    // offsets (a pointer per pixel cost the 7x7 stem a sixth of its speed), for flat
    // tiles a pointer each.
    let pix: [*const f32; NW] =
        std::array::from_fn(|j| src.base.add(pos.y[j] * ST * src.row_stride + pos.x[j] * ST * PIX));
    let p0 = pix[0];
    // Packed per block: [tap][ic 16][NB * 16].
    let mut wp = wsrc.add(cbs.start * src.block_weights::<NB>());
    for cb in cbs {
        let icn = if cb + 1 == src.cblocks { src.last_ic } else { 16 };
        for t in 0..src.n_taps {
            let off = (cb * src.block_stride) as isize + src.taps[t];
            let p = p0.offset(off);
            for ic in 0..icn {
                let mut w = [S::zero(); NB];
                for nb in 0..NB {
                    w[nb] = W::load::<S>(wp.add(nb * 16));
                    // One prefetch a 64-byte line: f16 vectors take half a line.
                    if pf != 0 && (W::BYTES == 4 || nb % 2 == 0) {
                        // `wrapping_add`: past the last pass this points beyond the weights, and a
                        // prefetch there is harmless where an out-of-bounds `add` is not.
                        S::prefetch(wp.wrapping_add(pf + nb * 16) as *const f32);
                    }
                }
                for j in 0..NW {
                    let x = S::bcast(if FLAT { pix[j].offset(off).add(ic) } else { p.add(j * dx * ST * PIX + ic) });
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
    cbs: std::ops::Range<usize>,
) {
    let dy = oh & 1;
    let i = (oh >> 1) as isize;
    // Both-parity tiles start at an even column; a parity tile's first pixel is odd
    // for the odd parity.
    let par = ow0 & 1;
    // Packed per parity, per block: [a 2][ic 16][par 2][b 2][NB * 16].
    let mut wp = wsrc.add(dy * src.dy_stride + cbs.start * 2 * 16 * 4 * NB * 16);
    // Small-image column k0 - 1, where k0 = ow0 / 2 (rounded down).
    let col = (ow0 / 2) as isize - 1;
    for cb in cbs {
        let icn = if cb + 1 == src.cblocks { src.last_ic } else { 16 };
        for a in 0..2isize {
            let r = i + dy as isize - 1 + a;
            let row = src.base.add(cb * src.block_stride).offset(r * src.row_stride as isize + col * 16);
            if S::UP_SHARED_BROADCAST {
                up_both::<S, NW, NB>(acc, row, wp, icn);
            } else if par == 0 {
                up_one_parity::<S, NW, NB, 0>(acc, row, wp, icn);
            } else {
                up_one_parity::<S, NW, NB, 1>(acc, row, wp, icn);
            }
            wp = wp.add(16 * 4 * NB * 16);
        }
    }
}

/// Both parities in one pass: small column c (relative to `row`, at k0 - 1) feeds even
/// pixel 2c (tap 0) and 2c - 2 (tap 1), odd pixel 2c - 1 (tap 0) and 2c - 3 (tap 1).
#[inline(always)]
unsafe fn up_both<S: Simd16, const NW: usize, const NB: usize>(
    acc: &mut [[S::V; NB]; NW],
    row: *const f32,
    wp: *const f32,
    icn: usize,
) {
    for ic in 0..icn {
        // w[par * 2 + b]
        let mut w = [[S::zero(); NB]; 4];
        for q in 0..4 {
            for nb in 0..NB {
                w[q][nb] = S::load(wp.add((ic * 4 + q) * NB * 16 + nb * 16));
            }
        }
        for c in 0..NW / 2 + 2 {
            let x = S::bcast(row.add(c * 16 + ic));
            for nb in 0..NB {
                if c < NW / 2 {
                    acc[2 * c][nb] = S::fma(x, w[0][nb], acc[2 * c][nb]);
                }
                if c >= 1 && c - 1 < NW / 2 {
                    acc[2 * c - 2][nb] = S::fma(x, w[1][nb], acc[2 * c - 2][nb]);
                    acc[2 * c - 1][nb] = S::fma(x, w[2][nb], acc[2 * c - 1][nb]);
                }
                if c >= 2 {
                    acc[2 * c - 3][nb] = S::fma(x, w[3][nb], acc[2 * c - 3][nb]);
                }
            }
        }
    }
}

/// A parity tile: output pixel j is column 2 (k0 + j) + PAR, which reads small
/// columns j + PAR and j + PAR + 1 (relative to `row`, at k0 - 1): `NW + 1` broadcasts
/// and 2 weight sets feed `2 NW NB` FMAs per input channel (both parities in one tile
/// took 2 broadcasts per 2 NB FMAs, and left the AVX2 path load-bound at 66-76%).
#[inline(always)]
unsafe fn up_one_parity<S: Simd16, const NW: usize, const NB: usize, const PAR: usize>(
    acc: &mut [[S::V; NB]; NW],
    row: *const f32,
    wp: *const f32,
    icn: usize,
) {
    for ic in 0..icn {
        let mut w0 = [S::zero(); NB];
        let mut w1 = [S::zero(); NB];
        let wq = wp.add((ic * 4 + PAR * 2) * NB * 16);
        for nb in 0..NB {
            w0[nb] = S::load(wq.add(nb * 16));
            w1[nb] = S::load(wq.add((NB + nb) * 16));
        }
        let mut x0 = S::bcast(row.add(PAR * 16 + ic));
        for j in 0..NW {
            let x1 = S::bcast(row.add((j + PAR + 1) * 16 + ic));
            for nb in 0..NB {
                acc[j][nb] = S::fma(x0, w0[nb], acc[j][nb]);
                acc[j][nb] = S::fma(x1, w1[nb], acc[j][nb]);
            }
            x0 = x1;
        }
    }
}

#[inline(always)]
unsafe fn epilogue<S: Simd16, const NW: usize, const NB: usize>(
    a: &ConvRowArgs,
    acc: &[[S::V; NB]; NW],
    g: usize,
    pos: &TilePos<NW>,
    skip: usize,
) {
    let o = &a.o;
    let slope = S::splat(o.slope);
    for nb in 0..NB {
        let ob = g * NB + nb;
        let bias = S::load(o.bias.add(ob * 16));
        for (j, accj) in acc.iter().enumerate() {
            if j >= skip {
                o.finish::<S>(accj[nb], bias, slope, ob, pos.y[j], pos.x[j]);
            }
        }
    }
}
