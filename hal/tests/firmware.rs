//! The robot-side checks of every simulated arm (and of the FCI emulator): a state or a
//! command that is not finite trips a reflex, never passes; each of the six wrench
//! components has its threshold; the hand outside the virtual walls trips.

use imagemanip_hal::arm::{ArmError, CollisionThresholds};
use imagemanip_hal::firmware::{Firmware, Plant};
use imagemanip_hal::model::params::{N, Q_HOME};
use imagemanip_hal::state::{Errors, RobotMode, RobotState};

/// A plant that senses what the test says and counts the ticks it was actuated.
struct Scripted {
    state: RobotState,
    actuated: usize,
    braked: bool,
}

impl Plant for Scripted {
    fn sense(&self) -> RobotState {
        self.state
    }
    fn actuate(&mut self, _: &[f64; N]) {
        self.actuated += 1;
    }
    fn brake(&mut self) {
        self.braked = true;
    }
}

fn tick(state: RobotState, tau: [f64; N]) -> (Result<(), ArmError>, Scripted, RobotMode) {
    let mut fw = Firmware::new(CollisionThresholds::default());
    let mut p = Scripted { state, actuated: 0, braked: false };
    fw.begin_motion().unwrap();
    let s = fw.state(&p);
    let r = fw.tick(&mut p, &s, &tau);
    let mode = fw.mode();
    (r, p, mode)
}

fn home() -> RobotState {
    let ee = imagemanip_hal::Panda::new().o_t_ee(&imagemanip_hal::Vector7::from(Q_HOME));
    RobotState { q: Q_HOME, O_T_EE: imagemanip_hal::model::kinematics::to_column_major(&ee), ..RobotState::default() }
}

fn tripped(r: &Result<(), ArmError>) -> Errors {
    match r {
        Err(ArmError::Reflex { errors, .. }) => *errors,
        other => panic!("no reflex: {other:?}"),
    }
}

#[test]
fn a_sane_tick_passes_and_actuates() {
    let (r, p, mode) = tick(home(), [0.1; N]);
    assert!(r.is_ok());
    assert_eq!((p.actuated, mode), (1, RobotMode::Move));
}

#[test]
fn non_finite_values_anywhere_trip_never_pass() {
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut cases: Vec<(&str, RobotState, [f64; N])> = Vec::new();
        let mut s = home();
        s.q[3] = bad;
        cases.push(("q", s, [0.0; N]));
        let mut s = home();
        s.dq[2] = bad;
        cases.push(("dq", s, [0.0; N]));
        let mut s = home();
        s.tau_ext_hat_filtered[5] = bad;
        cases.push(("tau_ext_hat_filtered", s, [0.0; N]));
        for axis in 0..6 {
            let mut s = home();
            s.O_F_ext_hat_K[axis] = bad;
            cases.push(("O_F_ext_hat_K", s, [0.0; N]));
        }
        let mut tau = [0.0; N];
        tau[6] = bad;
        cases.push(("tau command", home(), tau));
        for (what, s, tau) in cases {
            let (r, p, mode) = tick(s, tau);
            assert!(tripped(&r).any(), "{what} = {bad}");
            assert_eq!((p.actuated, p.braked, mode), (0, true, RobotMode::Reflex), "{what} = {bad}");
        }
    }
}

#[test]
fn each_of_the_six_wrench_components_has_its_threshold() {
    let t = CollisionThresholds::default();
    for axis in 0..6 {
        let mut s = home();
        s.O_F_ext_hat_K[axis] = t.cartesian_force[axis] * 0.99;
        assert!(tick(s, [0.0; N]).0.is_ok(), "axis {axis} below its threshold");
        s.O_F_ext_hat_K[axis] = -t.cartesian_force[axis] * 1.01;
        let (r, _, _) = tick(s, [0.0; N]);
        assert!(tripped(&r).cartesian_reflex, "axis {axis}");
        let what = r.unwrap_err().to_string();
        assert!(what.contains(if axis < 3 { "force" } else { "moment" }), "{what}");
    }
}

#[test]
fn the_hand_outside_the_virtual_walls_trips_every_tick() {
    let mut fw = Firmware::new(CollisionThresholds::default());
    fw.walls = Some(([0.2, -0.5, 0.1], [0.8, 0.5, 1.0]));
    let mut p = Scripted { state: home(), actuated: 0, braked: false };
    fw.begin_motion().unwrap();
    let s = fw.state(&p);
    assert!(fw.tick(&mut p, &s, &[0.0; N]).is_ok(), "home's hand is inside");
    for (axis, v) in [(12, 0.1), (13, 0.6), (14, 0.05), (14, f64::NAN)] {
        let mut fw = Firmware::new(CollisionThresholds::default());
        fw.walls = Some(([0.2, -0.5, 0.1], [0.8, 0.5, 1.0]));
        let mut state = home();
        state.O_T_EE[axis] = v;
        let mut p = Scripted { state, actuated: 0, braked: false };
        fw.begin_motion().unwrap();
        let s = fw.state(&p);
        let r = fw.tick(&mut p, &s, &[0.0; N]);
        assert!(tripped(&r).cartesian_position_limits_violation, "O_T_EE[{axis}] = {v}");
        assert_eq!(p.actuated, 0);
    }
}
