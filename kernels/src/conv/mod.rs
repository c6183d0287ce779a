//! 2-D convolution on blocked tensors: spec, weight packing (once, at load) and the
//! parallel call.
//!
//! A conv reads one or more *sources* whose channels are concatenated in order (a
//! U-Net skip concat costs nothing: no buffer is ever concatenated). A source may be
//! read through a fused nearest x2 upsample. Bias (BatchNorm folded in), a residual
//! add and the activation are applied in the epilogue, in that order.
//!
//! Two algorithms: direct convolution (every shape, the reference path) and Winograd
//! F(2x2, 3x3) for 3x3 stride-1 single-source convs ([`ConvAlgo`], chosen per layer at
//! pack time; `IMAGEMANIP_CONV` overrides the choice).

pub mod choice;
pub(crate) mod kernel;
pub(crate) mod up_taps;
pub(crate) mod winograd;

pub use up_taps::{up_taps_weights, PackedUpTaps};

use crate::isa::{ConvRowFn, Isa};
use crate::simd::F16;
use crate::tensor::{AlignedBuf, Shape, View, ViewMut, BLOCK};
use crate::threads::ThreadPool;
use crate::{Act, KernelError};
use kernel::{ConvRowArgs, OutArgs, SrcArgs, MAX_SOURCES, MAX_TAPS};

/// One input of a convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SourceSpec {
    pub channels: usize,
    /// Read through a nearest x2 upsample (the source is half the output size).
    pub upsample: bool,
}

/// What a convolution computes. Weights are PyTorch OIHW over the concatenated sources.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvSpec {
    pub sources: Vec<SourceSpec>,
    pub out_channels: usize,
    pub kernel: usize,
    pub stride: usize,
    pub pad: usize,
    pub act: Act,
}

impl ConvSpec {
    /// A single-source convolution.
    pub fn new(in_channels: usize, out_channels: usize, kernel: usize, stride: usize, pad: usize, act: Act) -> Self {
        Self {
            sources: vec![SourceSpec { channels: in_channels, upsample: false }],
            out_channels,
            kernel,
            stride,
            pad,
            act,
        }
    }
    pub fn in_channels(&self) -> usize {
        self.sources.iter().map(|s| s.channels).sum()
    }
    pub fn has_upsample(&self) -> bool {
        self.sources.iter().any(|s| s.upsample)
    }
    /// The layout the network keeps source `s` in, at `h` x `w` with a border of `pad`:
    /// compact where the one source of a stride-2 conv has at most 4 channels (the RGB
    /// input the stem reads), else blocked. What load-time timings and the bench use.
    pub fn source_shape(&self, s: &SourceSpec, h: usize, w: usize, pad: usize) -> Shape {
        match Shape::compact(s.channels, h, w, pad) {
            Ok(c) if self.stride == 2 && self.sources.len() == 1 && !s.upsample => c,
            _ => Shape::new(s.channels, h, w, pad),
        }
    }
    /// Output size for an input (or, with an upsampled source, output-resolution) size.
    pub fn out_hw(&self, h: usize, w: usize) -> (usize, usize) {
        ((h + 2 * self.pad - self.kernel) / self.stride + 1, (w + 2 * self.pad - self.kernel) / self.stride + 1)
    }
    /// Multiply-accumulates of the convolution as specified (what the network costs).
    pub fn macs(&self, oh: usize, ow: usize) -> u64 {
        (oh * ow * self.out_channels * self.in_channels() * self.kernel * self.kernel) as u64
    }
    /// Multiply-accumulates the kernel executes: 4 taps instead of 9 on upsampled sources.
    pub fn executed_macs(&self, oh: usize, ow: usize) -> u64 {
        let taps = |s: &SourceSpec| {
            if s.upsample {
                4
            } else {
                self.kernel * self.kernel
            }
        };
        self.sources.iter().map(|s| (oh * ow * self.out_channels * s.channels * taps(s)) as u64).sum()
    }

    fn validate(&self) -> Result<(), KernelError> {
        let bad = |m: String| Err(KernelError::Spec(m));
        if self.sources.is_empty() || self.sources.len() > MAX_SOURCES {
            return bad(format!("a conv takes 1..={MAX_SOURCES} sources, got {}", self.sources.len()));
        }
        if self.sources.iter().any(|s| s.channels == 0) || self.out_channels == 0 {
            return bad("zero channels".into());
        }
        if self.kernel == 0 || self.kernel * self.kernel > MAX_TAPS || self.stride == 0 || self.stride > 2 {
            return bad(format!("unsupported kernel {} / stride {}", self.kernel, self.stride));
        }
        if self.pad >= self.kernel {
            return bad(format!("pad {} >= kernel {}", self.pad, self.kernel));
        }
        if self.has_upsample() && (self.kernel != 3 || self.stride != 1 || self.pad != 1) {
            return bad("a fused upsample is supported for 3x3 stride-1 pad-1 convs".into());
        }
        if let Act::Leaky(s) = self.act {
            if !(0.0..=1.0).contains(&s) {
                return bad(format!("leaky slope {s} outside [0, 1]"));
            }
        }
        Ok(())
    }
}

/// How a convolution is computed; its weights are packed for one of them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvAlgo {
    Direct,
    /// Direct, its weights packed in f16 and converted as they are loaded: for weights
    /// an f16 holds exactly (a file stored in f16, the BatchNorm then applied as the
    /// epilogue's scale instead of folded in), and sources without an upsample. Half
    /// the bytes where a layer waits on reading its weights.
    DirectF16,
    /// F(2x2, 3x3) for 3x3 stride-1 pad-1 convs: of one source without upsample, or of
    /// a decoder's [upsampled, skip] pair, where the upsampled source stays direct (its
    /// fused upsample already does 4 taps, as many multiplies as Winograd) and writes
    /// its partial sums first.
    Winograd,
    /// F(4x4, 3x3) on the same convs: 4x fewer multiplies than direct where F(2x2, 3x3)
    /// does 2.25x, for 36 weights per channel pair against 16 and a larger rounding error.
    Winograd4,
}

/// Environment variable that overrides the algorithm choice: `direct`, `direct-f16`,
/// `winograd` or `winograd4` (each wherever it applies) or `auto` (the default:
/// [`ConvChoice::resolve`]).
pub const CONV_ENV: &str = "IMAGEMANIP_CONV";

