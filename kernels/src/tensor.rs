//! Activation layout: blocked NCHW16c with a zero border.
//!
//! A tensor of C channels is stored as `ceil(C/16)` channel blocks; each block is an
//! `(h + 2 pad) x (w + 2 pad)` image of 16-float pixels. The border of `pad` pixels is
//! zero and kernels never write it, so convolutions read their padding from memory
//! without a branch. Channels past C in the last block are zero too (kernels keep
//! them zero: packed weights and biases are zero there).
//!
//! Why blocked: the 16 channels of one pixel are one AVX-512 register, every conv
//! weight load is one aligned vector, and a U-Net concatenation is just a list of
//! sources (or a channel-block sub-range of a larger buffer), so it costs no copy.
//!
//! The one exception is the network's RGB input, stored compact ([`Shape::compact`]:
//! 4 floats a pixel), since 13 of a block's 16 floats would be zeros.

use crate::KernelError;
use std::alloc::{alloc_zeroed, dealloc, Layout as AllocLayout};
use std::marker::PhantomData;
use std::ptr::NonNull;

/// Channels per block: one 512-bit vector of f32.
pub const BLOCK: usize = 16;

/// The x86-64 huge page: weight buffers at least this large start on one and ask for
/// transparent huge pages ([`AlignedBuf::zeroed_for_weights`]).
const HUGE_PAGE: usize = 2 << 20;

/// Advice only: where transparent huge pages are off (`never`) or the platform has
/// none, the buffer simply stays on small pages.
fn advise_huge_pages(p: *mut u8, bytes: usize) {
    #[cfg(target_os = "linux")]
    // SAFETY: `p..p + bytes` is one live allocation of ours; madvise changes no data.
    unsafe {
        libc::madvise(p as *mut libc::c_void, bytes, libc::MADV_HUGEPAGE);
    }
    #[cfg(not(target_os = "linux"))]
    let _ = (p, bytes);
}

/// An f32 buffer aligned to at least 64 bytes, zero-initialised (allocated once, at load).
pub struct AlignedBuf {
    ptr: NonNull<f32>,
    len: usize,
    align: usize,
}

unsafe impl Send for AlignedBuf {}
unsafe impl Sync for AlignedBuf {}

impl AlignedBuf {
    pub fn zeroed(len: usize) -> Self {
        Self::alloc(len, 64)
    }

    /// As [`zeroed`](Self::zeroed), for weights that kernels stream from memory: from
    /// 2 MiB up, on transparent huge pages where the system grants them. The deep
    /// layers stream megabytes of weights per call, and on 4 KiB pages paid a TLB miss
    /// every 4 KiB (a view at 128x128 on Zen 2: 6-8% longer on 1 thread, 5-11% on 2;
    /// docs/PERFORMANCE.md). Activations stay on small pages: on huge ones the decoder
    /// at 256x256 measured no faster (1-3% slower in alternated runs).
    pub fn zeroed_for_weights(len: usize) -> Self {
        Self::alloc(len, if len * 4 >= HUGE_PAGE { HUGE_PAGE } else { 64 })
    }

    fn alloc(len: usize, align: usize) -> Self {
        if len == 0 {
            return Self { ptr: NonNull::dangling(), len: 0, align };
        }
        let layout = Self::layout(len, align);
        if align < HUGE_PAGE {
            // SAFETY: non-zero size.
            let p = unsafe { alloc_zeroed(layout) } as *mut f32;
            let ptr = NonNull::new(p).unwrap_or_else(|| std::alloc::handle_alloc_error(layout));
            return Self { ptr, len, align };
        }
        // SAFETY: non-zero size.
        let p = unsafe { std::alloc::alloc(layout) };
        let ptr = NonNull::new(p as *mut f32).unwrap_or_else(|| std::alloc::handle_alloc_error(layout));
        advise_huge_pages(p, layout.size());
        // SAFETY: `p` holds `layout.size()` bytes. Zeroing after the advice is the first
        // touch, so the kernel can fault the range in as huge pages.
        unsafe { std::ptr::write_bytes(p, 0, layout.size()) };
        Self { ptr, len, align }
    }

