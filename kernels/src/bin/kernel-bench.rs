//! Kernel benchmark: every conv shape of imagemanip-v1 (and the pixel heads) at one
//! resolution, at 1 and 2 threads, on every ISA path this CPU has, next to the FMA
//! peak measured by the same binary on the same threads and path.
//!
//! `cargo run --release -p imagemanip-kernels --bin kernel-bench -- --json`
//! prints one JSON object per line; `--check` exits 1 if the efficiency bars (docs/PERFORMANCE.md) are missed.

use clap::Parser;
use imagemanip_kernels::{
    Act, ConvAlgo, ConvChoice, ConvSpec, CpuInfo, HeadAct, HeadWeights, Isa, Kernels, PackedConv, PackedPixelMlp,
    Shape, SourceSpec, Tensor, ThreadPool,
};
use std::time::Instant;

#[derive(Parser)]
#[command(about = "Benchmark the imagemanip-v1 kernels against this machine's FMA peak")]
struct Args {
    /// Print one JSON object per line (else a table).
    #[arg(long)]
    json: bool,
    /// Input resolution H (= W), a multiple of 32.
    #[arg(long, default_value_t = 256, value_parser = resolution)]
    res: usize,
    /// Thread counts to run.
    #[arg(long, value_delimiter = ',', default_value = "1,2", value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=64))]
    threads: Vec<usize>,
    /// ISA paths (default: every one this CPU has).
    #[arg(long, value_delimiter = ',')]
    isa: Vec<String>,
    /// Only layers whose name contains this.
    #[arg(long)]
    filter: Option<String>,
    /// Target seconds of timing per measurement.
    #[arg(long, default_value_t = 0.5, value_parser = seconds)]
    seconds: f64,
    /// Rounds per measurement, each after its own peak probe.
    #[arg(long, default_value_t = 5, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=1000))]
    rounds: usize,
    /// Force channel blocks per tile (experiments).
    #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=64))]
    nb: Option<usize>,
    /// Force pixels per tile (experiments; must be on the ISA's menu).
    #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=64))]
    nw: Option<usize>,
    /// Force flat tiles (true) or row tiles (false) on the direct convs (experiments).
    #[arg(long)]
    flat: Option<bool>,
    /// Algorithms to time on each conv (Winograd where it applies), in the same run.
    #[arg(long, value_delimiter = ',', default_value = "direct,winograd,winograd4")]
    conv: Vec<ConvAlgo>,
    /// Exit 1 unless every 3x3 conv reaches 70% of peak on 1 thread (best path) and 75%
    /// on the AVX2 path (where measured), 2 threads give 1.8x on the best path's
    /// shapes at H/4 and larger (all direct). (The auto algorithm choice is checked in
    /// the network, where the weights come from memory: `scripts/conv-choice.py`.)
    #[arg(long)]
    check: bool,
}

struct Layer {
    name: String,
    spec: ConvSpec,
    /// Input size of each source.
    inputs: Vec<(usize, usize)>,
    residual: bool,
    /// Output resolution divisor (for the scaling bar).
    stride_level: usize,
    /// How often the shape occurs in one view's forward pass (0: the fusion's, which
    /// run once per two-view decision, in view 2's refinement).
    count: usize,
}

#[allow(clippy::too_many_arguments)]
fn conv(
    name: &str,
    count: usize,
    ic: usize,
    oc: usize,
    k: usize,
    s: usize,
    hw: usize,
    res: bool,
    level: usize,
) -> Layer {
    Layer {
        count,
        name: name.into(),
        spec: ConvSpec::new(ic, oc, k, s, k / 2, Act::Relu),
        inputs: vec![(hw, hw)],
        residual: res,
        stride_level: level,
    }
}

