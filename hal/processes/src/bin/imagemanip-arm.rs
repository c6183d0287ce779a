//! imagemanip-arm: see `imagemanip_processes::arm`.

use clap::Parser;
use imagemanip_link::config::ArmBackend;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "imagemanip-arm", about = "The arm controller: goals in, 1 kHz control, state and status out")]
struct Args {
    /// The deployed processes' TOML file (default: the bundled one, against the simulator).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override the config's service-name prefix.
    #[arg(long)]
    prefix: Option<String>,
    /// Override `arm.backend`: sim (the simulator over the links) or fci (a Panda over FCI).
    #[arg(long)]
    backend: Option<ArmBackend>,
    /// Override `arm.robot`, the FCI robot's address (implies --backend fci).
    #[arg(long)]
    robot: Option<String>,
}

fn main() -> ExitCode {
    let a = Args::parse();
    imagemanip_link::config::process_main("imagemanip-arm", a.config.as_deref(), a.prefix, |c| {
        let mut c = c.clone();
        type Error = Box<dyn std::error::Error>;
        if let Some(r) = &a.robot {
            c = c.with_fci_robot(r).map_err(Error::from)?;
        } else if let Some(b) = a.backend {
            c = c.with_backend(b)?;
        }
        imagemanip_processes::arm::run(&c).map_err(Error::from)
    })
}
