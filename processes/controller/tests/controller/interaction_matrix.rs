//! The interaction matrix of eq. 22 and the task Jacobians against finite differences.
//!
//! Central differences with step H: truncation H^2/6 max|f'''| plus rounding eps |f| / H. With
//! depths Z >= 0.2 m and |x|, |y| <= 0.5 the features' third derivatives stay below
//! 6 |X| / Z^4 ~ 2e3, so the error is below 1e-9 at H = 1e-6: the 1e-6 tolerance has margin.

use crate::common::*;
use cell_controller::screw_approach::{
    features, interaction_matrix, screw_approach_task, ScrewApproachParams,
};
use cell_controller::se3::{exp, rotation_from_theta_u, theta_u};
use cell_controller::task::pose_task;
use nalgebra::{Matrix6, Rotation3, Vector3, Vector6};
use proptest::prelude::*;
use shared_types::robot::{link_frames, JointVector, Pose};

const H: f64 = 1e-6;
const TOL: f64 = 1e-6;

/// s of a screw fixed at `b_x_s` seen from camera pose `b_t_c`, desired camera rotation `b_r_cs`.
fn features_at(b_t_c: &Pose, b_x_s: &Vector3<f64>, b_r_cs: &Rotation3<f64>) -> Vector6<f64> {
    let c_x_s = b_t_c.inverse_transform_point(&(*b_x_s).into()).coords;
    features(&c_x_s, &(b_r_cs.inverse() * b_t_c.rotation))
}

fn scene() -> impl Strategy<Value = (Vector3<f64>, Vector3<f64>)> {
    (
        -0.5..0.5f64,
        -0.5..0.5f64,
        0.2..1.5f64,
        proptest::array::uniform3(-1.0..1.0f64),
        0.0..2.5f64,
    )
        .prop_map(|(x, y, z, axis, theta)| {
            let axis = Vector3::from(axis);
            let axis = if axis.norm() < 1e-3 {
                Vector3::z()
            } else {
                axis.normalize()
            };
            (Vector3::new(x * z, y * z, z), axis * theta)
        })
}

proptest! {
    #[test]
    fn every_block_equals_finite_differences((c_x_s, tu) in scene(), pose in camera_mount()) {
        // World = B; the camera sits at `pose`, the desired camera rotation makes c*Rc = R(tu).
        let b_x_s = pose.transform_point(&c_x_s.into()).coords;
        let b_r_cs = pose.rotation * rotation_from_theta_u(&tu).inverse();
        let s = features_at(&pose, &b_x_s, &b_r_cs);
        prop_assert!((s.fixed_rows::<3>(3) - tu).norm() < 1e-12);
        let mut fd = Matrix6::zeros();
        for k in 0..6 {
            let plus = features_at(&(pose * exp(&(basis6(k) * H))), &b_x_s, &b_r_cs);
            let minus = features_at(&(pose * exp(&(basis6(k) * -H))), &b_x_s, &b_r_cs);
            fd.set_column(k, &((plus - minus) / (2.0 * H)));
        }
        let l = interaction_matrix(s[0], s[1], c_x_s.z, &theta_u(&rotation_from_theta_u(&tu)));
        let blocks = [("L11", 0, 0), ("L12", 0, 3), ("0", 3, 0), ("L22", 3, 3)];
        for (name, r, c) in blocks {
            let err = (l.fixed_view::<3, 3>(r, c) - fd.fixed_view::<3, 3>(r, c)).amax();
            prop_assert!(err < TOL, "{}: {} vs {}", name, l.fixed_view::<3, 3>(r, c), fd.fixed_view::<3, 3>(r, c));
        }
    }

    #[test]
    fn screw_task_jacobian_equals_finite_differences(q in joint_vector(), mount in camera_mount(), (c_x_s, _) in scene()) {
        let robot = robot_with_camera(mount);
        let b_x_s = robot.camera_pose(&q).transform_point(&c_x_s.into()).coords;
        let b_r_e_star = rotation_from_theta_u(&Vector3::new(0.3, -1.0, 0.2));
        let params = ScrewApproachParams::default();
        let task = |q: &JointVector| screw_approach_task(&link_frames(q), &b_x_s, &params, &b_r_e_star, &robot.e_t_c).unwrap();
        let fd = finite_differences(&q, |q| task(q).error);
        let j = task(&q).jacobian;
        prop_assert!((j - fd).amax() < TOL, "{}", j - fd);
    }

    #[test]
    fn pose_task_jacobian_equals_finite_differences(q in joint_vector(), dq in proptest::array::uniform7(-0.5..0.5f64)) {
        let desired = link_frames(&(q + JointVector::from(dq))).flange();
        let fd = finite_differences(&q, |q| pose_task(&link_frames(q), &desired).error);
        let j = pose_task(&link_frames(&q), &desired).jacobian;
        prop_assert!((j - fd).amax() < TOL, "{}", j - fd);
    }
}

fn finite_differences(
    q: &JointVector,
    e: impl Fn(&JointVector) -> Vector6<f64>,
) -> nalgebra::SMatrix<f64, 6, 7> {
    let mut fd = nalgebra::SMatrix::<f64, 6, 7>::zeros();
    for i in 0..7 {
        let mut dq = JointVector::zeros();
        dq[i] = H;
        fd.set_column(i, &((e(&(q + dq)) - e(&(q - dq))) / (2.0 * H)));
    }
    fd
}
