//! The one abstraction every ISA path implements: a vector of 16 f32 lanes, which is
//! exactly one channel block of the NCHW16c layout.
//!
//! AVX-512 holds it in one zmm register, AVX2 in two ymm registers, the portable path
//! in a `[f32; 16]` that LLVM lowers to four NEON or SSE registers. Kernels are written
//! once, generic over [`Simd16`], and instantiated inside each ISA's
//! `#[target_feature]` entry points (see `isa/mod.rs`), in the manner of faer/pulp:
//! every method here is `#[inline(always)]` so that it is compiled with the features of
//! the entry point it is inlined into.

/// A 16-lane f32 vector.
///
/// # Safety
///
/// All pointer methods read or write 16 consecutive f32 unless said otherwise; callers
/// guarantee the memory is valid (stated once here for every method).
#[allow(clippy::missing_safety_doc)]
pub trait Simd16: Copy + Send + Sync + 'static {
    type V: Copy;
    /// The name used by `IMAGEMANIP_ISA`, the benchmarks and the docs.
    const NAME: &'static str;
    /// Machine registers one `V` occupies (1 for zmm, 2 for ymm pairs, 4 for NEON/SSE).
    const REGS_PER_V: usize;
    /// Independent FMA chains the peak probe runs (enough to cover FMA latency, few
    /// enough to stay in registers).
    const PROBE_CHAINS: usize;
    /// Whether the upsampling conv path may keep four weight sets live and share each
    /// broadcast between both output column parities (needs about 2 * NB * NW + 4 * NB + 1
    /// registers: only AVX-512's 32 zmm afford it). Otherwise each tile holds pixels of
    /// one column parity, and its menu's widths count pixels of that parity.
    const UP_SHARED_BROADCAST: bool;
    /// Hidden units the pixel heads accumulate per step (`REGS_PER_V` registers each),
    /// enough independent FMA chains to cover the FMA latency beside the input vector;
    /// even, at most 8 (the heads pad the hidden layer to pairs).
    const HEAD_HIDDEN_STEP: usize;

    unsafe fn load(p: *const f32) -> Self::V;
    /// 16 IEEE binary16 values at `p` (32 bytes), converted to f32 (exactly: every f16
    /// is an f32).
    unsafe fn load_f16(p: *const F16) -> Self::V;
    unsafe fn store(p: *mut f32, v: Self::V);
    /// Broadcast `*p` to all lanes (folded into the FMA as an embedded broadcast on AVX-512).
    unsafe fn bcast(p: *const f32) -> Self::V;
    /// Hint that the 64-byte line holding `*p` is read soon. A hint only: it never
    /// faults, whatever `p` is, and is a no-op on paths without one.
    #[inline(always)]
    unsafe fn prefetch(_p: *const f32) {}
    /// Lane i = `*p.add(i * stride)`.
    unsafe fn gather(p: *const f32, stride: usize) -> Self::V;
    /// The 16 x 16 block at `p` (16 rows of 16 consecutive f32), column by column:
    /// lane i of `cols[j]` = `*p.add(i * 16 + j)`. One NCHW16c channel block of 16
    /// pixels becomes one vector per channel.
    #[inline(always)]
    unsafe fn load_columns(p: *const f32, cols: &mut [Self::V; 16]) {
        for (j, c) in cols.iter_mut().enumerate() {
            *c = Self::gather(p.add(j), 16);
        }
    }
    fn splat(x: f32) -> Self::V;
    fn zero() -> Self::V;
    fn add(a: Self::V, b: Self::V) -> Self::V;
    fn sub(a: Self::V, b: Self::V) -> Self::V;
    fn mul(a: Self::V, b: Self::V) -> Self::V;
    fn div(a: Self::V, b: Self::V) -> Self::V;
    fn max(a: Self::V, b: Self::V) -> Self::V;
    fn min(a: Self::V, b: Self::V) -> Self::V;
    /// `a * b + c` (fused where the ISA has FMA).
    fn fma(a: Self::V, b: Self::V, c: Self::V) -> Self::V;
    /// Round to the nearest integer (ties to even), as f32.
    fn round(a: Self::V) -> Self::V;
    /// `2^n` for integral `n` in [-126, 127].
    fn pow2(n: Self::V) -> Self::V;
    fn to_array(a: Self::V) -> [f32; 16];
}

/// An IEEE binary16 value, as its bits: the element of weights packed in f16.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[repr(transparent)]
pub struct F16(pub u16);

impl F16 {
    /// `x` as f16 if it is exactly one (zero and subnormals included), else None: the
    /// weights that may be packed in f16 are those a conversion does not change.
    pub fn exact(x: f32) -> Option<F16> {
        let b = x.to_bits();
        let sign = ((b >> 16) & 0x8000) as u16;
        let (e, m) = (((b >> 23) & 0xff) as i32, b & 0x7f_ffff);
        if e == 0xff {
            return None;
        }
        if e == 0 && m == 0 {
            return Some(F16(sign));
        }
        let exp = e - 127;
        if (-14..=15).contains(&exp) {
            return (m & 0x1fff == 0).then(|| F16(sign | (((exp + 15) as u16) << 10) | (m >> 13) as u16));
        }
        if (-24..-14).contains(&exp) {
            // (1.m) 2^exp = k 2^-24 with k = significand >> (-exp - 1), below 2^10.
            let (full, shift) = (m | 0x80_0000, (-exp - 1) as u32);
            return (full & ((1 << shift) - 1) == 0).then(|| F16(sign | (full >> shift) as u16));
        }
        None
    }

