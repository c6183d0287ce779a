//! Number formatting for generated MJCF: shortest round-trip decimal, so that MuJoCo
//! reads back exactly the f64 the HAL holds.

use nalgebra::{UnitQuaternion, Vector3};

pub fn f(x: f64) -> String {
    // Display of f64 is the shortest string that parses back to the same value.
    let x = if x == 0.0 { 0.0 } else { x };
    format!("{x}")
}

pub fn v3(v: &Vector3<f64>) -> String {
    format!("{} {} {}", f(v.x), f(v.y), f(v.z))
}

/// MuJoCo quaternions are (w, x, y, z).
pub fn quat(q: &UnitQuaternion<f64>) -> String {
    let q = q.quaternion();
    format!("{} {} {} {}", f(q.w), f(q.i), f(q.j), f(q.k))
}

pub fn rgba(c: [f64; 3], a: f64) -> String {
    format!("{:.3} {:.3} {:.3} {a}", c[0], c[1], c[2])
}
