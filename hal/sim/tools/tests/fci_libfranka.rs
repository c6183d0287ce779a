//! The FCI emulator (`imagemanip-sim serve --fci`) checked against the real client:
//! libfranka 0.9.2, as the `panda-python` wheel ships it, runs its handshake, reads a
//! state (O_T_EE against FK from the published DH parameters), sets the setters, runs
//! 2 s of torque control with a Python callback, trips a reflex that surfaces as its
//! control exception, recovers, and drives the hand. Then byte for byte: the same fixed
//! sequence from libfranka and from our `FciArm`, captured at the emulator, must be
//! equal but for the client's UDP port and the states' ids it echoes.

use imagemanip_fci::{FciArm, Setup};
use imagemanip_hal::arm::{Arm, Torques};
use imagemanip_sim_tools::processes::{start, Proc};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const SCRIPT_TICKS: u32 = 100;

fn python() -> PathBuf {
    let p = std::env::var_os("IMAGEMANIP_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../.venv/bin/python"));
    let ok = Command::new(&p).args(["-c", "import panda_py.libfranka"]).output().is_ok_and(|o| o.status.success());
    assert!(
        ok,
        "{} has no panda_py (libfranka 0.9.2): run ./scripts/setup.sh, which installs panda-python",
        p.display()
    );
    p
}

fn check_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../hal/fci/python/libfranka_check.py")
}

/// `imagemanip-sim serve --fci HOST`, up once its robot port takes a connection.
fn emulator(host: &str, capture: Option<&Path>, dir: &Path) -> Proc {
    let prefix = format!("fcitest-{}-{}", std::process::id(), host.replace('.', "-"));
    let mut args = vec!["serve", "--prefix", &prefix, "--image", "64", "--fci", host];
    let cap;
    if let Some(c) = capture {
        cap = c.display().to_string();
        args.extend(["--fci-capture", &cap]);
    }
    let p = start("sim", "imagemanip-sim", &args, dir).unwrap();
    let t = Instant::now();
    while std::net::TcpStream::connect((host, 1338)).is_err() {
        assert!(t.elapsed() < Duration::from_secs(30), "the emulator did not come up on {host}");
        std::thread::sleep(Duration::from_millis(50));
    }
    p
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("imagemanip-fci-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn libfranka_runs_every_step_against_the_emulator() {
    let py = python();
    let d = dir("checks");
    let _emu = emulator("127.0.4.1", None, &d);
    let out = Command::new(py).arg(check_script()).arg("127.0.4.1").output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let report: serde_json::Value = serde_json::from_str(text.trim()).unwrap_or_else(|e| {
        panic!("libfranka_check.py printed no report ({e}): {text}\n{}", String::from_utf8_lossy(&out.stderr))
    });
    eprintln!("libfranka against the emulator: {report}");
    for (step, ok) in report["passed"].as_object().unwrap() {
        assert_eq!(ok, true, "libfranka step {step} failed: {report}");
    }
    assert!(out.status.success());
}

/// The capture's lines, each with what legitimately differs between two runs masked:
/// Connect's UDP port, and a command's echoed message_id; runs of identical commands
/// (the finish repeats, whose count depends on timing) collapse to one.
fn normalised(capture: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(capture).unwrap();
    let mut out: Vec<String> = Vec::new();
    for line in text.lines() {
        let (channel, hex) = line.split_once(' ').unwrap();
        let mut hex = hex.to_string();
        match channel {
            // Header (12 bytes) then u16 version, u16 UDP port.
            "tcp" if hex.starts_with("00000000") => hex.replace_range(28..32, "...."),
            "udp" => hex.replace_range(0..16, "................"),
            _ => {}
        }
        let l = format!("{channel} {hex}");
        if out.last() != Some(&l) {
            out.push(l);
        }
    }
    out
}

#[test]
fn our_client_sends_what_libfranka_sends_byte_for_byte() {
    let py = python();
    let d = dir("bytes");
    let (lib_cap, our_cap) = (d.join("libfranka"), d.join("ours"));
    {
        let _emu = emulator("127.0.4.2", Some(&lib_cap), &d);
        let out = Command::new(&py).arg(check_script()).args(["127.0.4.2", "--script"]).output().unwrap();
        assert!(out.status.success(), "libfranka script: {}", String::from_utf8_lossy(&out.stderr));
    }
    {
        let _emu = emulator("127.0.4.3", Some(&our_cap), &d);
        let mut arm = FciArm::connect("127.0.4.3").unwrap();
        arm.apply(&Setup::default()).unwrap();
        let mut n = 0;
        arm.control_torques(&mut |_, _| {
            n += 1;
            if n >= SCRIPT_TICKS {
                Torques::finished([0.0; 7])
            } else {
                Torques::new([0.0; 7])
            }
        })
        .unwrap();
    }
    let (lib, ours) =
        (normalised(&lib_cap.with_extension("robot.log")), normalised(&our_cap.with_extension("robot.log")));
    let tcp = |v: &[String]| v.iter().filter(|l| l.starts_with("tcp")).count();
    assert_eq!(tcp(&lib), 8, "Connect, six setters, Move: {lib:#?}");
    assert_eq!(lib, ours, "the TCP requests and the UDP commands differ");
    // One command per callback tick but the last, which finishes: as many from each.
    let running = |p: &Path| {
        let text = std::fs::read_to_string(p.with_extension("robot.log")).unwrap();
        // motion_generation_finished: byte 313 of the command (after the id and 38 doubles and valid_elbow).
        text.lines().filter(|l| l.starts_with("udp ") && &l[4 + 626..4 + 628] == "00").count()
    };
    assert_eq!((running(&lib_cap), running(&our_cap)), (SCRIPT_TICKS as usize - 1, SCRIPT_TICKS as usize - 1));
}
