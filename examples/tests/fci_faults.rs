//! The deployed arm process over FCI (`imagemanip-arm --robot HOST` against
//! `imagemanip-sim serve --fci HOST`), with faults injected at the emulator in the
//! middle of a camera move: 25 lost commands end the motion with
//! `communication_constraints_violation` by name, the arm recovers and takes the next
//! goal; a TCP connection closed mid-motion is a clear error, and the process stops
//! safely (it reports STOPPED and exits non-zero) instead of running on without a robot.

use imagemanip_examples::processes::{start, Proc};
use imagemanip_link::config::Config;
use imagemanip_link::messages::*;
use imagemanip_link::services::{Receiver, Sender, GOALS, HEARTBEAT, STATE, STATUS};
use imagemanip_link::{Links, Wait};
use nalgebra::Matrix4;
use std::time::{Duration, Instant};

struct Stack {
    _procs: Vec<Proc>,
    goals: Sender<ArmGoal>,
    beat: Sender<Heartbeat>,
    status: Receiver<ArmStatus>,
    state: Receiver<RobotStateMsg>,
    arm: Option<Proc>,
}

fn stack(name: &str, host: &str, faults: &[&str]) -> Stack {
    let prefix = format!("fcifault-{name}-{}", std::process::id());
    let dir = std::env::temp_dir().join(&prefix);
    let mut args = vec!["serve", "--prefix", &prefix, "--image", "64", "--fci", host];
    for f in faults {
        args.extend(["--fault", f]);
    }
    let sim = start("sim", "imagemanip-sim", &args, &dir).unwrap();
    let t = Instant::now();
    while std::net::TcpStream::connect((host, 1338)).is_err() {
        assert!(t.elapsed() < Duration::from_secs(30), "no emulator on {host}");
        std::thread::sleep(Duration::from_millis(50));
    }
    let arm = start("arm", "imagemanip-arm", &["--prefix", &prefix, "--robot", host], &dir).unwrap();
    let links = Links::new(&prefix, "test").unwrap();
    Stack {
        _procs: vec![sim],
        goals: links.sender(&GOALS).unwrap(),
        beat: links.sender(&HEARTBEAT).unwrap(),
        status: links.receiver(&STATUS).unwrap(),
        state: links.receiver(&STATE).unwrap(),
        arm: Some(arm),
    }
}

impl Stack {
    fn state(&mut self) -> RobotStateMsg {
        let t = Instant::now();
        loop {
            if let Wait::Message(m) = self.state.wait(Duration::from_millis(50), Duration::from_secs(30)).unwrap() {
                return m;
            }
            assert!(t.elapsed() < Duration::from_secs(30), "no arm state");
        }
    }

    /// A camera move 8 cm up from where the camera is: long enough (~1 s) for a fault.
    fn camera_up(&mut self, id: u64) -> ArmGoal {
        let s = self.state();
        let he = Config::load(None).unwrap().camera.hand_eye;
        let mut cam = Matrix4::from_column_slice(&s.O_T_EE) * Matrix4::from_row_slice(&he);
        cam[(2, 3)] += 0.08;
        let mut pose = [0.0; 16];
        pose.copy_from_slice(cam.as_slice());
        ArmGoal { kind: GOAL_MOVE_CAMERA, id, stamp_ns: now_ns(), pose, ..ArmGoal::default() }
    }

    /// Send `goal`, beat at 20 Hz, and collect statuses until one of `until` for it.
    fn run(&mut self, goal: ArmGoal, until: &[u32]) -> Vec<ArmStatus> {
        self.goals.send(goal).unwrap();
        let mut seen = Vec::new();
        let t = Instant::now();
        let mut beat = Instant::now() - Duration::from_secs(1);
        while t.elapsed() < Duration::from_secs(20) {
            if beat.elapsed() > Duration::from_millis(50) {
                let _ = self.beat.send(Heartbeat { layout: LAYOUT, pid: std::process::id(), stamp_ns: now_ns() });
                beat = Instant::now();
            }
            if let Wait::Message(s) = self.status.wait(Duration::from_millis(10), Duration::from_secs(60)).unwrap() {
                seen.push(s);
                if s.goal_id == goal.id && until.contains(&s.state) {
                    return seen;
                }
            }
        }
        panic!(
            "no status {until:?} for goal {}: {:?}",
            goal.id,
            seen.iter().map(|s| (s.state, s.reason().to_string())).collect::<Vec<_>>()
        );
    }
}

#[test]
fn twenty_five_lost_commands_end_the_motion_by_name_and_the_arm_goes_on() {
    let mut s = stack("drop", "127.0.5.1", &["drop-run=300:25"]);
    let g = s.camera_up(1);
    let seen = s.run(g, &[STATUS_DONE, STATUS_FAILED]);
    let last = seen.last().unwrap();
    assert_eq!(last.state, STATUS_FAILED, "{}", last.reason());
    assert!(last.reason().contains("communication_constraints_violation"), "{}", last.reason());
    // Recovered: the next goal (the run of lost commands is over) runs to the end.
    let g = s.camera_up(2);
    let seen = s.run(g, &[STATUS_DONE, STATUS_FAILED, STATUS_REFUSED]);
    let last = seen.last().unwrap();
    assert_eq!(last.state, STATUS_DONE, "{}", last.reason());
}

#[test]
fn a_connection_closed_mid_motion_is_a_clear_error_and_a_safe_stop() {
    let mut s = stack("close", "127.0.5.2", &["close-tcp=300"]);
    let g = s.camera_up(1);
    let seen = s.run(g, &[STATUS_DONE, STATUS_FAILED, STATUS_STOPPED]);
    let last = seen.last().unwrap();
    assert_ne!(last.state, STATUS_DONE);
    let reasons: Vec<String> = seen.iter().map(|x| x.reason().to_string()).collect();
    assert!(
        reasons.iter().any(|r| r.contains("closed the command connection") || r.contains("no robot state")),
        "{reasons:?}"
    );
    // The process does not run on without its robot: STOPPED, then a non-zero exit.
    let t = Instant::now();
    let mut arm = s.arm.take().unwrap();
    let code = loop {
        if let Some(c) = arm.child.try_wait().unwrap() {
            break c;
        }
        assert!(t.elapsed() < Duration::from_secs(10), "imagemanip-arm still runs without its robot");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(code.code(), Some(2));
}
