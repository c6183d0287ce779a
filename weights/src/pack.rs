//! Load-time transforms: fold each BatchNorm into its conv (eps 1e-5), then hand
//! every layer to the kernels' prepacking, once. The packed model owns its memory.

use crate::budget;
use crate::check::CheckedWeights;
use crate::config::Config;
use crate::file::StoredTensor;
use crate::topology::{Conv, ConvId, Head, Linear, Topology};
use crate::WeightsError;
use imagemanip_kernels::simd::F16;
use imagemanip_kernels::{
    input_channels, Act, ConvAlgo, ConvChoice, ConvSpec, HeadWeights, Isa, KernelError, PackedConv, PackedLinear,
    PackedPixelMlp, PackedUpTaps, SourceSpec, SplitLinear,
};
use std::collections::HashMap;

pub const BN_EPS: f32 = 1e-5;

/// A conv with its BatchNorm folded in: OIHW weights and a bias, and the BatchNorm's
/// per-channel scale (none without one), which direct-f16 applies in its epilogue
/// instead of folding it into the stored weights.
#[derive(Clone, Debug, PartialEq)]
pub struct FoldedConv {
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
    pub scale: Option<Vec<f32>>,
}

/// w' = w * gamma / sqrt(var + eps) per output channel; b' = beta - mean * gamma / sqrt(var + eps).
pub fn fold(weight: &StoredTensor, gamma: &[f32], beta: &[f32], mean: &[f32], var: &[f32]) -> FoldedConv {
    let oc = weight.shape[0];
    let per = weight.data.len() / oc;
    let mut w = weight.data.clone();
    let mut b = vec![0.0; oc];
    let scale: Vec<f32> = (0..oc).map(|o| gamma[o] / (var[o] + BN_EPS).sqrt()).collect();
    for (o, &s) in scale.iter().enumerate() {
        for v in &mut w[o * per..(o + 1) * per] {
            *v *= s;
        }
        b[o] = beta[o] - mean[o] * s;
    }
    FoldedConv { weight: w, bias: b, scale: Some(scale) }
}

/// The skip's part of a decoder block's conv1, `S = W_skip * skip` (no bias, no
/// activation), where the skip is view 1's level in both views (one no fusion conv
/// fuses): view 1 computes S, and conv1 adds it as its residual in both views, so that
/// view 2 does not compute it again.
pub struct SkipSums {
    /// The decoder block.
    pub block: usize,
    pub conv: PackedConv,
}

/// A decoder block's conv1 whose upsampled source runs as up taps ([`PackedUpTaps`]:
/// the 9 taps' 1x1 convs at the source's resolution, then a gather with the bias and
/// activation); its skip's sums (`PackedModel::convs` at the conv1's id, no bias, no
/// activation) are the gather's residual.
pub struct UpTaps {
    /// The decoder block.
    pub block: usize,
    pub taps: PackedUpTaps,
}

/// Decoder conv1s whose upsampled source has at least this many channels take up taps
/// under auto and direct-f16 (blocks 0 and 1 of the default config): few pixels that
/// wait on their weights, where the taps read the stored 9 (in f16) instead of 16 f32
/// sums and multiply 1.8x less (docs/PERFORMANCE.md). Not where the skip is kept from
/// view 1 (its sums are computed once there already), and not under direct, the
/// reference path, or a forced Winograd.
pub const UP_TAPS_MIN_CHANNELS: usize = 256;

/// Whether `conv` (a decoder conv1 whose skip is not kept) takes up taps under `choice`.
fn takes_up_taps(conv: &Conv, choice: ConvChoice) -> bool {
    let s = &conv.spec.sources;
    matches!(choice, ConvChoice::Auto | ConvChoice::DirectF16)
        && s.len() == 2
        && s[0].upsample
        && !s[1].upsample
        && s[0].channels >= UP_TAPS_MIN_CHANNELS
        && (conv.spec.kernel, conv.spec.stride, conv.spec.pad) == (3, 1, 1)
}

