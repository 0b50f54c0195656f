//! Shared strategies and helpers for the controller's property tests.
#![allow(dead_code)]

use cell_controller::se3::rotation_from_theta_u;
use nalgebra::{Translation3, Vector3};
use proptest::prelude::*;
use shared_types::robot::{jacobian_at, link_frames, JointVector, Lwr4, Pose};

/// Configurations within 60 % of every joint range, the elbow (q4) bent by at least 0.4 rad,
/// so that the random draws sit away from joint limits and from the stretched-arm singularity.
pub fn joint_vector() -> impl Strategy<Value = JointVector> {
    let l = Lwr4::default().limits;
    (
        proptest::array::uniform7(-0.6..0.6f64),
        prop_oneof![Just(-1.0), Just(1.0)],
        0.4..1.6f64,
    )
        .prop_map(move |(u, sign, elbow)| {
            let mut q = JointVector::from_fn(|i, _| u[i] * l.q_max[i]);
            q[3] = sign * elbow;
            q
        })
}

/// A camera mount with a non-trivial rotation, to catch frame mix-ups that identity hides.
pub fn camera_mount() -> impl Strategy<Value = Pose> {
    (
        proptest::array::uniform3(-0.08..0.08f64),
        proptest::array::uniform3(-0.3..0.3f64),
    )
        .prop_map(|(t, r)| {
            Pose::from_parts(
                Translation3::from(Vector3::from(t)),
                rotation_from_theta_u(&Vector3::from(r)),
            )
        })
}

/// The robot with a given camera mount.
pub fn robot_with_camera(e_t_c: Pose) -> Lwr4 {
    Lwr4 {
        e_t_c,
        ..Lwr4::default()
    }
}

/// Smallest singular value of the flange's geometric Jacobian.
pub fn sigma_min(q: &JointVector) -> f64 {
    jacobian_at(&link_frames(q), &Vector3::zeros())
        .svd(false, false)
        .singular_values
        .min()
}

/// A unit vector of the 6-dimensional basis.
pub fn basis6(k: usize) -> nalgebra::Vector6<f64> {
    nalgebra::Vector6::from_fn(|i, _| if i == k { 1.0 } else { 0.0 })
}
