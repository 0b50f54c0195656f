//! `[sim]`: the simulated clock and the modelled latencies of the simulated cell.

use super::*;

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