    pub fn from_slice(s: &[f32]) -> Self {
        let mut b = Self::zeroed(s.len());
        b.as_mut_slice().copy_from_slice(s);
        b
    }
    fn layout(len: usize, align: usize) -> AllocLayout {
        AllocLayout::from_size_align(len * 4, align).expect("buffer size overflows isize")
    }
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn as_slice(&self) -> &[f32] {
        // SAFETY: ptr is valid for len initialised f32 (or dangling with len 0).
        unsafe { std::slice::from_raw_parts(self.ptr.as_ptr(), self.len) }
    }
    pub fn as_mut_slice(&mut self) -> &mut [f32] {
        unsafe { std::slice::from_raw_parts_mut(self.ptr.as_ptr(), self.len) }
    }
    /// The buffer as f16 values, two to an f32 slot (weights packed in f16).
    pub(crate) fn as_mut_f16(&mut self) -> &mut [crate::simd::F16] {
        // SAFETY: F16 is a u16: any bits are a value, and the alignment divides 64.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.as_ptr() as *mut crate::simd::F16, 2 * self.len) }
    }
}

impl Drop for AlignedBuf {
    fn drop(&mut self) {
        if self.len > 0 {
            unsafe { dealloc(self.ptr.as_ptr() as *mut u8, Self::layout(self.len, self.align)) }
        }
    }
}

impl std::fmt::Debug for AlignedBuf {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "AlignedBuf({} f32)", self.len)
    }
}

/// Shape of a blocked activation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shape {
    pub c: usize,
    pub h: usize,
    pub w: usize,
    pub pad: usize,
    /// Floats per pixel of one channel block: [`BLOCK`], or [`COMPACT_LANES`] for a
    /// [`compact`](Self::compact) tensor.
    pub lanes: usize,
}

/// Floats per pixel of a compact tensor ([`Shape::compact`]).
pub const COMPACT_LANES: usize = 4;

impl Shape {
    pub const fn new(c: usize, h: usize, w: usize, pad: usize) -> Self {
        Self { c, h, w, pad, lanes: BLOCK }
    }
    /// At most 4 channels stored 4 floats a pixel: the network's RGB input, which the
    /// stem conv reads (as a block it would be 13 zeros of every 16 floats, written by
    /// the preprocessing and read by the stem: 4 MiB a view at 256x256 against 1).
    /// Only stride-2 direct convs read it; every other kernel refuses it.
    pub fn compact(c: usize, h: usize, w: usize, pad: usize) -> Result<Self, KernelError> {
        if c == 0 || c > COMPACT_LANES {
            return Err(KernelError::Shape(format!("a compact tensor holds 1 to {COMPACT_LANES} channels, not {c}")));
        }
        Ok(Self { c, h, w, pad, lanes: COMPACT_LANES })
    }
    /// This shape if it is blocked (16 floats a pixel), else an error naming `what`.
    pub fn blocked(self, what: &str) -> Result<Self, KernelError> {
        if self.lanes != BLOCK {
            return Err(KernelError::Shape(format!(
                "{what} is compact ({} floats a pixel); this kernel reads and writes blocks of {BLOCK}",
                self.lanes
            )));
        }
        Ok(self)
    }
    pub const fn blocks(&self) -> usize {
        self.c.div_ceil(self.lanes)
    }
    /// Floats per padded row of one block.
    pub const fn row_stride(&self) -> usize {
        (self.w + 2 * self.pad) * self.lanes
    }
    /// Floats per channel block.
    pub const fn block_stride(&self) -> usize {
        (self.h + 2 * self.pad) * self.row_stride()
    }
    /// Floats the whole tensor occupies.
    pub const fn len(&self) -> usize {
        self.blocks() * self.block_stride()
    }
    pub const fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Offset of interior pixel (0, 0) of block 0.
    pub const fn origin(&self) -> usize {
        self.pad * self.row_stride() + self.pad * self.lanes
    }
    /// Offset of channel `c` at interior pixel (y, x).
    pub const fn index(&self, c: usize, y: usize, x: usize) -> usize {
        (c / self.lanes) * self.block_stride()
            + (y + self.pad) * self.row_stride()
            + (x + self.pad) * self.lanes
            + c % self.lanes
    }
}

