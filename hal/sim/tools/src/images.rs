//! Files a run writes: RGB and label PNGs, maps through the runtime's pictures, NPY.

use crate::error::ToolError;
use imagemanip_sim::camera::Capture;
use std::path::Path;

/// PNG without row filters: a reader with numpy and zlib alone decodes it at array
/// speed (docs/DATA.md); the files are a little larger.
fn png(path: &Path, px: &[u8], w: u32, h: u32, colour: image::ExtendedColorType) -> Result<(), ToolError> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    let channels = if colour == image::ExtendedColorType::Rgb8 { 3 } else { 1 };
    if px.len() != (w * h) as usize * channels {
        return Err(ToolError::Input(format!("{}: {} bytes is not a {w}x{h} image", path.display(), px.len())));
    }
    // Encoded in memory, then written whole or not at all (a full disk is an error).
    let mut buf = Vec::new();
    PngEncoder::new_with_quality(&mut buf, CompressionType::Fast, FilterType::NoFilter)
        .write_image(px, w, h, colour)
        .map_err(ToolError::at(path))?;
    imagemanip_weights::atomic::write(path, &buf).map_err(ToolError::at(path))
}

pub fn rgb_png(path: &Path, rgb: &[u8], w: u32, h: u32) -> Result<(), ToolError> {
    png(path, rgb, w, h, image::ExtendedColorType::Rgb8)
}

/// Labels as a grey image (0 background .. 3 handle, scaled to be visible).
pub fn labels_png(path: &Path, labels: &[u8], w: u32, h: u32) -> Result<(), ToolError> {
    let grey: Vec<u8> = labels.iter().map(|&l| l.saturating_mul(80)).collect();
    png(path, &grey, w, h, image::ExtendedColorType::L8)
}

pub fn npy_f32(path: &Path, shape: &[usize], data: &[f32]) -> Result<(), ToolError> {
    imagemanip_runtime::npy::write_f32(path, shape, data).map_err(ToolError::at(path))
}

pub fn npy_u8(path: &Path, shape: &[usize], data: &[u8]) -> Result<(), ToolError> {
    imagemanip_runtime::npy::write_u8(path, shape, data).map_err(ToolError::at(path))
}

/// A view's RGB, ground-truth depth and labels under `stem` (stem.png, stem_depth.npy,
/// stem_labels.npy).
pub fn write_capture(dir: &Path, stem: &str, c: &Capture) -> Result<(), ToolError> {
    let (w, h) = (c.info.width, c.info.height);
    rgb_png(&dir.join(format!("{stem}.png")), &c.rgb, w, h)?;
    npy_f32(&dir.join(format!("{stem}_depth.npy")), &[h as usize, w as usize], &c.depth)?;
    npy_u8(&dir.join(format!("{stem}_labels.npy")), &[h as usize, w as usize], &c.labels)
}
