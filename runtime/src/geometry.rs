//! Pinhole geometry in the spec's conventions: OpenCV camera frames, depth along z,
//! pixel (row v, column u) centred at (u + 0.5, v + 0.5).

use nalgebra::{Matrix3, Matrix4, Rotation3, Translation3, Vector3};

/// A camera pose, world from camera (O_T_cam): an isometry whose rotation is kept as
/// its matrix, so that the wire's and the simulator's numbers pass through unchanged.
pub type Pose = nalgebra::IsometryMatrix3<f64>;

/// A homogeneous 4x4 as a pose, if it is one (finite, a rotation, last row 0 0 0 1).
pub fn pose_from_matrix(m: &Matrix4<f64>) -> Result<Pose, crate::prior::PriorError> {
    if m.row(3).transpose() != nalgebra::Vector4::new(0.0, 0.0, 0.0, 1.0) {
        return Err(crate::prior::PriorError::BadPose(format!("{m}")));
    }
    let r = Rotation3::from_matrix_unchecked(m.fixed_view::<3, 3>(0, 0).into_owned());
    let pose = Pose::from_parts(Translation3::from(m.fixed_view::<3, 1>(0, 3).into_owned()), r);
    crate::prior::check_pose(&pose)?;
    Ok(pose)
}

/// The pose as the HAL's isometry (an arm goal's), through the same column-major form
/// the wire carries; `None` if it is not rigid.
pub fn to_isometry(p: &Pose) -> Option<nalgebra::Isometry3<f64>> {
    let mut column_major = [0.0; 16];
    column_major.copy_from_slice(p.to_homogeneous().as_slice());
    imagemanip_hal::model::kinematics::from_column_major(&column_major)
}

/// A column-major 4x4 (the wire's and the simulator's form) as a pose, if it is one.
pub fn pose_from_column_major(m: &[f64; 16]) -> Result<Pose, crate::prior::PriorError> {
    pose_from_matrix(&Matrix4::from_column_slice(m))
}

/// The camera's pinhole model: the HAL's (one name for one concept).
pub use imagemanip_hal::camera::Intrinsics;

/// A valid pixel's depth: finite and below `max_depth`.
pub fn valid_depth(d: f32, max_depth: f32) -> bool {
    (d < max_depth) & (d > f32::NEG_INFINITY)
}

const LANES: usize = 16;

/// Per lane of 16, the greatest value seen and the chunk of 16 it first appeared in,
/// so that one pass the compiler vectorizes finds the first index of the maximum (a
/// pass for the value and a scalar scan for its index took 1 ns a pixel).
struct LaneMax {
    max: [f32; LANES],
    at: [u32; LANES],
}

impl LaneMax {
    fn new() -> Self {
        Self { max: [f32::NEG_INFINITY; LANES], at: [0; LANES] }
    }

    /// Lane j takes `v[j]` (chunk `chunk`) where `take[j]` and it is greater: a NaN
    /// never is.
    #[inline(always)]
    fn update(&mut self, chunk: u32, v: &[f32], take: impl Fn(usize) -> bool) {
        for (j, &x) in v.iter().enumerate().take(LANES) {
            let g = take(j) & (x > self.max[j]);
            self.max[j] = if g { x } else { self.max[j] };
            self.at[j] = if g { chunk } else { self.at[j] };
        }
    }

    /// The first index of the greatest value taken; none if nothing beat -inf.
    fn first(&self) -> Option<usize> {
        let m = self.max.iter().fold(f32::NEG_INFINITY, |x, &y| if y > x { y } else { x });
        if m == f32::NEG_INFINITY {
            return None;
        }
        (0..LANES).filter(|&j| self.max[j] == m).map(|j| self.at[j] as usize * LANES + j).min()
    }
}

