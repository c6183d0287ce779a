//! The arm process refuses what it must not obey and ends safely when asked to end,
//! driven over iceoryx2 as the runtime drives it (the arm over FCI to the emulator):
//! a contact inside the workspace whose pre-contact pose or approach is not, NaN and
//! Inf in a goal, a reflection for a rotation, a stale or future goal, a second motion
//! goal while one runs, heartbeats from a process it does not serve; SIGTERM mid-motion
//! and while idle.

mod support;

use imagemanip_link::messages::*;
use std::time::Duration;
use support::stack;

fn execute(id: u64, contact: [f64; 3], rotation: [f64; 9], long: bool) -> ArmGoal {
    ArmGoal {
        kind: GoalKind::Execute as u32,
        id,
        stamp_ns: now_ns(),
        contact,
        rotation,
        primitive: imagemanip_hal::executor::Primitive::Push as u32,
        long_horizon: long as u32,
        ..ArmGoal::default()
    }
}

/// [forward, left, up] with up = +z (approaching from below) and up = -z (from above).
const UP_Z: [f64; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
const DOWN_Z: [f64; 9] = [1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0];

#[test]
fn goals_that_would_leave_the_workspace_or_are_not_finite_are_refused_by_name() {
    let mut s = stack("refuse", "127.0.5.3", &[]);
    let refused = |s: &mut support::Stack, g: ArmGoal| {
        let seen = s.run(
            g,
            &[
                GoalStatus::Refused as u32,
                GoalStatus::Running as u32,
                GoalStatus::Done as u32,
                GoalStatus::Failed as u32,
            ],
        );
        let last = *seen.last().unwrap();
        assert_eq!(last.state, GoalStatus::Refused as u32, "goal {}: {}", g.id, last.reason());
        last.reason().to_string()
    };
    // X inside the box (z 0.05 > 0.02), approached from below: the pre-contact pose is
    // 0.10 m under it, under the table.
    let r = refused(&mut s, execute(1, [0.5, 0.0, 0.05], UP_Z, false));
    assert!(r.contains("pre-contact pose") && r.contains("outside the workspace"), "{r}");
    // From above near the top: the approach's 0.15 m past X leaves the box (z max 1.3).
    let r = refused(&mut s, execute(2, [0.5, 0.0, 1.2], DOWN_Z, false));
    assert!(r.contains("outside the workspace"), "{r}");
    // Well inside for a short push, but not for the long-horizon path around it.
    let r = refused(&mut s, execute(3, [0.5, 0.6, 0.5], DOWN_Z, true));
    assert!(r.contains("long-horizon"), "{r}");
    for bad in [f64::NAN, f64::INFINITY] {
        let r = refused(&mut s, execute(4, [0.5, bad, 0.5], DOWN_Z, false));
        assert!(r.contains("not finite"), "{r}");
        let mut rot = DOWN_Z;
        rot[4] = bad;
        let r = refused(&mut s, execute(5, [0.5, 0.0, 0.5], rot, false));
        assert!(r.contains("not finite"), "{r}");
        let mut g = s.camera_up(6);
        g.pose[13] = bad;
        let r = refused(&mut s, g);
        assert!(r.contains("camera pose not finite"), "{r}");
    }
    // A reflection (det -1) is orthonormal but no rotation.
    let mirror = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0];
    let r = refused(&mut s, execute(7, [0.5, 0.0, 0.5], mirror, false));
    assert!(r.contains("not a rotation"), "{r}");
    // And the arm still takes a sane goal after all of them.
    let g = s.camera_up(8);
    let seen = s.run(g, &[GoalStatus::Done as u32, GoalStatus::Failed as u32, GoalStatus::Refused as u32]);
    assert_eq!(seen.last().unwrap().state, GoalStatus::Done as u32, "{}", seen.last().unwrap().reason());
}

