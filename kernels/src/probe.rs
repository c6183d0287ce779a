//! Probes of the CPU at hand: the FMA-throughput peak of one ISA path, measured the way
//! the kernels would reach it (independent FMA chains on `Simd16` vectors), and the
//! conv cost model's step cost, fitted from two tile widths.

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

/// The step cost `o` of the conv cost model (a tile of NW pixels costs
/// max(NW NB R, NB R + NW) + o per step), fitted to this CPU: a 64 -> 16 NB 3x3 conv on
/// one thread with the path's widest tile L and one S <= 2/3 L, each timed as the best
/// of 11 alternating samples of 10 runs (about 25 ms in all). With k = L / S their
/// step-count ratio and rho = t_S / t_L, rho = k (F_S + o) / (F_L + o) gives
/// o = (k F_S - rho F_L) / (rho - k), clamped to 0..=64 (0 where S is slower per
/// pixel than k predicts at o = 0). Falls back to the table's value where the menu has
/// no such pair.
pub(crate) fn fit_step_overhead(isa: crate::Isa) -> usize {
    use crate::{Act, ConvAlgo, ConvSpec, Kernels, PackedConv, Shape, Tensor};
    let t = isa.table();
    let nb = t.prefer_blocks[0];
    let widths = t.conv_menu.iter().filter(|m| m.0 == nb).map(|m| m.1);
    let large = widths.clone().max().unwrap_or(1);
    let Some(small) = widths.filter(|&w| 3 * w <= 2 * large).max() else { return t.step_overhead };
    let lcm = large * small / gcd(large, small);
    let w = lcm * 96usize.div_ceil(lcm);
    let spec = ConvSpec::new(64, 16 * nb, 3, 1, 1, Act::None);
    let weights = vec![0.01f32; 16 * nb * 64 * 9];
    let packed = |nw| {
        PackedConv::pack_inner(isa, &spec, &weights, (None, None), Some(nb), ConvAlgo::Direct, t.step_overhead)
            .and_then(|p| p.with_tile_width(nw))
            .and_then(|p| p.with_flat_tiles(false))
    };
    let (Ok(conv_l), Ok(conv_s)) = (packed(large), packed(small)) else { return t.step_overhead };
    let mut x = Tensor::zeros(Shape::new(64, 8, w, 1));
    let sh = x.shape();
    for c in 0..64 {
        for y in 0..8 {
            for i in 0..w {
                let idx = sh.index(c, y, i);
                x.data_mut()[idx] = 0.5 + 0.001 * ((c + y + i) % 7) as f32;
            }
        }
    }
    let mut out = Tensor::zeros(Shape::new(16 * nb, 8, w, 1));
    let (k, pool) = (Kernels::new(isa), ThreadPool::new(1));
    let mut time = |conv: &PackedConv| {
        let start = Instant::now();
        for _ in 0..10 {
            // The shapes are the probe's own: a failure is not possible, and not fatal.
            let _ = k.conv2d(&pool, conv, &[x.view()], None, out.view_mut());
        }
        start.elapsed().as_secs_f64()
    };
    let (_, _) = (time(&conv_l), time(&conv_s));
    let (mut t_l, mut t_s) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..11 {
        t_l = t_l.min(time(&conv_l));
        t_s = t_s.min(time(&conv_s));
    }
    let r = t.regs_per_v;
    let f = |nw: usize| (nw * nb * r).max(nb * r + nw) as f64;
    let (k_steps, rho) = ((large as f64) / (small as f64), t_s / t_l);
    let o = (k_steps * f(small) - rho * f(large)) / (rho - k_steps);
    if o.is_finite() && rho < k_steps {
        o.round().clamp(0.0, 64.0) as usize
    } else {
        0
    }
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// Bytes the memory read probe streams: beyond the L3 of most cores, and where the L3 is
/// larger the packed model would sit in it as the probe does.
const BANDWIDTH_PROBE_BYTES: usize = 64 << 20;

/// Bytes per second all of this machine's cores read from memory together, a scoped
/// thread each: the median of 7 reads of 64 MiB after one unmeasured, on huge pages as
/// the packed weights are (and written first: untouched pages would read the zero
/// page). Measured once per process (about 40 ms).
pub(crate) fn memory_bandwidth() -> f64 {
    static MEASURED: std::sync::OnceLock<f64> = std::sync::OnceLock::new();
    *MEASURED.get_or_init(|| {
        let mut buf = crate::tensor::AlignedBuf::zeroed_for_weights(BANDWIDTH_PROBE_BYTES / 4);
        for (i, w) in buf.as_mut_slice().iter_mut().enumerate() {
            *w = f32::from_bits(i as u32);
        }
        let part = buf.len().div_ceil(crate::cores());
        let mut rates: Vec<f64> = (0..8)
            .map(|_| {
                let start = Instant::now();
                let sum = std::thread::scope(|s| {
                    let runs: Vec<_> = buf
                        .as_slice()
                        .chunks(part)
                        .map(|c| s.spawn(move || c.iter().fold(0u32, |a, &w| a.wrapping_add(w.to_bits()))))
                        .collect();
                    runs.into_iter().map(|r| r.join().unwrap_or(0)).fold(0u32, u32::wrapping_add)
                });
                std::hint::black_box(sum);
                BANDWIDTH_PROBE_BYTES as f64 / start.elapsed().as_secs_f64()
            })
            .skip(1)
            .collect();
        rates.sort_by(f64::total_cmp);
        rates[rates.len() / 2]
    })
}

/// GB/s all of this machine's cores read from memory together ([`memory_bandwidth`],
/// which the auto conv choice charges Winograd's weight read at); benchmarks print it.
pub fn memory_read_gbps() -> f64 {
    memory_bandwidth() / 1e9
}
