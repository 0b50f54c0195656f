//! A child `cell` command (`cell run`, `cell calibrate`) in a cell of its own: its own
//! iceoryx2 root and prefix on simulated time, whose shared memory is removed afterwards.
//! Each run is a fresh process because a process joins one simulated clock for its life.

use anyhow::{bail, Context, Result};
use cell_runtime::node::IpcSettings;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Command, Output};

/// One isolated cell for child commands.
pub struct OwnCell {
    dir: tempfile::TempDir,
    prefix: String,
}

impl OwnCell {
    /// A cell whose prefix starts with `tag` and names this process, so parallel benches and
    /// tests never share one.
    pub fn new(tag: &str) -> Result<OwnCell> {
        Ok(OwnCell {
            dir: tempfile::tempdir()?,
            prefix: format!("{tag}{}_", std::process::id()),
        })
    }

    fn settings(&self) -> Result<IpcSettings> {
        let root = format!("{}/", self.dir.path().join("iox").display());
        Ok(IpcSettings::new(&root, &self.prefix)?)
    }

    /// `cell <sub> --config <config>` on simulated time in this cell.
    pub fn command(&self, sub: &str, config: &Path) -> Result<Command> {
        self.command_on(sub, config, "sim")
    }

    /// `cell <sub> --config <config> --clock <clock>` in this cell.
    pub fn command_on(&self, sub: &str, config: &Path, clock: &str) -> Result<Command> {
        let mut cmd = Command::new(std::env::current_exe()?);
        // SAFETY: only async-signal-safe calls between fork and exec. The child stops with
        // this process, however it ends.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                Ok(())
            });
        }
        cmd.arg(sub)
            .arg("--config")
            .arg(config)
            .arg("--iox-root")
            .arg(self.dir.path().join("iox"))
            .args(["--iox-prefix", &self.prefix, "--clock", clock]);
        Ok(cmd)
    }

    /// Runs `cmd` to its end and removes what it left in shared memory.
    pub fn output(&self, cmd: &mut Command) -> Result<Output> {
        let output = cmd.output().context("starting a child cell command")?;
        self.remove_shared_memory()?;
        Ok(output)
    }

    /// Removes what the cell's processes left in shared memory.
    pub fn remove_shared_memory(&self) -> Result<()> {
        let _ = cell_runtime::node::remove_shared_memory(&self.settings()?);
        Ok(())
    }

    /// `cell run` of `scenario` with `config` into `out`, and the summary.json it wrote.
    pub fn run_summary(
        &self,
        config: &Path,
        scenario: &Path,
        out: &Path,
        tap: bool,
    ) -> Result<(serde_json::Value, Output)> {
        let mut cmd = self.command("run", config)?;
        cmd.arg("--scenario").arg(scenario).arg("--out").arg(out);
        if !tap {
            cmd.arg("--no-tap");
        }
        let output = self.output(&mut cmd)?;
        let text = std::fs::read_to_string(out.join("summary.json")).with_context(|| {
            format!(
                "cell run left no summary: {}",
                String::from_utf8_lossy(&output.stderr)
            )
        })?;
        let summary: serde_json::Value = serde_json::from_str(&text)
            .with_context(|| format!("{}", out.join("summary.json").display()))?;
        if summary["clock"] != "sim" {
            bail!("the run was not on simulated time: {}", summary["clock"]);
        }
        Ok((summary, output))
    }
}
