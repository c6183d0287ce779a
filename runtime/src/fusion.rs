//! Token-wise fusion (spec "Token-wise fusion"): every valid view-1 pixel is moved to
//! view 2 through D1 and T_21 and votes for the view-2 token it lands in; a view-1
//! token takes the token with most votes (ties: lowest index) if they reach
//! `fusion_min_votes * s * s`; matched tokens become the 1x1 conv of [f1; f2], the
//! others keep f1. All buffers are sized at construction.

use crate::geometry::Intrinsics;
use imagemanip_kernels::{KernelError, Kernels, PackedConv, Shape, Tensor, ThreadPool, BLOCK};

pub struct Fusion {
    h: usize,
    w: usize,
    /// Per view-1 pixel: the view-2 pixel it lands in (floor(v2) << 16 | floor(u2)),
    /// or [`NOWHERE`]. Every level's cell follows from it exactly: for a power-of-two
    /// stride s, floor(x / s) = floor(x) >> log2(s).
    landing: Vec<u32>,
    /// One vote counter per pool thread (tasks take bands of token rows).
    scratch: Vec<std::sync::Mutex<Votes>>,
    /// Per column: R_21's first column times the ray's x at depth 1; per row: its
    /// second column times the ray's y plus its third (`project`).
    ray_u: Vec<[f64; 3]>,
    ray_v: Vec<[f64; 3]>,
    /// Per fused level: the match of each view-1 token (-1: none) and its votes.
    pub matches: Vec<Vec<i32>>,
    pub votes: Vec<Vec<u32>>,
    gathered: Vec<Tensor>,
}

impl Fusion {
    /// Buffers for an `h` x `w` network input (the plan's arena bound keeps both far
    /// below the 16 bits a landing's coordinates take) and the config's strides (8, 16
    /// or 32: powers of two).
    pub fn new(h: usize, w: usize, strides: &[usize], channels: &[usize], threads: usize) -> Self {
        let tokens = |s: usize| (h / s) * (w / s);
        let shape = |s: usize, c: usize| Shape::new(c, h / s, w / s, 1);
        Self {
            h,
            w,
            landing: vec![NOWHERE; h * w],
            scratch: (0..threads.max(1))
                .map(|_| {
                    // The finest level has the most tokens; a token has at most s * s targets.
                    std::sync::Mutex::new(Votes::new(
                        strides.iter().map(|&s| tokens(s)).max().unwrap_or(0),
                        strides.iter().map(|s| s * s).max().unwrap_or(0),
                    ))
                })
                .collect(),
            ray_u: vec![[0.0; 3]; w],
            ray_v: vec![[0.0; 3]; h],
            matches: strides.iter().map(|&s| vec![-1; tokens(s)]).collect(),
            votes: strides.iter().map(|&s| vec![0; tokens(s)]).collect(),
            gathered: strides.iter().zip(channels).map(|(&s, &c)| Tensor::zeros(shape(s, c))).collect(),
        }
    }

