//! AVX-512F: one channel block is one zmm register; 32 registers allow 28-accumulator
//! tiles, and the broadcast of an input value folds into the FMA.
#![cfg(target_arch = "x86_64")]

use crate::simd::{Simd16, F16};
use std::arch::x86_64::*;

#[derive(Clone, Copy)]
pub struct Avx512;

impl Simd16 for Avx512 {
    type V = __m512;
    const NAME: &'static str = "avx512";
    const REGS_PER_V: usize = 1;
    const UP_SHARED_BROADCAST: bool = true;
    // 8 zmm accumulators: the 8 FMA chains two 512-bit pipes need at 4 cycles (steps
    // of 10, 12 and 16 measured no faster on Zen 5).
    const HEAD_HIDDEN_STEP: usize = 8;
    const PROBE_CHAINS: usize = 16;

    #[inline(always)]
    unsafe fn load(p: *const f32) -> __m512 {
        _mm512_loadu_ps(p)
    }
    #[inline(always)]
    unsafe fn load_f16(p: *const F16) -> __m512 {
        _mm512_cvtph_ps(_mm256_loadu_si256(p as *const __m256i))
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: __m512) {
        _mm512_storeu_ps(p, v)
    }
    #[inline(always)]
    unsafe fn bcast(p: *const f32) -> __m512 {
        _mm512_set1_ps(*p)
    }
    #[inline(always)]
    unsafe fn prefetch(p: *const f32) {
        _mm_prefetch::<_MM_HINT_T0>(p as *const i8);
    }
    #[inline(always)]
    unsafe fn gather(p: *const f32, stride: usize) -> __m512 {
        let s = stride as i32;
        let idx = _mm512_mullo_epi32(
            _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15),
            _mm512_set1_epi32(s),
        );
        _mm512_i32gather_ps::<4>(idx, p)
    }
    /// A 16 x 16 transpose (unpack, in-lane shuffle, two 128-bit lane shuffles: 64
    /// shuffles) in place of 16 gathers, which held the pixel heads at 67% of peak.
    #[inline(always)]
    unsafe fn load_columns(p: *const f32, cols: &mut [__m512; 16]) {
        let r: [__m512; 16] = std::array::from_fn(|j| _mm512_loadu_ps(p.add(j * 16)));
        // Pairs of rows interleaved: t[2i] = (a0 b0 a1 b1 ...) per 128-bit lane.
        let t: [__m512; 16] = std::array::from_fn(|i| {
            let (a, b) = (r[i / 2 * 2], r[i / 2 * 2 + 1]);
            if i % 2 == 0 {
                _mm512_unpacklo_ps(a, b)
            } else {
                _mm512_unpackhi_ps(a, b)
            }
        });
        // Four rows per lane: u[4k + m] holds column 4 l + m of rows 4k .. 4k + 3 in lane l.
        let u: [__m512; 16] = std::array::from_fn(|i| {
            let (k, m) = (i / 4, i % 4);
            let (a, b) = (t[4 * k + m / 2], t[4 * k + 2 + m / 2]);
            if m % 2 == 0 {
                _mm512_shuffle_ps::<0x44>(a, b)
            } else {
                _mm512_shuffle_ps::<0xEE>(a, b)
            }
        });
        // Lanes: v[8 h + 4 q + m] holds rows 8 h .. 8 h + 7 of columns 4 l + m for
        // lanes l = q and q + 2.
        let v: [__m512; 16] = std::array::from_fn(|i| {
            let (h, q, m) = (i / 8, (i / 4) % 2, i % 4);
            let (a, b) = (u[8 * h + m], u[8 * h + 4 + m]);
            if q == 0 {
                _mm512_shuffle_f32x4::<0x88>(a, b)
            } else {
                _mm512_shuffle_f32x4::<0xDD>(a, b)
            }
        });
        for (i, c) in cols.iter_mut().enumerate() {
            let (half, j) = (i / 8, i % 8);
            *c = if half == 0 {
                _mm512_shuffle_f32x4::<0x88>(v[j], v[8 + j])
            } else {
                _mm512_shuffle_f32x4::<0xDD>(v[j], v[8 + j])
            };
        }
    }
    #[inline(always)]
    fn splat(x: f32) -> __m512 {
        unsafe { _mm512_set1_ps(x) }
    }
    #[inline(always)]
    fn zero() -> __m512 {
        unsafe { _mm512_setzero_ps() }
    }
    #[inline(always)]
    fn add(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_add_ps(a, b) }
    }
    #[inline(always)]
    fn sub(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_sub_ps(a, b) }
    }
    #[inline(always)]
    fn mul(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_mul_ps(a, b) }
    }
    #[inline(always)]
    fn div(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_div_ps(a, b) }
    }
    #[inline(always)]
    fn max(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_max_ps(a, b) }
    }
    #[inline(always)]
    fn min(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_min_ps(a, b) }
    }
    #[inline(always)]
    fn fma(a: __m512, b: __m512, c: __m512) -> __m512 {
        unsafe { _mm512_fmadd_ps(a, b, c) }
    }
    #[inline(always)]
    fn round(a: __m512) -> __m512 {
        unsafe { _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(a) }
    }
    #[inline(always)]
    fn pow2(n: __m512) -> __m512 {
        unsafe { _mm512_scalef_ps(_mm512_set1_ps(1.0), n) }
    }
    #[inline(always)]
    fn to_array(a: __m512) -> [f32; 16] {
        let mut o = [0.0; 16];
        unsafe { _mm512_storeu_ps(o.as_mut_ptr(), a) };
        o
    }
}

crate::isa::entry_points!(
    Avx512,
    #[target_feature(enable = "avx512f,avx2,fma")],
    // (channel blocks per tile, pixels per tile): accumulators NB*NW <= 28 of 32 zmm.
    conv: [(4, 6), (4, 4), (4, 2), (4, 1), (2, 14), (2, 12), (2, 8), (2, 4), (2, 2), (2, 1),
           (1, 28), (1, 24), (1, 16), (1, 8), (1, 4), (1, 2), (1, 1)],
    // The upsampling source keeps 4 * NB weight vectors live: NB*NW + 4*NB <= 30.
    conv_up: [(4, 2), (2, 10), (2, 8), (2, 4), (2, 2), (1, 24), (1, 16), (1, 8), (1, 4), (1, 2)],
    // Not measured on an AVX-512 CPU yet: row tiles only.
    flat: [],
    prefer: [2, 4, 1],
    overhead: 3
);
