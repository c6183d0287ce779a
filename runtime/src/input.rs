//! Camera frames to network input: u8 RGB of any size and row stride, resized to
//! `input_hw` bilinearly with pixel centres at integer + 0.5 (output centre i + 0.5
//! samples input (i + 0.5) * in / out, clamped to the edge; the oracle does the same),
//! scaled to [0, 1] and normalised with the config's mean and std. Intrinsics scale
//! with the resize. Allocation-free: the sample tables are built once per frame size.

use crate::geometry::Intrinsics;
use imagemanip_kernels::Tensor;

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

/// One output pixel into `px[..3]` (`px[3]`, the zero lane, stays 0): the rows'
/// samples blended across (weight `fx` of the second column), then down (`fy`), scaled
/// and offset; `taps` are (row, byte offset) of the top-left, top-right, bottom-left and
/// bottom-right pixels. The same operations in the same order on every path, so the
/// result is the same to the bit.
#[inline(always)]
fn bilinear(taps: [(&[u8], usize); 4], fx: f32, fy: f32, scale: [f32; 3], offset: [f32; 3], px: &mut [f32]) {
    assert!(px.len() >= 4, "a pixel of 3 channels and a zero lane");
    #[cfg(target_arch = "x86_64")]
    {
        // SSE2 (every x86-64 has it): a pixel's 3 channels in one 4-lane vector, the
        // 4th lane a byte past them times a scale and offset of 0: +0, as it was. One
        // byte widened at a time, the loop took about 1.5 times as long.
        use std::arch::x86_64::*;
        #[inline(always)]
        unsafe fn sample(row: &[u8], i: usize) -> __m128 {
            let z = _mm_setzero_si128();
            let b = _mm_cvtsi32_si128(rgbx(row, i) as i32);
            _mm_cvtepi32_ps(_mm_unpacklo_epi16(_mm_unpacklo_epi8(b, z), z))
        }
        #[inline(always)]
        unsafe fn lerp(a: __m128, b: __m128, t: __m128) -> __m128 {
            _mm_add_ps(a, _mm_mul_ps(t, _mm_sub_ps(b, a)))
        }
        // SAFETY: SSE2 is part of x86-64; every load is bounds-checked (`rgbx`).
        unsafe {
            let (fx, fy) = (_mm_set1_ps(fx), _mm_set1_ps(fy));
            let top = lerp(sample(taps[0].0, taps[0].1), sample(taps[1].0, taps[1].1), fx);
            let bottom = lerp(sample(taps[2].0, taps[2].1), sample(taps[3].0, taps[3].1), fx);
            let (sc, of) =
                (_mm_setr_ps(scale[0], scale[1], scale[2], 0.0), _mm_setr_ps(offset[0], offset[1], offset[2], 0.0));
            // SAFETY (the store): `px` holds 4 floats (asserted).
            _mm_storeu_ps(px.as_mut_ptr(), _mm_add_ps(_mm_mul_ps(lerp(top, bottom, fy), sc), of));
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let [p00, p01, p10, p11] = taps.map(|(row, i)| [row[i], row[i + 1], row[i + 2]]);
        for c in 0..3 {
            let lerp = |a: f32, b: f32, t: f32| a + t * (b - a);
            let (top, bottom) = (lerp(p00[c] as f32, p01[c] as f32, fx), lerp(p10[c] as f32, p11[c] as f32, fx));
            px[c] = lerp(top, bottom, fy) * scale[c] + offset[c];
        }
    }
}

/// The 4 bytes from `row[i]` as a little-endian u32 (R in the low byte), the 4th 0
/// where `row` ends after the pixel.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn rgbx(row: &[u8], i: usize) -> u32 {
    match row.get(i..i + 4) {
        Some(b) => u32::from_le_bytes([b[0], b[1], b[2], b[3]]),
        None => u32::from_le_bytes([row[i], row[i + 1], row[i + 2], 0]),
    }
}