/// What picks a layer's [`ConvAlgo`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvChoice {
    Direct,
    /// Direct, with f16 weights wherever they are exact and the conv has no upsample.
    DirectF16,
    Winograd,
    Winograd4,
    /// The Winograd tile that applies, whose weights fit half this CPU's L3
    /// ([`winograd_fits_l3`]) and which, timed at the layer's output size, beats direct
    /// (and F(4x4) F(2x2)) with its weights' read from memory charged to it
    /// (`choice::winograd_that_pays`); else direct-f16 where the weights are exactly
    /// f16; else direct.
    Auto,
}

/// The source Winograd computes: the only one, or the skip after an upsampled source.
fn winograd_source(spec: &ConvSpec) -> &SourceSpec {
    spec.sources.last().expect("a validated conv has a source")
}

/// OIHW weights of input channels `c0 .. c0 + n` of `weights` (`ic` in all, `k2` taps).
pub fn input_channels(weights: &[f32], oc: usize, ic: usize, k2: usize, c0: usize, n: usize) -> Vec<f32> {
    (0..oc).flat_map(|o| weights[(o * ic + c0) * k2..(o * ic + c0 + n) * k2].iter().copied()).collect()
}

/// L3 assumed when the OS does not report one.
const FALLBACK_L3: usize = 16 << 20;

/// Whether `spec`'s Winograd weights at tile side `m` ((m + 2)^2 values per channel
/// pair against the direct 3x3's 9: 16 MiB for a 512 -> 512 conv at m = 2) fit half
/// the L3. A task reads all of them once
/// per row of output tiles: from memory, they made enc.layer4 (512 channels, 8x8 and
/// 4x4 maps) 1.1-2.2x slower than direct on a 16 MiB L3, where every layer whose
/// weights fit ran 1.0-2.2x faster (docs/PERFORMANCE.md).
pub fn winograd_fits_l3(spec: &ConvSpec, m: usize) -> bool {
    let ic = winograd_source(spec).channels;
    let bytes =
        winograd::products_per_tile(m) * ic.div_ceil(BLOCK) * spec.out_channels.div_ceil(BLOCK) * BLOCK * BLOCK * 4;
    bytes <= crate::CpuInfo::get().l3.unwrap_or(FALLBACK_L3) / 2
}

impl ConvAlgo {
    /// The name `kernel-bench` and the docs use.
    pub fn name(self) -> &'static str {
        match self {
            Self::Direct => "direct",
            Self::DirectF16 => "direct-f16",
            Self::Winograd => "winograd",
            Self::Winograd4 => "winograd4",
        }
    }

    /// Winograd's output tile side (2 or 4), none for direct.
    pub fn winograd_tile(self) -> Option<usize> {
        match self {
            Self::Winograd => Some(2),
            Self::Winograd4 => Some(4),
            Self::Direct | Self::DirectF16 => None,
        }
    }

    /// The Winograd algorithm of tile side `m`.
    fn winograd_of(m: usize) -> Self {
        if m == 4 {
            Self::Winograd4
        } else {
            Self::Winograd
        }
    }
}

/// A name that is none of an enum's (`IMAGEMANIP_CONV`, `--conv`).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{value:?}: expected {expected}")]
pub struct UnknownName {
    pub value: String,
    pub expected: &'static str,
}

impl std::str::FromStr for ConvAlgo {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, UnknownName> {
        match s {
            "direct" => Ok(Self::Direct),
            "direct-f16" => Ok(Self::DirectF16),
            "winograd" => Ok(Self::Winograd),
            "winograd4" => Ok(Self::Winograd4),
            _ => Err(UnknownName { value: s.into(), expected: "direct, direct-f16, winograd or winograd4" }),
        }
    }
}

impl std::str::FromStr for ConvChoice {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, UnknownName> {
        match s {
            "auto" => Ok(Self::Auto),
            _ => s.parse::<ConvAlgo>().map(Self::from).map_err(|_| UnknownName {
                value: s.into(),
                expected: "direct, direct-f16, winograd, winograd4 or auto",
            }),
        }
    }
}

impl From<ConvAlgo> for ConvChoice {
    fn from(a: ConvAlgo) -> Self {
        match a {
            ConvAlgo::Direct => Self::Direct,
            ConvAlgo::DirectF16 => Self::DirectF16,
            ConvAlgo::Winograd => Self::Winograd,
            ConvAlgo::Winograd4 => Self::Winograd4,
        }
    }
}

impl ConvChoice {
    /// `IMAGEMANIP_CONV` if set (an error naming the value if it is none of the three), else auto.
    pub fn from_env() -> Result<Self, KernelError> {
        match std::env::var(CONV_ENV).as_deref() {
            Err(_) | Ok("") => Ok(Self::Auto),
            Ok(v) => v.parse().map_err(|e| KernelError::Spec(format!("{CONV_ENV}={e}"))),
        }
    }

    /// The algorithm for `spec` on `isa` with an `out_hw` output, for f32 weights:
    /// Winograd only where it applies, whatever was asked.
    pub fn resolve(self, isa: Isa, spec: &ConvSpec, out_hw: (usize, usize)) -> ConvAlgo {
        self.resolve_with(isa, spec, out_hw, false)
    }

    /// As [`resolve`](Self::resolve), for weights that f16 holds exactly where
    /// `f16_exact`: direct-f16 only where it applies (no upsampled source). Auto takes
    /// the Winograd tile that pays (`choice::winograd_that_pays`), else direct-f16
    /// wherever it applies: in the network it was as fast or faster on every conv on
    /// AVX-512 (docs/PERFORMANCE.md).
    pub fn resolve_with(self, isa: Isa, spec: &ConvSpec, out_hw: (usize, usize), f16_exact: bool) -> ConvAlgo {
        self.resolve_within(isa, spec, out_hw, f16_exact, usize::MAX)
    }