/// The distinct conv shapes of imagemanip-v1 with the spec's default config.
fn network(h: usize) -> Vec<Layer> {
    let mut v = vec![
        conv("enc.conv1 7x7s2", 1, 3, 64, 7, 2, h, false, 2),
        conv("enc.layer1 3x3", 4, 64, 64, 3, 1, h / 4, true, 4),
        conv("enc.layer2.0.conv1 3x3s2", 1, 64, 128, 3, 2, h / 4, false, 8),
        conv("enc.layer2 3x3", 3, 128, 128, 3, 1, h / 8, true, 8),
        conv("enc.layer2.0.downsample 1x1s2", 1, 64, 128, 1, 2, h / 4, false, 8),
        conv("enc.layer3.0.conv1 3x3s2", 1, 128, 256, 3, 2, h / 8, false, 16),
        conv("enc.layer3 3x3", 3, 256, 256, 3, 1, h / 16, true, 16),
        conv("enc.layer3.0.downsample 1x1s2", 1, 128, 256, 1, 2, h / 8, false, 16),
        conv("enc.layer4.0.conv1 3x3s2", 1, 256, 512, 3, 2, h / 16, false, 32),
        conv("enc.layer4 3x3", 3, 512, 512, 3, 1, h / 32, true, 32),
        conv("enc.layer4.0.downsample 1x1s2", 1, 256, 512, 1, 2, h / 16, false, 32),
    ];
    let dec = [256, 128, 64, 32, 16];
    let skips = [256, 128, 64, 64, 0];
    let mut cin = 512;
    for i in 0..5 {
        let out_hw = h >> (4 - i);
        let mut sources = vec![SourceSpec { channels: cin, upsample: true }];
        let mut inputs = vec![(out_hw / 2, out_hw / 2)];
        if skips[i] > 0 {
            sources.push(SourceSpec { channels: skips[i], upsample: false });
            inputs.push((out_hw, out_hw));
        }
        v.push(Layer {
            name: format!("dec.blocks.{i}.conv1 up+cat 3x3"),
            spec: ConvSpec { sources, out_channels: dec[i], kernel: 3, stride: 1, pad: 1, act: Act::Relu },
            inputs,
            residual: false,
            stride_level: 1 << (4 - i),
            count: 1,
        });
        v.push(conv(&format!("dec.blocks.{i}.conv2 3x3"), 1, dec[i], dec[i], 3, 1, out_hw, false, 1 << (4 - i)));
        cin = dec[i];
    }
    // The token-wise fusion's 1x1 convs over [f1; f2], in view 2's refinement only.
    for (s, c) in [(8, 128), (16, 256), (32, 512)] {
        let src = SourceSpec { channels: c, upsample: false };
        v.push(Layer {
            name: format!("fusion.s{s} 1x1 [f1;f2]"),
            spec: ConvSpec { sources: vec![src, src], out_channels: c, kernel: 1, stride: 1, pad: 0, act: Act::None },
            inputs: vec![(h / s, h / s); 2],
            residual: false,
            stride_level: s,
            count: 0,
        });
    }
    v
}

/// Times `f` on every pool in `rounds` rounds that alternate between the pools, each
/// run preceded by a short FMA-peak probe on the same threads, so that every thread
/// count and its peak see the same machine load (the machine is shared and noisy).
/// Per pool: (median seconds, best seconds, best peak GFLOP/s).
fn time_vs_peak(
    k: &Kernels,
    pools: &[ThreadPool],
    seconds: f64,
    rounds: usize,
    mut f: impl FnMut(&ThreadPool),
) -> Vec<(f64, f64, f64)> {
    let reps: Vec<usize> = pools
        .iter()
        .map(|p| {
            f(p);
            let start = Instant::now();
            f(p);
            let once = start.elapsed().as_secs_f64().max(1e-6);
            ((seconds / (rounds * pools.len()) as f64 / once) as usize).clamp(3, 1000)
        })
        .collect();
    let mut times = vec![Vec::new(); pools.len()];
    let mut peaks = vec![0.0f64; pools.len()];
    for _ in 0..rounds {
        for (i, p) in pools.iter().enumerate() {
            peaks[i] = peaks[i].max(k.peak_gflops(p, 3));
            for _ in 0..reps[i] {
                let s = Instant::now();
                f(p);
                times[i].push(s.elapsed().as_secs_f64());
            }
        }
    }
    times
        .into_iter()
        .zip(peaks)
        .map(|(mut t, peak)| {
            t.sort_by(f64::total_cmp);
            (t[t.len() / 2], t[0], peak)
        })
        .collect()
}

