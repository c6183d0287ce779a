//! Maps as pictures: depth on a perceptual ramp, affordance as a heat map over the
//! image, the chosen pixel marked. For people looking at a run, not for the pipeline.

use std::path::{Path, PathBuf};

/// A picture that could not be written.
#[derive(Debug, thiserror::Error)]
pub enum PngError {
    #[error("{}: {source}", path.display())]
    Encode { path: PathBuf, source: image::ImageError },
    #[error("{}: {source}", path.display())]
    Write { path: PathBuf, source: std::io::Error },
}

/// A perceptually ordered dark-blue -> teal -> yellow ramp (viridis-like), t in [0, 1].
pub fn ramp(t: f32) -> [u8; 3] {
    const STOPS: [[f32; 3]; 5] =
        [[68.0, 1.0, 84.0], [59.0, 82.0, 139.0], [33.0, 145.0, 140.0], [94.0, 201.0, 98.0], [253.0, 231.0, 37.0]];
    let x = t.clamp(0.0, 1.0) * 4.0;
    let i = (x.floor() as usize).min(3);
    let f = x - i as f32;
    let c = |k: usize| (STOPS[i][k] * (1.0 - f) + STOPS[i + 1][k] * f) as u8;
    [c(0), c(1), c(2)]
}

pub fn mark(img: &mut image::RgbImage, (v, u): (usize, usize)) {
    let (w, h) = (img.width() as i64, img.height() as i64);
    for d in -4i64..=4 {
        for (x, y) in [(u as i64 + d, v as i64), (u as i64, v as i64 + d)] {
            if (0..w).contains(&x) && (0..h).contains(&y) {
                img.put_pixel(x as u32, y as u32, image::Rgb([255, 0, 0]));
            }
        }
    }
}

/// Depth on the ramp (near dark, far bright), the pixel `p` (row, column) marked.
pub fn depth_image(d: &[f32], h: usize, w: usize, p: (usize, usize)) -> image::RgbImage {
    let finite = d.iter().filter(|v| v.is_finite());
    let (lo, hi) = finite.fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    let span = (hi - lo).max(1e-6);
    let mut img = image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
        image::Rgb(ramp((d[y as usize * w + x as usize] - lo) / span))
    });
    mark(&mut img, p);
    img
}

pub fn depth_png(d: &[f32], h: usize, w: usize, p: (usize, usize), path: &Path) -> Result<(), PngError> {
    save_png(&depth_image(d, h, w, p), path)
}

/// A line from `a` to `b` (column, row; either may lie outside), in `colour`.
pub fn line(img: &mut image::RgbImage, a: (f64, f64), b: (f64, f64), colour: [u8; 3]) {
    let n = (b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil().clamp(1.0, 4096.0) as usize;
    for i in 0..=n {
        let t = i as f64 / n as f64;
        let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
        if x >= 0.0 && y >= 0.0 && (x as u32) < img.width() && (y as u32) < img.height() {
            img.put_pixel(x as u32, y as u32, image::Rgb(colour));
        }
    }
}

/// Pictures of one size side by side, one row per slice, on a dark ground.
pub fn sheet(rows: &[Vec<image::RgbImage>]) -> image::RgbImage {
    const GAP: u32 = 4;
    let (w, h) = rows.iter().flatten().next().map_or((1, 1), |i| (i.width(), i.height()));
    let cols = rows.iter().map(Vec::len).max().unwrap_or(1) as u32;
    let mut out = image::RgbImage::from_pixel(
        cols * (w + GAP) + GAP,
        rows.len() as u32 * (h + GAP) + GAP,
        image::Rgb([24, 24, 24]),
    );
    for (r, row) in rows.iter().enumerate() {
        for (c, img) in row.iter().enumerate() {
            image::imageops::overlay(
                &mut out,
                img,
                (GAP + c as u32 * (w + GAP)) as i64,
                (GAP + r as u32 * (h + GAP)) as i64,
            );
        }
    }
    out
}

/// A PNG written whole or not at all.
pub fn save_png(img: &image::RgbImage, path: &Path) -> Result<(), PngError> {
    let mut buf = std::io::Cursor::new(Vec::new());
    let path_buf = || path.to_path_buf();
    img.write_to(&mut buf, image::ImageFormat::Png).map_err(|source| PngError::Encode { path: path_buf(), source })?;
    imagemanip_weights::atomic::write(path, buf.get_ref())
        .map_err(|source| PngError::Write { path: path_buf(), source })
}

/// The affordance as a heat map blended over the (network-sized) image.
pub fn affordance_png(a: &[f32], base: &image::RgbImage, p: (usize, usize), path: &Path) -> Result<(), PngError> {
    save_png(&affordance_image(a, base, p), path)
}

pub fn affordance_image(a: &[f32], base: &image::RgbImage, p: (usize, usize)) -> image::RgbImage {
    let (w, h) = (base.width() as usize, base.height() as usize);
    let mut img = image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
        let t = a[y as usize * w + x as usize];
        let heat = ramp(t);
        let g = base.get_pixel(x, y).0;
        let alpha = 0.35 + 0.5 * t;
        image::Rgb([0, 1, 2].map(|k| (g[k] as f32 * (1.0 - alpha) + heat[k] as f32 * alpha) as u8))
    });
    mark(&mut img, p);
    img
}
