//! The network of one view (encoder, decoder, heads: the topology's) as a plan built
//! once, with slots for both views: every activation a slot of an arena allocated at
//! load, slots of the same layout reused by liveness, shapes checked when the plan is
//! built. Running it allocates nothing.

use imagemanip_kernels::{Isa, KernelError, Kernels, Shape, Tensor, ThreadPool};
use imagemanip_weights::pack::{AFFORDANCE_HEAD, DEPTH_HEAD};
use imagemanip_weights::topology::{ConvId, Topology, ENCODER_CHANNELS};
use imagemanip_weights::{CheckedWeights, PackedModel};

/// One op of a profiled run: its name, its conv's algorithm, FLOPs as specified
/// (an upsampled source's 9 taps), and its time.
#[derive(Clone, Debug)]
pub struct ProfiledOp {
    pub label: String,
    pub algo: Option<imagemanip_kernels::ConvAlgo>,
    pub flops: f64,
    /// Its packed weights (each run reads them all once).
    pub weight_bytes: usize,
    pub seconds: f64,
}

/// The packed conv an op runs: a topology conv, or the skip sums of a split decoder
/// conv1 (by position in `PackedModel::skip_sums`).
#[derive(Clone, Copy, Debug)]
enum Packed {
    Net(ConvId),
    SkipSums(usize),
}

/// One step of the plan.
#[derive(Clone, Debug)]
enum Op {
    Conv {
        conv: Packed,
        inputs: Vec<usize>,
        residual: Option<usize>,
        out: usize,
    },
    MaxPool {
        input: usize,
        out: usize,
    },
    /// A decoder conv1's up taps (by position in `PackedModel::up_taps`): Z in `z`,
    /// then the gather over the skip's sums in `residual`.
    UpTaps {
        taps: usize,
        input: usize,
        z: usize,
        residual: usize,
        out: usize,
    },
}

/// Stages of the plan. View 1 runs Encoder, Decoder, Heads; view 2 runs Encoder2
/// into its own level slots (view 1's stay intact for fusion), then Decoder2 over
/// view 1's fine levels and view 2's (fused) coarse ones, then Affordance2: A2 alone,
/// since the decision needs D2 at one pixel (`depth2_at`; the map: `depth2_map`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    Encoder,
    Decoder,
    Heads,
    Encoder2,
    Decoder2,
    Affordance2,
}

/// The most activation memory a plan may take (33 MiB at 256x256; 1 GiB is about
/// 1440x1440).
pub const MAX_ARENA_BYTES: usize = 1 << 30;

pub struct TwoViewPlan {
    k: Kernels,
    pool: ThreadPool,
    model: PackedModel,
    /// Immutable once built; shared so that running an op can borrow the plan mutably.
    ops: std::sync::Arc<[(Stage, Op)]>,
    arena: Vec<Tensor>,
    input: usize,
    /// Slots of s2, s4, s8, s16, s32 after the encoder (still live when the plan ends).
    pub levels: [usize; 5],
    /// View 2's level slots (Encoder2).
    pub levels2: [usize; 5],
    features: usize,
    features2: usize,
    depth: Vec<f32>,
    affordance: Vec<f32>,
    hw: (usize, usize),
}

/// The `out.len()` channels of a blocked tensor at pixel (v, u), gathered once (the
/// scorer, actor and critic rows all take the same pixel's features).
pub fn features_at(t: &Tensor, v: usize, u: usize, out: &mut [f32]) {
    let view = t.view();
    for (ch, o) in out.iter_mut().enumerate() {
        *o = view.get(ch, v, u);
    }
}

/// Assigns slots: a value takes a free slot of its exact layout or a new one.
struct Slots {
    shapes: Vec<Shape>,
    free: Vec<bool>,
}

impl Slots {
    fn take(&mut self, s: Shape) -> usize {
        if let Some(i) = (0..self.shapes.len()).find(|&i| self.free[i] && self.shapes[i] == s) {
            self.free[i] = false;
            return i;
        }
        self.shapes.push(s);
        self.free.push(false);
        self.shapes.len() - 1
    }
    fn release(&mut self, i: usize) {
        self.free[i] = true;
    }
}