    /// Where each valid view-1 pixel lands in view 2 (valid: depth finite and below
    /// `max_depth`; lands: in front of camera 2 and inside the image).
    pub fn project(
        &mut self,
        d1: &[f32],
        max_depth: f32,
        k: &Intrinsics,
        t21: &crate::geometry::Pose,
        pool: &ThreadPool,
    ) {
        let (h, w) = (self.h, self.w);
        struct Out(*mut u32);
        // SAFETY: each task writes its own row.
        unsafe impl Sync for Out {}
        let out = Out(self.landing.as_mut_ptr());
        let (r, t) = (*t21.rotation.matrix(), t21.translation.vector);
        // R (ray_u, ray_v, 1) d + t = (R_0 ray_u + (R_1 ray_v + R_2)) d + t: a column's
        // and a row's share once per call, then 3 multiply-adds and 2 divisions a pixel.
        for (u, a) in self.ray_u.iter_mut().enumerate() {
            *a = (r.column(0) * k.unproject(0, u, 1.0).x).into();
        }
        for (v, b) in self.ray_v.iter_mut().enumerate() {
            *b = (r.column(1) * k.unproject(v, 0, 1.0).y + r.column(2)).into();
        }
        let (ray_u, ray_v, t) = (&self.ray_u, &self.ray_v, [t.x, t.y, t.z]);
        let (wf, hf) = (w as f64, h as f64);
        pool.run(h, &|v| {
            let out = &out;
            let (b, d1) = (ray_v[v], &d1[v * w..(v + 1) * w]);
            for (u, (&d, a)) in d1.iter().zip(ray_u).enumerate() {
                let valid = d.is_finite() && d < max_depth;
                let d = d as f64;
                let x2: [f64; 3] = std::array::from_fn(|i| (a[i] + b[i]) * d + t[i]);
                let (u2, v2) = k.project(&x2.into());
                let lands = valid && x2[2] > 0.0 && u2 >= 0.0 && u2 < wf && v2 >= 0.0 && v2 < hf;
                // Truncation is floor for x >= 0 (f64::floor is a libm call on baseline
                // x86-64); the plan's sizes fit 16 bits (`Fusion::new`).
                let o = if lands { ((v2 as u32) << 16) | u2 as u32 } else { NOWHERE };
                // SAFETY: row `v` of `landing`, which only this task writes.
                unsafe { *out.0.add(v * w + u) = o };
            }
        });
    }

    /// Matches at level index `li` of stride `s`, token rows in bands over `pool`.
    pub fn match_level(&mut self, li: usize, s: usize, min_votes: f64, pool: &ThreadPool) {
        let (w, th, tw) = (self.w, self.h / s, self.w / s);
        struct Out(*mut i32, *mut u32);
        // SAFETY: each task writes the tokens of its own band of rows.
        unsafe impl Sync for Out {}
        let out = Out(self.matches[li].as_mut_ptr(), self.votes[li].as_mut_ptr());
        let (landing, scratch) = (&self.landing, &self.scratch);
        let bands = scratch.len().min(th).max(1);
        debug_assert!(s.is_power_of_two());
        let shift = s.trailing_zeros();
        pool.run(bands, &|b| {
            let out = &out;
            let mut votes = scratch[b].lock().unwrap_or_else(|e| e.into_inner());
            for ty in (b * th / bands)..((b + 1) * th / bands) {
                for tx in 0..tw {
                    // Neighbours mostly land in one token: count runs, add each once.
                    let (mut run, mut n) = (NOWHERE, 0);
                    for v in ty * s..(ty + 1) * s {
                        for &l in &landing[v * w + tx * s..v * w + (tx + 1) * s] {
                            if l == NOWHERE {
                                continue;
                            }
                            // (floor(v2 / s), floor(u2 / s)), exactly as in f64.
                            let t2 = (l >> 16 >> shift) * tw as u32 + ((l & 0xffff) >> shift);
                            if t2 != run {
                                votes.add(run, n);
                                (run, n) = (t2, 0);
                            }
                            n += 1;
                        }
                    }
                    votes.add(run, n);
                    let (best, best_n) = votes.take_most();
                    let t1 = ty * tw + tx;
                    let m = if best_n > 0 && best_n as f64 >= min_votes * (s * s) as f64 { best as i32 } else { -1 };
                    unsafe {
                        *out.0.add(t1) = m;
                        *out.1.add(t1) = best_n as u32;
                    }
                }
            }
        });
    }

