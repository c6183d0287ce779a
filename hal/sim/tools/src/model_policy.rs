//! The learned policy: the runtime's two-view pipeline, loaded for the simulator's
//! episodes (`run::episode` drives it through the runtime's episode).

use crate::error::ToolError;
use imagemanip_kernels::Isa;
use imagemanip_runtime::geometry::{pose_from_column_major, Pose};
use imagemanip_runtime::pipeline::Pipeline;
use imagemanip_runtime::plan::TwoViewPlan;
use imagemanip_runtime::prior::PriorError;
use imagemanip_sim::camera::Capture;
use imagemanip_sim::Primitive;
use imagemanip_weights::PrimitiveWeights;
use std::path::PathBuf;
use std::sync::Arc;

pub fn pose(c: &Capture) -> Result<Pose, PriorError> {
    pose_from_column_major(&c.info.o_t_cam)
}

/// The model's networks, one weights file per primitive, and each task's pipeline,
/// made when the task first runs.
pub struct ModelPolicy {
    weights: Arc<PrimitiveWeights>,
    threads: usize,
    pipes: Vec<(Primitive, Pipeline)>,
    /// Network input size (square).
    pub size: u32,
    pub trained: bool,
}

impl ModelPolicy {
    /// Load `paths` (one file per primitive) for pipelines of `threads` each.
    pub fn load(paths: &[PathBuf], threads: usize) -> Result<Self, ToolError> {
        Self::sharing(Arc::new(PrimitiveWeights::load(paths)?), threads)
    }

    /// Pipelines of their own on files loaded once (an evaluation's jobs).
    pub fn sharing(weights: Arc<PrimitiveWeights>, threads: usize) -> Result<Self, ToolError> {
        let [h, w] = weights.input_hw();
        if h != w {
            return Err(ToolError::Input(format!(
                "{}: input_hw {h}x{w}; the simulated camera renders square images",
                weights.describe()
            )));
        }
        let trained = weights.trained();
        Ok(Self { weights, threads, pipes: Vec::new(), size: h as u32, trained })
    }

    pub fn weights(&self) -> &Arc<PrimitiveWeights> {
        &self.weights
    }

    /// The pipeline of the file serving `task`; an error names a task no file serves.
    pub fn pipeline(&mut self, task: Primitive) -> Result<&mut Pipeline, ToolError> {
        let i = match self.pipes.iter().position(|(t, _)| *t == task) {
            Some(i) => i,
            None => {
                let (path, w8) = self.weights.for_task(task)?;
                let plan = TwoViewPlan::new(w8, Isa::from_env()?, self.threads).map_err(ToolError::at(path))?;
                self.pipes.push((task, Pipeline::new(plan, 5.0)));
                self.pipes.len() - 1
            }
        };
        Ok(&mut self.pipes[i].1)
    }
}

/// Mean |d - gt| / gt over pixels with ground truth (gt > 0).
pub fn absrel(d: &[f32], gt: &[f32]) -> Option<f64> {
    let (mut sum, mut n) = (0.0f64, 0usize);
    for (&a, &g) in d.iter().zip(gt) {
        if g > 0.0 && a.is_finite() {
            sum += ((a - g).abs() / g) as f64;
            n += 1;
        }
    }
    (n > 0).then(|| sum / n as f64)
}