/// The whole network, packed for one ISA path.
pub struct PackedModel {
    pub config: Config,
    pub topology: Topology,
    pub isa: Isa,
    /// One per [`Topology::convs`], by [`ConvId`]; a decoder conv1 with [`SkipSums`]
    /// is packed for its upsampled source only (bias and ReLU, the sums as residual).
    pub convs: Vec<PackedConv>,
    pub skip_sums: Vec<SkipSums>,
    /// A decoder conv1 with [`UpTaps`] is packed for its skip only, as its sums.
    pub up_taps: Vec<UpTaps>,
    /// Depth and affordance heads, one pass (head [`DEPTH_HEAD`], then
    /// [`AFFORDANCE_HEAD`]).
    pub heads: PackedPixelMlp,
    /// Each MLP's first layer split at its shared inputs (`Linear::shared_inputs`).
    pub view_scorer: (SplitLinear, [PackedLinear; 2]),
    pub actor: (SplitLinear, PackedLinear),
    pub critic: (SplitLinear, PackedLinear),
}

impl PackedModel {
    pub fn conv(&self, id: ConvId) -> &PackedConv {
        &self.convs[id.index()]
    }
    /// Every packed conv: the topology's, then the skip sums.
    pub fn all_convs(&self) -> impl Iterator<Item = &PackedConv> {
        self.convs.iter().chain(self.skip_sums.iter().map(|s| &s.conv))
    }
    pub fn packed_bytes(&self) -> usize {
        self.all_convs().map(|c| c.packed_bytes()).sum::<usize>()
            + self.up_taps.iter().map(|u| u.taps.packed_bytes()).sum::<usize>()
    }
}

fn t<'a>(w: &'a CheckedWeights, name: &str) -> Result<&'a StoredTensor, WeightsError> {
    w.tensors.get(name).ok_or_else(|| WeightsError::Contract(vec![format!("{name}: missing")]))
}

/// A conv with its BatchNorm folded in, checked finite: finite weights and statistics
/// can still overflow when folded (a large gamma over a tiny variance).
fn folded(w: &CheckedWeights, conv: &str, bn: &str) -> Result<FoldedConv, WeightsError> {
    let g = |p: &str| t(w, &format!("{bn}.{p}")).map(|x| x.data.as_slice());
    let f = fold(t(w, &format!("{conv}.weight"))?, g("weight")?, g("bias")?, g("running_mean")?, g("running_var")?);
    if let Some(i) = f.weight.iter().chain(&f.bias).position(|v| !v.is_finite()) {
        let what = if i < f.weight.len() { format!("weight[{i}]") } else { format!("bias[{}]", i - f.weight.len()) };
        return Err(WeightsError::Contract(vec![format!(
            "{conv}.weight folded with {bn}: {what} is not finite (gamma / sqrt(running_var + eps) overflows f32)"
        )]));
    }
    Ok(f)
}

fn kernel(layer: &str) -> impl Fn(KernelError) -> WeightsError + '_ {
    move |source| WeightsError::Pack { layer: layer.to_string(), source }
}

/// `conv`'s weights with its BatchNorm (or its own bias) folded in, and as stored.
fn folded_conv<'w>(w: &'w CheckedWeights, conv: &Conv) -> Result<(FoldedConv, &'w [f32]), WeightsError> {
    let stored = &t(w, &format!("{}.weight", conv.weight))?.data;
    let f = match &conv.bn {
        Some(bn) => folded(w, &conv.weight, bn)?,
        None => FoldedConv {
            weight: stored.clone(),
            bias: t(w, &format!("{}.bias", conv.weight))?.data.clone(),
            scale: None,
        },
    };
    Ok((f, stored))
}

/// What one packed conv is made of: its weights folded and as stored (the same
/// channels of both), the BatchNorm's scale and the bias.
struct ConvWeights<'a> {
    folded: &'a [f32],
    stored: &'a [f32],
    scale: Option<&'a [f32]>,
    bias: Option<&'a [f32]>,
}

