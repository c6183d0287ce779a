//! Portable path: plain Rust on `[f32; 16]`, written so that LLVM vectorises it for
//! NEON on aarch64 (4 q-registers per block, FMA via `mul_add`) and for SSE2 on any
//! x86-64. It is also the fallback on any other target.

use crate::simd::Simd16;

#[derive(Clone, Copy)]
pub struct Portable;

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

impl Simd16 for Portable {
    type V = Lanes;
    const NAME: &'static str = "portable";
    const REGS_PER_V: usize = 4;
    const UP_SHARED_BROADCAST: bool = false;
    // 2 x 4 registers of accumulators beside the input.
    const HEAD_HIDDEN_STEP: usize = 2;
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
