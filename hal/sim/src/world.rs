//! One episode's MuJoCo world: the model built from a [`SceneSpec`], its state, and
//! what the robot's firmware and the hand would do around the physics: gravity
//! compensation with the robot's own model, the momentum observer, the hand's
//! force-limited finger controller, and the hold of an idle arm.

use crate::objects::{Category, JointKind, ObjectSpec};
use crate::observer::{wrench, MomentumObserver};
use crate::scene::SceneSpec;
use imagemanip_hal::camera::HandEye;
use imagemanip_hal::model::kinematics::to_column_major;
use imagemanip_hal::model::params::{GRIPPER_MAX_WIDTH, HOLD_D, HOLD_K, N, TCP_D};
use imagemanip_hal::model::{Panda, Vector6, Vector7};
use imagemanip_hal::state::RobotState;
use mujoco_rs::prelude::*;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use std::rc::Rc;
use std::time::Duration;

pub const DT: f64 = 1e-3;

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("MuJoCo rejected the generated model: {0}")]
    Model(String),
    #[error("the generated model lacks {0}")]
    Missing(String),
    #[error("renderer: {0}")]
    Render(String),
    #[error("this build has no renderer (feature `render` of imagemanip-sim is off)")]
    NoRenderer,
}

/// Indices into MuJoCo's arrays, looked up once by name.
#[derive(Clone, Debug)]
struct Ids {
    arm_qpos: [usize; N],
    arm_dof: [usize; N],
    arm_act: [usize; N],
    finger_qpos: [usize; 2],
    finger_dof: [usize; 2],
    finger_act: [usize; 2],
    part_qpos: usize,
    hand_body: usize,
    part_body: usize,
    camera: usize,
    pads: [usize; 2],
    handle_geoms: Vec<usize>,
    part_geoms: Vec<usize>,
    carcass_geoms: Vec<usize>,
    handle_site: Option<usize>,
    part_front_site: usize,
}

/// A grasp: a stiff spring between the fingertip point and the point of the part it
/// closed on, saturated at the friction the finger force allows (the part slips
/// beyond it). Engaged only when both pads close on the handle.
#[derive(Clone, Copy, Debug)]
struct Grasp {
    on_part: Vector3<f64>,
    on_hand: Vector3<f64>,
    limit: f64,
    prev_gap: Option<Vector3<f64>>,
}

const GRASP_K: f64 = 3000.0;
const GRASP_D: f64 = 60.0;
const GRASP_MU: f64 = 1.0;
/// A gap beyond this (m) means the handle slipped out of the fingers.
const GRASP_LOST: f64 = 0.025;

pub struct World {
    pub spec: SceneSpec,
    pub hand_eye: HandEye,
    /// The robot's model of itself (gravity compensation, observer), as on the robot.
    pub panda: Panda,
    model: Rc<MjModel>,
    ids: Ids,
    part_initial: f64,
    /// Everything that evolves, in one place: `state` and `restore` copy it whole.
    now: WorldState,
    /// While set, the arm's state every `Trace::every` ticks: an episode's trajectory,
    /// for its recording.
    pub trace: Option<Trace>,
    #[cfg(feature = "render")]
    renderer: Option<mujoco_rs::renderer::MjRenderer>,
}

/// Everything of the world that evolves: restored, the world goes on from that instant
/// as if nothing had happened since.
#[derive(Clone)]
pub struct WorldState {
    data: MjData<Rc<MjModel>>,
    observer: MomentumObserver,
    tau_cmd: Vector7,
    tau_j: Vector7,
    wrench: Vector6,
    finger_width: f64,
    finger_force: f64,
    grasp: Option<Grasp>,
    ticks: u64,
    /// A force (base frame) applied at the TCP every tick: for tests of the estimate
    /// and for fault injection.
    tcp_force: Vector3<f64>,
}

/// The arm's states, sampled every `every` control ticks.
#[derive(Clone, Debug)]
pub struct Trace {
    pub every: u64,
    pub samples: Vec<RobotState>,
}

