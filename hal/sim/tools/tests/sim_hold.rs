//! `imagemanip-sim serve` between control loops holds the arm where the last loop left
//! it, as the robot does, even when the simulator comes late to its first idle tick (a
//! loaded 2-core machine descheduling it). It once held a pose from the start of the
//! motion instead and dragged the arm back at ~1 rad/s, so the next motion started
//! moving and tripped joint 6's torque limit.

use imagemanip_hal::arm::{Arm, CollisionThresholds, Torques};
use imagemanip_hal::control::{q_dq, JointImpedance, MinJerk};
use imagemanip_hal::model::Panda;
use imagemanip_link::Links;
use imagemanip_processes::sim_hw::link_arm;
use imagemanip_sim_tools::processes::{start, SimHandle};
use std::time::{Duration, Instant};

#[test]
fn the_arm_stays_where_a_loop_left_it_when_the_simulator_is_late() {
    let prefix = format!("imagemanip-test-{}-hold", std::process::id());
    let dir = std::env::temp_dir().join(format!("imagemanip-hold-{}", std::process::id()));
    let sim = start("sim", "imagemanip-sim", &["serve", "--prefix", &prefix], &dir).unwrap();
    let links = Links::new(&prefix, "test").unwrap();
    let mut handle = SimHandle::connect(&links).unwrap();
    handle.wait_for(Duration::from_secs(20), |r| r.ready == 1).unwrap();
    let mut arm = link_arm(&links, CollisionThresholds::default()).unwrap();
    arm.firmware.realtime = true;

    // A wrist turn and a little shoulder: clear of the object in front of the arm.
    arm.plant.refresh().unwrap();
    let (q0, _) = q_dq(&arm.read_once().unwrap());
    let mut q1 = q0;
    q1[0] += 0.10;
    q1[6] += 0.50;
    let traj = MinJerk::new(q0, q1, 0.3, 0.5);
    let (imp, model) = (JointImpedance::libfranka(), Panda::new());
    let settle = traj.duration + 0.2;
    let mut t = 0.0;
    arm.control_torques(&mut |s, period| {
        t += period.as_secs_f64();
        let (q, dq) = q_dq(s);
        let (qd, dqd, ddqd) = traj.sample(t);
        let tau: [f64; 7] = imp.torque(&model, &q, &dq, &qd, &dqd, &ddqd).into();
        if t >= settle {
            Torques::finished(tau)
        } else {
            Torques::new(tau)
        }
    })
    .unwrap();
    // The loop's last command is stepped; freeze the simulator before its first idle
    // tick (due 1 ms after that step) for 30 ms, as a busy machine might.
    let pid = sim.child.id() as i32;
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    std::thread::sleep(Duration::from_millis(30));
    unsafe { libc::kill(pid, libc::SIGCONT) };
    arm.plant.refresh().unwrap();
    let (q_end, _) = q_dq(&arm.read_once().unwrap());
    assert!((q_end - q1).amax() < 0.02, "the loop did not reach its goal: {:?}", (q_end - q1).as_slice());

    // Then the idle hold for 300 ms: the arm must stay where it was, at rest.
    let (mut drift, mut speed) = (0.0f64, 0.0f64);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(300) {
        std::thread::sleep(Duration::from_millis(5));
        arm.plant.refresh().unwrap();
        let (q, dq) = q_dq(&arm.read_once().unwrap());
        drift = drift.max((q - q_end).amax());
        speed = speed.max(dq.amax());
    }
    assert!(
        drift < 0.005 && speed < 0.05,
        "held arm moved: {drift:.4} rad from where the loop left it, {speed:.3} rad/s at most (the hold is stale)"
    );
}
