//! imagemanip-v1's network (spec "Network"), stated once: every layer with its
//! PyTorch name, its shape and what follows it. The contract (which tensors a file
//! holds, in `state_dict` order), the packing and the runtime's plan all read this;
//! layers refer to each other by typed index, not by name.

use crate::config::Config;
use crate::contract::{Role, TensorSpec, BN_PARTS};
use imagemanip_kernels::{Act, ConvSpec, HeadAct, LinearAct, SourceSpec};

/// Encoder channels per level (s2, s4, s8, s16, s32).
pub const ENCODER_CHANNELS: [usize; 5] = [64, 64, 128, 256, 512];

/// Index of the encoder level of stride `s` (2, 4, 8, 16, 32 -> 0 .. 4) in
/// [`ENCODER_CHANNELS`] and in the runtime's level lists.
pub fn level_of_stride(s: usize) -> usize {
    s.trailing_zeros() as usize - 1
}

/// A conv of [`Topology::convs`], by position.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvId(usize);

impl ConvId {
    pub fn index(self) -> usize {
        self.0
    }
}

/// One convolution with what the runtime fuses into it.
#[derive(Clone, Debug, PartialEq)]
pub struct Conv {
    /// The module the fused op computes (`encoder.layer1.0.conv1`, `decoder.blocks.0.conv1`).
    pub name: String,
    /// `state_dict` prefix of its weight (`decoder.blocks.0.conv1.0`).
    pub weight: String,
    /// The BatchNorm folded into it; without one the conv has its own bias.
    pub bn: Option<String>,
    pub spec: ConvSpec,
    /// Its output's stride over the input image (2 for the stem, 1 for the last
    /// decoder block): the output is `input_hw / out_stride`.
    pub out_stride: usize,
}

/// ResNet's basic block: conv1, conv2 over the residual (ReLU after the add).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BasicBlock {
    pub conv1: ConvId,
    pub conv2: ConvId,
    /// The identity's 1x1 stride-2 projection where the block halves the size.
    pub downsample: Option<ConvId>,
}

/// A U-Net decoder block: conv1 over [upsampled input, skip], conv2.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DecoderBlock {
    pub conv1: ConvId,
    pub conv2: ConvId,
    /// The encoder level joined as the skip (none for the last block).
    pub skip: Option<usize>,
}

/// The token-wise fusion's 1x1 conv of one encoder level.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FusionConv {
    pub stride: usize,
    pub level: usize,
    pub channels: usize,
    pub conv: ConvId,
}

/// A per-pixel head: 1x1 conv F -> hidden, LeakyReLU, 1x1 conv hidden -> 1, `act`.
#[derive(Clone, Debug, PartialEq)]
pub struct Head {
    pub hidden: String,
    pub out: String,
    pub act: HeadAct,
}

/// A fully connected layer with its activation.
#[derive(Clone, Debug, PartialEq)]
pub struct Linear {
    pub name: String,
    pub inputs: usize,
    pub outputs: usize,
    pub act: LinearAct,
    /// The leading inputs every row of a call shares (the view's features beside each
    /// candidate's or proposal's own), computed once a call; 0: none.
    pub shared_inputs: usize,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Topology {
    pub convs: Vec<Conv>,
    pub stem: ConvId,
    /// layer1 .. layer4, two blocks each.
    pub layers: [[BasicBlock; 2]; 4],
    pub decoder: [DecoderBlock; 5],
    /// Depth (softplus), then affordance (sigmoid).
    pub heads: [Head; 2],
    pub view_scorer: [Linear; 3],
    pub fusion: Vec<FusionConv>,
    pub actor: [Linear; 2],
    pub critic: [Linear; 2],
    /// Every tensor a weights file holds, in `state_dict` order.
    pub tensors: Vec<TensorSpec>,
}

impl Topology {
    pub fn conv(&self, id: ConvId) -> &Conv {
        &self.convs[id.0]
    }

