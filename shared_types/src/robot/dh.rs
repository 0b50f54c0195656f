//! Standard DH forward kinematics of the LWR IV (NOTES.md section 2).
//!
//! Link i: `i-1_T_i = Rz(q_i) Tz(d_i) Rx(alpha_i)` (a_i = 0, no joint offsets). The alphas are
//! multiples of pi/2, so their cosines and sines are stored exactly and each step is two column
//! combinations instead of a 3x3 product.

use super::{JointVector, Pose, JOINTS};
use nalgebra::{Matrix3, Rotation3, Translation3, Vector3};

/// DH offsets d_i [m], joints 1..7.
pub const DH_D: [f64; JOINTS] = [0.3105, 0.0, 0.40, 0.0, 0.39, 0.0, 0.078];

/// DH twists alpha_i [rad], joints 1..7.
pub const DH_ALPHA: [f64; JOINTS] = [
    core::f64::consts::FRAC_PI_2,
    -core::f64::consts::FRAC_PI_2,
    -core::f64::consts::FRAC_PI_2,
    core::f64::consts::FRAC_PI_2,
    core::f64::consts::FRAC_PI_2,
    -core::f64::consts::FRAC_PI_2,
    0.0,
];

/// (cos alpha_i, sin alpha_i), exact.
const ALPHA_CS: [(f64, f64); JOINTS] = [
    (0.0, 1.0),
    (0.0, -1.0),
    (0.0, -1.0),
    (0.0, 1.0),
    (0.0, 1.0),
    (0.0, -1.0),
    (1.0, 0.0),
];

/// The link frames `B_T_1 .. B_T_7` of one configuration; `B_T_7` is the flange E.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkFrames {
    /// Rotations `B_R_i`, i = 1..7 (index i-1).
    pub rotations: [Matrix3<f64>; JOINTS],
    /// Origins `B_X_i` [m], i = 1..7 (index i-1).
    pub origins: [Vector3<f64>; JOINTS],
}

impl LinkFrames {
    /// `B_T_i` for i in 1..=7.
    pub fn frame(&self, i: usize) -> Pose {
        let r = Rotation3::from_matrix_unchecked(self.rotations[i - 1]);
        Pose::from_parts(Translation3::from(self.origins[i - 1]), r)
    }

    /// The flange pose `B_T_E = B_T_7`.
    pub fn flange(&self) -> Pose {
        self.frame(JOINTS)
    }

    /// Axis of joint i (1..=7) in base axes: z of frame i-1.
    pub fn joint_axis(&self, i: usize) -> Vector3<f64> {
        if i == 1 {
            Vector3::z()
        } else {
            self.rotations[i - 2].column(2).into_owned()
        }
    }

    /// A point on the axis of joint i (1..=7): the origin of frame i-1 [m].
    pub fn joint_origin(&self, i: usize) -> Vector3<f64> {
        if i == 1 {
            Vector3::zeros()
        } else {
            self.origins[i - 2]
        }
    }
}

/// Forward kinematics: every link frame at `q` [rad]. Allocation-free.
pub fn link_frames(q: &JointVector) -> LinkFrames {
    let mut rotations = [Matrix3::identity(); JOINTS];
    let mut origins = [Vector3::zeros(); JOINTS];
    let mut r = Matrix3::identity();
    let mut p = Vector3::zeros();
    for i in 0..JOINTS {
        p += r.column(2) * DH_D[i];
        r = next_rotation(&r, q[i], ALPHA_CS[i]);
        rotations[i] = r;
        origins[i] = p;
    }
    LinkFrames { rotations, origins }
}

/// `B_R_i = B_R_{i-1} Rz(q) Rx(alpha)`, written as column combinations.
fn next_rotation(r: &Matrix3<f64>, q: f64, (ca, sa): (f64, f64)) -> Matrix3<f64> {
    let (s, c) = q.sin_cos();
    let (r0, r1, r2) = (r.column(0), r.column(1), r.column(2));
    let x = r0 * c + r1 * s;
    let y_in_plane = r1 * c - r0 * s;
    let y = y_in_plane * ca + r2 * sa;
    let z = r2 * ca - y_in_plane * sa;
    Matrix3::from_columns(&[x, y, z])
}
