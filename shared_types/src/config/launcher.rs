//! `[launcher]`: the processes `cell run` starts and supervises, and how.

use super::*;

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
