//! AVX2 + FMA: one channel block is a pair of ymm registers; 16 registers allow
//! 12 ymm accumulators.
#![cfg(target_arch = "x86_64")]

use crate::simd::{Simd16, F16};
use std::arch::x86_64::*;

#[derive(Clone, Copy)]
pub struct Avx2;

#[derive(Clone, Copy)]
pub struct Pair(__m256, __m256);

impl Simd16 for Avx2 {
    type V = Pair;
    const NAME: &'static str = "avx2";
    const REGS_PER_V: usize = 2;
    const UP_SHARED_BROADCAST: bool = false;
    const PROBE_CHAINS: usize = 6;
    // 12 ymm accumulators, the input pair and a broadcast: all 16 registers.
    const HEAD_HIDDEN_STEP: usize = 6;

    #[inline(always)]
    unsafe fn load(p: *const f32) -> Pair {
        Pair(_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8)))
    }
    #[inline(always)]
    unsafe fn load_f16(p: *const F16) -> Pair {
        let p = p as *const __m128i;
        Pair(_mm256_cvtph_ps(_mm_loadu_si128(p)), _mm256_cvtph_ps(_mm_loadu_si128(p.add(1))))
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: Pair) {
        _mm256_storeu_ps(p, v.0);
        _mm256_storeu_ps(p.add(8), v.1);
    }
    #[inline(always)]
    unsafe fn bcast(p: *const f32) -> Pair {
        let b = _mm256_broadcast_ss(&*p);
        Pair(b, b)
    }
    #[inline(always)]
    unsafe fn prefetch(p: *const f32) {
        _mm_prefetch::<_MM_HINT_T0>(p as *const i8);
    }
    #[inline(always)]
    unsafe fn gather(p: *const f32, stride: usize) -> Pair {
        let s = stride as i32;
        let lo = _mm256_mullo_epi32(_mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7), _mm256_set1_epi32(s));
        let hi = _mm256_add_epi32(lo, _mm256_set1_epi32(8 * s));
        Pair(_mm256_i32gather_ps::<4>(p, lo), _mm256_i32gather_ps::<4>(p, hi))
    }
    /// Four 8 x 8 transposes (unpack, shuffle, lane permute: 24 shuffles each): the
    /// two gathers per column it replaces cost about 16% of the pixel heads on Zen 2.
    #[inline(always)]
    unsafe fn load_columns(p: *const f32, cols: &mut [Pair; 16]) {
        for (rows, half) in [(0, 0), (8, 1)] {
            for c0 in [0, 8] {
                let t = transpose8(p.add(rows * 16 + c0), 16);
                for (j, v) in t.into_iter().enumerate() {
                    if half == 0 {
                        cols[c0 + j].0 = v;
                    } else {
                        cols[c0 + j].1 = v;
                    }
                }
            }
        }
    }
    #[inline(always)]
    fn splat(x: f32) -> Pair {
        unsafe { Pair(_mm256_set1_ps(x), _mm256_set1_ps(x)) }
    }
    #[inline(always)]
    fn zero() -> Pair {
        unsafe { Pair(_mm256_setzero_ps(), _mm256_setzero_ps()) }
    }
    #[inline(always)]
    fn add(a: Pair, b: Pair) -> Pair {
        unsafe { Pair(_mm256_add_ps(a.0, b.0), _mm256_add_ps(a.1, b.1)) }
    }
    #[inline(always)]
    fn sub(a: Pair, b: Pair) -> Pair {
        unsafe { Pair(_mm256_sub_ps(a.0, b.0), _mm256_sub_ps(a.1, b.1)) }
    }
    #[inline(always)]
    fn mul(a: Pair, b: Pair) -> Pair {
        unsafe { Pair(_mm256_mul_ps(a.0, b.0), _mm256_mul_ps(a.1, b.1)) }
    }
    #[inline(always)]
    fn div(a: Pair, b: Pair) -> Pair {
        unsafe { Pair(_mm256_div_ps(a.0, b.0), _mm256_div_ps(a.1, b.1)) }
    }
    #[inline(always)]
    fn max(a: Pair, b: Pair) -> Pair {
        unsafe { Pair(_mm256_max_ps(a.0, b.0), _mm256_max_ps(a.1, b.1)) }
    }
    #[inline(always)]
    fn min(a: Pair, b: Pair) -> Pair {
        unsafe { Pair(_mm256_min_ps(a.0, b.0), _mm256_min_ps(a.1, b.1)) }
    }
    #[inline(always)]
    fn fma(a: Pair, b: Pair, c: Pair) -> Pair {
        unsafe { Pair(_mm256_fmadd_ps(a.0, b.0, c.0), _mm256_fmadd_ps(a.1, b.1, c.1)) }
    }
    #[inline(always)]
    fn round(a: Pair) -> Pair {
        const R: i32 = _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC;
        unsafe { Pair(_mm256_round_ps::<R>(a.0), _mm256_round_ps::<R>(a.1)) }
    }
    #[inline(always)]
    fn pow2(n: Pair) -> Pair {
        unsafe {
            let f = |x: __m256| {
                let i = _mm256_add_epi32(_mm256_cvtps_epi32(x), _mm256_set1_epi32(127));
                _mm256_castsi256_ps(_mm256_slli_epi32::<23>(i))
            };
            Pair(f(n.0), f(n.1))
        }
    }
    #[inline(always)]
    fn to_array(a: Pair) -> [f32; 16] {
        let mut o = [0.0; 16];
        unsafe {
            _mm256_storeu_ps(o.as_mut_ptr(), a.0);
            _mm256_storeu_ps(o.as_mut_ptr().add(8), a.1);
        }
        o
    }
}

