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

/// Per output coordinate: the two input indices and the weight of the second.
#[derive(Clone, Copy, Debug, Default)]
struct Tap {
    i0: usize,
    i1: usize,
    f: f32,
}

fn taps(out: &mut Vec<Tap>, n_out: usize, n_in: usize) {
    out.clear();
    for i in 0..n_out {
        let src = ((i as f64 + 0.5) * (n_in as f64 / n_out as f64) - 0.5).clamp(0.0, (n_in - 1) as f64);
        let i0 = src.floor() as usize;
        out.push(Tap { i0, i1: (i0 + 1).min(n_in - 1), f: (src - i0 as f64) as f32 });
    }
}

pub struct Preprocess {
    hw: (usize, usize),
    mean: [f32; 3],
    inv_std: [f32; 3],
    src: (usize, usize),
    xs: Vec<Tap>,
    ys: Vec<Tap>,
}

impl Preprocess {
    pub fn new(hw: [usize; 2], mean: [f32; 3], std: [f32; 3]) -> Self {
        Self {
            hw: (hw[0], hw[1]),
            mean,
            inv_std: std.map(|s| 1.0 / s),
            src: (0, 0),
            xs: Vec::with_capacity(hw[1]),
            ys: Vec::with_capacity(hw[0]),
        }
    }

    /// Resize and normalise `f` straight into the network's blocked input tensor
    /// The network's input size [h, w].
    pub fn hw(&self) -> [usize; 2] {
        [self.hw.0, self.hw.1]
    }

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
            taps(&mut self.xs, w, f.width);
            taps(&mut self.ys, h, f.height);
            self.src = (f.height, f.width);
        }
        struct Out(*mut f32);
        // SAFETY: each task writes its own output row of each channel.
        unsafe impl Sync for Out {}
        let out = Out(out.data_mut().as_mut_ptr());
        let (xs, ys, mean, inv_std) = (&self.xs, &self.ys, self.mean, self.inv_std);
        let row = |y: usize| &f.rgb[y * f.stride..][..3 * f.width];
        pool.run(h, &|oy| {
            let (ty, out) = (ys[oy], &out);
            let (r0, r1) = (row(ty.i0), row(ty.i1));
            // The 3 channels share one channel block: pixel x's are at x * BLOCK + c.
            // SAFETY: row `oy` of the asserted input tensor, which only this task writes.
            let dst = unsafe { out.0.add(shape.index(0, oy, 0)) };
            for (ox, tx) in xs.iter().enumerate() {
                let (a, b) = (3 * tx.i0, 3 * tx.i1);
                for c in 0..3 {
                    let lerp = |r: &[u8]| r[a + c] as f32 * (1.0 - tx.f) + r[b + c] as f32 * tx.f;
                    let v = (lerp(r0) * (1.0 - ty.f) + lerp(r1) * ty.f) / 255.0;
                    unsafe { *dst.add(ox * BLOCK + c) = (v - mean[c]) * inv_std[c] };
                }
            }
        });
        k.scaled(w as f64 / f.width as f64, h as f64 / f.height as f64)
    }
}
