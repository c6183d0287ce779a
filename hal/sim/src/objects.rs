//! Generated articulated objects (the paper used PartNet-Mobility in SAPIEN; neither is
//! available here). Four named categories: cabinet doors (hinge left or right) and
//! drawers are the training ("seen") categories; fridge doors (tall, long handle) and
//! oven doors (hinged at the bottom, sprung shut) are held out as "unseen". Sizes,
//! joint damping and friction, handles, colours and the initial state are drawn from
//! one seeded generator, so a (category, task, seed) triple fixes the object.

use crate::panda::{WORLD_CONAFFINITY, WORLD_CONTYPE};
use crate::xml::{f, rgba};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::RngExt;
use serde::{Deserialize, Serialize};
use std::fmt::Write;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "kebab-case")]
pub enum Category {
    Door,
    Drawer,
    Fridge,
    Oven,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "kebab-case")]
pub enum Split {
    /// Categories the model trains on (novel instances at test time).
    Seen,
    /// Categories held out of training.
    Unseen,
}

/// An episode's task is the HAL's primitive (push or pull).
pub use imagemanip_hal::executor::Primitive;

impl Category {
    pub const ALL: [Category; 4] = [Category::Door, Category::Drawer, Category::Fridge, Category::Oven];

    pub fn name(self) -> &'static str {
        match self {
            Category::Door => "door",
            Category::Drawer => "drawer",
            Category::Fridge => "fridge",
            Category::Oven => "oven",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == s)
    }

    pub fn split(self) -> Split {
        match self {
            Category::Door | Category::Drawer => Split::Seen,
            Category::Fridge | Category::Oven => Split::Unseen,
        }
    }

    pub fn joint(self) -> JointKind {
        match self {
            Category::Drawer => JointKind::Prismatic,
            _ => JointKind::Revolute,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum JointKind {
    Revolute,
    Prismatic,
}

/// A bar handle on the part's front face, in the part panel's frame.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct Handle {
    /// Bar centre on the panel (panel y, z) and its distance in front of the face.
    pub at: [f64; 2],
    pub standoff: f64,
    pub length: f64,
    pub radius: f64,
    /// true: the bar runs along the panel's z (doors), false: along its y (drawers, ovens).
    pub vertical: bool,
}

/// Everything that fixes one object instance. Units: m, rad, kg, s.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ObjectSpec {
    pub category: Category,
    /// Opening of the carcass: width (y), height (z); depth of the carcass (x).
    pub width: f64,
    pub height: f64,
    pub depth: f64,
    /// The front face's centre in the base frame, and the yaw by which the object's
    /// front normal turns away from facing the robot (-x).
    pub front: [f64; 3],
    pub yaw: f64,
    /// Doors: hinge on the object's left (+1, robot's right as it faces it) or right.
    pub hinge_side: f64,
    pub handle: Option<Handle>,
    pub damping: f64,
    pub frictionloss: f64,
    /// Oven doors: spring holding them shut (Nm/rad).
    pub stiffness: f64,
    /// Joint range upper end and the initial joint position.
    pub range: f64,
    pub initial: f64,
    pub colour_carcass: [f64; 3],
    pub colour_part: [f64; 3],
    pub colour_handle: [f64; 3],
    pub texture: Texture,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Texture {
    Flat,
    Checker,
    Gradient,
}

pub const PANEL: f64 = 0.018;
const WALL: f64 = 0.015;

/// A box geom centred at `c` with half-sizes `hs`, and further attributes.
fn box_geom(name: &str, c: &[f64; 3], hs: &[f64; 3], extra: &str) -> String {
    let [x, y, z] = c.map(f);
    let [a, b, d] = hs.map(f);
    format!("<geom name=\"{name}\" type=\"box\" pos=\"{x} {y} {z}\" size=\"{a} {b} {d}\" {extra}/>\n")
}

/// A handle for a part of `category`: near the free edge of a door, centred on a
/// drawer, along the top of an oven.
fn handle(category: Category, width: f64, height: f64, hinge_side: f64, rng: &mut impl RngExt) -> Handle {
    let standoff = rng.random_range(0.030..0.040);
    let radius = rng.random_range(0.007..0.011);
    match category {
        Category::Door | Category::Fridge => {
            let length =
                if category == Category::Fridge { rng.random_range(0.25..0.40) } else { rng.random_range(0.08..0.16) };
            // Near the free edge; doors hinge on `hinge_side`.
            let y = -hinge_side * (width / 2.0 - rng.random_range(0.045..0.07));
            let z = if category == Category::Fridge { 0.0 } else { rng.random_range(-0.1..0.1) * height };
            Handle { at: [y, z], standoff, length, radius, vertical: true }
        }
        Category::Drawer => Handle {
            at: [rng.random_range(-0.05..0.05) * width, 0.0],
            standoff,
            length: rng.random_range(0.08..0.18),
            radius,
            vertical: false,
        },
        Category::Oven => Handle {
            at: [0.0, height / 2.0 - rng.random_range(0.04..0.06)],
            standoff,
            length: rng.random_range(0.20..0.32),
            radius,
            vertical: false,
        },
    }
}

/// The drawer's box behind its front, so that an open drawer looks like one.
fn drawer_box(w: f64, h: f64, d: f64, part_rgba: &str, world: &str) -> String {
    let mut s = String::new();
    let bd = d * 0.85;
    for (i, (c, hs)) in [
        ([-bd / 2.0, -(w / 2.0 - 0.02), -0.01], [bd / 2.0, 0.006, h / 2.0 - 0.03]),
        ([-bd / 2.0, w / 2.0 - 0.02, -0.01], [bd / 2.0, 0.006, h / 2.0 - 0.03]),
        ([-bd / 2.0, 0.0, -(h / 2.0 - 0.02)], [bd / 2.0, w / 2.0 - 0.02, 0.006]),
        ([-bd, 0.0, -0.01], [0.006, w / 2.0 - 0.02, h / 2.0 - 0.03]),
    ]
    .iter()
    .enumerate()
    {
        let extra = format!("rgba=\"{part_rgba}\" density=\"300\" {world}");
        s.push_str(&box_geom(&format!("drawer_box{i}"), c, hs, &extra));
    }
    s
}

/// The handle's bar and posts on the panel's face (centre at `py`, `pz`), and its site.
fn handle_geoms(hd: &Handle, py: f64, pz: f64, hr: &str, world: &str) -> String {
    let mut s = String::new();
    let c = [PANEL + hd.standoff, py + hd.at[0], pz + hd.at[1]];
    let half = hd.length / 2.0;
    let (a, b) = if hd.vertical {
        ([c[0], c[1], c[2] - half], [c[0], c[1], c[2] + half])
    } else {
        ([c[0], c[1] - half, c[2]], [c[0], c[1] + half, c[2]])
    };
    writeln!(
                s,
                "<geom name=\"handle_bar\" type=\"capsule\" fromto=\"{} {} {} {} {} {}\" size=\"{}\" rgba=\"{hr}\" density=\"800\" friction=\"1.2 0.02 0.001\" {world}/>",
                f(a[0]), f(a[1]), f(a[2]), f(b[0]), f(b[1]), f(b[2]), f(hd.radius)
            )
            .unwrap();
    // Two posts from the face to the bar's ends.
    for (i, e) in [a, b].iter().enumerate() {
        let inset = if hd.vertical {
            [0.0, 0.0, if i == 0 { 0.01 } else { -0.01 }]
        } else {
            [0.0, if i == 0 { 0.01 } else { -0.01 }, 0.0]
        };
        writeln!(
                    s,
                    "<geom name=\"handle_post{i}\" type=\"capsule\" fromto=\"{} {} {} {} {} {}\" size=\"{}\" rgba=\"{hr}\" density=\"800\" {world}/>",
                    f(PANEL), f(e[1] + inset[1]), f(e[2] + inset[2]), f(e[0]), f(e[1] + inset[1]), f(e[2] + inset[2]), f(hd.radius * 0.8)
                )
                .unwrap();
    }
    writeln!(s, "<site name=\"handle\" pos=\"{} {} {}\" size=\"0.005\" rgba=\"0 0 0 0\"/>", f(c[0]), f(c[1]), f(c[2]))
        .unwrap();
    s
}

fn colour(rng: &mut impl RngExt) -> [f64; 3] {
    [rng.random_range(0.1..0.95), rng.random_range(0.1..0.95), rng.random_range(0.1..0.95)]
}

impl ObjectSpec {
    /// Draw an instance. A push needs something to push: the part starts ajar. A pull
    /// needs a grasp: pulled parts always carry a handle (the primitives, like the
    /// paper's, grasp to pull).
    pub fn generate(category: Category, task: Primitive, rng: &mut impl RngExt) -> Self {
        let (width, height, depth, centre_z) = match category {
            Category::Door => {
                (rng.random_range(0.30..0.46), rng.random_range(0.40..0.60), rng.random_range(0.30..0.42), 0.0)
            }
            Category::Drawer => {
                (rng.random_range(0.34..0.50), rng.random_range(0.12..0.22), rng.random_range(0.34..0.42), 0.0)
            }
            Category::Fridge => {
                (rng.random_range(0.40..0.52), rng.random_range(0.95..1.20), rng.random_range(0.45..0.55), 0.0)
            }
            Category::Oven => {
                (rng.random_range(0.40..0.52), rng.random_range(0.30..0.40), rng.random_range(0.40..0.48), 0.0)
            }
        };
        let _ = centre_z;
        let front_z = match category {
            Category::Fridge => height / 2.0 + 0.03,
            _ => rng.random_range(0.50..0.70),
        };
        let front = [rng.random_range(0.60..0.72), rng.random_range(-0.12..0.12), front_z];
        let yaw = rng.random_range(-0.30..0.30);
        let hinge_side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let has_handle = task == Primitive::Pull || rng.random_bool(0.6);
        let handle = has_handle.then(|| handle(category, width, height, hinge_side, rng));
        let (damping, frictionloss, stiffness, range) = match category.joint() {
            JointKind::Revolute => (
                rng.random_range(0.02..0.15),
                rng.random_range(0.02..0.20),
                if category == Category::Oven { rng.random_range(8.0..12.0) } else { 0.0 },
                if category == Category::Oven { 1.4 } else { 1.9 },
            ),
            JointKind::Prismatic => (rng.random_range(1.0..4.0), rng.random_range(0.3..1.5), 0.0, depth * 0.8),
        };
        let initial: f64 = match (task, category.joint()) {
            (Primitive::Push, JointKind::Revolute) => rng.random_range(0.35..0.75),
            (Primitive::Push, JointKind::Prismatic) => rng.random_range(0.10..0.22),
            // A door to pull may stand ajar; a drawer to pull starts closed (an ajar one
            // slides shut under the approach before the contact force registers).
            (Primitive::Pull, JointKind::Revolute) if rng.random_bool(0.3) => rng.random_range(0.0..0.05),
            (Primitive::Pull, _) => 0.0,
        };
        let texture = match rng.random_range(0..3) {
            0 => Texture::Flat,
            1 => Texture::Checker,
            _ => Texture::Gradient,
        };
        Self {
            category,
            width,
            height,
            depth,
            front,
            yaw,
            hinge_side,
            handle,
            damping,
            frictionloss,
            stiffness,
            range,
            initial: initial.min(range),
            colour_carcass: colour(rng),
            colour_part: colour(rng),
            colour_handle: colour(rng),
            texture,
        }
    }

    /// The object frame in the base frame: origin at the front face's centre, x out of
    /// the front (toward the robot when yaw = 0), z up.
    pub fn pose(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(self.front[0], self.front[1], self.front[2]),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI + self.yaw),
        )
    }

    /// The carcass, the moving part and its handle as an MJCF `<body>`, plus the assets
    /// (textures and materials) it refers to.
    pub fn mjcf(&self) -> (String, String) {
        let mut assets = String::new();
        let builtin = match self.texture {
            Texture::Flat => "flat",
            Texture::Checker => "checker",
            Texture::Gradient => "gradient",
        };
        let c2 = self.colour_carcass.map(|c| (c * 0.7).min(1.0));
        writeln!(
            assets,
            "<texture name=\"tex_carcass\" type=\"2d\" builtin=\"{builtin}\" rgb1=\"{}\" rgb2=\"{} {} {}\" width=\"64\" height=\"64\"/>",
            rgba(self.colour_carcass, 1.0).rsplit_once(' ').unwrap().0,
            c2[0],
            c2[1],
            c2[2]
        )
        .unwrap();
        writeln!(
            assets,
            "<material name=\"mat_carcass\" texture=\"tex_carcass\" texrepeat=\"3 3\" texuniform=\"true\"/>"
        )
        .unwrap();
        let p = self.pose();
        let q = p.rotation.quaternion();
        let world = format!("contype=\"{WORLD_CONTYPE}\" conaffinity=\"{WORLD_CONAFFINITY}\" condim=\"3\"");
        let (w, h, d) = (self.width, self.height, self.depth);
        let mut s = String::new();
        writeln!(
            s,
            "<body name=\"object\" pos=\"{} {} {}\" quat=\"{} {} {} {}\">",
            f(p.translation.x),
            f(p.translation.y),
            f(p.translation.z),
            f(q.w),
            f(q.i),
            f(q.j),
            f(q.k)
        )
        .unwrap();
        // Carcass: sides, top, bottom and back around the opening, and a plinth to the floor.
        let mut boxes: Vec<([f64; 3], [f64; 3])> = vec![
            ([-d / 2.0, -(w / 2.0 + WALL / 2.0), 0.0], [d / 2.0, WALL / 2.0, h / 2.0 + WALL]),
            ([-d / 2.0, w / 2.0 + WALL / 2.0, 0.0], [d / 2.0, WALL / 2.0, h / 2.0 + WALL]),
            ([-d / 2.0, 0.0, h / 2.0 + WALL / 2.0], [d / 2.0, w / 2.0, WALL / 2.0]),
            ([-d / 2.0, 0.0, -(h / 2.0 + WALL / 2.0)], [d / 2.0, w / 2.0, WALL / 2.0]),
            ([-d - WALL / 2.0, 0.0, 0.0], [WALL / 2.0, w / 2.0 + WALL, h / 2.0 + WALL]),
        ];
        let plinth_top = self.front[2] - h / 2.0 - WALL;
        if plinth_top > 0.01 {
            boxes.push((
                [-d / 2.0, 0.0, -h / 2.0 - WALL - plinth_top / 2.0],
                [d / 2.0 - 0.02, w / 2.0, plinth_top / 2.0],
            ));
        }
        for (i, (c, hs)) in boxes.iter().enumerate() {
            s.push_str(&box_geom(&format!("carcass{i}"), c, hs, &format!("material=\"mat_carcass\" {world}")));
        }
        s.push_str(&self.part(&world));
        s.push_str("</body>\n");
        (s, assets)
    }

    /// The moving part's body: its joint, its panel and its handle. The part frame has
    /// x out of the panel's face; the site `part_front` marks the face's centre.
    fn part(&self, world: &str) -> String {
        let (w, h, d) = (self.width, self.height, self.depth);
        let mut s = String::new();
        let (pos, joint, panel_at) = match self.category {
            Category::Door | Category::Fridge => {
                // Hinge on a vertical edge; opening swings the free edge out (+x).
                let y = self.hinge_side * w / 2.0;
                let axis = self.hinge_side;
                ([0.0, y, 0.0], format!("type=\"hinge\" axis=\"0 0 {axis}\" pos=\"0 0 0\""), [PANEL / 2.0, -y, 0.0])
            }
            Category::Oven => (
                [0.0, 0.0, -h / 2.0],
                "type=\"hinge\" axis=\"0 1 0\" pos=\"0 0 0\"".to_string(),
                [PANEL / 2.0, 0.0, h / 2.0],
            ),
            Category::Drawer => {
                ([0.0, 0.0, 0.0], "type=\"slide\" axis=\"1 0 0\" pos=\"0 0 0\"".to_string(), [PANEL / 2.0, 0.0, 0.0])
            }
        };
        writeln!(s, "<body name=\"part\" pos=\"{} {} {}\">", f(pos[0]), f(pos[1]), f(pos[2])).unwrap();
        writeln!(
            s,
            "<joint name=\"part_joint\" {joint} range=\"0 {}\" limited=\"true\" damping=\"{}\" frictionloss=\"{}\" stiffness=\"{}\" springref=\"0\" armature=\"0.01\"/>",
            f(self.range),
            f(self.damping),
            f(self.frictionloss),
            f(self.stiffness)
        )
        .unwrap();
        let part_rgba = rgba(self.colour_part, 1.0);
        let (px, py, pz) = (panel_at[0], panel_at[1], panel_at[2]);
        let inset = 0.002; // the panel sits inside the opening with a small gap
        writeln!(
            s,
            "<geom name=\"panel\" type=\"box\" pos=\"{} {} {}\" size=\"{} {} {}\" rgba=\"{part_rgba}\" density=\"500\" {world}/>",
            f(px),
            f(py),
            f(pz),
            f(PANEL / 2.0),
            f(w / 2.0 - inset),
            f(h / 2.0 - inset)
        )
        .unwrap();
        if self.category == Category::Drawer {
            s.push_str(&drawer_box(w, h, d, &part_rgba, world));
        }
        writeln!(
            s,
            "<site name=\"part_front\" pos=\"{} {} {}\" size=\"0.005\" rgba=\"0 0 0 0\"/>",
            f(PANEL),
            f(py),
            f(pz)
        )
        .unwrap();
        if let Some(hd) = &self.handle {
            s.push_str(&handle_geoms(hd, py, pz, &rgba(self.colour_handle, 1.0), world));
        }
        s.push_str("</body>\n");
        s
    }
}