/// An owned blocked tensor.
#[derive(Debug)]
pub struct Tensor {
    shape: Shape,
    buf: AlignedBuf,
}

impl Tensor {
    pub fn zeros(shape: Shape) -> Self {
        Self { shape, buf: AlignedBuf::zeroed(shape.len()) }
    }
    /// From a plain CHW array (the PyTorch layout of one image).
    pub fn from_chw(chw: &[f32], c: usize, h: usize, w: usize, pad: usize) -> Result<Self, KernelError> {
        Self::from_chw_as(chw, Shape::new(c, h, w, pad))
    }
    /// From a plain CHW array, in `shape`'s layout (blocked or compact).
    pub fn from_chw_as(chw: &[f32], shape: Shape) -> Result<Self, KernelError> {
        let (c, h, w) = (shape.c, shape.h, shape.w);
        if chw.len() != c * h * w {
            return Err(KernelError::Shape(format!(
                "CHW data has {} values, expected {c}x{h}x{w} = {}",
                chw.len(),
                c * h * w
            )));
        }
        let mut t = Self::zeros(shape);
        let s = t.shape;
        let d = t.buf.as_mut_slice();
        for ci in 0..c {
            for y in 0..h {
                for x in 0..w {
                    d[s.index(ci, y, x)] = chw[(ci * h + y) * w + x];
                }
            }
        }
        Ok(t)
    }
    pub fn shape(&self) -> Shape {
        self.shape
    }
    pub fn data(&self) -> &[f32] {
        self.buf.as_slice()
    }
    pub fn data_mut(&mut self) -> &mut [f32] {
        self.buf.as_mut_slice()
    }
    pub fn view(&self) -> View<'_> {
        View { shape: self.shape, ptr: self.buf.as_slice().as_ptr(), _m: PhantomData }
    }
    pub fn view_mut(&mut self) -> ViewMut<'_> {
        ViewMut { shape: self.shape, ptr: self.buf.as_mut_slice().as_mut_ptr(), _m: PhantomData }
    }
    /// Back to plain CHW (for tests, oracles and writing maps).
    pub fn to_chw(&self) -> Vec<f32> {
        self.view().to_chw()
    }
}

/// A read-only view of `shape.c` channels starting at a block boundary.
#[derive(Clone, Copy, Debug)]
pub struct View<'a> {
    shape: Shape,
    ptr: *const f32,
    _m: PhantomData<&'a [f32]>,
}

unsafe impl Send for View<'_> {}
unsafe impl Sync for View<'_> {}

/// A writable view; kernels write its interior only.
#[derive(Debug)]
pub struct ViewMut<'a> {
    shape: Shape,
    ptr: *mut f32,
    _m: PhantomData<&'a mut [f32]>,
}

unsafe impl Send for ViewMut<'_> {}
unsafe impl Sync for ViewMut<'_> {}

fn check_len(have: usize, shape: Shape) -> Result<(), KernelError> {
    if have < shape.len() {
        return Err(KernelError::Shape(format!(
            "buffer of {have} f32 is too small for {shape:?} ({} f32)",
            shape.len()
        )));
    }
    Ok(())
}

fn channel_range(shape: Shape, c0: usize, c: usize) -> Result<(Shape, usize), KernelError> {
    let lanes = shape.lanes;
    if !c0.is_multiple_of(lanes)
        || c == 0
        || c0 + c > shape.blocks() * lanes
        || (c0 + c).div_ceil(lanes) > shape.blocks()
    {
        return Err(KernelError::Shape(format!(
            "channel range {c0}..{} is not block-aligned inside {} channels",
            c0 + c,
            shape.c
        )));
    }
    Ok((Shape { c, ..shape }, (c0 / lanes) * shape.block_stride()))
}

