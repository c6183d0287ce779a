//! Fuzzing every reader of outside bytes, in the test command, for a bounded time and
//! under a 2 GiB address-space limit: the PyTorch pickle and its zip, safetensors and
//! their config, image files, camera frames, every message type of the links, FCI
//! datagrams and TCP messages. Each target mutates real seeds (flips, interesting
//! values, lying lengths, cuts, repeats) with a fixed-seed generator, so a run is
//! reproducible; an input that panics is written to `target/fuzz-crashes/`.
//!
//! The test re-runs itself as a child under `setrlimit(RLIMIT_AS, 2 GiB)`: an
//! allocation past the limit aborts the child (exit by SIGABRT), which fails the test
//! as "unbounded memory"; a child that outlives its wall-clock bound is killed and
//! fails it as a hang. Bars: 0 panics, 0 aborts, within memory and time.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const CHILD: &str = "IMAGEMANIP_FUZZ_CHILD";
const ADDRESS_SPACE: u64 = 2 << 30;
/// The whole run's bound; far above its usual time, so only a hang reaches it.
const WALL: Duration = Duration::from_secs(600);
/// Each target's share of the run: it stops at this many cases or this long.
const TARGET_TIME: Duration = Duration::from_secs(4);

fn main() {
    match std::env::var(CHILD).as_deref() {
        Ok("fuzz") => std::process::exit(child()),
        // The judge's own checks: a panicking target and an unbounded allocation.
        Ok("panic") => {
            std::panic::set_hook(Box::new(|_| {}));
            let r = fuzz("self-test", &[vec![1]], 1, 3, &|_| panic!("a target that panics"));
            std::process::exit((r.panics > 0) as i32)
        }
        Ok("oom") => {
            let v = vec![1u8; 3 << 30];
            std::process::exit(v[12345] as i32 + 10)
        }
        _ => {}
    }
    // The judge must be able to fail: a panicking input and a 3 GiB allocation do.
    let (code, signal) = run_child("panic");
    assert_eq!((code, signal), (Some(1), None), "the self-test's panic was not counted");
    let (code, signal) = run_child("oom");
    assert_eq!((code, signal), (None, Some(libc::SIGABRT)), "a 3 GiB allocation passed the 2 GiB limit");
    let t = Instant::now();
    match run_child("fuzz") {
        (Some(0), _) => {
            println!("fuzz: 0 panics, 0 aborts, within {} GiB, {:.1} s", ADDRESS_SPACE >> 30, t.elapsed().as_secs_f64())
        }
        (Some(c), _) => panic!("fuzz: inputs panicked (exit {c}); see target/fuzz-crashes/"),
        (None, Some(libc::SIGABRT)) => {
            panic!("fuzz: the child aborted: an allocation past {} GiB (unbounded memory)", ADDRESS_SPACE >> 30)
        }
        (None, s) => panic!("fuzz: the child died by signal {s:?}"),
    }
}

