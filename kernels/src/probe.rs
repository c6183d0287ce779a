//! FMA-throughput probe: the machine's peak for one ISA path, measured the way the
//! kernels would reach it (independent FMA chains on `Simd16` vectors).

use crate::pool::ThreadPool;
use crate::simd::Simd16;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Instant;

#[inline(always)]
pub(crate) unsafe fn fma_chains<S: Simd16>(iters: usize) -> f32 {
    let mut acc = [S::zero(); 16];
    let m = S::splat(0.999_999);
    let c = S::splat(1e-7);
    for i in 0..S::PROBE_CHAINS {
        acc[i] = S::splat(i as f32);
    }
    for _ in 0..iters {
        for a in acc.iter_mut().take(S::PROBE_CHAINS) {
            *a = S::fma(*a, m, c);
        }
    }
    let mut s = S::zero();
    for a in acc.iter().take(S::PROBE_CHAINS) {
        s = S::add(s, *a);
    }
    S::to_array(s)[0]
}

impl crate::Kernels {
    /// Peak GFLOP/s of this ISA path on `pool`'s threads (best of `runs` runs of
    /// about 5 ms each: the least disturbed one on a shared machine).
    pub fn peak_gflops(&self, pool: &ThreadPool, runs: usize) -> f64 {
        let t = self.table();
        let iters = 500_000;
        let sink = AtomicU32::new(0);
        let mut best = 0.0f64;
        for _ in 0..runs.max(1) {
            let start = Instant::now();
            pool.run(pool.threads(), &|_| {
                let v = unsafe { (t.fma_probe)(iters) };
                sink.fetch_add(v.to_bits() & 1, Ordering::Relaxed);
            });
            let s = start.elapsed().as_secs_f64();
            let flops = (iters * t.probe_flops_per_iter * pool.threads()) as f64;
            best = best.max(flops / s / 1e9);
        }
        std::hint::black_box(sink.load(Ordering::Relaxed));
        best
    }
}
