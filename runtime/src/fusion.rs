//! Token-wise fusion (spec "Token-wise fusion"): every valid view-1 pixel is moved to
//! view 2 through D1 and T_21 and votes for the view-2 token it lands in; a view-1
//! token takes the token with most votes (ties: lowest index) if they reach
//! `fusion_min_votes * s * s`; matched tokens become the 1x1 conv of [f1; f2], the
//! others keep f1. All buffers are sized at construction.

use crate::geometry::Intrinsics;
use imagemanip_kernels::{KernelError, Kernels, PackedConv, Shape, Tensor, ThreadPool, View, ViewMut, BLOCK};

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
    ray_u: [Vec<f64>; 3],
    ray_v: Vec<[f64; 3]>,
    /// Whether the CPU has AVX2 (the projection's rows run 4 pixels a vector there).
    avx2: bool,
    /// Per fused level: the match of each view-1 token (-1: none) and its votes.
    pub matches: Vec<Vec<i32>>,
    pub votes: Vec<Vec<u32>>,
    gathered: Vec<Tensor>,
    /// Per fused level: f1, f2 and the conv's result of the matched tokens, one row.
    rows: Vec<[Tensor; 3]>,
    /// The level being fused: its matched (t1, t2) and its unmatched t1.
    pairs: Vec<(u32, u32)>,
    kept: Vec<u32>,
}

