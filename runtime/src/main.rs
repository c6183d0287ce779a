//! `imagemanip`: the deployed binary. Subcommands so far: `weights init|inspect`,
//! and `robot fk|gravity` (the Panda model's numbers for checks against other tools).

mod bench;
mod infer;
mod robot;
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
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let r = match cli.command {
        Command::Robot(c) => robot::run(c),
        Command::Weights(c) => weights_cmd::run(c),
        Command::Bench(a) => bench::run(a),
        Command::Infer(a) => infer::run(a),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
