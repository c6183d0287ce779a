//! Load-time transforms: fold each BatchNorm into its conv (eps 1e-5), then hand
//! every layer to the kernels' prepacking, once. The packed model owns its memory.

use crate::check::CheckedWeights;
use crate::config::Config;
use crate::contract::{decoder_inputs, level_of_stride, ENCODER_CHANNELS};
use crate::file::Tensor;
use crate::WeightsError;
use imagemanip_kernels::{
    Act, ConvSpec, HeadAct, HeadWeights, Isa, LinearAct, PackedConv, PackedLinear, PackedPixelMlp, SourceSpec,
};
use std::collections::BTreeMap;

pub const BN_EPS: f32 = 1e-5;

/// A conv with its BatchNorm folded in: OIHW weights and a bias.
#[derive(Clone, Debug, PartialEq)]
pub struct FoldedConv {
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

/// w' = w * gamma / sqrt(var + eps) per output channel; b' = beta - mean * gamma / sqrt(var + eps).
pub fn fold(weight: &Tensor, gamma: &[f32], beta: &[f32], mean: &[f32], var: &[f32]) -> FoldedConv {
    let oc = weight.shape[0];
    let per = weight.data.len() / oc;
    let mut w = weight.data.clone();
    let mut b = vec![0.0; oc];
    for o in 0..oc {
        let s = gamma[o] / (var[o] + BN_EPS).sqrt();
        for v in &mut w[o * per..(o + 1) * per] {
            *v *= s;
        }
        b[o] = beta[o] - mean[o] * s;
    }
    FoldedConv { weight: w, bias: b }
}

/// The whole network, packed for one ISA path.
pub struct PackedModel {
    pub config: Config,
    pub isa: Isa,
    /// By conv name without `.weight` (`encoder.layer1.0.conv1`, `decoder.blocks.0.conv1`, `fusion.s8`).
    pub convs: BTreeMap<String, PackedConv>,
    /// Depth and affordance heads, one pass.
    pub heads: PackedPixelMlp,
    /// `view_scorer.0`, `actor.2`, ...
    pub linears: BTreeMap<String, PackedLinear>,
}

impl PackedModel {
    pub fn packed_bytes(&self) -> usize {
        self.convs.values().map(|c| c.packed_bytes()).sum::<usize>()
    }
}

fn t<'a>(w: &'a CheckedWeights, name: &str) -> Result<&'a Tensor, WeightsError> {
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

/// The conv specs of the network, by name, with the BatchNorm each is folded with.
pub fn conv_layers(c: &Config) -> Vec<(String, Option<String>, ConvSpec)> {
    let mut v = Vec::new();
    let relu = |ic, oc, k, s| ConvSpec::new(ic, oc, k, s, k / 2, Act::Relu);
    v.push(("encoder.conv1".to_string(), Some("encoder.bn1".to_string()), relu(3, 64, 7, 2)));
    let mut cin = 64;
    for (l, &ch) in [64usize, 128, 256, 512].iter().enumerate() {
        for b in 0..2 {
            let p = format!("encoder.layer{}.{b}", l + 1);
            let (inp, stride) = if b == 0 { (cin, if l == 0 { 1 } else { 2 }) } else { (ch, 1) };
            v.push((format!("{p}.conv1"), Some(format!("{p}.bn1")), relu(inp, ch, 3, stride)));
            // ReLU after the residual add: the epilogue adds the residual first.
            v.push((format!("{p}.conv2"), Some(format!("{p}.bn2")), relu(ch, ch, 3, 1)));
            if b == 0 && l > 0 {
                v.push((
                    format!("{p}.downsample.0"),
                    Some(format!("{p}.downsample.1")),
                    ConvSpec::new(inp, ch, 1, 2, 0, Act::None),
                ));
            }
        }
        cin = ch;
    }
    for i in 0..5 {
        let (up, skip) = decoder_inputs(c, i);
        let w = c.decoder_channels[i];
        let mut sources = vec![SourceSpec { channels: up, upsample: true }];
        if skip > 0 {
            sources.push(SourceSpec { channels: skip, upsample: false });
        }
        let p = format!("decoder.blocks.{i}");
        v.push((
            format!("{p}.conv1"),
            Some(format!("{p}.conv1.1")),
            ConvSpec { sources, out_channels: w, kernel: 3, stride: 1, pad: 1, act: Act::Relu },
        ));
        v.push((format!("{p}.conv2"), Some(format!("{p}.conv2.1")), relu(w, w, 3, 1)));
    }
    for &s in &c.fusion_strides {
        let ch = ENCODER_CHANNELS[level_of_stride(s)];
        let src = SourceSpec { channels: ch, upsample: false };
        v.push((
            format!("fusion.s{s}"),
            None,
            ConvSpec { sources: vec![src, src], out_channels: ch, kernel: 1, stride: 1, pad: 0, act: Act::None },
        ));
    }
    v
}

/// Fold and pack every layer for `isa`.
pub fn pack(w: &CheckedWeights, isa: Isa) -> Result<PackedModel, WeightsError> {
    let c = &w.config;
    fn kerr(name: &str) -> impl Fn(imagemanip_kernels::KernelError) -> WeightsError + '_ {
        move |e| WeightsError::Kernel(format!("{name}: {e}"))
    }
    let mut convs = BTreeMap::new();
    for (name, bn, spec) in conv_layers(c) {
        // Decoder convs are `decoder.blocks.i.convN` with weights at `.convN.0`.
        let wname = if name.starts_with("decoder.") { format!("{name}.0") } else { name.clone() };
        let f = match bn {
            Some(bn) => folded(w, &wname, &bn)?,
            None => FoldedConv {
                weight: t(w, &format!("{wname}.weight"))?.data.clone(),
                bias: t(w, &format!("{wname}.bias"))?.data.clone(),
            },
        };
        let p = PackedConv::pack(isa, &spec, &f.weight, Some(&f.bias)).map_err(kerr(&name))?;
        convs.insert(name, p);
    }
    let head = |n: &str, act| -> Result<HeadWeights<'_>, WeightsError> {
        Ok(HeadWeights {
            w1: &t(w, &format!("{n}.0.weight"))?.data,
            b1: &t(w, &format!("{n}.0.bias"))?.data,
            w2: &t(w, &format!("{n}.2.weight"))?.data,
            b2: t(w, &format!("{n}.2.bias"))?.data[0],
            act,
        })
    };
    let heads = PackedPixelMlp::pack(
        c.feature_dim(),
        c.head_hidden,
        c.leaky_slope,
        &[head("depth_head", HeadAct::Softplus)?, head("affordance_head", HeadAct::Sigmoid)?],
    )
    .map_err(kerr("heads"))?;
    let leaky = LinearAct::Leaky(c.leaky_slope);
    let mut linears = BTreeMap::new();
    for (name, act) in [
        ("view_scorer.0", leaky),
        ("view_scorer.2", leaky),
        ("view_scorer.4", LinearAct::Sigmoid),
        ("actor.0", leaky),
        ("actor.2", LinearAct::Identity),
        ("critic.0", leaky),
        ("critic.2", LinearAct::Sigmoid),
    ] {
        let wt = t(w, &format!("{name}.weight"))?;
        let b = t(w, &format!("{name}.bias"))?;
        let l = PackedLinear::pack(wt.shape[1], wt.shape[0], &wt.data, &b.data, act).map_err(kerr(name))?;
        linears.insert(name.to_string(), l);
    }
    Ok(PackedModel { config: c.clone(), isa, convs, heads, linears })
}
