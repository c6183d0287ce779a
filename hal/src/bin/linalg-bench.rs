//! The robot's small linear algebra in nalgebra (what the HAL uses) against faer and
//! glam, the other two libraries the user named, on what the 1 kHz tick computes:
//! - the damped pseudo-inverse of the 6x7 zero Jacobian, J^T+ = (J J^T + 1e-4 I)^-1 J
//!   (`CartesianImpedance`'s nullspace projector, every tick): nalgebra's fixed-size
//!   matrices (inverse, as the HAL does it) against faer's `Mat` with its Cholesky;
//! - the camera's pose O_T_cam = O_T_EE EE_T_cam and a point taken into the camera frame
//!   (every frame, every candidate): nalgebra's `Isometry3` against glam's `DAffine3`.
//!
//! Per call: the median time of 7 rounds of 200 000 calls, and the heap allocations.
//! `cargo run --release -p imagemanip-hal --features linalg-compare --bin linalg-bench`
//! prints one JSON object.

use imagemanip_hal::model::kinematics::RobotFrame;
use imagemanip_hal::{Panda, Vector7};
use imagemanip_tests::alloc_count::{self, CountingAlloc};
use nalgebra::{Isometry3, Matrix6, Point3, SMatrix, Translation3, UnitQuaternion};
use std::hint::black_box;
use std::time::Instant;

#[global_allocator]
static A: CountingAlloc = CountingAlloc;

const CALLS: usize = 200_000;

/// Median ns per call over 7 rounds, and allocations + frees per call.
fn measure(mut f: impl FnMut() -> f64) -> (f64, f64) {
    let mut sink = 0.0;
    for _ in 0..CALLS / 10 {
        sink += f();
    }
    let mut rounds = Vec::with_capacity(7);
    let before = alloc_count::count();
    alloc_count::start();
    for _ in 0..7 {
        let t = Instant::now();
        for _ in 0..CALLS {
            sink += f();
        }
        rounds.push(t.elapsed().as_secs_f64() * 1e9 / CALLS as f64);
    }
    alloc_count::stop();
    black_box(sink);
    rounds.sort_by(f64::total_cmp);
    (rounds[3], (alloc_count::count() - before) as f64 / (7 * CALLS) as f64)
}

fn main() {
    let model = Panda::new();
    let q = Vector7::from([0.1, -0.6, 0.2, -2.2, 0.1, 1.7, 0.9]);
    let j = model.zero_jacobian(&q, RobotFrame::EndEffector);
    let pinv_nalgebra = || {
        let j = black_box(j);
        let jjt = j * j.transpose() + Matrix6::identity() * 1e-4;
        // As `CartesianImpedance::torque` computes it.
        let p: SMatrix<f64, 6, 7> = jjt.try_inverse().unwrap_or_else(Matrix6::zeros) * j;
        p[(0, 0)]
    };
    let jf = faer::Mat::<f64>::from_fn(6, 7, |r, c| j[(r, c)]);
    let pinv_faer = || {
        use faer::linalg::solvers::Solve;
        let j = black_box(&jf);
        let jjt = j * j.transpose() + faer::Mat::<f64>::identity(6, 6) * faer::Scale(1e-4);
        jjt.llt(faer::Side::Lower).map_or(0.0, |c| c.solve(j)[(0, 0)])
    };
    let ee = model.o_t_ee(&q);
    let hand_eye =
        Isometry3::from_parts(Translation3::new(0.06, 0.0, -0.05), UnitQuaternion::from_euler_angles(0.0, 0.0, 1.5));
    let x = Point3::new(0.6, 0.1, 0.4);
    let pose_nalgebra = || {
        let cam = black_box(ee) * black_box(hand_eye);
        cam.inverse_transform_point(&black_box(x)).z
    };
    let g = |t: &Isometry3<f64>| {
        let r = t.rotation;
        glam::DAffine3::from_rotation_translation(
            glam::DQuat::from_xyzw(r.i, r.j, r.k, r.w),
            glam::DVec3::new(t.translation.x, t.translation.y, t.translation.z),
        )
    };
    let (ee_g, he_g, x_g) = (g(&ee), g(&hand_eye), glam::DVec3::new(x.x, x.y, x.z));
    let pose_glam = || {
        let cam = black_box(ee_g) * black_box(he_g);
        cam.inverse().transform_point3(black_box(x_g)).z
    };
    // The same numbers from each library, or the comparison means nothing.
    let agree = |a: f64, b: f64| (a - b).abs() <= 1e-9 * a.abs().max(1.0);
    let (mut p1, mut p2, mut p3, mut p4) = (pinv_nalgebra, pinv_faer, pose_nalgebra, pose_glam);
    assert!(agree(p1(), p2()) && agree(p3(), p4()), "the libraries disagree");
    let rows = [
        ("pseudo_inverse_6x7", "nalgebra", measure(&mut p1)),
        ("pseudo_inverse_6x7", "faer", measure(&mut p2)),
        ("camera_pose_and_point", "nalgebra", measure(&mut p3)),
        ("camera_pose_and_point", "glam", measure(&mut p4)),
    ];
    let json: Vec<_> = rows
        .iter()
        .map(|(op, lib, (ns, allocs))| serde_json::json!({"op": op, "library": lib, "ns_per_call": (ns * 10.0).round() / 10.0, "allocations_per_call": allocs}))
        .collect();
    println!("{}", serde_json::json!({"bench": "linalg", "calls_per_round": CALLS, "rows": json}));
}
