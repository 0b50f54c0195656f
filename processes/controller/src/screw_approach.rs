//! Screw approaching, eqs. 16-23: 2 1/2 D visual servoing (Malis et al., ref. [15]).
//!
//! Features `s = (x_S, y_S, log Z_S, theta-u of c*Rc)` (eq. 16). The camera twist is `(v, w)` in
//! C, linear first, and theta-u is that of `c*Rc` (NOTES.md section 3).

use crate::damped::TaskJacobian;
use crate::se3::theta_u;
use crate::task::{theta_u_interaction, Task};
use nalgebra::{Matrix3, Matrix6, Rotation3, Vector3, Vector6};
use shared_types::robot::{jacobian_at, LinkFrames, Pose};

/// Screw-approach settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScrewApproachParams {
    /// `E_Z_S*` [m] (eq. 18): screw distance along the tool axis when SA ends, > 0.
    pub e_z_s_star: f64,
    /// Smallest screw depth `C_Z_S` [m] the task accepts; nearer or behind is an error.
    pub min_depth: f64,
}

impl Default for ScrewApproachParams {
    /// Ends 0.16 m from the screw (0.06 m beyond the default 0.10 m tool); placeholders.
    fn default() -> Self {
        Self {
            e_z_s_star: 0.16,
            min_depth: 0.02,
        }
    }
}

/// The screw is behind the camera or nearer than `min_depth`; its features are undefined.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("screw depth {depth} m in C is below {min_depth} m")]
pub struct ScrewTooNear {
    /// `C_Z_S` [m].
    pub depth: f64,
    /// The configured minimum [m].
    pub min_depth: f64,
}

/// `s = (x, y, log Z, theta-u)` of a point `C_X_S` [m] and a rotation `c*Rc`, eq. 16.
pub fn features(c_x_s: &Vector3<f64>, c_star_r_c: &Rotation3<f64>) -> Vector6<f64> {
    let tu = theta_u(c_star_r_c);
    Vector6::new(
        c_x_s.x / c_x_s.z,
        c_x_s.y / c_x_s.z,
        c_x_s.z.ln(),
        tu.x,
        tu.y,
        tu.z,
    )
}

/// `s* = (x*, y*, log Z*, 0)`, eq. 17, from `C_X_S* = C_T_E (0, 0, E_Z_S*)`, eqs. 18-19.
pub fn desired_features(e_z_s_star: f64, e_t_c: &Pose) -> Vector6<f64> {
    let c_x_s = e_t_c
        .inverse_transform_point(&Vector3::new(0.0, 0.0, e_z_s_star).into())
        .coords;
    features(&c_x_s, &Rotation3::identity())
}

/// `c*Rc = C*_R_B B_R_C` with `B_R_C* = B_R_E* E_R_C` (eq. 20, written with the current `B_R_C`).
pub fn camera_rotation_error(
    b_r_c: &Rotation3<f64>,
    b_r_e_star: &Rotation3<f64>,
    e_r_c: &Rotation3<f64>,
) -> Rotation3<f64> {
    (b_r_e_star * e_r_c).inverse() * b_r_c
}

/// Interaction matrix `L_s` of eq. 22 at point `(x, y)`, depth `Z` [m] and `theta-u`.
///
/// Rows: `L_x`, `L_y`, the log-depth row `[0 0 -1/Z -y x 0]`, and `[0 L_w]`; columns (v, w) in C.
pub fn interaction_matrix(x: f64, y: f64, z: f64, tu: &Vector3<f64>) -> Matrix6<f64> {
    let mut l = Matrix6::zeros();
    let l11 = Matrix3::new(
        -1.0 / z,
        0.0,
        x / z,
        0.0,
        -1.0 / z,
        y / z,
        0.0,
        0.0,
        -1.0 / z,
    );
    let l12 = Matrix3::new(
        x * y,
        -(1.0 + x * x),
        y,
        1.0 + y * y,
        -x * y,
        -x,
        -y,
        x,
        0.0,
    );
    l.fixed_view_mut::<3, 3>(0, 0).copy_from(&l11);
    l.fixed_view_mut::<3, 3>(0, 3).copy_from(&l12);
    l.fixed_view_mut::<3, 3>(3, 3)
        .copy_from(&theta_u_interaction(tu));
    l
}

/// `J = L_s cV_B dP_C/dq`, eq. 21, with `dP_C/dq` the camera-origin Jacobian in base axes and
/// `cV_B = blkdiag(C_R_B, C_R_B)` (no skew term: the velocity is already that of C's origin).
pub fn task_jacobian(
    l: &Matrix6<f64>,
    c_r_b: &Matrix3<f64>,
    camera_jacobian: &TaskJacobian,
) -> TaskJacobian {
    let mut in_c = *camera_jacobian;
    in_c.fixed_rows_mut::<3>(0)
        .copy_from(&(c_r_b * camera_jacobian.fixed_rows::<3>(0)));
    in_c.fixed_rows_mut::<3>(3)
        .copy_from(&(c_r_b * camera_jacobian.fixed_rows::<3>(3)));
    l * in_c
}

/// The SA task (eqs. 16-23) for a screw at `B_X_S` [m], seen from the camera `E_T_C`.
pub fn screw_approach_task(
    frames: &LinkFrames,
    b_x_s: &Vector3<f64>,
    params: &ScrewApproachParams,
    b_r_e_star: &Rotation3<f64>,
    e_t_c: &Pose,
) -> Result<Task, ScrewTooNear> {
    let b_t_c = frames.flange() * e_t_c;
    let c_x_s = b_t_c.inverse_transform_point(&(*b_x_s).into()).coords;
    // Also rejects a NaN depth.
    if c_x_s.z.is_nan() || c_x_s.z < params.min_depth {
        return Err(ScrewTooNear {
            depth: c_x_s.z,
            min_depth: params.min_depth,
        });
    }
    let c_star_r_c = camera_rotation_error(&b_t_c.rotation, b_r_e_star, &e_t_c.rotation);
    let s = features(&c_x_s, &c_star_r_c);
    let tu = s.fixed_rows::<3>(3).into_owned();
    let l = interaction_matrix(s[0], s[1], c_x_s.z, &tu);
    let j_c = jacobian_at(frames, &e_t_c.translation.vector);
    let jacobian = task_jacobian(&l, &b_t_c.rotation.matrix().transpose(), &j_c);
    Ok(Task {
        error: s - desired_features(params.e_z_s_star, e_t_c),
        jacobian,
    })
}
