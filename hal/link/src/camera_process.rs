//! `imagemanip-camera`: publishes frames on `camera/frames` from a backend, each with
//! its intrinsics and its pose, O_T_cam = O_T_EE (the arm's state at capture) times
//! the configured hand-eye transform, as on the robot. Backends: `sim` (the simulator's
//! camera device, `sim/camera/frames`), `folder` (PNG files in name order, at the
//! configured rate) and `v4l2` (a V4L2 device such as the RealSense colour node,
//! converted into the loaned frame in place; `v4l2.rs`).

use crate::config::{CameraBackend, Config};
use crate::messages::{now_ns, RobotStateMsg, PIXEL_RGB8};
use crate::services::{SIM_FRAMES, STATE};
use crate::{LinkError, Links, Wait};
use nalgebra::Matrix4;
use std::time::{Duration, Instant};

fn pose(state: &Option<RobotStateMsg>, hand_eye: &Matrix4<f64>) -> [f64; 16] {
    let ee = state.map_or(Matrix4::identity(), |s| Matrix4::from_column_slice(&s.O_T_EE));
    let mut out = [0.0; 16];
    out.copy_from_slice((ee * hand_eye).as_slice());
    out
}

/// SIGTERM/SIGINT end the frame loop and the process with 0 (the runtime's own deadline
/// and process watch stop the arm); a wait the signal interrupted is that, not an error.
pub fn run(config: &Config) -> Result<(), String> {
    crate::shutdown::install();
    match serve(config) {
        Err(e) if crate::shutdown::requested().is_some() => {
            eprintln!("imagemanip-camera: stopping ({e})");
            Ok(())
        }
        r => r,
    }
}

