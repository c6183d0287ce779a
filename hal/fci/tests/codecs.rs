//! Every message round-trips through its codec; a datagram or frame that is short,
//! oversize, of the wrong size, with an unknown code, a bool that is not 0/1, or NaN
//! or Inf in a state is refused with an error naming it, never a panic.

use imagemanip_fci::protocol::gripper as g;
use imagemanip_fci::protocol::robot::*;
use imagemanip_fci::protocol::{Field, WireError};
use proptest::prelude::*;

fn state_with(seed: u64) -> RobotState {
    let mut s = RobotState::default();
    let mut x = seed as f64 * 0.37 + 0.11;
    let mut next = || {
        x = (x * 1.618_033_988_7 + 0.3).fract() * 10.0 - 5.0;
        x
    };
    s.message_id = seed;
    for v in s.q.iter_mut().chain(&mut s.dq).chain(&mut s.tau_J_d).chain(&mut s.O_T_EE) {
        *v = next();
    }
    s.errors[25] = seed.is_multiple_of(2);
    s.reflex_reason[7] = true;
    s.robot_mode = RobotMode::Reflex;
    s.motion_generator_mode = MotionGeneratorMode::JointVelocity;
    s.controller_mode = ControllerMode::ExternalController;
    s.control_command_success_rate = 0.97;
    s
}

proptest! {
    #[test]
    fn states_and_commands_round_trip(seed in any::<u64>(), tau in prop::array::uniform7(-87.0f64..87.0), fin in any::<bool>()) {
        let s = state_with(seed);
        let mut b = [0u8; ROBOT_STATE_SIZE];
        s.put(&mut b);
        prop_assert_eq!(RobotState::decode(&b).unwrap(), s);
        let c = RobotCommand {
            message_id: seed,
            motion: MotionGeneratorCommand { motion_generation_finished: fin, ..Default::default() },
            tau_J_d: tau,
        };
        let mut b = [0u8; ROBOT_COMMAND_SIZE];
        c.put(&mut b);
        prop_assert_eq!(RobotCommand::decode(&b).unwrap(), c);
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..3000)) {
        let _ = RobotState::decode(&bytes);
        let _ = RobotCommand::decode(&bytes);
        let _ = Request::decode(&bytes);
        let _ = Response::decode(&bytes);
        let _ = g::Request::decode(&bytes);
        let _ = g::Response::decode(&bytes);
        let _ = g::GripperState::decode(&bytes);
    }

    #[test]
    fn a_truncated_or_grown_state_is_refused_by_size(n in 0usize..3000) {
        prop_assume!(n != ROBOT_STATE_SIZE);
        let b = vec![0u8; n];
        let e = RobotState::decode(&b).unwrap_err();
        prop_assert_eq!(e, WireError::WrongSize { what: "RobotState", expected: 2373, have: n });
    }
}

fn every_request() -> Vec<Request> {
    let t = imagemanip_fci::client::arm::IDENTITY;
    vec![
        Request::Connect(ConnectRequest { version: 5, udp_port: 40000 }),
        Request::Move(MoveRequest {
            controller_mode: MoveControllerMode::ExternalController,
            motion_generator_mode: MoveMotionGeneratorMode::JointVelocity,
            maximum_path_deviation: DEFAULT_DEVIATION,
            maximum_goal_pose_deviation: DEFAULT_DEVIATION,
        }),
        Request::StopMove,
        Request::GetCartesianLimit(GetCartesianLimitRequest { id: 3 }),
        Request::SetCollisionBehavior(imagemanip_fci::Setup::default().collision),
        Request::SetJointImpedance(JointImpedance { K_theta: [3000.0; 7] }),
        Request::SetCartesianImpedance(CartesianImpedance { K_x: [3000.0, 3000.0, 3000.0, 300.0, 300.0, 300.0] }),
        Request::SetGuidingMode(GuidingMode { guiding_mode: [true, false, true, false, true, false], nullspace: true }),
        Request::SetEEToK(EEToK { EE_T_K: t }),
        Request::SetNEToEE(NEToEE { NE_T_EE: t }),
        Request::SetLoad(Load { m_load: 0.5, F_x_Cload: [0.0, 0.0, 0.05], I_load: [0.001; 9] }),
        Request::SetFilters(Filters { joint_position_filter_frequency: 100.0, ..Default::default() }),
        Request::AutomaticErrorRecovery,
        Request::LoadModelLibrary(LoadModelLibraryRequest { architecture: 0, system: 0 }),
    ]
}

