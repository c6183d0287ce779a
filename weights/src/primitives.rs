//! A deployment's weights files, one per primitive (spec "Primitives"): which file
//! serves which task, checked when the files are given, not when a task first needs one.

use crate::config::Primitive;
use crate::{CheckedWeights, WeightsError};
use std::path::{Path, PathBuf};

const TASKS: [Primitive; 2] = [Primitive::Push, Primitive::Pull];

/// Loaded and checked files, at most one serving each task, all of one input size.
pub struct PrimitiveWeights {
    files: Vec<(PathBuf, CheckedWeights)>,
}

impl std::fmt::Debug for PrimitiveWeights {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "PrimitiveWeights({})", self.describe())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum PrimitiveWeightsError {
    #[error("no weights file given")]
    NoFiles,
    #[error("{}: {source}", path.display())]
    Load {
        path: PathBuf,
        #[source]
        source: WeightsError,
    },
    #[error("{} and {} both serve the {} task: give one file per primitive", first.display(), second.display(), task.name())]
    TwoServe { task: Primitive, first: PathBuf, second: PathBuf },
    #[error("{} takes {:?} and {} takes {:?}: a deployment's files take one input size", first.display(), first_hw, second.display(), second_hw)]
    Sizes { first: PathBuf, first_hw: [usize; 2], second: PathBuf, second_hw: [usize; 2] },
    #[error("no weights file serves the {} task (given: {given})", task.name())]
    NoneServes { task: Primitive, given: String },
}

impl PrimitiveWeights {
    /// Load and check every file; refuse two files serving one task, or files of
    /// different input sizes.
    pub fn load(paths: &[PathBuf]) -> Result<Self, PrimitiveWeightsError> {
        let mut files: Vec<(PathBuf, CheckedWeights)> = Vec::with_capacity(paths.len());
        for path in paths {
            let w = crate::load(path, false)
                .map_err(|source| PrimitiveWeightsError::Load { path: path.clone(), source })?;
            for (other, o) in &files {
                if let Some(&task) = TASKS.iter().find(|&&t| w.config.serves(t) && o.config.serves(t)) {
                    return Err(PrimitiveWeightsError::TwoServe { task, first: other.clone(), second: path.clone() });
                }
                if o.config.input_hw != w.config.input_hw {
                    return Err(PrimitiveWeightsError::Sizes {
                        first: other.clone(),
                        first_hw: o.config.input_hw,
                        second: path.clone(),
                        second_hw: w.config.input_hw,
                    });
                }
            }
            files.push((path.clone(), w));
        }
        if files.is_empty() {
            return Err(PrimitiveWeightsError::NoFiles);
        }
        Ok(Self { files })
    }

    /// The file serving `task`, or an error naming the task and what each file serves.
    pub fn for_task(&self, task: Primitive) -> Result<(&Path, &CheckedWeights), PrimitiveWeightsError> {
        self.files
            .iter()
            .find(|(_, w)| w.config.serves(task))
            .map(|(p, w)| (p.as_path(), w))
            .ok_or_else(|| PrimitiveWeightsError::NoneServes { task, given: self.describe() })
    }

    /// Refuse up front a task list that some task of which no file serves.
    pub fn check_tasks(&self, tasks: &[Primitive]) -> Result<(), PrimitiveWeightsError> {
        tasks.iter().try_for_each(|&t| self.for_task(t).map(|_| ()))
    }

    /// The input size all files take.
    pub fn input_hw(&self) -> [usize; 2] {
        self.files[0].1.config.input_hw
    }

    /// Whether every file is trained (not a random initialisation).
    pub fn trained(&self) -> bool {
        self.files.iter().all(|(_, w)| w.trained)
    }

    /// "a.safetensors (push), b.safetensors (push and pull)".
    pub fn describe(&self) -> String {
        let serves = |w: &CheckedWeights| w.config.primitive.map_or("push and pull", |p| p.name());
        self.files.iter().map(|(p, w)| format!("{} ({})", p.display(), serves(w))).collect::<Vec<_>>().join(", ")
    }
}