    /// Fuse level `li`: `level` holds f2 on entry (view 2's encoder) and the fused
    /// features on return; `f1` is view 1's.
    pub fn fuse(
        &mut self,
        li: usize,
        k: &Kernels,
        pool: &ThreadPool,
        conv: &PackedConv,
        f1: &Tensor,
        level: &mut Tensor,
    ) -> Result<(), KernelError> {
        let s = f1.shape();
        let tw = s.w;
        let m = &self.matches[li];
        // g2[:, t1] = f2[:, match[t1]] (unmatched: anything, overwritten below).
        {
            let g = &mut self.gathered[li];
            let (gd, ld) = (g.data_mut().as_mut_ptr(), level.data());
            for cb in 0..s.blocks() {
                for (t1, &t2) in m.iter().enumerate() {
                    if t2 < 0 {
                        continue;
                    }
                    let (src, dst) = (
                        s.index(cb * BLOCK, t2 as usize / tw, t2 as usize % tw),
                        s.index(cb * BLOCK, t1 / tw, t1 % tw),
                    );
                    // SAFETY: both indices are inside tensors of shape `s`.
                    unsafe { std::ptr::copy_nonoverlapping(ld.as_ptr().add(src), gd.add(dst), BLOCK) };
                }
            }
        }
        // The fused values go straight into `level` (f2 is read from the gathered copy):
        // its lines are in cache from view 2's encoder, a buffer of its own was not.
        k.conv2d(pool, conv, &[f1.view(), self.gathered[li].view()], None, level.view_mut())?;
        // Unmatched tokens keep f1.
        let (f1d, ld) = (f1.data(), level.data_mut());
        for cb in 0..s.blocks() {
            for (t1, _) in m.iter().enumerate().filter(|(_, &t2)| t2 < 0) {
                let i = s.index(cb * BLOCK, t1 / tw, t1 % tw);
                ld[i..i + BLOCK].copy_from_slice(&f1d[i..i + BLOCK]);
            }
        }
        Ok(())
    }
}

/// A view-1 pixel that lands nowhere in view 2 (no valid depth, behind camera 2 or
/// outside its image).
const NOWHERE: u32 = u32::MAX;

/// Votes of one view-1 token: a count per view-2 token, and the tokens voted for.
struct Votes {
    count: Vec<u32>,
    targets: Vec<usize>,
}

impl Votes {
    fn new(tokens: usize, most_targets: usize) -> Self {
        Self { count: vec![0; tokens], targets: Vec::with_capacity(most_targets) }
    }

    /// `n` votes for token `t2` (none for `n` = 0, whatever `t2`).
    fn add(&mut self, t2: u32, n: u32) {
        if n == 0 {
            return;
        }
        let t2 = t2 as usize;
        if self.count[t2] == 0 {
            self.targets.push(t2);
        }
        self.count[t2] += n;
    }

    /// The target with most votes (the lowest one on ties) and its votes, (0, 0) for
    /// none; the counter is left empty.
    fn take_most(&mut self) -> (u32, usize) {
        let mut best = (0, 0);
        for &t in &self.targets {
            let n = self.count[t] as usize;
            if n > best.1 || (n == best.1 && (t as u32) < best.0) {
                best = (t as u32, n);
            }
            self.count[t] = 0;
        }
        self.targets.clear();
        best
    }
}

#[cfg(test)]
mod tests {
    use super::Votes;

    #[test]
    fn most_votes_win_and_ties_go_to_the_lowest_token() {
        let mut v = Votes::new(10, 8);
        assert_eq!(v.take_most(), (0, 0), "no votes");
        for t in [7, 3, 7, 3, 9] {
            v.add(t, 1);
        }
        assert_eq!(v.take_most(), (3, 2), "3 and 7 tie at 2: the lower wins");
        assert!(v.count.iter().all(|&c| c == 0) && v.targets.is_empty(), "the counter is left empty");
        for t in [5, 1, 5, 5, 1, 0, 0] {
            v.add(t, 1);
        }
        assert_eq!(v.take_most(), (5, 3));
        v.add(4, 0);
        assert_eq!(v.take_most(), (0, 0), "no votes are none");
        v.add(2, 3);
        v.add(6, 2);
        v.add(6, 2);
        assert_eq!(v.take_most(), (6, 4), "runs add up");
    }
}
