//! Weights files in safetensors, read through mmap. f32, f16 and bf16 are converted
//! to f32 at load; every other dtype is refused. The configuration travels in the
//! `__metadata__` under `imagemanip.config` (JSON), with `imagemanip.trained` and
//! free-form `imagemanip.provenance`.

use crate::config::{Config, ConfigError};
use crate::WeightsError;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

pub const KEY_CONFIG: &str = "imagemanip.config";
pub const KEY_TRAINED: &str = "imagemanip.trained";
pub const KEY_PROVENANCE: &str = "imagemanip.provenance";

/// A tensor as a weights file stores it, in f32 (the kernels' `Tensor` is the blocked
/// activation layout).
#[derive(Clone, Debug, PartialEq)]
pub struct StoredTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// What a file held, before the contract check.
#[derive(Debug)]
pub struct RawWeights {
    pub config: Result<Config, ConfigError>,
    pub trained: Option<bool>,
    pub provenance: Option<String>,
    pub tensors: BTreeMap<String, StoredTensor>,
    /// Tensors whose dtype cannot be read, by name and dtype.
    pub unsupported: Vec<(String, String)>,
    pub file_bytes: usize,
}

fn to_f32(v: &TensorView<'_>) -> Option<Vec<f32>> {
    let b = v.data();
    Some(match v.dtype() {
        Dtype::F32 => b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
        Dtype::F16 => b.chunks_exact(2).map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32()).collect(),
        Dtype::BF16 => b.chunks_exact(2).map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32()).collect(),
        _ => return None,
    })
}

/// Parse a safetensors image (the bytes of a file).
pub fn parse(bytes: &[u8]) -> Result<RawWeights, WeightsError> {
    let (_, meta) =
        SafeTensors::read_metadata(bytes).map_err(|e| WeightsError::Format(format!("safetensors header: {e}")))?;
    let st = SafeTensors::deserialize(bytes).map_err(|e| WeightsError::Format(format!("safetensors: {e}")))?;
    let md: HashMap<String, String> = meta.metadata().clone().unwrap_or_default();
    let config = match md.get(KEY_CONFIG) {
        Some(j) => Config::from_json(j),
        None => Err(ConfigError::Missing(KEY_CONFIG)),
    };
    let trained = md.get(KEY_TRAINED).map(|v| v == "true");
    let mut tensors = BTreeMap::new();
    let mut unsupported = Vec::new();
    for (name, view) in st.tensors() {
        match to_f32(&view) {
            Some(data) => {
                tensors.insert(name, StoredTensor { shape: view.shape().to_vec(), data });
            }
            None => unsupported.push((name, format!("{:?}", view.dtype()))),
        }
    }
    unsupported.sort();
    Ok(RawWeights {
        config,
        trained,
        provenance: md.get(KEY_PROVENANCE).cloned(),
        tensors,
        unsupported,
        file_bytes: bytes.len(),
    })
}

/// Read a weights file through mmap.
pub fn read(path: &Path) -> Result<RawWeights, WeightsError> {
    let f = std::fs::File::open(path).map_err(|e| WeightsError::Io(format!("{}: {e}", path.display())))?;
    let len = f.metadata().map_err(|e| WeightsError::Io(format!("{}: {e}", path.display())))?.len();
    if len < 8 {
        return Err(WeightsError::Format(format!(
            "{}: {len} bytes is too short for a safetensors file",
            path.display()
        )));
    }
    // SAFETY: the map is read-only and dropped before we return; a file changed under
    // us can give wrong values, not unsoundness we act on (every value is checked).
    let map = unsafe { memmap2::Mmap::map(&f) }.map_err(|e| WeightsError::Io(format!("{}: {e}", path.display())))?;
    parse(&map)
}

/// Write tensors (f32, or f16 when `half`) with the config and provenance.
pub fn write(
    path: &Path,
    config: &Config,
    trained: bool,
    provenance: &str,
    tensors: &BTreeMap<String, StoredTensor>,
    half_precision: bool,
) -> Result<(), WeightsError> {
    let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = tensors
        .iter()
        .map(|(n, t)| {
            let b = if half_precision {
                t.data.iter().flat_map(|&v| half::f16::from_f32(v).to_le_bytes()).collect()
            } else {
                t.data.iter().flat_map(|v| v.to_le_bytes()).collect()
            };
            (n.clone(), b, t.shape.clone())
        })
        .collect();
    let dtype = if half_precision { Dtype::F16 } else { Dtype::F32 };
    let views = bytes
        .iter()
        .map(|(n, b, s)| TensorView::new(dtype, s.clone(), b).map(|v| (n.clone(), v)))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| WeightsError::Format(format!("tensor view: {e}")))?;
    let md = HashMap::from([
        (KEY_CONFIG.to_string(), config.to_json()),
        (KEY_TRAINED.to_string(), trained.to_string()),
        (KEY_PROVENANCE.to_string(), provenance.to_string()),
    ]);
    let out = safetensors::serialize(views, Some(md)).map_err(|e| WeightsError::Format(format!("serialise: {e}")))?;
    crate::atomic::write(path, &out).map_err(|e| WeightsError::Io(format!("{}: {e}", path.display())))
}