fn rand_vec(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) - 0.5
        })
        .collect()
}

struct Row {
    name: String,
    algo: ConvAlgo,
    shape: String,
    threads: usize,
    isa: &'static str,
    ms: f64,
    ms_best: f64,
    gflops: f64,
    gflops_executed: f64,
    /// Executed GFLOP/s of the best run over the best peak probe of the same rounds.
    best_fraction: f64,
    peak: f64,
    level: usize,
    is3x3: bool,
    count: usize,
    spec: ConvSpec,
    out_hw: (usize, usize),
}

/// A duration in seconds within (0, 600]: clap refuses anything else (exit 2).
fn seconds(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("{e}"))?;
    if !(v > 0.0 && v <= 600.0) {
        return Err(format!("{v} s: within (0, 600]"));
    }
    Ok(v)
}

/// The network's input side: a multiple of 32 (the encoder's stride) up to 1024.
fn resolution(s: &str) -> Result<usize, String> {
    let v: usize = s.parse().map_err(|e| format!("{e}"))?;
    if !(32..=1024).contains(&v) || !v.is_multiple_of(32) {
        return Err(format!("{v}: a multiple of 32 in 32..=1024"));
    }
    Ok(v)
}

fn main() {
    let a = Args::parse();
    if a.res % 32 != 0 || a.res == 0 {
        eprintln!("error: --res {} is not a positive multiple of 32", a.res);
        std::process::exit(2);
    }
    let isas: Vec<Isa> = if a.isa.is_empty() {
        Isa::available()
    } else {
        match a.isa.iter().map(|n| Isa::by_name(n)).collect::<Result<Vec<_>, _>>() {
            Ok(v) => v,
            Err(e) => {
                eprintln!("error: {e}");
                std::process::exit(2);
            }
        }
    };
    print_cpu(a.json);
    let layers: Vec<Layer> =
        network(a.res).into_iter().filter(|l| a.filter.as_ref().is_none_or(|f| l.name.contains(f))).collect();
    let heads = a.filter.as_ref().is_none_or(|f| HEADS.contains(f.as_str()));
    let mut rows = Vec::new();
    for &isa in &isas {
        let k = Kernels::new(isa);
        let pools: Vec<ThreadPool> = a.threads.iter().map(|&t| ThreadPool::new(t)).collect();
        for l in &layers {
            rows.extend(bench_conv(&k, &pools, l, &a));
        }
        if heads {
            rows.extend(bench_heads(&k, &pools, a.res, a.seconds, a.rounds));
        }
    }
    let attempts = if a.check { remeasure_misses(&mut rows, &layers, &a) } else { Default::default() };
    // Back to network order (re-measured shapes were appended).
    let pos = |r: &Row| {
        let i = isas.iter().position(|i| i.name() == r.isa).unwrap_or(0);
        let l = layers.iter().position(|l| l.name == r.name).unwrap_or(layers.len());
        (i, l, r.threads)
    };
    rows.sort_by_key(pos);
    for r in &rows {
        print_row(r, a.json);
    }
    if a.check && !print_checks(&rows, &attempts, a.json) {
        std::process::exit(1);
    }
}

