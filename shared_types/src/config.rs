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

/// `[cell]`: which cell this is.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CellSection {
    /// A name for logs and recordings.
    pub name: String,
}

/// `[ipc]`: where this cell's iceoryx2 state lives. The command line and the environment
/// (`ROBOTCELL_IOX_ROOT`, `ROBOTCELL_IOX_PREFIX`) override it.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct IpcConfig {
    /// Absolute directory of the iceoryx2 root (node and service files).
    pub root_path: String,
    /// Prefix of every shared-memory file, so two cells on one machine never collide.
    pub prefix: String,
}

/// Longest iceoryx2 prefix we accept (it becomes part of file names in /dev/shm).
pub const MAX_PREFIX_LEN: usize = 32;

impl CheckConfig for IpcConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        check_ipc_root(&join(key, "root_path"), &self.root_path)?;
        check_ipc_prefix(&join(key, "prefix"), &self.prefix)
    }
}

/// Checks an iceoryx2 root path: absolute, no `..`, at most 200 bytes.
pub fn check_ipc_root(key: &str, root: &str) -> Result<(), ConfigError> {
    if !root.starts_with('/') || root.split('/').any(|c| c == "..") || root.len() > 200 {
        return Err(ConfigError::new(
            key,
            format!("{root:?} must be an absolute path without '..'"),
        ));
    }
    Ok(())
}

/// Checks an iceoryx2 prefix: 1 to 32 of `[A-Za-z0-9_-]`.
pub fn check_ipc_prefix(key: &str, prefix: &str) -> Result<(), ConfigError> {
    let ok = (1..=MAX_PREFIX_LEN).contains(&prefix.len())
        && prefix
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if !ok {
        return Err(ConfigError::new(
            key,
            format!("{prefix:?} must be 1 to 32 of [A-Za-z0-9_-]"),
        ));
    }
    Ok(())
}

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

/// `[camera]`: the pinhole intrinsics the perception processes assume (coarse, like E_T_C).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Focal length along x [px].
    pub fx: f64,
    /// Focal length along y [px].
    pub fy: f64,
    /// Principal point x [px].
    pub cx: f64,
    /// Principal point y [px].
    pub cy: f64,
}

impl CameraConfig {
    /// Nearest depth in C at which a point counts as visible [m].
    pub const NEAR_PLANE_M: f64 = 0.005;

    /// Projects `C_X` [m] to the image [px] (pinhole); `None` behind the near plane.
    pub fn project(&self, c_x: &nalgebra::Vector3<f64>) -> Option<nalgebra::Vector2<f64>> {
        (c_x.z >= Self::NEAR_PLANE_M).then(|| {
            nalgebra::Vector2::new(
                self.fx * c_x.x / c_x.z + self.cx,
                self.fy * c_x.y / c_x.z + self.cy,
            )
        })
    }
}

impl CheckConfig for CameraConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        use crate::samples::{IMAGE_HEIGHT, IMAGE_WIDTH};
        check_number(&join(key, "fx"), self.fx, 1.0, 1e5)?;
        check_number(&join(key, "fy"), self.fy, 1.0, 1e5)?;
        check_number(&join(key, "cx"), self.cx, 0.0, IMAGE_WIDTH as f64)?;
        check_number(&join(key, "cy"), self.cy, 0.0, IMAGE_HEIGHT as f64)
    }
}

/// `[calibration]`: the cell's (coarse) extrinsics.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationConfig {
    /// E_T_C: the camera frame C in the flange frame E.
    pub camera_in_flange: PoseConfig,
    /// E_T_tool: the tool tip frame (z along the tool axis) in the flange frame E.
    pub tool_in_flange: PoseConfig,
    /// B_T_K: the Kinect frame K in the robot base frame B.
    pub kinect_in_base: PoseConfig,
}

impl CheckConfig for CalibrationConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        self.camera_in_flange
            .check(&join(key, "camera_in_flange"))?;
        self.tool_in_flange.check(&join(key, "tool_in_flange"))?;
        self.kinect_in_base.check(&join(key, "kinect_in_base"))
    }
}

