//! The auto algorithm choice for one layer, measured at load: the Winograd tile (2x2 or
//! 4x4) whose time at the layer's output size, with the weights in the caches, plus the
//! read of its weights from memory beats direct's time and the other tile's.
//!
//! Why the read is charged to Winograd alone: in the network every layer's weights come
//! from memory (the packed model is several times the L3). The direct kernel hides that
//! read behind its FMAs: it reuses each weight over many pixels and prefetches the next
//! pass. Winograd reads 16/9 as many bytes for 4/9 of the multiplies, over few tiles
//! where the map is small, and its read showed in full in the network (Zen 5, 2 cores:
//! 8x8 maps of 256 channels took 1.13-1.25x direct's time there on AVX-512, against
//! 0.66x timed alone; docs/PERFORMANCE.md). `scripts/conv-choice.py` checks the choice
//! in the network.

use super::{ConvAlgo, ConvSpec, PackedConv};
use crate::probe::memory_bandwidth;
use crate::tensor::{Shape, Tensor};
use crate::threads::ThreadPool;
use crate::{Isa, KernelError, Kernels};
use std::collections::HashMap;
use std::sync::{Mutex, OnceLock};
use std::time::Instant;

/// The Winograd tile side that should beat direct (and the other tile) on `spec` with an
/// `out_hw` output on all of this machine's cores (the deployed pool runs one thread per
/// core), among those that apply, whose weights fit half the L3 and whose side is at
/// most `largest`; none for direct. Measured once per path, shape and size in a process
/// (0.2-0.6 s for the network at 128x128 or 256x256 on Zen 5: 13 distinct shapes);
/// direct where the measurement fails.
pub(crate) fn winograd_that_pays(isa: Isa, spec: &ConvSpec, out_hw: (usize, usize), largest: usize) -> Option<usize> {
    auto_costs(isa, spec, out_hw).and_then(|c| c.choice(largest))
}

/// What auto weighs for one conv: direct's time and each applicable tile's, and their
/// packed weights. Measured once per path, shape and size in a process; none where no
/// tile applies or the measurement failed.
pub fn auto_costs(isa: Isa, spec: &ConvSpec, out_hw: (usize, usize)) -> Option<AutoCosts> {
    static SEEN: Memo = OnceLock::new();
    memoized(&SEEN, isa, spec, out_hw, measure)
}

#[derive(Clone, Debug, PartialEq)]
pub struct AutoCosts {
    /// Direct's time on one thread (seconds) and its packed bytes (f32 weights).
    pub direct: (f64, usize),
    /// The tiles that apply, smallest first.
    pub tiles: Vec<TileCost>,
    /// The cores the times are spread over.
    pub cores: usize,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TileCost {
    pub side: usize,
    /// One thread's time (seconds).
    pub seconds: f64,
    /// The read of its own packed weights from memory (seconds; an upsampled source's
    /// stay direct and are read as direct reads them).
    pub read: f64,
    /// All its packed bytes, an upsampled source's direct part included.
    pub bytes: usize,
}

impl AutoCosts {
    /// The tile auto takes among those of side at most `largest` ([`best_winograd`]);
    /// none for direct.
    pub fn choice(&self, largest: usize) -> Option<usize> {
        let winos: Vec<_> =
            self.tiles.iter().filter(|t| t.side <= largest).map(|t| (t.side, t.seconds, t.read)).collect();
        best_winograd(self.direct.0, &winos, self.cores)
    }

    /// The time the rule expects of tile `side` on all cores, its read charged; direct's
    /// for none (or a side not measured).
    pub fn expected(&self, side: Option<usize>) -> f64 {
        let n = self.cores.max(1) as f64;
        match self.tiles.iter().find(|t| Some(t.side) == side) {
            Some(t) => t.seconds / n + t.read,
            None => self.direct.0 / n,
        }
    }

