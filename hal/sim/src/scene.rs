//! The whole MJCF world of one episode: the Panda, one generated object, a floor and a
//! back wall with random textures, and random lights (the paper's domain
//! randomisation: colours, textures, lighting and light positions).

use crate::objects::{Category, ObjectSpec, Primitive};
use crate::panda;
use crate::xml::f;
use imagemanip_hal::camera::HandEye;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};
use std::fmt::Write;

/// The seeded generator of every episode: one seed fixes the world.
pub type Rng = rand::rngs::Xoshiro256PlusPlus;

#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct Light {
    pub pos: [f64; 3],
    pub diffuse: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SceneSpec {
    pub task: Primitive,
    pub seed: u64,
    pub object: ObjectSpec,
    pub lights: Vec<Light>,
    pub ambient: f64,
    pub floor: [f64; 3],
    pub wall: [f64; 3],
    /// Rendered image size (square).
    pub image: u32,
}

impl SceneSpec {
    pub fn generate(category: Category, task: Primitive, seed: u64, image: u32) -> Self {
        // Mix the category and task into the seed: seed N of two categories differ. The
        // task's term is fixed by value (push 1, pull 2), so that a seed keeps its scene.
        let task_term: u64 = match task {
            Primitive::Push => 1,
            Primitive::Pull => 2,
        };
        let salt =
            (category as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ task_term.wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
        let mut rng = Rng::seed_from_u64(seed ^ salt);
        let object = ObjectSpec::generate(category, task, &mut rng);
        let n = rng.random_range(1..=3);
        let lights = (0..n)
            .map(|_| Light {
                pos: [rng.random_range(-0.5..1.2), rng.random_range(-1.2..1.2), rng.random_range(1.2..2.5)],
                diffuse: rng.random_range(0.25..0.7),
            })
            .collect();
        let grey = |rng: &mut Rng, lo: f64, hi: f64| {
            let g = rng.random_range(lo..hi);
            [g + rng.random_range(-0.05..0.05), g, g + rng.random_range(-0.05..0.05)]
        };
        Self {
            task,
            seed,
            object,
            lights,
            ambient: rng.random_range(0.15..0.4),
            floor: grey(&mut rng, 0.2, 0.6),
            wall: grey(&mut rng, 0.4, 0.9),
            image,
        }
    }

    pub fn mjcf(&self, hand_eye: &HandEye) -> String {
        let (object, object_assets) = self.object.mjcf();
        let mut s = String::new();
        let size = self.image;
        writeln!(s, "<mujoco model=\"imagemanip-{}-{}-{}\">", self.object.category.name(), self.task.name(), self.seed)
            .unwrap();
        s.push_str("<compiler angle=\"radian\" autolimits=\"true\"/>\n");
        s.push_str(
            "<option timestep=\"0.001\" integrator=\"implicitfast\" cone=\"elliptic\" gravity=\"0 0 -9.81\"/>\n",
        );
        // Contacts with a stiffness in N/m rather than a time constant: MuJoCo's default
        // scales stiffness with the effective mass, and a light finger would sink
        // centimetres into a handle under a 10 N squeeze.
        s.push_str("<default><geom solref=\"-30000 -300\"/></default>\n");
        // A fixed extent fixes the depth clip planes: 0.02 m to 10 m.
        s.push_str("<statistic extent=\"2\" center=\"0.5 0 0.5\"/>\n");
        writeln!(
            s,
            "<visual><global offwidth=\"{size}\" offheight=\"{size}\"/><quality shadowsize=\"0\" offsamples=\"0\"/>\
             <map znear=\"0.01\" zfar=\"5\"/><headlight ambient=\"{a} {a} {a}\" diffuse=\"0.2 0.2 0.2\" specular=\"0 0 0\"/></visual>",
            a = f(self.ambient)
        )
        .unwrap();
        s.push_str("<asset>\n");
        writeln!(
            s,
            "<texture name=\"tex_floor\" type=\"2d\" builtin=\"checker\" rgb1=\"{} {} {}\" rgb2=\"{} {} {}\" width=\"128\" height=\"128\"/>",
            self.floor[0],
            self.floor[1],
            self.floor[2],
            self.floor[0] * 0.8,
            self.floor[1] * 0.8,
            self.floor[2] * 0.8
        )
        .unwrap();
        s.push_str("<material name=\"mat_floor\" texture=\"tex_floor\" texrepeat=\"8 8\"/>\n");
        writeln!(
            s,
            "<texture name=\"tex_wall\" type=\"2d\" builtin=\"gradient\" rgb1=\"{} {} {}\" rgb2=\"{} {} {}\" width=\"64\" height=\"64\"/>",
            self.wall[0],
            self.wall[1],
            self.wall[2],
            self.wall[0] * 0.7,
            self.wall[1] * 0.7,
            self.wall[2] * 0.7
        )
        .unwrap();
        s.push_str("<material name=\"mat_wall\" texture=\"tex_wall\"/>\n");
        s.push_str(&object_assets);
        s.push_str("</asset>\n<worldbody>\n");
        let world = format!("contype=\"{}\" conaffinity=\"{}\"", panda::WORLD_CONTYPE, panda::WORLD_CONAFFINITY);
        writeln!(s, "<geom name=\"floor\" type=\"plane\" size=\"3 3 0.1\" material=\"mat_floor\" {world}/>").unwrap();
        writeln!(
            s,
            "<geom name=\"wall\" type=\"box\" pos=\"1.6 0 1.2\" size=\"0.02 3 1.2\" material=\"mat_wall\" {world}/>"
        )
        .unwrap();
        for (i, l) in self.lights.iter().enumerate() {
            writeln!(
                s,
                "<light name=\"light{i}\" pos=\"{} {} {}\" dir=\"{} {} -1\" diffuse=\"{d} {d} {d}\" specular=\"0.1 0.1 0.1\" castshadow=\"false\"/>",
                f(l.pos[0]),
                f(l.pos[1]),
                f(l.pos[2]),
                f((0.7 - l.pos[0]) / l.pos[2]),
                f(-l.pos[1] / l.pos[2]),
                d = f(l.diffuse)
            )
            .unwrap();
        }
        s.push_str(&panda::arm_body(hand_eye));
        s.push_str(&object);
        s.push_str("</worldbody>\n<actuator>\n");
        s.push_str(&panda::actuators());
        s.push_str("</actuator>\n</mujoco>\n");
        s
    }
}
