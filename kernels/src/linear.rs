//! Batched small GEMM for the policy MLPs: `Y[m x n] = act(X[m x k] W^T + b)`, with W
//! in PyTorch `Linear` layout [n][k], packed as 16-column panels [n/16][k][16].
//! Micro-kernel: 4 rows x 2 panels (8 accumulators). Single-threaded: the largest
//! call (100 proposals x 26 -> 128) is 0.3 M MAC, below any fork-join's worth.

use crate::simd::Simd16;
use crate::tensor::AlignedBuf;
use crate::{act, KernelError};

pub struct PackedLinear {
    k: usize,
    n: usize,
    panels: usize,
    w: AlignedBuf,
    b: AlignedBuf,
    act: u8,
    slope: f32,
}

/// Activation of a linear layer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LinearAct {
    Identity,
    Relu,
    Leaky(f32),
    Sigmoid,
}

impl PackedLinear {
    pub fn pack(
        in_features: usize,
        out_features: usize,
        w: &[f32],
        b: &[f32],
        act_: LinearAct,
    ) -> Result<Self, KernelError> {
        let (k, n) = (in_features, out_features);
        if k == 0 || n == 0 || w.len() != k * n || b.len() != n {
            return Err(KernelError::Spec(format!(
                "linear {k} -> {n}: weight has {} values (expected {}), bias {} (expected {n})",
                w.len(),
                k * n,
                b.len()
            )));
        }
        let panels = n.div_ceil(16);
        let mut pw = AlignedBuf::zeroed(panels * k * 16);
        let d = pw.as_mut_slice();
        for o in 0..n {
            for i in 0..k {
                d[((o / 16) * k + i) * 16 + o % 16] = w[o * k + i];
            }
        }
        let mut pb = AlignedBuf::zeroed(panels * 16);
        pb.as_mut_slice()[..n].copy_from_slice(b);
        let (code, slope) = match act_ {
            LinearAct::Identity => (0, 0.0),
            LinearAct::Relu => (act::RELU, 0.0),
            LinearAct::Leaky(s) => (act::LEAKY, s),
            LinearAct::Sigmoid => (act::SIGMOID, 0.0),
        };
        Ok(Self { k, n, panels, w: pw, b: pb, act: code, slope })
    }
    pub fn in_features(&self) -> usize {
        self.k
    }
    pub fn out_features(&self) -> usize {
        self.n
    }
}

/// A linear layer whose input rows are [shared; own], the first `shared` inputs the
/// same in every row of a call (a view's features beside each candidate's or
/// proposal's own): `W x + b = (W_s s + b) + W_o o`, the shared part's product once a
/// call and each row's own part after it. The FMAs are the whole layer's, in its order
/// (bias, shared inputs, own inputs), so the result is the whole layer's bit for bit.
pub struct SplitLinear {
    /// `W_s s + b`, no activation.
    shared: PackedLinear,
    /// `+ W_o o`, then the layer's activation (its packed bias unused).
    own: PackedLinear,
}

impl SplitLinear {
    /// PyTorch layout `w` [out][in], split after input `shared` (0 < shared < in).
    pub fn pack(
        in_features: usize,
        out_features: usize,
        shared: usize,
        w: &[f32],
        b: &[f32],
        act_: LinearAct,
    ) -> Result<Self, KernelError> {
        let (k, n) = (in_features, out_features);
        if shared == 0 || shared >= k || w.len() != k * n {
            return Err(KernelError::Spec(format!(
                "linear {k} -> {n} split after {shared} inputs: weight has {} values (expected {})",
                w.len(),
                k * n
            )));
        }
        let cols = |r: std::ops::Range<usize>| -> Vec<f32> {
            w.chunks_exact(k).flat_map(|row| &row[r.clone()]).copied().collect()
        };
        Ok(Self {
            shared: PackedLinear::pack(shared, n, &cols(0..shared), b, LinearAct::Identity)?,
            own: PackedLinear::pack(k - shared, n, &cols(shared..k), &vec![0.0; n], act_)?,
        })
    }
    pub fn in_features(&self) -> usize {
        self.shared.k + self.own.k
    }
    pub fn shared_features(&self) -> usize {
        self.shared.k
    }
    pub fn out_features(&self) -> usize {
        self.own.n
    }
}

pub(crate) struct LinearArgs {
    x: *const f32,
    ldx: usize,
    m: usize,
    y: *mut f32,
    ldy: usize,
    l: *const PackedLinear,
    /// The accumulators' start, `b_len` floats: the packed bias (padded to whole
    /// panels) or a split layer's shared part (`n` floats).
    b: *const f32,
    b_len: usize,
}