    /// As [`resolve_with`](Self::resolve_with), auto taking no Winograd tile of side
    /// above `largest_tile` (a budget on the packed weights: `weights::pack`).
    pub fn resolve_within(
        self,
        isa: Isa,
        spec: &ConvSpec,
        out_hw: (usize, usize),
        f16_exact: bool,
        largest_tile: usize,
    ) -> ConvAlgo {
        let applies = |m| PackedConv::winograd_applies(isa, spec, m);
        let f16 = f16_exact && !spec.has_upsample();
        let paying = || choice::winograd_that_pays(isa, spec, out_hw, largest_tile);
        match self {
            Self::Winograd if applies(2) => ConvAlgo::Winograd,
            Self::Winograd4 if applies(4) => ConvAlgo::Winograd4,
            Self::DirectF16 if f16 => ConvAlgo::DirectF16,
            Self::Auto => match paying() {
                Some(m) => ConvAlgo::winograd_of(m),
                // Untimed, so that every process packs the same: a timing near its margin
                // chose differently in two processes, and their results differed by rounding.
                None if f16 => ConvAlgo::DirectF16,
                None => ConvAlgo::Direct,
            },
            _ => ConvAlgo::Direct,
        }
    }
}

/// A convolution with its weights packed for one ISA path's micro-kernels.
pub struct PackedConv {
    spec: ConvSpec,
    isa: Isa,
    algo: ConvAlgo,
    nb: usize,
    groups: usize,
    /// f32, or pairs of f16 per f32 slot for [`ConvAlgo::DirectF16`].
    weights: AlignedBuf,
    group_stride: usize,
    bias: AlignedBuf,
    /// A per-channel scale the epilogue applies before the bias (a BatchNorm not folded
    /// into f16 weights), or none.
    scale: Option<AlignedBuf>,
    /// Per source: weight offset inside a group, and (up sources) per-parity stride.
    src_w: Vec<(usize, usize)>,
    /// A tile width fixed by [`with_tile_width`](Self::with_tile_width) (tests, benchmarks).
    forced_nw: Option<usize>,
    /// Flat or row tiles fixed by [`with_flat_tiles`](Self::with_flat_tiles).
    forced_flat: Option<bool>,
    /// Bytes of weights a pass keeps resident in L1 (from this CPU's L1d, read at pack).
    l1_weights: usize,
    /// The cost model's fixed cost per step, fitted to this CPU at the first pack
    /// ([`Isa::step_overhead`]).
    step_overhead: usize,
    /// Winograd on a [upsampled, skip] pair: the upsampled source's direct conv (no
    /// bias, no activation), run first.
    up_part: Option<Box<PackedConv>>,
}

impl std::fmt::Debug for PackedConv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PackedConv")
            .field("spec", &self.spec)
            .field("isa", &self.isa.name())
            .field("algo", &self.algo)
            .field("nb", &self.nb)
            .finish()
    }
}

/// Row sets of the 2x2 window an upsampled 3x3 conv reduces to, for output parity d.
const fn up_taps(d: usize, a: usize) -> &'static [usize] {
    match (d, a) {
        (0, 0) => &[0],
        (0, _) => &[1, 2],
        (_, 0) => &[0, 1],
        _ => &[2],
    }
}

impl PackedConv {
    /// Pack OIHW `weights` (and `bias`, or zeros) for `isa`. Called once per layer by
    /// the weights loader.
    pub fn pack(isa: Isa, spec: &ConvSpec, weights: &[f32], bias: Option<&[f32]>) -> Result<Self, KernelError> {
        Self::pack_with_blocks(isa, spec, weights, bias, None)
    }

    /// As [`pack`](Self::pack), forcing `NB` output channel blocks per tile (benchmarks).
    pub fn pack_with_blocks(
        isa: Isa,
        spec: &ConvSpec,
        weights: &[f32],
        bias: Option<&[f32]>,
        nb: Option<usize>,
    ) -> Result<Self, KernelError> {
        Self::pack_with(isa, spec, weights, bias, nb, ConvAlgo::Direct)
    }

    /// Whether Winograd of tile side `m` (2 or 4) can compute `spec` on `isa`.
    pub fn winograd_applies(isa: Isa, spec: &ConvSpec, m: usize) -> bool {
        let s = &spec.sources;
        let sources = match s.len() {
            1 => !s[0].upsample,
            2 => s[0].upsample && !s[1].upsample,
            _ => false,
        };
        let cb = winograd_source(spec).channels.div_ceil(BLOCK);
        (spec.kernel, spec.stride, spec.pad) == (3, 1, 1)
            && sources
            && winograd::TILES.contains(&m)
            && isa.table().conv_menu.iter().any(|&(nb, nw)| winograd::chunk_tiles(m, cb, nb, nw).is_some())
    }

    /// As [`pack_with_blocks`](Self::pack_with_blocks), for `algo` (an error where
    /// Winograd does not apply).
    pub fn pack_with(
        isa: Isa,
        spec: &ConvSpec,
        weights: &[f32],
        bias: Option<&[f32]>,
        nb: Option<usize>,
        algo: ConvAlgo,
    ) -> Result<Self, KernelError> {
        Self::pack_inner(isa, spec, weights, (None, bias), nb, algo, isa.step_overhead())
    }

    /// Direct-f16 ([`ConvAlgo::DirectF16`]): OIHW `weights` that f16 holds exactly (an
    /// error names the first that it does not), `scale` per output channel applied
    /// before `bias` in the epilogue (a BatchNorm: folding it in would leave f16).
    pub fn pack_f16(
        isa: Isa,
        spec: &ConvSpec,
        weights: &[f32],
        scale: Option<&[f32]>,
        bias: Option<&[f32]>,
        nb: Option<usize>,
    ) -> Result<Self, KernelError> {
        Self::pack_inner(isa, spec, weights, (scale, bias), nb, ConvAlgo::DirectF16, isa.step_overhead())
    }

