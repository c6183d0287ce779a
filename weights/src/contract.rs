//! Every tensor of imagemanip-v1, by its PyTorch `state_dict` name and shape, as
//! the spec fixes them from the configuration.

use crate::config::Config;

/// What a tensor is for (drives folding and packing).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    ConvWeight,
    /// BatchNorm weight, bias, running_mean, running_var.
    BatchNorm,
    Weight,
    Bias,
}

#[derive(Clone, Debug, PartialEq)]
pub struct TensorSpec {
    pub name: String,
    pub shape: Vec<usize>,
    pub role: Role,
}

/// BatchNorm's buffer that PyTorch saves and inference ignores.
pub const IGNORED_SUFFIX: &str = ".num_batches_tracked";
pub const BN_PARTS: [&str; 4] = ["weight", "bias", "running_mean", "running_var"];

/// Encoder channels per level (s2, s4, s8, s16, s32).
pub const ENCODER_CHANNELS: [usize; 5] = [64, 64, 128, 256, 512];

struct Out(Vec<TensorSpec>);

impl Out {
    fn conv(&mut self, name: &str, oc: usize, ic: usize, k: usize) {
        self.0.push(TensorSpec { name: format!("{name}.weight"), shape: vec![oc, ic, k, k], role: Role::ConvWeight });
    }
    fn bn(&mut self, name: &str, c: usize) {
        for p in BN_PARTS {
            self.0.push(TensorSpec { name: format!("{name}.{p}"), shape: vec![c], role: Role::BatchNorm });
        }
    }
    fn linear(&mut self, name: &str, out: usize, inp: usize) {
        self.0.push(TensorSpec { name: format!("{name}.weight"), shape: vec![out, inp], role: Role::Weight });
        self.0.push(TensorSpec { name: format!("{name}.bias"), shape: vec![out], role: Role::Bias });
    }
    fn conv1x1_bias(&mut self, name: &str, out: usize, inp: usize) {
        self.0.push(TensorSpec { name: format!("{name}.weight"), shape: vec![out, inp, 1, 1], role: Role::ConvWeight });
        self.0.push(TensorSpec { name: format!("{name}.bias"), shape: vec![out], role: Role::Bias });
    }
}

/// Index of the encoder level of stride `s` (2, 4, 8, 16, 32 -> 0 .. 4) in
/// [`ENCODER_CHANNELS`] and in the runtime's level lists.
pub fn level_of_stride(s: usize) -> usize {
    s.trailing_zeros() as usize - 1
}

/// The decoder block i's input channels: upsampled input, then the skip.
pub fn decoder_inputs(c: &Config, i: usize) -> (usize, usize) {
    let up = if i == 0 { ENCODER_CHANNELS[4] } else { c.decoder_channels[i - 1] };
    let skip = [ENCODER_CHANNELS[3], ENCODER_CHANNELS[2], ENCODER_CHANNELS[1], ENCODER_CHANNELS[0], 0][i];
    (up, skip)
}

/// Every expected tensor, in a stable order.
pub fn expected(c: &Config) -> Vec<TensorSpec> {
    let mut o = Out(Vec::new());
    o.conv("encoder.conv1", 64, 3, 7);
    o.bn("encoder.bn1", 64);
    let mut cin = 64;
    for (l, &ch) in [64, 128, 256, 512].iter().enumerate() {
        for b in 0..2 {
            let p = format!("encoder.layer{}.{b}", l + 1);
            let inp = if b == 0 { cin } else { ch };
            o.conv(&format!("{p}.conv1"), ch, inp, 3);
            o.bn(&format!("{p}.bn1"), ch);
            o.conv(&format!("{p}.conv2"), ch, ch, 3);
            o.bn(&format!("{p}.bn2"), ch);
            if b == 0 && l > 0 {
                o.conv(&format!("{p}.downsample.0"), ch, inp, 1);
                o.bn(&format!("{p}.downsample.1"), ch);
            }
        }
        cin = ch;
    }
    for i in 0..5 {
        let (up, skip) = decoder_inputs(c, i);
        let w = c.decoder_channels[i];
        let p = format!("decoder.blocks.{i}");
        o.conv(&format!("{p}.conv1.0"), w, up + skip, 3);
        o.bn(&format!("{p}.conv1.1"), w);
        o.conv(&format!("{p}.conv2.0"), w, w, 3);
        o.bn(&format!("{p}.conv2.1"), w);
    }
    let f = c.feature_dim();
    for head in ["depth_head", "affordance_head"] {
        o.conv1x1_bias(&format!("{head}.0"), c.head_hidden, f);
        o.conv1x1_bias(&format!("{head}.2"), 1, c.head_hidden);
    }
    let ph = c.policy_hidden;
    o.linear("view_scorer.0", ph, ENCODER_CHANNELS[4] + f + 8);
    o.linear("view_scorer.2", ph / 2, ph);
    o.linear("view_scorer.4", 1, ph / 2);
    for &s in &c.fusion_strides {
        let ch = ENCODER_CHANNELS[level_of_stride(s)];
        o.conv1x1_bias(&format!("fusion.s{s}"), ch, 2 * ch);
    }
    o.linear("actor.0", ph, f + c.z_dim);
    o.linear("actor.2", 6, ph);
    o.linear("critic.0", ph, f + 6);
    o.linear("critic.2", 1, ph);
    o.0
}

/// Parameter count of a configuration.
pub fn parameter_count(c: &Config) -> usize {
    expected(c).iter().map(|t| t.shape.iter().product::<usize>()).sum()
}