    /// Whether `block`'s skip is the same in both views: view 2's decoder reads view
    /// 1's features at every level no fusion conv fuses (spec "Token-wise fusion", 3).
    pub fn skip_is_kept(&self, block: &DecoderBlock) -> bool {
        block.skip.is_some_and(|l| self.fusion.iter().all(|f| f.level != l))
    }

    pub fn of(c: &Config) -> Self {
        let mut b = Builder { convs: Vec::new(), tensors: Vec::new() };
        let relu = |ic, oc, k, s| ConvSpec::new(ic, oc, k, s, k / 2, Act::Relu);
        let stem = b.conv("encoder.conv1", "encoder.conv1", Some("encoder.bn1"), relu(3, 64, 7, 2), 2);
        let layers = b.encoder_layers();
        let decoder = b.decoder(c);
        let f = c.feature_dim();
        let heads = [
            b.head("depth_head", f, c.head_hidden, HeadAct::Softplus),
            b.head("affordance_head", f, c.head_hidden, HeadAct::Sigmoid),
        ];
        let (ph, leaky) = (c.policy_hidden, LinearAct::Leaky(c.leaky_slope));
        // First layers: [the view's features (shared); the row's own inputs].
        let first = |l: Linear, shared_inputs| Linear { shared_inputs, ..l };
        let view_scorer = [
            first(b.linear("view_scorer.0", ENCODER_CHANNELS[4] + f + 8, ph, leaky), ENCODER_CHANNELS[4] + f),
            b.linear("view_scorer.2", ph, ph / 2, leaky),
            b.linear("view_scorer.4", ph / 2, 1, LinearAct::Sigmoid),
        ];
        let fusion = b.fusion(c);
        let actor =
            [first(b.linear("actor.0", f + c.z_dim, ph, leaky), f), b.linear("actor.2", ph, 6, LinearAct::Identity)];
        let critic =
            [first(b.linear("critic.0", f + 6, ph, leaky), f), b.linear("critic.2", ph, 1, LinearAct::Sigmoid)];
        let Builder { convs, tensors } = b;
        Self { convs, stem, layers, decoder, heads, view_scorer, fusion, actor, critic, tensors }
    }
}

/// Adds layers and their tensors together, so that the contract is the topology's order.
struct Builder {
    convs: Vec<Conv>,
    tensors: Vec<TensorSpec>,
}

impl Builder {
    fn tensor(&mut self, name: String, shape: Vec<usize>, role: Role) {
        self.tensors.push(TensorSpec { name, shape, role });
    }

    fn conv(&mut self, name: &str, weight: &str, bn: Option<&str>, spec: ConvSpec, out_stride: usize) -> ConvId {
        let (oc, k) = (spec.out_channels, spec.kernel);
        self.tensor(format!("{weight}.weight"), vec![oc, spec.in_channels(), k, k], Role::ConvWeight);
        match bn {
            Some(bn) => BN_PARTS.iter().for_each(|p| self.tensor(format!("{bn}.{p}"), vec![oc], Role::BatchNorm)),
            None => self.tensor(format!("{weight}.bias"), vec![oc], Role::Bias),
        }
        let bn = bn.map(str::to_string);
        self.convs.push(Conv { name: name.to_string(), weight: weight.to_string(), bn, spec, out_stride });
        ConvId(self.convs.len() - 1)
    }

