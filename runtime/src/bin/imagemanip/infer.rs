//! `imagemanip infer`: the pipeline on image files, writing what a person looks at:
//! D1, A1 (and D2, A2) as .npy and as colour-mapped PNG (depth normalised to its
//! range, affordance as a heat map over the image, the chosen point marked), the
//! candidates and the action as JSON.

use crate::BoxError;
use clap::Args;
use imagemanip_kernels::Isa;
use imagemanip_runtime::geometry::{pose_from_matrix, Intrinsics, Pose};
use imagemanip_runtime::input::Frame;
use imagemanip_runtime::pipeline::Pipeline;
use imagemanip_runtime::plan::TwoViewPlan;
use imagemanip_runtime::viz::{affordance_png, depth_png};
use nalgebra::Matrix4;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct InferArgs {
    #[arg(long)]
    weights: PathBuf,
    /// View 1 (PNG or JPEG, any size).
    #[arg(long)]
    image: PathBuf,
    /// View 2, taken from `--pose2`.
    #[arg(long, requires = "pose2")]
    image2: Option<PathBuf>,
    /// fx,fy,cx,cy for the images' own size (default: 60 degrees horizontal field of view, centred).
    #[arg(long, value_delimiter = ',')]
    intrinsics: Vec<f64>,
    /// T_world_camera of view 1, 16 numbers row-major (default: identity).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pose1: Vec<f64>,
    /// T_world_camera of view 2 as measured, 16 numbers row-major.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pose2: Vec<f64>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 5.0, value_parser = imagemanip_runtime::cli::positive_up_to(100.0f32, "m"))]
    max_depth: f32,
    #[arg(long, default_value_t = 2, value_parser = imagemanip_runtime::cli::between::<usize>(1, 64))]
    threads: usize,
    #[arg(long)]
    out: PathBuf,
}

fn load_rgb(p: &Path) -> Result<image::RgbImage, BoxError> {
    Ok(imagemanip_link::images::load_rgb(p)?)
}

fn pose(v: &[f64], what: &str) -> Result<Pose, BoxError> {
    match v.len() {
        0 => Ok(Pose::identity()),
        16 => Ok(pose_from_matrix(&Matrix4::from_row_slice(v)).map_err(|e| format!("{what}: {e}"))?),
        n => Err(format!("{what} needs 16 numbers, got {n}").into()),
    }
}

fn write_npy(path: &Path, h: usize, w: usize, data: &[f32]) -> Result<(), BoxError> {
    Ok(imagemanip_runtime::npy::write_f32(path, &[h, w], data).map_err(|e| format!("{}: {e}", path.display()))?)
}

pub fn run(a: InferArgs) -> Result<(), BoxError> {
    let w8 = imagemanip_weights::load(&a.weights, false).map_err(|e| format!("{}: {e}", a.weights.display()))?;
    let [h, w] = w8.config.input_hw;
    let plan = TwoViewPlan::new(&w8, Isa::from_env()?, a.threads)?;
    drop(w8);
    let mut pipe = Pipeline::new(plan, a.max_depth);
    let img1 = load_rgb(&a.image)?;
    let (fw, fh) = (img1.width() as usize, img1.height() as usize);
    let k = match a.intrinsics.as_slice() {
        [] => {
            let f = fw as f64 / 2.0 / (30f64.to_radians()).tan();
            Intrinsics { fx: f, fy: f, cx: fw as f64 / 2.0, cy: fh as f64 / 2.0 }
        }
        [fx, fy, cx, cy] => Intrinsics { fx: *fx, fy: *fy, cx: *cx, cy: *cy },
        v => return Err(format!("--intrinsics needs fx,fy,cx,cy, got {} numbers", v.len()).into()),
    };
    let pose1 = pose(&a.pose1, "--pose1")?;
    std::fs::create_dir_all(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
    let f1 = Frame::new(img1.as_raw(), fw, fh, 3 * fw)?;
    let g = pipe.global_prior(&f1, &k, &pose1)?;
    let small = image::imageops::resize(&img1, w as u32, h as u32, image::imageops::FilterType::Triangle);
    write_npy(&a.out.join("D1.npy"), h, w, pipe.depth1())?;
    write_npy(&a.out.join("A1.npy"), h, w, pipe.affordance())?;
    depth_png(pipe.depth1(), h, w, g.p1, &a.out.join("D1.png"))?;
    affordance_png(pipe.affordance(), &small, g.p1, &a.out.join("A1.png"))?;
    let cands: Vec<serde_json::Value> = pipe
        .candidates()
        .iter()
        .map(|c| {
            serde_json::json!({"azimuth_deg": c.azimuth.to_degrees(), "altitude_deg": c.altitude.to_degrees(),
                "score": c.score, "centre": c.centre.as_slice(),
                "rotation_rows": (0..3).map(|r| c.rotation.row(r).iter().copied().collect::<Vec<_>>()).collect::<Vec<_>>()})
        })
        .collect();
    let prior = serde_json::json!({"p1": [g.p1.0, g.p1.1], "x1": g.x1.as_slice(), "n1": g.n1.as_slice(), "best_view": g.best, "candidates": cands});
    imagemanip_weights::atomic::write(
        &a.out.join("prior.json"),
        serde_json::to_string_pretty(&prior).unwrap().as_bytes(),
    )?;
    println!("view 1: p1 = {:?}, X1 = {:.3?}, best next view {}", g.p1, g.x1.as_slice(), g.best);
    if let Some(p2) = &a.image2 {
        let img2 = load_rgb(p2)?;
        if (img2.width(), img2.height()) != (img1.width(), img1.height()) {
            return Err(format!(
                "{} is {}x{}, view 1 is {fw}x{fh} (one camera)",
                p2.display(),
                img2.width(),
                img2.height()
            )
            .into());
        }
        let f2 = Frame::new(img2.as_raw(), fw, fh, 3 * fw)?;
        pipe.refine(&f2, &k, &pose(&a.pose2, "--pose2")?)?;
        let act = pipe.act(a.seed)?;
        pipe.map_depth2()?;
        write_npy(&a.out.join("D2.npy"), h, w, pipe.depth2()?)?;
        write_npy(&a.out.join("A2.npy"), h, w, pipe.affordance())?;
        depth_png(pipe.depth2()?, h, w, act.pixel, &a.out.join("D2.png"))?;
        affordance_png(pipe.affordance(), &small, act.pixel, &a.out.join("A2.png"))?;
        let j = serde_json::json!({"pixel": [act.pixel.0, act.pixel.1], "point": act.point.as_slice(),
            "rotation_rows": (0..3).map(|r| act.rotation.row(r).iter().copied().collect::<Vec<_>>()).collect::<Vec<_>>(),
            "score": act.score, "proposal": act.proposal, "seed": a.seed});
        imagemanip_weights::atomic::write(
            &a.out.join("action.json"),
            serde_json::to_string_pretty(&j).unwrap().as_bytes(),
        )?;
        println!("action: point {:.3?}, score {:.3}", act.point.as_slice(), act.score);
    }
    println!("wrote {}", a.out.display());
    Ok(())
}
