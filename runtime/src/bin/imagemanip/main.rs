//! `imagemanip`: the deployed binary: `run` (the runtime process), `infer`, `bench`,
//! `weights init|inspect|convert`, and `robot fk|gravity` (the Panda model's numbers).

mod bench;
mod infer;
mod robot;
mod run_cmd;
mod run_error;
mod weights_cmd;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "imagemanip", version, about = "ImageManip on a Franka Emika Panda")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The Panda model (imagemanip-hal): forward kinematics, gravity torques.
    #[command(subcommand)]
    Robot(robot::RobotCommand),
    /// Weights files: make, inspect, convert.
    #[command(subcommand)]
    Weights(weights_cmd::WeightsCommand),
    /// Latency of the single-view network and the two-view pipeline, optionally against ONNX Runtime.
    Bench(bench::BenchArgs),
    /// The pipeline on image files: maps as .npy and PNG, candidates and action as JSON.
    Infer(infer::InferArgs),
    /// The runtime process: frames in, camera moves and actions out (iceoryx2 links).
    Run(run_cmd::RunArgs),
}

/// What ends a subcommand: any error, said on stderr with exit 2.
pub type BoxError = Box<dyn std::error::Error>;

fn main() -> ExitCode {
    imagemanip_link::config::end_quietly_on_closed_stdout();
    let cli = Cli::parse();
    let r = match cli.command {
        Command::Robot(c) => robot::run(c),
        Command::Weights(c) => weights_cmd::run(c),
        // `--check` with a bar missed: exit 1, as kernel-bench's.
        Command::Bench(a) => match bench::run(a) {
            Ok(false) => return ExitCode::from(1),
            r => r.map(|_| ()),
        },
        Command::Infer(a) => infer::run(a),
        Command::Run(a) => run_cmd::run(a),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
