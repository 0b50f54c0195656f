//! The arguments every cell process takes, so the launcher can start any of them alike.

use crate::config::{load, ConfigLoadError};
use crate::node::IpcSettings;
use shared_types::config::{CellConfig, ClockKind, ConfigError};
use shared_types::scenario::Scenario;
use std::path::{Path, PathBuf};

/// Where the cell config is and which iceoryx2 root and prefix to use.
#[derive(Debug, Clone, clap::Args)]
pub struct CellArgs {
    /// The cell configuration.
    #[arg(long, default_value = "deploy/config/cell.toml")]
    pub config: PathBuf,
    /// iceoryx2 root path of this cell (overrides $ROBOTCELL_IOX_ROOT and [ipc] root_path).
    #[arg(long, value_name = "DIR")]
    pub iox_root: Option<String>,
    /// iceoryx2 prefix of this cell (overrides $ROBOTCELL_IOX_PREFIX and [ipc] prefix).
    #[arg(long, value_name = "PREFIX")]
    pub iox_prefix: Option<String>,
    /// The time base: `realtime` (CLOCK_MONOTONIC, every deployment; the default of a
    /// process) or `sim` (world_sim's simulated clock, which `cell run --scenario` hands to
    /// every process it starts). `cell run` defaults to the config's `[sim] clock`.
    #[arg(long, value_name = "CLOCK", value_parser = parse_clock)]
    pub clock: Option<ClockKind>,
    /// How this process logs.
    #[command(flatten)]
    pub log: crate::log::LogArgs,
}

/// The scenario a sensor process's `--source sim` simulates (its `--scenario`), with its path.
pub fn sim_scenario(path: Option<&Path>) -> anyhow::Result<(&Path, Scenario)> {
    let path = path.ok_or_else(|| anyhow::anyhow!("--source sim needs --scenario FILE"))?;
    Ok((path, load(path)?))
}

/// A source that reads a real device (a camera, a Kinect bridge) cannot wait for the
/// simulated clock: it runs on real time only.
pub fn device_needs_realtime(clock: ClockKind, source: &str) -> anyhow::Result<()> {
    match clock {
        ClockKind::Realtime => Ok(()),
        ClockKind::Sim => {
            anyhow::bail!("--source {source} reads a real device: it runs on --clock realtime only")
        }
    }
}

/// Parses `--clock`.
pub fn parse_clock(s: &str) -> Result<ClockKind, String> {
    match s {
        "realtime" => Ok(ClockKind::Realtime),
        "sim" => Ok(ClockKind::Sim),
        other => Err(format!("{other:?}: expected realtime or sim")),
    }
}

/// Why the common arguments could not be resolved.
#[derive(Debug, thiserror::Error)]
pub enum CellArgsError {
    /// The config file did not load.
    #[error(transparent)]
    Config(#[from] ConfigLoadError),
    /// The IPC settings are wrong.
    #[error("iceoryx2 settings: {0}")]
    Ipc(#[from] ConfigError),
}

impl CellArgs {
    /// The clock asked for on the command line; a process runs on real time unless told.
    pub fn clock(&self) -> ClockKind {
        self.clock.unwrap_or(ClockKind::Realtime)
    }

    /// Loads the config and resolves the IPC settings.
    pub fn load(&self) -> Result<(CellConfig, IpcSettings), CellArgsError> {
        let config: CellConfig = load(&self.config)?;
        let ipc = IpcSettings::resolve(
            self.iox_root.as_deref(),
            self.iox_prefix.as_deref(),
            Some(&config.ipc),
        )?;
        Ok((config, ipc))
    }

    /// The arguments that hand the same settings to a child process.
    pub fn to_child_args(
        config: &std::path::Path,
        ipc: &IpcSettings,
        clock: ClockKind,
    ) -> Vec<String> {
        vec![
            "--config".into(),
            config.display().to_string(),
            "--iox-root".into(),
            ipc.root_path.clone(),
            "--iox-prefix".into(),
            ipc.prefix.clone(),
            "--clock".into(),
            clock.name().into(),
            "--log-format".into(),
            crate::log::format().name().into(),
        ]
    }
}

/// The `main` of every cell process: parses `A` (or writes its man pages), logs to stderr in
/// its `--log-format` (`RUST_LOG`, default `info`), runs `run`, and on an error prints
/// `NAME: error: ...` with its causes and exits with code 2, so a launcher or systemd sees a
/// failed start the same way for every process.
///
/// Log lines go through a writer thread (tracing-appender, lossy when its buffer is full): a
/// log call never blocks the caller on stderr. Redirected to a file under heavy write-back, a
/// synchronous write stalled world_sim's 1 kHz loop for over 40 ms, so the controller rightly
/// halted on a stale robot/state. The writer is flushed before the process exits.
pub fn process_main<A: clap::Parser>(
    name: &str,
    run: impl FnOnce(A) -> anyhow::Result<()>,
) -> std::process::ExitCode {
    let (args, matches) = crate::man::parse_or_write_man_pages::<A>();
    let format = crate::log::LogFormat::of(&matches);
    let (writer, flush_on_exit) = tracing_appender::non_blocking(std::io::stderr());
    crate::log::init(name, format, writer);
    let result = run(args);
    // A machine reading JSON lines gets the error as one; a person, as a shell tool prints it.
    if let (Err(e), crate::log::LogFormat::Json) = (&result, format) {
        tracing::error!("{e:#}");
    }
    drop(flush_on_exit);
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            if format == crate::log::LogFormat::Text {
                eprintln!("{name}: error: {e:#}");
            }
            std::process::ExitCode::from(2)
        }
    }
}

/// The example command lines of a `--help` text that call `program`, each split into its
/// arguments (the program name left out): a trailing `# comment` and anything after a shell
/// `&&` or `|` dropped, single quotes removed. The tests of every help example use it.
pub fn help_examples(help: &str, program: &str) -> Vec<Vec<String>> {
    let call = format!("{program} ");
    help.lines()
        .map(|l| l.split(" #").next().unwrap_or(""))
        .map(|l| l.split(" && ").next().unwrap_or(""))
        .map(|l| l.split(" | ").next().unwrap_or("").trim())
        .filter(|l| l.starts_with(&call))
        .map(|l| {
            l.split_whitespace()
                .skip(1)
                .map(|w| w.trim_matches('\'').to_string())
                .collect()
        })
        .collect()
}
