//! Element-wise activations on plain f32 slices (vectorised exp/log from `simd::math`).

use crate::simd::{math, Simd16};

pub(crate) const SIGMOID: u8 = 10;
pub(crate) const SOFTPLUS: u8 = 11;
pub(crate) const LEAKY: u8 = 12;
pub(crate) const RELU: u8 = 13;

#[inline(always)]
pub(crate) fn apply<S: Simd16>(v: S::V, kind: u8, slope: S::V) -> S::V {
    match kind {
        SIGMOID => math::sigmoid::<S>(v),
        SOFTPLUS => math::softplus::<S>(v),
        LEAKY => math::leaky::<S>(v, slope),
        RELU => S::max(v, S::zero()),
        _ => v,
    }
}

#[inline(always)]
pub(crate) unsafe fn act_slice<S: Simd16>(p: *mut f32, n: usize, kind: u8, slope: f32) {
    let sl = S::splat(slope);
    let mut i = 0;
    while i + 16 <= n {
        S::store(p.add(i), apply::<S>(S::load(p.add(i)), kind, sl));
        i += 16;
    }
    if i < n {
        let mut t = [0.0f32; 16];
        std::ptr::copy_nonoverlapping(p.add(i), t.as_mut_ptr(), n - i);
        S::store(t.as_mut_ptr(), apply::<S>(S::load(t.as_ptr()), kind, sl));
        std::ptr::copy_nonoverlapping(t.as_ptr(), p.add(i), n - i);
    }
}

impl crate::Kernels {
    pub fn sigmoid(&self, x: &mut [f32]) {
        unsafe { (self.table().act)(x.as_mut_ptr(), x.len(), SIGMOID, 0.0) }
    }
    pub fn softplus(&self, x: &mut [f32]) {
        unsafe { (self.table().act)(x.as_mut_ptr(), x.len(), SOFTPLUS, 0.0) }
    }
    pub fn leaky_relu(&self, x: &mut [f32], slope: f32) {
        unsafe { (self.table().act)(x.as_mut_ptr(), x.len(), LEAKY, slope) }
    }
    pub fn relu(&self, x: &mut [f32]) {
        unsafe { (self.table().act)(x.as_mut_ptr(), x.len(), RELU, 0.0) }
    }
}
