//! An independent forward kinematics of the Panda for tests: Craig's modified-DH
//! matrices multiplied as plain row-major arrays, from the numbers of
//! `../shared/anchors.md` typed in again, sharing no code with `imagemanip-hal`.
//! Included by path from the tests that need it.

#![allow(dead_code)]

const DH: [(f64, f64, f64); 7] = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.316, std::f64::consts::FRAC_PI_2),
    (0.0825, 0.0, std::f64::consts::FRAC_PI_2),
    (-0.0825, 0.384, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.0, std::f64::consts::FRAC_PI_2),
    (0.088, 0.0, std::f64::consts::FRAC_PI_2),
];

/// Which frame: the flange, or the TCP with the Franka Hand (Rz(-pi/4), z 0.1034).
#[derive(Clone, Copy)]
pub enum Tip {
    Flange,
    Tcp,
}

/// Row-major 4x4 products straight from the DH formula, sharing nothing with the model.
pub fn independent_fk_to(q: &[f64; 7], tip: Tip) -> [[f64; 4]; 4] {
    fn mul(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
        let mut o = [[0.0; 4]; 4];
        for i in 0..4 {
            for j in 0..4 {
                o[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
            }
        }
        o
    }
    // Craig: [[ct, -st, 0, a], [st ca, ct ca, -sa, -sa d], [st sa, ct sa, ca, ca d], [0,0,0,1]]
    let craig = |a: f64, d: f64, al: f64, th: f64| {
        let (ct, st, ca, sa) = (th.cos(), th.sin(), al.cos(), al.sin());
        [[ct, -st, 0.0, a], [st * ca, ct * ca, -sa, -sa * d], [st * sa, ct * sa, ca, ca * d], [0.0, 0.0, 0.0, 1.0]]
    };
    let mut t = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
    for (i, &(a, d, alpha)) in DH.iter().enumerate() {
        t = mul(&t, &craig(a, d, alpha, q[i]));
    }
    t = mul(&t, &craig(0.0, 0.107, 0.0, 0.0));
    if let Tip::Tcp = tip {
        t = mul(&t, &craig(0.0, 0.1034, 0.0, -std::f64::consts::FRAC_PI_4));
    }
    t
}

/// The TCP pose.
pub fn independent_fk(q: &[f64; 7]) -> [[f64; 4]; 4] {
    independent_fk_to(q, Tip::Tcp)
}