    /// What `pack_inner` refuses: a spec or weights the algorithm cannot take, or
    /// weights, bias or scale of the wrong length.
    fn check_inputs(
        isa: Isa,
        spec: &ConvSpec,
        weights: &[f32],
        (scale, bias): (Option<&[f32]>, Option<&[f32]>),
        algo: ConvAlgo,
    ) -> Result<(), KernelError> {
        spec.validate()?;
        if let Some(m) = algo.winograd_tile().filter(|&m| !Self::winograd_applies(isa, spec, m)) {
            return Err(KernelError::Spec(format!("Winograd F({m}x{m}, 3x3) does not apply to {spec:?}")));
        }
        let f16 = algo == ConvAlgo::DirectF16;
        if f16 && spec.has_upsample() {
            return Err(KernelError::Spec("direct-f16 has no upsampled source (its weights are sums of taps)".into()));
        }
        if f16 {
            if let Some(i) = weights.iter().position(|&w| F16::exact(w).is_none()) {
                return Err(KernelError::Spec(format!("conv weight [{i}] = {} is not an f16", weights[i])));
            }
        }
        if scale.is_some() && !f16 {
            return Err(KernelError::Spec("only direct-f16 takes a scale (fold it into f32 weights)".into()));
        }
        let (oc, ic, k) = (spec.out_channels, spec.in_channels(), spec.kernel);
        if weights.len() != oc * ic * k * k {
            return Err(KernelError::Spec(format!(
                "conv weights have {} values, expected {oc}x{ic}x{k}x{k} = {}",
                weights.len(),
                oc * ic * k * k
            )));
        }
        for (what, v) in [("bias", bias), ("scale", scale)] {
            if let Some(v) = v.filter(|v| v.len() != oc) {
                return Err(KernelError::Spec(format!("conv {what} has {} values, expected {oc}", v.len())));
            }
        }
        Ok(())
    }

    /// [`pack_with`](Self::pack_with) with the cost model's step cost given (the probe
    /// that fits it packs its own convs with the table's).
    pub(crate) fn pack_inner(
        isa: Isa,
        spec: &ConvSpec,
        weights: &[f32],
        (scale, bias): (Option<&[f32]>, Option<&[f32]>),
        nb: Option<usize>,
        algo: ConvAlgo,
        step_overhead: usize,
    ) -> Result<Self, KernelError> {
        Self::check_inputs(isa, spec, weights, (scale, bias), algo)?;
        let (oc, ic, k) = (spec.out_channels, spec.in_channels(), spec.kernel);
        let f16 = algo == ConvAlgo::DirectF16;
        let nb = Self::choose_blocks(isa, spec, nb)?;
        let groups = oc.div_ceil(BLOCK) / nb;
        let lanes = nb * BLOCK;
        // Weights of one group, source by source: each source's offset and, for an
        // upsampled one, its stride per output-row parity.
        let mut src_w = Vec::new();
        let mut per_group = 0;
        for s in &spec.sources {
            let cb = s.channels.div_ceil(BLOCK);
            let (len, dy_stride) = if s.upsample {
                let per_dy = cb * 2 * 2 * BLOCK * 2 * lanes;
                (2 * per_dy, per_dy)
            } else {
                (cb * k * k * BLOCK * lanes, 0)
            };
            src_w.push((per_group, dy_stride));
            per_group += len;
        }
        let wino = algo.winograd_tile();
        let (up_part, wino_w) = match wino {
            Some(_) => Self::winograd_split(isa, spec, weights, nb, step_overhead)?,
            None => (None, (ic, std::borrow::Cow::Borrowed(weights))),
        };
        if let Some(m) = wino {
            per_group = winograd::products_per_tile(m) * wino_w.0.div_ceil(BLOCK) * BLOCK * lanes;
        }
        let packed = if f16 {
            pack_f16_groups(spec, weights, (groups, per_group, lanes), &src_w)
        } else {
            let mut packed = AlignedBuf::zeroed_for_weights(groups * per_group);
            for g in 0..groups {
                let dst = &mut packed.as_mut_slice()[g * per_group..(g + 1) * per_group];
                match wino {
                    Some(m) => winograd::pack_group(m, oc, wino_w.0, &wino_w.1, g, lanes, dst),
                    None => pack_group(spec, weights, g, lanes, &src_w, dst),
                }
            }
            packed
        };
        let b = padded(bias.unwrap_or(&[]), groups * lanes);
        let scale = scale.map(|s| padded(s, groups * lanes));
        Ok(Self {
            spec: spec.clone(),
            isa,
            algo,
            nb,
            groups,
            weights: packed,
            group_stride: per_group,
            bias: b,
            scale,
            src_w,
            forced_nw: None,
            forced_flat: None,
            l1_weights: l1_weight_budget(crate::CpuInfo::get().l1d_or_fallback()),
            step_overhead,
            up_part,
        })
    }

