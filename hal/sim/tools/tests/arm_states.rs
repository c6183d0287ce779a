//! The arm process on its simulator backend, with this test as the simulator: the
//! states it is sent are the test's (iceoryx2, `sim/robot/state`), and every torque it
//! commands is recorded. A wrong-layout goal, NaN robot states mid-motion, a state
//! stream that stalls mid-motion and one that stalls while idle: each is refused or
//! ended safely with the reason, no torque it sends is non-finite, and the states it
//! publishes carry their true age.

mod support;

use imagemanip_hal::model::kinematics::to_column_major;
use imagemanip_hal::model::params::Q_HOME;
use imagemanip_hal::{Panda, Vector7};
use imagemanip_link::messages::*;
use imagemanip_link::services::*;
use imagemanip_link::{Links, Wait};
use imagemanip_sim_tools::processes::{start, Proc};
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// What the fake simulator does with its states.
const SEND: u32 = 0;
const NAN_Q: u32 = 1;
const SILENT: u32 = 2;

/// A robot that holds still at home: answers each command with the next state (the
/// arm process's lock-step), publishes at 1 kHz between motions, and does as `mode` says.
struct FakeSim {
    mode: Arc<AtomicU32>,
    /// Commands received, and how many of them had a non-finite torque.
    commands: Arc<AtomicU64>,
    bad_torques: Arc<AtomicU64>,
    stop: Arc<AtomicU32>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl FakeSim {
    fn start(prefix: &str) -> Self {
        let (mode, commands, bad_torques, stop) = (
            Arc::new(AtomicU32::new(SEND)),
            Arc::new(AtomicU64::new(0)),
            Arc::new(AtomicU64::new(0)),
            Arc::new(AtomicU32::new(0)),
        );
        let (m, c, b, s) = (mode.clone(), commands.clone(), bad_torques.clone(), stop.clone());
        let prefix = prefix.to_string();
        let thread = std::thread::spawn(move || {
            let links = Links::new(&prefix, "fake-sim").unwrap();
            let tx = links.sender::<RobotStateMsg>(&SIM_STATE).unwrap();
            let mut rx = links.receiver::<TorqueCommand>(&SIM_COMMAND).unwrap();
            let q = Vector7::from(Q_HOME);
            let home = RobotStateMsg {
                q: Q_HOME,
                O_T_EE: to_column_major(&Panda::default().o_t_ee(&q)),
                robot_mode: 1,
                ..RobotStateMsg::default()
            };
            let (mut seq, mut received) = (0u64, 0u64);
            let mut next = Instant::now();
            while s.load(Ordering::Relaxed) == 0 {
                let cmd = match rx.wait(Duration::from_micros(200), Duration::from_secs(3600)) {
                    Ok(Wait::Message(cmd)) => Some(cmd),
                    _ => None,
                };
                // A command with a non-finite torque is dropped on receipt, and counted.
                received += cmd.is_some() as u64;
                c.store(received + rx.malformed(), Ordering::Relaxed);
                b.store(rx.malformed(), Ordering::Relaxed);
                let answered = cmd.is_some_and(|cmd| cmd.answers == seq);
                if !(answered || Instant::now() >= next) {
                    continue;
                }
                next = Instant::now() + Duration::from_millis(1);
                let mut st = RobotStateMsg { sequence: seq + 1, stamp_ns: now_ns(), ..home };
                match m.load(Ordering::Relaxed) {
                    SILENT => continue,
                    NAN_Q => st.q[2] = f64::NAN,
                    _ => {}
                }
                seq += 1;
                let _ = tx.send(st);
            }
        });
        Self { mode, commands, bad_torques, stop, thread: Some(thread) }
    }
}

impl Drop for FakeSim {
    fn drop(&mut self) {
        self.stop.store(1, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct Harness {
    sim: FakeSim,
    arm: Proc,
    goals: Sender<ArmGoal>,
    beat: Sender<Heartbeat>,
    status: Receiver<ArmStatus>,
    state: Receiver<RobotStateMsg>,
}

fn harness(name: &str) -> Harness {
    let prefix = format!("armstates-{name}-{}", std::process::id());
    let dir = std::env::temp_dir().join(&prefix);
    let sim = FakeSim::start(&prefix);
    let arm = start("arm", "imagemanip-arm", &["--prefix", &prefix], &dir).unwrap();
    let links = Links::new(&prefix, "test").unwrap();
    let mut h = Harness {
        sim,
        arm,
        goals: links.sender(&GOALS).unwrap(),
        beat: links.sender(&HEARTBEAT).unwrap(),
        status: links.receiver(&STATUS).unwrap(),
        state: links.receiver(&STATE).unwrap(),
    };
    h.arm_state();
    h
}

impl Harness {
    fn arm_state(&mut self) -> RobotStateMsg {
        support::next_state(&mut self.state)
    }

    /// A camera move 8 cm up: the fake robot never gets there, so it runs until a fault.
    fn camera_up(&mut self, id: u64) -> ArmGoal {
        support::camera_up(&self.arm_state(), id)
    }

    /// Send `goal` as its runtime and collect statuses until one of `until` for it;
    /// `during(sim, seen)` runs on every pass (to inject a fault mid-motion).
    fn run(&mut self, goal: ArmGoal, until: &[u32], during: &mut dyn FnMut(&FakeSim, &[ArmStatus])) -> Vec<ArmStatus> {
        let sim = &self.sim;
        support::run_goal(&self.goals, &self.beat, &mut self.status, goal, until, &mut |seen| during(sim, seen))
    }

    /// Once a motion runs, switch the fake robot to `mode` after `after`.
    fn fault_mid_motion(&mut self, mode: u32, after: Duration) -> (Vec<ArmStatus>, Instant) {
        let g = self.camera_up(1);
        let mut running_since = None;
        let mut faulted = None;
        let seen = self.run(
            g,
            &[GoalStatus::Failed as u32, GoalStatus::Stopped as u32, GoalStatus::Done as u32],
            &mut |sim, seen| {
                if running_since.is_none() && seen.iter().any(|s| s.state == GoalStatus::Running as u32) {
                    running_since = Some(Instant::now());
                }
                if let (Some(t), None) = (running_since, faulted) {
                    if t.elapsed() >= after {
                        sim.mode.store(mode, Ordering::Relaxed);
                        faulted = Some(Instant::now());
                    }
                }
            },
        );
        (seen, faulted.expect("the motion ran until the fault"))
    }
}

fn last_reason(seen: &[ArmStatus]) -> (u32, String) {
    let s = seen.last().unwrap();
    (s.state, s.reason().to_string())
}

#[test]
fn a_goal_of_another_layout_is_refused_by_its_layout() {
    let mut h = harness("layout");
    let g = ArmGoal { layout: 1, ..h.camera_up(7) };
    let seen = h.run(g, &[GoalStatus::Refused as u32, GoalStatus::Running as u32], &mut |_, _| {});
    let (state, reason) = last_reason(&seen);
    assert_eq!(state, GoalStatus::Refused as u32, "{reason}");
    assert!(reason.contains("malformed goal dropped: layout 1"), "{reason}");
    // It is not obeyed, and the arm still takes the next, well-formed goal.
    let g = h.camera_up(8);
    let seen = h.run(g, &[GoalStatus::Running as u32, GoalStatus::Refused as u32], &mut |_, _| {});
    assert_eq!(last_reason(&seen).0, GoalStatus::Running as u32, "{:?}", last_reason(&seen));
}

#[test]
fn nan_robot_states_mid_motion_are_dropped_and_end_the_motion_without_a_nan_torque() {
    let mut h = harness("nan");
    let (seen, faulted) = h.fault_mid_motion(NAN_Q, Duration::from_millis(200));
    let ended = faulted.elapsed();
    let (state, reason) = last_reason(&seen);
    assert_eq!(state, GoalStatus::Failed as u32, "{reason}");
    assert!(reason.contains("malformed dropped: q not finite"), "{reason}");
    assert!(ended < Duration::from_secs(1), "the motion ended {ended:?} after the NaN states began");
    assert!(h.sim.commands.load(Ordering::Relaxed) > 50, "the motion ran");
    assert_eq!(h.sim.bad_torques.load(Ordering::Relaxed), 0, "a non-finite torque was commanded");
    // No NaN state was passed on: what the arm publishes is what it was sent before.
    std::thread::sleep(Duration::from_millis(50));
    while let Ok(Some(s)) = h.state.next() {
        assert!(s.q.iter().all(|q| q.is_finite()));
    }
}

#[test]
fn a_state_stream_that_stalls_mid_motion_ends_it_and_published_states_keep_their_age() {
    let mut h = harness("stall");
    let (seen, faulted) = h.fault_mid_motion(SILENT, Duration::from_millis(200));
    let (state, reason) = last_reason(&seen);
    assert_eq!(state, GoalStatus::Failed as u32, "{reason}");
    assert!(reason.contains("no simulator state"), "{reason}");
    assert!(faulted.elapsed() < Duration::from_secs(1), "ended {:?} after the stall", faulted.elapsed());
    // The arm republishes the last state it has, stamped when it was measured: its age
    // grows, so no subscriber takes it for a live robot.
    std::thread::sleep(Duration::from_millis(100));
    let s = h.arm_state();
    let age = Duration::from_nanos(now_ns() - s.stamp_ns);
    assert!(age >= Duration::from_millis(100), "a republished state claims to be {age:?} old");
}

#[test]
fn a_state_stream_that_stalls_while_idle_stops_the_arm_process_with_the_reason() {
    let mut h = harness("idle");
    h.sim.mode.store(SILENT, Ordering::Relaxed);
    let stalled = Instant::now();
    // Read as the runtime would, while it runs: a status is gone with its publisher.
    let mut reasons = Vec::new();
    let code = loop {
        while let Ok(Some(s)) = h.status.next() {
            reasons.push((s.state, s.reason().to_string()));
        }
        if let Some(c) = h.arm.child.try_wait().unwrap() {
            break c.code();
        }
        assert!(stalled.elapsed() < Duration::from_secs(10), "the arm process runs on without states");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(code, Some(2));
    assert!(stalled.elapsed() >= Duration::from_secs(1), "gone before the 1 s robot timeout");
    assert!(
        reasons.iter().any(|(k, r)| *k == GoalStatus::Stopped as u32 && r.contains("robot lost: no simulator state")),
        "{reasons:?}"
    );
}
