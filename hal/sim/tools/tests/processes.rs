//! The deployed processes against the simulator, as separate processes: an episode
//! runs end to end; SIGKILL of the camera or of the runtime mid-motion makes the arm
//! hold within 50 ms (the runtime watches the camera's process, the arm the runtime's),
//! then stop; after a restart of the camera the next episode runs; a
//! second instance under another prefix runs beside the first.

use imagemanip_link::messages::{ArmStatus, GoalStatus};
use imagemanip_link::services::{Receiver, STATUS};
use imagemanip_link::{Links, Wait};
use imagemanip_sim_tools::processes::{binary, start, SimHandle};
use std::process::Command;
use std::time::{Duration, Instant};

/// One stack of processes at a time: three at once on two cores would measure the
/// machine, not the links.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn logs(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("imagemanip-proc-{name}-{}", std::process::id()))
}

/// The simulator, the arm and the camera under `prefix`, the simulator ready.
fn stack(prefix: &str, dir: &std::path::Path) -> (Vec<imagemanip_sim_tools::processes::Proc>, SimHandle, Links) {
    let p = ["--prefix", prefix];
    let sim = start("sim", "imagemanip-sim", &["serve", "--prefix", prefix], dir).unwrap();
    let links = Links::new(prefix, "test").unwrap();
    let mut handle = SimHandle::connect(&links).unwrap();
    handle.wait_for(Duration::from_secs(20), |r| r.ready == 1).unwrap();
    let arm = start("arm", "imagemanip-arm", &p, dir).unwrap();
    let camera = start("camera", "imagemanip-camera", &p, dir).unwrap();
    (vec![sim, arm, camera], handle, links)
}

/// Start a runtime on episodes from `seed` on until one has the arm in a motion that is
/// still running 100 ms after it began (the model's next view may be out of reach, or a
/// refused goal's RUNNING be followed at once by FAILED); returns that runtime.
fn runtime_in_a_motion(
    prefix: &str,
    sim: &mut SimHandle,
    status: &mut imagemanip_link::services::Receiver<ArmStatus>,
    episode: u64,
    seed: u64,
) -> std::process::Child {
    let mut tried = Vec::new();
    for s in seed..seed + 8 {
        sim.reset(episode, s, 0, 1, false).unwrap();
        while status.next().unwrap().is_some() {} // earlier episodes' statuses
        let mut rt = runtime(prefix);
        let t = Instant::now();
        let mut running: Option<(u64, Instant)> = None;
        let mut seen = Vec::new();
        while t.elapsed() < Duration::from_secs(30) {
            if let Some((_, since)) = running {
                if since.elapsed() >= Duration::from_millis(100) {
                    return rt;
                }
            }
            if let Wait::Message(m) = status.wait(Duration::from_millis(2), Duration::from_secs(60)).unwrap() {
                seen.push(format!("{:.0?} goal {} state {} {}", t.elapsed(), m.goal_id, m.state, m.reason()));
                match (m.status(), running) {
                    (Ok(GoalStatus::Running), _) => running = Some((m.goal_id, Instant::now())),
                    (_, Some((id, _))) if m.goal_id == id => running = None, // it ended at once
                    _ => {}
                }
            }
            if running.is_none() && rt.try_wait().unwrap().is_some() {
                break; // the episode ended without a lasting motion
            }
        }
        let _ = rt.kill();
        let out = rt.wait_with_output().unwrap();
        // Why this seed gave no lasting motion, for the message below.
        tried.push(format!(
            "seed {s}: runtime {} after {:.0?}; arm said [{}]; runtime stdout {:?}; stderr {:?}",
            out.status,
            t.elapsed(),
            seen.join(" | "),
            String::from_utf8_lossy(&out.stdout).trim(),
            String::from_utf8_lossy(&out.stderr).trim()
        ));
        eprintln!("no lasting motion: {}", tried.last().unwrap());
    }
    panic!("no episode with a lasting motion in seeds {seed}..{}:\n{}", seed + 8, tried.join("\n"));
}

fn runtime(prefix: &str) -> std::process::Child {
    Command::new(binary("imagemanip").unwrap())
        .args(["run", "--episodes", "1", "--recover", "--task", "push", "--prefix", prefix])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap()
}

