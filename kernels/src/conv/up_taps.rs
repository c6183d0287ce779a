//! A 3x3 pad-1 conv of a nearest x2 upsampled source, computed at the source's
//! resolution: the 9 taps' 1x1 convs of the low-resolution input as one conv with 9 C
//! outputs, Z (`up_taps_weights`), then per output pixel the sum of the 9 taps' Z at
//! the source pixels the upsample maps them to, with the epilogue (`gather_task`).
//!
//! Y[oy, ox] = sum over (ky, kx) of W[ky, kx] U[oy + ky - 1, ox + kx - 1] with
//! U[r, c] = x[r / 2, c / 2], so each tap's product W[ky, kx] x[i, j] is computed once
//! per source pixel and read by the 4 output pixels that see it. That is 9 products
//! per source pixel, 2.25 per output pixel and input channel, against the fused
//! upsample's 4 (it sums the taps that meet one source pixel, for each of the 4 output
//! parities), and the weights are the stored 9 taps (exact in f16 where the file's
//! are) instead of 16 sums of taps: for the deep decoder blocks, whose few pixels
//! wait on their weights, 3.6x fewer bytes to read and 1.8x fewer multiplies.

use super::kernel::OutArgs;
use super::{ConvAlgo, ConvSpec, PackedConv};
use crate::simd::Simd16;
use crate::tensor::{AlignedBuf, View, ViewMut, BLOCK};
use crate::threads::ThreadPool;
use crate::{Act, Isa, KernelError};

/// The taps' 1x1 weights [k * cp + o][i] (k = ky * 3 + kx; cp = `oc` rounded up to a
/// channel block, the padding channels zero) of OIHW 3x3 `weights` [oc][ic][3][3].
pub fn up_taps_weights(weights: &[f32], oc: usize, ic: usize) -> Vec<f32> {
    let cp = oc.div_ceil(BLOCK) * BLOCK;
    let mut w = vec![0.0; 9 * cp * ic];
    for k in 0..9 {
        for o in 0..oc {
            for i in 0..ic {
                w[(k * cp + o) * ic + i] = weights[(o * ic + i) * 9 + k];
            }
        }
    }
    w
}

/// An upsampled source's 3x3 conv packed as its taps' 1x1 conv and the epilogue the
/// gather applies: bias, the scale of f16 weights, the activation.
pub struct PackedUpTaps {
    taps: PackedConv,
    out_channels: usize,
    bias: AlignedBuf,
    scale: Option<AlignedBuf>,
    act: Act,
}

impl PackedUpTaps {
    /// OIHW 3x3 `weights` of `up_channels` -> `out_channels`; in f16 (each value must be
    /// one) with `scale` applied by the epilogue where `f16`, else f32 with any scale
    /// folded in.
    pub fn pack(
        isa: Isa,
        (up_channels, out_channels): (usize, usize),
        weights: &[f32],
        (scale, bias): (Option<&[f32]>, &[f32]),
        act: Act,
        f16: bool,
    ) -> Result<Self, KernelError> {
        if weights.len() != out_channels * up_channels * 9 || bias.len() != out_channels {
            return Err(KernelError::Spec(format!(
                "up taps of {up_channels} -> {out_channels}: {} weights, {} biases",
                weights.len(),
                bias.len()
            )));
        }
        if let Some(s) = scale.filter(|s| s.len() != out_channels) {
            return Err(KernelError::Spec(format!("up taps scale has {} values, expected {out_channels}", s.len())));
        }
        if scale.is_some() && !f16 {
            return Err(KernelError::Spec("only f16 up taps take a scale (fold it into f32 weights)".into()));
        }
        let cp = out_channels.div_ceil(BLOCK) * BLOCK;
        let spec = ConvSpec::new(up_channels, 9 * cp, 1, 1, 0, Act::None);
        let w = up_taps_weights(weights, out_channels, up_channels);
        let taps = if f16 {
            PackedConv::pack_f16(isa, &spec, &w, None, None, None)?
        } else {
            PackedConv::pack_with(isa, &spec, &w, None, None, ConvAlgo::Direct)?
        };
        let (bias, scale) = (super::padded(bias, cp), scale.map(|s| super::padded(s, cp)));
        Ok(Self { taps, out_channels, bias, scale, act })
    }

    /// The taps' 1x1 conv (its output is Z, 9 channel groups of the output's width).
    pub fn taps(&self) -> &PackedConv {
        &self.taps
    }

