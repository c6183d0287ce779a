//! The codecs' layouts against the C headers they follow (libfranka-common at the
//! commit of libfranka 0.9.2, kept in `c/`): a generated C++ program prints every
//! field's offset and size, every whole message's size, the wire codes and the error
//! names as the compiler sees them, and each must equal ours.

use imagemanip_fci::protocol::errors::NAMES;
use imagemanip_fci::protocol::gripper as g;
use imagemanip_fci::protocol::robot::*;
use std::collections::BTreeMap;
use std::fmt::Write;
use std::process::Command as Process;

/// (our struct's layout, the C type, our field -> C member designator, a base offset
/// subtracted from C's offsets).
type Check = (Vec<(&'static str, usize, usize)>, &'static str, fn(&str) -> String, usize);

fn same(f: &str) -> String {
    f.to_string()
}

fn checks() -> Vec<Check> {
    vec![
        (RobotState::layout(), "robot::RobotState", same, 0),
        (MotionGeneratorCommand::layout(), "robot::MotionGeneratorCommand", same, 0),
        (
            RobotCommand::layout(),
            "robot::RobotCommand",
            |f| if f == "tau_J_d" { "control.tau_J_d".into() } else { f.into() },
            0,
        ),
        (Header::layout(), "robot::CommandHeader", same, 0),
        (ConnectRequest::layout(), "robot::Connect::Request", same, 0),
        (MoveRequest::layout(), "robot::Move::Request", same, 0),
        (Deviation::layout(), "robot::Move::Deviation", same, 0),
        (GetCartesianLimitRequest::layout(), "robot::GetCartesianLimit::Request", same, 0),
        (CollisionBehavior::layout(), "robot::SetCollisionBehavior::Request", same, 0),
        (JointImpedance::layout(), "robot::SetJointImpedance::Request", same, 0),
        (CartesianImpedance::layout(), "robot::SetCartesianImpedance::Request", same, 0),
        (GuidingMode::layout(), "robot::SetGuidingMode::Request", same, 0),
        (EEToK::layout(), "robot::SetEEToK::Request", same, 0),
        (NEToEE::layout(), "robot::SetNEToEE::Request", same, 0),
        (Load::layout(), "robot::SetLoad::Request", same, 0),
        (Filters::layout(), "robot::SetFilters::Request", same, 0),
        (LoadModelLibraryRequest::layout(), "robot::LoadModelLibrary::Request", same, 0),
        // The response's body follows its one status byte.
        (CartesianLimit::layout(), "robot::GetCartesianLimit::Response", same, 1),
        (g::Header::layout(), "gripper::CommandHeader", same, 0),
        (g::ConnectRequest::layout(), "gripper::Connect::Request", same, 0),
        (
            g::GraspRequest::layout(),
            "gripper::Grasp::Request",
            |f| match f {
                "epsilon_inner" => "epsilon.inner".into(),
                "epsilon_outer" => "epsilon.outer".into(),
                _ => f.into(),
            },
            0,
        ),
        (g::MoveRequest::layout(), "gripper::Move::Request", same, 0),
        (g::GripperState::layout(), "gripper::GripperState", same, 0),
    ]
}

const COMMANDS: [(&str, Command); 14] = [
    ("Connect", Command::Connect),
    ("Move", Command::Move),
    ("StopMove", Command::StopMove),
    ("GetCartesianLimit", Command::GetCartesianLimit),
    ("SetCollisionBehavior", Command::SetCollisionBehavior),
    ("SetJointImpedance", Command::SetJointImpedance),
    ("SetCartesianImpedance", Command::SetCartesianImpedance),
    ("SetGuidingMode", Command::SetGuidingMode),
    ("SetEEToK", Command::SetEEToK),
    ("SetNEToEE", Command::SetNEToEE),
    ("SetLoad", Command::SetLoad),
    ("SetFilters", Command::SetFilters),
    ("AutomaticErrorRecovery", Command::AutomaticErrorRecovery),
    ("LoadModelLibrary", Command::LoadModelLibrary),
];

/// Every message field: its offset and size, and each message's size.
fn layouts(src: &mut String, want: &mut BTreeMap<String, String>) {
    for (layout, ty, member, base) in checks() {
        let mut total = 0;
        for (f, at, size) in layout {
            let m = member(f);
            let key = format!("{ty}.{m}");
            writeln!(src, "  printf(\"{key} %zu %zu\\n\", offsetof({ty}, {m}) - {base}, sizeof((({ty}*)0)->{m}));")
                .unwrap();
            want.insert(key, format!("{at} {size}"));
            total = at + size;
        }
        if base == 0 {
            writeln!(src, "  printf(\"sizeof {ty} %zu\\n\", sizeof({ty}));").unwrap();
            want.insert(format!("sizeof {ty}"), total.to_string());
        }
    }
}

/// Every command's code and its request and response sizes, robot and hand.
fn commands(src: &mut String, want: &mut BTreeMap<String, String>) {
    for (name, c) in COMMANDS {
        let t = format!("robot::{name}");
        writeln!(src, "  printf(\"code {name} %u\\n\", (unsigned)robot::Command::k{name});").unwrap();
        want.insert(format!("code {name}"), (c as u32).to_string());
        writeln!(src, "  printf(\"request {name} %zu\\n\", sizeof({t}::Message<{t}::Request>));").unwrap();
        want.insert(format!("request {name}"), Request::size_of(c).to_string());
        writeln!(src, "  printf(\"response {name} %zu\\n\", sizeof({t}::Message<{t}::Response>));").unwrap();
        want.insert(format!("response {name}"), Response::size_of(c).to_string());
    }
    for (name, c) in [
        ("Connect", g::Command::Connect),
        ("Homing", g::Command::Homing),
        ("Grasp", g::Command::Grasp),
        ("Move", g::Command::Move),
        ("Stop", g::Command::Stop),
    ] {
        let t = format!("gripper::{name}");
        writeln!(src, "  printf(\"gripper request {name} %zu\\n\", sizeof({t}::Message<{t}::Request>));").unwrap();
        want.insert(format!("gripper request {name}"), g::Request::size_of(c).to_string());
        writeln!(src, "  printf(\"gripper response {name} %zu\\n\", sizeof({t}::Message<{t}::Response>));").unwrap();
        want.insert(format!("gripper response {name}"), g::Response::size_of(c).to_string());
    }
}

/// The protocol's versions, ports, status codes and error names.
fn codes(src: &mut String, want: &mut BTreeMap<String, String>) {
    let codes: [(&str, &str, u32); 12] = [
        ("robot::kVersion", "robot version", VERSION as u32),
        ("gripper::kVersion", "gripper version", g::VERSION as u32),
        ("robot::kCommandPort", "robot port", COMMAND_PORT as u32),
        ("gripper::kCommandPort", "gripper port", g::COMMAND_PORT as u32),
        ("robot::Move::Status::kReflexAborted", "Move ReflexAborted", MoveStatus::ReflexAborted as u32),
        ("robot::Move::Status::kAborted", "Move Aborted", MoveStatus::Aborted as u32),
        (
            "robot::Move::ControllerMode::kExternalController",
            "ExternalController",
            MoveControllerMode::ExternalController as u32,
        ),
        (
            "robot::Move::MotionGeneratorMode::kJointVelocity",
            "Move JointVelocity",
            MoveMotionGeneratorMode::JointVelocity as u32,
        ),
        (
            "robot::MotionGeneratorMode::kJointVelocity",
            "state JointVelocity",
            MotionGeneratorMode::JointVelocity as u32,
        ),
        (
            "robot::RobotMode::kAutomaticErrorRecovery",
            "AutomaticErrorRecovery",
            RobotMode::AutomaticErrorRecovery as u32,
        ),
        ("robot::AutomaticErrorRecovery::Status::kAborted", "Recovery Aborted", RecoveryStatus::Aborted as u32),
        ("gripper::Grasp::Status::kAborted", "gripper Aborted", g::Status::Aborted as u32),
    ];
    for (c, key, v) in codes {
        writeln!(src, "  printf(\"{key} %u\\n\", (unsigned)({c}));").unwrap();
        want.insert(key.to_string(), v.to_string());
    }
    for (i, n) in NAMES.iter().enumerate() {
        writeln!(src, "  printf(\"error {i} %s\\n\", robot::getErrorName(robot::Error({i})));").unwrap();
        want.insert(format!("error {i}"), n.to_string());
    }
}

/// The C++ program and what it must print, key by key.
fn program() -> (String, BTreeMap<String, String>) {
    let mut src = String::from(
        "#include <cstddef>\n#include <cstdio>\n#include <stdexcept>\n\
         #include <research_interface/robot/service_types.h>\n#include <research_interface/robot/rbk_types.h>\n\
         #include <research_interface/robot/error.h>\n#include <research_interface/gripper/types.h>\n\
         using namespace research_interface;\nint main() {\n",
    );
    let mut want = BTreeMap::new();
    layouts(&mut src, &mut want);
    commands(&mut src, &mut want);
    codes(&mut src, &mut want);
    src.push_str("  return 0;\n}\n");
    (src, want)
}

#[test]
fn every_size_offset_code_and_name_matches_the_c_headers() {
    let Some(cxx) = ["c++", "g++", "clang++"].into_iter().find(|c| Process::new(c).arg("--version").output().is_ok())
    else {
        eprintln!("SKIPPED: no C++ compiler here to read the headers with");
        return;
    };
    let dir = std::env::temp_dir().join(format!("fci-layout-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (src, want) = program();
    std::fs::write(dir.join("layout.cpp"), src).unwrap();
    let include = concat!(env!("CARGO_MANIFEST_DIR"), "/c");
    let out = Process::new(cxx)
        .args(["-std=c++14", "-w", "-I", include, "layout.cpp", "-o", "layout"])
        .current_dir(&dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{cxx}: {}", String::from_utf8_lossy(&out.stderr));
    let run = Process::new(dir.join("layout")).output().unwrap();
    let text = String::from_utf8(run.stdout).unwrap();
    let mut have = BTreeMap::new();
    for line in text.lines() {
        let (k, v) = line.rsplit_once(' ').unwrap();
        // Offsets print as "OFFSET SIZE": split once more for those keys.
        let (k, v) = match want.get(k) {
            Some(_) => (k.to_string(), v.to_string()),
            None => {
                let (k2, off) = k.rsplit_once(' ').unwrap();
                (k2.to_string(), format!("{off} {v}"))
            }
        };
        have.insert(k, v);
    }
    let _ = std::fs::remove_dir_all(&dir);
    let mut wrong = Vec::new();
    for (k, v) in &want {
        if have.get(k) != Some(v) {
            wrong.push(format!("{k}: ours {v}, C {:?}", have.get(k)));
        }
    }
    assert!(wrong.is_empty(), "{} of {} differ:\n{}", wrong.len(), want.len(), wrong.join("\n"));
    assert_eq!(ROBOT_STATE_SIZE, 2373);
    assert_eq!(ROBOT_COMMAND_SIZE, 370);
    assert_eq!(g::GRIPPER_STATE_SIZE, 23);
    eprintln!("{} layout facts checked against {cxx}", want.len());
}