/// `[flank]`: the known flank plane, perpendicular to base Y (paper, section III).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct FlankConfig {
    /// Signed position of the flank surface along base Y [m]; the tool faces it along -sign.
    pub distance_m: f64,
}

impl CheckConfig for FlankConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        check_number(&join(key, "distance_m"), self.distance_m, -2.0, 2.0)?;
        if self.distance_m.abs() < 0.1 {
            return Err(ConfigError::new(
                join(key, "distance_m"),
                "the flank cannot pass through the robot base",
            ));
        }
        Ok(())
    }
}

/// `[controller]`: the RT process's scheduling and the gains of eq. 6.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Loop rate [Hz].
    pub rate_hz: f64,
    /// SCHED_FIFO priority of the control thread (1-98), where permitted.
    pub rt_priority: i32,
    /// CPU the control thread is pinned to, if any.
    pub cpu: Option<usize>,
    /// Task gain lambda_1 of eq. 6 [1/s].
    pub task_gain: f64,
    /// Null-space gain lambda_2 of eq. 6 on the joint-limit gradient of eq. 28.
    pub joint_limit_gain: f64,
    /// Largest damping lambda_max of the damped inverse (NOTES section 3).
    pub damping_max: f64,
    /// Smallest singular value below which damping starts, epsilon.
    pub damping_epsilon: f64,
    /// Fraction of the LWR velocity limits the law may command, in (0, 1].
    pub velocity_fraction: f64,
    /// C_X_H*: where the hand point should appear in the camera frame during HA (eq. 11) [m].
    pub hand_in_camera: [f64; 3],
    /// E_Z_S*: distance from the flange to the screw along the tool axis when SA ends (eq. 18) [m].
    pub screw_standoff_m: f64,
    /// Smallest screw depth in C the SA task accepts [m].
    pub screw_min_depth_m: f64,
    /// Task-error norm under which HA and SA count as converged.
    pub converged_error: f64,
    /// The cell was started for replay: the controller takes samples that `cell replay`
    /// published (flagged replayed) as input. Off in a cell that moves for real.
    #[serde(default)]
    pub accept_replayed_input: bool,
}

impl CheckConfig for ControllerConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        check_number(&join(key, "rate_hz"), self.rate_hz, 1.0, 10_000.0)?;
        check_number(
            &join(key, "rt_priority"),
            self.rt_priority.into(),
            1.0,
            98.0,
        )?;
        if let Some(cpu) = self.cpu {
            check_number(&join(key, "cpu"), cpu as f64, 0.0, 1023.0)?;
        }
        check_number(&join(key, "task_gain"), self.task_gain, 1e-3, 100.0)?;
        check_number(
            &join(key, "joint_limit_gain"),
            self.joint_limit_gain,
            0.0,
            100.0,
        )?;
        check_number(&join(key, "damping_max"), self.damping_max, 0.0, 10.0)?;
        check_number(
            &join(key, "damping_epsilon"),
            self.damping_epsilon,
            1e-6,
            10.0,
        )?;
        check_number(
            &join(key, "velocity_fraction"),
            self.velocity_fraction,
            1e-3,
            1.0,
        )?;
        for (i, &v) in self.hand_in_camera.iter().enumerate() {
            check_number(&format!("{key}.hand_in_camera[{i}]"), v, -2.0, 2.0)?;
        }
        if self.hand_in_camera[2] <= 0.0 {
            let problem = "the hand must lie in front of the camera (z > 0)";
            return Err(ConfigError::new(join(key, "hand_in_camera"), problem));
        }
        check_number(
            &join(key, "screw_standoff_m"),
            self.screw_standoff_m,
            0.01,
            1.0,
        )?;
        let standoff = self.screw_standoff_m;
        check_number(
            &join(key, "screw_min_depth_m"),
            self.screw_min_depth_m,
            0.001,
            standoff,
        )?;
        check_number(
            &join(key, "converged_error"),
            self.converged_error,
            1e-9,
            1.0,
        )
    }
}