#[test]
fn every_request_round_trips_with_its_c_size() {
    let sizes = [16, 68, 12, 16, 428, 68, 60, 19, 140, 140, 116, 52, 12, 14];
    for (r, size) in every_request().into_iter().zip(sizes) {
        let mut b = [0u8; MAX_REQUEST];
        let n = r.encode(41, &mut b);
        assert_eq!(n, size, "{:?}", r.command());
        let (h, back) = Request::decode(&b[..n]).unwrap();
        assert_eq!((h.command, h.command_id, h.size as usize, back), (r.command(), 41, n, r));
        // One byte short or one too many: refused by size.
        assert!(matches!(
            Request::decode(&b[..n - 1]),
            Err(WireError::WrongSize { .. }) | Err(WireError::Short { .. })
        ));
        let mut long = b[..n].to_vec();
        long.push(0);
        assert!(matches!(Request::decode(&long), Err(WireError::WrongSize { .. })));
    }
}

#[test]
fn responses_round_trip() {
    let cases = [
        Response { command: Command::Connect, command_id: 0, status: 1, body: ResponseBody::Version(6) },
        Response {
            command: Command::Move,
            command_id: 9,
            status: MoveStatus::ReflexAborted as u8,
            body: ResponseBody::None,
        },
        Response {
            command: Command::GetCartesianLimit,
            command_id: 2,
            status: 0,
            body: ResponseBody::CartesianLimit(CartesianLimit {
                object_world_size: [1.0, 2.0, 3.0],
                object_activation: true,
                ..Default::default()
            }),
        },
    ];
    for (r, size) in cases.into_iter().zip([15, 13, 166]) {
        let mut b = [0u8; MAX_RESPONSE];
        let n = r.encode(&mut b);
        assert_eq!(n, size);
        assert_eq!(Response::decode(&b[..n]).unwrap(), r);
    }
}

#[test]
fn unknown_codes_bad_bools_and_nan_are_named() {
    let mut b = [0u8; MAX_REQUEST];
    let n = Request::StopMove.encode(0, &mut b);
    b[0] = 14; // version 6 numbers past 13; 14 is no version-5 command
    assert_eq!(Request::decode(&b[..n]).unwrap_err(), WireError::UnknownCode { what: "Command", code: 14 });

    let s = state_with(3);
    let mut d = [0u8; ROBOT_STATE_SIZE];
    s.put(&mut d);
    let at = |f: &str| RobotState::layout().into_iter().find(|(n, _, _)| *n == f).unwrap().1;
    let mut bad = d;
    bad[at("errors") + 4] = 2;
    assert_eq!(RobotState::decode(&bad).unwrap_err(), WireError::NotABool { field: "RobotState.errors", value: 2 });
    let mut bad = d;
    bad[at("robot_mode")] = 7;
    assert_eq!(RobotState::decode(&bad).unwrap_err(), WireError::UnknownCode { what: "RobotMode", code: 7 });
    for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut bad = d;
        bad[at("dq") + 8..at("dq") + 16].copy_from_slice(&v.to_le_bytes());
        match RobotState::decode(&bad).unwrap_err() {
            WireError::NonFinite { field: "RobotState.dq", .. } => {}
            e => panic!("{v}: {e}"),
        }
    }
    let e = RobotState::decode(&d[..100]).unwrap_err().to_string();
    assert!(e.contains("RobotState") && e.contains("100") && e.contains("2373"), "{e}");
}

#[test]
fn gripper_messages_round_trip_with_their_c_sizes() {
    let reqs = [
        (g::Request::Connect(g::ConnectRequest { version: 3, udp_port: 1 }), 14),
        (g::Request::Homing, 10),
        (
            g::Request::Grasp(g::GraspRequest {
                width: 0.02,
                epsilon_inner: 0.005,
                epsilon_outer: 0.005,
                speed: 0.1,
                force: 20.0,
            }),
            50,
        ),
        (g::Request::Move(g::MoveRequest { width: 0.08, speed: 0.1 }), 26),
        (g::Request::Stop, 10),
    ];
    for (r, size) in reqs {
        let mut b = [0u8; g::MAX_REQUEST];
        let n = r.encode(7, &mut b);
        assert_eq!(n, size);
        assert_eq!(g::Request::decode(&b[..n]).unwrap().1, r);
    }
    let s = g::GripperState { message_id: 3, width: 0.04, max_width: 0.08, is_grasped: true, temperature: 31 };
    let mut b = [0u8; 23];
    s.put(&mut b);
    assert_eq!(g::GripperState::decode(&b).unwrap(), s);
    let r = g::Response { command: g::Command::Connect, command_id: 0, status: 1, version: Some(2) };
    let mut b = [0u8; g::MAX_RESPONSE];
    let n = r.encode(&mut b);
    assert_eq!((n, g::Response::decode(&b[..n]).unwrap()), (14, r));
}
