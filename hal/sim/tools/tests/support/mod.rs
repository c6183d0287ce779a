//! The deployed arm process driven as the runtime would drive it: goals and heartbeats
//! in, statuses and states out (iceoryx2); `stack` runs it over FCI against the
//! emulator.
#![allow(dead_code)]

use imagemanip_link::config::DeployConfig;
use imagemanip_link::messages::*;
use imagemanip_link::services::{Receiver, Sender, GOALS, HEARTBEAT, STATE, STATUS};
use imagemanip_link::{Links, Wait};
use imagemanip_sim_tools::processes::{start, Proc};
use nalgebra::Matrix4;
use std::time::{Duration, Instant};

pub struct Stack {
    _procs: Vec<Proc>,
    pub goals: Sender<ArmGoal>,
    pub beat: Sender<Heartbeat>,
    pub status: Receiver<ArmStatus>,
    pub state: Receiver<RobotStateMsg>,
    pub arm: Option<Proc>,
}

pub fn stack(name: &str, host: &str, faults: &[&str]) -> Stack {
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
    let mut s = Stack {
        _procs: vec![sim],
        goals: links.sender(&GOALS).unwrap(),
        beat: links.sender(&HEARTBEAT).unwrap(),
        status: links.receiver(&STATUS).unwrap(),
        state: links.receiver(&STATE).unwrap(),
        arm: Some(arm),
    };
    // The arm process is up (and subscribed to its goals) once its state flows.
    s.state();
    s
}

/// The next state the arm process publishes (panics after 30 s without one).
pub fn next_state(rx: &mut Receiver<RobotStateMsg>) -> RobotStateMsg {
    let t = Instant::now();
    loop {
        if let Wait::Message(m) = rx.wait(Duration::from_millis(50), Duration::from_secs(30)).unwrap() {
            return m;
        }
        assert!(t.elapsed() < Duration::from_secs(30), "no arm state");
    }
}

/// A camera move 8 cm up from where the camera is in `s`: long enough (~1 s) for a fault.
pub fn camera_up(s: &RobotStateMsg, id: u64) -> ArmGoal {
    let he = DeployConfig::load(None).unwrap().camera.hand_eye;
    let mut cam = Matrix4::from_column_slice(&s.O_T_EE) * Matrix4::from_row_slice(&he);
    cam[(2, 3)] += 0.08;
    let mut pose = [0.0; 16];
    pose.copy_from_slice(cam.as_slice());
    ArmGoal { kind: GoalKind::MoveCamera as u32, id, stamp_ns: now_ns(), pose, ..ArmGoal::default() }
}

/// Send `goal`, beat at 20 Hz as its runtime, and collect statuses until one of `until`
/// for it; `during(seen)` runs on every pass (to inject a fault mid-motion).
pub fn run_goal(
    goals: &Sender<ArmGoal>,
    beat: &Sender<Heartbeat>,
    status: &mut Receiver<ArmStatus>,
    goal: ArmGoal,
    until: &[u32],
    during: &mut dyn FnMut(&[ArmStatus]),
) -> Vec<ArmStatus> {
    goals.send(goal).unwrap();
    let mut seen = Vec::new();
    let t = Instant::now();
    let mut last_beat = Instant::now() - Duration::from_secs(1);
    while t.elapsed() < Duration::from_secs(20) {
        if last_beat.elapsed() > Duration::from_millis(50) {
            let _ = beat.send(Heartbeat { layout: LAYOUT, pid: std::process::id(), stamp_ns: now_ns() });
            last_beat = Instant::now();
        }
        during(&seen);
        if let Wait::Message(s) = status.wait(Duration::from_millis(5), Duration::from_secs(60)).unwrap() {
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

impl Stack {
    pub fn state(&mut self) -> RobotStateMsg {
        next_state(&mut self.state)
    }

    pub fn camera_up(&mut self, id: u64) -> ArmGoal {
        camera_up(&self.state(), id)
    }

    /// Wait up to `timeout` for the arm process to exit; its exit code.
    pub fn arm_exit(&mut self, timeout: Duration) -> Option<i32> {
        let t = Instant::now();
        let arm = self.arm.as_mut().unwrap();
        loop {
            if let Some(c) = arm.child.try_wait().unwrap() {
                return c.code();
            }
            assert!(t.elapsed() < timeout, "imagemanip-arm still runs after {timeout:?}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Send `goal`, beat at 20 Hz, and collect statuses until one of `until` for it.
    pub fn run(&mut self, goal: ArmGoal, until: &[u32]) -> Vec<ArmStatus> {
        run_goal(&self.goals, &self.beat, &mut self.status, goal, until, &mut |_| {})
    }
}
