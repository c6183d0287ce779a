//! Fused 1x1 pixel-MLP heads: F -> hidden (bias, leaky ReLU) -> 1 (bias, output
//! activation), for one or two heads sharing the input, in one pass over the pixels.
//!
//! Vectorised over 16 pixels of a row: each channel of those pixels is transposed into
//! one vector once, then every hidden unit is an FMA chain with broadcast weights,
//! so the hidden layer never leaves registers and the final 64 -> 1 reduction costs
//! no horizontal sum (ONNX Runtime runs that 64 -> 1 conv at about 4 GFLOP/s).

use crate::simd::{math, Simd16};
use crate::tensor::{AlignedBuf, View, BLOCK};
use crate::threads::ThreadPool;
use crate::{act, KernelError};

/// Largest input feature width the head supports.
pub const MAX_HEAD_IN: usize = 64;
const MAX_HEADS: usize = 2;
/// Hidden units are padded to a multiple of this (zero output weights add nothing);
/// the units past the last full step run this many at a time.
const HIDDEN_ALIGN: usize = 2;
/// Largest `Simd16::HEAD_HIDDEN_STEP`.
const MAX_STEP: usize = 8;
const _: () = assert!(crate::tensor::BLOCK == 16, "load_columns transposes 16 x 16 blocks");

/// Output activation of a head.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HeadAct {
    Identity,
    Sigmoid,
    Softplus,
}

impl HeadAct {
    fn code(self) -> u8 {
        match self {
            HeadAct::Identity => 0,
            HeadAct::Sigmoid => act::SIGMOID,
            HeadAct::Softplus => act::SOFTPLUS,
        }
    }
}

/// One head's weights in PyTorch layout: `w1` [hidden][F] (a 1x1 conv), `w2` [hidden].
#[derive(Clone, Debug)]
pub struct HeadWeights<'a> {
    pub w1: &'a [f32],
    pub b1: &'a [f32],
    pub w2: &'a [f32],
    pub b2: f32,
    pub act: HeadAct,
}

pub struct PackedPixelMlp {
    f_in: usize,
    hidden: usize,
    n_heads: usize,
    slope: f32,
    /// `w1` channel-major, [head][F][hidden]: a step's broadcasts for one channel are
    /// adjacent.
    w1t: AlignedBuf,
    b1: AlignedBuf,
    w2: AlignedBuf,
    b2: [f32; MAX_HEADS],
    acts: [u8; MAX_HEADS],
}

