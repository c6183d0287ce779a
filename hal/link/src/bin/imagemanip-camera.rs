//! imagemanip-camera: the camera driver process (see `imagemanip_link::camera_process`).

use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "imagemanip-camera", about = "The camera driver: frames from a backend onto camera/frames")]
struct Args {
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long)]
    prefix: Option<String>,
}

fn main() -> ExitCode {
    let a = Args::parse();
    let r = imagemanip_link::config::Config::load(a.config.as_deref()).map_err(|e| e.to_string()).and_then(|mut c| {
        if let Some(p) = a.prefix {
            c.prefix = p;
        }
        imagemanip_link::camera_process::run(&c)
    });
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("imagemanip-camera: error: {e}");
            ExitCode::from(2)
        }
    }
}