/// Run this binary again as a child in `mode`, under the memory limit; its exit code
/// or the signal that ended it.
fn run_child(mode: &str) -> (Option<i32>, Option<i32>) {
    use std::os::unix::process::{CommandExt, ExitStatusExt};
    let exe = std::env::current_exe().unwrap();
    let mut cmd = Command::new(exe);
    cmd.env(CHILD, mode);
    if mode != "fuzz" {
        // The self-tests' failures are expected: keep their messages out of the log.
        cmd.stderr(std::process::Stdio::null());
    }
    // SAFETY: setrlimit is async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            let lim = libc::rlimit { rlim_cur: ADDRESS_SPACE, rlim_max: ADDRESS_SPACE };
            if libc::setrlimit(libc::RLIMIT_AS, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let mut child = cmd.spawn().unwrap();
    let t = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t.elapsed() > WALL {
            let _ = child.kill();
            panic!("fuzz: the {mode} child still ran after {WALL:?}: a hang");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    (status.code(), status.signal())
}

/// splitmix64: a fixed-seed generator, so every run tries the same inputs.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// Mutate `b` in place: 1 to 8 edits, each a bit flip, an interesting byte, a lying
/// little-endian length (u32 or u64), a repeated block, or a cut. `hot` bytes at the
/// start (a header) take most edits.
fn mutate(b: &mut Vec<u8>, rng: &mut Rng, hot: usize) {
    for _ in 0..1 + rng.below(8) {
        if b.is_empty() {
            b.push(rng.next() as u8);
        }
        let n = b.len();
        let at = if rng.below(4) != 0 { rng.below(hot.min(n)) } else { rng.below(n) };
        match rng.below(6) {
            0 => b[at] ^= 1 << rng.below(8),
            1 => b[at] = [0u8, 1, 0x7f, 0x80, 0xff, b'(', b'q', b'h', b'{', b'"'][rng.below(10)],
            2 => {
                let v: u64 = [0, 1, u32::MAX as u64, u64::MAX, 1 << 31, 1 << 40, n as u64 * 2][rng.below(7)];
                let w = if rng.below(2) == 0 { 4 } else { 8 };
                let end = (at + w).min(n);
                b[at..end].copy_from_slice(&v.to_le_bytes()[..end - at]);
            }
            3 => {
                let len = 1 + rng.below(64.min(n - at));
                let block = b[at..at + len].to_vec();
                for _ in 0..1 + rng.below(16) {
                    b.splice(at..at, block.iter().copied());
                }
            }
            4 => b.truncate(at),
            _ => b.insert(at, rng.next() as u8),
        }
    }
}

struct Report {
    name: &'static str,
    cases: u64,
    panics: u64,
    slowest: Duration,
}

/// Run `target` on mutations of `seeds` for `TARGET_TIME` or `max_cases`; a panicking
/// input is saved.
fn fuzz(name: &'static str, seeds: &[Vec<u8>], hot: usize, max_cases: u64, target: &dyn Fn(&[u8])) -> Report {
    let mut rng = Rng(name.bytes().fold(0xcbf2_9ce4_8422_2325, |h, c| (h ^ c as u64).wrapping_mul(0x100_0000_01b3)));
    let mut r = Report { name, cases: 0, panics: 0, slowest: Duration::ZERO };
    let t = Instant::now();
    let mut input = Vec::new();
    while r.cases < max_cases && t.elapsed() < TARGET_TIME {
        input.clear();
        input.extend_from_slice(&seeds[rng.below(seeds.len())]);
        // Every tenth case runs a seed as it is; the rest, mutations of one.
        if !r.cases.is_multiple_of(10) {
            mutate(&mut input, &mut rng, hot);
        }
        let one = Instant::now();
        let ok = catch_unwind(AssertUnwindSafe(|| target(&input))).is_ok();
        r.slowest = r.slowest.max(one.elapsed());
        r.cases += 1;
        if !ok {
            r.panics += 1;
            let dir = crash_dir();
            let _ = std::fs::create_dir_all(&dir);
            let _ = std::fs::write(dir.join(format!("{name}-{}", r.cases)), &input);
        }
    }
    r
}

fn crash_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/fuzz-crashes")
}

fn fixture(name: &str) -> Vec<u8> {
    std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/fixtures").join(name)).unwrap()
}

/// A message's bytes as the message: every field of every message type is an integer,
/// a float or an array of them, for which every bit pattern is a value.
fn as_message<T: Copy + Default>(b: &[u8]) -> T {
    let mut m = T::default();
    let n = b.len().min(std::mem::size_of::<T>());
    // SAFETY: T is a #[repr(C)] message of integers and floats (see above); at most
    // size_of::<T>() bytes are written into it.
    unsafe { std::ptr::copy_nonoverlapping(b.as_ptr(), &mut m as *mut T as *mut u8, n) };
    m
}

fn message_bytes<T: Copy>(m: &T) -> Vec<u8> {
    // SAFETY: reading the bytes of a plain #[repr(C)] value (padding is explicit).
    unsafe { std::slice::from_raw_parts(m as *const T as *const u8, std::mem::size_of::<T>()).to_vec() }
}

fn child() -> i32 {
    // A panic is counted and its input saved; the default hook's message is enough.
    let reports: Vec<Report> = [weights(), images(), links(), fci()].into_iter().flatten().collect();
    let mut panics = 0;
    for r in &reports {
        println!(
            "{{\"fuzz\":\"{}\",\"cases\":{},\"panics\":{},\"slowest_ms\":{:.2}}}",
            r.name,
            r.cases,
            r.panics,
            r.slowest.as_secs_f64() * 1e3
        );
        panics += r.panics;
    }
    (panics > 0) as i32
}

fn weights() -> Vec<Report> {
    use imagemanip_weights::{check, checkpoint, file, init, pickle, Config};
    let pth = fixture("small.pth");
    let pkl = {
        let mut z = zip::ZipArchive::new(std::io::Cursor::new(&pth[..])).unwrap();
        let mut v = Vec::new();
        std::io::Read::read_to_end(&mut z.by_name("small/data.pkl").unwrap(), &mut v).unwrap();
        v
    };
    let wrapped = [fixture("wrapped_model.pth"), fixture("wrapped_params.pth")];
    let config_json = String::from_utf8(fixture("small.config.json")).unwrap();
    // A small safetensors file: a few tensors of the contract and the config.
    let small_st = {
        let c: Config = Config::from_json(&config_json).unwrap();
        let all = init::random(&c, 3);
        let few = all.into_iter().filter(|(k, _)| k.starts_with("encoder.bn1") || k.starts_with("heads.")).collect();
        let p = std::env::temp_dir().join(format!("imagemanip-fuzz-{}.safetensors", std::process::id()));
        file::write(&p, &c, false, "fuzz seed", &few, true).unwrap();
        let b = std::fs::read(&p).unwrap();
        let _ = std::fs::remove_file(&p);
        b
    };
    let header = 8 + u64::from_le_bytes(small_st[..8].try_into().unwrap()) as usize;
    vec![
        fuzz("pickle", &[pkl], 4096, 20_000, &|b| {
            let _ = pickle::load(b);
        }),
        // The real 4 MB checkpoint one pick in nine: each of its cases inflates megabytes,
        // the two small torch.save files' cases take microseconds.
        fuzz(
            "torch-zip",
            &[&wrapped[..], &wrapped[..], &wrapped[..], &wrapped[..], &[pth]].concat(),
            4096,
            20_000,
            &|b| {
                if let Ok(raw) = checkpoint::parse(b, Ok(Config::default())) {
                    let _ = check::check(raw, false);
                }
            },
        ),
        fuzz("safetensors", &[small_st], header, 20_000, &|b| {
            if let Ok(raw) = file::parse(b) {
                let _ = check::check(raw, false);
            }
        }),
        fuzz("config-json", &[config_json.into_bytes()], 600, 20_000, &|b| {
            if let Ok(c) = Config::from_json(&String::from_utf8_lossy(b)) {
                let _ = c.problems();
            }
        }),
    ]
}

fn images() -> Vec<Report> {
    let png = {
        let img = image::RgbImage::from_fn(24, 16, |x, y| image::Rgb([x as u8 * 10, y as u8 * 15, 7]));
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Png).unwrap();
        out.into_inner()
    };
    vec![fuzz("png", &[png], 64, 20_000, &|b| {
        let _ = imagemanip_link::images::decode_rgb(b);
    })]
}

