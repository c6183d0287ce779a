//! `imagemanip-camera`: publishes frames on `camera/frames` from a backend, each with
//! its intrinsics and its pose, O_T_cam = O_T_EE (the arm's state at capture) times
//! the configured hand-eye transform, as on the robot. Backends: `sim` (the simulator's
//! camera device, `sim/camera/frames`), `folder` (PNG files in name order, at the
//! configured rate) and `v4l2` (a V4L2 device such as the RealSense colour node,
//! converted into the loaned frame in place; `v4l2.rs`).

use imagemanip_link::config::{CameraBackend, DeployConfig};
use imagemanip_link::images::ImageFileError;
use imagemanip_link::messages::{now_ns, PixelFormat, RobotStateMsg};
use imagemanip_link::services::{SIM_FRAMES, STATE};
use imagemanip_link::{LinkError, Links, Wait};
use nalgebra::Matrix4;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// What ends the camera process.
#[derive(Debug, thiserror::Error)]
pub enum CameraProcessError {
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error(transparent)]
    Device(#[from] crate::v4l2::V4l2Error),
    #[error("camera.folder {}: {source}", .folder.display())]
    Folder {
        folder: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("camera.folder {}: no PNG files", .0.display())]
    NoImages(PathBuf),
    #[error(transparent)]
    Image(#[from] ImageFileError),
}

/// A state measured this long before (or after) a capture does not give its pose: the
/// arm publishes at 1 kHz, so this means the arm process or its robot stalled. The
/// runtime uses frames captured after a move has ended, with the arm at rest.
const POSE_MAX_SKEW: Duration = Duration::from_millis(100);

/// States kept to find the one nearest a capture (a simulated camera's frame arrives
/// after its render, the states measured meanwhile behind it).
const RECENT: usize = 16;

/// O_T_cam at a capture: the arm's state then, times the hand-eye transform.
struct ArmPose {
    state: imagemanip_link::services::Receiver<RobotStateMsg>,
    recent: [Option<RobotStateMsg>; RECENT],
    next: usize,
    hand_eye: Matrix4<f64>,
    /// Frames are being withheld for want of a pose (said once per stretch).
    withholding: bool,
}

impl ArmPose {
    fn new(state: imagemanip_link::services::Receiver<RobotStateMsg>, hand_eye: Matrix4<f64>) -> Self {
        Self { state, recent: [None; RECENT], next: 0, hand_eye, withholding: false }
    }

    /// The camera's pose at `capture_ns` from the state measured nearest it, or `None`
    /// (the frame is withheld, and why is logged once) when none is within
    /// `POSE_MAX_SKEW` of it.
    fn at(&mut self, capture_ns: u64) -> Result<Option<[f64; 16]>, LinkError> {
        while let Some(s) = self.state.next()? {
            self.recent[self.next] = Some(s);
            self.next = (self.next + 1) % RECENT;
        }
        let nearest = self.recent.iter().flatten().min_by_key(|s| capture_ns.abs_diff(s.stamp_ns)).copied();
        let skew = nearest.map(|s| Duration::from_nanos(capture_ns.abs_diff(s.stamp_ns)));
        match (nearest, skew) {
            (Some(s), Some(d)) if d <= POSE_MAX_SKEW => {
                if std::mem::take(&mut self.withholding) {
                    eprintln!("imagemanip-camera: arm states are fresh again: frames flow");
                }
                let mut out = [0.0; 16];
                out.copy_from_slice((Matrix4::from_column_slice(&s.O_T_EE) * self.hand_eye).as_slice());
                Ok(Some(out))
            }
            _ => {
                if !std::mem::replace(&mut self.withholding, true) {
                    let why = skew.map_or("no arm state yet".to_string(), |d| {
                        format!("the nearest arm state was measured {d:?} from the capture")
                    });
                    eprintln!("imagemanip-camera: frames withheld: their pose is not known ({why})");
                }
                Ok(None)
            }
        }
    }
}

/// SIGTERM/SIGINT end the frame loop and the process with 0 (the runtime's own deadline
/// and process watch stop the arm); a wait the signal interrupted is that, not an error.
pub fn run(config: &DeployConfig) -> Result<(), CameraProcessError> {
    imagemanip_link::shutdown::until_signal("imagemanip-camera", || serve(config))
}

fn serve(config: &DeployConfig) -> Result<(), CameraProcessError> {
    let links = Links::new(&config.prefix, "camera")?;
    let mut pose =
        ArmPose::new(links.receiver::<RobotStateMsg>(&STATE)?, Matrix4::from_row_slice(&config.camera.hand_eye));
    let period = Duration::from_secs_f64(1.0 / config.camera.rate_hz);
    eprintln!("imagemanip-camera: prefix {}, backend {:?}", config.prefix, config.camera.backend);
    match config.camera.backend {
        CameraBackend::Sim => from_sim(config, &links, &mut pose, period),
        CameraBackend::Folder => from_folder(config, &links, &mut pose, period),
        CameraBackend::V4l2 => from_v4l2(config, &links, &mut pose, period),
    }
}

/// The simulator's camera device (`sim/camera/frames`), each frame copied once.
fn from_sim(
    config: &DeployConfig,
    links: &Links,
    pose: &mut ArmPose,
    period: Duration,
) -> Result<(), CameraProcessError> {
    let mut device = links.frame_receiver_on(&SIM_FRAMES)?;
    let mut out: Option<imagemanip_link::services::FrameSender> = None;
    // The device's frame is copied once, into a buffer kept across frames.
    let mut px: Vec<u8> = Vec::new();
    let deadline = Duration::from_millis(config.camera.deadline_ms);
    let mut silence = Silence::default();
    loop {
        if let Some(sig) = imagemanip_link::shutdown::requested() {
            eprintln!("imagemanip-camera: {sig}: stopping");
            return Ok(());
        }
        let frame = device.wait_with(period * 2, deadline, |h, src| {
            px.clear();
            px.extend_from_slice(src);
            *h
        })?;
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
        let Some(o_t_cam) = pose.at(h.capture_ns)? else { continue };
        let tx = match &mut out {
            Some(tx) => tx,
            None => out.insert(links.frame_sender(px.len())?),
        };
        tx.send_with(px.len(), |hd, dst| {
            dst.copy_from_slice(&px);
            hd.width = h.width;
            hd.height = h.height;
            hd.stride = h.stride;
            hd.pixel_format = PixelFormat::Rgb8 as u32;
            hd.capture_ns = h.capture_ns;
            hd.intrinsics = h.intrinsics;
            hd.o_t_cam = o_t_cam;
        })?;
    }
}

/// PNG files in name order, looped at the configured rate.
fn from_folder(
    config: &DeployConfig,
    links: &Links,
    pose: &mut ArmPose,
    period: Duration,
) -> Result<(), CameraProcessError> {
    let mut files: Vec<_> = std::fs::read_dir(&config.camera.folder)
        .map_err(|source| CameraProcessError::Folder { folder: config.camera.folder.clone(), source })?
        .filter_map(|d| d.ok().map(|d| d.path()))
        .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("png")))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(CameraProcessError::NoImages(config.camera.folder.clone()));
    }
    let images: Vec<image::RgbImage> =
        files.iter().map(|p| imagemanip_link::images::load_rgb(p)).collect::<Result<_, _>>()?;
    let max = images.iter().map(|i| i.as_raw().len()).max().unwrap_or(0);
    let mut tx = links.frame_sender(max)?;
    let mut next = Instant::now();
    for img in images.iter().cycle() {
        if let Some(sig) = imagemanip_link::shutdown::requested() {
            eprintln!("imagemanip-camera: {sig}: stopping");
            return Ok(());
        }
        next += period;
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
        let capture_ns = now_ns();
        let Some(o_t_cam) = pose.at(capture_ns)? else { continue };
        tx.send_with(img.as_raw().len(), |hd, dst| {
            dst.copy_from_slice(img.as_raw());
            hd.width = img.width();
            hd.height = img.height();
            hd.stride = 3 * img.width();
            hd.capture_ns = capture_ns;
            hd.intrinsics = config.camera.intrinsics;
            hd.o_t_cam = o_t_cam;
        })?;
    }
    Ok(())
}

