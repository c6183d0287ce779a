//! The deployed runtime (`imagemanip run`) fed a camera stream of malformed frames by
//! this test, which also listens as the arm: each episode ends early with a STOP to
//! the arm and the reason, the next episode runs, and the process ends by itself with
//! an error that says how many episodes ended so; never a panic or a hang.

use imagemanip_link::messages::*;
use imagemanip_link::services::GOALS;
use imagemanip_link::Links;
use imagemanip_runtime::report::{ArmOutcome, EpisodeReport};
use imagemanip_sim_tools::processes::binary;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[test]
fn a_stream_of_bad_frames_ends_each_episode_with_a_stop_not_the_process() {
    let prefix = format!("rtframes-{}", std::process::id());
    let links = Links::new(&prefix, "test").unwrap();
    let mut tx = links.frame_sender(64 * 64 * 3).unwrap();
    let mut goals = links.receiver::<ArmGoal>(&GOALS).unwrap();
    let mut rt = Command::new(binary("imagemanip").unwrap())
        .args(["run", "--episodes", "2", "--task", "push", "--prefix", &prefix])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    let mut stops = 0;
    let status = loop {
        if let Some(s) = rt.try_wait().unwrap() {
            break s;
        }
        assert!(t.elapsed() < Duration::from_secs(60), "the runtime still runs after 60 s of bad frames");
        // RGB8 in name, pixel format 7 in the header: refused on receipt, every one.
        tx.send_with(64 * 64 * 3, |h, px| {
            px.fill(100);
            h.width = 64;
            h.height = 64;
            h.stride = 64 * 3;
            h.pixel_format = 7;
            h.capture_ns = now_ns();
            h.intrinsics = [60.0, 60.0, 32.0, 32.0];
        })
        .unwrap();
        while let Ok(Some(g)) = goals.next() {
            assert_eq!(g.kind, GoalKind::Stop as u32, "a bad frame made the runtime ask for a motion");
            stops += 1;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let out = rt.wait_with_output().unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(!status.success(), "{stderr}");
    assert!(stderr.contains("2 of 2 episodes ended early"), "{stderr}");
    let lines: Vec<EpisodeReport> = stdout.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 2, "{stdout}");
    for (i, l) in lines.iter().enumerate() {
        assert_eq!((l.episode, l.arm), (i as u64, ArmOutcome::Ended));
        let why = &l.reason;
        assert!(why.contains("30 bad frames in a row") && why.contains("pixel format 7"), "{why}");
    }
    assert_eq!(stops, 2, "one STOP per episode");
}