fn links() -> Vec<Report> {
    use imagemanip_link::messages::*;
    use imagemanip_link::received::Checked;
    use imagemanip_runtime::input::{Frame, Preprocess};
    let now = now_ns();
    let header = FrameHeader {
        width: 40,
        height: 30,
        stride: 120,
        pid: 1,
        capture_ns: now,
        intrinsics: [40.0, 40.0, 20.0, 15.0],
        ..FrameHeader::default()
    };
    // A frame: its header's bytes, then a u32 payload length, then the pixels.
    let mut frame_seed = message_bytes(&header);
    frame_seed.extend(3600u32.to_le_bytes());
    frame_seed.extend((0..3600u32).map(|i| i as u8));
    let hlen = std::mem::size_of::<FrameHeader>();
    let pool = imagemanip_kernels::ThreadPool::new(1);
    let frames = fuzz("frame", &[frame_seed], hlen + 4, 20_000, &|b| {
        let h: FrameHeader = as_message(b);
        let claimed = b.get(hlen..hlen + 4).map_or(0, |x| u32::from_le_bytes(x.try_into().unwrap()) as usize);
        let px = b.get(hlen + 4..).unwrap_or(&[]);
        // The payload is what shared memory holds; the claim may lie about it.
        let len = claimed.min(px.len());
        if h.check(len).is_ok() {
            let f = Frame::new(&px[..len], h.width as usize, h.height as usize, h.stride as usize).unwrap();
            let mut pre = Preprocess::new([16, 16], [0.5; 3], [0.25; 3]);
            let mut out = imagemanip_kernels::Tensor::zeros(imagemanip_kernels::Shape::new(3, 16, 16, 0));
            let [fx, fy, cx, cy] = h.intrinsics;
            let k = imagemanip_runtime::geometry::Intrinsics { fx, fy, cx, cy };
            pre.run(&f, &k, &pool, &mut out);
        }
    });
    fn message<T: Copy + Default + Checked>(name: &'static str, seed: T, then: &dyn Fn(&T)) -> Report {
        let seeds = [message_bytes(&seed), message_bytes(&T::default())];
        fuzz(name, &seeds, std::mem::size_of::<T>(), 20_000, &|b| {
            let m: T = as_message(b);
            if m.check().is_ok() {
                then(&m);
            }
        })
    }
    let state = RobotStateMsg { stamp_ns: now, q: [0.1; 7], ..RobotStateMsg::default() };
    let goal = ArmGoal {
        kind: GoalKind::Execute as u32,
        stamp_ns: now,
        primitive: Primitive::Push as u32,
        ..ArmGoal::default()
    };
    let goal = ArmGoal { rotation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], ..goal };
    vec![
        frames,
        message("RobotStateMsg", state, &|m| {
            let _ = imagemanip_link::convert::from_msg(m, Duration::ZERO);
        }),
        message("ArmGoal", goal, &|_| {}),
        message("ArmStatus", ArmStatus { state: GoalStatus::Done as u32, ..ArmStatus::default() }, &|m| {
            let _ = m.reason().len();
        }),
        message("Heartbeat", Heartbeat { pid: 1, stamp_ns: now, ..Heartbeat::default() }, &|_| {}),
        message("DecisionMsg", DecisionMsg { rotation: goal.rotation, ..DecisionMsg::default() }, &|_| {}),
        message("TorqueCommand", TorqueCommand::default(), &|_| {}),
        message("GripperCommand", GripperCommand::new(GripperAction::Move, 0, 0.0, 0.0), &|_| {}),
        message("GripperStatus", GripperStatus::default(), &|_| {}),
        message("SimControl", SimControl { task: 1, ..SimControl::new(SimCommand::Reset) }, &|_| {}),
        message("SimReport", SimReport::default(), &|_| {}),
    ]
}

