//! The configuration stored in every weights file (spec "Configuration").

pub use imagemanip_hal::executor::Primitive;
use serde::{Deserialize, Serialize};

/// The contract versions this runtime knows.
pub const KNOWN_VERSIONS: &[&str] = &["imagemanip-v1"];

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ViewGrid {
    pub azimuth_deg: [f64; 2],
    pub altitude_deg: [f64; 2],
    pub cells: [usize; 2],
    pub distance_m: [f64; 2],
}

impl Default for ViewGrid {
    fn default() -> Self {
        Self { azimuth_deg: [-20.0, 20.0], altitude_deg: [-20.0, 20.0], cells: [3, 3], distance_m: [0.30, 0.50] }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub version: String,
    pub input_hw: [usize; 2],
    pub mean: [f32; 3],
    pub std: [f32; 3],
    pub decoder_channels: [usize; 5],
    pub head_hidden: usize,
    pub policy_hidden: usize,
    pub z_dim: usize,
    pub num_proposals: usize,
    pub fusion_strides: Vec<usize>,
    pub fusion_min_votes: f64,
    pub view_grid: ViewGrid,
    pub leaky_slope: f32,
    /// The primitive these networks were trained for; None: one set for both (spec
    /// "Primitives").
    #[serde(skip_serializing_if = "Option::is_none")]
    pub primitive: Option<Primitive>,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            version: "imagemanip-v1".into(),
            input_hw: [256, 256],
            mean: [0.485, 0.456, 0.406],
            std: [0.229, 0.224, 0.225],
            decoder_channels: [256, 128, 64, 32, 16],
            head_hidden: 64,
            policy_hidden: 128,
            z_dim: 10,
            num_proposals: 100,
            fusion_strides: vec![8, 16, 32],
            fusion_min_votes: 0.25,
            view_grid: ViewGrid::default(),
            leaky_slope: 0.01,
            primitive: None,
        }
    }
}

/// A configuration a weights file cannot have.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// Absent from the file's metadata.
    #[error("no `{0}` in the file's metadata")]
    Missing(&'static str),
    #[error("config JSON: {0}")]
    Json(String),
    /// Each key out of its range, named.
    #[error("config: {}", .0.join("; "))]
    Invalid(Vec<String>),
}

impl Config {
    /// Whether these networks answer for `task`.
    pub fn serves(&self, task: Primitive) -> bool {
        self.primitive.is_none_or(|p| p == task)
    }

    /// The pixel feature width F (the last decoder block's width).
    pub fn feature_dim(&self) -> usize {
        self.decoder_channels[4]
    }

    pub fn from_json(s: &str) -> Result<Self, ConfigError> {
        let c: Config = serde_json::from_str(s).map_err(|e| ConfigError::Json(e.to_string()))?;
        let problems = c.problems();
        if problems.is_empty() {
            Ok(c)
        } else {
            Err(ConfigError::Invalid(problems))
        }
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a config always serialises")
    }

    /// Everything wrong with this configuration (empty if none).
    pub fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        if !KNOWN_VERSIONS.contains(&self.version.as_str()) {
            p.push(format!("version {:?} is not one this runtime knows ({})", self.version, KNOWN_VERSIONS.join(", ")));
        }
        for (i, &v) in self.input_hw.iter().enumerate() {
            if v == 0 || v % 32 != 0 || v > 4096 {
                p.push(format!("input_hw[{i}] = {v} must be a positive multiple of 32 up to 4096"));
            }
        }
        if self.std.iter().any(|&s| !(s > 0.0) || !s.is_finite()) || self.mean.iter().any(|m| !m.is_finite()) {
            p.push(format!("mean {:?} / std {:?} must be finite with std > 0", self.mean, self.std));
        }
        let ok_width = |w: usize| (1..=1024).contains(&w);
        if !self.decoder_channels.iter().all(|&w| ok_width(w)) {
            p.push(format!("decoder_channels {:?} must be 1..=1024 each", self.decoder_channels));
        }
        if self.feature_dim() > imagemanip_kernels::head::MAX_HEAD_IN {
            p.push(format!(
                "feature dim {} exceeds the pixel head's {}",
                self.feature_dim(),
                imagemanip_kernels::head::MAX_HEAD_IN
            ));
        }
        for (name, v) in
            [("head_hidden", self.head_hidden), ("policy_hidden", self.policy_hidden), ("z_dim", self.z_dim)]
        {
            if !(1..=4096).contains(&v) {
                p.push(format!("{name} = {v} must be 1..=4096"));
            }
        }
        if self.policy_hidden < 2 {
            p.push("policy_hidden must be at least 2 (the scorer halves it)".into());
        }
        if !(1..=10_000).contains(&self.num_proposals) {
            p.push(format!("num_proposals = {} must be 1..=10000", self.num_proposals));
        }
        let mut seen = Vec::new();
        for &s in &self.fusion_strides {
            if ![8, 16, 32].contains(&s) || seen.contains(&s) {
                p.push(format!("fusion_strides {:?} must be distinct values of 8, 16, 32", self.fusion_strides));
                break;
            }
            seen.push(s);
        }
        if !(self.fusion_min_votes > 0.0 && self.fusion_min_votes <= 1.0) {
            p.push(format!("fusion_min_votes = {} must be in (0, 1]", self.fusion_min_votes));
        }
        let g = &self.view_grid;
        let ordered = |r: [f64; 2]| r[0].is_finite() && r[1].is_finite() && r[0] <= r[1];
        if !ordered(g.azimuth_deg) || !ordered(g.altitude_deg) || !ordered(g.distance_m) || g.distance_m[0] <= 0.0 {
            p.push(format!("view_grid ranges must be finite, ordered, distances > 0: {g:?}"));
        }
        if g.cells.iter().any(|&c| c == 0 || c > 16) {
            p.push(format!("view_grid cells {:?} must be 1..=16", g.cells));
        }
        if !(0.0..=1.0).contains(&self.leaky_slope) {
            p.push(format!("leaky_slope = {} must be in [0, 1]", self.leaky_slope));
        }
        p
    }
}
