//! Shared helpers: the shipped files, and the robot model's IK for flange poses.
#![allow(dead_code)]

use nalgebra::{Matrix3, Rotation3, Translation3, Vector3};
use shared_types::config::CellConfig;
use shared_types::robot::{
    jacobian_at, link_frames, JointLimits, JointVector, Lwr4, Pose, ReferencePoint,
};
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

/// The flange at `target`, from `q0`, through the robot model's IK: q and the error left
/// (m and rad summed; 0 when solved).
pub fn ik(target: &Pose, q0: &JointVector) -> (JointVector, f64) {
    match Lwr4::default().inverse_kinematics(target, ReferencePoint::Flange, q0) {
        Ok(q) => (q, 0.0),
        Err(e) => (*q0, e.position_m + e.rotation_rad),
    }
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