/// What keeps a plan from being made or run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error(transparent)]
    Weights(#[from] imagemanip_weights::WeightsError),
    #[error("input_hw {h}x{w}: the plan needs {mib} MiB of activations, more than the {max_mib} MiB allowed")]
    Arena { h: usize, w: usize, mib: usize, max_mib: usize },
    #[error("input has {values} values, the plan needs 3x{h}x{w}")]
    Input { values: usize, h: usize, w: usize },
}

type Sh<'a> = dyn Fn(usize, usize) -> Shape + 'a;

fn conv(st: Stage, conv: ConvId, inputs: Vec<usize>, residual: Option<usize>, out: usize) -> (Stage, Op) {
    (st, Op::Conv { conv: Packed::Net(conv), inputs, residual, out })
}

/// A slot for `id`'s output, at the size the topology states for it.
fn take_out(s: &mut Slots, net: &Topology, sh: &Sh<'_>, id: ConvId) -> usize {
    let c = net.conv(id);
    s.take(sh(c.spec.out_channels, c.out_stride))
}

/// ResNet-18's ops from the input slot; returns the slots of s2 .. s32 (kept).
fn encoder(
    s: &mut Slots,
    ops: &mut Vec<(Stage, Op)>,
    st: Stage,
    input: usize,
    net: &Topology,
    sh: &Sh<'_>,
) -> [usize; 5] {
    let s2 = take_out(s, net, sh, net.stem);
    ops.push(conv(st, net.stem, vec![input], None, s2));
    let mut y = s.take(sh(ENCODER_CHANNELS[0], 4));
    ops.push((st, Op::MaxPool { input: s2, out: y }));
    let mut levels = [s2, 0, 0, 0, 0];
    for (l, layer) in net.layers.iter().enumerate() {
        for block in layer {
            let t = take_out(s, net, sh, block.conv1);
            ops.push(conv(st, block.conv1, vec![y], None, t));
            let idn = match block.downsample {
                Some(ds) => {
                    let d = take_out(s, net, sh, ds);
                    ops.push(conv(st, ds, vec![y], None, d));
                    d
                }
                None => y,
            };
            let out = take_out(s, net, sh, block.conv2);
            ops.push(conv(st, block.conv2, vec![t], Some(idn), out));
            s.release(t);
            // The block's input dies here, unless it is a kept level (s4 .. s16).
            if idn != y {
                s.release(idn);
            }
            if !levels.contains(&y) {
                s.release(y);
            }
            y = out;
        }
        levels[l + 1] = y;
    }
    levels
}

/// The U-Net decoder over `levels`; returns the slot of the pixel features P. A
/// conv1 split by its skip's [`SkipSums`] reads them from `sums` (slots kept for the
/// plan's life), which the first decoder made fills.
fn decoder(
    s: &mut Slots,
    ops: &mut Vec<(Stage, Op)>,
    st: Stage,
    levels: [usize; 5],
    model: &PackedModel,
    sums: &mut [Option<usize>],
    sh: &Sh<'_>,
) -> usize {
    let net = &model.topology;
    let mut d = levels[4];
    for (i, block) in net.decoder.iter().enumerate() {
        let a = take_out(s, net, sh, block.conv1);
        let up_taps = model.up_taps.iter().position(|u| u.block == i);
        let split = model.skip_sums.iter().position(|k| k.block == i);
        match (up_taps, split, block.skip) {
            (Some(k), _, Some(l)) => {
                // The skip's sums, then the up taps of d with them as residual.
                let sums = take_out(s, net, sh, block.conv1);
                ops.push(conv(st, block.conv1, vec![levels[l]], None, sums));
                let low = s.shapes[d];
                let z = s.take(Shape::new(model.up_taps[k].taps.z_channels(), low.h, low.w, 0));
                ops.push((st, Op::UpTaps { taps: k, input: d, z, residual: sums, out: a }));
                s.release(sums);
                s.release(z);
            }
            (_, Some(k), Some(l)) => {
                let slot = *sums[k].get_or_insert_with(|| {
                    let slot = take_out(s, net, sh, block.conv1);
                    ops.push((
                        st,
                        Op::Conv { conv: Packed::SkipSums(k), inputs: vec![levels[l]], residual: None, out: slot },
                    ));
                    slot
                });
                ops.push(conv(st, block.conv1, vec![d], Some(slot), a));
            }
            _ => {
                let inputs = std::iter::once(d).chain(block.skip.map(|l| levels[l])).collect();
                ops.push(conv(st, block.conv1, inputs, None, a));
            }
        }
        if !levels.contains(&d) {
            s.release(d);
        }
        let b2 = take_out(s, net, sh, block.conv2);
        ops.push(conv(st, block.conv2, vec![a], None, b2));
        s.release(a);
        d = b2;
    }
    d
}

