//! Starting the deployed processes against the simulator, for the mock loop and the
//! fault tests: the same binaries as on the robot (`imagemanip-arm`,
//! `imagemanip-camera`, `imagemanip run`) plus `imagemanip-sim serve` as the hardware.

use crate::error::ToolError;
use imagemanip_link::messages::{SimCommand, SimControl, SimReport};
use imagemanip_link::services::{Receiver, Sender, SIM_CONTROL, SIM_REPORT};
use imagemanip_link::{Links, Wait};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The folder of the workspace's binaries for this build profile.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("own path");
    let mut d = exe.parent().expect("folder").to_path_buf();
    // Examples and tests live one level below the profile folder.
    if d.ends_with("examples") || d.ends_with("deps") {
        d.pop();
    }
    d
}

/// The processes' binaries, brought up to date with this build's profile (`cargo run
/// --example mock_loop` builds only the example).
/// What `scripts/run.sh` builds, in one invocation: the same package and target set, so
/// that cargo's feature unification is the same and this build compiles nothing after it.
pub const BUILD_SET: [&str; 3] = ["--workspace", "--bins", "--examples"];

pub fn ensure_built() -> Result<(), ToolError> {
    // Always through cargo, which knows what is stale: binaries that merely exist may be
    // older than the code.
    let profile = bin_dir().file_name().and_then(|n| n.to_str()).unwrap_or("release").to_string();
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let st = Command::new(cargo)
        .args(["build", "--profile", if profile == "debug" { "dev" } else { &profile }])
        .args(BUILD_SET)
        .status()
        .map_err(|e| ToolError::Program { program: "cargo build".into(), why: e.to_string() })?;
    if !st.success() {
        return Err(ToolError::Program {
            program: "cargo build".into(),
            why: format!("the processes failed to build ({st})"),
        });
    }
    Ok(())
}

pub fn binary(name: &str) -> Result<PathBuf, ToolError> {
    let p = bin_dir().join(name);
    if p.exists() {
        Ok(p)
    } else {
        Err(ToolError::Program {
            program: p.display().to_string(),
            why: "not built: cargo build --release --workspace --bins --examples".into(),
        })
    }
}

pub struct Proc {
    pub name: &'static str,
    pub child: Child,
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Start `name` with `args`, its stderr into `log_dir/<name>.log`.
pub fn start(name: &'static str, bin: &str, args: &[&str], log_dir: &Path) -> Result<Proc, ToolError> {
    std::fs::create_dir_all(log_dir).map_err(ToolError::at(log_dir))?;
    let log_path = log_dir.join(format!("{name}.log"));
    let log = std::fs::File::create(&log_path).map_err(ToolError::at(&log_path))?;
    let child = Command::new(binary(bin)?)
        .args(args)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .map_err(|e| ToolError::Program { program: bin.into(), why: e.to_string() })?;
    Ok(Proc { name, child })
}

/// The mock loop's handle on the simulator: resets and ground truth.
pub struct SimHandle {
    pub control: Sender<SimControl>,
    pub report: Receiver<SimReport>,
    pub last: Option<SimReport>,
}

impl SimHandle {
    pub fn connect(links: &Links) -> Result<Self, ToolError> {
        Ok(Self { control: links.sender(&SIM_CONTROL)?, report: links.receiver(&SIM_REPORT)?, last: None })
    }

    /// The newest report, waiting up to `timeout` for one matching `pred`.
    pub fn wait_for(&mut self, timeout: Duration, pred: impl Fn(&SimReport) -> bool) -> Result<SimReport, ToolError> {
        let t = Instant::now();
        while t.elapsed() < timeout {
            if let Wait::Message(r) = self.report.wait(Duration::from_millis(50), timeout)? {
                self.last = Some(r);
                if pred(&r) {
                    return Ok(r);
                }
            }
        }
        Err(ToolError::Peer(format!(
            "no simulator report as expected within {timeout:?} (last: {:?})",
            self.last.map(|r| r.episode)
        )))
    }

    pub fn reset(
        &mut self,
        episode: u64,
        seed: u64,
        category: u32,
        task: u32,
        long: bool,
    ) -> Result<SimReport, ToolError> {
        self.control.send(SimControl {
            episode,
            seed,
            category,
            task,
            long_horizon: long as u32,
            ..SimControl::new(SimCommand::Reset)
        })?;
        self.wait_for(Duration::from_secs(20), |r| r.episode == episode)
    }
}
