//! Camera frames to network input: u8 RGB of any size and row stride, resized to
//! `input_hw` bilinearly with pixel centres at integer + 0.5 (output centre i + 0.5
//! samples input (i + 0.5) * in / out, clamped to the edge; the oracle does the same),
//! scaled to [0, 1] and normalised with the config's mean and std. Intrinsics scale
//! with the resize. Allocation-free: the sample tables are built once per frame size.

use crate::geometry::Intrinsics;
use imagemanip_kernels::{Tensor, BLOCK};

/// Pixels that cannot be the frame they are said to be.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("frame of {len} bytes cannot be {width}x{height} RGB with stride {stride}")]
pub struct FrameError {
    pub len: usize,
    pub width: usize,
    pub height: usize,
    pub stride: usize,
}

/// A borrowed u8 RGB frame.
#[derive(Clone, Copy, Debug)]
pub struct Frame<'a> {
    pub rgb: &'a [u8],
    pub width: usize,
    pub height: usize,
    /// Bytes from one row to the next (at least 3 * width).
    pub stride: usize,
}

impl<'a> Frame<'a> {
    pub fn new(rgb: &'a [u8], width: usize, height: usize, stride: usize) -> Result<Self, FrameError> {
        if width == 0 || height == 0 || stride < 3 * width || rgb.len() < (height - 1) * stride + 3 * width {
            return Err(FrameError { len: rgb.len(), width, height, stride });
        }
        Ok(Self { rgb, width, height, stride })
    }

    /// The pixels without the row padding (3 * width bytes a row).
    pub fn packed_rgb(&self) -> Vec<u8> {
        (0..self.height).flat_map(|y| &self.rgb[y * self.stride..y * self.stride + 3 * self.width]).copied().collect()
    }
}

/// Per output coordinate: the two input indices (for columns, the byte offsets of
/// their pixels) and the weight of the second.
#[derive(Clone, Copy, Debug, Default)]
struct Tap {
    i0: usize,
    i1: usize,
    f: f32,
}

fn taps(out: &mut Vec<Tap>, n_out: usize, n_in: usize, step: usize) {
    out.clear();
    for i in 0..n_out {
        let src = ((i as f64 + 0.5) * (n_in as f64 / n_out as f64) - 0.5).clamp(0.0, (n_in - 1) as f64);
        let i0 = src.floor() as usize;
        out.push(Tap { i0: step * i0, i1: step * (i0 + 1).min(n_in - 1), f: (src - i0 as f64) as f32 });
    }
}

pub struct Preprocess {
    hw: (usize, usize),
    /// (x / 255 - mean) / std as x * scale + offset, per channel.
    scale: [f32; 3],
    offset: [f32; 3],
    src: (usize, usize),
    xs: Vec<Tap>,
    ys: Vec<Tap>,
}

impl Preprocess {
    pub fn new(hw: [usize; 2], mean: [f32; 3], std: [f32; 3]) -> Self {
        Self {
            hw: (hw[0], hw[1]),
            scale: std.map(|s| 1.0 / (255.0 * s)),
            offset: [0, 1, 2].map(|c| -mean[c] / std[c]),
            src: (0, 0),
            xs: Vec::with_capacity(hw[1]),
            ys: Vec::with_capacity(hw[0]),
        }
    }

    /// The network's input size [h, w].
    pub fn hw(&self) -> [usize; 2] {
        [self.hw.0, self.hw.1]
    }

    /// Resize and normalise `f` straight into the network's blocked input tensor
    /// `out` (3 x input_hw), rows spread over `pool`; returns the intrinsics for the
    /// network's size. (Tables are rebuilt only when the frame size changes; they were
    /// sized for the network's size, so that allocates nothing.)
    pub fn run(
        &mut self,
        f: &Frame<'_>,
        k: &Intrinsics,
        pool: &imagemanip_kernels::ThreadPool,
        out: &mut Tensor,
    ) -> Intrinsics {
        let (h, w) = self.hw;
        let shape = out.shape();
        assert_eq!((shape.c, shape.h, shape.w), (3, h, w), "the plan's input tensor");
        if self.src != (f.height, f.width) {
            taps(&mut self.xs, w, f.width, 3);
            taps(&mut self.ys, h, f.height, 1);
            self.src = (f.height, f.width);
        }
        struct Out(*mut f32);
        // SAFETY: each task writes its own output row of each channel.
        unsafe impl Sync for Out {}
        let out = Out(out.data_mut().as_mut_ptr());
        let (xs, ys, scale, offset) = (&self.xs, &self.ys, self.scale, self.offset);
        let row = |y: usize| &f.rgb[y * f.stride..][..3 * f.width];
        pool.run(h, &|oy| {
            let (ty, out) = (ys[oy], &out);
            let (r0, r1) = (row(ty.i0), row(ty.i1));
            // The 3 channels share one channel block: pixel x's are at x * BLOCK + c.
            // SAFETY: row `oy` of the asserted input tensor, which only this task writes.
            let dst = unsafe { std::slice::from_raw_parts_mut(out.0.add(shape.index(0, oy, 0)), w * BLOCK) };
            for (px, tx) in dst.chunks_exact_mut(BLOCK).zip(xs) {
                let (p00, p01) = (&r0[tx.i0..tx.i0 + 3], &r0[tx.i1..tx.i1 + 3]);
                let (p10, p11) = (&r1[tx.i0..tx.i0 + 3], &r1[tx.i1..tx.i1 + 3]);
                for c in 0..3 {
                    let lerp = |a: u8, b: u8| a as f32 + tx.f * (b as f32 - a as f32);
                    let (top, bottom) = (lerp(p00[c], p01[c]), lerp(p10[c], p11[c]));
                    px[c] = (top + ty.f * (bottom - top)) * scale[c] + offset[c];
                }
            }
        });
        k.scaled(w as f64 / f.width as f64, h as f64 / f.height as f64)
    }
}
