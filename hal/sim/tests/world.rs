//! The world against independent references: rendered depth and labels against
//! MuJoCo's ray caster, the external-force estimate against a known applied force,
//! the generator's determinism, and the oracle succeeding on every category.

use imagemanip_hal::camera::HandEye;
use imagemanip_sim::camera::BACKGROUND;
use imagemanip_sim::episode::{EpisodeSpec, SimEpisode};
use imagemanip_sim::{policy, Category, Primitive, SceneSpec, World};
use nalgebra::{Point3, Vector3};

fn spec(category: Category, task: Primitive, seed: u64) -> EpisodeSpec {
    EpisodeSpec { task, category, seed, long: false, image: 128 }
}

#[test]
fn depth_and_labels_agree_with_ray_casts() {
    for (c, seed) in [(Category::Door, 1), (Category::Drawer, 2), (Category::Oven, 3)] {
        let e = SimEpisode::new(spec(c, Primitive::Pull, seed)).unwrap();
        let mut w = e.world.borrow_mut();
        let cap = w.capture().unwrap();
        let k = cap.info.intrinsics;
        let pose = w.camera_pose();
        let (mut checked, mut on_object) = (0, 0);
        let (width, height) = (cap.info.width as usize, cap.info.height as usize);
        for v in (4..height).step_by(9) {
            for u in (4..width).step_by(9) {
                let i = v * width + u;
                let dir_cam = Vector3::new((u as f64 + 0.5 - k.cx) / k.fx, (v as f64 + 0.5 - k.cy) / k.fy, 1.0);
                let dir = pose.rotation * dir_cam;
                let Some((t, geom)) = w.ray(&pose.translation.vector, &dir) else { continue };
                // mj_ray's t is along dir (z component 1 in the camera): t is the z-depth.
                let d = cap.depth[i] as f64;
                if (d - t).abs() > 2e-3 + 2e-3 * t {
                    // Pixel edges: the rasteriser and the ray may hit different faces.
                    let near_edge = [(0i64, 1i64), (1, 0), (0, -1), (-1, 0)].iter().any(|(dv, du)| {
                        let j = ((v as i64 + dv) * width as i64 + u as i64 + du) as usize;
                        (cap.depth[j] as f64 - t).abs() < 5e-3
                    });
                    assert!(near_edge, "{c:?} pixel ({v},{u}): rendered depth {d:.4} vs ray {t:.4}");
                    continue;
                }
                checked += 1;
                let label = w.label_of(geom);
                if label != BACKGROUND {
                    on_object += 1;
                    assert_eq!(
                        cap.labels[i], label,
                        "{c:?} pixel ({v},{u}) labelled {} but the ray hits geom {geom}",
                        cap.labels[i]
                    );
                }
            }
        }
        assert!(checked > 150 && on_object > 50, "{c:?}: {checked} pixels checked, {on_object} on the object");
    }
}

#[test]
fn the_external_force_estimate_finds_a_force_applied_at_the_tcp() {
    let mut w =
        World::new(SceneSpec::generate(Category::Door, Primitive::Push, 0, 64), HandEye::wrist_default()).unwrap();
    let q = w.q();
    w.idle(&q, 300);
    let applied = Vector3::new(4.0, -3.0, 6.0);
    w.set_tcp_force(applied);
    w.idle(&q, 800);
    let s = w.sense();
    let est = Vector3::new(s.O_F_ext_hat_K[0], s.O_F_ext_hat_K[1], s.O_F_ext_hat_K[2]);
    assert!((est - applied).norm() < 0.05 * applied.norm(), "applied {applied:?}, estimated {est:?}");
    w.set_tcp_force(Vector3::zeros());
    w.idle(&q, 800);
    let s = w.sense();
    let est = Vector3::new(s.O_F_ext_hat_K[0], s.O_F_ext_hat_K[1], s.O_F_ext_hat_K[2]);
    assert!(est.norm() < 0.2, "force gone, estimate still {est:?}");
}

#[test]
fn a_seed_fixes_the_episode() {
    let a = SceneSpec::generate(Category::Drawer, Primitive::Pull, 42, 64);
    let b = SceneSpec::generate(Category::Drawer, Primitive::Pull, 42, 64);
    assert_eq!(serde_json::to_string(&a).unwrap(), serde_json::to_string(&b).unwrap());
    let c = SceneSpec::generate(Category::Drawer, Primitive::Pull, 43, 64);
    assert_ne!(serde_json::to_string(&a).unwrap(), serde_json::to_string(&c).unwrap());
    let run = || {
        let mut e = SimEpisode::new(spec(Category::Door, Primitive::Pull, 5)).unwrap();
        let a = policy::oracle(&e.world.borrow().truth(), Primitive::Pull, false);
        e.execute(&a).unwrap().1.displacement
    };
    assert_eq!(run(), run());
}

