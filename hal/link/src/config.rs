//! The deployed processes' configuration: one TOML file, validated at start with
//! errors that name the key. The bundled default (`config/default.toml`) runs against
//! the simulator.

use serde::Deserialize;
use std::path::{Path, PathBuf};

pub const DEFAULT: &str = include_str!("../config/default.toml");

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeployConfig {
    pub prefix: String,
    pub camera: CameraConfig,
    pub arm: ArmConfig,
    pub runtime: RuntimeConfig,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CameraBackend {
    Sim,
    Folder,
    V4l2,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub backend: CameraBackend,
    pub folder: PathBuf,
    pub rate_hz: f64,
    pub deadline_ms: u64,
    pub hand_eye: [f64; 16],
    pub intrinsics: [f64; 4],
    /// v4l2 backend: the device node and the size to capture (its intrinsics above).
    #[serde(default)]
    pub device: PathBuf,
    #[serde(default)]
    pub width: u32,
    #[serde(default)]
    pub height: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ArmBackend {
    /// The simulator's arm and hand over the links (`imagemanip-sim serve`).
    Sim,
    /// A Panda (or `imagemanip-sim serve --fci`) over FCI version 5 at `arm.robot`.
    Fci,
}

/// libfranka's `RealtimeConfig`: `enforce` refuses to run a control loop without
/// SCHED_FIFO and locked memory; `ignore` runs it anyway and says so.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Realtime {
    Enforce,
    #[default]
    Ignore,
}

/// What the arm process sets on an FCI robot after connecting (`[arm.fci]`); every
/// key optional, libfranka's examples' values by default.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FciConfig {
    /// Contact (lower) and collision (upper) thresholds: joint torques (Nm), then the
    /// Cartesian wrench (N, Nm), one level for the acceleration and nominal phases.
    pub lower_torque_thresholds: [f64; 7],
    pub upper_torque_thresholds: [f64; 7],
    pub lower_force_thresholds: [f64; 6],
    pub upper_force_thresholds: [f64; 6],
    pub joint_impedance: [f64; 7],
    pub cartesian_impedance: [f64; 6],
    /// NE_T_EE and EE_T_K, row-major 4x4 (identity: the Franka Hand's TCP).
    pub ne_t_ee: [f64; 16],
    pub ee_t_k: [f64; 16],
    /// The payload: mass (kg), centre of mass in the flange frame (m), inertia (kg m^2,
    /// row-major 3x3).
    pub load_mass: f64,
    pub load_com: [f64; 3],
    pub load_inertia: [f64; 9],
}

const IDENTITY: [f64; 16] = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];