impl Trace {
    /// A bound on its memory: ten minutes at 100 Hz (about 1 KB a sample).
    pub const MAX_SAMPLES: usize = 60_000;

    pub fn every(ticks: u64) -> Self {
        Self { every: ticks.max(1), samples: Vec::new() }
    }
}

fn id(model: &MjModel, kind: MjtObjBase, name: &str) -> Result<usize, SimError> {
    model.name_to_id(kind, name).ok_or_else(|| SimError::Missing(name.to_string()))
}

impl World {
    pub fn new(spec: SceneSpec, hand_eye: HandEye) -> Result<Self, SimError> {
        let xml = spec.mjcf(&hand_eye);
        let model = Rc::new(MjModel::from_xml_string(&xml).map_err(|e| SimError::Model(e.to_string()))?);
        let ids = Self::lookup(&model)?;
        let data = MjData::new(model.clone());
        let mut w = Self {
            spec,
            hand_eye,
            panda: Panda::new(),
            model,
            ids,
            part_initial: 0.0,
            now: WorldState {
                data,
                observer: MomentumObserver::new(100.0, DT),
                tau_cmd: Vector7::zeros(),
                tau_j: Vector7::zeros(),
                wrench: Vector6::zeros(),
                finger_width: GRIPPER_MAX_WIDTH,
                finger_force: 20.0,
                grasp: None,
                ticks: 0,
                tcp_force: Vector3::zeros(),
            },
            trace: None,
            #[cfg(feature = "render")]
            renderer: None,
        };
        let initial = w.spec.object.initial;
        w.now.data.qpos_mut()[w.ids.part_qpos] = initial;
        for k in 0..2 {
            w.now.data.qpos_mut()[w.ids.finger_qpos[k]] = GRIPPER_MAX_WIDTH / 2.0;
        }
        w.part_initial = initial;
        w.set_arm(imagemanip_hal::model::params::Q_HOME);
        Ok(w)
    }

    fn lookup(model: &MjModel) -> Result<Ids, SimError> {
        use mujoco_rs::mujoco_c::_mjtObjBase::*;
        let joint = |name: &str| -> Result<(usize, usize), SimError> {
            let j = id(model, mjOBJ_JOINT, name)?;
            Ok((model.jnt_qposadr()[j] as usize, model.jnt_dofadr()[j] as usize))
        };
        let mut arm_qpos = [0; N];
        let mut arm_dof = [0; N];
        let mut arm_act = [0; N];
        for i in 0..N {
            (arm_qpos[i], arm_dof[i]) = joint(&format!("joint{}", i + 1))?;
            arm_act[i] = id(model, mjOBJ_ACTUATOR, &format!("motor{}", i + 1))?;
        }
        let (l, ld) = joint("finger_left")?;
        let (r, rd) = joint("finger_right")?;
        let (part_qpos, _) = joint("part_joint")?;
        let part_body = id(model, mjOBJ_BODY, "part")?;
        let object_body = id(model, mjOBJ_BODY, "object")?;
        let mut handle_geoms = Vec::new();
        let mut part_geoms = Vec::new();
        let mut carcass_geoms = Vec::new();
        for g in 0..model.ffi().ngeom as usize {
            let name = model.id_to_name(mjOBJ_GEOM, g).unwrap_or("");
            let body = model.geom_bodyid()[g] as usize;
            if name.starts_with("handle") {
                handle_geoms.push(g);
            } else if body == part_body {
                part_geoms.push(g);
            } else if body == object_body {
                carcass_geoms.push(g);
            }
        }
        Ok(Ids {
            arm_qpos,
            arm_dof,
            arm_act,
            finger_qpos: [l, r],
            finger_dof: [ld, rd],
            finger_act: [id(model, mjOBJ_ACTUATOR, "finger_left")?, id(model, mjOBJ_ACTUATOR, "finger_right")?],
            part_qpos,
            hand_body: id(model, mjOBJ_BODY, "hand")?,
            part_body,
            camera: id(model, mjOBJ_CAMERA, "wrist")?,
            pads: [id(model, mjOBJ_GEOM, "finger_left_pad")?, id(model, mjOBJ_GEOM, "finger_right_pad")?],
            handle_geoms,
            part_geoms,
            carcass_geoms,
            handle_site: model.name_to_id(mjOBJ_SITE, "handle"),
            part_front_site: id(model, mjOBJ_SITE, "part_front")?,
        })
    }

