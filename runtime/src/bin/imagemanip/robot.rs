//! `imagemanip robot ...`: the HAL's Panda model on the command line.

use crate::BoxError;
use clap::{Subcommand, ValueEnum};
use imagemanip_hal::model::kinematics::RobotFrame;
use imagemanip_hal::model::params::{Q_MAX, Q_MIN};
use imagemanip_hal::{Panda, Vector7};

#[derive(Subcommand)]
pub enum RobotCommand {
    /// O_T_EE (or the flange pose) as 16 numbers, row-major.
    Fk {
        /// Seven joint angles (rad), comma-separated.
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        q: Vec<f64>,
        #[arg(long, value_enum, default_value_t = FrameArg::Ee)]
        frame: FrameArg,
    },
    /// Gravity torques g(q) (Nm) with the Franka Hand, 7 numbers.
    Gravity {
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        q: Vec<f64>,
    },
}

#[derive(Clone, Copy, ValueEnum)]
pub enum FrameArg {
    /// The TCP of the Franka Hand (libfranka's EE frame).
    Ee,
    Flange,
}

fn joints(q: &[f64]) -> Result<Vector7, BoxError> {
    if q.len() != 7 {
        return Err(format!("--q needs 7 joint angles, got {}", q.len()).into());
    }
    if let Some(i) = q.iter().position(|v| !v.is_finite()) {
        return Err(format!("--q: joint {} is not a finite number", i + 1).into());
    }
    for i in 0..7 {
        if !(Q_MIN[i]..=Q_MAX[i]).contains(&q[i]) {
            eprintln!(
                "warning: joint {} = {} rad is outside the Panda's range [{}, {}]",
                i + 1,
                q[i],
                Q_MIN[i],
                Q_MAX[i]
            );
        }
    }
    Ok(Vector7::from_column_slice(q))
}

fn print(values: impl IntoIterator<Item = f64>) {
    let v: Vec<String> = values.into_iter().map(|x| format!("{x:.17e}")).collect();
    println!("{}", v.join(" "));
}

pub fn run(c: RobotCommand) -> Result<(), BoxError> {
    let model = Panda::new();
    match c {
        RobotCommand::Fk { q, frame } => {
            let q = joints(&q)?;
            let f = match frame {
                FrameArg::Ee => RobotFrame::EndEffector,
                FrameArg::Flange => RobotFrame::Flange,
            };
            let m = model.frames(&q).get(f).to_homogeneous();
            print((0..16).map(|i| m[(i / 4, i % 4)]));
        }
        RobotCommand::Gravity { q } => print(model.gravity(&joints(&q)?).iter().copied()),
    }
    Ok(())
}
