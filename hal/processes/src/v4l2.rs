//! The V4L2 camera backend: the RealSense D415's colour node (or any UVC camera)
//! through `linuxvideo` (pure Rust ioctls, mmap streaming). It negotiates the
//! configured size in RGB3 or YUYV (the D415's colour stream is YUYV), and converts
//! each dequeued buffer straight into the loaned frame, so a frame is written once.
//!
//! Capture time is the dequeue time: `linuxvideo` does not expose the driver's buffer
//! timestamp, so the stamp lags the exposure by the USB transfer (a few ms at 30 Hz).

use linuxvideo::format::{PixFormat, PixelFormat};
use linuxvideo::stream::ReadStream;
use linuxvideo::{BufType, Device};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// What the V4L2 camera refuses or fails at; a device's errors name the device.
#[derive(Debug, thiserror::Error)]
pub enum V4l2Error {
    #[error("camera.device {}: {what}: {source}", .device.display())]
    Device {
        device: PathBuf,
        what: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("camera.device {}: offers neither RGB3 nor YUYV for capture (it has {offered})", .device.display())]
    NoFormat { device: PathBuf, offered: String },
    /// The intrinsics in the config are for one size: another would be silently wrong.
    #[error("camera.device {}: asked for {asked}, the driver chose {chose}", .device.display())]
    OtherFormat { device: PathBuf, asked: String, chose: String },
    #[error("camera.device {}: row stride {stride} below {min} bytes", .device.display())]
    Stride { device: PathBuf, stride: usize, min: usize },
    #[error("camera: {what}: {source}")]
    Capture {
        what: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Convert(#[from] ConvertError),
}

/// A buffer that cannot be converted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConvertError {
    #[error("short buffer: {len} bytes for {h} rows of stride {stride}")]
    Short { len: usize, h: usize, stride: usize },
    #[error("destination holds {len} bytes, {w}x{h} RGB needs {}", w * h * 3)]
    Destination { len: usize, w: usize, h: usize },
    #[error("YUYV needs an even width, not {0}")]
    OddWidth(usize),
}

/// The pixel layouts we convert from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    Rgb3,
    Yuyv,
}

pub struct V4l2Camera {
    stream: ReadStream,
    pub width: u32,
    pub height: u32,
    /// Bytes per source row (the driver's, may pad).
    stride: usize,
    pub layout: Layout,
}

impl V4l2Camera {
    /// Open `path` and start streaming `width` x `height`; every failure names the
    /// device and what it offers.
    pub fn open(path: &Path, width: u32, height: u32) -> Result<Self, V4l2Error> {
        let device = || path.to_path_buf();
        let fails = |what| move |source| V4l2Error::Device { device: path.to_path_buf(), what, source };
        let dev = Device::open(path).map_err(fails("opening"))?;
        let offered: Vec<PixelFormat> = dev
            .formats(BufType::VIDEO_CAPTURE)
            .map(|f| f.map(|f| f.pixel_format()))
            .collect::<Result<_, _>>()
            .map_err(fails("listing formats"))?;
        let (fourcc, layout) = if offered.contains(&PixelFormat::RGB3) {
            (PixelFormat::RGB3, Layout::Rgb3)
        } else if offered.contains(&PixelFormat::YUYV) {
            (PixelFormat::YUYV, Layout::Yuyv)
        } else {
            return Err(V4l2Error::NoFormat { device: device(), offered: format!("{offered:?}") });
        };
        let capture = dev.video_capture(PixFormat::new(width, height, fourcc)).map_err(fails("setting the format"))?;
        let got = capture.format();
        if got.width() != width || got.height() != height || got.pixel_format() != fourcc {
            return Err(V4l2Error::OtherFormat {
                device: device(),
                asked: format!("{width}x{height} {fourcc:?}"),
                chose: format!("{}x{} {:?}", got.width(), got.height(), got.pixel_format()),
            });
        }
        let stride = got.bytes_per_line() as usize;
        let min = width as usize * if layout == Layout::Rgb3 { 3 } else { 2 };
        if stride < min {
            return Err(V4l2Error::Stride { device: device(), stride, min });
        }
        let stream = capture.into_stream().map_err(fails("streaming"))?;
        Ok(Self { stream, width, height, stride, layout })
    }

    /// Wait up to `timeout` for the next frame and convert it into `rgb` (width x height
    /// x 3). `Ok(false)`: no frame within the timeout.
    pub fn next_into(&mut self, timeout: Duration, rgb: &mut [u8]) -> Result<bool, V4l2Error> {
        let mut pfd = libc::pollfd { fd: self.stream.as_raw_fd(), events: libc::POLLIN, revents: 0 };
        // SAFETY: one valid pollfd.
        let n = unsafe { libc::poll(&mut pfd, 1, timeout.as_millis().min(i32::MAX as u128) as i32) };
        if n < 0 {
            return Err(V4l2Error::Capture { what: "poll", source: std::io::Error::last_os_error() });
        }
        if n == 0 {
            return Ok(false);
        }
        let (w, h, stride, layout) = (self.width as usize, self.height as usize, self.stride, self.layout);
        self.stream
            .dequeue(|buf| {
                if buf.is_error() {
                    return Err(std::io::Error::other("the driver marked the buffer corrupt"));
                }
                match layout {
                    Layout::Rgb3 => rgb3_into(&buf, stride, w, h, rgb),
                    Layout::Yuyv => yuyv_into(&buf, stride, w, h, rgb),
                }
                .map_err(std::io::Error::other)
            })
            .map_err(|source| V4l2Error::Capture { what: "frame", source })?;
        Ok(true)
    }
}

