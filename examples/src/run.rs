//! One episode end to end: the global view, the policy's choice (for the model: next
//! view, second view, refine, act), execution, the outcome by the spec's success, and
//! what each stage took.

use crate::images;
use crate::model_policy::{absrel, intrinsics, pose, ModelPolicy};
use imagemanip_hal::executor::Action;
use imagemanip_hal::model::kinematics::from_column_major;
use imagemanip_runtime::recording::{ArmSample, Recording, View};
use imagemanip_sim::camera::Capture;
use imagemanip_sim::episode::{Episode, EpisodeSpec};
use imagemanip_sim::policy;
use imagemanip_sim::scene::Rng;
use imagemanip_sim::world::Trace;
use imagemanip_sim::Split;
use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion};
use rand::{RngExt, SeedableRng};
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyKind {
    /// Ground truth: the handle, the part's face and joint.
    Oracle,
    /// A random pixel on the object, a random approach in the surface's hemisphere.
    Random,
    /// The network through the runtime's pipeline.
    Model,
}

/// Which second view the model takes (the ablations of the paper's Table I).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum NextView {
    /// The view scorer's best reachable candidate.
    Selected,
    /// A random reachable candidate.
    Random,
    /// None: view 1 again (the global view only).
    None,
}

/// Where the model's geometry (lifting, candidates, fusion, the contact point) gets
/// its depth.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum DepthSource {
    /// The network's D1 and D2.
    Network,
    /// The simulator's ground truth of view 1 in place of D1 and D2 (the paper's
    /// "w/ depth GT" row).
    Truth,
}

/// The model's ablations: which next view, which depth.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct ModelOptions {
    pub next_view: NextView,
    pub depth: DepthSource,
}

#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct StageMs {
    pub setup: f64,
    pub global_view: f64,
    pub prior: f64,
    pub camera_move: f64,
    pub refine_act: f64,
    /// Back to the global view's pose after the second view.
    pub retreat: f64,
    pub execute: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub category: &'static str,
    pub split: Split,
    pub task: &'static str,
    pub seed: u64,
    pub long: bool,
    pub policy: PolicyKind,
    pub success: bool,
    pub displacement: f64,
    pub contact: bool,
    pub steps: u64,
    pub stop: String,
    /// The robot ended the action (a collision reflex or a limit).
    pub robot_abort: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub next_view: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub absrel_d1: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub absrel_d2: Option<f64>,
    /// Candidate views the arm could not take, and why.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub view_errors: Vec<String>,
    /// The move back to the global view's pose before the approach, when it failed
    /// (the approach then starts where the arm is).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub retreat_error: Option<String>,
    /// The camera's distance from the global view's pose when the approach began (m).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub approach_offset_m: Option<f64>,
    pub ms: StageMs,
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn view<'a>(c: &'a Capture) -> View<'a> {
    let k = c.info.intrinsics;
    View { rgb: &c.rgb, width: k.width, height: k.height, k: intrinsics(c), pose: pose(c) }
}

/// The simulator's clock (s).
fn sim_time(e: &Episode) -> f64 {
    e.world.borrow().sense().time.as_secs_f64()
}