    /// The state now (the physics, the sensors' filters, the hand), to `restore` later.
    pub fn state(&self) -> WorldState {
        self.now.clone()
    }

    /// Back to `s` (taken from this world: the model is the same).
    pub fn restore(&mut self, s: &WorldState) {
        self.now = s.clone();
    }

    /// Apply `f` (base frame, N) at the TCP every tick from now on.
    pub fn set_tcp_force(&mut self, f: Vector3<f64>) {
        self.now.tcp_force = f;
    }

    pub fn model(&self) -> &MjModel {
        &self.model
    }

    pub fn data(&self) -> &MjData<Rc<MjModel>> {
        &self.now.data
    }

    pub fn object(&self) -> &ObjectSpec {
        &self.spec.object
    }

    /// Place the arm at `q` at rest (episode set-up only: a teleport, not a motion).
    pub fn set_arm(&mut self, q: [f64; N]) {
        for (i, &qi) in q.iter().enumerate() {
            self.now.data.qpos_mut()[self.ids.arm_qpos[i]] = qi;
            self.now.data.qvel_mut()[self.ids.arm_dof[i]] = 0.0;
        }
        self.now.data.forward();
        self.now.observer.reset();
        self.now.tau_cmd = Vector7::zeros();
        self.now.tau_j = self.panda.gravity(&Vector7::from(q));
        self.now.wrench = Vector6::zeros();
    }

    pub fn q(&self) -> Vector7 {
        Vector7::from_fn(|i, _| self.now.data.qpos()[self.ids.arm_qpos[i]])
    }

    pub fn dq(&self) -> Vector7 {
        Vector7::from_fn(|i, _| self.now.data.qvel()[self.ids.arm_dof[i]])
    }

    pub fn time(&self) -> f64 {
        self.now.ticks as f64 * DT
    }

    /// The arm's sensed state (mode and errors belong to the firmware).
    pub fn sense(&self) -> RobotState {
        let q = self.q();
        let ee = self.panda.o_t_ee(&q);
        let r: Matrix3<f64> = *ee.rotation.to_rotation_matrix().matrix();
        let f = Vector3::new(self.now.wrench[0], self.now.wrench[1], self.now.wrench[2]);
        let m = Vector3::new(self.now.wrench[3], self.now.wrench[4], self.now.wrench[5]);
        let (fk, mk) = (r.transpose() * f, r.transpose() * m);
        RobotState {
            q: q.into(),
            dq: self.dq().into(),
            tau_J: self.now.tau_j.into(),
            tau_ext_hat_filtered: self.now.observer.tau_ext().into(),
            O_T_EE: to_column_major(&ee),
            O_F_ext_hat_K: [f.x, f.y, f.z, m.x, m.y, m.z],
            K_F_ext_hat_K: [fk.x, fk.y, fk.z, mk.x, mk.y, mk.z],
            time: Duration::from_secs_f64(self.time()),
            control_command_success_rate: 1.0,
            ..RobotState::default()
        }
    }

