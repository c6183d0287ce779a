//! The links between real processes: messages arrive intact and in order, a silent
//! peer is noticed by its deadline, a SIGKILLed peer's restart reconnects without
//! manual clean-up, instances under two prefixes do not hear each other, and a message
//! of another layout is refused by name.

use imagemanip_link::messages::{now_ns, RobotStateMsg, LAYOUT};
use imagemanip_link::received::Malformed;
use imagemanip_link::services::{FRAMES, STATE};
use imagemanip_link::{LinkError, Links, Wait};
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn prefix(test: &str) -> String {
    format!("imagemanip-test-{}-{test}", std::process::id())
}

fn publisher(prefix: &str) -> Child {
    let mut c = Command::new(env!("CARGO_BIN_EXE_link-bench"))
        .args(["--role", "state-publisher", "--prefix", prefix])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(c.stdout.as_mut().unwrap()).read_line(&mut line).unwrap();
    assert_eq!(line.trim(), "ready");
    c
}

fn receive_for(rx: &mut imagemanip_link::services::Receiver<RobotStateMsg>, d: Duration) -> Vec<u64> {
    let t = Instant::now();
    let mut seqs = Vec::new();
    while t.elapsed() < d {
        if let Wait::Message(m) = rx.wait(Duration::from_millis(10), Duration::from_secs(1)).unwrap() {
            seqs.push(m.sequence);
        }
    }
    seqs
}

#[test]
fn a_killed_publisher_is_noticed_and_its_restart_reconnects() {
    let p = prefix("kill");
    let links = Links::new(&p, "test-receiver").unwrap();
    let mut rx = links.receiver::<RobotStateMsg>(&STATE).unwrap();
    let mut child = publisher(&p);
    let seqs = receive_for(&mut rx, Duration::from_millis(300));
    assert!(seqs.len() > 100, "only {} states in 300 ms", seqs.len());
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "out of order");

    // SIGKILL: no goodbye. The deadline notices the silence.
    child.kill().unwrap();
    child.wait().unwrap();
    let killed = Instant::now();
    let deadline = Duration::from_millis(50);
    let silent = loop {
        match rx.wait(Duration::from_millis(5), deadline).unwrap() {
            Wait::Silent(d) => break d,
            _ if killed.elapsed() > Duration::from_secs(2) => panic!("silence not noticed"),
            _ => {}
        }
    };
    assert!(killed.elapsed() < Duration::from_millis(100), "noticed after {:?} (silent {silent:?})", killed.elapsed());

    // A restarted publisher (same prefix) reconnects; no manual shared-memory clean-up.
    let mut again = publisher(&p);
    let seqs = receive_for(&mut rx, Duration::from_millis(300));
    again.kill().unwrap();
    again.wait().unwrap();
    assert!(seqs.len() > 100 && seqs[0] < 400, "after restart: {} states, first {:?}", seqs.len(), seqs.first());
}

#[test]
fn two_instances_under_two_prefixes_do_not_hear_each_other() {
    let (a, b) = (prefix("inst-a"), prefix("inst-b"));
    let la = Links::new(&a, "a").unwrap();
    let lb = Links::new(&b, "b").unwrap();
    let tx = la.sender::<RobotStateMsg>(&STATE).unwrap();
    let mut rx_a = la.receiver::<RobotStateMsg>(&STATE).unwrap();
    let mut rx_b = lb.receiver::<RobotStateMsg>(&STATE).unwrap();
    tx.send(RobotStateMsg { sequence: 7, stamp_ns: now_ns(), ..Default::default() }).unwrap();
    assert_eq!(rx_a.latest().unwrap().map(|m| m.sequence), Some(7));
    assert!(rx_b.latest().unwrap().is_none());
}

#[test]
fn a_frame_is_checked_before_use() {
    let p = prefix("frame");
    let links = Links::new(&p, "f").unwrap();
    let mut tx = links.frame_sender(64 * 48 * 3).unwrap();
    let mut rx = links.frame_receiver().unwrap();
    // A frame whose header claims more rows than it carries is refused with its sizes.
    tx.send_with(64 * 3 * 10, |h, px| {
        px.fill(1);
        h.width = 64;
        h.height = 48;
        h.stride = 64 * 3;
    })
    .unwrap();
    match rx.wait_with(Duration::from_millis(100), Duration::from_secs(1), |_, _| ()) {
        Err(LinkError::Malformed { why: Malformed::Size { len, width: 64, height: 48, .. }, .. }) => {
            assert_eq!(len, 64 * 3 * 10)
        }
        other => panic!("expected a frame error, got {other:?}"),
    }
    // A good one arrives with its pixels as written, and its header.
    tx.send_with(64 * 48 * 3, |h, px| {
        for (i, b) in px.iter_mut().enumerate() {
            *b = (i % 251) as u8;
        }
        h.width = 64;
        h.height = 48;
        h.stride = 64 * 3;
        h.intrinsics = [50.0, 50.0, 32.0, 24.0];
    })
    .unwrap();
    let ok = rx
        .wait_with(Duration::from_millis(100), Duration::from_secs(1), |h, px| {
            assert_eq!(h.layout, LAYOUT);
            assert_eq!(h.intrinsics, [50.0, 50.0, 32.0, 24.0]);
            px.iter().enumerate().all(|(i, &b)| b == (i % 251) as u8)
        })
        .unwrap();
    assert_eq!(ok, Wait::Message(true));
    let _ = FRAMES;
}

#[test]
fn the_message_types_carry_their_layout_in_their_type_names() {
    use iceoryx2::prelude::ZeroCopySend;
    // SAFETY: type_name only reads the derive's constant.
    let names = unsafe {
        [
            imagemanip_link::messages::FrameHeader::type_name(),
            RobotStateMsg::type_name(),
            imagemanip_link::messages::ArmGoal::type_name(),
            imagemanip_link::messages::ArmStatus::type_name(),
            imagemanip_link::messages::DecisionMsg::type_name(),
        ]
    };
    for n in names {
        assert!(n.starts_with("imagemanip/") && n.ends_with(&format!("/{LAYOUT}")), "{n}");
    }
    let mut s = imagemanip_link::messages::ArmStatus::default();
    s.set_reason(&"é".repeat(100));
    assert!(s.reason().chars().all(|c| c == 'é') && s.reason().len() <= 160);
}
