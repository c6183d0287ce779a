//! Winograd F(2x2, 3x3) for 3x3 stride-1 pad-1 convolutions, written once over
//! [`Simd16`].
//!
//! A 2x2 output tile comes from a 4x4 input patch d: Y = A^T [U (.) V] A with
//! U = G g G^T (per input/output channel pair, at pack time) and V = B^T d B (per input
//! channel, at run time). The 16 products of (.) summed over input channels are 16
//! independent matrix products, tiles x channels times channels x output channels:
//! 16 multiplies per 4 outputs where direct convolution does 36 (2.25x fewer).
//! NCHW16c makes both transforms vector-wide over 16 channels, and each of the 16
//! products is the direct kernel's tile again (a broadcast per tile, a weight vector
//! per output block), with tiles in the place of pixels.
//!
//! One task is one row of output tiles (two output rows): it transforms a chunk of
//! the row's input patches into a stack buffer V (no scratch to allocate; 128 KiB at
//! most, L2-resident), then for every group of output blocks runs the 16 products,
//! each over the whole chunk with that product's weights resident in L1, into a second
//! stack buffer M (32 KiB at most), and the output transform with the epilogue. Patch
//! pixels beyond the input's zero border (odd sizes, the row's last chunk) are read as
//! zeros. A decoder's up+cat conv runs its upsampled source direct first (`conv2d`);
//! the epilogue here then adds those sums, read from the output before it overwrites
//! them, as it adds a residual.

use super::kernel::OutArgs;
use crate::simd::Simd16;

/// f32 values of a task's transformed input chunk, [16][cb][tile][16]: 128 KiB.
pub(crate) const V_FLOATS: usize = 32 * 1024;
/// f32 values of one group's products for the chunk, [16][tile][nb][16]: 32 KiB.
pub(crate) const M_FLOATS: usize = 8 * 1024;

/// G (4x3): U = G g G^T.
const G: [[f64; 3]; 4] = [[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0]];

/// Tiles per chunk for `cblocks` input channel blocks with `nb` x `nw`-tile
/// micro-kernels (a multiple of `nw`), or none when not even `nw` tiles fit the buffers.
pub(crate) fn chunk_tiles(cblocks: usize, nb: usize, nw: usize) -> Option<usize> {
    let cap = (V_FLOATS / (16 * cblocks * 16)).min(M_FLOATS / (16 * nb * 16));
    (cap >= nw).then_some(cap / nw * nw)
}

/// Group `g`'s transformed weights into `dst`, laid out [xi 16][cb][ic 16][lanes]:
/// U = G g G^T in f64, rounded once. Lanes and input channels past the real ones stay zero.
pub(crate) fn pack_group(oc: usize, ic: usize, weights: &[f32], g: usize, lanes: usize, dst: &mut [f32]) {
    let cb_n = ic.div_ceil(16);
    for o in (g * lanes..(g + 1) * lanes).filter(|&o| o < oc) {
        for i in 0..ic {
            let w = |kh: usize, kw: usize| weights[((o * ic + i) * 3 + kh) * 3 + kw] as f64;
            for (xi, nu) in (0..16).map(|x| (x / 4, x % 4)) {
                let mut u = 0.0;
                for kh in 0..3 {
                    for kw in 0..3 {
                        u += G[xi][kh] * w(kh, kw) * G[nu][kw];
                    }
                }
                let idx = ((xi * 4 + nu) * cb_n * 16 + i) * lanes + (o - g * lanes);
                dst[idx] = u as f32;
            }
        }
    }
}

pub(crate) struct WinoArgs {
    /// Interior pixel (0, 0) of the input's block 0.
    pub src: *const f32,
    pub src_bs: usize,
    pub src_rs: usize,
    pub cblocks: usize,
    /// Real channels in the last input block.
    pub last_ic: usize,
    pub w: *const f32,
    pub group_stride: usize,
    pub groups: usize,
    /// Tiles per chunk (see [`chunk_tiles`]).
    pub chunk: usize,
    /// The output (its size is the input's) and the epilogue.
    pub o: OutArgs,
}

// SAFETY: as `ConvRowArgs`: read by the pool's threads while `conv2d`'s caller holds
// the borrows; tasks write disjoint output rows.
unsafe impl Sync for WinoArgs {}
unsafe impl Send for WinoArgs {}

/// One task: output tile row `tr` (output rows 2 tr and 2 tr + 1).
#[inline(always)]
pub(crate) unsafe fn tile_row<S: Simd16, const NW: usize, const NB: usize>(a: &WinoArgs, tr: usize) {
    let mut v = std::mem::MaybeUninit::<[f32; V_FLOATS]>::uninit();
    let mut m = std::mem::MaybeUninit::<[f32; M_FLOATS]>::uninit();
    let (v, m) = (v.as_mut_ptr() as *mut f32, m.as_mut_ptr() as *mut f32);
    let tiles = a.o.ow.div_ceil(2);
    let mut t0 = 0;
    while t0 < tiles {
        // Whole micro-kernel steps: the chunk's last tiles may lie past the row (zeros in,
        // nothing stored).
        let n = a.chunk.min(tiles - t0).div_ceil(NW) * NW;
        transform_input::<S>(a, tr, t0, n, v);
        for g in 0..a.groups {
            products::<S, NW, NB>(a, v, n, a.w.add(g * a.group_stride), m);
            transform_output::<S, NB>(a, m, n, g, tr, t0);
        }
        t0 += n;
    }
}