/// Row `dst` of a compact input (4 floats a pixel) from rows `r0`, `r1` (weight `fy`
/// on `r1`), two pixels a vector: the same operations in the same order as
/// [`bilinear`], so the same floats. Returns the pixels written, from the left; the
/// rest (where a sample's fourth byte would pass the frame's end) go to `bilinear`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn row_avx2(
    (r0, r1): (&[u8], &[u8]),
    xs: &[Tap],
    fy: f32,
    (scale, offset): ([f32; 3], [f32; 3]),
    dst: &mut [f32],
) -> usize {
    use std::arch::x86_64::*;
    let n = xs.len().min(dst.len() / 4);
    let pair = |row: &[u8], a: usize, b: usize| {
        let word = |i: usize| std::ptr::read_unaligned(row.as_ptr().add(i) as *const i32);
        _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(_mm_set_epi32(0, 0, word(b), word(a))))
    };
    let lerp = |a: __m256, b: __m256, t: __m256| _mm256_add_ps(a, _mm256_mul_ps(t, _mm256_sub_ps(b, a)));
    let fy = _mm256_set1_ps(fy);
    let sc = _mm256_setr_ps(scale[0], scale[1], scale[2], 0.0, scale[0], scale[1], scale[2], 0.0);
    let of = _mm256_setr_ps(offset[0], offset[1], offset[2], 0.0, offset[0], offset[1], offset[2], 0.0);
    let end = r0.len().min(r1.len());
    let mut x = 0;
    // Taps grow with x: the pair's right sample is the furthest read.
    while x + 2 <= n && xs[x + 1].i1 + 4 <= end {
        let (a, b) = (xs[x], xs[x + 1]);
        let fx = _mm256_set_m128(_mm_set1_ps(b.f), _mm_set1_ps(a.f));
        let top = lerp(pair(r0, a.i0, b.i0), pair(r0, a.i1, b.i1), fx);
        let bottom = lerp(pair(r1, a.i0, b.i0), pair(r1, a.i1, b.i1), fx);
        _mm256_storeu_ps(dst.as_mut_ptr().add(4 * x), _mm256_add_ps(_mm256_mul_ps(lerp(top, bottom, fy), sc), of));
        x += 2;
    }
    x
}

#[cfg(target_arch = "x86_64")]
fn cpu_has_avx2() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
}
#[cfg(not(target_arch = "x86_64"))]
fn cpu_has_avx2() -> bool {
    false
}

pub struct Preprocess {
    hw: (usize, usize),
    /// Rows two pixels a vector ([`row_avx2`]), where the CPU has AVX2.
    avx2: bool,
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
            avx2: cpu_has_avx2(),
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

