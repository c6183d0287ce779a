//! The two ground-truth baselines of the evaluation: `oracle` (it knows the handle,
//! the part's face and its joint: it shows the world and the executor can succeed)
//! and `random` (a random pixel on the object, a random approach in the hemisphere
//! facing the surface: the floor). The learned policy lives with the runtime.

use crate::camera::{Capture, BACKGROUND};
use crate::objects::{Category, PANEL};
use crate::world::Truth;
use imagemanip_hal::executor::{Action, Primitive};
use nalgebra::{Matrix3, Point3, Vector3};
use rand::RngExt;

/// A gripper rotation [forward, left, up] with approach `up` and fingers closing
/// along `left` (made orthogonal to `up`).
pub fn gripper_rotation(up: &Vector3<f64>, left_hint: &Vector3<f64>) -> Matrix3<f64> {
    let up = up.normalize();
    let mut left = left_hint - up * up.dot(left_hint);
    if left.norm() < 1e-6 {
        left = up.cross(&Vector3::x());
        if left.norm() < 1e-6 {
            left = up.cross(&Vector3::y());
        }
    }
    let left = left.normalize();
    let forward = left.cross(&up);
    Matrix3::from_columns(&[forward, left, up])
}

/// The oracle: pull at the handle with the fingers across the bar; push the part's
/// face where it moves most (a door near its free edge, an oven door near its top).
pub fn oracle(truth: &Truth, task: Primitive, long: bool) -> Action {
    let n = truth.part_normal;
    // Into the face, tilted 10 degrees downward: the arm reaches a vertical face more
    // comfortably from slightly above.
    let up = (-n - Vector3::z() * 0.18).normalize();
    let pose = &truth.part_pose;
    let (w, h, s) = (truth.width, truth.height, truth.hinge_side);
    let vertical_bar = matches!(truth.category, Category::Door | Category::Fridge);
    match (task, truth.handle) {
        (Primitive::Pull, Some(handle)) => {
            // Fingers close across the bar: horizontal for a vertical bar, vertical else.
            let along_bar = if vertical_bar { pose.rotation * Vector3::z() } else { pose.rotation * Vector3::y() };
            let left = along_bar.cross(&n);
            Action { contact: handle, rotation: gripper_rotation(&up, &left), primitive: Primitive::Pull, long }
        }
        _ => {
            let local = match truth.category {
                Category::Door | Category::Fridge => Point3::new(PANEL, -s * w * 0.8, 0.0),
                Category::Oven => Point3::new(PANEL, 0.0, h * 0.8),
                Category::Drawer => Point3::new(PANEL, 0.0, if truth.handle.is_some() { -h * 0.25 } else { 0.0 }),
            };
            let contact = (pose * local).coords;
            let left = pose.rotation * Vector3::z();
            Action { contact, rotation: gripper_rotation(&up, &left), primitive: task, long }
        }
    }
}

/// The random baseline on a global view: a pixel on the object (ground-truth labels),
/// lifted with ground-truth depth, approached from a random direction in the
/// hemisphere of the surface's normal (estimated from the depth around the pixel).
pub fn random(capture: &Capture, task: Primitive, long: bool, rng: &mut impl RngExt) -> Option<Action> {
    let k = capture.info.intrinsics;
    let w = capture.info.width as usize;
    let on_object: Vec<usize> =
        (0..capture.labels.len()).filter(|&i| capture.labels[i] != BACKGROUND && capture.depth[i] > 0.0).collect();
    if on_object.is_empty() {
        return None;
    }
    let i = on_object[rng.random_range(0..on_object.len())];
    let pose = imagemanip_hal::model::kinematics::from_column_major(&capture.info.o_t_cam)?;
    let lift = |j: usize| {
        let (u, v) = ((j % w) as f64 + 0.5, (j / w) as f64 + 0.5);
        let z = capture.depth[j] as f64;
        pose * Point3::new((u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z)
    };
    let x = lift(i);
    let (u, v) = (i % w, i / w);
    let h = capture.depth.len() / w;
    let at = |uu: usize, vv: usize| lift(vv * w + uu);
    let du = at((u + 1).min(w - 1), v) - at(u.saturating_sub(1), v);
    let dv = at(u, (v + 1).min(h - 1)) - at(u, v.saturating_sub(1));
    let mut n = du.cross(&dv);
    let to_cam = pose.translation.vector - x.coords;
    if n.norm() < 1e-12 {
        n = to_cam;
    }
    let mut n = n.normalize();
    if n.dot(&to_cam) < 0.0 {
        n = -n;
    }
    // up: into the surface, uniformly in the hemisphere around -n.
    let up = loop {
        let d = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        if d.norm() > 0.05 && d.norm() <= 1.0 && d.dot(&-n) > 0.0 {
            break d.normalize();
        }
    };
    let left = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
    Some(Action { contact: x.coords, rotation: gripper_rotation(&up, &left), primitive: task, long })
}
