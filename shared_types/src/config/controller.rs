//! `[controller]` and `[tightening]`: the controller's loop and the gains of its laws.

use super::*;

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
