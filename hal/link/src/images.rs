//! Reading a camera image file with a pixel budget checked before decoding: a PNG's
//! header may claim any size, and decoding it first would allocate what it claims.

use std::path::{Path, PathBuf};

/// An image that is not read.
#[derive(Debug, thiserror::Error)]
pub enum ImageFileError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("a file of {0} bytes (images up to {MAX_DECODE_BYTES})")]
    TooLarge(u64),
    #[error("{0}")]
    Format(image::ImageError),
    /// Beyond the pixel budget, or not an image.
    #[error("{0} (images up to {MAX_SIDE}x{MAX_SIDE})")]
    Decode(image::ImageError),
    #[error("{}: {source}", path.display())]
    In { path: PathBuf, source: Box<ImageFileError> },
}

/// The largest image side accepted (a RealSense colour stream is 1920 wide).
pub const MAX_SIDE: u32 = 8192;
/// What decoding may allocate (an 8192x8192 RGBA frame is 256 MiB).
pub const MAX_DECODE_BYTES: u64 = 512 << 20;

/// The image at `p` as 8-bit RGB, refused by name if larger than `MAX_SIDE` a side.
pub fn load_rgb(p: &Path) -> Result<image::RgbImage, ImageFileError> {
    let io = |source| ImageFileError::Io { path: p.to_path_buf(), source };
    let within = |e| ImageFileError::In { path: p.to_path_buf(), source: Box::new(e) };
    // An encoded image is no bigger than what it decodes to.
    let len = std::fs::metadata(p).map_err(io)?.len();
    if len > MAX_DECODE_BYTES {
        return Err(within(ImageFileError::TooLarge(len)));
    }
    let bytes = std::fs::read(p).map_err(io)?;
    decode_rgb(&bytes).map_err(within)
}

/// An image file's bytes as 8-bit RGB, with the budget checked before decoding.
pub fn decode_rgb(bytes: &[u8]) -> Result<image::RgbImage, ImageFileError> {
    let mut r = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| ImageFileError::Format(image::ImageError::IoError(e)))?;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_SIDE);
    limits.max_image_height = Some(MAX_SIDE);
    limits.max_alloc = Some(MAX_DECODE_BYTES);
    r.limits(limits);
    let img = r.decode().map_err(ImageFileError::Decode)?;
    Ok(img.to_rgb8())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn crc32(bytes: &[u8]) -> u32 {
        let mut c = !0u32;
        for &b in bytes {
            c ^= b as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 { (c >> 1) ^ 0xEDB8_8320 } else { c >> 1 };
            }
        }
        !c
    }

    /// A PNG whose header claims `w` x `h` and holds no pixels.
    fn claiming(w: u32, h: u32) -> Vec<u8> {
        let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
        let mut ihdr = b"IHDR".to_vec();
        ihdr.extend(w.to_be_bytes());
        ihdr.extend(h.to_be_bytes());
        ihdr.extend([8, 2, 0, 0, 0]);
        png.extend(13u32.to_be_bytes());
        png.extend(&ihdr);
        png.extend(crc32(&ihdr).to_be_bytes());
        png.extend(0u32.to_be_bytes());
        png.extend(b"IEND");
        png.extend(crc32(b"IEND").to_be_bytes());
        png
    }

    #[test]
    fn an_image_claiming_more_than_the_budget_is_refused_before_decoding() {
        let dir = std::env::temp_dir().join(format!("imagemanip-images-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let big = dir.join("big.png");
        std::fs::write(&big, claiming(100_000, 100_000)).unwrap();
        let t = std::time::Instant::now();
        let e = load_rgb(&big).unwrap_err().to_string();
        assert!(e.contains("big.png") && e.contains("8192x8192"), "{e}");
        assert!(t.elapsed() < std::time::Duration::from_secs(1));
        let ok = dir.join("ok.png");
        image::RgbImage::from_pixel(4, 3, image::Rgb([1, 2, 3])).save(&ok).unwrap();
        assert_eq!(load_rgb(&ok).unwrap().dimensions(), (4, 3));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