/// `spec` packed for the algorithm `choice` resolves to at `conv`'s output size: in f16
/// (the stored weights, the scale in the epilogue) where they are exactly f16 and that
/// pays, else folded in f32.
fn pack_spec(
    w: &CheckedWeights,
    conv: &Conv,
    spec: &ConvSpec,
    cw: ConvWeights<'_>,
    isa: Isa,
    choice: &Choice,
) -> Result<PackedConv, WeightsError> {
    let exact = exactly_f16(cw.stored);
    let algo = choice.resolve(isa, spec, out_hw(w, conv), exact);
    let packed = match algo {
        ConvAlgo::DirectF16 => PackedConv::pack_f16(isa, spec, cw.stored, cw.scale, cw.bias, None),
        _ => PackedConv::pack_with(isa, spec, cw.folded, cw.bias, None, algo),
    };
    packed.map_err(kernel(&conv.name))
}

/// How a decoder conv1 is split: by its kept skip's [`SkipSums`], or into [`UpTaps`].
#[derive(Clone, Copy)]
enum Split {
    SkipSums(usize),
    UpTaps(usize),
}

/// `conv` packed whole, or, where it is a decoder conv1 whose skip is kept from view 1,
/// as its upsampled source's conv and the skip's [`SkipSums`], or, for up taps, as its
/// skip's sums and the [`UpTaps`].
#[allow(clippy::type_complexity)]
fn pack_conv(
    w: &CheckedWeights,
    conv: &Conv,
    split: Option<Split>,
    isa: Isa,
    choice: &Choice,
) -> Result<(PackedConv, Option<SkipSums>, Option<UpTaps>), WeightsError> {
    let (f, stored) = folded_conv(w, conv)?;
    let scale = f.scale.as_deref();
    let block = match split {
        None => {
            let cw = ConvWeights { folded: &f.weight, stored, scale, bias: Some(&f.bias) };
            return Ok((pack_spec(w, conv, &conv.spec, cw, isa, choice)?, None, None));
        }
        Some(Split::UpTaps(block)) => return pack_up_taps(w, conv, (&f, stored), block, isa, choice),
        Some(Split::SkipSums(block)) => block,
    };
    let parts = split_sources(conv, (&f, stored))?;
    let cw = ConvWeights { folded: &parts.up_w.0, stored: &parts.up_w.1, scale, bias: Some(&f.bias) };
    let up_conv = pack_spec(w, conv, &parts.specs[0], cw, isa, choice)?;
    let sums = pack_skip_sums(w, conv, &parts, scale, isa, choice)?;
    Ok((up_conv, Some(SkipSums { block, conv: sums }), None))
}

/// A split decoder conv1's weights by source, (folded, stored) each, and the specs of
/// its parts ([`split_specs`]).
struct SourceParts {
    up: SourceSpec,
    specs: [ConvSpec; 2],
    up_w: (Vec<f32>, Vec<f32>),
    skip_w: (Vec<f32>, Vec<f32>),
}

/// `conv`'s [upsampled, skip] sources and their weights (an error for other sources).
fn split_sources(conv: &Conv, (f, stored): (&FoldedConv, &[f32])) -> Result<SourceParts, WeightsError> {
    let specs = split_specs(conv)?;
    let (up, skip) = (conv.spec.sources[0], conv.spec.sources[1]);
    let (oc, ic, k2) = (conv.spec.out_channels, conv.spec.in_channels(), conv.spec.kernel * conv.spec.kernel);
    let part =
        |c0: usize, n: usize| (input_channels(&f.weight, oc, ic, k2, c0, n), input_channels(stored, oc, ic, k2, c0, n));
    Ok(SourceParts { up, specs, up_w: part(0, up.channels), skip_w: part(up.channels, skip.channels) })
}

/// A split conv's parts: its upsampled source's conv (bias and activation as the
/// conv's) and its skip's sums (no bias, no activation).
fn split_specs(conv: &Conv) -> Result<[ConvSpec; 2], WeightsError> {
    let [up, skip] = conv.spec.sources[..] else {
        return Err(WeightsError::Contract(vec![format!("{}: a split conv has [upsampled, skip] sources", conv.name)]));
    };
    Ok([
        ConvSpec { sources: vec![up], ..conv.spec.clone() },
        ConvSpec { sources: vec![skip], act: Act::None, ..conv.spec.clone() },
    ])
}

/// The specs the pack resolves an algorithm for in `conv` packed as `split` says.
fn resolved_specs(conv: &Conv, split: Option<Split>) -> Result<Vec<ConvSpec>, WeightsError> {
    Ok(match split {
        None => vec![conv.spec.clone()],
        Some(Split::SkipSums(_)) => split_specs(conv)?.to_vec(),
        Some(Split::UpTaps(_)) => vec![split_specs(conv)?[1].clone()],
    })
}