/// `[tightening]`: collaborative tightening, eqs. 24-27.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TighteningConfig {
    /// E,sa_T_E* (eq. 26): the constant translation from the pose where SA ends to the pose
    /// that puts the tool on the screw, in E [m]. `cell calibrate` measures it.
    pub approach: [f64; 3],
    /// Retreat along the tool axis after the touch, so the next HA does not drag the tool
    /// across the flank [m].
    pub retreat_m: f64,
    /// Time on the screw [s].
    pub dwell_s: f64,
    /// Pose-error norm under which a CT leg counts as reached.
    pub reached_error: f64,
}

impl CheckConfig for TighteningConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        for (i, &v) in self.approach.iter().enumerate() {
            check_number(&format!("{key}.approach[{i}]"), v, -0.5, 0.5)?;
        }
        check_number(&join(key, "retreat_m"), self.retreat_m, 0.0, 0.5)?;
        check_number(&join(key, "dwell_s"), self.dwell_s, 0.0, 60.0)?;
        check_number(&join(key, "reached_error"), self.reached_error, 1e-6, 0.1)
    }
}

/// `[supervisor]`: the mode state machine of Fig. 2 and the hand validation of Sect. IV-A.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SupervisorConfig {
    /// Skeleton joint that is the operating hand (index into the OpenNI order; 8 = right hand).
    pub hand_joint: usize,
    /// Smallest joint confidence accepted.
    pub min_confidence: f64,
    /// Lower corner of the realistic hand positions projected on the flank, frame B [m].
    pub hand_workspace_min: [f64; 3],
    /// Upper corner of the realistic hand positions, frame B [m].
    pub hand_workspace_max: [f64; 3],
    /// Farthest the raw hand may be from the flank plane and still count as working on it [m].
    pub max_hand_from_flank_m: f64,
    /// Fastest plausible hand motion; faster jumps are tracker errors [m/s].
    pub max_hand_speed_m_s: f64,
    /// Time constant of the low-pass filter on the validated hand point [s] (0 = none).
    pub hand_filter_tau_s: f64,
    /// How long a new hand must stay valid before HA starts [s].
    pub hand_confirm_s: f64,
    /// SA hands over to CT when the controller's SA error falls below this, or when the
    /// target screw is occluded by the tool.
    pub sa_done_error: f64,
    /// Hole tables, of images with a place in view, after which the place the operator
    /// worked at counts as looked over (the supervisor's look-over).
    pub look_over_images: u32,
    /// Longest the arm looks for one place before giving it up [s]; 0 turns the look-over
    /// off.
    pub look_over_s: f64,
    /// Shortest stay of the hand at one place that counts as working there [s].
    pub look_over_stay_s: f64,
    /// SCHED_FIFO priority of the supervisor's loop, below the controller's: supervisor/mode
    /// is critical, and on a loaded 2-core VM a SCHED_OTHER supervisor was once starved past
    /// its 120 ms budget. It uses well under 1 % of a core, so it cannot starve anyone.
    #[serde(default = "default_supervisor_priority")]
    pub rt_priority: i32,
}

fn default_supervisor_priority() -> i32 {
    40
}