impl Fusion {
    /// Buffers for an `h` x `w` network input (the plan's arena bound keeps both far
    /// below the 16 bits a landing's coordinates take) and the config's strides (8, 16
    /// or 32: powers of two).
    pub fn new(h: usize, w: usize, strides: &[usize], channels: &[usize], threads: usize) -> Self {
        let tokens = |s: usize| (h / s) * (w / s);
        let shape = |s: usize, c: usize| Shape::new(c, h / s, w / s, 1);
        let most_tokens = strides.iter().map(|&s| tokens(s)).max().unwrap_or(0);
        Self {
            h,
            w,
            landing: vec![NOWHERE; h * w],
            scratch: (0..threads.max(1))
                .map(|_| {
                    // The finest level has the most tokens; a token has at most s * s targets.
                    std::sync::Mutex::new(Votes::new(most_tokens, strides.iter().map(|s| s * s).max().unwrap_or(0)))
                })
                .collect(),
            ray_u: std::array::from_fn(|_| vec![0.0; w]),
            ray_v: vec![[0.0; 3]; h],
            avx2: cpu_has_avx2(),
            matches: strides.iter().map(|&s| vec![-1; tokens(s)]).collect(),
            votes: strides.iter().map(|&s| vec![0; tokens(s)]).collect(),
            gathered: strides.iter().zip(channels).map(|(&s, &c)| Tensor::zeros(shape(s, c))).collect(),
            rows: strides
                .iter()
                .zip(channels)
                .map(|(&s, &c)| std::array::from_fn(|_| Tensor::zeros(Shape::new(c, 1, tokens(s), 0))))
                .collect(),
            pairs: Vec::with_capacity(most_tokens),
            kept: Vec::with_capacity(most_tokens),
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
        for u in 0..w {
            let a = r.column(0) * k.unproject(0, u, 1.0).x;
            (0..3).for_each(|i| self.ray_u[i][u] = a[i]);
        }
        for (v, b) in self.ray_v.iter_mut().enumerate() {
            *b = (r.column(1) * k.unproject(v, 0, 1.0).y + r.column(2)).into();
        }
        let [ax, ay, az] = &self.ray_u;
        let rows = Landing { a: [ax, ay, az], t: [t.x, t.y, t.z], k: *k, max_depth, size: (w as f64, h as f64) };
        let (ray_v, avx2) = (&self.ray_v, self.avx2);
        pool.run(h, &|v| {
            let out = &out;
            // SAFETY: row `v` of `landing`, which only this task writes.
            let out = unsafe { std::slice::from_raw_parts_mut(out.0.add(v * w), w) };
            rows.row(ray_v[v], &d1[v * w..(v + 1) * w], out, avx2);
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
    /// features on return; `f1` is view 1's. The conv runs on the matched tokens only,
    /// gathered into one row (a close-up view matches about 60% of view 1's tokens);
    /// where all match it reads f1 in place.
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
        let (pairs, kept) = (&mut self.pairs, &mut self.kept);
        pairs.clear();
        kept.clear();
        let tokens = s.h * s.w;
        // The buffers of level `li` were sized for this shape: every copy below stays
        // inside them only if f1, f2 and the matches have it.
        let Some(made) = self.gathered.get(li).map(Tensor::shape) else {
            return Err(KernelError::Shape(format!("no fusion level {li}")));
        };
        if s != made || level.shape() != made || self.matches[li].len() != tokens {
            return Err(KernelError::Shape(format!(
                "fusion level {li} is {made:?}: f1 is {s:?}, f2 {:?}, matches for {} tokens",
                level.shape(),
                self.matches[li].len()
            )));
        }
        for (t1, &t2) in self.matches[li].iter().enumerate() {
            match u32::try_from(t2) {
                Ok(t2) if (t2 as usize) < tokens => pairs.push((t1 as u32, t2)),
                Ok(_) => {
                    return Err(KernelError::Shape(format!("token {t1} matches {t2}, past the {tokens} of view 2")))
                }
                Err(_) => kept.push(t1 as u32),
            }
        }
        let n = pairs.len();
        if kept.is_empty() {
            // g2[:, t1] = f2[:, match[t1]]; the fused values go straight into `level`:
            // its lines are in cache from view 2's encoder, a buffer of its own was not.
            let g = &mut self.gathered[li];
            copy_tokens(pool, n, (level.data(), s), (g.data_mut(), s), &|j| (pairs[j].1, pairs[j].0));
            return k.conv2d(pool, conv, &[f1.view(), g.view()], None, level.view_mut());
        }
        if n > 0 {
            let row = Shape::new(s.c, 1, n, 0);
            let [r1, r2, out] = &mut self.rows[li];
            copy_tokens(pool, n, (f1.data(), s), (r1.data_mut(), row), &|j| (pairs[j].0, j as u32));
            copy_tokens(pool, n, (level.data(), s), (r2.data_mut(), row), &|j| (pairs[j].1, j as u32));
            let ins = [View::new(r1.data(), row)?, View::new(r2.data(), row)?];
            k.conv2d(pool, conv, &ins, None, ViewMut::new(out.data_mut(), row)?)?;
            copy_tokens(pool, n, (out.data(), row), (level.data_mut(), s), &|j| (j as u32, pairs[j].0));
        }
        // Unmatched tokens keep f1.
        copy_tokens(pool, kept.len(), (f1.data(), s), (level.data_mut(), s), &|j| (kept[j], kept[j]));
        Ok(())
    }
}

/// For j in 0..n, with `(a, b) = pair(j)`: token b of `dst` takes token a of `src`
/// (tokens count row-major over a tensor's pixels; every b at most once). Tasks take
/// runs of j, their tokens' places worked out once for all channel blocks (per block
/// and token, the divisions cost more than the 64-byte copy), then copied block by
/// block (the tokens of a block are near each other; the blocks are far apart).
fn copy_tokens(
    pool: &ThreadPool,
    n: usize,
    (src, ss): (&[f32], Shape),
    (dst, ds): (&mut [f32], Shape),
    pair: &(impl Fn(usize) -> (u32, u32) + Sync),
) {
    let at = |sh: Shape, t: u32| sh.index(0, t as usize / sh.w, t as usize % sh.w);
    debug_assert!(ss.blocks() == ds.blocks() && src.len() >= ss.len() && dst.len() >= ds.len());
    struct Out(*mut f32);
    // SAFETY: each task writes its own tokens (every b at most once).
    unsafe impl Sync for Out {}
    let out = Out(dst.as_mut_ptr());
    let (blocks, (sb, db)) = (ss.blocks(), (ss.block_stride(), ds.block_stride()));
    const RUN: usize = 64;
    pool.run(n.div_ceil(RUN), &|task| {
        let out = &out;
        let js = task * RUN..((task + 1) * RUN).min(n);
        let mut places = [(0usize, 0usize); RUN];
        for (p, j) in places.iter_mut().zip(js.clone()) {
            let (a, b) = pair(j);
            debug_assert!(a < (ss.h * ss.w) as u32 && b < (ds.h * ds.w) as u32);
            *p = (at(ss, a), at(ds, b));
        }
        for cb in 0..blocks {
            for &(from, to) in &places[..js.len()] {
                // SAFETY: tokens of `ss` and `ds` index inside `src` and `dst` (checked
                // above in debug builds; the callers' tokens come from the matches).
                unsafe {
                    std::ptr::copy_nonoverlapping(src.as_ptr().add(from + cb * sb), out.0.add(to + cb * db), BLOCK)
                };
            }
        }
    });
}

/// A view-1 pixel that lands nowhere in view 2 (no valid depth, behind camera 2 or
/// outside its image).
const NOWHERE: u32 = u32::MAX;

fn cpu_has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx2");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// What `project` computes each pixel's landing from: the columns' share of the ray
/// rotated into camera 2 (x, y, z apart, so that a row's pixels fill vectors), the
/// translation, view 2's intrinsics, the valid depths and view 2's size.
struct Landing<'a> {
    a: [&'a [f64]; 3],
    t: [f64; 3],
    k: Intrinsics,
    max_depth: f32,
    size: (f64, f64),
}

impl Landing<'_> {
    /// The landings of one row of depths `d1`, `b` the row's share of the ray; on AVX2
    /// where `avx2` says the CPU has it (the same operations in the same order, 4
    /// pixels a vector: bit for bit the plain loop's landings).
    fn row(&self, b: [f64; 3], d1: &[f32], out: &mut [u32], avx2: bool) {
        #[cfg(target_arch = "x86_64")]
        if avx2 {
            // SAFETY: `avx2` is true only where the CPU has AVX2 (`Fusion::new`).
            return unsafe { self.row_avx2(b, d1, out) };
        }
        let _ = avx2;
        self.row_plain(b, d1, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn row_avx2(&self, b: [f64; 3], d1: &[f32], out: &mut [u32]) {
        self.row_plain(b, d1, out)
    }

    /// Branch-free, so that the compiler vectorises it.
    #[inline(always)]
    fn row_plain(&self, b: [f64; 3], d1: &[f32], out: &mut [u32]) {
        let ([ax, ay, az], t, k, (wf, hf)) = (self.a, self.t, &self.k, self.size);
        let pixels = out.iter_mut().zip(d1).zip(ax.iter().zip(ay).zip(az));
        for ((o, &d), ((&x, &y), &z)) in pixels {
            let valid = d.is_finite() & (d < self.max_depth);
            let d = d as f64;
            let (x2, y2, z2) = ((x + b[0]) * d + t[0], (y + b[1]) * d + t[1], (z + b[2]) * d + t[2]);
            // As `Intrinsics::project`.
            let (u2, v2) = (k.fx * x2 / z2 + k.cx, k.fy * y2 / z2 + k.cy);
            let lands = valid & (z2 > 0.0) & (u2 >= 0.0) & (u2 < wf) & (v2 >= 0.0) & (v2 < hf);
            // Truncation is floor for x >= 0 (f64::floor is a libm call on baseline
            // x86-64); the plan's sizes fit 16 bits (`Fusion::new`). Where the pixel
            // lands nowhere, 0 is converted instead (`as` would saturate lane by lane).
            let (u2, v2) = if lands { (u2, v2) } else { (0.0, 0.0) };
            // SAFETY: 0 <= u2 < w and 0 <= v2 < h, both far inside i32.
            let (u2, v2): (i32, i32) = unsafe { (u2.to_int_unchecked(), v2.to_int_unchecked()) };
            let cell = ((v2 as u32) << 16) | u2 as u32;
            *o = if lands { cell } else { NOWHERE };
        }
    }
}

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
    use super::{Fusion, Votes};
    use imagemanip_kernels::{reference, Act, ConvSpec, Isa, Kernels, PackedConv, SourceSpec, Tensor, ThreadPool};

    /// The fused level against the spec's formula in f64 on every ISA path: matched
    /// tokens are bias + W [f1; f2[match]], the others f1; with no, one, some and all
    /// tokens matched (the last reads f1 in place, the others gather a row), 20
    /// channels (a partial block) and a view-2 token taken twice.
    #[test]
    fn matched_tokens_take_the_conv_of_both_views_and_the_others_keep_view_1() {
        let (h, w, s, c) = (32, 48, 8, 20);
        let (th, tw) = (h / s, w / s);
        let tokens = th * tw;
        let spec = ConvSpec {
            sources: vec![SourceSpec { channels: c, upsample: false }; 2],
            out_channels: c,
            kernel: 1,
            stride: 1,
            pad: 0,
            act: Act::None,
        };
        let (weights, bias) = (reference::data(c * 2 * c, 1), reference::data(c, 2));
        let (f1, f2) = (reference::data(c * tokens, 3), reference::data(c * tokens, 4));
        // Tokens t and t + 20 both take view 2's (7 t + 3) mod 20.
        let all: Vec<i32> = (0..tokens).map(|t| ((t * 7 + 3) % 20) as i32).collect();
        let cases: [(&str, Vec<i32>); 4] = [
            ("none", vec![-1; tokens]),
            ("one", (0..tokens).map(|t| if t == 5 { 2 } else { -1 }).collect()),
            ("some", all.iter().enumerate().map(|(t, &m)| if t % 3 == 0 { -1 } else { m }).collect()),
            ("all", all.clone()),
        ];
        let pool = ThreadPool::new(2);
        for isa in Isa::available() {
            let conv = PackedConv::pack(isa, &spec, &weights, Some(&bias)).unwrap();
            for (name, matches) in &cases {
                let mut fusion = Fusion::new(h, w, &[s], &[c], 2);
                fusion.matches[0].copy_from_slice(matches);
                let view1 = Tensor::from_chw(&f1, c, th, tw, 1).unwrap();
                let mut level = Tensor::from_chw(&f2, c, th, tw, 1).unwrap();
                fusion.fuse(0, &Kernels::new(isa), &pool, &conv, &view1, &mut level).unwrap();
                let got = level.to_chw();
                for (t, &m) in matches.iter().enumerate() {
                    for o in 0..c {
                        let (want, scale) = if m < 0 {
                            (f1[o * tokens + t] as f64, 1.0)
                        } else {
                            let terms = (0..2 * c).map(|i| {
                                let x = if i < c { f1[i * tokens + t] } else { f2[(i - c) * tokens + m as usize] };
                                weights[o * 2 * c + i] as f64 * x as f64
                            });
                            let (sum, mag) =
                                terms.fold((bias[o] as f64, bias[o].abs() as f64), |(s, a), v| (s + v, a + v.abs()));
                            (sum, mag)
                        };
                        let err = (got[o * tokens + t] as f64 - want).abs();
                        assert!(
                            err <= 1e-6 * scale,
                            "{} {name}: token {t} channel {o}: {} against {want}",
                            isa.name(),
                            got[o * tokens + t]
                        );
                    }
                }
            }
            // A match past view 2's tokens is refused, not followed.
            let mut fusion = Fusion::new(h, w, &[s], &[c], 2);
            fusion.matches[0][1] = tokens as i32;
            let view1 = Tensor::from_chw(&f1, c, th, tw, 1).unwrap();
            let mut level = Tensor::from_chw(&f2, c, th, tw, 1).unwrap();
            let e = fusion.fuse(0, &Kernels::new(isa), &pool, &conv, &view1, &mut level).unwrap_err();
            assert!(e.to_string().contains("token 1 matches 24, past the 24"), "{e}");
            // So is a level of another shape than the one the buffers were made for.
            let small = Tensor::from_chw(&f1[..c * 4], c, 2, 2, 1).unwrap();
            let e = fusion.fuse(0, &Kernels::new(isa), &pool, &conv, &small, &mut level).unwrap_err();
            assert!(e.to_string().contains("fusion level 0 is"), "{e}");
            assert!(fusion.fuse(1, &Kernels::new(isa), &pool, &conv, &view1, &mut level).is_err(), "no level 1");
        }
    }

    /// A row's landings on every path against `Intrinsics::project` pixel by pixel, on
    /// depths that are valid, beyond range, zero, negative, NaN and infinite, with points
    /// in front of camera 2 and behind it, inside its image and out.
    #[test]
    fn a_row_lands_where_the_camera_model_projects_it_on_every_path() {
        use super::{Landing, NOWHERE};
        use crate::geometry::Intrinsics;
        let w = 203;
        let k = Intrinsics { fx: 150.0, fy: 140.0, cx: 101.5, cy: 60.25 };
        let (hf, wf) = (120.0, w as f64);
        let a: [Vec<f64>; 3] =
            std::array::from_fn(|i| reference::data(w, 10 + i as u64).iter().map(|&v| v as f64 * 0.8).collect());
        let (b, t) = ([0.05, -0.1, 0.9], [0.02, -0.03, -0.2]);
        let mut d1: Vec<f32> = reference::data(w, 20).iter().map(|&v| 0.2 + 2.0 * v.abs()).collect();
        for (i, bad) in [(3, f32::NAN), (7, f32::INFINITY), (11, -0.5), (13, 0.0), (17, 1e30), (19, f32::NEG_INFINITY)]
        {
            d1[i] = bad;
        }
        let land = Landing { a: [&a[0], &a[1], &a[2]], t, k, max_depth: 1.5, size: (wf, hf) };
        let want: Vec<u32> = (0..w)
            .map(|u| {
                let d = d1[u];
                let x: [f64; 3] = std::array::from_fn(|i| (a[i][u] + b[i]) * d as f64 + t[i]);
                let (u2, v2) = k.project(&x.into());
                let lands =
                    d.is_finite() && d < 1.5 && x[2] > 0.0 && (0.0..wf).contains(&u2) && (0.0..hf).contains(&v2);
                if lands {
                    ((v2 as u32) << 16) | u2 as u32
                } else {
                    NOWHERE
                }
            })
            .collect();
        let landed = want.iter().filter(|&&l| l != NOWHERE).count();
        assert!(landed > 20 && landed < w - 6, "the row should land in part: {landed} of {w}");
        for avx2 in [false, true] {
            let mut got = vec![0; w];
            land.row(b, &d1, &mut got, avx2 && super::cpu_has_avx2());
            assert_eq!(got, want, "avx2 {avx2}");
        }
    }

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