    /// What Winograd packs of `spec`: its input channels and their OIHW weights, and on
    /// an [upsampled, skip] pair the upsampled source's direct conv of its own (no bias,
    /// no activation), the skip's channels being the transformed ones.
    #[allow(clippy::type_complexity)]
    fn winograd_split<'w>(
        isa: Isa,
        spec: &ConvSpec,
        weights: &'w [f32],
        nb: usize,
        step_overhead: usize,
    ) -> Result<(Option<Box<Self>>, (usize, std::borrow::Cow<'w, [f32]>)), KernelError> {
        let (oc, ic, k2) = (spec.out_channels, spec.in_channels(), spec.kernel * spec.kernel);
        let [up, skip] = spec.sources[..] else { return Ok((None, (ic, weights.into()))) };
        let up_spec = ConvSpec { sources: vec![up], act: Act::None, ..spec.clone() };
        let w_up = input_channels(weights, oc, ic, k2, 0, up.channels);
        let part = Self::pack_inner(isa, &up_spec, &w_up, (None, None), Some(nb), ConvAlgo::Direct, step_overhead)?;
        let w_skip = input_channels(weights, oc, ic, k2, up.channels, skip.channels);
        Ok((Some(Box::new(part)), (skip.channels, w_skip.into())))
    }

    /// Output channel blocks per tile: `nb` if the menu has it and it divides the
    /// channels, else the ISA's first preference that does (1 at worst).
    fn choose_blocks(isa: Isa, spec: &ConvSpec, nb: Option<usize>) -> Result<usize, KernelError> {
        let menu = Self::tile_menu(isa, spec.has_upsample());
        let (oc, ocb) = (spec.out_channels, spec.out_channels.div_ceil(BLOCK));
        let fits = |nb: usize| ocb % nb == 0 && menu.iter().any(|m| m.0 == nb);
        match nb {
            Some(nb) if fits(nb) => Ok(nb),
            Some(nb) => Err(KernelError::Spec(format!("{} has no {nb}-block tile for {oc} channels", isa.name()))),
            None => Ok(isa.table().prefer_blocks.iter().copied().find(|&nb| fits(nb)).unwrap_or(1)),
        }
    }

    /// The (channel blocks, pixels) tiles `isa` has for convs with or without a fused upsample.
    pub fn tile_menu(isa: Isa, upsample: bool) -> &'static [(usize, usize)] {
        let t = isa.table();
        if upsample {
            t.conv_up_menu
        } else {
            t.conv_menu
        }
    }

    /// The (channel blocks, pixels) tiles `isa` also runs flat (none for upsampled sources).
    pub fn flat_menu(isa: Isa) -> &'static [(usize, usize)] {
        isa.table().conv_flat_menu
    }

    /// Always use `nw`-pixel tiles (it must be on the menu for this conv's blocks per tile).
    pub fn with_tile_width(mut self, nw: usize) -> Result<Self, KernelError> {
        if !self.menu().contains(&(self.nb, nw)) {
            return Err(KernelError::Spec(format!("{} has no {}x{nw} tile", self.isa.name(), self.nb)));
        }
        let cb = winograd_source(&self.spec).channels.div_ceil(BLOCK);
        let wino = self.algo.winograd_tile();
        if wino.is_some_and(|m| winograd::chunk_tiles(m, cb, self.nb, nw).is_none()) {
            return Err(KernelError::Spec(format!("{nw} Winograd tiles of {cb} channel blocks exceed the buffers")));
        }
        self.forced_nw = Some(nw);
        Ok(self)
    }

    /// Always (or never) run flat tiles: a task's rows as one run of pixels. Flat needs
    /// a flat tile on the ISA's menu for this conv (none with an upsampled source) and,
    /// when called, an output of at least a tile's pixels.
    pub fn with_flat_tiles(mut self, flat: bool) -> Result<Self, KernelError> {
        let menu = self.isa.table().conv_flat_menu;
        let has = menu.iter().any(|&(b, w)| b == self.nb && self.forced_nw.is_none_or(|f| f == w));
        if flat && (self.algo.winograd_tile().is_some() || self.spec.has_upsample() || !has) {
            return Err(KernelError::Spec(format!(
                "{} has no flat {}-block tile for this conv",
                self.isa.name(),
                self.nb
            )));
        }
        self.forced_flat = Some(flat);
        Ok(self)
    }

    /// Every channel-block count per tile that `isa` offers for `spec` (tests cover each).
    pub fn block_options(isa: Isa, spec: &ConvSpec) -> Vec<usize> {
        let ocb = spec.out_channels.div_ceil(BLOCK);
        let mut v: Vec<usize> = Self::tile_menu(isa, spec.has_upsample())
            .iter()
            .map(|m| m.0)
            .filter(|&nb| ocb.is_multiple_of(nb))
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    }

    pub fn spec(&self) -> &ConvSpec {
        &self.spec
    }
    pub fn isa(&self) -> Isa {
        self.isa
    }
    pub fn algo(&self) -> ConvAlgo {
        self.algo
    }
    /// Output channel blocks per tile.
    pub fn blocks_per_tile(&self) -> usize {
        self.nb
    }
    /// Bytes of the packed weights alone (what a call streams from memory).
    pub(crate) fn weight_bytes(&self) -> usize {
        self.weights.len() * 4
    }

    /// Bytes of packed weights and bias.
    pub fn packed_bytes(&self) -> usize {
        let scale = self.scale.as_ref().map_or(0, |s| s.len());
        (self.weights.len() + self.bias.len() + scale) * 4 + self.up_part.as_ref().map_or(0, |p| p.packed_bytes())
    }

    /// The tile width this conv uses at output width `ow`: the cheapest on the menu by
    /// the cost model, over `ow` pixels (direct) or `ow / 2` tiles (Winograd).
    fn pick_width(&self, ow: usize) -> Option<usize> {
        let t = self.isa.table();
        let menu = self.menu();
        let (r, nb) = (t.regs_per_v, self.nb);
        let cb = winograd_source(&self.spec).channels.div_ceil(BLOCK);
        let parity = self.parity_tiles();
        let fits = |nw: usize| match self.algo.winograd_tile() {
            Some(m) => winograd::chunk_tiles(m, cb, nb, nw).is_some(),
            None if parity => nw <= ow / 2,
            None => nw <= ow,
        };
        // Winograd's steps reduce over channels only, not channels and taps, so the
        // accumulators' start and store weigh more per step (fitted on a Zen 2 core:
        // kernel-bench --conv winograd --nw 4 against --nw 6).
        let (columns, overhead) = match self.algo.winograd_tile() {
            None => (ow, self.step_overhead),
            Some(m) => (ow.div_ceil(m), self.step_overhead + 4),
        };
        menu.iter()
            .filter(|&&(b, nw)| b == nb && fits(nw) && self.forced_nw.is_none_or(|f| f == nw))
            .map(|&(_, nw)| (self.row_tiles(columns, nw) * step_cost(nw, nb, r, overhead), std::cmp::Reverse(nw)))
            .min()
            .map(|(_, std::cmp::Reverse(nw))| nw)
    }

    /// Whether the direct kernel's tiles hold one column parity (upsampling convs on
    /// paths without `Simd16::UP_SHARED_BROADCAST`).
    fn parity_tiles(&self) -> bool {
        self.algo == ConvAlgo::Direct && self.spec.has_upsample() && self.isa.table().up_parity_tiles
    }

    /// Tiles of `nw` in a row of `columns` (pixels, or Winograd's tile columns).
    fn row_tiles(&self, columns: usize, nw: usize) -> usize {
        if self.parity_tiles() {
            2 * (columns / 2).div_ceil(nw)
        } else {
            columns.div_ceil(nw)
        }
    }

    /// How the direct kernel runs at output `oh` x `ow` on `threads`: row tiles, or
    /// flat ones where the cost model counts fewer steps (maps a few tiles wide, whose
    /// tasks take several rows), and the blocking.
    fn direct_tiling(&self, oh: usize, ow: usize, threads: usize) -> Option<DirectTiling> {
        let (nb, r, o) = (self.nb, self.isa.table().regs_per_v, self.step_overhead);
        let flat_menu = || {
            let menu = self.isa.table().conv_flat_menu.iter();
            menu.filter(move |&&(b, w)| b == nb && self.forced_nw.is_none_or(|f| f == w)).map(|m| m.1)
        };
        let row_nw = if self.forced_flat == Some(true) { None } else { self.pick_width(ow) };
        // Blocked as for the row tiles (for forced flat ones, as for their width).
        let (mut rows_per_task, chunk_blocks) = blocking(
            oh,
            self.row_tiles(ow, row_nw.or_else(|| flat_menu().max())?),
            self.groups,
            threads,
            self.weight_bytes_per_block(),
            self.l1_weights,
        );
        if rows_per_task == 1 && self.spec.has_upsample() && oh.is_multiple_of(2) && oh / 2 >= 4 * threads {
            // Both output rows of a small-image row in one task: on two threads they were
            // each read twice, once per core (full-resolution up+cat scaled 1.77x).
            rows_per_task = 2;
        }
        let row = row_nw.map(|nw| (rows_per_task * self.row_tiles(ow, nw) * step_cost(nw, nb, r, o), nw));
        let flat_allowed = match self.forced_flat {
            Some(forced) => forced,
            None => rows_per_task > 1 && !self.spec.has_upsample(),
        };
        // Every task's run must hold a tile (the first task's is the shortest that ends
        // its last tile: later ones may reach back into the rows before them).
        let fits = |w: usize| w <= rows_per_task * ow;
        let flat = flat_allowed
            .then(|| {
                let cost = |w: usize| ((rows_per_task * ow).div_ceil(w) * step_cost(w, nb, r, o), w);
                flat_menu().filter(|&w| fits(w)).map(cost).min()
            })
            .flatten();
        let (nw, flat) = match (row, flat) {
            (Some((rc, _)), Some((fc, fw))) if fc < rc => (fw, true),
            (Some((_, rw)), _) => (rw, false),
            (None, Some((_, fw))) => (fw, true),
            (None, None) => return None,
        };
        Some(DirectTiling { nw, flat, rows_per_task, chunk_blocks })
    }

    /// The direct kernel's tiles at output `oh` x `ow` on `threads` (for reports):
    /// pixels per tile, and whether they run flat.
    pub fn direct_tiles(&self, oh: usize, ow: usize, threads: usize) -> Option<(usize, bool)> {
        self.direct_tiling(oh, ow, threads).map(|t| (t.nw, t.flat))
    }

    /// The tiles this conv's kernel has: Winograd's products run the plain conv's.
    fn menu(&self) -> &'static [(usize, usize)] {
        Self::tile_menu(self.isa, self.algo == ConvAlgo::Direct && self.spec.has_upsample())
    }

    /// The direct tiling at output `oh` x `ow` on `threads`, and its micro-kernel for
    /// sources of `lanes` floats a pixel.
    fn pick(&self, oh: usize, ow: usize, threads: usize, lanes: usize) -> Option<(DirectTiling, ConvRowFn)> {
        let t = self.direct_tiling(oh, ow, threads)?;
        let key = crate::isa::ConvKey {
            nb: self.nb,
            nw: t.nw,
            stride: self.spec.stride,
            up: self.spec.has_upsample(),
            flat: t.flat,
            f16: self.algo == ConvAlgo::DirectF16,
            lanes,
        };
        (self.isa.table().conv_fn)(key).map(|f| (t, f))
    }

    /// Bytes of one group's weights for one input channel block (the largest over the
    /// sources; an upsampled source counts both row parities, since a task's rows mix them).
    fn weight_bytes_per_block(&self) -> usize {
        let k2 = self.spec.kernel * self.spec.kernel;
        let lanes = self.nb * BLOCK;
        self.spec
            .sources
            .iter()
            .map(|s| if s.upsample { 2 * 2 * 2 * BLOCK * 2 * lanes } else { k2 * BLOCK * lanes } * self.weight_size())
            .max()
            .unwrap_or(0)
    }

    /// Bytes of one packed weight.
    fn weight_size(&self) -> usize {
        if self.algo == ConvAlgo::DirectF16 {
            2
        } else {
            4
        }
    }

    /// The tile width chosen at output width `ow` (for reports): pixels, or Winograd tiles.
    pub fn tile_width(&self, ow: usize) -> Option<usize> {
        self.pick_width(ow)
    }
}

