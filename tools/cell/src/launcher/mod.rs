//! `cell run`: start the cell's processes and supervise them like systemd would.
//!
//! Children are looked up beside the `cell` binary, each in a process group of its own (so a
//! terminal's Ctrl-C reaches only the launcher, which then stops them in order), and each with
//! PR_SET_PDEATHSIG, so none is orphaned even if the launcher is SIGKILLed. On SIGINT/SIGTERM
//! or at `--duration`, children are stopped in reverse start order: SIGTERM, then SIGKILL
//! after the stop timeout, and every one is reaped.

mod policy;

use anyhow::{bail, Context, Result};
use cell_runtime::cli::CellArgs;
use cell_runtime::clock::monotonic_ns;
use cell_runtime::signals::Shutdown;
use policy::{on_exit, ExitAction, StartHistory};
use shared_types::config::{LauncherConfig, ProcessConfig};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};
use std::time::Duration;

/// Arguments of `cell run`.
#[derive(Debug, clap::Args)]
#[command(after_help = "Example:\n  cell run --config deploy/config/cell.toml --duration 60")]
pub struct RunArgs {
    #[command(flatten)]
    cell: CellArgs,
    /// Stop the cell after this many seconds (default: run until SIGINT/SIGTERM).
    #[arg(long)]
    duration: Option<f64>,
}

/// How often the launcher looks at its children.
const POLL: Duration = Duration::from_millis(20);

struct Managed {
    spec: ProcessConfig,
    binary: PathBuf,
    child: Option<Child>,
    history: StartHistory,
    restart_at_ns: Option<u64>,
    given_up: bool,
}

struct Launcher {
    config: LauncherConfig,
    child_args: Vec<String>,
    processes: Vec<Managed>,
    t0_ns: u64,
    failed: bool,
}

/// Runs the cell until a signal, the duration, or a process whose exit ends the run.
pub fn run(args: RunArgs) -> Result<i32> {
    let shutdown = Shutdown::install()?;
    let (config, ipc) = args.cell.load()?;
    let config_path = std::fs::canonicalize(&args.cell.config)?;
    let dir = binary_dir()?;
    let processes = resolve_binaries(&config.launcher.processes, &dir)?;
    let mut launcher = Launcher {
        config: config.launcher.clone(),
        child_args: CellArgs::to_child_args(&config_path, &ipc),
        processes,
        t0_ns: monotonic_ns(),
        failed: false,
    };
    launcher.say(&format!(
        "cell {:?}: iceoryx2 root {} prefix {}",
        config.cell.name, ipc.root_path, ipc.prefix
    ));
    for i in 0..launcher.processes.len() {
        launcher.start(i)?;
    }
    let end_ns = args.duration.map(|s| launcher.t0_ns + (s * 1e9) as u64);
    let reason = loop {
        if let Some(sig) = shutdown.requested() {
            break format!("signal {sig}");
        }
        if end_ns.is_some_and(|end| monotonic_ns() >= end) {
            break "duration reached".to_string();
        }
        if let Some(reason) = launcher.supervise()? {
            launcher.failed = true;
            break reason;
        }
        std::thread::sleep(POLL);
    };
    launcher.say(&format!("stopping the cell: {reason}"));
    launcher.stop_all();
    Ok(if launcher.failed { 1 } else { 0 })
}

fn binary_dir() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the cell binary")?;
    Ok(exe
        .parent()
        .context("the cell binary has no directory")?
        .to_path_buf())
}

fn resolve_binaries(specs: &[ProcessConfig], dir: &Path) -> Result<Vec<Managed>> {
    let mut missing = Vec::new();
    let mut processes = Vec::new();
    for spec in specs {
        let binary = dir.join(&spec.binary);
        if !binary.is_file() {
            missing.push(format!("  {} ({})", spec.name, binary.display()));
        }
        processes.push(Managed {
            spec: spec.clone(),
            binary,
            child: None,
            history: StartHistory::default(),
            restart_at_ns: None,
            given_up: false,
        });
    }
    if !missing.is_empty() {
        bail!("these processes of [launcher] have no binary:\n{}\nbuild them first (cargo build --release --workspace)", missing.join("\n"));
    }
    Ok(processes)
}

fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit code {code}"),
        (_, Some(sig)) => format!("signal {sig}"),
        _ => "unknown status".to_string(),
    }
}

impl Launcher {
    fn say(&self, line: &str) {
        let t = (monotonic_ns() - self.t0_ns) as f64 / 1e9;
        println!("cell: t={t:8.3}s {line}");
    }

    fn start(&mut self, i: usize) -> Result<()> {
        let parent = std::process::id() as libc::pid_t;
        let p = &mut self.processes[i];
        let mut cmd = Command::new(&p.binary);
        cmd.args(&p.spec.args).args(&self.child_args);
        // SAFETY: only async-signal-safe calls between fork and exec.
        unsafe {
            cmd.pre_exec(move || {
                libc::setpgid(0, 0);
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                // The launcher may have died before prctl took effect.
                if libc::getppid() != parent {
                    libc::_exit(1);
                }
                Ok(())
            });
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("starting {}", p.spec.name))?;
        let now = monotonic_ns();
        p.history.started(now);
        let line = format!("started {} (pid {})", p.spec.name, child.id());
        p.child = Some(child);
        p.restart_at_ns = None;
        self.say(&line);
        Ok(())
    }

    /// Reaps exits and applies the policy. Returns why the run must end, if it must.
    fn supervise(&mut self) -> Result<Option<String>> {
        let now = monotonic_ns();
        for i in 0..self.processes.len() {
            let exited = match self.processes[i].child.as_mut() {
                Some(child) => child.try_wait()?,
                None => None,
            };
            if let Some(status) = exited {
                self.processes[i].child = None;
                let p = &mut self.processes[i];
                let action = on_exit(p.spec.role, &self.config, &mut p.history, now);
                let name = p.spec.name.clone();
                match action {
                    ExitAction::Restart { after_ns } => {
                        p.restart_at_ns = Some(now + after_ns);
                        self.say(&format!(
                            "{name} exited ({}); restarting in {} ms",
                            describe(status),
                            after_ns / 1_000_000
                        ));
                    }
                    ExitAction::GiveUp => {
                        p.given_up = true;
                        self.failed = true;
                        self.say(&format!(
                            "{name} exited ({}); start limit hit, leaving it down",
                            describe(status)
                        ));
                    }
                    ExitAction::EndRun => {
                        return Ok(Some(format!("{name} exited ({})", describe(status))));
                    }
                }
            }
            if self.processes[i].restart_at_ns.is_some_and(|t| now >= t) {
                self.start(i)?;
            }
        }
        Ok(None)
    }

    /// SIGTERM each child in reverse start order, SIGKILL it after the stop timeout, reap it.
    fn stop_all(&mut self) {
        let timeout = Duration::from_millis(self.config.stop_timeout_ms);
        for i in (0..self.processes.len()).rev() {
            let Some(mut child) = self.processes[i].child.take() else {
                continue;
            };
            let name = self.processes[i].spec.name.clone();
            // SAFETY: signalling our own child by its pid.
            unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
            let status = wait_with_timeout(&mut child, timeout).unwrap_or_else(|| {
                self.say(&format!(
                    "{name} ignored SIGTERM for {} ms; killing it",
                    timeout.as_millis()
                ));
                let _ = child.kill();
                child.wait().unwrap_or_else(|_| ExitStatus::from_raw(0))
            });
            self.say(&format!("stopped {name} ({})", describe(status)));
        }
    }
}

fn wait_with_timeout(child: &mut Child, timeout: Duration) -> Option<ExitStatus> {
    let deadline = monotonic_ns() + timeout.as_nanos() as u64;
    loop {
        if let Ok(Some(status)) = child.try_wait() {
            return Some(status);
        }
        if monotonic_ns() >= deadline {
            return None;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}
