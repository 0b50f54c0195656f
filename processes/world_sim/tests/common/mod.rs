//! Shared helpers: the shipped files, and a numeric IK built from the controller's own laws.
#![allow(dead_code)]

use nalgebra::{Matrix3, Matrix6, Rotation3, Translation3, Vector3, Vector6};
use shared_types::config::CellConfig;
use shared_types::robot::{jacobian_at, link_frames, JointLimits, JointVector, Pose};
use shared_types::scenario::Scenario;
use std::path::{Path, PathBuf};

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The shipped cell config.
pub fn cell() -> CellConfig {
    cell_runtime::config::load(&workspace().join("deploy/config/cell.toml")).unwrap()
}

/// Every shipped scenario, by file name.
pub fn scenarios() -> Vec<(String, Scenario)> {
    let dir = workspace().join("deploy/scenarios");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    files
        .iter()
        .map(|p| {
            let s = cell_runtime::config::load::<Scenario>(p).unwrap_or_else(|e| panic!("{e}"));
            (p.file_name().unwrap().to_string_lossy().into_owned(), s)
        })
        .collect()
}

/// `B_R_E*` of eq. 3: the tool perpendicular to the flank, flange z along -Y_B, x_E up
/// (the same matrix as `cell_controller::hand_approach::flank_facing_rotation`).
pub fn flank_facing_rotation() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0))
}

/// The flange pose that puts the tool tip at `tip` with the flank-facing rotation of eq. 3.
pub fn flange_for_tip(tip: &Vector3<f64>, e_t_tool: &Pose) -> Pose {
    let tool = Pose::from_parts(
        Translation3::from(*tip),
        flank_facing_rotation() * e_t_tool.rotation,
    );
    tool * e_t_tool.inverse()
}

/// Numeric IK by damped least squares on the geometric flange Jacobian (rows (v, w) in base
/// axes), with the joint-limit gradient of eq. 28 in the null space, from `q0` until the flange
/// reaches `target`. Returns q and the final error norm (m and rad mixed).
pub fn ik(target: &Pose, q0: &JointVector) -> (JointVector, f64) {
    let limits = JointLimits::lwr4();
    let mut q = *q0;
    let mut err = f64::INFINITY;
    for _ in 0..5000 {
        let frames = link_frames(&q);
        let flange = frames.flange();
        let dp = target.translation.vector - flange.translation.vector;
        // Orientation error 1/2 sum_i r_i x r*_i (columns of the current and desired rotations).
        let (r, rd) = (flange.rotation.matrix(), target.rotation.matrix());
        let dr = (0..3).fold(Vector3::zeros(), |acc, i| {
            acc + r.column(i).cross(&rd.column(i)) * 0.5
        });
        let e = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
        err = e.norm();
        if err < 1e-11 {
            break;
        }
        let j = jacobian_at(&frames, &Vector3::zeros());
        let jjt = j * j.transpose() + Matrix6::identity() * 1e-12;
        let inv = j.transpose() * jjt.try_inverse().unwrap();
        let grad = JointVector::from_fn(|i, _| {
            (q[i] - (limits.q_min[i] + limits.q_max[i]) / 2.0)
                / (limits.q_max[i] - limits.q_min[i]).powi(2)
        });
        let null = grad - inv * (j * grad);
        let dq = inv * (e * 0.2) - null * 0.1;
        // Small steps keep the linearisation valid far from the target.
        q += dq * (0.05 / dq.norm()).min(1.0);
    }
    (q, err)
}

/// Smallest singular value of the flange Jacobian.
pub fn sigma_min(q: &JointVector) -> f64 {
    jacobian_at(&link_frames(q), &Vector3::zeros())
        .svd(false, false)
        .singular_values
        .min()
}

/// Smallest distance of any joint to its limit, as a fraction of the joint's range.
pub fn limit_margin(q: &JointVector) -> f64 {
    let l = JointLimits::lwr4();
    (0..7)
        .map(|i| (q[i] - l.q_min[i]).min(l.q_max[i] - q[i]) / (l.q_max[i] - l.q_min[i]))
        .fold(f64::INFINITY, f64::min)
}