fn check(src: &[u8], stride: usize, row: usize, h: usize, dst: &[u8], w: usize) -> Result<(), ConvertError> {
    if h > 0 && src.len() < stride * (h - 1) + row {
        return Err(ConvertError::Short { len: src.len(), h, stride });
    }
    if dst.len() != w * h * 3 {
        return Err(ConvertError::Destination { len: dst.len(), w, h });
    }
    Ok(())
}

/// RGB3 rows (with the driver's stride) into packed RGB.
pub fn rgb3_into(src: &[u8], stride: usize, w: usize, h: usize, dst: &mut [u8]) -> Result<(), ConvertError> {
    check(src, stride, 3 * w, h, dst, w)?;
    for y in 0..h {
        dst[y * 3 * w..(y + 1) * 3 * w].copy_from_slice(&src[y * stride..y * stride + 3 * w]);
    }
    Ok(())
}

/// YUYV 4:2:2 (BT.601, limited range, as UVC cameras send it) into packed RGB, in
/// 16.16 fixed point. An odd width's last pixel has no pair and is refused.
pub fn yuyv_into(src: &[u8], stride: usize, w: usize, h: usize, dst: &mut [u8]) -> Result<(), ConvertError> {
    if !w.is_multiple_of(2) {
        return Err(ConvertError::OddWidth(w));
    }
    check(src, stride, 2 * w, h, dst, w)?;
    // R = 1.164 (Y-16) + 1.596 (V-128); G = 1.164 (Y-16) - 0.392 (U-128) - 0.813 (V-128);
    // B = 1.164 (Y-16) + 2.017 (U-128).
    const K: i32 = 76284; // 1.164 * 65536
    const RV: i32 = 104595;
    const GU: i32 = 25690;
    const GV: i32 = 53281;
    const BU: i32 = 132186;
    let clamp = |v: i32| ((v + 32768) >> 16).clamp(0, 255) as u8;
    for y in 0..h {
        let row = &src[y * stride..y * stride + 2 * w];
        let out = &mut dst[y * 3 * w..(y + 1) * 3 * w];
        for (p, o) in row.chunks_exact(4).zip(out.chunks_exact_mut(6)) {
            let (u, v) = (p[1] as i32 - 128, p[3] as i32 - 128);
            for (k, yy) in [p[0], p[2]].into_iter().enumerate() {
                let c = K * (yy as i32 - 16);
                o[3 * k] = clamp(c + RV * v);
                o[3 * k + 1] = clamp(c - GU * u - GV * v);
                o[3 * k + 2] = clamp(c + BU * u);
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The BT.601 limited-range equations in floating point, pixel by pixel.
    fn reference(yy: u8, u: u8, v: u8) -> [u8; 3] {
        let (c, d, e) = (yy as f64 - 16.0, u as f64 - 128.0, v as f64 - 128.0);
        let q = |x: f64| x.round().clamp(0.0, 255.0) as u8;
        [q(1.164 * c + 1.596 * e), q(1.164 * c - 0.392 * d - 0.813 * e), q(1.164 * c + 2.017 * d)]
    }

    #[test]
    fn yuyv_matches_the_bt601_equations_with_a_padded_stride() {
        let (w, h, stride) = (6usize, 3usize, 16usize);
        let mut x = 12345u32;
        let src: Vec<u8> = (0..stride * h)
            .map(|_| {
                x = x.wrapping_mul(1664525).wrapping_add(1013904223);
                (x >> 24) as u8
            })
            .collect();
        let mut dst = vec![0u8; w * h * 3];
        yuyv_into(&src, stride, w, h, &mut dst).unwrap();
        let mut worst = 0i32;
        for yr in 0..h {
            for xp in 0..w {
                let p = &src[yr * stride + (xp / 2) * 4..];
                let want = reference(if xp % 2 == 0 { p[0] } else { p[2] }, p[1], p[3]);
                for c in 0..3 {
                    worst = worst.max((dst[(yr * w + xp) * 3 + c] as i32 - want[c] as i32).abs());
                }
            }
        }
        assert!(worst <= 1, "fixed point differs from the equations by {worst}");
        // Known colours: black, white, and saturated red (Y 81, U 90, V 240).
        let mut one = [0u8; 6];
        yuyv_into(&[16, 128, 235, 128], 4, 2, 1, &mut one).unwrap();
        assert_eq!(one, [0, 0, 0, 255, 255, 255]);
        yuyv_into(&[81, 90, 81, 240], 4, 2, 1, &mut one).unwrap();
        assert!(one[0] >= 253 && one[1] <= 2 && one[2] <= 2, "{one:?}");
    }

    #[test]
    fn rgb3_drops_the_row_padding() {
        let src: Vec<u8> = (0..2 * 8).map(|i| i as u8).collect();
        let mut dst = vec![0u8; 2 * 2 * 3];
        rgb3_into(&src, 8, 2, 2, &mut dst).unwrap();
        assert_eq!(dst, [0, 1, 2, 3, 4, 5, 8, 9, 10, 11, 12, 13]);
    }

    #[test]
    fn bad_buffers_are_refused_by_name() {
        let mut dst = vec![0u8; 4 * 2 * 3];
        assert!(yuyv_into(&[0; 10], 8, 4, 2, &mut dst).unwrap_err().to_string().contains("short buffer"));
        assert!(yuyv_into(&[0; 16], 8, 3, 2, &mut dst).unwrap_err().to_string().contains("even width"));
        assert!(rgb3_into(&[0; 24], 12, 4, 2, &mut dst[..5]).unwrap_err().to_string().contains("destination"));
    }

    #[test]
    fn a_missing_device_is_named() {
        let e = V4l2Camera::open(Path::new("/dev/imagemanip-no-such-video"), 640, 480).err().unwrap();
        assert!(e.to_string().contains("/dev/imagemanip-no-such-video"), "{e}");
    }
}