/// The arm's trajectory as the world traced it; `t0`: the episode's start.
fn record_trace(rec: &mut Recording, trace: &Trace, t0: f64) -> Result<(), String> {
    for s in &trace.samples {
        let t = s.time.as_secs_f64() - t0;
        rec.arm(&ArmSample { t, q: &s.q, o_t_ee: &s.O_T_EE, o_f_ext_hat_k: &s.O_F_ext_hat_K })
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// Run one episode. `out`: a folder for the views and maps (PNG); `rec`: a recording
/// for the viewer.
pub fn episode(
    spec: EpisodeSpec,
    kind: PolicyKind,
    opts: ModelOptions,
    model: Option<&mut ModelPolicy>,
    out: Option<&Path>,
    mut rec: Option<&mut Recording>,
) -> Result<Report, String> {
    let mut st = StageMs::default();
    let t = Instant::now();
    let mut e = Episode::new(spec).map_err(|e| e.to_string())?;
    st.setup = ms(t);
    let t0 = sim_time(&e);
    if let Some(r) = rec.as_deref_mut() {
        // One episode per recording: episode 0 on its timeline.
        r.episode(0).map_err(|e| e.to_string())?;
        // 100 Hz of the 1 kHz loop: the motion's shape, at a tenth of the samples.
        e.world.borrow_mut().trace = Some(Trace::every(10));
    }
    if let Some(dir) = out {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    let t = Instant::now();
    let view1 = e.capture().map_err(|e| e.to_string())?;
    st.global_view = ms(t);
    if let Some(dir) = out {
        let k = view1.info.intrinsics;
        images::rgb_png(&dir.join("view1.png"), &view1.rgb, k.width, k.height)?;
        images::labels_png(&dir.join("labels1.png"), &view1.labels, k.width, k.height)?;
    }
    if let Some(r) = rec.as_deref_mut() {
        r.at(sim_time(&e) - t0);
        r.view(1, &view(&view1)).map_err(|e| e.to_string())?;
    }
    let mut rng = Rng::seed_from_u64(spec.seed ^ 0xAC7_10F);
    let cam1 = from_column_major(&view1.info.o_t_cam).ok_or("view 1's camera pose is not rigid")?;
    let (mut next_view, mut absrel_d1, mut absrel_d2) = (None, None, None);
    let mut view_errors = Vec::new();
    let mut retreat_error = None;
    let action: Option<Action> = match kind {
        PolicyKind::Oracle => Some(policy::oracle(&e.world.borrow().truth(), spec.task, spec.long)),
        PolicyKind::Random => policy::random(&view1, spec.task, spec.long, &mut rng),
        PolicyKind::Model => {
            let m = model.ok_or("the model policy needs --weights")?;
            if m.size != spec.image {
                return Err(format!("the camera renders {0}x{0}, the network takes {1}x{1}", spec.image, m.size));
            }
            let truth = (opts.depth == DepthSource::Truth).then_some(&view1.depth[..]);
            let t = Instant::now();
            let g = m.global(&view1, truth)?;
            absrel_d1 = absrel(m.pipe.depth(), &view1.depth);
            st.prior = ms(t);
            // View 1 at the network's size: both maps are drawn over it (they are its maps).
            let base1 = match out {
                Some(_) => Some(network_sized(&view1, m.size as usize)?),
                None => None,
            };
            let maps1 = match (out, &base1) {
                (Some(dir), Some(base)) => Some(maps(dir, "1", m, base, g.p1)?),
                _ => None,
            };
            if let Some(r) = rec.as_deref_mut() {
                let hw = [m.size as usize; 2];
                r.maps(1, hw, m.pipe.depth(), m.pipe.affordance(), g.p1).map_err(|e| e.to_string())?;
                r.prior(&g).map_err(|e| e.to_string())?;
            }
            let t = Instant::now();
            let next = opts.next_view;
            let view2 = match next {
                NextView::None => None,
                NextView::Selected | NextView::Random => {
                    let mut order: Vec<usize> = (0..m.candidates().len()).collect();
                    if next == NextView::Selected {
                        order.sort_by(|&a, &b| m.candidates()[b].score.total_cmp(&m.candidates()[a].score));
                    } else {
                        for i in (1..order.len()).rev() {
                            order.swap(i, rng.random_range(0..=i));
                        }
                    }
                    // The first candidate the arm can reach.
                    let mut moved = None;
                    for &i in &order {
                        let c = m.candidates()[i];
                        let cam = Isometry3::from_parts(
                            Translation3::from(c.centre),
                            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(c.rotation)),
                        );
                        match e.move_camera(&cam) {
                            Ok(()) => {
                                moved = Some(i);
                                break;
                            }
                            Err(err) => view_errors.push(format!("candidate {i}: {err}")),
                        }
                    }
                    next_view = moved;
                    match moved {
                        Some(_) => Some(e.capture().map_err(|e| e.to_string())?),
                        None => None,
                    }
                }
            };
            st.camera_move = ms(t);
            let t = Instant::now();
            let v2 = view2.as_ref().unwrap_or(&view1);
            let act = m.refine_and_act(v2, spec.seed, truth)?;
            // D2 is a map of view 1 (fusion keeps view 1's tokens).
            absrel_d2 = absrel(m.pipe.depth(), &view1.depth);
            st.refine_act = ms(t);
            if let (Some(dir), Some(maps1), Some(base1)) = (out, maps1, base1) {
                let k = v2.info.intrinsics;
                images::rgb_png(&dir.join("view2.png"), &v2.rgb, k.width, k.height)?;
                let maps2 = maps(dir, "2", m, &base1, act.pixel)?;
                let view2 = network_sized(v2, m.size as usize)?;
                sheet(dir, pose(&view1), [base1, view2], maps1, maps2, &act, &g.k)?;
            }
            if let Some(r) = rec.as_deref_mut() {
                r.at(sim_time(&e) - t0);
                let (hw, (d, a)) = ([m.size as usize; 2], (m.pipe.depth(), m.pipe.affordance()));
                r.candidates(m.candidates(), &g.k, hw, next_view).map_err(|e| e.to_string())?;
                r.view(2, &view(v2)).map_err(|e| e.to_string())?;
                r.maps(2, hw, d, a, act.pixel).map_err(|e| e.to_string())?;
                r.fused_depth(d, a, hw, &g.k, &pose(&view1)).map_err(|e| e.to_string())?;
            }
            if view2.is_some() {
                // The approach starts from the global view's pose whatever the second
                // view was: from a close-up pose it can sweep the arm into the object.
                let t = Instant::now();
                if let Err(err) = e.move_camera(&cam1) {
                    retreat_error = Some(format!("back to the global view: {err}"));
                }
                st.retreat = ms(t);
            }
            Some(Action {
                contact: act.point,
                rotation: act.rotation,
                primitive: policy::primitive(spec.task),
                long: spec.long,
            })
        }
    };
    // How far the camera is from the global view's pose as the approach starts.
    let approach_offset_m =
        (kind == PolicyKind::Model).then(|| (e.camera_pose().translation.vector - cam1.translation.vector).norm());
    if let (Some(r), Some(a)) = (rec.as_deref_mut(), &action) {
        let label = format!("{kind:?} {}", spec.task.name()).to_lowercase();
        r.action(&a.contact, &a.rotation, &label).map_err(|e| e.to_string())?;
    }
    let t = Instant::now();
    let result = match action {
        Some(a) => e.execute(&a).map_err(|e| e.to_string())?.1,
        None => imagemanip_sim::episode::EpisodeResult {
            success: false,
            displacement: 0.0,
            contact: false,
            steps: e.steps,
            stop: "no action (nothing on the object to choose)".into(),
            robot_abort: false,
        },
    };
    st.execute = ms(t);
    if let Some(r) = rec {
        if let Some(trace) = e.world.borrow_mut().trace.take() {
            record_trace(r, &trace, t0)?;
        }
    }
    Ok(Report {
        category: spec.category.name(),
        split: spec.category.split(),
        task: spec.task.name(),
        seed: spec.seed,
        long: spec.long,
        policy: kind,
        success: result.success,
        displacement: result.displacement,
        contact: result.contact,
        steps: result.steps,
        stop: result.stop,
        robot_abort: result.robot_abort,
        next_view,
        absrel_d1,
        absrel_d2,
        view_errors,
        retreat_error,
        approach_offset_m,
        ms: st,
    })
}

/// D and A of view `n` as pictures (written as dN.png, aN.png), the chosen pixel marked.
/// Both are maps of view 1 (fusion keeps view 1's tokens): A is drawn over view 1 at the
/// network's size (`base1`).
fn maps(
    dir: &Path,
    n: &str,
    m: &ModelPolicy,
    base1: &image::RgbImage,
    p: (usize, usize),
) -> Result<[image::RgbImage; 2], String> {
    let s = m.size as usize;
    let d = imagemanip_runtime::viz::depth_image(m.pipe.depth(), s, s, p);
    let a = imagemanip_runtime::viz::affordance_image(m.pipe.affordance(), base1, p);
    imagemanip_runtime::viz::save_png(&d, &dir.join(format!("d{n}.png")))?;
    imagemanip_runtime::viz::save_png(&a, &dir.join(format!("a{n}.png")))?;
    Ok([d, a])
}

/// A view at the network's size.
fn network_sized(view: &Capture, s: usize) -> Result<image::RgbImage, String> {
    let k = view.info.intrinsics;
    let base = image::RgbImage::from_raw(k.width, k.height, view.rgb.clone()).ok_or("view size")?;
    Ok(if k.width as usize == s {
        base
    } else {
        image::imageops::resize(&base, s as u32, s as u32, image::imageops::FilterType::Triangle)
    })
}

/// `sheet.png`: view 1, D1, A1 above view 2, D2, A2 (the views at the network's size),
/// with the action's contact and its approach axis (10 cm, projected into view 1 from
/// its pose `pose1`) drawn on A2.
fn sheet(
    dir: &Path,
    pose1: nalgebra::Matrix4<f64>,
    [view1, view2]: [image::RgbImage; 2],
    maps1: [image::RgbImage; 2],
    maps2: [image::RgbImage; 2],
    act: &imagemanip_runtime::pipeline::Action,
    k: &imagemanip_runtime::geometry::Intrinsics,
) -> Result<(), String> {
    let [d1, a1] = maps1;
    let [d2, mut a2] = maps2;
    let cam1 = pose1.try_inverse().ok_or("view 1's pose is not invertible")?;
    let pixel = |x: &nalgebra::Vector3<f64>| k.project(&cam1.transform_point(&(*x).into()).coords);
    let up: nalgebra::Vector3<f64> = act.rotation.column(2).into();
    imagemanip_runtime::viz::line(&mut a2, pixel(&act.point), pixel(&(act.point + 0.1 * up)), [255, 255, 255]);
    let rows = [vec![view1, d1, a1], vec![view2, d2, a2]];
    imagemanip_runtime::viz::save_png(&imagemanip_runtime::viz::sheet(&rows), &dir.join("sheet.png"))
}
