//! Message handling after set-up, counted: receiving (with the checks on receipt) robot
//! states, goals and frames in shared memory, a malformed state dropped and its reason
//! kept, and a malformed frame refused allocate nothing; sending allocates exactly what
//! iceoryx2 0.10's loan does, one 48-byte `Rc` per sample (`ChunkMutSharedState::new`
//! in `Publisher::loan_uninit`), freed when the sample is sent. Over 2000 rounds,
//! counting every allocation and free in this process. Sender and receivers live in
//! this one process (iceoryx2 is the same between processes; `links.rs` runs those).
//! `harness = false`: no test threads exist here to allocate while the counter is on.

use imagemanip_link::messages::{now_ns, ArmGoal, GoalKind, RobotStateMsg, IDENTITY, LAYOUT};
use imagemanip_link::services::{GOALS, STATE};
use imagemanip_link::{LinkError, Links, Wait};
use imagemanip_tests::alloc_count::{self, CountingAlloc};
use std::time::Duration;

#[global_allocator]
static A: CountingAlloc = CountingAlloc;

const SIDE: u32 = 64;

struct Ends {
    state_tx: imagemanip_link::services::Sender<RobotStateMsg>,
    state_rx: imagemanip_link::services::Receiver<RobotStateMsg>,
    goal_tx: imagemanip_link::services::Sender<ArmGoal>,
    goal_rx: imagemanip_link::services::Receiver<ArmGoal>,
    frame_tx: imagemanip_link::services::FrameSender,
    frame_rx: imagemanip_link::services::FrameReceiver,
}

/// Sends per round.
const SENDS: usize = 5;

/// Allocations plus frees counted while `f` ran.
fn counted(f: impl FnOnce()) -> usize {
    let before = alloc_count::count();
    f();
    alloc_count::count() - before
}

/// One round: a good state and a malformed one, a goal, a good frame and a bad one;
/// what the sends allocated is added to `sent`. Returns what was received, so that the
/// round is checked, not only counted.
fn round(e: &mut Ends, i: u64, sent: &mut usize) -> (u64, u64, u64, bool) {
    let stamp_ns = now_ns();
    let state = RobotStateMsg { sequence: i, stamp_ns, O_T_EE: IDENTITY, ..RobotStateMsg::default() };
    *sent += counted(|| e.state_tx.send(state).unwrap());
    *sent += counted(|| e.state_tx.send(RobotStateMsg { layout: LAYOUT + 1, ..state }).unwrap());
    let got = match e.state_rx.wait(Duration::ZERO, Duration::from_secs(5)).unwrap() {
        Wait::Message(s) => s.sequence,
        w => panic!("round {i}: no state ({w:?})"),
    };
    assert!(e.state_rx.next().unwrap().is_none(), "the malformed state is dropped");
    let dropped = e.state_rx.rejected().is_some();
    *sent += counted(|| e.goal_tx.send(ArmGoal { id: i, stamp_ns, ..ArmGoal::new(GoalKind::Hold) }).unwrap());
    let goal = e.goal_rx.next().unwrap().map(|g| g.id).unwrap_or(u64::MAX);
    let frame = |good: bool| {
        move |h: &mut imagemanip_link::messages::FrameHeader, px: &mut [u8]| {
            px.fill(7);
            h.width = SIDE;
            h.height = SIDE;
            h.stride = 3 * SIDE;
            h.intrinsics = [50.0, 50.0, 32.0, 32.0];
            h.capture_ns = stamp_ns;
            h.o_t_cam = IDENTITY;
            if !good {
                h.o_t_cam[0] = f64::NAN;
            }
        }
    };
    let len = (3 * SIDE * SIDE) as usize;
    *sent += counted(|| {
        e.frame_tx.send_with(len, frame(true)).unwrap();
    });
    let seen = match e.frame_rx.wait_with(Duration::ZERO, Duration::from_secs(5), |h, px| (h.sequence, px[len - 1])) {
        Ok(Wait::Message((seq, 7))) => seq,
        r => panic!("round {i}: no frame ({r:?})"),
    };
    *sent += counted(|| {
        e.frame_tx.send_with(len, frame(false)).unwrap();
    });
    let refused = matches!(
        e.frame_rx.wait_with(Duration::ZERO, Duration::from_secs(5), |_, _| ()),
        Err(LinkError::Malformed { .. })
    );
    assert_eq!(got, i);
    assert_eq!(goal, i);
    (got, goal, seen, dropped && refused)
}

fn main() {
    let links = Links::new(&format!("imagemanip-test-{}-no-alloc", std::process::id()), "no-alloc").unwrap();
    let mut e = Ends {
        state_tx: links.sender(&STATE).unwrap(),
        state_rx: links.receiver(&STATE).unwrap(),
        goal_tx: links.sender(&GOALS).unwrap(),
        goal_rx: links.receiver(&GOALS).unwrap(),
        frame_tx: links.frame_sender((3 * SIDE * SIDE) as usize).unwrap(),
        frame_rx: links.frame_receiver().unwrap(),
    };
    // Warm-up: the first loans and receipts set up iceoryx2's and our state.
    for i in 1..=50 {
        round(&mut e, i, &mut 0);
    }
    let (rounds, mut sent) = (2000u64, 0);
    alloc_count::start();
    let mut all_checked = true;
    let mut frames = 0;
    for i in 51..=50 + rounds {
        let (_, _, seen, checked) = round(&mut e, i, &mut sent);
        all_checked &= checked;
        frames = seen;
    }
    alloc_count::stop();
    let received = alloc_count::count() - sent;
    assert!(all_checked, "every malformed state was dropped and every malformed frame refused");
    assert_eq!(frames, 2 * (50 + rounds) - 1, "every good frame arrived in order");
    assert_eq!(received, 0, "{received} allocations and frees receiving and checking, {rounds} rounds");
    let loans = (rounds as usize) * SENDS;
    assert_eq!(sent, 2 * loans, "sending: {sent} allocations and frees for {loans} samples (iceoryx2's loan: 2 each)");
    println!(
        "no_alloc: {rounds} rounds (states, goals, frames, malformed ones): receiving 0 allocations; \
         sending {} allocation and free per sample (iceoryx2 0.10's loan)",
        sent / (2 * loans)
    );
}
