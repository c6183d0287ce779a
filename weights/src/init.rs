//! A complete, randomly initialised imagemanip-v1: He-style convs and linears, and
//! BatchNorm with non-trivial statistics (so that folding is exercised).

use crate::config::Config;
use crate::contract::{self, Role};
use crate::file::StoredTensor;
use std::collections::BTreeMap;

/// SplitMix64: a small, well-mixed, seedable generator (reproducible across platforms).
pub struct SplitMix(u64);

impl SplitMix {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u = self.uniform().max(1e-300);
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * self.uniform()).cos()
    }
}

pub fn random(config: &Config, seed: u64) -> BTreeMap<String, StoredTensor> {
    let mut r = SplitMix::new(seed);
    let mut out = BTreeMap::new();
    for spec in contract::expected(config) {
        let n: usize = spec.shape.iter().product();
        let fan_in: usize = spec.shape.iter().skip(1).product::<usize>().max(1);
        let he = (2.0 / fan_in as f64).sqrt();
        let data: Vec<f32> = (0..n)
            .map(|_| match spec.role {
                Role::ConvWeight | Role::Weight => (r.normal() * he) as f32,
                Role::Bias => (r.normal() * 0.05) as f32,
                Role::BatchNorm => {
                    let part = spec.name.rsplit('.').next().unwrap_or("");
                    (match part {
                        "weight" => 0.5 + r.uniform(),
                        "bias" => 0.2 * r.normal(),
                        "running_mean" => 0.2 * r.normal(),
                        _ => 0.5 + r.uniform(), // running_var, positive
                    }) as f32
                }
            })
            .collect();
        out.insert(spec.name, StoredTensor { shape: spec.shape, data });
    }
    out
}
