//! Max pool 3x3 s2 p1, nearest x2 upsample and global average pool on blocked
//! tensors: one vector is the 16 channels of a pixel, so none needs a shuffle.

use crate::simd::Simd16;
use crate::tensor::{View, ViewMut, BLOCK};
use crate::threads::ThreadPool;
use crate::KernelError;

pub(crate) struct PoolArgs {
    inp: *const f32,
    in_bs: usize,
    in_rs: usize,
    h_in: usize,
    w_in: usize,
    out: *mut f32,
    out_bs: usize,
    out_rs: usize,
    h_out: usize,
    w_out: usize,
    c: usize,
}
unsafe impl Sync for PoolArgs {}

fn args(i: &View<'_>, out: *mut f32, out_bs: usize, out_rs: usize, h_out: usize, w_out: usize) -> PoolArgs {
    let s = i.shape();
    PoolArgs {
        inp: unsafe { i.ptr().add(s.origin()) },
        in_bs: s.block_stride(),
        in_rs: s.row_stride(),
        h_in: s.h,
        w_in: s.w,
        out,
        out_bs,
        out_rs,
        h_out,
        w_out,
        c: s.c,
    }
}

/// Task = block * h_out + row.
#[inline(always)]
pub(crate) unsafe fn maxpool_task<S: Simd16>(a: &PoolArgs, t: usize) {
    let (cb, oh) = (t / a.h_out, t % a.h_out);
    let inp = a.inp.add(cb * a.in_bs);
    let out = a.out.add(cb * a.out_bs + oh * a.out_rs);
    let y0 = (2 * oh).saturating_sub(1);
    let y1 = (2 * oh + 2).min(a.h_in);
    for ow in 0..a.w_out {
        let x0 = (2 * ow).saturating_sub(1);
        let x1 = (2 * ow + 2).min(a.w_in);
        let mut m = S::splat(f32::NEG_INFINITY);
        for y in y0..y1 {
            for x in x0..x1 {
                m = S::max(m, S::load(inp.add(y * a.in_rs + x * BLOCK)));
            }
        }
        S::store(out.add(ow * BLOCK), m);
    }
}

#[inline(always)]
pub(crate) unsafe fn upsample_task<S: Simd16>(a: &PoolArgs, t: usize) {
    let (cb, oh) = (t / a.h_out, t % a.h_out);
    let inp = a.inp.add(cb * a.in_bs + (oh / 2) * a.in_rs);
    let out = a.out.add(cb * a.out_bs + oh * a.out_rs);
    for ow in 0..a.w_out {
        S::store(out.add(ow * BLOCK), S::load(inp.add((ow / 2) * BLOCK)));
    }
}

/// Task = block; writes `min(16, c - 16 cb)` means to the plain output vector.
#[inline(always)]
pub(crate) unsafe fn avgpool_task<S: Simd16>(a: &PoolArgs, cb: usize) {
    let inp = a.inp.add(cb * a.in_bs);
    let mut s = S::zero();
    for y in 0..a.h_in {
        for x in 0..a.w_in {
            s = S::add(s, S::load(inp.add(y * a.in_rs + x * BLOCK)));
        }
    }
    let m = S::to_array(S::mul(s, S::splat(1.0 / (a.h_in * a.w_in) as f32)));
    let n = (a.c - cb * BLOCK).min(BLOCK);
    std::ptr::copy_nonoverlapping(m.as_ptr(), a.out.add(cb * BLOCK), n);
}

impl crate::Kernels {
    /// Max pool 3x3, stride 2, pad 1 (padding never wins: it is -inf, not the zero border).
    pub fn maxpool3x3s2(&self, pool: &ThreadPool, input: View<'_>, out: ViewMut<'_>) -> Result<(), KernelError> {
        let (i, o) = (input.shape().blocked("the max pool's input")?, out.shape().blocked("the max pool's output")?);
        let want = ((i.h - 1) / 2 + 1, (i.w - 1) / 2 + 1);
        if i.c != o.c || (o.h, o.w) != want || i.h == 0 || i.w == 0 {
            return Err(KernelError::Shape(format!("maxpool 3x3 s2 p1 maps {i:?} to {want:?}, output is {o:?}")));
        }
        let a = args(&input, unsafe { out.ptr().add(o.origin()) }, o.block_stride(), o.row_stride(), o.h, o.w);
        let f = self.table().maxpool;
        pool.run(o.blocks() * o.h, &|t| unsafe { f(&a, t) });
        Ok(())
    }

    /// Nearest-neighbour x2 upsample.
    pub fn upsample2x(&self, pool: &ThreadPool, input: View<'_>, out: ViewMut<'_>) -> Result<(), KernelError> {
        let (i, o) = (input.shape().blocked("the upsample's input")?, out.shape().blocked("the upsample's output")?);
        if i.c != o.c || o.h != 2 * i.h || o.w != 2 * i.w {
            return Err(KernelError::Shape(format!("upsample x2 of {i:?} cannot write {o:?}")));
        }
        let a = args(&input, unsafe { out.ptr().add(o.origin()) }, o.block_stride(), o.row_stride(), o.h, o.w);
        let f = self.table().upsample;
        pool.run(o.blocks() * o.h, &|t| unsafe { f(&a, t) });
        Ok(())
    }

    /// Mean over all pixels, per channel, into `out[..c]`.
    pub fn global_avg_pool(&self, pool: &ThreadPool, input: View<'_>, out: &mut [f32]) -> Result<(), KernelError> {
        let i = input.shape().blocked("the average pool's input")?;
        if out.len() < i.c || i.h * i.w == 0 {
            return Err(KernelError::Shape(format!("global average pool of {i:?} into {} values", out.len())));
        }
        let a = args(&input, out.as_mut_ptr(), 0, 0, 1, 1);
        let f = self.table().avgpool;
        pool.run(i.blocks(), &|t| unsafe { f(&a, t) });
        Ok(())
    }
}
