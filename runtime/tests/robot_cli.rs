//! `imagemanip robot fk` against an independent DH computation (to 1e-9), and its
//! refusals.

#[path = "../../tests/support/dh.rs"]
mod dh;

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};
use std::process::Command;

fn run(args: &[&str]) -> (i32, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_imagemanip")).args(args).output().unwrap();
    (o.status.code().unwrap_or(-1), String::from_utf8(o.stdout).unwrap(), String::from_utf8(o.stderr).unwrap())
}

#[test]
fn fk_agrees_with_an_independent_dh_computation() {
    let configs = [
        [0.0, -FRAC_PI_4, 0.0, -3.0 * FRAC_PI_4, 0.0, FRAC_PI_2, FRAC_PI_4],
        [0.3, -0.5, 0.2, -2.0, 0.1, 1.5, 0.4],
        [-1.2, 0.9, -2.1, -0.5, 2.3, 3.1, -2.5],
    ];
    for q in configs {
        let qs = q.map(|v| v.to_string()).join(",");
        for (frame, tip) in [("ee", dh::Tip::Tcp), ("flange", dh::Tip::Flange)] {
            let (code, out, err) = run(&["robot", "fk", "--q", &qs, "--frame", frame]);
            assert_eq!(code, 0, "{err}");
            let got: Vec<f64> = out.split_whitespace().map(|s| s.parse().unwrap()).collect();
            assert_eq!(got.len(), 16);
            let want = dh::independent_fk_to(&q, tip);
            for r in 0..4 {
                for c in 0..4 {
                    assert!(
                        (got[r * 4 + c] - want[r][c]).abs() < 1e-9,
                        "{frame} ({r},{c}): {} vs {}",
                        got[r * 4 + c],
                        want[r][c]
                    );
                }
            }
        }
    }
}

#[test]
fn gravity_prints_seven_torques() {
    let (code, out, err) = run(&["robot", "gravity", "--q", "0,-0.785,0,-2.356,0,1.571,0.785"]);
    assert_eq!(code, 0, "{err}");
    let g: Vec<f64> = out.split_whitespace().map(|s| s.parse().unwrap()).collect();
    assert_eq!(g.len(), 7);
    // At home the shoulder (joint 2) and elbow (joint 4) carry the arm; joint 1 carries nothing.
    assert!(g[0].abs() < 1e-9 && g[1].abs() > 1.0 && g[3].abs() > 1.0, "{g:?}");
}

#[test]
fn bad_joint_vectors_are_refused_with_exit_2() {
    for q in ["1,2,3", "0,0,0,-1,0,1,nan", "0,0,0,-1,0,1,x"] {
        let (code, _, err) = run(&["robot", "fk", "--q", q]);
        assert_eq!(code, 2, "{q}: {err}");
        assert!(err.contains("error"), "{q}: {err}");
    }
}
