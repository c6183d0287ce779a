//! Files a run writes: RGB and label PNGs, maps through the runtime's pictures, NPY.

use imagemanip_sim::camera::Capture;
use std::path::Path;

pub fn rgb_png(path: &Path, rgb: &[u8], w: u32, h: u32) -> Result<(), String> {
    image::RgbImage::from_raw(w, h, rgb.to_vec())
        .ok_or_else(|| format!("{}: {} bytes is not {w}x{h} RGB", path.display(), rgb.len()))?
        .save(path)
        .map_err(|e| format!("{}: {e}", path.display()))
}

/// Labels as a grey image (0 background .. 3 handle, scaled to be visible).
pub fn labels_png(path: &Path, labels: &[u8], w: u32, h: u32) -> Result<(), String> {
    let grey: Vec<u8> = labels.iter().map(|&l| l.saturating_mul(80)).collect();
    image::GrayImage::from_raw(w, h, grey)
        .ok_or_else(|| format!("{}: label buffer size", path.display()))?
        .save(path)
        .map_err(|e| format!("{}: {e}", path.display()))
}

pub fn npy_f32(path: &Path, shape: &[usize], data: &[f32]) -> Result<(), String> {
    imagemanip_runtime::npy::write_f32(path, shape, data).map_err(|e| format!("{}: {e}", path.display()))
}

pub fn npy_u8(path: &Path, shape: &[usize], data: &[u8]) -> Result<(), String> {
    imagemanip_runtime::npy::write_u8(path, shape, data).map_err(|e| format!("{}: {e}", path.display()))
}

/// A view's RGB, ground-truth depth and labels under `stem` (stem.png, stem_depth.npy,
/// stem_labels.npy).
pub fn write_capture(dir: &Path, stem: &str, c: &Capture) -> Result<(), String> {
    let k = c.info.intrinsics;
    let (w, h) = (k.width, k.height);
    rgb_png(&dir.join(format!("{stem}.png")), &c.rgb, w, h)?;
    npy_f32(&dir.join(format!("{stem}_depth.npy")), &[h as usize, w as usize], &c.depth)?;
    npy_u8(&dir.join(format!("{stem}_labels.npy")), &[h as usize, w as usize], &c.labels)
}