    fn encoder_layers(&mut self) -> [[BasicBlock; 2]; 4] {
        let mut cin = ENCODER_CHANNELS[0];
        std::array::from_fn(|l| {
            let ch = ENCODER_CHANNELS[l + 1];
            let out_stride = 4 << l;
            let blocks = std::array::from_fn(|i| {
                let p = format!("encoder.layer{}.{i}", l + 1);
                let halves = i == 0 && l > 0;
                let (inp, stride) = if i == 0 { (cin, if halves { 2 } else { 1 }) } else { (ch, 1) };
                let relu = |ic, s| ConvSpec::new(ic, ch, 3, s, 1, Act::Relu);
                let conv = |b: &mut Self, n: &str, bn: &str, spec| {
                    b.conv(&format!("{p}.{n}"), &format!("{p}.{n}"), Some(&format!("{p}.{bn}")), spec, out_stride)
                };
                let conv1 = conv(self, "conv1", "bn1", relu(inp, stride));
                // ReLU after the residual add: the epilogue adds the residual first.
                let conv2 = conv(self, "conv2", "bn2", relu(ch, 1));
                let downsample = halves
                    .then(|| conv(self, "downsample.0", "downsample.1", ConvSpec::new(inp, ch, 1, 2, 0, Act::None)));
                BasicBlock { conv1, conv2, downsample }
            });
            cin = ch;
            blocks
        })
    }

    fn decoder(&mut self, c: &Config) -> [DecoderBlock; 5] {
        std::array::from_fn(|i| {
            let up = if i == 0 { ENCODER_CHANNELS[4] } else { c.decoder_channels[i - 1] };
            let skip = [Some(3), Some(2), Some(1), Some(0), None][i];
            let w = c.decoder_channels[i];
            let mut sources = vec![SourceSpec { channels: up, upsample: true }];
            sources.extend(skip.map(|l| SourceSpec { channels: ENCODER_CHANNELS[l], upsample: false }));
            let conv1 = ConvSpec { sources, out_channels: w, kernel: 3, stride: 1, pad: 1, act: Act::Relu };
            let p = format!("decoder.blocks.{i}");
            let out_stride = 16 >> i;
            let conv = |b: &mut Self, n: &str, spec| {
                b.conv(&format!("{p}.{n}"), &format!("{p}.{n}.0"), Some(&format!("{p}.{n}.1")), spec, out_stride)
            };
            let conv1 = conv(self, "conv1", conv1);
            let conv2 = conv(self, "conv2", ConvSpec::new(w, w, 3, 1, 1, Act::Relu));
            DecoderBlock { conv1, conv2, skip }
        })
    }

    fn head(&mut self, name: &str, features: usize, hidden: usize, act: HeadAct) -> Head {
        let (h, o) = (format!("{name}.0"), format!("{name}.2"));
        self.tensor(format!("{h}.weight"), vec![hidden, features, 1, 1], Role::ConvWeight);
        self.tensor(format!("{h}.bias"), vec![hidden], Role::Bias);
        self.tensor(format!("{o}.weight"), vec![1, hidden, 1, 1], Role::ConvWeight);
        self.tensor(format!("{o}.bias"), vec![1], Role::Bias);
        Head { hidden: h, out: o, act }
    }

    fn linear(&mut self, name: &str, inputs: usize, outputs: usize, act: LinearAct) -> Linear {
        self.tensor(format!("{name}.weight"), vec![outputs, inputs], Role::Weight);
        self.tensor(format!("{name}.bias"), vec![outputs], Role::Bias);
        Linear { name: name.to_string(), inputs, outputs, act, shared_inputs: 0 }
    }

    /// One 1x1 conv per fused level over [view 1's level, view 2's level].
    fn fusion(&mut self, c: &Config) -> Vec<FusionConv> {
        c.fusion_strides
            .iter()
            .map(|&stride| {
                let level = level_of_stride(stride);
                let channels = ENCODER_CHANNELS[level];
                let src = SourceSpec { channels, upsample: false };
                let spec = ConvSpec {
                    sources: vec![src, src],
                    out_channels: channels,
                    kernel: 1,
                    stride: 1,
                    pad: 0,
                    act: Act::None,
                };
                let name = format!("fusion.s{stride}");
                let conv = self.conv(&name, &name, None, spec, stride);
                FusionConv { stride, level, channels, conv }
            })
            .collect()
    }
}