impl CheckConfig for SupervisorConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        let joints = crate::samples::SKELETON_JOINTS as f64;
        check_number(
            &join(key, "hand_joint"),
            self.hand_joint as f64,
            0.0,
            joints - 1.0,
        )?;
        check_number(&join(key, "min_confidence"), self.min_confidence, 0.0, 1.0)?;
        for i in 0..3 {
            let (lo, hi) = (self.hand_workspace_min[i], self.hand_workspace_max[i]);
            check_number(&format!("{key}.hand_workspace_min[{i}]"), lo, -5.0, 5.0)?;
            check_number(&format!("{key}.hand_workspace_max[{i}]"), hi, -5.0, 5.0)?;
            if lo >= hi {
                let problem = format!("axis {i}: min {lo} must be below max {hi}");
                return Err(ConfigError::new(join(key, "hand_workspace_min"), problem));
            }
        }
        check_number(
            &join(key, "max_hand_from_flank_m"),
            self.max_hand_from_flank_m,
            0.0,
            2.0,
        )?;
        check_number(
            &join(key, "max_hand_speed_m_s"),
            self.max_hand_speed_m_s,
            0.1,
            20.0,
        )?;
        check_number(
            &join(key, "hand_filter_tau_s"),
            self.hand_filter_tau_s,
            0.0,
            5.0,
        )?;
        check_number(&join(key, "hand_confirm_s"), self.hand_confirm_s, 0.0, 5.0)?;
        check_number(&join(key, "sa_done_error"), self.sa_done_error, 1e-6, 1.0)?;
        check_number(
            &join(key, "look_over_images"),
            self.look_over_images.into(),
            1.0,
            1000.0,
        )?;
        check_number(&join(key, "look_over_s"), self.look_over_s, 0.0, 600.0)?;
        check_number(
            &join(key, "look_over_stay_s"),
            self.look_over_stay_s,
            0.0,
            60.0,
        )?;
        check_number(
            &join(key, "rt_priority"),
            self.rt_priority.into(),
            1.0,
            98.0,
        )
    }
}

/// The role of a launched process, which decides its restart policy (DESIGN section 2.5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ProcessRole {
    /// Camera, Kinect, screw vision: restarted whenever they exit.
    Perception,
    /// The supervisor: restarted whenever it exits; the controller halts meanwhile.
    Supervisor,
    /// The RT controller: never restarted by the launcher and never tied to perception.
    Controller,
    /// The robot stand-in or driver: its exit ends the run.
    Robot,
    /// A tool such as the recorder: never restarted (it would overwrite its file), and its
    /// exit does not end the run.
    Tool,
}

/// `[[launcher.process]]`: one process `cell run` starts.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessConfig {
    /// Name in logs; unique.
    pub name: String,
    /// Executable, relative to the directory of the `cell` binary unless absolute.
    pub binary: String,
    /// Arguments, before the ones the launcher adds (config, IPC root and prefix).
    #[serde(default)]
    pub args: Vec<String>,
    /// Restart policy.
    pub role: ProcessRole,
    /// Whether `cell run --scenario FILE` hands it `--scenario FILE` (the simulation's
    /// processes and sources).
    #[serde(default)]
    pub takes_scenario: bool,
}

/// `[launcher]`: how `cell run` supervises the cell, in systemd's terms.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LauncherConfig {
    /// Delay before a restart [ms] (RestartSec).
    pub restart_delay_ms: u64,
    /// Most starts of one process within the interval before it is given up (StartLimitBurst).
    pub start_limit_burst: u32,
    /// The interval of the start limit [s] (StartLimitIntervalSec).
    pub start_limit_interval_s: f64,
    /// Time a child gets between SIGTERM and SIGKILL [ms] (TimeoutStopSec).
    pub stop_timeout_ms: u64,
    /// The same for a tool (the recorder) [ms]. After SIGTERM it still encodes the frames it
    /// has queued, writes the last chunk and the file's summary; killed sooner, it leaves an
    /// unfinished file. robotcell-tap.service's TimeoutStopSec is the same.
    pub tool_stop_timeout_ms: u64,
    /// The processes, started in this order.
    #[serde(default, rename = "process")]
    pub processes: Vec<ProcessConfig>,
}

impl CheckConfig for LauncherConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        check_number(
            &join(key, "restart_delay_ms"),
            self.restart_delay_ms as f64,
            0.0,
            60_000.0,
        )?;
        check_number(
            &join(key, "start_limit_burst"),
            self.start_limit_burst.into(),
            1.0,
            1000.0,
        )?;
        check_number(
            &join(key, "start_limit_interval_s"),
            self.start_limit_interval_s,
            0.1,
            3600.0,
        )?;
        check_number(
            &join(key, "stop_timeout_ms"),
            self.stop_timeout_ms as f64,
            1.0,
            600_000.0,
        )?;
        check_number(
            &join(key, "tool_stop_timeout_ms"),
            self.tool_stop_timeout_ms as f64,
            1.0,
            600_000.0,
        )?;
        for (i, p) in self.processes.iter().enumerate() {
            let pkey = format!("{key}.process[{i}]");
            if p.name.is_empty() || p.binary.is_empty() {
                return Err(ConfigError::new(pkey, "name and binary must not be empty"));
            }
            if self.processes[..i].iter().any(|o| o.name == p.name) {
                return Err(ConfigError::new(
                    join(&pkey, "name"),
                    format!("{:?} is used twice", p.name),
                ));
            }
        }
        Ok(())
    }
}

