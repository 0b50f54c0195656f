//! The typed cell configuration, `deploy/config/cell.toml`: calibration, tuning, budgets.
//!
//! Every section denies unknown keys, and [`CellConfig::check`] rejects values that parse but
//! make no sense (a NaN, a negative budget, a rotation that is not one). Errors name the key
//! as a dotted path, e.g. `calibration.camera_in_flange.rotation`. Loading from a file (and
//! naming the file) is `cell_runtime::config`'s job.

use crate::streams;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Tolerance of the orthonormality and determinant checks on rotations.
pub const ROTATION_TOLERANCE: f64 = 1e-6;

/// A configuration value that parses but is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key}: {problem}")]
pub struct ConfigError {
    /// Dotted path of the key, e.g. `streams."robot/state".staleness_budget_ms`.
    pub key: String,
    /// What is wrong with it.
    pub problem: String,
}

impl ConfigError {
    /// An error at `key`.
    pub fn new(key: impl Into<String>, problem: impl Into<String>) -> Self {
        ConfigError {
            key: key.into(),
            problem: problem.into(),
        }
    }
}

/// A file section that can check its values; `key` is the section's dotted path.
pub trait CheckConfig {
    /// Returns the first wrong value found.
    fn check(&self, key: &str) -> Result<(), ConfigError>;
}

/// Checks that `value` is finite and within `[min, max]`.
pub fn check_number(key: &str, value: f64, min: f64, max: f64) -> Result<(), ConfigError> {
    if !value.is_finite() {
        return Err(ConfigError::new(
            key,
            format!("{value} is not a finite number"),
        ));
    }
    if value < min || value > max {
        return Err(ConfigError::new(
            key,
            format!("{value} is outside [{min}, {max}]"),
        ));
    }
    Ok(())
}

fn join(key: &str, field: &str) -> String {
    if key.is_empty() {
        field.to_string()
    } else {
        format!("{key}.{field}")
    }
}

/// A rigid transform `a_T_b`: rotation rows and translation [m].
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PoseConfig {
    /// Translation [m].
    pub translation: [f64; 3],
    /// Rotation matrix, row by row; must be orthonormal with determinant +1.
    pub rotation: [[f64; 3]; 3],
}

impl PoseConfig {
    /// The transform as a robot-model pose. Only meaningful once [`CheckConfig::check`] passed.
    pub fn to_pose(&self) -> crate::robot::Pose {
        let r = &self.rotation;
        let m = nalgebra::Matrix3::new(
            r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
        );
        let t = nalgebra::Translation3::new(
            self.translation[0],
            self.translation[1],
            self.translation[2],
        );
        crate::robot::Pose::from_parts(t, nalgebra::Rotation3::from_matrix_unchecked(m))
    }

    /// The config form of a pose (rotation rows, translation).
    pub fn from_pose(pose: &crate::robot::Pose) -> PoseConfig {
        let m = pose.rotation.matrix();
        let t = pose.translation.vector;
        PoseConfig {
            translation: [t.x, t.y, t.z],
            rotation: core::array::from_fn(|i| [m[(i, 0)], m[(i, 1)], m[(i, 2)]]),
        }
    }
}

impl CheckConfig for PoseConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        let tkey = join(key, "translation");
        for (i, &t) in self.translation.iter().enumerate() {
            check_number(&format!("{tkey}[{i}]"), t, -10.0, 10.0)?;
        }
        check_rotation(&join(key, "rotation"), &self.rotation)
    }
}

