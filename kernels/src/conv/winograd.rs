//! Winograd F(2x2, 3x3) and F(4x4, 3x3) for 3x3 stride-1 pad-1 convolutions, written
//! once over [`Simd16`] and the tile side M.
//!
//! An M x M output tile comes from a T x T input patch d (T = M + 2): Y = A^T [U (.) V] A
//! with U = G g G^T (per input/output channel pair, at pack time) and V = B^T d B (per
//! input channel, at run time). The T^2 products of (.) summed over input channels are
//! T^2 independent matrix products, tiles x channels times channels x output channels:
//! 16 multiplies per 4 outputs (M = 2) or 36 per 16 (M = 4) where direct convolution
//! does 9 per output (2.25x and 4x fewer), at the price of larger weights (T^2 values
//! per channel pair against 9) and, for M = 4, larger rounding error (the transforms'
//! entries reach 5 and 8; the kernel suite's bound says how much).
//! NCHW16c makes both transforms vector-wide over 16 channels, and each of the T^2
//! products is the direct kernel's tile again (a broadcast per tile, a weight vector
//! per output block), with tiles in the place of pixels.
//!
//! One task is one row of output tiles (M output rows): it transforms a chunk of
//! the row's input patches into a stack buffer V (no scratch to allocate; 128 or 256 KiB
//! at most, L2-resident), then for every group of output blocks runs the T^2 products,
//! each over the whole chunk with that product's weights resident in L1, into a second
//! stack buffer (32 or 64 KiB at most), and the output transform with the epilogue. Patch
//! pixels beyond the input's zero border (odd sizes, the row's last chunk) are read as
//! zeros. A decoder's up+cat conv runs its upsampled source direct first (`conv2d`);
//! the epilogue here then adds those sums, read from the output before it overwrites
//! them, as it adds a residual.

use super::kernel::OutArgs;
use crate::simd::Simd16;

/// f32 values of a task's transformed input chunk, [xi][cb][tile][16]: 128 KiB for
/// F(2x2, 3x3), 256 KiB for F(4x4, 3x3) (whose tiles are 2.25x larger).
pub(crate) const fn v_floats(m: usize) -> usize {
    if m == 2 {
        32 * 1024
    } else {
        64 * 1024
    }
}

/// f32 values of one group's products for the chunk, [xi][tile][nb][16]: 32 or 64 KiB.
pub(crate) const fn m_floats(m: usize) -> usize {
    v_floats(m) / 4
}

const V_MAX: usize = v_floats(4);
const M_MAX: usize = m_floats(4);

/// The tile sides there are kernels for.
pub(crate) const TILES: [usize; 2] = [2, 4];

/// Products per tile (T^2) for tile side `m`.
pub(crate) const fn products_per_tile(m: usize) -> usize {
    (m + 2) * (m + 2)
}