impl TwoViewPlan {
    pub fn new(w: &CheckedWeights, isa: Isa, threads: usize) -> Result<Self, PlanError> {
        let model = imagemanip_weights::pack::pack(w, isa)?;
        Self::from_packed(model, threads)
    }

    pub fn from_packed(model: PackedModel, threads: usize) -> Result<Self, PlanError> {
        let c = model.config.clone();
        let (h, wd) = (c.input_hw[0], c.input_hw[1]);
        let net = &model.topology;
        let mut s = Slots { shapes: Vec::new(), free: Vec::new() };
        let sh = |ch: usize, d: usize| Shape::new(ch, h / d, wd / d, 1);
        let mut ops = Vec::new();
        // The RGB input in the layout the stem is timed and benchmarked in (compact).
        let stem = &net.conv(net.stem).spec;
        let input = s.take(stem.source_shape(&stem.sources[0], h, wd, stem.pad));
        let levels = encoder(&mut s, &mut ops, Stage::Encoder, input, net, &sh);
        let mut sums = vec![None; model.skip_sums.len()];
        let features = decoder(&mut s, &mut ops, Stage::Decoder, levels, &model, &mut sums, &sh);
        // View 2 keeps view 1's levels alive: its encoder takes other slots.
        let levels2 = encoder(&mut s, &mut ops, Stage::Encoder2, input, net, &sh);
        s.release(features);
        let mut mixed = levels;
        for f in &net.fusion {
            mixed[f.level] = levels2[f.level];
        }
        let features2 = decoder(&mut s, &mut ops, Stage::Decoder2, mixed, &model, &mut sums, &sh);
        let d = features;
        // The arena is the plan's memory: bounded before it is allocated, so that a
        // config's input size cannot make a robot computer (and its 1 kHz arm process
        // beside it) run out of memory.
        let bytes: usize = s.shapes.iter().map(|sh| sh.len() * 4).sum();
        if bytes > MAX_ARENA_BYTES {
            return Err(PlanError::Arena { h, w: wd, mib: bytes >> 20, max_mib: MAX_ARENA_BYTES >> 20 });
        }
        let arena = s.shapes.iter().map(|&sh| Tensor::zeros(sh)).collect();
        let k = Kernels::new(model.isa);
        Ok(Self {
            k,
            pool: ThreadPool::new(threads),
            model,
            ops: ops.into(),
            arena,
            input,
            levels,
            levels2,
            features: d,
            features2,
            depth: vec![0.0; h * wd],
            affordance: vec![0.0; h * wd],
            hw: (h, wd),
        })
    }

    pub fn model(&self) -> &PackedModel {
        &self.model
    }
    pub fn kernels(&self) -> Kernels {
        self.k
    }
    pub fn pool(&self) -> &ThreadPool {
        &self.pool
    }