/// Checks that `r` is a proper rotation: finite, R R^T = I and det R = +1.
pub fn check_rotation(key: &str, r: &[[f64; 3]; 3]) -> Result<(), ConfigError> {
    for (i, row) in r.iter().enumerate() {
        for (j, &v) in row.iter().enumerate() {
            check_number(
                &format!("{key}[{i}][{j}]"),
                v,
                -1.0 - ROTATION_TOLERANCE,
                1.0 + ROTATION_TOLERANCE,
            )?;
        }
    }
    let dot = |a: &[f64; 3], b: &[f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    for i in 0..3 {
        for j in 0..3 {
            let expected = if i == j { 1.0 } else { 0.0 };
            let got = dot(&r[i], &r[j]);
            if (got - expected).abs() > ROTATION_TOLERANCE {
                return Err(ConfigError::new(
                    key,
                    format!("not orthonormal: row {i} . row {j} = {got:.9}, expected {expected}"),
                ));
            }
        }
    }
    let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
        - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
        + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
    if (det - 1.0).abs() > ROTATION_TOLERANCE {
        return Err(ConfigError::new(
            key,
            format!("determinant is {det:.9}, a rotation has +1"),
        ));
    }
    Ok(())
}

mod bridge;
mod cell;
mod controller;
mod geometry;
mod launcher;
mod recorder;
mod sim;
mod supervisor;
mod vision;

pub use bridge::*;
pub use cell::*;
pub use controller::*;
pub use geometry::*;
pub use launcher::*;
pub use recorder::*;
pub use sim::*;
pub use supervisor::*;
pub use vision::*;

/// `[streams."name"]`: per-stream tuning of the table's defaults.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct StreamTuning {
    /// Staleness budget [ms], replacing the table's default.
    pub staleness_budget_ms: f64,
    /// Data-age budget [ms], replacing the table's default. Left out, it moves with the
    /// staleness budget: the tuned budget plus the table's margin between the two.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub data_age_budget_ms: Option<f64>,
}

/// The whole of `cell.toml`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CellConfig {
    /// `[cell]`.
    pub cell: CellSection,
    /// `[ipc]`.
    pub ipc: IpcConfig,
    /// `[streams."name"]`, keyed by stream name.
    #[serde(default)]
    pub streams: BTreeMap<String, StreamTuning>,
    /// `[camera]`.
    pub camera: CameraConfig,
    /// `[calibration]`.
    pub calibration: CalibrationConfig,
    /// `[flank]`.
    pub flank: FlankConfig,
    /// `[controller]`.
    pub controller: ControllerConfig,
    /// `[tightening]`.
    pub tightening: TighteningConfig,
    /// `[supervisor]`.
    pub supervisor: SupervisorConfig,
    /// `[launcher]`.
    pub launcher: LauncherConfig,
    /// `[vision]`.
    pub vision: VisionConfig,
    /// `[sim]`: the simulated clock and the modelled latencies of the simulated cell.
    #[serde(default)]
    pub sim: SimConfig,
    /// `[recorder]`: how `cell tap` keeps what it records.
    #[serde(default)]
    pub recorder: RecorderConfig,
    /// `[bridge]`: streams to and from other hosts over Zenoh (`cell-bridge`).
    #[serde(default)]
    pub bridge: BridgeConfig,
}

impl CellConfig {
    /// Whether the launcher's table runs a simulated robot (world_sim): a robot that takes
    /// the scenario.
    pub fn has_simulated_robot(&self) -> bool {
        self.launcher
            .processes
            .iter()
            .any(|p| p.role == ProcessRole::Robot && p.takes_scenario)
    }

    /// The clock this cell runs on when launched: `[sim] clock`, else simulated time exactly
    /// when there is a simulated robot. `sim` without one is an error naming `sim.clock`.
    pub fn clock(&self) -> Result<ClockKind, ConfigError> {
        match self.sim.clock {
            Some(ClockKind::Sim) if !self.has_simulated_robot() => Err(ConfigError::new(
                "sim.clock",
                "\"sim\" needs a simulated robot to own the clock: no [[launcher.process]] has role = \"robot\" and takes_scenario = true",
            )),
            Some(kind) => Ok(kind),
            None if self.has_simulated_robot() => Ok(ClockKind::Sim),
            None => Ok(ClockKind::Realtime),
        }
    }
}