    /// The packed bytes of tile `side`; direct's (f32) for none.
    pub fn bytes(&self, side: Option<usize>) -> usize {
        self.tiles.iter().find(|t| Some(t.side) == side).map_or(self.direct.1, |t| t.bytes)
    }
}

/// Answers already measured, by path, shape and size.
type Memo = OnceLock<Mutex<HashMap<String, Option<AutoCosts>>>>;

type Measure = fn(Isa, &ConvSpec, (usize, usize)) -> Result<Option<AutoCosts>, KernelError>;

fn memoized(
    seen: &'static Memo,
    isa: Isa,
    spec: &ConvSpec,
    out_hw: (usize, usize),
    measure: Measure,
) -> Option<AutoCosts> {
    let seen = seen.get_or_init(Default::default);
    let key = format!("{} {spec:?} {out_hw:?}", isa.name());
    if let Some(v) = seen.lock().ok().and_then(|m| m.get(&key).cloned()) {
        return v;
    }
    let v = measure(isa, spec, out_hw).unwrap_or(None);
    if let Ok(mut m) = seen.lock() {
        m.insert(key, v.clone());
    }
    v
}

/// The band [`measure`] times: its widest, and its most pixels times channel pairs.
const MEASURED_COLUMNS: usize = 256;
const MEASURED_PAIRS: usize = 1 << 24;

/// Direct and each candidate tile on one thread with zero weights and inputs (the values
/// do not change the time), each the best of 3 alternating rounds of 3 runs after a
/// warm-up, with the read of each tile's weights at the measured bandwidth
/// ([`best_winograd`] weighs them).
fn measure(isa: Isa, spec: &ConvSpec, out_hw: (usize, usize)) -> Result<Option<AutoCosts>, KernelError> {
    let tiles: Vec<usize> = super::winograd::TILES
        .into_iter()
        .filter(|&m| PackedConv::winograd_applies(isa, spec, m) && super::winograd_fits_l3(spec, m))
        .collect();
    if tiles.is_empty() {
        return Ok(None);
    }
    let pack = |w: &[f32], algo| PackedConv::pack_with(isa, spec, w, None, None, algo);
    let algos: Vec<ConvAlgo> =
        std::iter::once(ConvAlgo::Direct).chain(tiles.iter().map(|&m| ConvAlgo::winograd_of(m))).collect();
    let timed = time_all(isa, spec, out_hw, |w| algos.iter().map(|&a| pack(w, a)).collect())?;
    let tiles = tiles
        .iter()
        .zip(&timed[1..])
        .map(|(&side, t)| TileCost {
            side,
            seconds: t.seconds,
            read: t.own_bytes as f64 / memory_bandwidth(),
            bytes: t.bytes,
        })
        .collect();
    Ok(Some(AutoCosts { direct: (timed[0].seconds, timed[0].bytes), tiles, cores: crate::cores() }))
}

/// One packing timed: one thread's seconds at the layer's output size, the bytes of its
/// own weights (what a call streams; an upsampled source's direct part not counted) and
/// all its packed bytes.
struct Timed {
    seconds: f64,
    own_bytes: usize,
    bytes: usize,
}

/// The packings `pack` makes of zero weights, timed on one thread at the layer's output
/// size, the time scaled from a band of the output to the whole.
fn time_all(
    isa: Isa,
    spec: &ConvSpec,
    (full_h, full_w): (usize, usize),
    pack: impl Fn(&[f32]) -> Result<Vec<PackedConv>, KernelError>,
) -> Result<Vec<Timed>, KernelError> {
    // A band of the output stands for it, scaled up (the time is linear in rows): at
    // most 32 rows of at most 256 columns, fewer rows where its pixels times channel
    // pairs would pass 2^24 (a run of about a millisecond), so that a large input or a
    // wide layer costs no more to plan; a multiple of 4 rows (whole 4x4 tiles).
    let pairs = spec.in_channels() * spec.out_channels;
    let ow = full_w.min(MEASURED_COLUMNS);
    let oh = full_h.min((MEASURED_PAIRS / (ow * pairs).max(1)).clamp(4, 32) & !3);
    let scale = (full_h * full_w) as f64 / (oh * ow) as f64;
    let convs = pack(&vec![0.0f32; pairs * spec.kernel * spec.kernel])?;
    // The input that gives an oh x ow output (half of it for an upsampled source).
    let (kernel, st, pad) = (spec.kernel, spec.stride, spec.pad);
    let size = |up: bool, o: usize| if up { o / 2 } else { (o - 1) * st + kernel - 2 * pad };
    let ins: Vec<Tensor> = spec
        .sources
        .iter()
        .map(|s| Tensor::zeros(spec.source_shape(s, size(s.upsample, oh), size(s.upsample, ow), pad.max(1))))
        .collect();
    let views: Vec<_> = ins.iter().map(|t| t.view()).collect();
    let mut out = Tensor::zeros(Shape::new(spec.out_channels, oh, ow, 1));
    let (k, pool) = (Kernels::new(isa), ThreadPool::new(1));
    let mut time = |c: &PackedConv| -> Result<f64, KernelError> {
        let mut best = f64::INFINITY;
        for _ in 0..3 {
            let start = Instant::now();
            k.conv2d(&pool, c, &views, None, out.view_mut())?;
            best = best.min(start.elapsed().as_secs_f64());
        }
        Ok(best)
    };
    for c in &convs {
        time(c)?;
    }
    let mut t = vec![f64::INFINITY; convs.len()];
    for _ in 0..3 {
        for (t, c) in t.iter_mut().zip(&convs) {
            *t = t.min(time(c)?);
        }
    }
    Ok(t.iter()
        .zip(&convs)
        .map(|(t, c)| Timed { seconds: scale * t, own_bytes: c.weight_bytes(), bytes: c.packed_bytes() })
        .collect())
}

/// The rule: one thread's times spread over `cores`, each Winograd tile's weight read
/// (seconds) charged to it, and ties to the smaller error: a tile must beat direct, and
/// a larger tile the smaller one, by 5%. `winos` is (tile side, time, read), smallest
/// tile first. A NaN anywhere loses.
fn best_winograd(t_d: f64, winos: &[(usize, f64, f64)], cores: usize) -> Option<usize> {
    let n = cores.max(1) as f64;
    let (mut best, mut bar) = (None, t_d / n);
    for &(m, t, read) in winos {
        let cost = t / n + read;
        if cost < 0.95 * bar {
            (best, bar) = (Some(m), cost);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::{best_winograd, measure};
    use crate::{Act, ConvSpec, Isa, SourceSpec};

    /// Both kinds of conv Winograd takes can be timed, at both tiles (a failed timing is
    /// silently direct).
    #[test]
    fn every_kind_of_winograd_conv_is_timed() {
        let src = |channels, upsample| SourceSpec { channels, upsample };
        let specs = [
            ConvSpec::new(64, 64, 3, 1, 1, Act::Relu),
            ConvSpec { sources: vec![src(32, true), src(16, false)], ..ConvSpec::new(48, 16, 3, 1, 1, Act::Relu) },
        ];
        for isa in Isa::available() {
            for spec in &specs {
                measure(isa, spec, (8, 8)).unwrap_or_else(|e| panic!("{} {spec:?}: {e}", isa.name()));
            }
        }
    }

    #[test]
    fn winograd_wins_only_by_five_percent_with_its_read_charged() {
        let one = |t: f64, read: f64, cores| best_winograd(1.0, &[(2, t, read)], cores) == Some(2);
        assert!(!one(1.0, 0.0, 2), "a tie is direct");
        assert!(!one(0.96, 0.0, 1), "4% is a tie");
        assert!(one(0.5, 0.0, 2));
        // 0.25 + 0.3 against 0.475 per core: the read decides.
        assert!(!one(0.5, 0.3, 2), "the read from memory is Winograd's");
        assert!(one(0.5, 0.2, 2));
        assert!(!one(f64::NAN, 0.0, 2) && !one(0.5, f64::NAN, 2));
        assert!(one(0.5, 0.0, 0), "no core count is one core");
    }

    #[test]
    fn the_larger_tile_must_beat_the_smaller_by_five_percent() {
        let pick = |t4: f64, read4: f64| best_winograd(1.0, &[(2, 0.5, 0.0), (4, t4, read4)], 1);
        assert_eq!(pick(0.49, 0.0), Some(2), "2% is a tie: the smaller error");
        assert_eq!(pick(0.4, 0.0), Some(4));
        assert_eq!(pick(0.3, 0.2), Some(2), "its larger weights' read is charged");
        assert_eq!(pick(f64::NAN, 0.0), Some(2));
        assert_eq!(best_winograd(1.0, &[(2, 1.2, 0.0), (4, 0.6, 0.0)], 1), Some(4), "F(2x2) losing to direct");
        assert_eq!(best_winograd(1.0, &[], 1), None);
    }
}
