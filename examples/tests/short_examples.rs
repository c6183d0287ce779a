//! The short examples a new user copies run as their comments say: one image through
//! the bundled weights, and the 1 kHz impedance loop on the mock arm reaching its target.

use imagemanip_sim_tools::processes::bin_dir;
use std::process::Command;

fn run(example: &str, args: &[&str]) -> String {
    let o = Command::new(bin_dir().join("examples").join(example)).args(args).output().unwrap();
    let out = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{example}: {out}{}", String::from_utf8_lossy(&o.stderr));
    out
}

#[test]
fn infer_one_image_finds_a_contact_on_the_bundled_door_and_scores_nine_views() {
    let out = run("infer_one_image", &[]);
    assert!(out.contains("network 128x128"), "{out}");
    assert_eq!(out.lines().filter(|l| l.starts_with("candidate ")).count(), 9, "{out}");
    assert_eq!(out.matches("<- next view").count(), 1, "{out}");
    // The contact's depth: the door stands in front of the camera, within the 5 m range.
    let depth: f64 = out.split("depth ").nth(1).and_then(|s| s.split(' ').next()).unwrap().parse().unwrap();
    assert!(depth > 0.1 && depth < 5.0, "{out}");
}

#[test]
fn infer_one_image_refuses_a_missing_image_by_name() {
    let o = Command::new(bin_dir().join("examples").join("infer_one_image")).arg("/nonexistent.png").output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("No such file"), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn the_impedance_loop_brings_the_mock_arm_to_its_target() {
    let out = run("impedance_on_mock_arm", &[]);
    // The error from the first tick to the last, every 0.5 s, then the final error.
    assert_eq!(out.lines().filter(|l| l.starts_with("t = ")).count(), 7, "{out}");
    assert!(out.starts_with("t = 0.0 s: position error 100.0 mm"), "{out}");
    let last = out.lines().last().unwrap();
    let mm: f64 = last.split("after 3 s: ").nth(1).and_then(|s| s.split(' ').next()).unwrap().parse().unwrap();
    // 10 cm away at the start; libfranka's gains settle within a few mm in 3 s.
    assert!(mm < 10.0, "{out}");
}