    pub fn to_f32(self) -> f32 {
        let h = self.0 as u32;
        let sign = (h & 0x8000) << 16;
        let (e, m) = ((h >> 10) & 0x1f, h & 0x3ff);
        let magnitude = match e {
            0 => {
                // Zero and subnormals: m 2^-24, exact in f32.
                let v = m as f32 * (1.0 / 16_777_216.0);
                return if sign != 0 { -v } else { v };
            }
            31 => 0x7f80_0000 | (m << 13),
            _ => ((e + 112) << 23) | (m << 13),
        };
        f32::from_bits(sign | magnitude)
    }
}

/// Vector math built only from [`Simd16`] primitives, so every ISA gets it for free.
pub mod math {
    use super::Simd16;

    #[inline(always)]
    pub fn abs<S: Simd16>(x: S::V) -> S::V {
        S::max(x, S::sub(S::zero(), x))
    }

    /// exp(x), Cephes `expf` (relative error about 2e-7 on [-87, 88]); clamped outside.
    /// A non-finite x gives NaN on every path (the clamp's max/min would turn NaN into a
    /// bound on some ISAs, and sigmoid(NaN) into a confident 1): `x * 0` is 0 for every
    /// finite x and NaN otherwise, and is added to the result.
    #[inline(always)]
    pub fn exp<S: Simd16>(x: S::V) -> S::V {
        let poison = S::mul(x, S::zero());
        let x = S::min(S::max(x, S::splat(-87.3)), S::splat(88.7));
        let n = S::round(S::mul(x, S::splat(std::f32::consts::LOG2_E)));
        // Cody-Waite: ln 2 split so that n * C1 is exact.
        let r = S::fma(n, S::splat(-0.693_359_4), x);
        let r = S::fma(n, S::splat(2.121_944_4e-4), r);
        let mut p = S::splat(1.987_569_1e-4);
        p = S::fma(p, r, S::splat(1.398_199_9e-3));
        p = S::fma(p, r, S::splat(8.333_452e-3));
        p = S::fma(p, r, S::splat(4.166_579_6e-2));
        p = S::fma(p, r, S::splat(1.666_666_5e-1));
        p = S::fma(p, r, S::splat(5e-1));
        let r2 = S::mul(r, r);
        let y = S::add(S::fma(p, r2, r), S::splat(1.0));
        S::add(S::mul(y, S::pow2(n)), poison)
    }

    /// log(1 + t) for t in [0, 1], as 2 atanh(s) with s = t / (2 + t) in [0, 1/3]:
    /// exact for tiny t (no 1 + t cancellation) and needs no exponent bit tricks.
    #[inline(always)]
    pub fn log1p_unit<S: Simd16>(t: S::V) -> S::V {
        let s = S::div(t, S::add(S::splat(2.0), t));
        let s2 = S::mul(s, s);
        // 2 (s + s^3/3 + ... + s^15/15): truncation below 1e-9 for s <= 1/3.
        let mut p = S::splat(2.0 / 15.0);
        p = S::fma(p, s2, S::splat(2.0 / 13.0));
        p = S::fma(p, s2, S::splat(2.0 / 11.0));
        p = S::fma(p, s2, S::splat(2.0 / 9.0));
        p = S::fma(p, s2, S::splat(2.0 / 7.0));
        p = S::fma(p, s2, S::splat(2.0 / 5.0));
        p = S::fma(p, s2, S::splat(2.0 / 3.0));
        p = S::fma(p, s2, S::splat(2.0));
        S::mul(p, s)
    }

    #[inline(always)]
    pub fn sigmoid<S: Simd16>(x: S::V) -> S::V {
        let one = S::splat(1.0);
        S::div(one, S::add(one, exp::<S>(S::sub(S::zero(), x))))
    }

    /// softplus(x) = max(x, 0) + log1p(exp(-|x|)), stable for all finite x; NaN for a
    /// non-finite one (through `exp`).
    #[inline(always)]
    pub fn softplus<S: Simd16>(x: S::V) -> S::V {
        let t = exp::<S>(S::sub(S::zero(), abs::<S>(x)));
        S::add(S::max(x, S::zero()), log1p_unit::<S>(t))
    }

    /// leaky ReLU for slope in [0, 1]: max(x, slope x).
    #[inline(always)]
    pub fn leaky<S: Simd16>(x: S::V, slope: S::V) -> S::V {
        S::max(x, S::mul(x, slope))
    }
}

#[cfg(test)]
mod tests {
    use super::F16;

    #[test]
    fn every_f16_converts_exactly_and_back() {
        for h in 0..=u16::MAX {
            let f = F16(h);
            let x = f.to_f32();
            let e = (h >> 10) & 0x1f;
            if e == 31 {
                assert!(F16::exact(x).is_none(), "{h:#06x}: infinities and NaN are not weights");
                continue;
            }
            assert_eq!(F16::exact(x), Some(f), "{h:#06x} = {x:e}");
            // One unit in f32's last place away is not an f16 (zero excepted: its
            // neighbours are f32 subnormals, below f16's range).
            if x != 0.0 {
                assert!(F16::exact(f32::from_bits(x.to_bits() + 1)).is_none(), "{h:#06x} + 1 ulp");
            }
        }
        assert_eq!(F16(0x3c00).to_f32(), 1.0);
        assert_eq!(F16(0x0001).to_f32(), 2.0f32.powi(-24), "the smallest subnormal");
        assert_eq!(F16(0x7bff).to_f32(), 65504.0, "the largest normal");
        assert!(F16::exact(65520.0).is_none() && F16::exact(2.0f32.powi(-25)).is_none(), "out of range");
    }
}
