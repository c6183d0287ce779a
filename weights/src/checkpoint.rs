//! PyTorch checkpoints as `torch.save` writes them: a zip archive holding `data.pkl`
//! and one entry per storage under `data/`. The state_dict may be the pickled value
//! itself or sit under a `state_dict` or `model` key. Read without Python; no entry
//! may inflate beyond the archive's own size (nor all of them together), and no tensor
//! view may reach outside its storage.

use crate::config::ConfigError;
use crate::file::{RawWeights, StoredTensor};
use crate::pickle::{self, StorageDtype, TensorRef, Value};
use crate::{Config, WeightsError};
use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::Path;

fn fmt_err(m: impl std::fmt::Display) -> WeightsError {
    WeightsError::Format(format!("PyTorch checkpoint: {m}"))
}

/// Read one entry, refusing to inflate past `limit` bytes, and charge what it inflated
/// to; the entries together may not inflate beyond the archive's size either.
fn entry(
    z: &mut zip::ZipArchive<std::io::Cursor<&[u8]>>,
    name: &str,
    limit: &mut usize,
) -> Result<Vec<u8>, WeightsError> {
    let mut f = z.by_name(name).map_err(|e| fmt_err(format!("entry {name}: {e}")))?;
    let mut out = Vec::new();
    (&mut f).take(*limit as u64 + 1).read_to_end(&mut out).map_err(|e| fmt_err(format!("entry {name}: {e}")))?;
    if out.len() > *limit {
        return Err(fmt_err(format!(
            "entry {name} inflates beyond the archive's size, alone or with the entries before it (a zip bomb?)"
        )));
    }
    *limit -= out.len();
    Ok(out)
}

fn element(b: &[u8], dtype: StorageDtype) -> f32 {
    match dtype {
        StorageDtype::F32 => f32::from_le_bytes(b.try_into().unwrap()),
        StorageDtype::F16 => half::f16::from_le_bytes(b.try_into().unwrap()).to_f32(),
        StorageDtype::BF16 => half::bf16::from_le_bytes(b.try_into().unwrap()).to_f32(),
        StorageDtype::F64 => f64::from_le_bytes(b.try_into().unwrap()) as f32,
        StorageDtype::I64 => i64::from_le_bytes(b.try_into().unwrap()) as f32,
        StorageDtype::I32 => i32::from_le_bytes(b.try_into().unwrap()) as f32,
        StorageDtype::I8 => b[0] as i8 as f32,
        StorageDtype::U8 | StorageDtype::Bool => b[0] as f32,
    }
}

/// A strided view of a storage, gathered into a contiguous f32 tensor.
fn materialise(t: &TensorRef, storage: &[u8], name: &str) -> Result<StoredTensor, WeightsError> {
    let es = t.dtype.size();
    if storage.len() < t.storage_numel.saturating_mul(es) {
        return Err(fmt_err(format!(
            "{name}: storage {} holds {} bytes, needs {}",
            t.key,
            storage.len(),
            t.storage_numel * es
        )));
    }
    let numel = t
        .size
        .iter()
        .try_fold(1usize, |a, &s| a.checked_mul(s))
        .ok_or_else(|| fmt_err(format!("{name}: size overflows")))?;
    if numel > 0 {
        let last = t
            .size
            .iter()
            .zip(&t.stride)
            .try_fold(t.offset, |a, (&s, &st)| (s - 1).checked_mul(st).and_then(|x| x.checked_add(a)))
            .ok_or_else(|| fmt_err(format!("{name}: view overflows")))?;
        if last >= t.storage_numel {
            return Err(fmt_err(format!(
                "{name}: view reaches element {last} of a {}-element storage",
                t.storage_numel
            )));
        }
    }
    let mut data = Vec::with_capacity(numel);
    let mut idx = vec![0usize; t.size.len()];
    for _ in 0..numel {
        let off = t.offset + idx.iter().zip(&t.stride).map(|(i, s)| i * s).sum::<usize>();
        data.push(element(&storage[off * es..(off + 1) * es], t.dtype));
        for d in (0..idx.len()).rev() {
            idx[d] += 1;
            if idx[d] < t.size[d] {
                break;
            }
            idx[d] = 0;
        }
    }
    Ok(StoredTensor { shape: t.size.clone(), data })
}