    /// Resize and normalise `f` straight into the network's input tensor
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
        // From the row's start on: a pixel's 4-byte read may take the next pixel's first.
        let row = |y: usize| &f.rgb[y * f.stride..];
        let avx2 = self.avx2 && shape.lanes == 4;
        pool.run(h, &|oy| {
            let (ty, out) = (ys[oy], &out);
            let (r0, r1) = (row(ty.i0), row(ty.i1));
            // The 3 channels share one pixel's lanes: pixel x's are at x * lanes + c.
            // SAFETY: row `oy` of the asserted input tensor, which only this task writes.
            let lanes = shape.lanes;
            let dst = unsafe { std::slice::from_raw_parts_mut(out.0.add(shape.index(0, oy, 0)), w * lanes) };
            let mut done = 0;
            #[cfg(target_arch = "x86_64")]
            if avx2 {
                // SAFETY: `avx2` only where the CPU has it (`Preprocess::new`); it reads
                // no sample byte past the rows' end.
                done = unsafe { row_avx2((r0, r1), xs, ty.f, (scale, offset), dst) };
            }
            let _ = avx2;
            for (px, tx) in dst.chunks_exact_mut(lanes).zip(xs).skip(done) {
                let taps = [(r0, tx.i0), (r0, tx.i1), (r1, tx.i0), (r1, tx.i1)];
                bilinear(taps, tx.f, ty.f, scale, offset, px);
            }
        });
        k.scaled(w as f64 / f.width as f64, h as f64 / f.height as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use imagemanip_kernels::{Shape, ThreadPool};

    /// Against the resize written out in f64: a frame with row padding, an odd size
    /// up and down, a frame whose last pixel ends the buffer (the 4-byte read's
    /// fallback), and the compact tensor's fourth lane left zero.
    #[test]
    fn the_resize_matches_the_plain_formula_and_keeps_the_zero_lane() {
        let pool = ThreadPool::new(2);
        let (mean, std) = ([0.485, 0.456, 0.406], [0.229, 0.224, 0.225]);
        for (fw, fh, stride, n) in [(37, 29, 37 * 3 + 5, 16), (7, 5, 21, 16), (64, 48, 192, 24)] {
            let rgb: Vec<u8> = (0..(fh - 1) * stride + 3 * fw).map(|i| (i * 97 % 251) as u8).collect();
            let f = Frame::new(&rgb, fw, fh, stride).unwrap();
            let k = Intrinsics { fx: 10.0, fy: 10.0, cx: 5.0, cy: 5.0 };
            let mut pre = Preprocess::new([n, n], mean, std);
            let mut t = Tensor::zeros(Shape::compact(3, n, n, 3).unwrap());
            pre.run(&f, &k, &pool, &mut t);
            let src =
                |o: usize, size: usize| ((o as f64 + 0.5) * size as f64 / n as f64 - 0.5).clamp(0.0, (size - 1) as f64);
            let s = t.shape();
            for y in 0..n {
                for x in 0..n {
                    let (sy, sx) = (src(y, fh), src(x, fw));
                    let (y0, x0) = (sy.floor() as usize, sx.floor() as usize);
                    let (y1, x1) = ((y0 + 1).min(fh - 1), (x0 + 1).min(fw - 1));
                    for c in 0..3 {
                        let p = |yy: usize, xx: usize| rgb[yy * stride + 3 * xx + c] as f64;
                        let (top, bottom) = (
                            p(y0, x0) + (sx - x0 as f64) * (p(y0, x1) - p(y0, x0)),
                            p(y1, x0) + (sx - x0 as f64) * (p(y1, x1) - p(y1, x0)),
                        );
                        let want = ((top + (sy - y0 as f64) * (bottom - top)) / 255.0 - mean[c] as f64) / std[c] as f64;
                        let got = t.data()[s.index(c, y, x)] as f64;
                        assert!((got - want).abs() < 1e-5, "{fw}x{fh} -> {n}: ({c}, {y}, {x}) = {got}, want {want}");
                    }
                    assert_eq!(t.data()[s.index(0, y, x) + 3].to_bits(), 0, "the fourth lane stays +0");
                }
            }
        }
    }

    /// The AVX2 rows against the SSE2 pixels, to the bit.
    #[test]
    fn the_avx2_rows_are_the_sse_rows_bit_for_bit() {
        let pool = ThreadPool::new(2);
        let (mean, std) = ([0.485, 0.456, 0.406], [0.229, 0.224, 0.225]);
        // Down, up and same size; odd widths; a frame that ends at its last pixel's
        // third byte (no fourth to read) and one with row padding.
        for (fw, fh, pad, n) in [(37, 29, 0, 16), (7, 5, 2, 17), (64, 48, 0, 24), (128, 128, 0, 128), (9, 9, 0, 31)] {
            let stride = 3 * fw + pad;
            let rgb: Vec<u8> = (0..(fh - 1) * stride + 3 * fw).map(|i| (i * 97 % 251) as u8).collect();
            let f = Frame::new(&rgb, fw, fh, stride).unwrap();
            let k = Intrinsics { fx: 10.0, fy: 10.0, cx: 5.0, cy: 5.0 };
            let out = |avx2: bool| {
                let mut pre = Preprocess::new([n, n + 3], mean, std);
                pre.avx2 = avx2;
                let mut t = Tensor::zeros(Shape::compact(3, n, n + 3, 3).unwrap());
                pre.run(&f, &k, &pool, &mut t);
                t.data().iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            };
            if cpu_has_avx2() {
                assert_eq!(out(true), out(false), "{fw}x{fh} (row padding {pad}) -> {n}x{}", n + 3);
            }
        }
    }
}