impl PackedPixelMlp {
    pub fn pack(f_in: usize, hidden: usize, slope: f32, heads: &[HeadWeights<'_>]) -> Result<Self, KernelError> {
        let bad = |m: String| Err(KernelError::Spec(m));
        if f_in == 0 || f_in > MAX_HEAD_IN || hidden == 0 {
            return bad(format!("pixel head F={f_in} hidden={hidden} (F must be 1..={MAX_HEAD_IN})"));
        }
        if heads.is_empty() || heads.len() > MAX_HEADS {
            return bad(format!("1..={MAX_HEADS} heads per pass, got {}", heads.len()));
        }
        if !(0.0..=1.0).contains(&slope) {
            return bad(format!("leaky slope {slope} outside [0, 1]"));
        }
        let hp = hidden.div_ceil(HIDDEN_ALIGN) * HIDDEN_ALIGN;
        let (mut w1t, mut b1, mut w2) = (
            AlignedBuf::zeroed(heads.len() * hp * f_in),
            AlignedBuf::zeroed(heads.len() * hp),
            AlignedBuf::zeroed(heads.len() * hp),
        );
        let (mut b2, mut acts) = ([0.0; MAX_HEADS], [0; MAX_HEADS]);
        for (h, hw) in heads.iter().enumerate() {
            if hw.w1.len() != hidden * f_in || hw.b1.len() != hidden || hw.w2.len() != hidden {
                return bad(format!(
                    "head {h}: w1 {} b1 {} w2 {} values, expected {} {hidden} {hidden}",
                    hw.w1.len(),
                    hw.b1.len(),
                    hw.w2.len(),
                    hidden * f_in
                ));
            }
            let w1t = &mut w1t.as_mut_slice()[h * hp * f_in..][..hp * f_in];
            for (k, row) in hw.w1.chunks_exact(f_in).enumerate() {
                for (c, &v) in row.iter().enumerate() {
                    w1t[c * hp + k] = v;
                }
            }
            b1.as_mut_slice()[h * hp..][..hidden].copy_from_slice(hw.b1);
            w2.as_mut_slice()[h * hp..][..hidden].copy_from_slice(hw.w2);
            b2[h] = hw.b2;
            acts[h] = hw.act.code();
        }
        Ok(Self { f_in, hidden: hp, n_heads: heads.len(), slope, w1t, b1, w2, b2, acts })
    }
    pub fn heads(&self) -> usize {
        self.n_heads
    }
    /// Multiply-accumulates per pixel, all heads.
    pub fn macs_per_pixel(&self) -> usize {
        self.n_heads * self.hidden * (self.f_in + 1)
    }
    /// Bytes of packed weights and biases.
    pub fn packed_bytes(&self) -> usize {
        (self.w1t.len() + self.b1.len() + self.w2.len()) * 4
    }
}

pub(crate) struct MlpArgs {
    inp: *const f32,
    bs: usize,
    rs: usize,
    m: *const PackedPixelMlp,
    /// The heads run, `heads[0]..heads[1]`.
    heads: [usize; 2],
    /// The columns run, `cols[0]..cols[1]`; `cols[0]` is a multiple of 16, so the
    /// groups of 16 pixels are the whole row's.
    cols: [usize; 2],
    /// Head h's output of pixel (y, x) is at `outs[h] + y * out_rs + x - cols[0]`.
    outs: [*mut f32; MAX_HEADS],
    out_rs: usize,
}
unsafe impl Sync for MlpArgs {}

/// Task = one row of the image.
#[inline(always)]
pub(crate) unsafe fn pixel_mlp_row<S: Simd16>(a: &MlpArgs, y: usize) {
    let m = &*a.m;
    let slope = S::splat(m.slope);
    let mut x = [S::zero(); MAX_HEAD_IN];
    let mut x0 = a.cols[0];
    while x0 < a.cols[1] {
        let n = (a.cols[1] - x0).min(16);
        load_pixels::<S>(a, y, x0, n, &mut x);
        for h in a.heads[0]..a.heads[1] {
            let v = head::<S>(m, h, &x, slope);
            let dst = a.outs[h].add(y * a.out_rs + x0 - a.cols[0]);
            if n == 16 {
                S::store(dst, v);
            } else {
                let t = S::to_array(v);
                std::ptr::copy_nonoverlapping(t.as_ptr(), dst, n);
            }
        }
        x0 += n;
    }
}

/// Pixels `x0..x0 + n` of row `y`, one vector per input channel.
#[inline(always)]
unsafe fn load_pixels<S: Simd16>(a: &MlpArgs, y: usize, x0: usize, n: usize, x: &mut [S::V; MAX_HEAD_IN]) {
    let f = (*a.m).f_in;
    for (b, cols) in x.chunks_exact_mut(BLOCK).take(f.div_ceil(BLOCK)).enumerate() {
        let p = a.inp.add(b * a.bs + y * a.rs + x0 * BLOCK);
        if n == 16 {
            S::load_columns(p, cols.try_into().expect("BLOCK is 16"));
            continue;
        }
        for (c, xc) in cols.iter_mut().enumerate().take(f - b * BLOCK) {
            let mut t = [0.0f32; 16];
            for (i, v) in t.iter_mut().enumerate().take(n) {
                *v = *p.add(i * BLOCK + c);
            }
            *xc = S::load(t.as_ptr());
        }
    }
}

/// Head `h` on the 16 pixels of `x`: `act(b2 + sum_k w2[k] leaky(b1[k] + w1[k] . x))`,
/// the hidden units `S::HEAD_HIDDEN_STEP` at a time (the rest in fours and pairs).
#[inline(always)]
unsafe fn head<S: Simd16>(m: &PackedPixelMlp, h: usize, x: &[S::V; MAX_HEAD_IN], slope: S::V) -> S::V {
    let w = HiddenWeights {
        w1t: m.w1t.as_slice().as_ptr().add(h * m.hidden * m.f_in),
        b1: m.b1.as_slice().as_ptr().add(h * m.hidden),
        w2: m.w2.as_slice().as_ptr().add(h * m.hidden),
        f: m.f_in,
        hidden: m.hidden,
    };
    let step = S::HEAD_HIDDEN_STEP;
    let mut out = S::splat(m.b2[h]);
    let mut k0 = 0;
    while k0 + step <= m.hidden {
        out = hidden_units::<S>(&w, x, k0, step, slope, out);
        k0 += step;
    }
    // The rest in as few steps as possible: n units make n independent FMA chains.
    for n in [4, HIDDEN_ALIGN] {
        while n < step && k0 + n <= m.hidden {
            out = hidden_units::<S>(&w, x, k0, n, slope, out);
            k0 += n;
        }
    }
    act::apply::<S>(out, m.acts[h], slope)
}

struct HiddenWeights {
    w1t: *const f32,
    b1: *const f32,
    w2: *const f32,
    f: usize,
    hidden: usize,
}

/// `out + sum_k w2[k] leaky(b1[k] + w1[k] . x)` over hidden units `k0..k0 + n`: `n`
/// FMA chains (a constant where inlined), which stay in registers.
#[inline(always)]
unsafe fn hidden_units<S: Simd16>(
    w: &HiddenWeights,
    x: &[S::V; MAX_HEAD_IN],
    k0: usize,
    n: usize,
    slope: S::V,
    mut out: S::V,
) -> S::V {
    let mut hid = [S::zero(); MAX_STEP];
    for (kk, acc) in hid.iter_mut().enumerate().take(n) {
        *acc = S::bcast(w.b1.add(k0 + kk));
    }
    let mut w1 = w.w1t.add(k0);
    for xc in &x[..w.f] {
        for (kk, acc) in hid.iter_mut().enumerate().take(n) {
            *acc = S::fma(S::bcast(w1.add(kk)), *xc, *acc);
        }
        w1 = w1.add(w.hidden);
    }
    for (kk, acc) in hid.iter().enumerate().take(n) {
        out = S::fma(S::bcast(w.w2.add(k0 + kk)), math::leaky::<S>(*acc, slope), out);
    }
    out
}

impl crate::Kernels {
    /// Run the heads over every pixel of `input` (F channels); head h writes the plain
    /// row-major H x W map `outs[h]`. No allocation; scratch: none.
    pub fn pixel_mlp(
        &self,
        pool: &ThreadPool,
        mlp: &PackedPixelMlp,
        input: View<'_>,
        outs: &mut [&mut [f32]],
    ) -> Result<(), KernelError> {
        let s = checked_input(mlp, input)?;
        if outs.len() != mlp.n_heads || outs.iter().any(|o| o.len() != s.h * s.w) {
            return Err(KernelError::Shape(format!("pixel head needs {} maps of {}x{}", mlp.n_heads, s.h, s.w)));
        }
        let mut ptrs = [std::ptr::null_mut(); MAX_HEADS];
        for (p, o) in ptrs.iter_mut().zip(outs.iter_mut()) {
            *p = o.as_mut_ptr();
        }
        let a = args(mlp, input, &s, [0, mlp.n_heads], [0, s.w], ptrs, s.w);
        let f = self.table().pixel_mlp;
        pool.run(s.h, &|y| unsafe { f(&a, y) });
        Ok(())
    }

