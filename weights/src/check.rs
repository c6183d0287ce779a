//! The contract check: a file is usable only if its version is known, every expected
//! tensor is present with its shape and a readable dtype, nothing unexpected is there
//! (unless allowed), every value is finite and every BatchNorm variance positive.
//! All problems are collected, each naming its tensor with expected and found.

use crate::config::Config;
use crate::contract::{self, Role, IGNORED_SUFFIX};
use crate::file::{RawWeights, StoredTensor};
use std::collections::BTreeMap;

/// A file that passed, with its config and tensors.
#[derive(Debug)]
pub struct CheckedWeights {
    pub config: Config,
    pub trained: bool,
    pub provenance: String,
    pub tensors: BTreeMap<String, StoredTensor>,
}

pub fn check(raw: RawWeights, allow_unexpected: bool) -> Result<CheckedWeights, Vec<String>> {
    let mut p = Vec::new();
    let config = match raw.config {
        Ok(c) => Some(c),
        Err(e) => {
            p.push(e.to_string());
            None
        }
    };
    if raw.trained.is_none() {
        p.push(format!("no `{}` in the file's metadata", crate::file::KEY_TRAINED));
    }
    for (name, dtype) in &raw.unsupported {
        p.push(format!("{name}: dtype {dtype} is not supported (f32, f16, bf16)"));
    }
    let Some(config) = config else {
        return Err(p);
    };
    let expected = contract::expected(&config);
    for spec in &expected {
        match raw.tensors.get(&spec.name) {
            None if raw.unsupported.iter().any(|(n, _)| n == &spec.name) => {}
            None => p.push(format!("{}: missing (expected shape {:?})", spec.name, spec.shape)),
            Some(t) if t.shape != spec.shape => {
                p.push(format!("{}: shape {:?}, expected {:?}", spec.name, t.shape, spec.shape))
            }
            Some(t) => {
                if let Some(i) = t.data.iter().position(|v| !v.is_finite()) {
                    p.push(format!("{}: value {} at index {i} is not finite", spec.name, t.data[i]));
                } else if spec.role == Role::BatchNorm && spec.name.ends_with(".running_var") {
                    if let Some(i) = t.data.iter().position(|&v| v <= 0.0) {
                        p.push(format!("{}: variance {} at index {i} is not positive", spec.name, t.data[i]));
                    }
                }
            }
        }
    }
    let names: std::collections::HashSet<&str> = expected.iter().map(|s| s.name.as_str()).collect();
    for n in raw.tensors.keys() {
        if !names.contains(n.as_str()) && !n.ends_with(IGNORED_SUFFIX) && !allow_unexpected {
            p.push(format!("{n}: unexpected tensor (not in {} for this config)", config.version));
        }
    }
    if !p.is_empty() {
        return Err(p);
    }
    let mut tensors = raw.tensors;
    tensors.retain(|n, _| names.contains(n.as_str()));
    Ok(CheckedWeights {
        config,
        trained: raw.trained.unwrap_or(false),
        provenance: raw.provenance.unwrap_or_default(),
        tensors,
    })
}