    /// Run `stage` timing every op, appended to `out` (which the caller sizes;
    /// profiling is not the hot path).
    pub fn run_stage_profiled(&mut self, stage: Stage, out: &mut Vec<ProfiledOp>) -> Result<(), KernelError> {
        if matches!(stage, Stage::Heads | Stage::Affordance2) {
            let t = std::time::Instant::now();
            self.run_stage(stage)?;
            let (h, w) = self.hw;
            let heads = &self.model.heads;
            let share = if stage == Stage::Heads { 1.0 } else { 1.0 / heads.heads() as f64 };
            let flops = 2.0 * (heads.macs_per_pixel() * h * w) as f64 * share;
            let seconds = t.elapsed().as_secs_f64();
            let weight_bytes = self.model.heads.packed_bytes();
            out.push(ProfiledOp {
                label: if stage == Stage::Heads { "heads (depth + affordance)" } else { "affordance head" }.into(),
                algo: None,
                flops,
                weight_bytes,
                seconds,
            });
            return Ok(());
        }
        let ops = self.ops.clone();
        for (_, op) in ops.iter().filter(|(st, _)| *st == stage) {
            let t = std::time::Instant::now();
            let (label, algo, flops, weight_bytes) = match op {
                Op::Conv { conv, out: o, .. } => {
                    let sh = self.arena[*o].shape();
                    let packed = self.packed(*conv);
                    let f = 2.0 * packed.spec().macs(sh.h, sh.w) as f64;
                    let (algo, bytes) = (packed.algo(), packed.packed_bytes());
                    self.run_op(op)?;
                    (self.label(*conv), Some(algo), f, bytes)
                }
                Op::MaxPool { .. } => {
                    self.run_op(op)?;
                    ("encoder.maxpool".to_string(), None, 0.0, 0)
                }
                Op::UpTaps { taps, out: o, .. } => {
                    let t = &self.model.up_taps[*taps];
                    let sh = self.arena[*o].shape();
                    // Counted as the fused upsample's 3x3 conv, for comparison.
                    let f = 2.0 * (9 * sh.h * sh.w * t.taps.taps().spec().in_channels() * sh.c) as f64;
                    let (algo, bytes) = (t.taps.taps().algo(), t.taps.packed_bytes());
                    let label = format!(
                        "{} up taps",
                        self.model.topology.conv(self.model.topology.decoder[t.block].conv1).name
                    );
                    self.run_op(op)?;
                    (label, Some(algo), f, bytes)
                }
            };
            out.push(ProfiledOp { label, algo, flops, weight_bytes, seconds: t.elapsed().as_secs_f64() });
        }
        Ok(())
    }

    fn packed(&self, conv: Packed) -> &imagemanip_kernels::PackedConv {
        match conv {
            Packed::Net(id) => self.model.conv(id),
            Packed::SkipSums(k) => &self.model.skip_sums[k].conv,
        }
    }

    /// An op's name in profiles: the topology's, the skip sums' named for their conv1.
    fn label(&self, conv: Packed) -> String {
        let net = &self.model.topology;
        match conv {
            Packed::Net(id) if self.model.up_taps.iter().any(|u| net.decoder[u.block].conv1 == id) => {
                format!("{} skip sums", net.conv(id).name)
            }
            Packed::Net(id) => net.conv(id).name.clone(),
            Packed::SkipSums(k) => {
                format!("{} skip sums", net.conv(net.decoder[self.model.skip_sums[k].block].conv1).name)
            }
        }
    }

    /// Bytes of all activation slots.
    pub fn arena_bytes(&self) -> usize {
        self.arena.iter().map(|t| t.shape().len() * 4).sum()
    }
    pub fn slots(&self) -> usize {
        self.arena.len()
    }
    pub fn packed_bytes(&self) -> usize {
        self.model.packed_bytes()
    }

    /// Move the input tensor out (an empty one stands in: no allocation), for a
    /// preprocessing step to write it while the pool is borrowed.
    pub fn take_input(&mut self) -> Tensor {
        taken(&mut self.arena[self.input])
    }
    pub fn put_input(&mut self, t: Tensor) {
        self.arena[self.input] = t;
    }

    /// Copy a normalised CHW input into the plan (no allocation).
    pub fn set_input(&mut self, chw: &[f32]) -> Result<(), PlanError> {
        let (h, w) = self.hw;
        if chw.len() != 3 * h * w {
            return Err(PlanError::Input { values: chw.len(), h, w });
        }
        let t = &mut self.arena[self.input];
        let s = t.shape();
        let d = t.data_mut();
        for c in 0..3 {
            for y in 0..h {
                for x in 0..w {
                    d[s.index(c, y, x)] = chw[(c * h + y) * w + x];
                }
            }
        }
        Ok(())
    }

    /// Run the ops of `stages` (all: encoder, decoder, heads in order).
    pub fn run_stage(&mut self, stage: Stage) -> Result<(), KernelError> {
        match stage {
            Stage::Heads => {
                let t = self.arena[self.features].view();
                let maps = &mut [&mut self.depth[..], &mut self.affordance[..]];
                return self.k.pixel_mlp(&self.pool, &self.model.heads, t, maps);
            }
            Stage::Affordance2 => {
                let t = self.arena[self.features2].view();
                return self.k.pixel_mlp_head(&self.pool, &self.model.heads, t, AFFORDANCE_HEAD, &mut self.affordance);
            }
            Stage::Encoder | Stage::Decoder | Stage::Encoder2 | Stage::Decoder2 => {}
        }
        let ops = self.ops.clone(); // a reference count, not an allocation
        for (st, op) in ops.iter() {
            if *st == stage {
                self.run_op(op)?;
            }
        }
        Ok(())
    }