    /// Head `head` alone over every pixel, into the H x W map `out`: the values
    /// `pixel_mlp` writes, bit for bit (the same code on the same groups of pixels).
    pub fn pixel_mlp_head(
        &self,
        pool: &ThreadPool,
        mlp: &PackedPixelMlp,
        input: View<'_>,
        head: usize,
        out: &mut [f32],
    ) -> Result<(), KernelError> {
        let s = checked_input(mlp, input)?;
        checked_head(mlp, head)?;
        if out.len() != s.h * s.w {
            return Err(KernelError::Shape(format!("pixel head {head} needs a map of {}x{}", s.h, s.w)));
        }
        let mut ptrs = [std::ptr::null_mut(); MAX_HEADS];
        ptrs[head] = out.as_mut_ptr();
        let a = args(mlp, input, &s, [head, head + 1], [0, s.w], ptrs, s.w);
        let f = self.table().pixel_mlp;
        pool.run(s.h, &|y| unsafe { f(&a, y) });
        Ok(())
    }

    /// Head `head` at pixel (y, x) alone, on this thread: the value `pixel_mlp` writes
    /// there, bit for bit (it runs that pixel's group of 16 of the row).
    pub fn pixel_mlp_head_at(
        &self,
        mlp: &PackedPixelMlp,
        input: View<'_>,
        head: usize,
        (y, x): (usize, usize),
    ) -> Result<f32, KernelError> {
        let s = checked_input(mlp, input)?;
        checked_head(mlp, head)?;
        if y >= s.h || x >= s.w {
            return Err(KernelError::Shape(format!("pixel ({y}, {x}) outside the {}x{} input", s.h, s.w)));
        }
        let mut group = [0.0f32; 16];
        let c0 = x / 16 * 16;
        let mut ptrs = [std::ptr::null_mut(); MAX_HEADS];
        ptrs[head] = group.as_mut_ptr();
        let a = args(mlp, input, &s, [head, head + 1], [c0, (c0 + 16).min(s.w)], ptrs, 0);
        unsafe { (self.table().pixel_mlp)(&a, y) };
        Ok(group[x - c0])
    }
}

fn checked_input(mlp: &PackedPixelMlp, input: View<'_>) -> Result<crate::tensor::Shape, KernelError> {
    let s = input.shape().blocked("the pixel heads' input")?;
    if s.c != mlp.f_in {
        return Err(KernelError::Shape(format!("pixel head expects {} channels, input has {}", mlp.f_in, s.c)));
    }
    Ok(s)
}

fn checked_head(mlp: &PackedPixelMlp, head: usize) -> Result<(), KernelError> {
    if head >= mlp.n_heads {
        return Err(KernelError::Shape(format!("pixel head {head} of {} packed", mlp.n_heads)));
    }
    Ok(())
}

fn args(
    m: &PackedPixelMlp,
    input: View<'_>,
    s: &crate::tensor::Shape,
    heads: [usize; 2],
    cols: [usize; 2],
    outs: [*mut f32; MAX_HEADS],
    out_rs: usize,
) -> MlpArgs {
    MlpArgs {
        inp: unsafe { input.ptr().add(s.origin()) },
        bs: s.block_stride(),
        rs: s.row_stride(),
        m,
        heads,
        cols,
        outs,
        out_rs,
    }
}