/// G (T x 3) of F(M x M, 3x3): U = G g G^T (Lavin and Gray 2016; for M = 4 the points
/// 0, 1, -1, 2, -2 and infinity).
fn g_matrix(m: usize) -> &'static [[f64; 3]] {
    const G2: [[f64; 3]; 4] = [[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0]];
    const G4: [[f64; 3]; 6] = [
        [0.25, 0.0, 0.0],
        [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
        [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
        [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
        [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
        [0.0, 0.0, 1.0],
    ];
    if m == 2 {
        &G2
    } else {
        &G4
    }
}

/// Tiles per chunk for `cblocks` input channel blocks with `nb` x `nw`-tile
/// micro-kernels (a multiple of `nw`) at tile side `m`, or none when not even `nw`
/// tiles fit the buffers.
pub(crate) fn chunk_tiles(m: usize, cblocks: usize, nb: usize, nw: usize) -> Option<usize> {
    let xi = products_per_tile(m);
    let cap = (v_floats(m) / (xi * cblocks * 16)).min(m_floats(m) / (xi * nb * 16));
    (cap >= nw).then_some(cap / nw * nw)
}

/// Group `g`'s transformed weights into `dst`, laid out [xi T^2][cb][ic 16][lanes]:
/// U = G g G^T in f64, rounded once. Lanes and input channels past the real ones stay zero.
pub(crate) fn pack_group(m: usize, oc: usize, ic: usize, weights: &[f32], g: usize, lanes: usize, dst: &mut [f32]) {
    let (gm, t) = (g_matrix(m), m + 2);
    let cb_n = ic.div_ceil(16);
    for o in (g * lanes..(g + 1) * lanes).filter(|&o| o < oc) {
        for i in 0..ic {
            let w = |kh: usize, kw: usize| weights[((o * ic + i) * 3 + kh) * 3 + kw] as f64;
            for (xi, nu) in (0..t * t).map(|x| (x / t, x % t)) {
                let mut u = 0.0;
                for kh in 0..3 {
                    for kw in 0..3 {
                        u += gm[xi][kh] * w(kh, kw) * gm[nu][kw];
                    }
                }
                let idx = ((xi * t + nu) * cb_n * 16 + i) * lanes + (o - g * lanes);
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

/// One task: output tile row `tr` (output rows M tr .. M tr + M - 1).
#[inline(always)]
pub(crate) unsafe fn tile_row<S: Simd16, const M: usize, const NW: usize, const NB: usize>(a: &WinoArgs, tr: usize) {
    let mut v = std::mem::MaybeUninit::<[f32; V_MAX]>::uninit();
    let mut m = std::mem::MaybeUninit::<[f32; M_MAX]>::uninit();
    let (v, m) = (v.as_mut_ptr() as *mut f32, m.as_mut_ptr() as *mut f32);
    let tiles = a.o.ow.div_ceil(M);
    let mut t0 = 0;
    while t0 < tiles {
        // Whole micro-kernel steps: the chunk's last tiles may lie past the row (zeros in,
        // nothing stored).
        let n = a.chunk.min(tiles - t0).div_ceil(NW) * NW;
        transform_input::<S, M>(a, tr, t0, n, v);
        for g in 0..a.groups {
            products::<S, M, NW, NB>(a, v, n, a.w.add(g * a.group_stride), m);
            transform_output::<S, M, NB>(a, m, n, g, tr, t0);
        }
        t0 += n;
    }
}

/// The patch side T = M + 2 for the kernels' fixed-size arrays (M = 2 uses the first 4).
const T_MAX: usize = 6;

/// V = B^T d B for tiles t0 .. t0 + n of row `tr`, every input block, into `v`
/// ([xi][cb][tile][16], `n` tiles per (xi, cb)).
#[inline(always)]
unsafe fn transform_input<S: Simd16, const M: usize>(a: &WinoArgs, tr: usize, t0: usize, n: usize, v: *mut f32) {
    let t = M + 2;
    // Patch row r and column c are in the input or its border while r, c <= size
    // (the conv needs a border of 1); beyond, zeros.
    let row0 = (M * tr) as isize - 1;
    let rows_in = |r: isize| r <= a.o.oh as isize;
    for cb in 0..a.cblocks {
        let base = a.src.add(cb * a.src_bs);
        for tile in 0..n {
            let col0 = (M * (t0 + tile)) as isize - 1;
            let mut d = [[S::zero(); T_MAX]; T_MAX];
            for (i, di) in d.iter_mut().enumerate().take(t) {
                let r = row0 + i as isize;
                if !rows_in(r) {
                    continue;
                }
                let p = base.offset(r * a.src_rs as isize + col0 * 16);
                for (j, dij) in di.iter_mut().enumerate().take(t) {
                    if col0 + j as isize <= a.o.ow as isize {
                        *dij = S::load(p.add(j * 16));
                    }
                }
            }
            // Columns, then rows.
            let mut u = [[S::zero(); T_MAX]; T_MAX];
            for i in 0..t {
                u[i] = input_1d::<S, M>(d[i]);
            }
            for j in 0..t {
                let col = input_1d::<S, M>(std::array::from_fn(|i| u[i][j]));
                for (i, x) in col.into_iter().enumerate().take(t) {
                    S::store(v.add((((i * t + j) * a.cblocks + cb) * n + tile) * 16), x);
                }
            }
        }
    }
}

/// B^T x for one line of a patch (the first T entries).
#[inline(always)]
fn input_1d<S: Simd16, const M: usize>(d: [S::V; T_MAX]) -> [S::V; T_MAX] {
    let z = S::zero();
    if M == 2 {
        // B^T = [1 0 -1 0; 0 1 1 0; 0 -1 1 0; 0 1 0 -1].
        [S::sub(d[0], d[2]), S::add(d[1], d[2]), S::sub(d[2], d[1]), S::sub(d[1], d[3]), z, z]
    } else {
        // B^T = [4 0 -5 0 1 0; 0 -4 -4 1 1 0; 0 4 -4 -1 1 0; 0 -2 -1 2 1 0;
        //        0 2 -1 -2 1 0; 0 4 0 -5 0 1], factored as in NNPACK.
        let c = S::splat;
        let t1 = S::fma(c(-4.0), d[2], d[4]);
        let t2 = S::fma(c(-4.0), d[1], d[3]);
        let t3 = S::sub(d[4], d[2]);
        let t4 = S::sub(d[3], d[1]);
        [
            S::fma(c(4.0), d[0], S::fma(c(-5.0), d[2], d[4])),
            S::add(t1, t2),
            S::sub(t1, t2),
            S::fma(c(2.0), t4, t3),
            S::fma(c(-2.0), t4, t3),
            S::fma(c(4.0), d[1], S::fma(c(-5.0), d[3], d[5])),
        ]
    }
}

/// A^T x for one line of a tile's products (the first M entries).
#[inline(always)]
fn output_1d<S: Simd16, const M: usize>(q: [S::V; T_MAX]) -> [S::V; 4] {
    let z = S::zero();
    if M == 2 {
        // A^T = [1 1 1 0; 0 1 -1 -1].
        [S::add(S::add(q[0], q[1]), q[2]), S::sub(S::sub(q[1], q[2]), q[3]), z, z]
    } else {
        // A^T = [1 1 1 1 1 0; 0 1 -1 2 -2 0; 0 1 1 4 4 0; 0 1 -1 8 -8 1].
        let c = S::splat;
        let (a, b) = (S::add(q[1], q[2]), S::sub(q[1], q[2]));
        let (s, d) = (S::add(q[3], q[4]), S::sub(q[3], q[4]));
        [S::add(S::add(q[0], a), s), S::fma(c(2.0), d, b), S::fma(c(4.0), s, a), S::add(S::fma(c(8.0), d, b), q[5])]
    }
}

/// The T^2 products over the chunk's `n` tiles for one group, into `m`
/// ([xi][tile][nb][16]): m = sum over input channels of V[xi][channel][tile] times
/// U[xi][channel][lanes of nb].
#[inline(always)]
unsafe fn products<S: Simd16, const M: usize, const NW: usize, const NB: usize>(
    a: &WinoArgs,
    v: *const f32,
    n: usize,
    wg: *const f32,
    m: *mut f32,
) {
    for xi in 0..products_per_tile(M) {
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
unsafe fn transform_output<S: Simd16, const M: usize, const NB: usize>(
    a: &WinoArgs,
    m: *const f32,
    n: usize,
    g: usize,
    tr: usize,
    t0: usize,
) {
    let (o, t) = (&a.o, M + 2);
    let slope = S::splat(o.slope);
    for nb in 0..NB {
        let ob = g * NB + nb;
        let bias = S::load(o.bias.add(ob * 16));
        for j in 0..n {
            let x0 = M * (t0 + j);
            if x0 >= o.ow {
                break;
            }
            let q = |xi: usize| S::load(m.add(((xi * n + j) * NB + nb) * 16));
            // Rows, then columns.
            let mut s = [[S::zero(); T_MAX]; 4];
            for c in 0..t {
                let col = output_1d::<S, M>(std::array::from_fn(|r| if r < t { q(r * t + c) } else { S::zero() }));
                for r in 0..M {
                    s[r][c] = col[r];
                }
            }
            for (dy, sr) in s.iter().enumerate().take(M) {
                let y = M * tr + dy;
                if y >= o.oh {
                    break;
                }
                let ys = output_1d::<S, M>(*sr);
                for (dx, &yv) in ys.iter().enumerate().take(M) {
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