/// `[vision]`: what screw vision knows of the hole, screw and tool it looks at (paper, IV-B).
/// Sizes are the parts' nominal dimensions, never fitted to a scenario; the detector derives
/// its blob-size limits from them, the intrinsics and the flank distance.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct VisionConfig {
    /// Diameter of a hole in the flank [m].
    pub hole_diameter_m: f64,
    /// Diameter of a screw (head and shaft) [m] (4 mm in the paper).
    pub screw_diameter_m: f64,
    /// How far an inserted screw's tip stands out of the flank towards the robot [m].
    pub screw_protrusion_m: f64,
    /// Diameter of the tool body, flange to tip [m] (14 mm in the paper); it occludes holes.
    pub tool_diameter_m: f64,
    /// A hole patch whose normalised cross-correlation with the previous image falls below
    /// this may hold a new screw, in (-1, 1).
    pub ncc_threshold: f64,
    /// Relative error allowed on a blob's projected diameter (calibration, tilt, blur), in
    /// (0, 1).
    pub size_tolerance: f64,
}

impl CheckConfig for VisionConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        check_number(
            &join(key, "hole_diameter_m"),
            self.hole_diameter_m,
            0.001,
            0.1,
        )?;
        check_number(
            &join(key, "screw_diameter_m"),
            self.screw_diameter_m,
            0.0005,
            self.hole_diameter_m,
        )?;
        check_number(
            &join(key, "screw_protrusion_m"),
            self.screw_protrusion_m,
            0.0,
            0.2,
        )?;
        check_number(
            &join(key, "tool_diameter_m"),
            self.tool_diameter_m,
            0.001,
            0.2,
        )?;
        check_number(&join(key, "ncc_threshold"), self.ncc_threshold, -0.99, 0.99)?;
        check_number(&join(key, "size_tolerance"), self.size_tolerance, 0.01, 0.9)
    }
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

/// The JPEG qualities the recorder takes: below 30 the 8x8 blocks blur an 8 mm hole's rim
/// by several pixels.
pub const JPEG_QUALITY: std::ops::RangeInclusive<u8> = 30..=100;

/// `[recorder]`: how `cell tap` records: the camera frames' JPEG quality and the black box.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderConfig {
    /// Quality of the JPEG camera frames (OpenCV `IMWRITE_JPEG_QUALITY`, 1..100); the raw
    /// frames are kept only with `cell tap --raw-images`.
    pub jpeg_quality: u8,
    /// Seconds of every stream the black box keeps before a fault halt (`cell tap
    /// --blackbox`).
    pub blackbox_before_s: f64,
    /// Seconds after the halt it waits for before writing the file.
    pub blackbox_after_s: f64,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        RecorderConfig {
            jpeg_quality: 75,
            blackbox_before_s: 10.0,
            blackbox_after_s: 5.0,
        }
    }
}

impl CheckConfig for RecorderConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        check_number(
            &join(key, "jpeg_quality"),
            self.jpeg_quality.into(),
            (*JPEG_QUALITY.start()).into(),
            (*JPEG_QUALITY.end()).into(),
        )?;
        // Above a minute the ring (every raw frame) takes gigabytes.
        check_number(
            &join(key, "blackbox_before_s"),
            self.blackbox_before_s,
            0.5,
            60.0,
        )?;
        check_number(
            &join(key, "blackbox_after_s"),
            self.blackbox_after_s,
            0.5,
            60.0,
        )
    }
}