/// A V4L2 device, converted into the loaned frame in place.
fn from_v4l2(
    config: &DeployConfig,
    links: &Links,
    pose: &mut ArmPose,
    period: Duration,
) -> Result<(), CameraProcessError> {
    let (w, h) = (config.camera.width, config.camera.height);
    let mut cam = crate::v4l2::V4l2Camera::open(&config.camera.device, w, h)?;
    eprintln!("imagemanip-camera: {} streaming {w}x{h} {:?}", config.camera.device.display(), cam.layout);
    let mut tx = links.frame_sender((w * h * 3) as usize)?;
    let deadline = Duration::from_millis(config.camera.deadline_ms);
    let mut last_frame = Instant::now();
    let mut silence = Silence::default();
    loop {
        if let Some(sig) = imagemanip_link::shutdown::requested() {
            eprintln!("imagemanip-camera: {sig}: stopping");
            return Ok(());
        }
        let mut failed = None;
        let mut pose_error = None;
        let sent = tx.send_if((w * h * 3) as usize, |hd, dst| match cam.next_into(period * 2, dst) {
            Ok(got) => {
                hd.width = w;
                hd.height = h;
                hd.stride = 3 * w;
                hd.capture_ns = now_ns();
                hd.intrinsics = config.camera.intrinsics;
                match pose.at(hd.capture_ns) {
                    Ok(Some(o_t_cam)) => hd.o_t_cam = o_t_cam,
                    Ok(None) => return false,
                    Err(x) => {
                        pose_error = Some(x);
                        return false;
                    }
                }
                got
            }
            Err(why) => {
                failed = Some(why);
                false
            }
        })?;
        if let Some(x) = pose_error {
            return Err(x.into());
        }
        if let Some(why) = failed {
            // A device that errors is gone: exit, so that a supervisor restarts us
            // and the subscribers' deadlines fire meanwhile.
            return Err(why.into());
        }
        if sent.is_some() {
            last_frame = Instant::now();
            silence.frame();
        } else if last_frame.elapsed() > deadline {
            silence.silent(last_frame.elapsed());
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