/// A shared machine can disturb every round of one shape: re-measure a shape that
/// misses a bar, up to twice, before calling it a miss. Returns the attempts per
/// (path, shape).
fn remeasure_misses(rows: &mut Vec<Row>, layers: &[Layer], a: &Args) -> Attempts {
    let mut attempts = Attempts::new();
    let pools: Vec<ThreadPool> = a.threads.iter().map(|&t| ThreadPool::new(t)).collect();
    for _ in 0..2 {
        let mut failing: Vec<(&'static str, String)> =
            judge(rows).into_iter().filter(|c| !c.pass).map(|c| (c.isa, c.layer)).collect();
        // A shape can miss two bars (an AVX2-only CPU's best path is AVX2): measure it once.
        failing.sort();
        failing.dedup();
        if failing.is_empty() {
            break;
        }
        for (isa, name) in failing {
            let Ok(isa) = Isa::by_name(isa) else { continue };
            let k = Kernels::new(isa);
            *attempts.entry((isa.name(), name.clone())).or_insert(1) += 1;
            let fresh = match layers.iter().find(|l| l.name == name) {
                Some(l) => bench_conv(&k, &pools, l, a),
                None => bench_heads(&k, &pools, a.res, a.seconds, a.rounds),
            };
            rows.retain(|r| !(r.name == name && r.isa == isa.name()));
            rows.extend(fresh);
        }
    }
    attempts
}

type Attempts = std::collections::HashMap<(&'static str, String), usize>;

/// The CPU the table was measured on, first: efficiency follows the core and its caches.
fn print_cpu(json: bool) {
    let c = CpuInfo::get();
    // The tile cost model's step cost, fitted to this CPU per path at start-up.
    let fitted: serde_json::Map<String, serde_json::Value> =
        Isa::available().into_iter().map(|i| (i.name().to_string(), i.step_overhead().into())).collect();
    // All cores' read bandwidth from memory, which the auto conv choice charges.
    let gbps = round3(imagemanip_kernels::memory_read_gbps());
    if json {
        println!(
            "{}",
            serde_json::json!({"cpu": c.model, "l1d_bytes": c.l1d, "l2_bytes": c.l2, "l3_bytes": c.l3,
                               "step_overhead": fitted, "memory_read_gbps": gbps})
        );
    } else {
        println!("cpu: {c}; fitted step cost {}; memory read {gbps:.1} GB/s", serde_json::Value::Object(fitted));
    }
}

fn print_row(r: &Row, json: bool) {
    if json {
        println!(
            "{}",
            serde_json::json!({
                "name": r.name, "algo": r.algo.name(), "shape": r.shape, "threads": r.threads, "isa": r.isa,
                "auto": auto_picks(r),
                "ms": round3(r.ms), "ms_best": round3(r.ms_best), "gflops": round3(r.gflops),
                "gflops_executed": round3(r.gflops_executed), "peak_gflops": round3(r.peak),
                "fraction_of_peak": round3(r.best_fraction), "count_per_view": r.count,
            })
        );
    } else {
        println!(
            "{:<34} {:<8} {:<34} t{} {:<8} {:>8.3} ms {:>7.1} GF/s ({:>6.1} exec, best {:>4.0}% of {:>5.1})",
            r.name,
            r.algo.name(),
            r.shape,
            r.threads,
            r.isa,
            r.ms,
            r.gflops,
            r.gflops_executed,
            100.0 * r.best_fraction,
            r.peak
        );
    }
}

/// Whether the runtime's auto choice computes this row's layer with this row's algorithm.
fn auto_picks(r: &Row) -> bool {
    Isa::by_name(r.isa).is_ok_and(|isa| r.name == HEADS || ConvChoice::Auto.resolve(isa, &r.spec, r.out_hw) == r.algo)
}

/// The bars, with the attempts each shape took; true if all pass.
fn print_checks(rows: &[Row], attempts: &Attempts, json: bool) -> bool {
    let checks = judge(rows);
    for c in &checks {
        let n = attempts.get(&(c.isa, c.layer.clone())).copied().unwrap_or(1);
        if json {
            println!("{}", serde_json::json!({"check": c.bar, "what": c.what, "pass": c.pass, "attempts": n}));
        } else {
            let verdict = if c.pass { "PASS" } else { "FAIL" };
            println!("{verdict} {}: {} ({n} attempt{})", c.bar, c.what, if n > 1 { "s" } else { "" });
        }
    }
    checks.iter().all(|c| c.pass)
}

const HEADS: &str = "heads depth+affordance (fused)";

/// The layer's sources, random inside and zero on the border.
fn random_inputs(l: &Layer) -> Vec<Tensor> {
    let spec = &l.spec;
    spec.sources
        .iter()
        .zip(&l.inputs)
        .enumerate()
        .map(|(i, (s, &(h, w)))| {
            let mut t = Tensor::zeros(spec.source_shape(s, h, w, spec.pad.max(1)));
            let sh = t.shape();
            let r = rand_vec(sh.len(), 10 + i as u64);
            // Fill the interior only: the border must stay zero.
            for c in 0..s.channels {
                for y in 0..h {
                    for x in 0..w {
                        let idx = sh.index(c, y, x);
                        t.data_mut()[idx] = r[idx];
                    }
                }
            }
            t
        })
        .collect()
}

/// One conv shape on every pool: a row per thread count and algorithm (none where the
/// ISA cannot pack it or Winograd does not apply).
fn bench_conv(k: &Kernels, pools: &[ThreadPool], l: &Layer, a: &Args) -> Vec<Row> {
    let isa = k.isa();
    let spec = &l.spec;
    let algos = a.conv.iter().filter(|&&al| match al.winograd_tile() {
        Some(m) => PackedConv::winograd_applies(isa, spec, m),
        None if al == ConvAlgo::DirectF16 => !spec.has_upsample(),
        None => true,
    });
    algos.flat_map(|&algo| bench_conv_with(k, pools, l, a, algo)).collect()
}

/// The f16 nearest `x` (ties to even), as f32: rounding the mantissa to 10 bits, the
/// normal range only (the benchmark's weights lie in it).
fn round_to_f16(x: f32) -> f32 {
    let b = x.to_bits();
    let r = (b + 0xfff + ((b >> 13) & 1)) & !0x1fff;
    let v = f32::from_bits(r);
    if imagemanip_kernels::simd::F16::exact(v).is_some() {
        v
    } else {
        0.0
    }
}

/// `spec` packed with random weights for `algo`, with the tile choices `a` forces.
fn pack_forced(
    isa: Isa,
    spec: &ConvSpec,
    a: &Args,
    algo: ConvAlgo,
) -> Result<PackedConv, imagemanip_kernels::KernelError> {
    let mut w = rand_vec(spec.out_channels * spec.in_channels() * spec.kernel * spec.kernel, 1);
    let b = rand_vec(spec.out_channels, 2);
    let packed = if algo == ConvAlgo::DirectF16 {
        // Weights an f16 holds, as a file stored in f16 gives them.
        w.iter_mut().for_each(|v| *v = round_to_f16(*v));
        PackedConv::pack_f16(isa, spec, &w, None, Some(&b), a.nb)
    } else {
        PackedConv::pack_with(isa, spec, &w, Some(&b), a.nb, algo)
    };
    packed.and_then(|p| if let Some(nw) = a.nw { p.with_tile_width(nw) } else { Ok(p) }).and_then(|p| match a.flat {
        Some(flat) if algo.winograd_tile().is_none() && !(flat && spec.has_upsample()) => p.with_flat_tiles(flat),
        _ => Ok(p),
    })
}

fn bench_conv_with(k: &Kernels, pools: &[ThreadPool], l: &Layer, a: &Args, algo: ConvAlgo) -> Vec<Row> {
    let isa = k.isa();
    let spec = &l.spec;
    let packed = match pack_forced(isa, spec, a, algo) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("skip {} ({}) on {}: {e}", l.name, algo.name(), isa.name());
            return Vec::new();
        }
    };
    let ins = random_inputs(l);
    let (oh, ow) = if spec.has_upsample() {
        (l.inputs[0].0 * 2, l.inputs[0].1 * 2)
    } else {
        spec.out_hw(l.inputs[0].0, l.inputs[0].1)
    };
    let mut out = Tensor::zeros(Shape::new(spec.out_channels, oh, ow, 1));
    let resid = l.residual.then(|| Tensor::zeros(Shape::new(spec.out_channels, oh, ow, 1)));
    let views: Vec<_> = ins.iter().map(|t| t.view()).collect();
    let timings = time_vs_peak(k, pools, a.seconds, a.rounds, |pool| {
        k.conv2d(pool, &packed, &views, resid.as_ref().map(|r| r.view()), out.view_mut())
            .expect("benchmark conv failed");
    });
    let flops = 2.0 * spec.macs(oh, ow) as f64;
    // Winograd executes (m + 2)^2 products per m x m tile (the transforms not counted) on
    // its source, an upsampled one before it its 4 taps direct.
    let exec = match algo.winograd_tile() {
        None => 2.0 * spec.executed_macs(oh, ow) as f64,
        Some(m) => {
            let (last, up) = spec.sources.split_last().expect("a conv has a source");
            let tiles = oh.div_ceil(m) * ow.div_ceil(m);
            let up_macs: usize = up.iter().map(|s| oh * ow * s.channels * 4).sum();
            2.0 * (((m + 2) * (m + 2) * tiles * last.channels + up_macs) * spec.out_channels) as f64
        }
    };
    // Tile width in pixels (Winograd: in m x m tiles); "f": flat tiles.
    let tiles = |threads: usize| match algo.winograd_tile() {
        None => packed.direct_tiles(oh, ow, threads).map(|(nw, f)| format!("{nw}{}", if f { "f" } else { "" })),
        Some(_) => packed.tile_width(ow).map(|nw| nw.to_string()),
    };
    pools
        .iter()
        .zip(timings)
        .map(|(pool, (s, best, peak))| Row {
            name: l.name.clone(),
            algo,
            shape: format!(
                "{}->{}@{}x{} k{}s{} nb{} nw{}",
                spec.in_channels(),
                spec.out_channels,
                oh,
                ow,
                spec.kernel,
                spec.stride,
                packed.blocks_per_tile(),
                tiles(pool.threads()).unwrap_or_default()
            ),
            threads: pool.threads(),
            isa: isa.name(),
            ms: s * 1e3,
            ms_best: best * 1e3,
            gflops: flops / s / 1e9,
            gflops_executed: exec / s / 1e9,
            best_fraction: exec / best / 1e9 / peak,
            peak,
            level: l.stride_level,
            is3x3: spec.kernel == 3,
            count: l.count,
            spec: spec.clone(),
            out_hw: (oh, ow),
        })
        .collect()
}