/// Row-major argmax of a finite map `a`; ties go to the lowest index. None if empty.
pub fn argmax(a: &[f32], w: usize) -> Option<(usize, usize)> {
    if a.is_empty() {
        return None;
    }
    let mut lanes = LaneMax::new();
    let chunks = a.chunks_exact(LANES);
    let (tail, full) = (chunks.remainder(), chunks.len() as u32);
    for (c, v) in chunks.enumerate() {
        lanes.update(c as u32, v, |_| true);
    }
    lanes.update(full, tail, |_| true);
    // Nothing above -inf: every value is -inf, the first is the argmax.
    let i = lanes.first().unwrap_or(0);
    Some((i / w, i % w))
}

/// Row-major argmax of `a` over pixels whose depth is finite and below `max_depth`;
/// ties go to the lowest index. None if no pixel is valid.
pub fn argmax_valid(a: &[f32], d: &[f32], w: usize, max_depth: f32) -> Option<(usize, usize)> {
    let valid = |di: f32| valid_depth(di, max_depth);
    let n = a.len().min(d.len());
    let (a, d) = (&a[..n], &d[..n]);
    // As the pixel-by-pixel scan decides (best = the first valid pixel, replaced by any
    // later one of a greater value). A NaN never beats a value, so the scan keeps a NaN
    // first pixel, else ends on the first pixel of the greatest non-NaN value.
    let first = d.iter().position(|&di| valid(di))?;
    if a[first].is_nan() {
        return Some((first / w, first % w));
    }
    let mut lanes = LaneMax::new();
    let (ab, db) = (a.chunks_exact(LANES), d.chunks_exact(LANES));
    let (at, dt, full) = (ab.remainder(), db.remainder(), ab.len() as u32);
    for (c, (ab, db)) in ab.zip(db).enumerate() {
        lanes.update(c as u32, ab, |j| valid(db[j]));
    }
    lanes.update(full, at, |j| valid(dt[j]));
    // Nothing valid above -inf: the first valid pixel's value is -inf, and it stays.
    let i = lanes.first().unwrap_or(first);
    Some((i / w, i % w))
}

/// Surface normal at (v, u): cross product of the central differences of unprojected
/// neighbours (+-1 px, clamped at the border), oriented towards the camera.
pub fn normal_at(d: &[f32], w: usize, h: usize, k: &Intrinsics, v: usize, u: usize) -> Option<Vector3<f64>> {
    let p = |vv: usize, uu: usize| k.unproject(vv, uu, d[vv * w + uu] as f64);
    let du = p(v, (u + 1).min(w - 1)) - p(v, u.saturating_sub(1));
    let dv = p((v + 1).min(h - 1), u) - p(v.saturating_sub(1), u);
    let n = du.cross(&dv);
    let norm = n.norm();
    if !(norm > 1e-12) {
        return None;
    }
    let n = n / norm;
    Some(if n.dot(&p(v, u)) > 0.0 { -n } else { n })
}

/// A next-view candidate: camera pose (world from camera), its pose encoding e_c,
/// and its cell's azimuth and altitude (rad).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    pub rotation: Matrix3<f64>,
    pub centre: Vector3<f64>,
    pub encoding: [f64; 8],
    pub azimuth: f64,
    pub altitude: f64,
    pub score: f32,
}

pub const WORLD_UP: Vector3<f64> = Vector3::new(0.0, 0.0, 1.0);

fn cell(lo: f64, hi: f64, cells: usize, i: usize) -> f64 {
    (lo + (i as f64 + 0.5) * (hi - lo) / cells as f64).to_radians()
}