impl CheckConfig for CellConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        self.ipc.check(&join(key, "ipc"))?;
        for (name, tuning) in &self.streams {
            let skey = join(key, &format!("streams.{name:?}"));
            let Some(spec) = streams::find(name) else {
                let known: Vec<&str> = streams::STREAMS.iter().map(|s| s.name).collect();
                return Err(ConfigError::new(
                    skey,
                    format!("no such stream; known: {}", known.join(", ")),
                ));
            };
            let period_ms = 1e3 / spec.rate_hz;
            let budget_key = join(&skey, "staleness_budget_ms");
            check_number(&budget_key, tuning.staleness_budget_ms, period_ms, 10_000.0)?;
            if let Some(age) = tuning.data_age_budget_ms {
                let age_key = join(&skey, "data_age_budget_ms");
                if !spec.carries_sensor_time {
                    return Err(ConfigError::new(
                        age_key,
                        "this stream's source time is its publish time; it has no data age",
                    ));
                }
                check_number(&age_key, age, tuning.staleness_budget_ms, 10_000.0)?;
            }
        }
        self.camera.check(&join(key, "camera"))?;
        self.calibration.check(&join(key, "calibration"))?;
        self.flank.check(&join(key, "flank"))?;
        self.controller.check(&join(key, "controller"))?;
        self.tightening.check(&join(key, "tightening"))?;
        self.supervisor.check(&join(key, "supervisor"))?;
        self.launcher.check(&join(key, "launcher"))?;
        self.vision.check(&join(key, "vision"))?;
        self.sim.check(&join(key, "sim"))?;
        self.recorder.check(&join(key, "recorder"))?;
        self.bridge.check(&join(key, "bridge"))?;
        let local: Vec<&str> = self
            .launcher
            .processes
            .iter()
            .map(|p| p.name.as_str())
            .collect();
        self.bridge.check_routes(&join(key, "bridge"), &local)?;
        self.clock().map(|_| ())
    }
}

impl CellConfig {
    /// The staleness budget of a stream [ns]: the config's tuning, else the table's default.
    pub fn staleness_budget_ns(&self, spec: &streams::StreamSpec) -> Option<u64> {
        match self.streams.get(spec.name) {
            Some(t) => Some((t.staleness_budget_ms * 1e6).round() as u64),
            None => spec.staleness_budget_ns(),
        }
    }