#[test]
fn sigterm_mid_motion_holds_stops_and_exits_zero() {
    let mut s = stack("sigterm", "127.0.5.4", &[]);
    let g = s.camera_up(1);
    s.goals.send(g).unwrap();
    // Let the motion start, then ask the process to end as systemd would.
    let t = std::time::Instant::now();
    loop {
        if let imagemanip_link::Wait::Message(st) =
            s.status.wait(Duration::from_millis(10), Duration::from_secs(10)).unwrap()
        {
            if st.state == GoalStatus::Running as u32 {
                break;
            }
        }
        assert!(t.elapsed() < Duration::from_secs(10), "the motion did not start");
    }
    std::thread::sleep(Duration::from_millis(150));
    let pid = s.arm.as_ref().unwrap().child.id() as i32;
    // SAFETY: a signal to our own child.
    unsafe { libc::kill(pid, libc::SIGTERM) };
    assert_eq!(s.arm_exit(Duration::from_secs(5)), Some(0));
    let mut reasons = Vec::new();
    while let Ok(Some(st)) = s.status.next() {
        reasons.push((st.state, st.reason().to_string()));
    }
    assert!(reasons.iter().any(|(k, r)| *k == GoalStatus::Holding as u32 && r.contains("SIGTERM")), "{reasons:?}");
    assert!(reasons.iter().any(|(k, r)| *k == GoalStatus::Stopped as u32 && r.contains("SIGTERM")), "{reasons:?}");
}

#[test]
fn sigint_while_idle_exits_zero() {
    let mut s = stack("sigint", "127.0.5.5", &[]);
    let _ = s.state();
    let pid = s.arm.as_ref().unwrap().child.id() as i32;
    // SAFETY: a signal to our own child.
    unsafe { libc::kill(pid, libc::SIGINT) };
    assert_eq!(s.arm_exit(Duration::from_secs(5)), Some(0));
}

#[test]
fn stale_and_future_goals_are_refused_and_a_goal_during_a_motion_is_answered_busy() {
    let mut s = stack("liveness", "127.0.5.6", &[]);
    let mut g = s.camera_up(1);
    g.stamp_ns -= 2_000_000_000;
    let seen = s.run(g, &[GoalStatus::Refused as u32, GoalStatus::Running as u32]);
    assert!(seen.last().unwrap().reason().contains("stale goal"), "{}", seen.last().unwrap().reason());
    let mut g = s.camera_up(2);
    g.stamp_ns += 1_000_000_000;
    let seen = s.run(g, &[GoalStatus::Refused as u32, GoalStatus::Running as u32]);
    assert!(seen.last().unwrap().reason().contains("in the future"), "{}", seen.last().unwrap().reason());
    // A motion under way, a second motion goal: answered, not dropped.
    let g = s.camera_up(3);
    s.run(g, &[GoalStatus::Running as u32]);
    let second = s.camera_up(4);
    let seen = s.run(second, &[GoalStatus::Refused as u32]);
    assert!(seen.last().unwrap().reason().contains("busy with goal 3"), "{}", seen.last().unwrap().reason());
}

#[test]
fn heartbeats_from_another_process_do_not_keep_the_arm_alive() {
    let mut s = stack("foreign", "127.0.5.7", &[]);
    let g = s.camera_up(1);
    s.goals.send(g).unwrap();
    // Only a foreign process beats: the served runtime (the goal's sender) is silent.
    let t = std::time::Instant::now();
    let mut seen = Vec::new();
    while t.elapsed() < Duration::from_secs(5) {
        let _ = s.beat.send(Heartbeat { layout: LAYOUT, pid: 1, stamp_ns: now_ns() });
        if let imagemanip_link::Wait::Message(st) =
            s.status.wait(Duration::from_millis(20), Duration::from_secs(10)).unwrap()
        {
            seen.push((st.state, st.reason().to_string()));
            if st.state == GoalStatus::Stopped as u32 {
                break;
            }
        }
    }
    assert!(seen.iter().any(|(k, r)| *k == GoalStatus::Stopped as u32 && r.contains("runtime silent")), "{seen:?}");
}