/// `[bridge]`: what `cell-bridge` carries between this host's shared memory and Zenoh
/// for other hosts. Absent, the bridge has nothing to do and the rest of the cell never reads it.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    /// Zenoh endpoints the bridge listens on (`tcp/ADDR:PORT`). The default is loopback only:
    /// any other address is there because the config names it.
    pub listen: Vec<String>,
    /// Zenoh endpoints of the peers (or router) it connects to.
    pub connect: Vec<String>,
    /// Largest uncertainty of the clock offset to the exporting peer (half the best round
    /// trip of the last few probes) under which the bridge imports into a stream that can
    /// halt the controller [ms]. Above it, or while no probe came back, such samples are
    /// held back and counted.
    pub max_clock_uncertainty_ms: f64,
    /// `[[bridge.route]]`: one stream each.
    #[serde(rename = "route")]
    pub routes: Vec<BridgeRoute>,
}

/// The Zenoh endpoint a bridge listens on unless its config says otherwise.
pub const BRIDGE_DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

impl Default for BridgeConfig {
    fn default() -> Self {
        BridgeConfig {
            listen: vec![BRIDGE_DEFAULT_LISTEN.into()],
            connect: Vec::new(),
            max_clock_uncertainty_ms: 2.0,
            routes: Vec::new(),
        }
    }
}

/// Which way a route carries a stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BridgeDirection {
    /// From this host's shared memory to Zenoh.
    Export,
    /// From Zenoh into this host's shared memory.
    Import,
}

/// `[[bridge.route]]`: one stream of the table, one way.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeRoute {
    /// The stream's name in the table, e.g. `kinect/skeleton`.
    pub stream: String,
    /// Which way.
    pub direction: BridgeDirection,
    /// The Zenoh key expression; default `robotcell/<cell name>/<stream>`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub key: Option<String>,
}

impl BridgeRoute {
    /// A route on the default key.
    pub fn new(stream: &str, direction: BridgeDirection) -> BridgeRoute {
        BridgeRoute {
            stream: stream.into(),
            direction,
            key: None,
        }
    }

    /// The route's key expression, given the cell's name.
    pub fn key_expr(&self, cell_name: &str) -> String {
        match &self.key {
            Some(k) => k.clone(),
            None => format!("robotcell/{cell_name}/{}", self.stream),
        }
    }
}

/// Why an endpoint string is not one the bridge can use: `tcp/HOST:PORT`, or `tls/HOST:PORT`
/// for a bridge built with its `tls` feature.
pub fn check_bridge_endpoint(key: &str, endpoint: &str) -> Result<(), ConfigError> {
    let addr = endpoint
        .strip_prefix("tcp/")
        .or_else(|| endpoint.strip_prefix("tls/"));
    let Some(addr) = addr else {
        return Err(ConfigError::new(
            key,
            format!("{endpoint:?}: expected tcp/HOST:PORT or tls/HOST:PORT (Zenoh's other transports are not built)"),
        ));
    };
    let port = addr
        .rsplit_once(':')
        .map(|(host, port)| (host, port.parse::<u16>()));
    match port {
        Some((host, Ok(_))) if !host.is_empty() => Ok(()),
        _ => Err(ConfigError::new(
            key,
            format!("{endpoint:?}: expected PROTOCOL/HOST:PORT with a port number"),
        )),
    }
}

