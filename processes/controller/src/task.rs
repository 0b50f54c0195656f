//! A task of eq. 4: the error `e = s - s*` and its Jacobian `J = de/dq` at one configuration.

use crate::damped::TaskJacobian;
use crate::se3::{alpha_over_theta2, pose_error, skew};
use nalgebra::{Matrix3, Vector3, Vector6};
use shared_types::robot::{jacobian_at, LinkFrames, Pose};

/// The error and Jacobian of one task (k = 6) at one configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Task {
    /// `e = s - s*` (eq. 6), units per task.
    pub error: Vector6<f64>,
    /// `J = de/dq` (eq. 5).
    pub jacobian: TaskJacobian,
}

/// `L_w(theta u) = I + (theta/2)[u]x + alpha(theta)[u]x^2` (NOTES.md section 3): maps the body
/// angular velocity of x to the rate of theta-u of `x*_R_x` (eq. 22, block L_22).
pub fn theta_u_interaction(tu: &Vector3<f64>) -> Matrix3<f64> {
    let k = skew(tu);
    Matrix3::identity() + k * 0.5 + k * k * alpha_over_theta2(tu.norm())
}

/// Flange pose task of eqs. 10, 15 (HA) and 24, 27 (CT): `s = B_P_E`, `s* = B_P_E*`.
///
/// The error is [`pose_error`]: `(B_X_E - B_X_E*, theta-u of E*_R_E)`. Its Jacobian is the
/// geometric one with the angular rows taken to E axes and through `L_w`, so `e_dot = J q_dot`
/// holds exactly and eq. 7 follows.
pub fn pose_task(frames: &LinkFrames, desired: &Pose) -> Task {
    let error = pose_error(&frames.flange(), desired);
    let geometric = jacobian_at(frames, &Vector3::zeros());
    let e_r_b = frames.rotations[6].transpose();
    let tu = error.fixed_rows::<3>(3).into_owned();
    let mut jacobian = geometric;
    let angular = theta_u_interaction(&tu) * e_r_b * geometric.fixed_rows::<3>(3);
    jacobian.fixed_rows_mut::<3>(3).copy_from(&angular);
    Task { error, jacobian }
}