    /// One 1 ms tick: the motors apply `tau` plus the robot's gravity compensation.
    pub fn step(&mut self, tau: &[f64; N]) {
        let q = self.q();
        let g = self.panda.gravity(&q);
        self.now.tau_cmd = Vector7::from(*tau);
        let applied = self.now.tau_cmd + g;
        let ctrl = self.now.data.ctrl_mut();
        for i in 0..N {
            ctrl[self.ids.arm_act[i]] = applied[i];
        }
        self.fingers();
        self.grasp_spring();
        self.now.data.step();
        self.now.ticks += 1;
        // The joint torque sensors read what the motors gave (clamped at tau_max).
        self.now.tau_j = Vector7::from_fn(|i, _| self.now.data.actuator_force()[self.ids.arm_act[i]]);
        let (q, dq) = (self.q(), self.dq());
        let tau_ext = self.now.observer.update(&self.panda, &q, &dq, &self.now.tau_j);
        self.now.wrench = wrench(&self.panda, &q, &tau_ext);
        if self
            .trace
            .as_ref()
            .is_some_and(|t| self.now.ticks.is_multiple_of(t.every) && t.samples.len() < Trace::MAX_SAMPLES)
        {
            let s = self.sense();
            if let Some(t) = self.trace.as_mut() {
                t.samples.push(s);
            }
        }
    }

    /// `ticks` of an idle arm holding `q_hold` (the robot between motions).
    pub fn idle(&mut self, q_hold: &Vector7, ticks: usize) {
        for _ in 0..ticks {
            let (q, dq) = (self.q(), self.dq());
            let tau: [f64; N] = std::array::from_fn(|i| HOLD_K[i] * (q_hold[i] - q[i]) - HOLD_D[i] * dq[i]);
            self.step(&tau);
        }
    }

    /// Cast a ray (base frame) against the world's geoms, robot excluded: the distance
    /// to the first hit and the geom, if any.
    pub fn ray(&mut self, from: &Vector3<f64>, dir: &Vector3<f64>) -> Option<(f64, usize)> {
        // Group 3 holds the hand, which the wrist camera does not see either.
        let groups = [1, 1, 1, 0, 1, 1];
        let (geom, d) =
            self.now.data.ray(&[from.x, from.y, from.z], &[dir.x, dir.y, dir.z], Some(&groups), true, None, None);
        geom.filter(|_| d >= 0.0).map(|g| (d, g))
    }

    /// The segmentation label of a geom (background for anything not the object).
    pub fn label_of(&self, geom: usize) -> u8 {
        let (handle, part, carcass) = self.geoms();
        if handle.contains(&geom) {
            crate::camera::HANDLE
        } else if part.contains(&geom) {
            crate::camera::PART
        } else if carcass.contains(&geom) {
            crate::camera::CARCASS
        } else {
            crate::camera::BACKGROUND
        }
    }

    /// The hand's own controller: each finger pushes toward half the target width
    /// with at most half the set force. The gains keep the explicit damping stable on
    /// the finger's mass plus its drive's armature (0.065 kg at 1 ms).
    fn fingers(&mut self) {
        for k in 0..2 {
            let x = self.now.data.qpos()[self.ids.finger_qpos[k]];
            let v = self.now.data.qvel()[self.ids.finger_dof[k]];
            let f = (1000.0 * (self.now.finger_width / 2.0 - x) - 10.0 * v)
                .clamp(-self.now.finger_force / 2.0, self.now.finger_force / 2.0);
            self.now.data.ctrl_mut()[self.ids.finger_act[k]] = f;
        }
    }

    pub fn finger_width(&self) -> f64 {
        self.now.data.qpos()[self.ids.finger_qpos[0]] + self.now.data.qpos()[self.ids.finger_qpos[1]]
    }

    /// Open or close the fingers toward `width` with `force`, holding the arm, until
    /// they stop (or 1.5 s). Releases any grasp first when opening.
    pub fn move_fingers(&mut self, width: f64, force: f64) {
        if width > self.finger_width() {
            self.now.grasp = None;
        }
        self.now.finger_width = width;
        self.now.finger_force = force.max(2.0);
        let hold = self.q();
        let mut still = 0;
        for _ in 0..1500 {
            let w0 = self.finger_width();
            self.idle(&hold, 10);
            if (self.finger_width() - w0).abs() < 2e-5 {
                still += 1;
                if still >= 3 {
                    break;
                }
            } else {
                still = 0;
            }
            if self.finger_width() < 1e-3 && width < 1e-3 {
                break;
            }
        }
    }