impl BridgeConfig {
    /// Checks the bridge against the stream table and the processes this host launches
    /// (`local`): an export needs a local publisher, an import must not have one.
    pub fn check_routes(&self, key: &str, local: &[&str]) -> Result<(), ConfigError> {
        for (i, r) in self.routes.iter().enumerate() {
            let rkey = format!("{key}.route[{i}]");
            let Some(spec) = streams::find(&r.stream) else {
                let known: Vec<&str> = streams::STREAMS.iter().map(|s| s.name).collect();
                return Err(ConfigError::new(
                    join(&rkey, "stream"),
                    format!(
                        "{:?}: no such stream; known: {}",
                        r.stream,
                        known.join(", ")
                    ),
                ));
            };
            let published_here = local.contains(&spec.publisher);
            match r.direction {
                BridgeDirection::Export if !published_here => {
                    return Err(ConfigError::new(
                        rkey,
                        format!("exports {} but its publisher, {}, is not among this host's [[launcher.process]] entries", spec.name, spec.publisher),
                    ))
                }
                BridgeDirection::Import if published_here => {
                    return Err(ConfigError::new(
                        rkey,
                        format!("imports {} but this host's {} publishes it too; two publishers would interleave", spec.name, spec.publisher),
                    ))
                }
                _ => {}
            }
            if let Some(k) = &r.key {
                let bad = k.is_empty()
                    || k.starts_with('/')
                    || k.ends_with('/')
                    || k.contains(['*', '$', '?', '#', ' ', '\\'])
                    || k.contains("//");
                if bad {
                    return Err(ConfigError::new(
                        join(&rkey, "key"),
                        format!(
                            "{k:?}: not a plain Zenoh key (chunks joined by '/', no wildcards)"
                        ),
                    ));
                }
            }
            if self.routes[..i].iter().any(|o| o.stream == r.stream) {
                return Err(ConfigError::new(
                    join(&rkey, "stream"),
                    format!("{} has a route already", r.stream),
                ));
            }
        }
        Ok(())
    }
}

impl CheckConfig for BridgeConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        for (i, e) in self.listen.iter().enumerate() {
            check_bridge_endpoint(&format!("{key}.listen[{i}]"), e)?;
        }
        for (i, e) in self.connect.iter().enumerate() {
            check_bridge_endpoint(&format!("{key}.connect[{i}]"), e)?;
        }
        check_number(
            &join(key, "max_clock_uncertainty_ms"),
            self.max_clock_uncertainty_ms,
            0.01,
            1000.0,
        )
    }
}

/// Which time base a cell runs on (DESIGN section 5, "Two clocks").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ClockKind {
    /// CLOCK_MONOTONIC: every deployment, the systemd units, `cell run` without a world_sim.
    #[default]
    Realtime,
    /// world_sim's simulated clock, in lockstep with every process of the cell.
    Sim,
}

impl ClockKind {
    /// `"sim"` or `"realtime"`, as `summary.json` and the command line spell it.
    pub fn name(self) -> &'static str {
        match self {
            ClockKind::Realtime => "realtime",
            ClockKind::Sim => "sim",
        }
    }
}

/// `[sim]`: only read when the cell runs on simulated time. The latencies are modelled on
/// purpose, so that simulated perception is as late as the real one, never late by accident.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// The clock `cell run`, `cell calibrate` and the tests use for this cell; unset means
    /// simulated time when the launcher runs a simulated robot (role robot, takes_scenario),
    /// real time otherwise. Asking for `sim` without a simulated robot is an error.
    pub clock: Option<ClockKind>,
    /// Wall time a participant may take for the work of one instant before the clock drops
    /// it from the barrier and goes on without it [ms]. Above the 1.5 s a safety engineer
    /// may pause the whole cell for, far above any step's compute time.
    pub stall_timeout_ms: f64,
    /// Simulated camera: capture to publish (exposure and read-out) [ms].
    pub camera_latency_ms: f64,
    /// Screw vision's processing time on simulated time: image published to vision/screws
    /// published [ms]. Bounds the measured compute time (median about 2 ms).
    pub vision_delay_ms: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            clock: None,
            stall_timeout_ms: 10_000.0,
            camera_latency_ms: 10.0,
            vision_delay_ms: 5.0,
        }
    }
}

impl CheckConfig for SimConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        check_number(
            &join(key, "stall_timeout_ms"),
            self.stall_timeout_ms,
            100.0,
            600_000.0,
        )?;
        let frame_ms = 1e3 / streams::CAMERA_IMAGE.spec.rate_hz;
        check_number(
            &join(key, "camera_latency_ms"),
            self.camera_latency_ms,
            1.0,
            frame_ms,
        )?;
        check_number(
            &join(key, "vision_delay_ms"),
            self.vision_delay_ms,
            1.0,
            frame_ms,
        )
    }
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
        let text = include_str!("../../deploy/config/cell.toml");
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