impl<'a> View<'a> {
    pub fn new(data: &'a [f32], shape: Shape) -> Result<Self, KernelError> {
        check_len(data.len(), shape)?;
        Ok(Self { shape, ptr: data.as_ptr(), _m: PhantomData })
    }
    pub fn shape(&self) -> Shape {
        self.shape
    }
    pub(crate) fn ptr(&self) -> *const f32 {
        self.ptr
    }
    /// Channels `c0 .. c0 + c`; `c0` must be a multiple of 16.
    pub fn channels(&self, c0: usize, c: usize) -> Result<View<'a>, KernelError> {
        let (shape, off) = channel_range(self.shape, c0, c)?;
        Ok(View { shape, ptr: unsafe { self.ptr.add(off) }, _m: PhantomData })
    }
    pub fn get(&self, c: usize, y: usize, x: usize) -> f32 {
        assert!(c < self.shape.c && y < self.shape.h && x < self.shape.w, "index out of range");
        unsafe { *self.ptr.add(self.shape.index(c, y, x)) }
    }
    pub fn to_chw(&self) -> Vec<f32> {
        let s = self.shape;
        let mut o = Vec::with_capacity(s.c * s.h * s.w);
        for c in 0..s.c {
            for y in 0..s.h {
                for x in 0..s.w {
                    o.push(self.get(c, y, x));
                }
            }
        }
        o
    }
}

impl<'a> ViewMut<'a> {
    pub fn new(data: &'a mut [f32], shape: Shape) -> Result<Self, KernelError> {
        check_len(data.len(), shape)?;
        Ok(Self { shape, ptr: data.as_mut_ptr(), _m: PhantomData })
    }
    pub fn shape(&self) -> Shape {
        self.shape
    }
    pub(crate) fn ptr(&self) -> *mut f32 {
        self.ptr
    }
    /// Channels `c0 .. c0 + c` of this view, consuming it.
    pub fn channels(self, c0: usize, c: usize) -> Result<ViewMut<'a>, KernelError> {
        let (shape, off) = channel_range(self.shape, c0, c)?;
        Ok(ViewMut { shape, ptr: unsafe { self.ptr.add(off) }, _m: PhantomData })
    }
    /// Two disjoint writable channel ranges `0..c0` and `c0..` (c0 block-aligned).
    pub fn split_channels(self, c0: usize) -> Result<(ViewMut<'a>, ViewMut<'a>), KernelError> {
        let total = self.shape.c;
        if c0 == 0 || c0 >= total {
            return Err(KernelError::Shape(format!("cannot split {total} channels at {c0}")));
        }
        let (s1, _) = channel_range(self.shape, 0, c0)?;
        let (s2, off) = channel_range(self.shape, c0, total - c0)?;
        Ok((
            ViewMut { shape: s1, ptr: self.ptr, _m: PhantomData },
            ViewMut { shape: s2, ptr: unsafe { self.ptr.add(off) }, _m: PhantomData },
        ))
    }
    pub fn as_view(&self) -> View<'_> {
        View { shape: self.shape, ptr: self.ptr, _m: PhantomData }
    }
    pub fn reborrow(&mut self) -> ViewMut<'_> {
        ViewMut { shape: self.shape, ptr: self.ptr, _m: PhantomData }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buffers_are_zeroed_and_aligned_for_their_use() {
        let huge = HUGE_PAGE / 4;
        let cases = [(1, true, 64), (huge - 1, true, 64), (huge, true, HUGE_PAGE), (3 * huge + 5, true, HUGE_PAGE)];
        for (len, weights, align) in cases.into_iter().chain([(3 * huge + 5, false, 64)]) {
            let mut b = if weights { AlignedBuf::zeroed_for_weights(len) } else { AlignedBuf::zeroed(len) };
            assert_eq!(b.len(), len);
            assert_eq!(b.as_slice().as_ptr() as usize % align, 0, "{len} floats");
            assert!(b.as_slice().iter().all(|&v| v == 0.0), "{len} floats not zeroed");
            b.as_mut_slice()[len - 1] = 1.0;
            assert_eq!(AlignedBuf::from_slice(b.as_slice()).as_slice(), b.as_slice());
        }
    }
}
