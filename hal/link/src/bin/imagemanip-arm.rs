//! imagemanip-arm: the arm controller process (see `imagemanip_link::arm_process`).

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
    let r = imagemanip_link::config::Config::load(a.config.as_deref()).map_err(|e| e.to_string()).and_then(|mut c| {
        if let Some(p) = a.prefix {
            c.prefix = p;
        }
        imagemanip_link::arm_process::run(&c)
    });
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("imagemanip-arm: error: {e}");
            ExitCode::from(2)
        }
    }
}
