//! FMA-throughput probe: the machine's peak for one ISA path, measured the way the
//! kernels would reach it (independent FMA chains on `Simd16` vectors).

use crate::simd::Simd16;
use crate::threads::ThreadPool;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

#[inline(always)]
pub(crate) unsafe fn fma_chains<S: Simd16>(iters: usize) -> f32 {
    let mut acc = [S::zero(); 16];
    let m = S::splat(0.999_999);
    let c = S::splat(1e-7);
    // Every lane of every chain starts at its own value: with equal lanes the compiler
    // proves the halves of a multi-register vector equal and computes one (the AVX2
    // probe ran 6 ymm chains for the 12 it counted and reported 1.5x the peak).
    static RAMP: [f32; 16] = [0., 1., 2., 3., 4., 5., 6., 7., 8., 9., 10., 11., 12., 13., 14., 15.];
    let ramp = S::load(RAMP.as_ptr());
    for i in 0..S::PROBE_CHAINS {
        acc[i] = S::add(ramp, S::splat(16.0 * i as f32));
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
    // All lanes feed the result, or the unused ones are not computed.
    S::to_array(s).iter().sum()
}

impl crate::Kernels {
    /// Peak GFLOP/s of this ISA path on `pool`'s threads (best of `runs` runs of
    /// about 3 ms each: the least disturbed one on a shared machine). Every thread runs
    /// one chain; a run in which one thread took two (a parked worker woke late) is
    /// not counted.
    pub fn peak_gflops(&self, pool: &ThreadPool, runs: usize) -> f64 {
        let t = self.table();
        let iters = 500_000;
        let n = pool.threads();
        let sink = AtomicU32::new(0);
        let mut best = 0.0f64;
        let mut valid = 0;
        for _ in 0..(4 * runs.max(1)) {
            let started = AtomicUsize::new(0);
            let all_started = AtomicBool::new(true);
            let start = Instant::now();
            pool.run(n, &|_| {
                started.fetch_add(1, Ordering::AcqRel);
                let wait = Instant::now();
                while started.load(Ordering::Acquire) < n {
                    if wait.elapsed() > Duration::from_millis(20) {
                        all_started.store(false, Ordering::Relaxed);
                        break;
                    }
                    std::hint::spin_loop();
                }
                let v = unsafe { (t.fma_probe)(iters) };
                sink.fetch_add(v.to_bits() & 1, Ordering::Relaxed);
            });
            let s = start.elapsed().as_secs_f64();
            if all_started.load(Ordering::Relaxed) {
                best = best.max((iters * t.probe_flops_per_iter * n) as f64 / s / 1e9);
                valid += 1;
                if valid == runs.max(1) {
                    break;
                }
            }
        }
        std::hint::black_box(sink.load(Ordering::Relaxed));
        best
    }
}
