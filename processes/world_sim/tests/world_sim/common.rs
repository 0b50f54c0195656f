//! Shared helpers: the shipped files, and the robot model's IK for flange poses.
#![allow(dead_code)]

use shared_types::config::CellConfig;
use shared_types::robot::{JointVector, Lwr4, Pose, ReferencePoint};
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

/// The flange at `target`, from `q0`, through the robot model's IK: q and the error left
/// (m and rad summed; 0 when solved).
pub fn ik(target: &Pose, q0: &JointVector) -> (JointVector, f64) {
    match Lwr4::default().inverse_kinematics(target, ReferencePoint::Flange, q0) {
        Ok(q) => (q, 0.0),
        Err(e) => (*q0, e.position_m + e.rotation_rad),
    }
}