fn fci() -> Vec<Report> {
    use imagemanip_fci::protocol::wire::Field;
    use imagemanip_fci::protocol::{gripper, robot};
    let state = {
        let mut b = vec![0u8; robot::ROBOT_STATE_SIZE];
        robot::RobotState::default().put(&mut b);
        b
    };
    let command = {
        let mut b = vec![0u8; robot::ROBOT_COMMAND_SIZE];
        robot::RobotCommand::default().put(&mut b);
        b
    };
    let gstate = {
        let mut b = vec![0u8; gripper::GRIPPER_STATE_SIZE];
        gripper::GripperState::default().put(&mut b);
        b
    };
    let requests = fci_requests();
    vec![
        fuzz("fci-RobotState", &[state], robot::ROBOT_STATE_SIZE, 20_000, &|b| {
            if let Ok(s) = robot::RobotState::decode(b) {
                let _ = imagemanip_fci::client::arm::to_hal(&s);
            }
        }),
        fuzz("fci-RobotCommand", &[command], robot::ROBOT_COMMAND_SIZE, 20_000, &|b| {
            let _ = robot::RobotCommand::decode(b);
        }),
        fuzz("fci-GripperState", &[gstate], gripper::GRIPPER_STATE_SIZE, 20_000, &|b| {
            let _ = gripper::GripperState::decode(b);
        }),
        fuzz("fci-tcp", &requests, 64, 20_000, &|b| {
            let _ = robot::Request::decode(b);
            let _ = robot::Response::decode(b);
            let _ = gripper::Request::decode(b);
            let _ = gripper::Response::decode(b);
        }),
    ]
}

/// Seeds for the TCP decoders: robot requests as our client encodes them.
fn fci_requests() -> Vec<Vec<u8>> {
    use imagemanip_fci::protocol::robot::*;
    let requests = [
        Request::Connect(ConnectRequest { version: 5, udp_port: 40000 }),
        Request::StopMove,
        Request::GetCartesianLimit(GetCartesianLimitRequest { id: 3 }),
        Request::SetCollisionBehavior(imagemanip_fci::Setup::default().collision),
        Request::SetJointImpedance(JointImpedance { K_theta: [3000.0; 7] }),
        Request::SetLoad(Load { m_load: 0.5, F_x_Cload: [0.0, 0.0, 0.05], I_load: [0.001; 9] }),
        Request::AutomaticErrorRecovery,
    ];
    requests
        .iter()
        .map(|r| {
            let mut b = vec![0u8; Request::size_of(r.command()) + 64];
            let n = r.encode(7, &mut b);
            b.truncate(n);
            b
        })
        .collect()
}