/// The state_dict inside a loaded pickle.
fn state_dict(v: Value) -> Result<Vec<(Value, Value)>, WeightsError> {
    let Value::Dict(items) = v else {
        return Err(fmt_err("the pickled value is not a dict"));
    };
    let holds_tensors = items.iter().any(|(_, v)| matches!(v, Value::StoredTensor(_)));
    if holds_tensors {
        return Ok(items);
    }
    for key in ["state_dict", "model"] {
        if let Some((_, inner)) = items.iter().find(|(k, _)| matches!(k, Value::Str(s) if s == key)) {
            return state_dict(inner.clone());
        }
    }
    Err(fmt_err("no tensors at the top level nor under `state_dict` or `model`"))
}

/// Parse a checkpoint image; the config comes from beside it.
pub fn parse(bytes: &[u8], config: Result<Config, ConfigError>) -> Result<RawWeights, WeightsError> {
    let mut z =
        zip::ZipArchive::new(std::io::Cursor::new(bytes)).map_err(|e| fmt_err(format!("not a zip archive: {e}")))?;
    let pkl = (0..z.len())
        .filter_map(|i| z.name_for_index(i).and_then(|n| n.ok()).map(|n| n.to_string()))
        .find(|n| n == "data.pkl" || n.ends_with("/data.pkl"))
        .ok_or_else(|| fmt_err("no data.pkl in the archive"))?;
    let prefix = pkl.trim_end_matches("data.pkl").to_string();
    // What all entries together may inflate to: torch.save stores them uncompressed, so
    // the archive's own size (plus slack for a compressed pickle).
    let mut inflate = bytes.len() + (1 << 20);
    let value = pickle::load(&entry(&mut z, &pkl, &mut inflate)?).map_err(fmt_err)?;
    let mut storages: HashMap<String, Vec<u8>> = HashMap::new();
    let mut tensors = BTreeMap::new();
    // Views may share a storage (tied weights), so the tensors can hold more elements
    // than the file has bytes; but never more than the model the config describes
    // (plus slack for BatchNorm counters) or the file's own size, whichever is larger.
    let budget = config.as_ref().map_or(0, |c| crate::contract::parameter_count(c) + 4096).max(bytes.len());
    let mut total = 0usize;
    for (k, v) in state_dict(value)? {
        let Value::Str(name) = k else { return Err(fmt_err(format!("state_dict key {k:?} is not a string"))) };
        let Value::StoredTensor(t) = v else { return Err(fmt_err(format!("{name}: value is not a tensor"))) };
        if !storages.contains_key(&t.key) {
            let s = entry(&mut z, &format!("{prefix}data/{}", t.key), &mut inflate)?;
            storages.insert(t.key.clone(), s);
        }
        let numel = t.size.iter().try_fold(1usize, |a, &s| a.checked_mul(s)).unwrap_or(usize::MAX);
        total = total.saturating_add(numel);
        if total > budget {
            return Err(fmt_err(format!("tensors add up to more than {budget} elements, the model's size (refused)")));
        }
        let tensor = materialise(&t, &storages[&t.key], &name)?;
        tensors.insert(name, tensor);
    }
    Ok(RawWeights {
        config,
        trained: None,
        provenance: None,
        tensors,
        unsupported: Vec::new(),
        file_bytes: bytes.len(),
    })
}

/// Read a checkpoint and the JSON config given beside it.
pub fn read(path: &Path, config_json: &Path) -> Result<RawWeights, WeightsError> {
    let io = |p: &Path, e: std::io::Error| WeightsError::Io(format!("{}: {e}", p.display()));
    let config = std::fs::read_to_string(config_json).map_err(|e| io(config_json, e))?;
    let bytes = std::fs::read(path).map_err(|e| io(path, e))?;
    parse(&bytes, Config::from_json(&config))
}