crate::isa::entry_points!(
    Avx2,
    #[target_feature(enable = "avx2,fma,f16c")],
    // Accumulators 2*NB*NW <= 12 of 16 ymm.
    conv: [(2, 3), (2, 2), (2, 1), (1, 6), (1, 4), (1, 2), (1, 1)],
    // Pixels of one column parity: 2*NB*NW accumulators, 4*NB weight ymm and 2 broadcasts.
    conv_up: [(1, 5), (1, 4), (1, 2), (1, 1)],
    // Flat tiles for maps a few tiles wide (the 8x8 and 4x4 levels).
    flat: [(1, 6)],
    // 2x3 tiles need 17 ymm registers and spill; 1x6 measured best.
    prefer: [1, 2],
    // Fitted on a Zen 3 core (kernel-bench --nw 4 against --nw 6): 1x4 tiles win on
    // rows of 8 to 32 pixels, 1x6 from 256.
    overhead: 2
);

/// The 8 x 8 block at `p` (rows `stride` apart) transposed: lane i of result j is
/// `p[i * stride + j]`.
#[inline(always)]
unsafe fn transpose8(p: *const f32, stride: usize) -> [__m256; 8] {
    let r: [__m256; 8] = std::array::from_fn(|i| _mm256_loadu_ps(p.add(i * stride)));
    let t = |a, b| (_mm256_unpacklo_ps(r[a], r[b]), _mm256_unpackhi_ps(r[a], r[b]));
    let ((t0, t1), (t2, t3), (t4, t5), (t6, t7)) = (t(0, 1), t(2, 3), t(4, 5), t(6, 7));
    const LO: i32 = 0x44; // (a0, a1, b0, b1) in each 128-bit lane
    const HI: i32 = 0xee; // (a2, a3, b2, b3)
    let u = [
        _mm256_shuffle_ps::<LO>(t0, t2),
        _mm256_shuffle_ps::<HI>(t0, t2),
        _mm256_shuffle_ps::<LO>(t1, t3),
        _mm256_shuffle_ps::<HI>(t1, t3),
        _mm256_shuffle_ps::<LO>(t4, t6),
        _mm256_shuffle_ps::<HI>(t4, t6),
        _mm256_shuffle_ps::<LO>(t5, t7),
        _mm256_shuffle_ps::<HI>(t5, t7),
    ];
    std::array::from_fn(|j| {
        let (a, b) = (u[j % 4], u[4 + j % 4]);
        if j < 4 {
            _mm256_permute2f128_ps::<0x20>(a, b)
        } else {
            _mm256_permute2f128_ps::<0x31>(a, b)
        }
    })
}