fn serve(config: &Config) -> Result<(), String> {
    let e = |x: LinkError| x.to_string();
    let links = Links::new(&config.prefix, "camera").map_err(e)?;
    let mut state = links.receiver::<RobotStateMsg>(&STATE).map_err(e)?;
    let hand_eye = Matrix4::from_row_slice(&config.camera.hand_eye);
    let mut last_state = None;
    let period = Duration::from_secs_f64(1.0 / config.camera.rate_hz);
    eprintln!("imagemanip-camera: prefix {}, backend {:?}", config.prefix, config.camera.backend);
    match config.camera.backend {
        CameraBackend::Sim => {
            let mut device = links.frame_receiver_on(&SIM_FRAMES).map_err(e)?;
            let mut out: Option<crate::services::FrameSender> = None;
            // The device's frame is copied once, into a buffer kept across frames.
            let mut px: Vec<u8> = Vec::new();
            let deadline = Duration::from_millis(config.camera.deadline_ms);
            let mut silence = Silence::default();
            loop {
                if let Some(sig) = crate::shutdown::requested() {
                    eprintln!("imagemanip-camera: {sig}: stopping");
                    return Ok(());
                }
                let frame = device
                    .wait_with(period * 2, deadline, |h, src| {
                        px.clear();
                        px.extend_from_slice(src);
                        *h
                    })
                    .map_err(e)?;
                let h = match frame {
                    Wait::Message(h) => h,
                    Wait::Nothing => continue,
                    // No frames to pass on: the subscribers' own deadlines fire; say why once.
                    Wait::Silent(d) => {
                        silence.silent(d);
                        continue;
                    }
                };
                silence.frame();
                if let Some(s) = state.latest().map_err(e)? {
                    last_state = Some(s);
                }
                let tx = match &mut out {
                    Some(tx) => tx,
                    None => out.insert(links.frame_sender(px.len()).map_err(e)?),
                };
                let o_t_cam = pose(&last_state, &hand_eye);
                tx.send_with(px.len(), |hd, dst| {
                    dst.copy_from_slice(&px);
                    hd.width = h.width;
                    hd.height = h.height;
                    hd.stride = h.stride;
                    hd.pixel_format = PIXEL_RGB8;
                    hd.capture_ns = h.capture_ns;
                    hd.intrinsics = h.intrinsics;
                    hd.o_t_cam = o_t_cam;
                })
                .map_err(e)?;
            }
        }
        CameraBackend::Folder => {
            let mut files: Vec<_> = std::fs::read_dir(&config.camera.folder)
                .map_err(|x| format!("{}: {x}", config.camera.folder.display()))?
                .filter_map(|d| d.ok().map(|d| d.path()))
                .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("png")))
                .collect();
            files.sort();
            if files.is_empty() {
                return Err(format!("{}: no PNG files", config.camera.folder.display()));
            }
            let images: Vec<image::RgbImage> =
                files.iter().map(|p| crate::images::load_rgb(p)).collect::<Result<_, _>>()?;
            let max = images.iter().map(|i| i.as_raw().len()).max().unwrap_or(0);
            let mut tx = links.frame_sender(max).map_err(e)?;
            let mut next = Instant::now();
            for img in images.iter().cycle() {
                if let Some(sig) = crate::shutdown::requested() {
                    eprintln!("imagemanip-camera: {sig}: stopping");
                    return Ok(());
                }
                next += period;
                std::thread::sleep(next.saturating_duration_since(Instant::now()));
                if let Some(s) = state.latest().map_err(e)? {
                    last_state = Some(s);
                }
                let o_t_cam = pose(&last_state, &hand_eye);
                tx.send_with(img.as_raw().len(), |hd, dst| {
                    dst.copy_from_slice(img.as_raw());
                    hd.width = img.width();
                    hd.height = img.height();
                    hd.stride = 3 * img.width();
                    hd.capture_ns = now_ns();
                    hd.intrinsics = config.camera.intrinsics;
                    hd.o_t_cam = o_t_cam;
                })
                .map_err(e)?;
            }
            Ok(())
        }
        CameraBackend::V4l2 => {
            let (w, h) = (config.camera.width, config.camera.height);
            let mut cam = crate::v4l2::V4l2Camera::open(&config.camera.device, w, h)?;
            eprintln!("imagemanip-camera: {} streaming {w}x{h} {:?}", config.camera.device.display(), cam.layout);
            let mut tx = links.frame_sender((w * h * 3) as usize).map_err(e)?;
            let deadline = Duration::from_millis(config.camera.deadline_ms);
            let mut last_frame = Instant::now();
            let mut silence = Silence::default();
            loop {
                if let Some(sig) = crate::shutdown::requested() {
                    eprintln!("imagemanip-camera: {sig}: stopping");
                    return Ok(());
                }
                if let Some(s) = state.latest().map_err(e)? {
                    last_state = Some(s);
                }
                let o_t_cam = pose(&last_state, &hand_eye);
                let mut failed = None;
                let sent = tx
                    .send_if((w * h * 3) as usize, |hd, dst| match cam.next_into(period * 2, dst) {
                        Ok(got) => {
                            hd.width = w;
                            hd.height = h;
                            hd.stride = 3 * w;
                            hd.capture_ns = now_ns();
                            hd.intrinsics = config.camera.intrinsics;
                            hd.o_t_cam = o_t_cam;
                            got
                        }
                        Err(why) => {
                            failed = Some(why);
                            false
                        }
                    })
                    .map_err(e)?;
                if let Some(why) = failed {
                    // A device that errors is gone: exit, so that a supervisor restarts us
                    // and the subscribers' deadlines fire meanwhile.
                    return Err(why);
                }
                if sent.is_some() {
                    last_frame = Instant::now();
                    silence.frame();
                } else if last_frame.elapsed() > deadline {
                    silence.silent(last_frame.elapsed());
                }
            }
        }
    }
}

/// A device without frames: the subscribers' own deadlines fire; the log says why, once
/// per silence, and says when it is back.
#[derive(Default)]
struct Silence {
    silent: bool,
}

impl Silence {
    fn silent(&mut self, for_: Duration) {
        if !self.silent {
            eprintln!("imagemanip-camera: the camera device has been silent for {for_:?}");
            self.silent = true;
        }
    }
    fn frame(&mut self) {
        if self.silent {
            eprintln!("imagemanip-camera: the camera device is back");
            self.silent = false;
        }
    }
}
