//! The simulator's command line (`imagemanip-sim`): the product tools that run the
//! runtime on the simulated robot, and starting the deployed processes against it
//! (for `examples/mock_loop` and the process tests).
//!
//! * [`run`]: one episode with a policy (oracle, random, or the model through the
//!   runtime's pipeline), its report, its pictures.
//! * [`model_policy`]: the pipeline driven on simulated frames.
//! * [`eval`]: many seeds, the success table per category and split.
//! * [`collect`]: training data (docs/DATA.md).
//! * [`images`]: PNG and NPY output.
//! * [`processes`]: the deployed processes started against the simulator.
//! * [`progress`]: a progress bar for long work, on a terminal only.
//! * [`records`]: a folder's scene records, appended as scenes finish and resumed.
//! * [`serve`]: the simulated world as hardware for the deployed processes.
//! * [`summary`]: the main job's table and headline figures, for a person.
//! * [`view_outcomes`]: the view scorer's training data, every next view's episode.

pub mod collect;
pub mod error;
pub mod eval;
pub mod fci_bench;
pub mod images;
pub mod model_policy;
pub mod processes;
pub mod progress;
pub(crate) mod records;
pub mod run;
pub mod serve;
pub mod summary;
pub mod view_outcomes;