/// A conv's output size in the network.
fn out_hw(w: &CheckedWeights, conv: &Conv) -> (usize, usize) {
    let [h, wd] = w.config.input_hw;
    (h / conv.out_stride, wd / conv.out_stride)
}

/// The algorithm asked for, and under auto the largest Winograd tile each conv shape
/// may take within [`budget::WINOGRAD_EXTRA_BYTES`].
struct Choice {
    asked: ConvChoice,
    caps: HashMap<String, usize>,
}

impl Choice {
    fn resolve(&self, isa: Isa, spec: &ConvSpec, out_hw: (usize, usize), exact: bool) -> ConvAlgo {
        let cap = self.caps.get(&budget::key(spec, out_hw)).copied().unwrap_or(usize::MAX);
        self.asked.resolve_within(isa, spec, out_hw, exact, cap)
    }
}

/// The skip's sums of a split conv1: its skip source alone, no bias, no activation, the
/// BatchNorm's `scale` as any conv takes it, for the algorithm `choice` resolves.
fn pack_skip_sums(
    w: &CheckedWeights,
    conv: &Conv,
    parts: &SourceParts,
    scale: Option<&[f32]>,
    isa: Isa,
    choice: &Choice,
) -> Result<PackedConv, WeightsError> {
    let cw = ConvWeights { folded: &parts.skip_w.0, stored: &parts.skip_w.1, scale, bias: None };
    pack_spec(w, conv, &parts.specs[1], cw, isa, choice)
}

/// A decoder conv1 as up taps of its upsampled source (in f16 where its stored weights
/// all are exactly f16, the BatchNorm's scale then in the gather) and its skip's sums.
#[allow(clippy::type_complexity)]
fn pack_up_taps(
    w: &CheckedWeights,
    conv: &Conv,
    (f, stored): (&FoldedConv, &[f32]),
    block: usize,
    isa: Isa,
    choice: &Choice,
) -> Result<(PackedConv, Option<SkipSums>, Option<UpTaps>), WeightsError> {
    let scale = f.scale.as_deref();
    let parts = split_sources(conv, (f, stored))?;
    let f16 = exactly_f16(&parts.up_w.1);
    let (up_w, up_scale) = if f16 { (&parts.up_w.1, scale) } else { (&parts.up_w.0, None) };
    let dims = (parts.up.channels, conv.spec.out_channels);
    let taps =
        PackedUpTaps::pack(isa, dims, up_w, (up_scale, &f.bias), conv.spec.act, f16).map_err(kernel(&conv.name))?;
    let sums = pack_skip_sums(w, conv, &parts, scale, isa, choice)?;
    Ok((sums, None, Some(UpTaps { block, taps })))
}

/// Every conv the pack resolves an algorithm for, in the network's order (a conv's parts
/// count as exactly f16 where its whole stored weight is).
fn sites(w: &CheckedWeights, net: &Topology, splits: &[Option<Split>]) -> Result<Vec<budget::Site>, WeightsError> {
    let mut out = Vec::new();
    for (conv, &split) in net.convs.iter().zip(splits) {
        let f16 = exactly_f16(&t(w, &format!("{}.weight", conv.weight))?.data);
        for spec in resolved_specs(conv, split)? {
            out.push(budget::Site { spec, out_hw: out_hw(w, conv), f16 });
        }
    }
    Ok(out)
}

/// Whether every value is exactly an f16 (a file stored in f16 gives such weights).
fn exactly_f16(v: &[f32]) -> bool {
    v.iter().all(|&x| F16::exact(x).is_some())
}

/// The depth head's index in [`PackedModel::heads`].
pub const DEPTH_HEAD: usize = 0;
/// The affordance head's index in [`PackedModel::heads`].
pub const AFFORDANCE_HEAD: usize = 1;