/// What an action did, to the bit: the outcome and where the arm and the part ended.
fn outcome_bits(e: &mut SimEpisode, a: &imagemanip_hal::executor::Action) -> (String, Vec<u64>) {
    let (_, r) = e.execute(a).unwrap();
    let w = e.world.borrow();
    let mut bits: Vec<u64> = w.q().iter().map(|x| x.to_bits()).collect();
    bits.extend([w.part_position().to_bits(), r.displacement.to_bits(), w.time().to_bits()]);
    (format!("{r:?}"), bits)
}

#[test]
fn an_action_from_a_restored_snapshot_is_the_action_from_a_fresh_episode() {
    for (c, task, seed) in [(Category::Door, Primitive::Pull, 3), (Category::Drawer, Primitive::Push, 4)] {
        // The same scene set up twice; one camera move each, as collect does before acting.
        let fresh = || {
            let mut e = SimEpisode::new(spec(c, task, seed)).unwrap();
            let cam = e.global_view(1);
            let _ = e.move_camera(&cam);
            e
        };
        let oracle = policy::oracle(&fresh().world.borrow().truth(), task, false);
        let shifted =
            imagemanip_hal::executor::Action { contact: oracle.contact + Vector3::new(0.0, 0.03, 0.0), ..oracle };
        let mut e = fresh();
        let start = e.snapshot();
        let first = outcome_bits(&mut e, &shifted);
        assert!(first.0.contains("steps"), "{first:?}");
        e.restore(&start);
        let second = outcome_bits(&mut e, &oracle);
        // The second action, tried after a restore, ends exactly as in a fresh episode,
        // and so does the first tried again.
        assert_eq!(second, outcome_bits(&mut fresh(), &oracle), "{c:?} {task:?}");
        e.restore(&start);
        assert_eq!(outcome_bits(&mut e, &shifted), first, "{c:?} {task:?}");
        assert_ne!(first.1, second.1, "two different actions ended alike");
    }
}

#[test]
fn the_oracle_moves_every_category() {
    let mut failures = Vec::new();
    let mut n = 0;
    for c in Category::ALL {
        for task in [Primitive::Push, Primitive::Pull] {
            for seed in 0..3 {
                n += 1;
                let mut e = SimEpisode::new(spec(c, task, seed)).unwrap();
                let a = policy::oracle(&e.world.borrow().truth(), task, false);
                let (_, r) = e.execute(&a).unwrap();
                // Success is the part's own joint, and it moved the way the task says.
                let opened = r.displacement > 0.0;
                if !r.success || opened != (task == Primitive::Pull) {
                    failures.push(format!("{c:?} {task:?} seed {seed}: {r:?}"));
                }
            }
        }
    }
    assert!(failures.len() <= 1, "{} of {n} oracle episodes failed:\n{}", failures.len(), failures.join("\n"));
}

#[test]
fn the_oracle_pulls_a_door_open_in_long_horizon_mode() {
    let mut e = SimEpisode::new(EpisodeSpec { long: true, ..spec(Category::Door, Primitive::Pull, 7) }).unwrap();
    let a = policy::oracle(&e.world.borrow().truth(), Primitive::Pull, true);
    let (_, r) = e.execute(&a).unwrap();
    assert!(r.success && r.displacement > 0.1, "{r:?}");
}

#[test]
fn long_horizon_pushes_end_at_the_parts_stop_not_in_a_reflex() {
    // Drawers pushed shut and fridge doors pushed closed: the loop pressed on at ~0.4
    // m/s and the part's stop tripped the 60 N reflex in about half of these seeds.
    let mut failures = Vec::new();
    for (c, seed) in (1_000_000..1_000_006).flat_map(|s| [(Category::Drawer, s), (Category::Fridge, s)]) {
        let mut e = SimEpisode::new(EpisodeSpec { long: true, ..spec(c, Primitive::Push, seed) }).unwrap();
        let a = policy::oracle(&e.world.borrow().truth(), Primitive::Push, true);
        let (_, r) = e.execute(&a).unwrap();
        if !r.success || r.robot_abort {
            failures.push(format!("{c:?} {seed}: {r:?}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn the_camera_pose_is_the_arms_pose_times_the_hand_eye_transform() {
    let e = SimEpisode::new(spec(Category::Fridge, Primitive::Push, 0)).unwrap();
    let w = e.world.borrow();
    let from_arm = imagemanip_hal::camera::camera_pose(&w.sense(), &w.hand_eye);
    let from_sim = w.camera_pose();
    assert!((from_arm.translation.vector - from_sim.translation.vector).norm() < 1e-9);
    assert!(from_arm.rotation.angle_to(&from_sim.rotation) < 1e-9);
    // And the global view looks at the object: its front centre projects inside the image.
    let p = from_sim.inverse_transform_point(&Point3::from(Vector3::from(w.spec.object.front)));
    assert!(p.z > 0.3 && (p.x / p.z).abs() < 0.35 && (p.y / p.z).abs() < 0.35, "{p:?}");
}