    /// Close on whatever is between the fingers; engage the grasp when both pads touch
    /// the handle. Returns whether it holds.
    pub fn grasp(&mut self, force: f64) -> bool {
        self.move_fingers(0.0, force);
        let mut touch = [false; 2];
        for c in self.now.data.contact() {
            let (a, b) = (c.geom[0] as usize, c.geom[1] as usize);
            for (pad, touched) in self.ids.pads.iter().zip(&mut touch) {
                let other = if a == *pad {
                    b
                } else if b == *pad {
                    a
                } else {
                    continue;
                };
                if self.ids.handle_geoms.contains(&other) || self.ids.part_geoms.contains(&other) {
                    *touched = true;
                }
            }
        }
        if !(touch[0] && touch[1]) || self.finger_width() < 1e-3 {
            return false;
        }
        let tcp = self.tcp();
        let part = self.body_pose(self.ids.part_body);
        let hand = self.body_pose(self.ids.hand_body);
        self.now.grasp = Some(Grasp {
            on_part: part.inverse_transform_point(&tcp.into()).coords,
            on_hand: hand.inverse_transform_point(&tcp.into()).coords,
            limit: 2.0 * GRASP_MU * force,
            prev_gap: None,
        });
        true
    }

    /// Whether any robot geom touches the object now (ground truth).
    pub fn touching_object(&self) -> bool {
        let robot = |g: usize| self.model.geom_contype()[g] as u32 == crate::panda::ROBOT_CONTYPE;
        let object = |g: usize| {
            self.ids.handle_geoms.contains(&g)
                || self.ids.part_geoms.contains(&g)
                || self.ids.carcass_geoms.contains(&g)
        };
        self.now.data.contact().iter().any(|c| {
            let (a, b) = (c.geom[0] as usize, c.geom[1] as usize);
            (robot(a) && object(b)) || (robot(b) && object(a))
        })
    }

    pub fn holding(&self) -> bool {
        self.now.grasp.is_some()
    }

    fn grasp_spring(&mut self) {
        let (hb, pb) = (self.ids.hand_body, self.ids.part_body);
        self.now.data.xfrc_applied_mut()[hb] = [0.0; 6];
        self.now.data.xfrc_applied_mut()[pb] = [0.0; 6];
        if self.now.tcp_force != Vector3::zeros() {
            let f = self.now.tcp_force;
            let com = Vector3::from(self.now.data.xipos()[hb]);
            let t = (self.tcp() - com).cross(&f);
            self.now.data.xfrc_applied_mut()[hb] = [f.x, f.y, f.z, t.x, t.y, t.z];
        }
        let Some(mut g) = self.now.grasp else { return };
        let a_hand = self.body_pose(hb) * nalgebra::Point3::from(g.on_hand);
        let a_part = self.body_pose(pb) * nalgebra::Point3::from(g.on_part);
        let gap = a_part - a_hand;
        if gap.norm() > GRASP_LOST {
            self.now.grasp = None;
            return;
        }
        let rate = g.prev_gap.map_or(Vector3::zeros(), |p| (gap - p) / DT);
        g.prev_gap = Some(gap);
        let mut force = gap * GRASP_K + rate * GRASP_D;
        if force.norm() > g.limit {
            force *= g.limit / force.norm();
        }
        self.now.grasp = Some(g);
        for (body, point, f) in [(hb, a_hand, force), (pb, a_part, -force)] {
            let com = Vector3::from(self.now.data.xipos()[body]);
            let torque = (point.coords - com).cross(&f);
            let w = &mut self.now.data.xfrc_applied_mut()[body];
            for (k, v) in [f.x, f.y, f.z, torque.x, torque.y, torque.z].into_iter().enumerate() {
                w[k] += v;
            }
        }
    }

