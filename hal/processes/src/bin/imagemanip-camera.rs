//! imagemanip-camera: see `imagemanip_processes::camera`.

use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "imagemanip-camera", about = "The camera driver: frames from a backend onto camera/frames")]
struct Args {
    /// The deployed processes' TOML file (default: the bundled one, against the simulator).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override the config's service-name prefix.
    #[arg(long)]
    prefix: Option<String>,
}

fn main() -> ExitCode {
    let a = Args::parse();
    imagemanip_link::config::process_main(
        "imagemanip-camera",
        a.config.as_deref(),
        a.prefix,
        imagemanip_processes::camera::run,
    )
}