/// The arm's HOLDING and then STOPPED statuses whose reasons name `why`, each with when
/// it came after `since` (at most 5 s).
fn safe_stop_after(
    status: &mut Receiver<ArmStatus>,
    since: Instant,
    why: &str,
) -> ((Duration, String), (Duration, String)) {
    let mut held = None;
    loop {
        assert!(
            since.elapsed() < Duration::from_secs(5),
            "the arm never reported a safe stop for {why} (held: {held:?})"
        );
        if let Wait::Message(s) = status.wait(Duration::from_millis(2), Duration::from_secs(60)).unwrap() {
            let seen = (since.elapsed(), s.reason().to_string());
            match s.status() {
                Ok(GoalStatus::Holding) if s.reason().contains(why) => {
                    held.get_or_insert(seen);
                }
                Ok(GoalStatus::Stopped) if s.reason().contains(why) => {
                    return (held.expect("the hold is reported before the stop"), seen);
                }
                _ => {}
            }
        }
    }
}

#[test]
fn camera_or_runtime_killed_mid_motion_the_arm_safe_stops_and_a_restart_recovers() {
    let _one = serial();
    let prefix = format!("proctest-{}", std::process::id());
    let dir = logs("kill");
    let p = ["--prefix", prefix.as_str()];
    let (mut procs, mut sim, links) = stack(&prefix, &dir);
    let mut status = links.receiver::<ArmStatus>(&STATUS).unwrap();
    sim.reset(1, 7, 0, 1, false).unwrap();

    // An episode end to end first.
    let out = runtime(&prefix).wait_with_output().unwrap();
    assert!(out.status.success(), "episode: {}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap()).unwrap();
    assert!(v["ms"]["decision_latency"].as_f64().unwrap() > 0.0, "{v}");

    // Kill the camera while the arm moves it to the next view.
    let rt = runtime_in_a_motion(&prefix, &mut sim, &mut status, 2, 8);
    let camera = &mut procs[2].child;
    camera.kill().unwrap();
    camera.wait().unwrap();
    // The STOP the runtime sends when the camera's deadline passes ends the move: the
    // arm holds, then stops (brakes).
    let (held, stopped) = safe_stop_after(&mut status, Instant::now(), "STOP");
    // The runtime watches the camera's process (a pidfd): its death is noticed at once,
    // not when the camera's 200 ms deadline passes, and the arm holds within 50 ms.
    eprintln!("camera killed: the arm held {:?} and stopped {:?} later ({})", held.0, stopped.0, stopped.1);
    assert!(held.0 < Duration::from_millis(50), "held {:?} after the kill: {}", held.0, held.1);
    assert!(stopped.0 < Duration::from_millis(300), "stopped {:?} after the kill: {}", stopped.0, stopped.1);
    // A short camera move may have ended before the deadline: then the STOP finds the
    // arm idle, and the safe stop is the same.
    eprintln!("the STOP came {}", if held.1.contains("motion ended") { "mid-motion" } else { "with the arm idle" });
    assert!(stopped.1.contains("safe stop"), "{}", stopped.1);
    let out = rt.wait_with_output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("camera silent"), "{}", String::from_utf8_lossy(&out.stderr));

    // A restarted camera: the next episode runs, no manual clean-up.
    let _camera = start("camera2", "imagemanip-camera", &p, &dir).unwrap();
    sim.reset(3, 9, 1, 1, false).unwrap();
    let out = runtime(&prefix).wait_with_output().unwrap();
    assert!(out.status.success(), "after restart: {}", String::from_utf8_lossy(&out.stderr));

    // The runtime killed mid-motion: the arm watches the process it serves (a pidfd),
    // so it holds within 50 ms, not when its 300 ms heartbeat deadline passes.
    let mut rt = runtime_in_a_motion(&prefix, &mut sim, &mut status, 4, 20);
    rt.kill().unwrap();
    rt.wait().unwrap();
    let (held, stopped) = safe_stop_after(&mut status, Instant::now(), "runtime");
    eprintln!("runtime killed: the arm held {:?} and stopped {:?} later ({})", held.0, stopped.0, stopped.1);
    assert!(held.0 < Duration::from_millis(50), "held {:?} after the kill: {}", held.0, held.1);
    assert!(held.1.contains("exited"), "noticed by the pidfd, not the deadline: {}", held.1);
    assert!(stopped.0 < Duration::from_millis(400), "stopped {:?} after the kill: {}", stopped.0, stopped.1);
    assert!(stopped.1.contains("safe stop"), "{}", stopped.1);
}

