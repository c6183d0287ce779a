//! Naive reference implementations: plain loops over PyTorch's CHW layout,
//! accumulating in f64. They share no code with the kernels (no blocking, no packing,
//! no fused upsample: the upsample is materialised, the concat is a copy), so a test
//! that compares the two compares independent computations.
//!
//! Each conv/linear returns, next to the result, the sum of |terms| per output: the
//! bound the f32 kernels' rounding error is measured against (see the test suite).

use crate::Act;

/// `n` deterministic test values in [-1, 1) from `seed` (xorshift64): the inputs and
/// weights the kernel tests feed both sides.
pub fn data(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// A CHW image.
#[derive(Clone, Debug)]
pub struct Chw {
    pub c: usize,
    pub h: usize,
    pub w: usize,
    pub data: Vec<f32>,
}

impl Chw {
    pub fn at(&self, c: usize, y: usize, x: usize) -> f32 {
        self.data[(c * self.h + y) * self.w + x]
    }
}

pub fn upsample2x(x: &Chw) -> Chw {
    let (h, w) = (2 * x.h, 2 * x.w);
    let mut data = vec![0.0; x.c * h * w];
    for c in 0..x.c {
        for y in 0..h {
            for xx in 0..w {
                data[(c * h + y) * w + xx] = x.at(c, y / 2, xx / 2);
            }
        }
    }
    Chw { c: x.c, h, w, data }
}

pub fn concat(xs: &[Chw]) -> Chw {
    let (h, w) = (xs[0].h, xs[0].w);
    assert!(xs.iter().all(|x| x.h == h && x.w == w), "concat of different sizes");
    Chw { c: xs.iter().map(|x| x.c).sum(), h, w, data: xs.iter().flat_map(|x| x.data.iter().copied()).collect() }
}

fn activate(v: f64, act: Act) -> f64 {
    match act {
        Act::None => v,
        Act::Relu => v.max(0.0),
        Act::Leaky(s) => {
            if v >= 0.0 {
                v
            } else {
                v * s as f64
            }
        }
    }
}

/// `act(conv(x) + bias + residual)`, weights OIHW. Returns (output, sum of |terms|).
#[allow(clippy::too_many_arguments)]
pub fn conv2d(
    x: &Chw,
    weight: &[f32],
    bias: Option<&[f32]>,
    oc: usize,
    k: usize,
    stride: usize,
    pad: usize,
    residual: Option<&Chw>,
    act: Act,
) -> (Chw, Vec<f64>) {
    let oh = (x.h + 2 * pad - k) / stride + 1;
    let ow = (x.w + 2 * pad - k) / stride + 1;
    let mut out = vec![0.0f32; oc * oh * ow];
    let mut mag = vec![0.0f64; oc * oh * ow];
    for o in 0..oc {
        for y in 0..oh {
            for xx in 0..ow {
                let mut s = bias.map_or(0.0, |b| b[o] as f64);
                let mut m = s.abs();
                for i in 0..x.c {
                    for kh in 0..k {
                        for kw in 0..k {
                            let iy = (y * stride + kh) as isize - pad as isize;
                            let ix = (xx * stride + kw) as isize - pad as isize;
                            if iy < 0 || ix < 0 || iy >= x.h as isize || ix >= x.w as isize {
                                continue;
                            }
                            let t = weight[((o * x.c + i) * k + kh) * k + kw] as f64
                                * x.at(i, iy as usize, ix as usize) as f64;
                            s += t;
                            m += t.abs();
                        }
                    }
                }
                let idx = (o * oh + y) * ow + xx;
                if let Some(r) = residual {
                    let rv = r.data[idx] as f64;
                    s += rv;
                    m += rv.abs();
                }
                out[idx] = activate(s, act) as f32;
                mag[idx] = m;
            }
        }
    }
    (Chw { c: oc, h: oh, w: ow, data: out }, mag)
}

pub fn maxpool3x3s2(x: &Chw) -> Chw {
    let (oh, ow) = ((x.h - 1) / 2 + 1, (x.w - 1) / 2 + 1);
    let mut data = vec![0.0; x.c * oh * ow];
    for c in 0..x.c {
        for y in 0..oh {
            for xx in 0..ow {
                let mut m = f32::NEG_INFINITY;
                for dy in 0..3 {
                    for dx in 0..3 {
                        let iy = (2 * y + dy) as isize - 1;
                        let ix = (2 * xx + dx) as isize - 1;
                        if iy >= 0 && ix >= 0 && (iy as usize) < x.h && (ix as usize) < x.w {
                            m = m.max(x.at(c, iy as usize, ix as usize));
                        }
                    }
                }
                data[(c * oh + y) * ow + xx] = m;
            }
        }
    }
    Chw { c: x.c, h: oh, w: ow, data }
}

pub fn global_avg_pool(x: &Chw) -> Vec<f32> {
    (0..x.c)
        .map(|c| {
            let s: f64 = x.data[c * x.h * x.w..(c + 1) * x.h * x.w].iter().map(|&v| v as f64).sum();
            (s / (x.h * x.w) as f64) as f32
        })
        .collect()
}

pub fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

pub fn softplus(x: f64) -> f64 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

pub fn leaky(x: f64, slope: f64) -> f64 {
    if x >= 0.0 {
        x
    } else {
        slope * x
    }
}

/// One pixel head: `out_act(w2 . leaky(W1 x + b1) + b2)`; returns (value, pre-activation
/// magnitude bound).
pub fn pixel_head(x: &[f32], w1: &[f32], b1: &[f32], w2: &[f32], b2: f32, slope: f32) -> (f64, f64) {
    let f = x.len();
    let mut y = b2 as f64;
    let mut m = y.abs();
    for k in 0..b1.len() {
        let mut h = b1[k] as f64;
        let mut hm = h.abs();
        for c in 0..f {
            let t = w1[k * f + c] as f64 * x[c] as f64;
            h += t;
            hm += t.abs();
        }
        y += w2[k] as f64 * leaky(h, slope as f64);
        m += (w2[k] as f64).abs() * hm;
    }
    (y, m)
}

/// `Y = X W^T + b` for PyTorch `Linear` weights [n][k]; returns (Y, |terms| sums).
pub fn linear(x: &[f32], m: usize, k: usize, w: &[f32], b: &[f32]) -> (Vec<f64>, Vec<f64>) {
    let n = b.len();
    let mut y = vec![0.0; m * n];
    let mut mag = vec![0.0; m * n];
    for r in 0..m {
        for o in 0..n {
            let mut s = b[o] as f64;
            let mut a = s.abs();
            for i in 0..k {
                let t = w[o * k + i] as f64 * x[r * k + i] as f64;
                s += t;
                a += t.abs();
            }
            y[r * n + o] = s;
            mag[r * n + o] = a;
        }
    }
    (y, mag)
}