fn pack_heads(w: &CheckedWeights, net: &Topology, c: &Config) -> Result<PackedPixelMlp, WeightsError> {
    let weights = |h: &Head| -> Result<HeadWeights<'_>, WeightsError> {
        Ok(HeadWeights {
            w1: &t(w, &format!("{}.weight", h.hidden))?.data,
            b1: &t(w, &format!("{}.bias", h.hidden))?.data,
            w2: &t(w, &format!("{}.weight", h.out))?.data,
            b2: t(w, &format!("{}.bias", h.out))?.data[0],
            act: h.act,
        })
    };
    let [depth, affordance] = &net.heads;
    PackedPixelMlp::pack(c.feature_dim(), c.head_hidden, c.leaky_slope, &[weights(depth)?, weights(affordance)?])
        .map_err(kernel("heads"))
}

fn pack_linear(w: &CheckedWeights, l: &Linear) -> Result<PackedLinear, WeightsError> {
    let (wt, b) = (t(w, &format!("{}.weight", l.name))?, t(w, &format!("{}.bias", l.name))?);
    PackedLinear::pack(l.inputs, l.outputs, &wt.data, &b.data, l.act).map_err(kernel(&l.name))
}

fn pack_split(w: &CheckedWeights, l: &Linear) -> Result<SplitLinear, WeightsError> {
    let (wt, b) = (t(w, &format!("{}.weight", l.name))?, t(w, &format!("{}.bias", l.name))?);
    SplitLinear::pack(l.inputs, l.outputs, l.shared_inputs, &wt.data, &b.data, l.act).map_err(kernel(&l.name))
}

/// Fold and pack every layer of the topology for `isa`, each conv for the algorithm
/// `IMAGEMANIP_CONV` asks (auto by default: [`ConvChoice::resolve`]).
pub fn pack(w: &CheckedWeights, isa: Isa) -> Result<PackedModel, WeightsError> {
    let choice = ConvChoice::from_env().map_err(kernel(imagemanip_kernels::CONV_ENV))?;
    pack_with(w, isa, choice)
}

/// [`pack`] with the algorithm choice given.
pub fn pack_with(w: &CheckedWeights, isa: Isa, choice: ConvChoice) -> Result<PackedModel, WeightsError> {
    pack_within(w, isa, choice, budget::WINOGRAD_EXTRA_BYTES)
}

/// [`pack_with`], auto's Winograd weights adding at most `winograd_extra_bytes` over
/// direct's ([`budget`]).
pub fn pack_within(
    w: &CheckedWeights,
    isa: Isa,
    choice: ConvChoice,
    winograd_extra_bytes: usize,
) -> Result<PackedModel, WeightsError> {
    let c = &w.config;
    let net = Topology::of(c);
    let splits: Vec<Option<Split>> = net
        .convs
        .iter()
        .enumerate()
        .map(|(i, conv)| {
            let block = net.decoder.iter().position(|b| b.conv1.index() == i);
            block.and_then(|k| match net.skip_is_kept(&net.decoder[k]) {
                true => Some(Split::SkipSums(k)),
                false => takes_up_taps(conv, choice).then_some(Split::UpTaps(k)),
            })
        })
        .collect();
    let caps = match choice {
        ConvChoice::Auto => budget::tile_caps(isa, &sites(w, &net, &splits)?, winograd_extra_bytes),
        _ => HashMap::new(),
    };
    let choice = Choice { asked: choice, caps };
    let mut convs = Vec::with_capacity(net.convs.len());
    let (mut skip_sums, mut up_taps) = (Vec::new(), Vec::new());
    for (conv, &split) in net.convs.iter().zip(&splits) {
        let (packed, sums, taps) = pack_conv(w, conv, split, isa, &choice)?;
        convs.push(packed);
        skip_sums.extend(sums);
        up_taps.extend(taps);
    }
    Ok(PackedModel {
        config: c.clone(),
        isa,
        convs,
        skip_sums,
        up_taps,
        heads: pack_heads(w, &net, c)?,
        view_scorer: (
            pack_split(w, &net.view_scorer[0])?,
            [pack_linear(w, &net.view_scorer[1])?, pack_linear(w, &net.view_scorer[2])?],
        ),
        actor: (pack_split(w, &net.actor[0])?, pack_linear(w, &net.actor[1])?),
        critic: (pack_split(w, &net.critic[0])?, pack_linear(w, &net.critic[1])?),
        topology: net,
    })
}