fn bench_heads(k: &Kernels, pools: &[ThreadPool], res: usize, seconds: f64, rounds: usize) -> Vec<Row> {
    let (f, hid) = (16, 64);
    let w1 = rand_vec(hid * f, 3);
    let b1 = rand_vec(hid, 4);
    let w2 = rand_vec(hid, 5);
    let heads = [
        HeadWeights { w1: &w1, b1: &b1, w2: &w2, b2: 0.1, act: HeadAct::Softplus },
        HeadWeights { w1: &w1, b1: &b1, w2: &w2, b2: -0.1, act: HeadAct::Sigmoid },
    ];
    let mlp = PackedPixelMlp::pack(f, hid, 0.01, &heads).expect("head pack");
    let p = Tensor::from_chw(&rand_vec(f * res * res, 6), f, res, res, 1).expect("head input");
    let (mut d, mut aff) = (vec![0.0; res * res], vec![0.0; res * res]);
    let timings = time_vs_peak(k, pools, seconds, rounds, |pool| {
        k.pixel_mlp(pool, &mlp, p.view(), &mut [&mut d, &mut aff]).expect("head failed");
    });
    let flops = 2.0 * (mlp.macs_per_pixel() * res * res) as f64;
    pools
        .iter()
        .zip(timings)
        .map(|(pool, (s, best, peak))| Row {
            name: HEADS.into(),
            algo: ConvAlgo::Direct,
            shape: format!("{f}->{hid}->1 x2 @{res}x{res}"),
            threads: pool.threads(),
            isa: k.isa().name(),
            ms: s * 1e3,
            ms_best: best * 1e3,
            gflops: flops / s / 1e9,
            gflops_executed: flops / s / 1e9,
            best_fraction: flops / best / 1e9 / peak,
            peak,
            level: 1,
            is3x3: false,
            count: 1,
            spec: ConvSpec::new(f, hid, 1, 1, 0, Act::None),
            out_hw: (res, res),
        })
        .collect()
}

fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

struct Check {
    bar: &'static str,
    isa: &'static str,
    layer: String,
    what: String,
    pass: bool,
}

/// The efficiency bars: every 3x3 conv at 70% of peak on 1 thread on the best path, and
/// at 75% on the AVX2 path where it runs (most robot computers have AVX2 and no
/// AVX-512); the fused heads at 70% on both; 2 threads at 1.8x on the best path's shapes
/// at H/4 and larger.
fn judge(rows: &[Row]) -> Vec<Check> {
    let best = Isa::best().name();
    let mut out = Vec::new();
    let efficiency = [("70% of peak, 1 thread", best, 0.70), ("AVX2 75% of its peak, 1 thread", "avx2", 0.75)];
    for (bar, isa, min) in efficiency {
        for r in rows.iter().filter(|r| r.isa == isa && r.threads == 1 && r.is3x3 && r.algo == ConvAlgo::Direct) {
            let f = r.best_fraction;
            out.push(Check {
                bar,
                isa: r.isa,
                layer: r.name.clone(),
                what: format!("{} {} {:.0}%", r.isa, r.name, 100.0 * f),
                pass: f >= min,
            });
        }
    }
    let head_paths = if best == "avx2" { vec![best] } else { vec![best, "avx2"] };
    for r in rows.iter().filter(|r| r.name == HEADS && r.threads == 1 && head_paths.contains(&r.isa)) {
        out.push(Check {
            bar: "heads 70% of peak, 1 thread",
            isa: r.isa,
            layer: r.name.clone(),
            what: format!("{} heads {:.0}%", r.isa, 100.0 * r.best_fraction),
            pass: r.best_fraction >= 0.70,
        });
    }
    let direct = |r: &&Row| r.algo == ConvAlgo::Direct;
    for r1 in rows.iter().filter(direct).filter(|r| r.isa == best && r.threads == 1 && r.level <= 4) {
        if let Some(r2) = rows.iter().filter(direct).find(|r| r.isa == best && r.threads == 2 && r.name == r1.name) {
            let s = r1.ms_best / r2.ms_best;
            // The machine is shared: when the FMA probe itself shows the second core
            // giving well under 2x during these rounds, judge the scaling relative to
            // what the machine gave (and say so).
            let machine = r2.peak / r1.peak;
            let adjusted = s * 2.0 / machine;
            let (pass, what) = if s >= 1.8 || machine >= 1.9 {
                (s >= 1.8, format!("{} {s:.2}x", r1.name))
            } else {
                (
                    adjusted >= 1.8,
                    format!("{} {s:.2}x, {adjusted:.2}x of a full second core (its probe gave {machine:.2}x)", r1.name),
                )
            };
            out.push(Check { bar: "2 threads >= 1.8x", isa: r1.isa, layer: r1.name.clone(), what, pass });
        }
    }
    out
}
