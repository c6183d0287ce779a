//! `imagemanip weights ...`: make, inspect and convert weights files.

use clap::Subcommand;
use imagemanip_weights::{contract, file, init, Config, WeightsError};
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum WeightsCommand {
    /// A complete, randomly initialised imagemanip-v1 file (`trained: false`).
    Init {
        #[arg(long)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
        /// A JSON config (the spec's keys; missing keys take their defaults).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Store f16 instead of f32 (loaded as f32).
        #[arg(long)]
        f16: bool,
    },
    /// A PyTorch checkpoint (torch.save of a state_dict, or of a dict holding it under
    /// `state_dict` / `model`) and its JSON config, checked, to the runtime's format.
    Convert {
        checkpoint: PathBuf,
        #[arg(long)]
        config: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Mark the weights as trained (the checkpoint itself cannot say).
        #[arg(long)]
        trained: bool,
        /// Free-form provenance stored in the file (data, steps, commit, ...).
        #[arg(long, default_value = "")]
        provenance: String,
        #[arg(long)]
        f16: bool,
    },
    /// Config, version, trained or not, size and tensor table; exit 0 only if the file
    /// passes the contract check, else every problem and exit 2.
    Inspect {
        file: PathBuf,
        /// Accept tensors the contract does not name.
        #[arg(long)]
        allow_unexpected: bool,
        /// List every tensor with its shape (178 of them in the full network).
        #[arg(long)]
        tensors: bool,
    },
}

pub fn run(c: WeightsCommand) -> Result<(), crate::BoxError> {
    match c {
        WeightsCommand::Init { seed, out, config, f16 } => {
            let cfg = match config {
                Some(p) => {
                    let s = std::fs::read_to_string(&p).map_err(|e| format!("{}: {e}", p.display()))?;
                    Config::from_json(&s).map_err(|e| format!("{}: {e}", p.display()))?
                }
                None => Config::default(),
            };
            let t = init::random(&cfg, seed);
            let provenance = format!("imagemanip weights init --seed {seed} (He-style init, random BN statistics)");
            file::write(&out, &cfg, false, &provenance, &t, f16)?;
            println!(
                "wrote {} ({} parameters, {})",
                out.display(),
                contract::parameter_count(&cfg),
                if f16 { "f16" } else { "f32" }
            );
            Ok(())
        }
        WeightsCommand::Convert { checkpoint, config, out, trained, provenance, f16 } => {
            let mut raw = imagemanip_weights::checkpoint::read(&checkpoint, &config)
                .map_err(|e| format!("{}: {e}", checkpoint.display()))?;
            raw.trained = Some(trained);
            let w = imagemanip_weights::check::check(raw, false).map_err(|p| {
                p.iter().map(|p| format!("{}: {p}", checkpoint.display())).collect::<Vec<_>>().join("\nerror: ")
            })?;
            let prov = format!("converted from {} by imagemanip weights convert; {provenance}", checkpoint.display());
            file::write(&out, &w.config, trained, &prov, &w.tensors, f16)?;
            println!("wrote {} ({} tensors, trained: {trained})", out.display(), w.tensors.len());
            Ok(())
        }
        WeightsCommand::Inspect { file: path, allow_unexpected, tensors } => {
            let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
            match imagemanip_weights::load(&path, allow_unexpected) {
                Ok(w) => {
                    println!("file: {} ({bytes} bytes)", path.display());
                    println!("version: {}", w.config.version);
                    println!("trained: {}", w.trained);
                    println!(
                        "primitive: {}",
                        w.config.primitive.map_or("push and pull (one file for both)", |p| p.name())
                    );
                    println!("provenance: {}", w.provenance);
                    println!("config: {}", w.config.to_json());
                    println!("parameters: {}", contract::parameter_count(&w.config));
                    println!("tensors: {} (the contract's, checked; --tensors lists them)", w.tensors.len());
                    for (n, t) in w.tensors.iter().filter(|_| tensors) {
                        println!("  {n} {:?}", t.shape);
                    }
                    Ok(())
                }
                // One line per problem, each naming the file and the tensor.
                Err(WeightsError::Contract(problems)) => Err(problems
                    .iter()
                    .map(|p| format!("{}: {p}", path.display()))
                    .collect::<Vec<_>>()
                    .join("\nerror: ")
                    .into()),
                Err(e) => Err(format!("{}: {e}", path.display()).into()),
            }
        }
    }
}
