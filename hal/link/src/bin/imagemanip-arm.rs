//! imagemanip-arm: see `imagemanip_link::arm_process`.

use clap::Parser;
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
}

fn main() -> ExitCode {
    let a = Args::parse();
    imagemanip_link::config::process_main(
        "imagemanip-arm",
        a.config.as_deref(),
        a.prefix,
        imagemanip_link::arm_process::run,
    )
}