    /// The data-age budget of a stream [ns]: the config's, else the table's default moved by
    /// as much as the config moved the staleness budget. `None` for a stream without one.
    pub fn data_age_budget_ns(&self, spec: &streams::StreamSpec) -> Option<u64> {
        let table = spec.data_age_budget_ms?;
        let ms = match self.streams.get(spec.name) {
            Some(StreamTuning {
                data_age_budget_ms: Some(age),
                ..
            }) => *age,
            Some(t) => t.staleness_budget_ms + (table - spec.staleness_budget_ms.unwrap_or(0.0)),
            None => table,
        };
        Some((ms * 1e6).round() as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const IDENTITY: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

    #[test]
    fn rotations_must_be_proper() {
        assert!(check_rotation("r", &IDENTITY).is_ok());
        let c = 30f64.to_radians().cos();
        let s = 30f64.to_radians().sin();
        assert!(check_rotation("r", &[[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).is_ok());
        let skewed = [[1.0, 0.01, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let e = check_rotation("calibration.x.rotation", &skewed).unwrap_err();
        assert_eq!(e.key, "calibration.x.rotation");
        assert!(e.problem.contains("orthonormal"), "{e}");
        let mirror = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]];
        assert!(check_rotation("r", &mirror)
            .unwrap_err()
            .problem
            .contains("determinant"));
        let nan = [[f64::NAN, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert_eq!(check_rotation("r", &nan).unwrap_err().key, "r[0][0]");
    }

    #[test]
    fn poses_round_trip_through_the_config_form() {
        let c = 0.3f64.cos();
        let s = 0.3f64.sin();
        let p = PoseConfig {
            translation: [0.1, -0.2, 0.3],
            rotation: [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]],
        };
        let pose = p.to_pose();
        let moved = pose.transform_point(&nalgebra::Point3::new(1.0, 0.0, 0.0));
        assert!((moved.x - (0.1 + c)).abs() < 1e-12 && (moved.z - (0.3 - s)).abs() < 1e-12);
        assert_eq!(PoseConfig::from_pose(&pose), p);
    }

    #[test]
    fn bridge_routes_that_cannot_work_name_the_route() {
        let route = |stream: &str, direction| BridgeRoute {
            stream: stream.into(),
            direction,
            key: None,
        };
        let bridge = |routes| BridgeConfig {
            routes,
            ..Default::default()
        };
        let kinect_pc = ["kinect"];
        let ok = bridge(vec![route("kinect/skeleton", BridgeDirection::Export)]);
        assert!(ok.check_routes("bridge", &kinect_pc).is_ok());
        assert_eq!(ok.routes[0].key_expr("c1"), "robotcell/c1/kinect/skeleton");
        let unknown = bridge(vec![route("kinect/skeletons", BridgeDirection::Import)]);
        let e = unknown.check_routes("bridge", &kinect_pc).unwrap_err();
        assert_eq!(e.key, "bridge.route[0].stream");
        // An export with no local publisher, an import of a stream published here.
        let e = ok.check_routes("bridge", &["camera"]).unwrap_err();
        assert!(
            e.key == "bridge.route[0]" && e.problem.contains("publisher, kinect"),
            "{e}"
        );
        let both = bridge(vec![route("kinect/skeleton", BridgeDirection::Import)]);
        let e = both.check_routes("bridge", &kinect_pc).unwrap_err();
        assert!(e.problem.contains("publishes it too"), "{e}");
        let mut twice = bridge(vec![route("kinect/skeleton", BridgeDirection::Import); 2]);
        assert!(twice
            .check_routes("bridge", &[])
            .unwrap_err()
            .problem
            .contains("already"));
        twice.routes.truncate(1);
        twice.routes[0].key = Some("robotcell/**".into());
        assert_eq!(
            twice.check_routes("bridge", &[]).unwrap_err().key,
            "bridge.route[0].key"
        );
        // Endpoints: TCP or TLS with a port.
        assert!(check_bridge_endpoint("l", BRIDGE_DEFAULT_LISTEN).is_ok());
        assert!(check_bridge_endpoint("l", "tls/cell.example:7447").is_ok());
        assert!(check_bridge_endpoint("l", "udp/127.0.0.1:7447").is_err());
        assert!(check_bridge_endpoint("l", "tcp/127.0.0.1").is_err());
    }

    #[test]
    fn numbers_name_their_key() {
        let e = check_number("controller.rate_hz", f64::INFINITY, 1.0, 2.0).unwrap_err();
        assert_eq!(
            e.to_string(),
            "controller.rate_hz: inf is not a finite number"
        );
        assert!(check_number("k", 3.0, 1.0, 2.0).is_err());
        assert!(check_number("k", 1.5, 1.0, 2.0).is_ok());
    }

    #[test]
    fn a_data_age_budget_is_the_configs_or_moves_with_the_tuned_staleness_budget() {
        let text = include_str!("../../../deploy/config/cell.toml");
        let mut config: CellConfig = toml::from_str(text).unwrap();
        let (skeleton, mode) = (streams::KINECT_SKELETON.spec, streams::SUPERVISOR_MODE.spec);
        let table = skeleton.data_age_budget_ns();
        assert_eq!(config.data_age_budget_ns(skeleton), table);
        assert_eq!(config.data_age_budget_ns(mode), None, "no sensor time");
        let tuned = |staleness_budget_ms, data_age_budget_ms| StreamTuning {
            staleness_budget_ms,
            data_age_budget_ms,
        };
        let margin_ms = skeleton.data_age_budget_ms.unwrap() - 200.0;
        config
            .streams
            .insert(skeleton.name.into(), tuned(100.0, None));
        let moved = ((100.0 + margin_ms) * 1e6) as u64;
        assert_eq!(config.data_age_budget_ns(skeleton), Some(moved));
        config
            .streams
            .insert(skeleton.name.into(), tuned(100.0, Some(150.0)));
        assert_eq!(config.data_age_budget_ns(skeleton), Some(150_000_000));
        assert!(config.check("").is_ok());
        config
            .streams
            .insert(skeleton.name.into(), tuned(100.0, Some(50.0)));
        let e = config.check("").unwrap_err();
        assert!(e.key.ends_with("data_age_budget_ms"), "{e}");
        config
            .streams
            .insert(mode.name.into(), tuned(100.0, Some(150.0)));
        config.streams.remove(skeleton.name);
        assert!(config
            .check("")
            .unwrap_err()
            .problem
            .contains("no data age"));
    }

    #[test]
    fn ipc_names_are_checked() {
        assert!(check_ipc_root("r", "/tmp/robotcell/").is_ok());
        assert!(check_ipc_root("r", "relative/").is_err());
        assert!(check_ipc_root("r", "/tmp/../etc/").is_err());
        assert!(check_ipc_prefix("p", "rc_test-1").is_ok());
        assert!(check_ipc_prefix("p", "").is_err());
        assert!(check_ipc_prefix("p", "a/b").is_err());
    }
}