impl crate::Kernels {
    /// `out = act(conv(inputs) + bias [+ residual])`. `inputs` are the spec's sources
    /// in order; each needs a zero border of at least the conv's padding (1 for an
    /// upsampled source). No allocation; scratch: none.
    pub fn conv2d(
        &self,
        pool: &ThreadPool,
        conv: &PackedConv,
        inputs: &[View<'_>],
        residual: Option<View<'_>>,
        out: ViewMut<'_>,
    ) -> Result<(), KernelError> {
        let spec = &conv.spec;
        if conv.isa != self.isa() {
            return Err(KernelError::Spec(format!(
                "conv packed for {} called on {}",
                conv.isa.name(),
                self.isa().name()
            )));
        }
        if inputs.len() != spec.sources.len() {
            return Err(KernelError::Shape(format!(
                "conv has {} sources, got {} inputs",
                spec.sources.len(),
                inputs.len()
            )));
        }
        let os = out.shape().blocked("the conv's output")?;
        if os.c != spec.out_channels {
            return Err(KernelError::Shape(format!("output has {} channels, conv makes {}", os.c, spec.out_channels)));
        }
        // One micro-kernel reads every source: they share their pixel's floats.
        let lanes = inputs.first().map_or(BLOCK, |v| v.shape().lanes);
        if inputs.iter().any(|v| v.shape().lanes != lanes) {
            return Err(KernelError::Shape("a conv's sources are all compact or all blocked".into()));
        }
        let mut srcs = [SrcArgs::NONE; MAX_SOURCES];
        for (i, (v, s)) in inputs.iter().zip(&spec.sources).enumerate() {
            srcs[i] = source_args(conv, i, v, s, &os)?;
        }
        let (res, res_bs, res_rs) = residual_args(residual.as_ref(), &os)?;
        if conv.algo.winograd_tile().is_some() {
            let mut out = out;
            let added = match &conv.up_part {
                // The upsampled source first, with the residual: its sums are what the
                // skip's Winograd epilogue adds (each read before it is overwritten).
                Some(part) => {
                    self.conv2d(pool, part, &inputs[..1], residual, out.reborrow())?;
                    (unsafe { out.ptr().add(os.origin()) as *const f32 }, os.block_stride(), os.row_stride())
                }
                None => (res, res_bs, res_rs),
            };
            return self.conv2d_winograd(pool, conv, &srcs[inputs.len() - 1], out_args(conv, &out, added));
        }
        let (tiling, f) = conv.pick(os.h, os.w, pool.threads(), lanes).ok_or_else(|| {
            KernelError::Shape(format!("no {} tile fits an output of {}x{} pixels", self.isa().name(), os.h, os.w))
        })?;
        let args = ConvRowArgs {
            rows_per_task: tiling.rows_per_task,
            chunk_blocks: tiling.chunk_blocks,
            srcs,
            n_src: inputs.len(),
            w: conv.weights.as_slice().as_ptr() as *const u8,
            group_stride: conv.group_stride,
            o: out_args(conv, &out, (res, res_bs, res_rs)),
        };
        // SAFETY: every pointer and extent was checked above against its view; tasks
        // write disjoint (row, group) pieces of `out`.
        pool.run(conv.groups * os.h.div_ceil(tiling.rows_per_task), &|task| unsafe { f(&args, task) });
        Ok(())
    }
}

impl crate::Kernels {
    /// [`conv2d`](Self::conv2d) for a conv packed for Winograd: one task per row of
    /// output tiles.
    fn conv2d_winograd(
        &self,
        pool: &ThreadPool,
        conv: &PackedConv,
        src: &SrcArgs,
        o: OutArgs,
    ) -> Result<(), KernelError> {
        let no_tile = || KernelError::Shape(format!("no {} Winograd tile for {:?}", self.isa().name(), conv.spec));
        let m = conv.algo.winograd_tile().ok_or_else(no_tile)?;
        let nw = conv.pick_width(o.ow).ok_or_else(no_tile)?;
        let f = (self.table().wino_fn)(conv.nb, nw, m).ok_or_else(no_tile)?;
        let args = winograd::WinoArgs {
            src: src.base,
            src_bs: src.block_stride,
            src_rs: src.row_stride,
            cblocks: src.cblocks,
            last_ic: src.last_ic,
            w: conv.weights.as_slice().as_ptr(),
            group_stride: conv.group_stride,
            groups: conv.groups,
            chunk: winograd::chunk_tiles(m, src.cblocks, conv.nb, nw).ok_or_else(no_tile)?,
            o,
        };
        // SAFETY: the views were checked by `conv2d` (a border of 1 on the input, the
        // residual's shape); tasks write disjoint runs of m output rows.
        pool.run(o.oh.div_ceil(m), &|tr| unsafe { f(&args, tr) });
        Ok(())
    }
}

/// `out` (checked by `conv2d`) and `conv`'s epilogue as both algorithms' kernels write
/// them, adding what `res` points at (a block stride and a row stride with it).
fn out_args(conv: &PackedConv, out: &ViewMut<'_>, res: (*const f32, usize, usize)) -> OutArgs {
    epilogue(out, (&conv.bias, conv.scale.as_ref()), conv.spec.act, res)
}

/// `out` (checked by the caller) and an epilogue of `bias`, `scale` and `act`, adding
/// what `res` points at.
pub(crate) fn epilogue(
    out: &ViewMut<'_>,
    (bias, scale): (&AlignedBuf, Option<&AlignedBuf>),
    act: Act,
    (res, res_bs, res_rs): (*const f32, usize, usize),
) -> OutArgs {
    let os = out.shape();
    let (act, slope) = act.code();
    OutArgs {
        bias: bias.as_slice().as_ptr(),
        scale: scale.map_or(std::ptr::null(), |s| s.as_slice().as_ptr()),
        // SAFETY: the origin is inside the view's buffer (its shape says so).
        out: unsafe { out.ptr().add(os.origin()) },
        out_bs: os.block_stride(),
        out_rs: os.row_stride(),
        res,
        res_bs,
        res_rs,
        oh: os.h,
        ow: os.w,
        act,
        slope,
    }
}

/// Source `i`'s view checked against the spec and the output, as the micro-kernel
/// reads it: its strides, its weights' offset and its taps.
fn source_args(
    conv: &PackedConv,
    i: usize,
    v: &View<'_>,
    s: &SourceSpec,
    os: &crate::Shape,
) -> Result<SrcArgs, KernelError> {
    let spec = &conv.spec;
    let is = v.shape();
    if is.c != s.channels {
        return Err(KernelError::Shape(format!("input {i} has {} channels, conv expects {}", is.c, s.channels)));
    }
    let (need_pad, (eh, ew)) = if s.upsample { (1, (is.h * 2, is.w * 2)) } else { (spec.pad, spec.out_hw(is.h, is.w)) };
    if (eh, ew) != (os.h, os.w) {
        return Err(KernelError::Shape(format!(
            "input {i} ({}x{}) gives a {eh}x{ew} output, the output view is {}x{}",
            is.h, is.w, os.h, os.w
        )));
    }
    if is.pad < need_pad {
        return Err(KernelError::Shape(format!("input {i} has a border of {}, the conv needs {need_pad}", is.pad)));
    }
    if is.lanes != BLOCK && (s.upsample || spec.stride != 2 || conv.algo.winograd_tile().is_some()) {
        return Err(KernelError::Shape(format!(
            "input {i} is compact: only a stride-2 direct conv of a source not upsampled reads it (the stem)"
        )));
    }
    let mut d = SrcArgs::NONE;
    // SAFETY: the origin is inside the view's buffer (its shape says so).
    d.base = unsafe { v.ptr().add(is.origin()) };
    d.block_stride = is.block_stride();
    d.row_stride = is.row_stride();
    d.cblocks = is.blocks();
    d.last_ic = is.c - (is.blocks() - 1) * BLOCK;
    d.up = s.upsample;
    d.w_off = conv.src_w[i].0;
    d.dy_stride = conv.src_w[i].1;
    if !s.upsample {
        let k = spec.kernel;
        d.n_taps = k * k;
        for kh in 0..k {
            for kw in 0..k {
                d.taps[kh * k + kw] = (kh as isize - spec.pad as isize) * is.row_stride() as isize
                    + (kw as isize - spec.pad as isize) * is.lanes as isize;
            }
        }
    }
    Ok(d)
}

/// Group `g`'s weights (output channels g * lanes ..) into `dst`, source by source at
/// the offsets `src_w`, in the layouts the micro-kernel reads. Every (output lane,
/// input channel) pair that exists is written; the rest stay zero.
fn pack_group(spec: &ConvSpec, weights: &[f32], g: usize, lanes: usize, src_w: &[(usize, usize)], dst: &mut [f32]) {
    let (oc, ic, k) = (spec.out_channels, spec.in_channels(), spec.kernel);
    let w_at = |o: usize, i: usize, kh: usize, kw: usize| weights[((o * ic + i) * k + kh) * k + kw];
    let mut ic0 = 0;
    for (s, &(base, dy_stride)) in spec.sources.iter().zip(src_w) {
        let pairs = |cb: usize| {
            (0..BLOCK).flat_map(move |icl| (0..lanes).map(move |lane| (icl, lane, g * lanes + lane, cb * BLOCK + icl)))
        };
        for cb in 0..s.channels.div_ceil(BLOCK) {
            if s.upsample {
                // Layout [dy][cb][a][ic][par][b][lanes], matching `up_source`.
                for (dy, a, par, b) in (0..16).map(|x| (x >> 3, (x >> 2) & 1, (x >> 1) & 1, x & 1)) {
                    for (icl, lane, o, i) in pairs(cb) {
                        if o >= oc || i >= s.channels {
                            continue;
                        }
                        let mut sum = 0.0;
                        for &kh in up_taps(dy, a) {
                            for &kw in up_taps(par, b) {
                                sum += w_at(o, ic0 + i, kh, kw);
                            }
                        }
                        let idx = dy * dy_stride + ((((cb * 2 + a) * BLOCK + icl) * 2 + par) * 2 + b) * lanes + lane;
                        dst[base + idx] = sum;
                    }
                }
            } else {
                // Layout [cb][kh][kw][ic][lanes], matching `normal_source`.
                for t in 0..k * k {
                    for (icl, lane, o, i) in pairs(cb) {
                        if o < oc && i < s.channels {
                            dst[base + ((cb * k * k + t) * BLOCK + icl) * lanes + lane] =
                                w_at(o, ic0 + i, t / k, t % k);
                        }
                    }
                }
            }
        }
        ic0 += s.channels;
    }
}

/// A residual's interior origin and strides (null and 0 for none), checked to match the
/// output shape `os`.
pub(crate) fn residual_args(
    residual: Option<&View<'_>>,
    os: &Shape,
) -> Result<(*const f32, usize, usize), KernelError> {
    let Some(r) = residual else { return Ok((std::ptr::null(), 0, 0)) };
    let rs = r.shape().blocked("the residual")?;
    if (rs.c, rs.h, rs.w) != (os.c, os.h, os.w) {
        return Err(KernelError::Shape(format!("residual {rs:?} does not match output {os:?}")));
    }
    // SAFETY: the origin is inside the view's buffer (its shape says so).
    Ok((unsafe { r.ptr().add(rs.origin()) }, rs.block_stride(), rs.row_stride()))
}

/// Per-channel values (bias, scale) in a buffer of `len`, the channels past them zero.
pub(crate) fn padded(v: &[f32], len: usize) -> AlignedBuf {
    let mut b = AlignedBuf::zeroed(len);
    b.as_mut_slice()[..v.len()].copy_from_slice(v);
    b
}

/// Direct-f16's weights: each group packed as f32 (`pack_group`), then stored as the
/// f16 each value exactly is (`check_inputs` refused any other), two to an f32 slot.
fn pack_f16_groups(
    spec: &ConvSpec,
    weights: &[f32],
    (groups, per_group, lanes): (usize, usize, usize),
    src_w: &[(usize, usize)],
) -> AlignedBuf {
    let mut packed = AlignedBuf::zeroed_for_weights((groups * per_group).div_ceil(2));
    let mut group = vec![0.0; per_group];
    for g in 0..groups {
        group.iter_mut().for_each(|v| *v = 0.0);
        pack_group(spec, weights, g, lanes, src_w, &mut group);
        let dst = &mut packed.as_mut_f16()[g * per_group..(g + 1) * per_group];
        for (d, &v) in dst.iter_mut().zip(&group) {
            *d = F16::exact(v).unwrap_or_default();
        }
    }
    packed
}

/// The cost model's price of one (input channel, tap) step of an `nw` x `nb` tile: the
/// FMAs (`r` registers a vector) against the loads, at 2 of each per cycle, plus the
/// fixed cost `overhead` per step.
fn step_cost(nw: usize, nb: usize, r: usize, overhead: usize) -> usize {
    (nw * nb * r).max(nb * r + nw) + overhead
}

/// How the direct kernel walks one conv call's output.
#[derive(Clone, Copy, Debug)]
struct DirectTiling {
    nw: usize,
    /// A task's rows as one run of pixels.
    flat: bool,
    rows_per_task: usize,
    chunk_blocks: usize,
}

/// The weights a pass may keep in L1: half of it, the rest for the input rows the
/// tiles broadcast from, the partial sums and the stack.
pub(crate) fn l1_weight_budget(l1d: usize) -> usize {
    l1d / 2
}

/// Rows per task and channel blocks per pass. Small maps have few tiles per row, so
/// a task that computed one row would stream its whole weight group from L2 for a
/// couple of tiles (the 16x16 and 8x8 layers were bound by that): instead a task
/// takes enough rows for about 24 tiles and walks the input one channel block at a
/// time (16-32 KB of weights, resident in L1 for all its tiles), keeping partial sums
/// in the output. A pass holds as many blocks as fit in `l1_weights` (one for a 3x3
/// conv, a dozen for a 1x1). Still at least 4 tasks per thread, for balance.
fn blocking(
    oh: usize,
    tiles_per_row: usize,
    groups: usize,
    threads: usize,
    block_bytes: usize,
    l1_weights: usize,
) -> (usize, usize) {
    // With 8 or more tiles per row the weights are already reused enough.
    let mut rows = if tiles_per_row >= 8 { 1 } else { 24usize.div_ceil(tiles_per_row).clamp(1, oh) };
    while rows > 1 && groups * oh.div_ceil(rows) < 4 * threads {
        rows = rows.div_ceil(2);
    }
    if rows == 1 {
        (1, usize::MAX)
    } else {
        (rows, (l1_weights / block_bytes.max(1)).max(1))
    }
}