#[test]
fn two_instances_run_side_by_side() {
    let _one = serial();
    let dir = logs("two");
    let mut procs = Vec::new();
    let prefixes = [format!("proctwo-a-{}", std::process::id()), format!("proctwo-b-{}", std::process::id())];
    for prefix in &prefixes {
        procs.push(stack(prefix, &dir.join(prefix)));
    }
    let runs: Vec<_> = prefixes.iter().map(|p| runtime(p)).collect();
    for r in runs {
        let out = r.wait_with_output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
}

#[test]
fn arm_killed_mid_motion_the_runtime_notices_and_a_restarted_arm_runs_the_next_episode() {
    let _one = serial();
    let prefix = format!("procarm-{}", std::process::id());
    let dir = logs("arm");
    let p = ["--prefix", prefix.as_str()];
    let (mut procs, mut sim, links) = stack(&prefix, &dir);
    let mut status = links.receiver::<ArmStatus>(&STATUS).unwrap();
    let rt = runtime_in_a_motion(&prefix, &mut sim, &mut status, 1, 30);
    let arm = &mut procs[1].child;
    arm.kill().unwrap();
    arm.wait().unwrap();
    let killed = Instant::now();
    let out = rt.wait_with_output().unwrap();
    let noticed = killed.elapsed();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("arm silent"), "{err}");
    // The runtime's arm deadline is 100 ms (bundled config); it exits soon after.
    assert!(noticed < Duration::from_millis(600), "runtime noticed after {noticed:?}");
    eprintln!("arm killed: the runtime ended the episode {noticed:?} later");

    let _arm = start("arm2", "imagemanip-arm", &p, &dir).unwrap();
    sim.reset(2, 12, 0, 1, false).unwrap();
    let out = runtime(&prefix).wait_with_output().unwrap();
    assert!(out.status.success(), "after the arm's restart: {}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn sigterm_to_the_runtime_mid_motion_stops_the_arm_and_every_process_exits_zero() {
    let _one = serial();
    let prefix = format!("proctest-term-{}", std::process::id());
    let dir = logs("term");
    let (mut procs, mut sim, links) = stack(&prefix, &dir);
    let mut status = links.receiver::<ArmStatus>(&STATUS).unwrap();
    let rt = runtime_in_a_motion(&prefix, &mut sim, &mut status, 1, 30);
    let term = |pid: u32| {
        // SAFETY: a signal to our own child.
        unsafe { libc::kill(pid as i32, libc::SIGTERM) };
    };
    term(rt.id());
    let signalled = Instant::now();
    // The runtime sends STOP: the arm holds and stops, as for any STOP.
    let stopped = loop {
        assert!(signalled.elapsed() < Duration::from_secs(5), "no safe stop after the runtime's SIGTERM");
        if let Wait::Message(s) = status.wait(Duration::from_millis(2), Duration::from_secs(60)).unwrap() {
            if s.state == GoalStatus::Stopped as u32 && s.reason().contains("STOP") {
                break s.reason().to_string();
            }
        }
    };
    let out = rt.wait_with_output().unwrap();
    assert!(out.status.success(), "runtime: {:?} {}", out.status, String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stderr).contains("SIGTERM"), "{}", String::from_utf8_lossy(&out.stderr));
    eprintln!("runtime SIGTERM: {stopped}");
    // The camera and the arm end with 0 on SIGTERM too.
    for i in [2, 1] {
        let child = &mut procs[i].child;
        term(child.id());
        let t = Instant::now();
        let code = loop {
            if let Some(c) = child.try_wait().unwrap() {
                break c;
            }
            assert!(t.elapsed() < Duration::from_secs(5), "process {i} still runs after SIGTERM");
            std::thread::sleep(Duration::from_millis(20));
        };
        assert!(code.success(), "process {i}: {code:?}");
    }
}