/// `MR` rows times `NP` panels of 16 outputs from panel `p`: the tile's sizes are
/// constants, so that its accumulators live in registers (with a run-time panel count
/// they were indexed, kept on the stack, and the actor's layers ran 4-5x slower).
#[inline(always)]
unsafe fn tile<S: Simd16, const MR: usize, const NP: usize>(a: &LinearArgs, l: &PackedLinear, r0: usize, p: usize) {
    let slope = S::splat(l.slope);
    let mut acc = [[S::zero(); NP]; MR];
    for q in 0..NP {
        let col = (p + q) * 16;
        let b = if col + 16 <= a.b_len {
            S::load(a.b.add(col))
        } else {
            let mut t = [0.0f32; 16];
            std::ptr::copy_nonoverlapping(a.b.add(col), t.as_mut_ptr(), a.b_len - col);
            S::load(t.as_ptr())
        };
        for r in acc.iter_mut() {
            r[q] = b;
        }
    }
    let w0 = l.w.as_slice().as_ptr().add(p * l.k * 16);
    for i in 0..l.k {
        let mut wv = [S::zero(); NP];
        for (q, w) in wv.iter_mut().enumerate() {
            *w = S::load(w0.add((q * l.k + i) * 16));
        }
        for (r, accr) in acc.iter_mut().enumerate() {
            let x = S::bcast(a.x.add((r0 + r) * a.ldx + i));
            for q in 0..NP {
                accr[q] = S::fma(x, wv[q], accr[q]);
            }
        }
    }
    for (r, accr) in acc.iter().enumerate() {
        for (q, &v) in accr.iter().enumerate() {
            let v = act::apply::<S>(v, l.act, slope);
            let col = (p + q) * 16;
            let n = (l.n - col).min(16);
            let dst = a.y.add((r0 + r) * a.ldy + col);
            if n == 16 {
                S::store(dst, v);
            } else {
                let t = S::to_array(v);
                std::ptr::copy_nonoverlapping(t.as_ptr(), dst, n);
            }
        }
    }
}

/// `MR` rows from `r0`, every panel: two at a time, then the odd one.
#[inline(always)]
unsafe fn rows<S: Simd16, const MR: usize>(a: &LinearArgs, l: &PackedLinear, r0: usize) {
    let mut p = 0;
    while p + 2 <= l.panels {
        tile::<S, MR, 2>(a, l, r0, p);
        p += 2;
    }
    if p < l.panels {
        tile::<S, MR, 1>(a, l, r0, p);
    }
}

#[inline(always)]
pub(crate) unsafe fn linear<S: Simd16>(a: &LinearArgs) {
    let l = &*a.l;
    let mut r = 0;
    while r + 4 <= a.m {
        rows::<S, 4>(a, l, r);
        r += 4;
    }
    while r < a.m {
        rows::<S, 1>(a, l, r);
        r += 1;
    }
}

impl crate::Kernels {
    /// `y[r] = act(W x[r] + b)` for `m` rows; rows of x are `ldx` apart, of y `ldy`.
    pub fn linear(
        &self,
        l: &PackedLinear,
        x: &[f32],
        ldx: usize,
        m: usize,
        y: &mut [f32],
        ldy: usize,
    ) -> Result<(), KernelError> {
        self.rows(l, (x, ldx), m, (y, ldy), l.b.as_slice())
    }

    /// `y[r] = act(W x[r] + init)` for `m` rows, `init` the accumulators' start (the
    /// packed bias, or a split layer's shared part): the row extents checked here.
    fn rows(
        &self,
        l: &PackedLinear,
        (x, ldx): (&[f32], usize),
        m: usize,
        (y, ldy): (&mut [f32], usize),
        init: &[f32],
    ) -> Result<(), KernelError> {
        let fits = |len: usize, ld: usize, w: usize| m == 0 || (ld >= w && len >= (m - 1) * ld + w);
        if !fits(x.len(), ldx, l.k) || !fits(y.len(), ldy, l.n) || init.len() < l.n {
            return Err(KernelError::Shape(format!(
                "linear {} -> {} over {m} rows: x has {} values (ld {ldx}), y has {} (ld {ldy}), the start {}",
                l.k,
                l.n,
                x.len(),
                y.len(),
                init.len()
            )));
        }
        let (b, b_len) = (init.as_ptr(), init.len());
        let a = LinearArgs { x: x.as_ptr(), ldx, m, y: y.as_mut_ptr(), ldy, l, b, b_len };
        unsafe { (self.table().linear)(&a) };
        Ok(())
    }

    /// `y[r] = act(W [s; o[r]] + b)` for `m` rows of own inputs `o` (rows `ldo` apart)
    /// beside the shared inputs `s`; `scratch` (the layer's outputs) takes the shared
    /// part. Bit for bit the whole layer's [`linear`](Self::linear) on the joined rows.
    #[allow(clippy::too_many_arguments)]
    pub fn split_linear(
        &self,
        l: &SplitLinear,
        s: &[f32],
        o: &[f32],
        ldo: usize,
        m: usize,
        scratch: &mut [f32],
        y: &mut [f32],
        ldy: usize,
    ) -> Result<(), KernelError> {
        let n = l.out_features();
        if s.len() != l.shared.k || scratch.len() != n {
            return Err(KernelError::Shape(format!(
                "split linear: {} shared inputs and {} scratch values, expected {} and {n}",
                s.len(),
                scratch.len(),
                l.shared.k
            )));
        }
        self.linear(&l.shared, s, s.len(), 1, scratch, n)?;
        self.rows(&l.own, (o, ldo), m, (y, ldy), scratch)
    }
}