    fn body_pose(&self, body: usize) -> Isometry3<f64> {
        let p = self.now.data.xpos()[body];
        let m = self.now.data.xmat()[body];
        let r = Matrix3::new(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8]);
        Isometry3::from_parts(
            Translation3::new(p[0], p[1], p[2]),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
        )
    }

    /// The TCP in the base frame, from the simulator (for ground truth).
    pub fn tcp(&self) -> Vector3<f64> {
        let hand = self.body_pose(self.ids.hand_body);
        (hand * nalgebra::Point3::new(0.0, 0.0, TCP_D)).coords
    }

    /// The part's joint position (rad or m; 0 = closed).
    pub fn part_position(&self) -> f64 {
        self.now.data.qpos()[self.ids.part_qpos]
    }

    /// How far the part's joint moved since the episode began.
    pub fn part_displacement(&self) -> f64 {
        self.part_position() - self.part_initial
    }

    pub fn truth(&self) -> Truth {
        let site = |s: usize| Vector3::from(self.now.data.site_xpos()[s]);
        let part = self.body_pose(self.ids.part_body);
        Truth {
            category: self.spec.object.category,
            joint: self.spec.object.category.joint(),
            part_front: site(self.ids.part_front_site),
            part_normal: part.rotation * Vector3::x(),
            part_pose: part,
            handle: self.ids.handle_site.map(site),
            width: self.spec.object.width,
            height: self.spec.object.height,
            hinge_side: self.spec.object.hinge_side,
        }
    }

    /// Geoms by role, for segmentation.
    pub(crate) fn geoms(&self) -> (&[usize], &[usize], &[usize]) {
        (&self.ids.handle_geoms, &self.ids.part_geoms, &self.ids.carcass_geoms)
    }

    pub(crate) fn camera_id(&self) -> usize {
        self.ids.camera
    }

    #[cfg(feature = "render")]
    pub(crate) fn renderer_and_data(
        &mut self,
    ) -> Result<(&mut mujoco_rs::renderer::MjRenderer, &mut MjData<Rc<MjModel>>), SimError> {
        if self.renderer.is_none() {
            let size = self.spec.image;
            let mut r = mujoco_rs::renderer::MjRenderer::builder()
                .width(size)
                .height(size)
                .rgb(true)
                .depth(true)
                .camera(MjvCamera::new_fixed(self.ids.camera))
                .build(&self.model)
                .map_err(|e| SimError::Render(format!("{e} (EGL with Mesa: libegl1 libegl-mesa0 libgl1-mesa-dri)")))?;
            r.opts_mut().geomgroup[crate::panda::HAND_GROUP as usize] = 0;
            self.renderer = Some(r);
        }
        Ok((self.renderer.as_mut().expect("just made"), &mut self.now.data))
    }
}

/// Ground truth about the object, for the oracle policy, evaluation and data.
#[derive(Clone, Debug)]
pub struct Truth {
    pub category: Category,
    pub joint: JointKind,
    /// The part's front face centre and outward normal (base frame).
    pub part_front: Vector3<f64>,
    pub part_normal: Vector3<f64>,
    pub part_pose: Isometry3<f64>,
    /// The handle bar's centre, if there is one.
    pub handle: Option<Vector3<f64>>,
    pub width: f64,
    pub height: f64,
    pub hinge_side: f64,
}

impl World {
    /// qfrc_bias on the arm's joints at (q, dq) with the fingers `width` apart at rest
    /// (for checking the generated model against the HAL's).
    pub fn bias_forces(&mut self, q: &[f64; N], dq: &[f64; N], width: f64) -> [f64; N] {
        for i in 0..N {
            self.now.data.qpos_mut()[self.ids.arm_qpos[i]] = q[i];
            self.now.data.qvel_mut()[self.ids.arm_dof[i]] = dq[i];
        }
        for k in 0..2 {
            self.now.data.qpos_mut()[self.ids.finger_qpos[k]] = width / 2.0;
            self.now.data.qvel_mut()[self.ids.finger_dof[k]] = 0.0;
        }
        self.now.data.forward();
        std::array::from_fn(|i| self.now.data.qfrc_bias()[self.ids.arm_dof[i]])
    }
}