/// V = B^T d B for tiles t0 .. t0 + n of row `tr`, every input block, into `v`
/// ([xi][cb][tile][16], `n` tiles per (xi, cb)).
#[inline(always)]
unsafe fn transform_input<S: Simd16>(a: &WinoArgs, tr: usize, t0: usize, n: usize, v: *mut f32) {
    // Patch row r and column c are in the input or its border while r, c <= size
    // (the conv needs a border of 1); beyond, zeros.
    let row0 = 2 * tr as isize - 1;
    let rows_in = |r: isize| r <= a.o.oh as isize;
    for cb in 0..a.cblocks {
        let base = a.src.add(cb * a.src_bs);
        for t in 0..n {
            let col0 = 2 * (t0 + t) as isize - 1;
            let mut d = [[S::zero(); 4]; 4];
            for (i, di) in d.iter_mut().enumerate() {
                let r = row0 + i as isize;
                if !rows_in(r) {
                    continue;
                }
                let p = base.offset(r * a.src_rs as isize + col0 * 16);
                for (j, dij) in di.iter_mut().enumerate() {
                    if col0 + j as isize <= a.o.ow as isize {
                        *dij = S::load(p.add(j * 16));
                    }
                }
            }
            // Columns, then rows: B^T = [1 0 -1 0; 0 1 1 0; 0 -1 1 0; 0 1 0 -1].
            let mut u = [[S::zero(); 4]; 4];
            for i in 0..4 {
                u[i] = [
                    S::sub(d[i][0], d[i][2]),
                    S::add(d[i][1], d[i][2]),
                    S::sub(d[i][2], d[i][1]),
                    S::sub(d[i][1], d[i][3]),
                ];
            }
            for j in 0..4 {
                let col = [
                    S::sub(u[0][j], u[2][j]),
                    S::add(u[1][j], u[2][j]),
                    S::sub(u[2][j], u[1][j]),
                    S::sub(u[1][j], u[3][j]),
                ];
                for (i, x) in col.into_iter().enumerate() {
                    S::store(v.add((((i * 4 + j) * a.cblocks + cb) * n + t) * 16), x);
                }
            }
        }
    }
}

/// The 16 products over the chunk's `n` tiles for one group, into `m`
/// ([xi][tile][nb][16]): m = sum over input channels of V[xi][channel][tile] times
/// U[xi][channel][lanes of nb].
#[inline(always)]
unsafe fn products<S: Simd16, const NW: usize, const NB: usize>(
    a: &WinoArgs,
    v: *const f32,
    n: usize,
    wg: *const f32,
    m: *mut f32,
) {
    for xi in 0..16 {
        let wx = wg.add(xi * a.cblocks * 16 * NB * 16);
        for j0 in (0..n).step_by(NW) {
            let mut acc = [[S::zero(); NB]; NW];
            let mut wp = wx;
            for cb in 0..a.cblocks {
                let icn = if cb + 1 == a.cblocks { a.last_ic } else { 16 };
                let vb = v.add(((xi * a.cblocks + cb) * n + j0) * 16);
                for ic in 0..icn {
                    let mut w = [S::zero(); NB];
                    for nb in 0..NB {
                        w[nb] = S::load(wp.add(nb * 16));
                    }
                    for j in 0..NW {
                        let x = S::bcast(vb.add(j * 16 + ic));
                        for nb in 0..NB {
                            acc[j][nb] = S::fma(x, w[nb], acc[j][nb]);
                        }
                    }
                    wp = wp.add(NB * 16);
                }
                wp = wp.add((16 - icn) * NB * 16);
            }
            for j in 0..NW {
                for nb in 0..NB {
                    S::store(m.add(((xi * n + j0 + j) * NB + nb) * 16), acc[j][nb]);
                }
            }
        }
    }
}

/// Y = A^T M A per tile and output block, then bias, residual and activation, stored
/// where the tile lies inside the output. Tiles t0 .. t0 + n of row `tr`.
#[inline(always)]
unsafe fn transform_output<S: Simd16, const NB: usize>(
    a: &WinoArgs,
    m: *const f32,
    n: usize,
    g: usize,
    tr: usize,
    t0: usize,
) {
    let o = &a.o;
    let slope = S::splat(o.slope);
    for nb in 0..NB {
        let ob = g * NB + nb;
        let bias = S::load(o.bias.add(ob * 16));
        for j in 0..n {
            let x0 = 2 * (t0 + j);
            if x0 >= o.ow {
                break;
            }
            let q = |xi: usize| S::load(m.add(((xi * n + j) * NB + nb) * 16));
            // Rows, then columns: A^T = [1 1 1 0; 0 1 -1 -1].
            let mut s = [[S::zero(); 4]; 2];
            for c in 0..4 {
                s[0][c] = S::add(S::add(q(c), q(4 + c)), q(8 + c));
                s[1][c] = S::sub(S::sub(q(4 + c), q(8 + c)), q(12 + c));
            }
            for (dy, sr) in s.iter().enumerate() {
                let y = 2 * tr + dy;
                if y >= o.oh {
                    break;
                }
                let ys = [S::add(S::add(sr[0], sr[1]), sr[2]), S::sub(S::sub(sr[1], sr[2]), sr[3])];
                for (dx, yv) in ys.into_iter().enumerate() {
                    let x = x0 + dx;
                    if x >= o.ow {
                        break;
                    }
                    o.finish::<S>(yv, bias, slope, ob, y, x);
                }
            }
        }
    }
}