    pub fn out_channels(&self) -> usize {
        self.out_channels
    }

    /// Z's channels for this conv.
    pub fn z_channels(&self) -> usize {
        self.taps.spec().out_channels
    }

    pub fn weights_in_f16(&self) -> bool {
        self.taps.algo() == ConvAlgo::DirectF16
    }

    /// Bytes of packed weights, bias and scale.
    pub fn packed_bytes(&self) -> usize {
        self.taps.packed_bytes() + (self.bias.len() + self.scale.as_ref().map_or(0, |s| s.len())) * 4
    }
}

pub(crate) struct GatherArgs {
    /// Interior pixel (0, 0) of Z's block 0, and Z's strides and (source) size.
    z: *const f32,
    z_bs: usize,
    z_rs: usize,
    zh: usize,
    zw: usize,
    /// Channel blocks of one tap's group in Z.
    tap_blocks: usize,
    o: OutArgs,
}

// SAFETY: read by the pool's threads while `up_taps`' caller holds the borrows; tasks
// write disjoint output rows.
unsafe impl Sync for GatherArgs {}

/// Task = output block * output rows + row.
#[inline(always)]
pub(crate) unsafe fn gather_task<S: Simd16>(a: &GatherArgs, t: usize) {
    let o = &a.o;
    let (ob, oy) = (t / o.oh, t % o.oh);
    let (bias, slope) = (S::load(o.bias.add(ob * BLOCK)), S::splat(o.slope));
    // The source rows the taps of this output row read: (oy + ky - 1) / 2 where in range.
    let row = |ky: usize| (oy + ky).checked_sub(1).filter(|&r| r < 2 * a.zh).map(|r| r / 2);
    for ox in 0..o.ow {
        let mut acc = S::zero();
        for ky in 0..3 {
            let Some(r) = row(ky) else { continue };
            for kx in 0..3 {
                let Some(c) = (ox + kx).checked_sub(1).filter(|&c| c < 2 * a.zw) else { continue };
                let zb = (ky * 3 + kx) * a.tap_blocks + ob;
                acc = S::add(acc, S::load(a.z.add(zb * a.z_bs + r * a.z_rs + (c / 2) * BLOCK)));
            }
        }
        o.finish::<S>(acc, bias, slope, ob, oy, ox);
    }
}

impl crate::Kernels {
    /// `out = act(conv3x3(upsample2x(input)) + bias [+ residual])` through `t`'s taps:
    /// their 1x1 conv of `input` into `z` (`t.z_channels()` at `input`'s size), then the
    /// gather. `out` is twice `input`'s size. No allocation.
    pub fn up_taps(
        &self,
        pool: &ThreadPool,
        t: &PackedUpTaps,
        input: View<'_>,
        mut z: ViewMut<'_>,
        residual: Option<View<'_>>,
        out: ViewMut<'_>,
    ) -> Result<(), KernelError> {
        let is = input.shape().blocked("the up taps' input")?;
        let (zs, os) = (z.shape().blocked("the up taps' Z")?, out.shape().blocked("the up taps' output")?);
        if (zs.c, zs.h, zs.w) != (t.z_channels(), is.h, is.w) {
            return Err(KernelError::Shape(format!(
                "up taps of {is:?} need Z of {} channels there, got {zs:?}",
                t.z_channels()
            )));
        }
        if (os.c, os.h, os.w) != (t.out_channels, 2 * is.h, 2 * is.w) {
            return Err(KernelError::Shape(format!(
                "up taps of {is:?} make {} channels at twice its size, output is {os:?}",
                t.out_channels
            )));
        }
        let res = super::residual_args(residual.as_ref(), &os)?;
        self.conv2d(pool, &t.taps, &[input], None, z.reborrow())?;
        let a = GatherArgs {
            // SAFETY: as above, for Z.
            z: unsafe { z.ptr().add(zs.origin()) },
            z_bs: zs.block_stride(),
            z_rs: zs.row_stride(),
            zh: zs.h,
            zw: zs.w,
            tap_blocks: zs.c / 9 / BLOCK,
            o: super::epilogue(&out, (&t.bias, t.scale.as_ref()), t.act, res),
        };
        let f = self.table().up_gather;
        // SAFETY: every view was checked above; tasks write disjoint (block, row) pieces.
        pool.run(os.blocks() * os.h, &|task| unsafe { f(&a, task) });
        Ok(())
    }
}
