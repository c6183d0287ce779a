//! Load the bundled weights and run the global view on one image: the best contact
//! pixel p1 of A1, its depth and 3D point, and the next-view candidates' scores.
//! The default image is view 1 of `imagemanip-sim episode --task pull --category door
//! --seed 1000000 --image 128`.
//!
//!     cargo run --release -p imagemanip-examples --example infer_one_image [-- IMAGE.png]
use imagemanip_kernels::Isa;
use imagemanip_runtime::geometry::{Intrinsics, Pose};
use imagemanip_runtime::{input::Frame, pipeline::Pipeline, plan::TwoViewPlan};

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let weights = format!("{ROOT}/weights/trained/imagemanip-v1-128.safetensors");
    let image = std::env::args().nth(1).unwrap_or(format!("{ROOT}/examples/data/door-view1.png"));
    // Load, check against the spec's contract, fold BatchNorm, pack for this CPU.
    let plan = TwoViewPlan::new(&imagemanip_weights::load(weights.as_ref(), false)?, Isa::from_env()?, 2)?;
    let mut pipe = Pipeline::new(plan, 5.0);
    let rgb = image::open(&image)?.to_rgb8();
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    // The simulated wrist camera's 42.5 degrees of vertical field of view.
    let f = h as f64 / 2.0 / 21.25f64.to_radians().tan();
    let k = Intrinsics { fx: f, fy: f, cx: w as f64 / 2.0, cy: h as f64 / 2.0 };
    // O_T_cam = identity: the 3D points come out in the camera's frame.
    let prior = pipe.global_prior(&Frame::new(rgb.as_raw(), w, h, 3 * w)?, &k, &Pose::identity())?;
    let ([mh, mw], (row, col)) = (pipe.input_hw(), prior.p1);
    println!("{image}: {w}x{h}, network {mh}x{mw}");
    let (a, d) = (pipe.affordance()[row * mw + col], pipe.depth1()[row * mw + col]);
    println!("p1 = ({row}, {col}): affordance {a:.3}, depth {d:.3} m");
    println!("X1 = {:.3?} m, n1 = {:.3?}", prior.x1.as_slice(), prior.n1.as_slice());
    for (i, c) in pipe.candidates().iter().enumerate() {
        let (az, alt, best) =
            (c.azimuth.to_degrees(), c.altitude.to_degrees(), if i == prior.best { "  <- next view" } else { "" });
        println!("candidate {i}: azimuth {az:5.1} deg, altitude {alt:4.1} deg, score {:.3}{best}", c.score);
    }
    Ok(())
}
