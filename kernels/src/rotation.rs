//! Gram-Schmidt from the actor's 6-D output to a gripper rotation (spec "Contact
//! point, action proposals and scoring"): up = normalise(a); forward = normalise(b -
//! (up . b) up); left = up x forward; R = [forward, left, up] as columns.

use crate::KernelError;

/// Below this norm a vector has no direction we trust.
pub const MIN_NORM: f32 = 1e-6;

/// Columns (forward, left, up) of the rotation, each a unit 3-vector.
pub fn rotation_from_6d(a: [f32; 3], b: [f32; 3]) -> Result<[[f32; 3]; 3], KernelError> {
    let dot = |x: [f32; 3], y: [f32; 3]| x[0] * y[0] + x[1] * y[1] + x[2] * y[2];
    let norm = |x: [f32; 3]| dot(x, x).sqrt();
    let na = norm(a);
    if !(na > MIN_NORM) {
        return Err(KernelError::Degenerate(format!("approach vector {a:?} has norm {na}")));
    }
    let up = [a[0] / na, a[1] / na, a[2] / na];
    let d = dot(up, b);
    let f = [b[0] - d * up[0], b[1] - d * up[1], b[2] - d * up[2]];
    let nf = norm(f);
    if !(nf > MIN_NORM) {
        return Err(KernelError::Degenerate(format!("forward vector {b:?} is parallel to approach {up:?}")));
    }
    let fwd = [f[0] / nf, f[1] / nf, f[2] / nf];
    let left = [up[1] * fwd[2] - up[2] * fwd[1], up[2] * fwd[0] - up[0] * fwd[2], up[0] * fwd[1] - up[1] * fwd[0]];
    Ok([fwd, left, up])
}

/// Row-wise over `n` actor outputs of 6 values each; `out` gets 9 values per row
/// (forward, left, up). A degenerate row is an error naming it.
pub fn rotations_from_6d(six: &[f32], out: &mut [f32]) -> Result<(), KernelError> {
    if !six.len().is_multiple_of(6) || out.len() != six.len() / 6 * 9 {
        return Err(KernelError::Shape(format!("{} actor values and {} rotation values", six.len(), out.len())));
    }
    for (i, (s, o)) in six.chunks_exact(6).zip(out.chunks_exact_mut(9)).enumerate() {
        let r = rotation_from_6d([s[0], s[1], s[2]], [s[3], s[4], s[5]])
            .map_err(|e| KernelError::Degenerate(format!("proposal {i}: {e}")))?;
        o[..3].copy_from_slice(&r[0]);
        o[3..6].copy_from_slice(&r[1]);
        o[6..].copy_from_slice(&r[2]);
    }
    Ok(())
}
