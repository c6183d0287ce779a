//! The learned policy: the runtime's two-view pipeline, loaded for the simulator's
//! episodes (`run::episode` drives it through the runtime's episode).

use crate::error::ToolError;
use imagemanip_kernels::Isa;
use imagemanip_runtime::geometry::{pose_from_column_major, Pose};
use imagemanip_runtime::pipeline::Pipeline;
use imagemanip_runtime::plan::TwoViewPlan;
use imagemanip_runtime::prior::PriorError;
use imagemanip_sim::camera::Capture;
use std::path::Path;

pub struct ModelPolicy {
    pub pipe: Pipeline,
    /// Network input size (square).
    pub size: u32,
    pub trained: bool,
}

pub fn pose(c: &Capture) -> Result<Pose, PriorError> {
    pose_from_column_major(&c.info.o_t_cam)
}

impl ModelPolicy {
    pub fn load(path: &Path, threads: usize) -> Result<Self, ToolError> {
        let w8 = imagemanip_weights::load(path, false).map_err(ToolError::at(&path))?;
        let [h, w] = w8.config.input_hw;
        if h != w {
            return Err(ToolError::Input(format!(
                "{}: input_hw {h}x{w}; the simulated camera renders square images",
                path.display()
            )));
        }
        let trained = w8.trained;
        let plan = TwoViewPlan::new(&w8, Isa::from_env()?, threads).map_err(ToolError::at(&path))?;
        Ok(Self { pipe: Pipeline::new(plan, 5.0), size: h as u32, trained })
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