impl Default for FciConfig {
    fn default() -> Self {
        Self {
            lower_torque_thresholds: [20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0],
            upper_torque_thresholds: [40.0, 40.0, 36.0, 36.0, 24.0, 20.0, 16.0],
            lower_force_thresholds: [20.0, 20.0, 20.0, 25.0, 25.0, 25.0],
            upper_force_thresholds: [60.0; 6],
            joint_impedance: [3000.0, 3000.0, 3000.0, 2500.0, 2500.0, 2000.0, 2000.0],
            cartesian_impedance: [3000.0, 3000.0, 3000.0, 300.0, 300.0, 300.0],
            ne_t_ee: IDENTITY,
            ee_t_k: IDENTITY,
            load_mass: 0.0,
            load_com: [0.0; 3],
            load_inertia: [0.0; 9],
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmConfig {
    pub backend: ArmBackend,
    /// The robot's address (the `fci` backend): its FCI host, or the loopback address
    /// of `imagemanip-sim serve --fci`.
    #[serde(default)]
    pub robot: String,
    #[serde(default)]
    pub realtime: Realtime,
    #[serde(default)]
    pub fci: FciConfig,
    pub runtime_deadline_ms: u64,
    pub workspace_min: [f64; 3],
    pub workspace_max: [f64; 3],
    pub cpu: i32,
    pub priority: i32,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RuntimeConfig {
    /// One weights file per primitive (spec "Primitives"): a path or a list of paths.
    #[serde(deserialize_with = "one_or_more")]
    pub weights: Vec<PathBuf>,
    pub threads: usize,
    pub seed: u64,
    /// An arm whose state stops this long is gone: the runtime ends the episode.
    pub arm_deadline_ms: u64,
}

/// `weights = "a"` or `weights = ["a", "b"]`.
fn one_or_more<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<PathBuf>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum OneOrMore {
        One(PathBuf),
        More(Vec<PathBuf>),
    }
    Ok(match OneOrMore::deserialize(d)? {
        OneOrMore::One(p) => vec![p],
        OneOrMore::More(v) => v,
    })
}

#[derive(Debug, thiserror::Error)]
pub enum DeployConfigError {
    #[error("{file}: {what}")]
    Parse { file: String, what: String },
    #[error("{file}: {key}: {what}")]
    Invalid { file: String, key: &'static str, what: String },
    #[error("--prefix {0}")]
    Prefix(#[from] PrefixError),
}

impl DeployConfig {
    /// `path`, or the bundled default.
    pub fn load(path: Option<&Path>) -> Result<Self, DeployConfigError> {
        let (file, text) = match path {
            Some(p) => (
                p.display().to_string(),
                std::fs::read_to_string(p)
                    .map_err(|e| DeployConfigError::Parse { file: p.display().to_string(), what: e.to_string() })?,
            ),
            None => ("(bundled default)".to_string(), DEFAULT.to_string()),
        };
        Self::parse(&file, &text)
    }

    pub fn parse(file: &str, text: &str) -> Result<Self, DeployConfigError> {
        let c: DeployConfig =
            toml::from_str(text).map_err(|e| DeployConfigError::Parse { file: file.into(), what: e.to_string() })?;
        let bad = |key, what: String| Err(DeployConfigError::Invalid { file: file.into(), key, what });
        if let Err(what) = check_prefix(&c.prefix) {
            return bad("prefix", what.to_string());
        }
        if !(c.camera.rate_hz > 0.0 && c.camera.rate_hz <= 120.0) {
            return bad("camera.rate_hz", format!("{} outside (0, 120]", c.camera.rate_hz));
        }
        if !(10..=10_000).contains(&c.camera.deadline_ms) {
            return bad("camera.deadline_ms", format!("{} outside 10..=10000", c.camera.deadline_ms));
        }
        let he = c.camera.hand_eye;
        let r = nalgebra::Matrix3::new(he[0], he[1], he[2], he[4], he[5], he[6], he[8], he[9], he[10]);
        if !he.iter().all(|v| v.is_finite())
            || (r.transpose() * r - nalgebra::Matrix3::identity()).norm() > 1e-6
            || (r.determinant() - 1.0).abs() > 1e-6
            || he[12..] != [0.0, 0.0, 0.0, 1.0]
        {
            return bad(
                "camera.hand_eye",
                "not a rigid transform (rotation block orthonormal, last row 0 0 0 1)".into(),
            );
        }
        if c.camera.backend == CameraBackend::Folder && !c.camera.folder.is_dir() {
            return bad("camera.folder", format!("{} is not a folder", c.camera.folder.display()));
        }
        if c.camera.backend == CameraBackend::V4l2 {
            if c.camera.device.as_os_str().is_empty() {
                return bad("camera.device", "the v4l2 backend needs a device node (for example /dev/video4)".into());
            }
            if !(2..=8192).contains(&c.camera.width)
                || !c.camera.width.is_multiple_of(2)
                || !(1..=8192).contains(&c.camera.height)
            {
                return bad(
                    "camera.width",
                    format!("{}x{}: an even width and a height within 8192", c.camera.width, c.camera.height),
                );
            }
        }
        if c.camera.backend != CameraBackend::Sim && !c.camera.intrinsics.iter().all(|v| v.is_finite() && *v > 0.0) {
            return bad("camera.intrinsics", "the folder and v4l2 backends need fx, fy, cx, cy > 0".into());
        }
        if !(10..=10_000).contains(&c.arm.runtime_deadline_ms) {
            return bad("arm.runtime_deadline_ms", format!("{} outside 10..=10000", c.arm.runtime_deadline_ms));
        }
        let finite = c.arm.workspace_min.iter().chain(&c.arm.workspace_max).all(|v| v.is_finite());
        if !finite || (0..3).any(|i| !(c.arm.workspace_min[i] < c.arm.workspace_max[i])) {
            return bad("arm.workspace_min", "finite, each entry below workspace_max's".into());
        }
        if c.arm.backend == ArmBackend::Fci && c.arm.robot.trim().is_empty() {
            return bad("arm.robot", "the fci backend needs the robot's address (for example 172.16.0.2)".into());
        }
        if let Err((key, what)) = check_fci(&c.arm.fci) {
            return bad(key, what);
        }
        if !(0..=99).contains(&c.arm.priority) {
            return bad("arm.priority", format!("{} outside 0..=99 (SCHED_FIFO)", c.arm.priority));
        }
        if !(10..=10_000).contains(&c.runtime.arm_deadline_ms) {
            return bad("runtime.arm_deadline_ms", format!("{} outside 10..=10000", c.runtime.arm_deadline_ms));
        }
        if !(1..=2).contains(&c.runtime.weights.len()) {
            return bad(
                "runtime.weights",
                format!("{} files: one or two (one per primitive)", c.runtime.weights.len()),
            );
        }
        if c.runtime.threads == 0 || c.runtime.threads > 64 {
            return bad("runtime.threads", format!("{} outside 1..=64", c.runtime.threads));
        }
        Ok(c)
    }

    /// A config that runs the arm over FCI at `robot` (the command lines' `--robot`).
    pub fn with_fci_robot(mut self, robot: &str) -> Result<Self, DeployConfigError> {
        self.arm.backend = ArmBackend::Fci;
        self.arm.robot = robot.to_string();
        if robot.trim().is_empty() {
            return Err(DeployConfigError::Invalid { file: "--robot".into(), key: "arm.robot", what: "empty".into() });
        }
        Ok(self)
    }

    /// `--backend`: the fci backend needs a robot address.
    pub fn with_backend(mut self, backend: ArmBackend) -> Result<Self, DeployConfigError> {
        self.arm.backend = backend;
        if backend == ArmBackend::Fci && self.arm.robot.trim().is_empty() {
            let what = "empty: --backend fci needs --robot HOST or arm.robot in the config".into();
            return Err(DeployConfigError::Invalid { file: "--backend".into(), key: "arm.robot", what });
        }
        Ok(self)
    }

    /// A relative path of the config: against the working directory, else against the
    /// folders above the running binary (so that a checkout's bundled default works
    /// from any folder in it).
    pub fn resolve(&self, p: &Path) -> PathBuf {
        if p.is_absolute() || p.exists() {
            return p.to_path_buf();
        }
        let exe = std::env::current_exe().unwrap_or_default();
        exe.ancestors().map(|a| a.join(p)).find(|c| c.exists()).unwrap_or_else(|| p.to_path_buf())
    }

    /// Whether a point (base frame) lies in the arm's allowed workspace.
    pub fn in_workspace(&self, p: &[f64; 3]) -> bool {
        (0..3).all(|i| (self.arm.workspace_min[i]..=self.arm.workspace_max[i]).contains(&p[i]))
    }
}

/// A service-name prefix: 1 to 64 letters, digits, '-' and '_' (iceoryx2 names are
/// bounded, and the prefix is a path component of each).
pub fn check_prefix(p: &str) -> Result<(), PrefixError> {
    if p.is_empty() || p.len() > 64 || !p.chars().all(|ch| ch.is_ascii_alphanumeric() || "-_".contains(ch)) {
        return Err(PrefixError(p.to_string()));
    }
    Ok(())
}

/// A prefix that cannot name services.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{0:?}: 1 to 64 letters, digits, '-' and '_'")]
pub struct PrefixError(pub String);

fn rigid_row_major(t: &[f64; 16]) -> bool {
    let r = nalgebra::Matrix3::new(t[0], t[1], t[2], t[4], t[5], t[6], t[8], t[9], t[10]);
    t.iter().all(|v| v.is_finite())
        && (r.transpose() * r - nalgebra::Matrix3::identity()).norm() < 1e-6
        && (r.determinant() - 1.0).abs() < 1e-6
        && t[12..] == [0.0, 0.0, 0.0, 1.0]
}

fn check_fci(f: &FciConfig) -> Result<(), (&'static str, String)> {
    let thresholds: [(&'static str, &[f64]); 4] = [
        ("arm.fci.lower_torque_thresholds", &f.lower_torque_thresholds),
        ("arm.fci.upper_torque_thresholds", &f.upper_torque_thresholds),
        ("arm.fci.lower_force_thresholds", &f.lower_force_thresholds),
        ("arm.fci.upper_force_thresholds", &f.upper_force_thresholds),
    ];
    for (key, v) in thresholds.into_iter().chain([
        ("arm.fci.joint_impedance", &f.joint_impedance[..]),
        ("arm.fci.cartesian_impedance", &f.cartesian_impedance[..]),
    ]) {
        if !v.iter().all(|x| x.is_finite() && *x >= 0.0) {
            return Err((key, format!("{v:?}: finite and >= 0")));
        }
    }
    let lower_below_upper = (0..7).all(|i| f.lower_torque_thresholds[i] <= f.upper_torque_thresholds[i])
        && (0..6).all(|i| f.lower_force_thresholds[i] <= f.upper_force_thresholds[i]);
    if !lower_below_upper {
        return Err((
            "arm.fci.lower_torque_thresholds",
            "each contact threshold at most its collision threshold".into(),
        ));
    }
    for (key, t) in [("arm.fci.ne_t_ee", &f.ne_t_ee), ("arm.fci.ee_t_k", &f.ee_t_k)] {
        if !rigid_row_major(t) {
            return Err((key, "not a rigid transform (rotation block orthonormal, last row 0 0 0 1)".into()));
        }
    }
    // The Panda's rated payload is 3 kg.
    if !(0.0..=3.0).contains(&f.load_mass) || !f.load_com.iter().chain(&f.load_inertia).all(|v| v.is_finite()) {
        return Err(("arm.fci.load_mass", format!("{} kg: 0..=3 kg, with a finite centre and inertia", f.load_mass)));
    }
    Ok(())
}

/// A deployed process's main: load the config (`--config`, else the bundled default),
/// apply `--prefix`, run, and turn an error into a message naming the process and a
/// non-zero exit.
pub fn process_main<E: Into<Box<dyn std::error::Error>>>(
    name: &str,
    config: Option<&Path>,
    prefix: Option<String>,
    run: impl FnOnce(&DeployConfig) -> Result<(), E>,
) -> std::process::ExitCode {
    let r = || -> Result<(), Box<dyn std::error::Error>> {
        let mut c = DeployConfig::load(config)?;
        if let Some(p) = prefix {
            check_prefix(&p).map_err(DeployConfigError::Prefix)?;
            c.prefix = p;
        }
        run(&c).map_err(Into::into)
    };
    let r = r();
    match r {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{name}: error: {e}");
            std::process::ExitCode::from(2)
        }
    }
}

/// A reader that closes our stdout (`| head`) ends the process quietly, as it does a C
/// tool, instead of a panic in `println!` (Rust ignores SIGPIPE by default).
pub fn end_quietly_on_closed_stdout() {
    // SAFETY: sets one signal's disposition to its default at start-up, before any
    // thread exists; no handler code runs.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// Pin this thread to `cpu` and run it at SCHED_FIFO `priority` (0: leave as is).
/// Failing (no permission) is reported, not fatal: the loop still runs, less strictly.
pub fn realtime(cpu: i32, priority: i32) -> Vec<String> {
    let mut warnings = Vec::new();
    if cpu >= 0 {
        // SAFETY: a zeroed cpu_set_t is valid; CPU_SET writes inside it.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu as usize, &mut set);
            if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
                warnings.push(format!("arm.cpu {cpu}: {}", std::io::Error::last_os_error()));
            }
        }
    }
    if priority > 0 {
        let p = libc::sched_param { sched_priority: priority };
        // SAFETY: sched_setscheduler reads the param it is given.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) } != 0 {
            warnings.push(format!("arm.priority {priority}: {}", std::io::Error::last_os_error()));
        }
    }
    warnings
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bundled_default_is_valid() {
        let c = DeployConfig::load(None).unwrap();
        assert_eq!(c.camera.backend, CameraBackend::Sim);
        assert_eq!(c.prefix, "imagemanip");
    }

    /// The bundled configuration's weights: one file per primitive.
    const BUNDLED_WEIGHTS: &str = "weights = [\"weights/trained/imagemanip-v1-128-push.safetensors\", \"weights/trained/imagemanip-v1-128-pull.safetensors\"]";

    #[test]
    fn weights_are_one_path_or_a_list() {
        let bundled = DeployConfig::load(None).unwrap().runtime.weights;
        let per_primitive =
            ["push", "pull"].map(|p| PathBuf::from(format!("weights/trained/imagemanip-v1-128-{p}.safetensors")));
        assert_eq!(bundled, per_primitive);
        let one = DEFAULT.replacen(BUNDLED_WEIGHTS, "weights = \"common.safetensors\"", 1);
        assert_eq!(DeployConfig::parse("t.toml", &one).unwrap().runtime.weights, [PathBuf::from("common.safetensors")]);
    }

    #[test]
    fn a_v4l2_camera_needs_an_even_size() {
        let v4l2 = DEFAULT.replacen("backend = \"sim\"\nfolder", "backend = \"v4l2\"\nfolder", 1).replacen(
            "intrinsics = [0.0, 0.0, 0.0, 0.0]",
            "intrinsics = [615.0, 615.0, 320.0, 240.0]",
            1,
        );
        assert_eq!(DeployConfig::parse("t.toml", &v4l2).unwrap().camera.backend, CameraBackend::V4l2);
        let odd = v4l2.replacen("width = 640", "width = 641", 1);
        let err = DeployConfig::parse("t.toml", &odd).unwrap_err().to_string();
        assert!(err.contains("camera.width") && err.contains("641x480"), "{err}");
    }

    #[test]
    fn bad_values_are_refused_by_key() {
        let cases = [
            ("rate_hz = 30.0", "rate_hz = -1.0", "camera.rate_hz"),
            ("prefix = \"imagemanip\"", "prefix = \"a/b\"", "prefix"),
            ("priority = 0", "priority = 120", "arm.priority"),
            ("hand_eye = [0.0, 1.0,", "hand_eye = [0.0, 2.0,", "camera.hand_eye"),
            ("threads = 2", "threads = 0", "runtime.threads"),
            (BUNDLED_WEIGHTS, "weights = []", "runtime.weights"),
            ("backend = \"sim\"\nfolder", "backend = \"webcam\"\nfolder", "unknown variant `webcam`"),
            ("seed = 0", "seed = 0\ncolour = 3", "unknown field `colour`"),
            // The v4l2 backend needs the camera's intrinsics at its size, and a size it can stream.
            ("backend = \"sim\"\nfolder", "backend = \"v4l2\"\nfolder", "camera.intrinsics"),
            ("backend = \"sim\"\nfolder", "backend = \"v4l2\"\nfolder", "v4l2"),
        ];
        for (from, to, key) in cases {
            assert!(DEFAULT.contains(from), "{from}");
            let err = DeployConfig::parse("t.toml", &DEFAULT.replacen(from, to, 1)).unwrap_err().to_string();
            assert!(err.contains(key) && err.starts_with("t.toml"), "{to}: {err}");
        }
    }
}