    fn run_op(&mut self, op: &Op) -> Result<(), KernelError> {
        match op {
            Op::Conv { conv, inputs, residual, out } => {
                // Take the output out of the arena so that inputs can be borrowed.
                let mut o = taken(&mut self.arena[*out]);
                let r = {
                    let views: [_; 2] = [self.arena[inputs[0]].view(), self.arena[*inputs.last().unwrap()].view()];
                    let ins = &views[..inputs.len()];
                    let res = residual.map(|i| self.arena[i].view());
                    self.k.conv2d(&self.pool, self.packed(*conv), ins, res, o.view_mut())
                };
                self.arena[*out] = o;
                r
            }
            Op::MaxPool { input, out } => {
                let mut o = taken(&mut self.arena[*out]);
                let r = self.k.maxpool3x3s2(&self.pool, self.arena[*input].view(), o.view_mut());
                self.arena[*out] = o;
                r
            }
            Op::UpTaps { taps, input, z, residual, out } => {
                let (mut o, mut zt) = (taken(&mut self.arena[*out]), taken(&mut self.arena[*z]));
                let (i, r) = (self.arena[*input].view(), self.arena[*residual].view());
                let t = &self.model.up_taps[*taps].taps;
                let res = self.k.up_taps(&self.pool, t, i, zt.view_mut(), Some(r), o.view_mut());
                self.arena[*out] = o;
                self.arena[*z] = zt;
                res
            }
        }
    }

    pub fn forward(&mut self) -> Result<(), KernelError> {
        self.run_stage(Stage::Encoder)?;
        self.run_stage(Stage::Decoder)?;
        self.run_stage(Stage::Heads)
    }

    pub fn depth(&self) -> &[f32] {
        &self.depth
    }
    /// D2 over the map, into `out` (H x W), after Affordance2.
    pub fn depth2_map(&self, out: &mut [f32]) -> Result<(), KernelError> {
        let t = self.arena[self.features2].view();
        self.k.pixel_mlp_head(&self.pool, &self.model.heads, t, DEPTH_HEAD, out)
    }
    /// D2 at pixel (v, u) after Affordance2, bit for bit what `depth2_map` writes there.
    pub fn depth2_at(&self, v: usize, u: usize) -> Result<f32, KernelError> {
        let t = self.arena[self.features2].view();
        self.k.pixel_mlp_head_at(&self.model.heads, t, DEPTH_HEAD, (v, u))
    }
    /// The depth map in place: the "ground-truth depth" ablation writes a known map
    /// over the network's.
    pub fn depth_mut(&mut self) -> &mut [f32] {
        &mut self.depth
    }
    pub fn affordance(&self) -> &[f32] {
        &self.affordance
    }
    pub fn features(&self) -> &Tensor {
        &self.arena[self.features]
    }
    /// P2, after Decoder2.
    pub fn features2(&self) -> &Tensor {
        &self.arena[self.features2]
    }
    pub fn level2(&self, i: usize) -> &Tensor {
        &self.arena[self.levels2[i]]
    }
    pub fn level(&self, i: usize) -> &Tensor {
        &self.arena[self.levels[i]]
    }
    /// Move view 2's level i out of the plan (an empty tensor stands in: no
    /// allocation) so that it can be fused while view 1's levels and the weights are
    /// borrowed.
    pub fn take_level2(&mut self, i: usize) -> Tensor {
        taken(&mut self.arena[self.levels2[i]])
    }
    pub fn take_level(&mut self, i: usize) -> Tensor {
        taken(&mut self.arena[self.levels[i]])
    }
    pub fn put_level(&mut self, i: usize, t: Tensor) {
        self.arena[self.levels[i]] = t;
    }
    pub fn put_level2(&mut self, i: usize, t: Tensor) {
        self.arena[self.levels2[i]] = t;
    }
}

/// A slot's tensor moved out, an empty one standing in (no allocation), so that the
/// arena's other slots can be borrowed while it is written.
fn taken(slot: &mut Tensor) -> Tensor {
    std::mem::replace(slot, Tensor::zeros(Shape::new(0, 0, 0, 0)))
}