/// The candidates around X1 (world) with normal n1 (world), view 1's camera rotation
/// R1 (world from camera): row-major, altitude outer, azimuth inner, both ascending.
pub fn candidates(
    x1: &Vector3<f64>,
    n1: &Vector3<f64>,
    r1: &Matrix3<f64>,
    g: &imagemanip_weights::config::ViewGrid,
    out: &mut Vec<Candidate>,
) {
    out.clear();
    let n = *n1;
    let mut h = WORLD_UP.cross(&n);
    if h.norm() < 1e-3 {
        h = r1.column(0).into();
    }
    let h = h.normalize();
    let v = n.cross(&h);
    let d = 0.5 * (g.distance_m[0] + g.distance_m[1]);
    for ai in 0..g.cells[1] {
        let alt = cell(g.altitude_deg[0], g.altitude_deg[1], g.cells[1], ai);
        for zi in 0..g.cells[0] {
            let az = cell(g.azimuth_deg[0], g.azimuth_deg[1], g.cells[0], zi);
            let dir = (n * az.cos() + h * az.sin()) * alt.cos() + v * alt.sin();
            let c = x1 + dir * d;
            let z = (x1 - c).normalize();
            let y = (-WORLD_UP + z * WORLD_UP.dot(&z)).normalize();
            let x = y.cross(&z);
            let e = r1.transpose() * (c - x1) / d;
            out.push(Candidate {
                rotation: Matrix3::from_columns(&[x, y, z]),
                centre: c,
                encoding: [e.x, e.y, e.z, d, az.sin(), az.cos(), alt.sin(), alt.cos()],
                azimuth: az,
                altitude: alt,
                score: 0.0,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{argmax, argmax_valid};

    #[test]
    fn argmax_is_the_scan_on_ties_and_odd_sizes() {
        let mut r = imagemanip_weights::init::SplitMix::new(5);
        for case in 0..300 {
            let (h, w) = (1 + case % 11, 1 + (case * 5) % 41);
            // Few distinct values, so that ties are common; infinities too.
            let a: Vec<f32> = (0..h * w)
                .map(|_| match (r.normal() * 3.0).round() as i32 {
                    4.. => f32::INFINITY,
                    ..=-4 => f32::NEG_INFINITY,
                    v => v as f32,
                })
                .collect();
            let zeros = vec![0.0; a.len()];
            assert_eq!(argmax(&a, w), scan(&a, &zeros, w, 1.0), "case {case}: {h}x{w}");
        }
        assert_eq!(argmax(&[], 3), None);
    }

    /// The definition, pixel by pixel.
    fn scan(a: &[f32], d: &[f32], w: usize, max_depth: f32) -> Option<(usize, usize)> {
        let mut best: Option<(usize, f32)> = None;
        for (i, (&ai, &di)) in a.iter().zip(d).enumerate() {
            if di.is_finite() && di < max_depth && best.is_none_or(|(_, b)| ai > b) {
                best = Some((i, ai));
            }
        }
        best.map(|(i, _)| (i / w, i % w))
    }

    #[test]
    fn argmax_valid_is_the_scan_on_ties_invalid_depths_and_odd_values() {
        let mut r = imagemanip_weights::init::SplitMix::new(3);
        let odd = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.0, 9.0];
        for case in 0..400 {
            let (h, w) = (1 + case % 13, 1 + (case * 7) % 37);
            let n = h * w;
            // Few distinct values, so that ties are common; some of every odd kind.
            let pick = |r: &mut imagemanip_weights::init::SplitMix, p: f64| {
                let u = r.normal().abs();
                if u < p {
                    odd[(u * 1e6) as usize % odd.len()]
                } else {
                    (u * 3.0).round() as f32
                }
            };
            let a: Vec<f32> = (0..n).map(|_| pick(&mut r, if case % 4 == 0 { 0.3 } else { 0.0 })).collect();
            let d: Vec<f32> = (0..n).map(|_| pick(&mut r, 0.5)).collect();
            assert_eq!(argmax_valid(&a, &d, w, 5.0), scan(&a, &d, w, 5.0), "case {case}: {h}x{w}");
        }
        let big: Vec<f32> = (0..300 * 7).map(|i| ((i * 31) % 97) as f32).collect();
        let depth = vec![1.0; big.len()];
        assert_eq!(argmax_valid(&big, &depth, 7, 5.0), scan(&big, &depth, 7, 5.0));
        assert_eq!(argmax_valid(&big, &vec![f32::NAN; big.len()], 7, 5.0), None);
    }
}
