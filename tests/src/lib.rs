//! Helpers for the integration tests: find the real binaries, give every test its own
//! iceoryx2 root and prefix, and start children that are killed and reaped however the test
//! ends. Nothing here kills a process it did not start.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// What clap says when binary `name` refuses `args` with `--help` appended, or `None` when it
/// takes them. clap reads every argument before `--help`, so a value it cannot take fails, and
/// nothing else runs: the check that an example or a documented command line parses.
pub fn refused_with_help(name: &str, args: &[String]) -> Option<String> {
    let out = std::process::Command::new(bin(name))
        .args(args)
        .arg("--help")
        .output()
        .unwrap();
    (!out.status.success()).then(|| String::from_utf8_lossy(&out.stderr).trim().to_string())
}

/// Environment variable naming the directory of the binaries under test. `make test` points it
/// at the `checked` build (optimised, with debug assertions), so the end-to-end runs see
/// real-time behaviour, not debug-build speed.
pub const BIN_DIR_ENV: &str = "ROBOTCELL_BIN_DIR";

/// The directory of the binaries under test: `$ROBOTCELL_BIN_DIR`, else the target directory
/// of this test.
pub fn bin_dir() -> PathBuf {
    match std::env::var_os(BIN_DIR_ENV) {
        Some(dir) => PathBuf::from(dir),
        None => {
            let exe = std::env::current_exe().unwrap();
            exe.parent().unwrap().parent().unwrap().to_path_buf()
        }
    }
}

/// A binary of the workspace, from [`bin_dir`].
pub fn bin(name: &str) -> PathBuf {
    let path = bin_dir().join(name);
    assert!(
        path.is_file(),
        "{} is not built: run `make build` (make test does)",
        path.display()
    );
    path
}

pub mod container;
pub mod shared_run;
pub use shared_run::{recorded_three_screws, shared_run, SharedRun};

/// The python of the venv in which `tools/install-deps.sh` installs the PyPI `mcap` reader.
pub fn mcap_python() -> PathBuf {
    let python = workspace().join("target/pyenv/bin/python3");
    assert!(
        python.is_file(),
        "{} is missing: run tools/install-deps.sh (make test does)",
        python.display()
    );
    python
}

/// A test's own iceoryx2 root and prefix.
pub struct Isolation {
    /// Holds the root directory for the test's lifetime.
    pub dir: tempfile::TempDir,
    /// The iceoryx2 root path.
    pub root: String,
    /// The iceoryx2 prefix.
    pub prefix: String,
}

impl Isolation {
    /// A fresh root and a prefix unique to this process and test.
    pub fn new(test: &str) -> Isolation {
        let dir = tempfile::tempdir().unwrap();
        let root = format!("{}/", dir.path().display());
        let prefix = format!("it{}_{}", std::process::id(), test);
        Isolation { dir, root, prefix }
    }

    /// The files in /dev/shm that carry this test's prefix.
    pub fn shm_files(&self) -> Vec<String> {
        std::fs::read_dir("/dev/shm")
            .map(|d| {
                d.filter_map(|e| e.ok()?.file_name().into_string().ok())
                    .filter(|n| n.starts_with(&self.prefix))
                    .collect()
            })
            .unwrap_or_default()
    }

    /// `--config FILE --iox-root ROOT --iox-prefix PREFIX`.
    pub fn cell_args(&self, config: &Path) -> Vec<String> {
        vec![
            "--config".into(),
            config.display().to_string(),
            "--iox-root".into(),
            self.root.clone(),
            "--iox-prefix".into(),
            self.prefix.clone(),
        ]
    }
}

impl Drop for Isolation {
    /// The test's children are reaped by now (they are declared after it): remove its
    /// shared-memory files as well as its root, so no test leaves iceoryx2 state behind.
    fn drop(&mut self) {
        if let Ok(settings) = cell_runtime::node::IpcSettings::new(&self.root, &self.prefix) {
            let _ = cell_runtime::node::remove_shared_memory(&settings);
        }
    }
}

/// A child whose stdout lines arrive on a channel; killed and reaped on drop.
pub struct Proc {
    child: Option<Child>,
    lines: Receiver<(Pipe, String)>,
    /// Every line seen so far, for failure messages.
    pub seen: Vec<String>,
    /// The stdout lines among them: what the program prints as its result.
    pub stdout: Vec<String>,
}

/// Which of a child's pipes a line came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Pipe {
    Stdout,
    Stderr,
}

impl Proc {
    /// Starts `program args`; its stdout (with the machine events on it) and its stderr (its
    /// log, and its children's) arrive as lines, each whole, in the order they are read.
    pub fn start(program: &Path, args: &[String]) -> Proc {
        let mut child = Command::new(program)
            .args(args)
            .env(cell_runtime::notify::EVENTS_ENV, "stdout")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {}: {e}", program.display()));
        let (tx, lines) = channel();
        let stdout: Box<dyn std::io::Read + Send> = Box::new(child.stdout.take().unwrap());
        let stderr: Box<dyn std::io::Read + Send> = Box::new(child.stderr.take().unwrap());
        for (which, pipe) in [(Pipe::Stdout, stdout), (Pipe::Stderr, stderr)] {
            let tx = tx.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(pipe).lines().map_while(Result::ok) {
                    if tx.send((which, line)).is_err() {
                        break;
                    }
                }
            });
        }
        Proc {
            child: Some(child),
            lines,
            seen: Vec::new(),
            stdout: Vec::new(),
        }
    }

    /// Keeps a line that came in; returns it.
    fn keep(&mut self, (pipe, line): (Pipe, String)) -> &str {
        if pipe == Pipe::Stdout {
            self.stdout.push(line.clone());
        }
        self.seen.push(line);
        self.seen.last().unwrap()
    }

    /// The child's pid.
    pub fn pid(&self) -> i32 {
        self.child.as_ref().unwrap().id() as i32
    }

    /// Waits up to `timeout` for a line for which `pick` returns something.
    pub fn wait_for<T>(
        &mut self,
        timeout: Duration,
        what: &str,
        mut pick: impl FnMut(&str) -> Option<T>,
    ) -> T {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    if let Some(v) = pick(self.keep(line)) {
                        return v;
                    }
                }
                Err(RecvTimeoutError::Timeout) | Err(RecvTimeoutError::Disconnected) => {
                    panic!(
                        "no {what} within {timeout:?}; output so far:\n{}",
                        self.seen.join("\n")
                    )
                }
            }
        }
    }

    /// Sends `sig` to the child.
    pub fn signal(&self, sig: i32) {
        // SAFETY: signalling our own child by its pid.
        unsafe { libc::kill(self.pid(), sig) };
    }

    /// Waits up to `timeout` for the child to exit and reaps it.
    pub fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        let child = self.child.as_mut().unwrap();
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                return status;
            }
            assert!(
                Instant::now() < deadline,
                "pid {} did not exit within {timeout:?}",
                child.id()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// The child's exit status if it has exited (reaped), else `None`.
    pub fn try_exit(&mut self) -> Option<ExitStatus> {
        self.child.as_mut().unwrap().try_wait().unwrap()
    }

    /// The next line within `timeout`, if one came (kept in `seen` too).
    pub fn next_line(&mut self, timeout: Duration) -> Option<String> {
        let line = self.lines.recv_timeout(timeout).ok()?;
        Some(self.keep(line).to_string())
    }

    /// Drains the remaining lines after the child exited: until both pipes are closed, or
    /// for at most 5 s if something the child started holds one open.
    pub fn rest(&mut self) -> Vec<String> {
        let deadline = Instant::now() + Duration::from_secs(5);
        let mut rest = Vec::new();
        while let Ok(line) = self
            .lines
            .recv_timeout(deadline.saturating_duration_since(Instant::now()))
        {
            rest.push(self.keep(line).to_string());
        }
        rest
    }
}

/// How long a child still running at drop gets to stop after SIGTERM: the launcher stops its
/// own children in turn, a tool within `[launcher] tool_stop_timeout_ms` (30 s).
const STOP_GRACE: Duration = Duration::from_secs(40);

/// Stops a child of the test: SIGTERM, up to `grace` for it to exit (a launcher stops and
/// reaps its own children; SIGKILL would leave them to outlive the test), then SIGKILL.
/// Reaped either way.
pub fn terminate_and_reap(child: &mut Child, grace: Duration) {
    if let Ok(None) = child.try_wait() {
        // SAFETY: signalling our own, not yet reaped, child by its pid.
        unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        let deadline = Instant::now() + grace;
        while matches!(child.try_wait(), Ok(None)) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    let _ = child.kill();
    let _ = child.wait();
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            terminate_and_reap(&mut child, STOP_GRACE);
        }
    }
}

/// True while `pid` exists and is not a zombie.
pub use cell_runtime::liveness::process_alive as is_running;

/// Parses a JSON line printed by a probe, if it is one with `"event": event`.
pub fn event(line: &str, event: &str) -> Option<serde_json::Value> {
    let v: serde_json::Value = serde_json::from_str(line.trim_start_matches(|c| c != '{')).ok()?;
    (v.get("event")?.as_str()? == event).then_some(v)
}

/// What `cell run --scenario` left behind.
pub struct ScenarioRun {
    /// `summary.json`.
    pub summary: serde_json::Value,
    /// The launcher's output and log, for failure messages.
    pub log: String,
    /// Its exit status.
    pub status: ExitStatus,
}

/// The shipped cell config, `deploy/config/cell.toml`.
pub fn shipped_config() -> PathBuf {
    workspace().join("deploy/config/cell.toml")
}

/// Runs `cell run --scenario deploy/scenarios/NAME.toml --config CONFIG` under `iso` until
/// it exits (at most `timeout`), and reads its summary. The cell runs on its default clock:
/// simulated time for the shipped, simulated cell.
pub fn run_scenario(iso: &Isolation, name: &str, config: &Path, timeout: Duration) -> ScenarioRun {
    run_scenario_with(iso, name, config, &[], timeout, |_| {})
}

/// The shipped scenario `deploy/scenarios/NAME.toml`.
pub fn shipped_scenario(name: &str) -> PathBuf {
    workspace().join(format!("deploy/scenarios/{name}.toml"))
}

/// `cell run --scenario deploy/scenarios/NAME.toml` as a child, with `extra` arguments.
pub fn start_scenario(iso: &Isolation, name: &str, config: &Path, extra: &[&str]) -> Proc {
    start_scenario_file(iso, &shipped_scenario(name), config, extra)
}

/// `cell run --scenario SCENARIO` as a child, with `extra` arguments.
pub fn start_scenario_file(
    iso: &Isolation,
    scenario: &Path,
    config: &Path,
    extra: &[&str],
) -> Proc {
    let out = iso.dir.path().join("out");
    let mut args = vec!["run".to_string(), "--scenario".into()];
    args.push(scenario.display().to_string());
    args.extend(["--out".to_string(), out.display().to_string()]);
    args.extend(iso.cell_args(config));
    args.extend(extra.iter().map(|s| s.to_string()));
    Proc::start(&bin("cell"), &args)
}

/// As [`run_scenario`], with `extra` arguments to `cell run`, and `during` called with the
/// running launcher (to inject a fault, say) before the test waits for its exit.
pub fn run_scenario_with(
    iso: &Isolation,
    name: &str,
    config: &Path,
    extra: &[&str],
    timeout: Duration,
    during: impl FnOnce(&mut Proc),
) -> ScenarioRun {
    run_scenario_file(iso, &shipped_scenario(name), config, extra, timeout, during)
}

/// As [`run_scenario_with`], for any scenario file.
pub fn run_scenario_file(
    iso: &Isolation,
    scenario: &Path,
    config: &Path,
    extra: &[&str],
    timeout: Duration,
    during: impl FnOnce(&mut Proc),
) -> ScenarioRun {
    let out = iso.dir.path().join("out");
    let _ = std::fs::remove_file(out.join("summary.json"));
    let mut cell = start_scenario_file(iso, scenario, config, extra);
    during(&mut cell);
    let status = cell.wait_exit(timeout);
    cell.rest();
    let log = cell.seen.join("\n");
    let text = std::fs::read_to_string(out.join("summary.json"))
        .unwrap_or_else(|e| panic!("no summary ({e}):\n{log}"));
    ScenarioRun {
        summary: serde_json::from_str(&text).unwrap(),
        log,
        status,
    }
}

/// Starts three_screws on `config`, waits for SA, sends `signal` to the camera the launcher
/// started, and returns the running cell with the reason of the fault halt it then reports.
pub fn signal_camera_in_sa(iso: &Isolation, config: &Path, signal: i32) -> (Proc, String) {
    let mut cell = start_scenario(iso, "three_screws", config, &[]);
    let camera = cell.wait_for(Duration::from_secs(60), "camera start", |l| {
        started_pid(l)
            .filter(|(n, _)| n == "camera")
            .map(|(_, p)| p)
    });
    cell.wait_for(Duration::from_secs(300), "SA", |l| {
        l.contains(" -> SA").then_some(())
    });
    // SAFETY: the camera is a child of our child, started for this test.
    unsafe { libc::kill(camera, signal) };
    let halt = cell.wait_for(Duration::from_secs(300), "a fault halt", fault_halt_reason);
    (cell, halt)
}

/// The pid in a launcher line `started NAME (pid N)`, if the line is one.
pub fn started_pid(line: &str) -> Option<(String, i32)> {
    let rest = line.split("started ").nth(1)?;
    let (name, pid) = rest.split_once(" (pid ")?;
    Some((name.to_string(), pid.trim_end_matches(')').parse().ok()?))
}

impl ScenarioRun {
    /// The summary without its `wall` object: on simulated time, what two runs of one
    /// scenario must agree on to the last digit.
    pub fn cell_facts(&self) -> serde_json::Value {
        let mut facts = self.summary.clone();
        facts.as_object_mut().unwrap().remove("wall");
        facts
    }

    /// The fault halts of the run, as `(t, reason)`.
    pub fn fault_halts(&self) -> Vec<(f64, String)> {
        self.summary["fault_halts"]
            .as_array()
            .unwrap()
            .iter()
            .map(|h| {
                (
                    h["t"].as_f64().unwrap(),
                    h["reason"].as_str().unwrap().into(),
                )
            })
            .collect()
    }

    /// Asserts the paper's result: every scripted screw touched, no collision, every final
    /// axis offset at or under `max_offset_mm`.
    pub fn assert_all_touched(&self, screws: u64, max_offset_mm: f64) {
        let (summary, log) = (&self.summary, &self.log);
        assert_eq!(summary["collisions"], 0, "{summary}\n{log}");
        assert_eq!(summary["screws_touched"], screws, "{summary}\n{log}");
        for offset in summary["final_offsets_mm"].as_array().unwrap() {
            assert!(
                offset.as_f64().unwrap() <= max_offset_mm,
                "offset {offset} mm\n{summary}"
            );
        }
    }
}

pub mod stall;
pub use stall::MachineWatch;

/// How one try of a real-time test ended.
pub enum Attempt<T> {
    /// It ran; its own assertions decide.
    Done(T),
    /// The controller latched `Overrun`, which the test did not inject: it measured a machine
    /// pause itself (NOTES section 8). Carries what was seen.
    MetOverrun(String),
    /// The cell halted for `reason`, which the test did not inject, at `at`. A re-run is due
    /// only if the [`MachineWatch`] measured a stall then and the reason is one of
    /// [`stall::STALL_HALTS`]; otherwise the halt fails the test.
    Halted {
        reason: String,
        at: std::time::Instant,
        seen: String,
    },
}

/// The reason of a launcher's `FAULT HALT: REASON` line, if the line is one.
pub fn fault_halt_reason(line: &str) -> Option<String> {
    let rest = line.split("FAULT HALT: ").nth(1)?;
    Some(rest.split_whitespace().next()?.to_string())
}

/// The first fault halt of a summary as an [`Attempt::Halted`], with its time taken from the
/// summary's `t` (seconds since the run began, which was `started` or just after).
pub fn first_fault_halt<T>(
    summary: &serde_json::Value,
    started: std::time::Instant,
    log: &str,
) -> Option<Attempt<T>> {
    let halt = summary["fault_halts"].as_array()?.first()?;
    Some(Attempt::Halted {
        reason: halt["reason"].as_str()?.to_string(),
        at: started + Duration::from_secs_f64(halt["t"].as_f64()?.max(0.0)),
        seen: format!("{summary}\n{log}"),
    })
}

/// The shipped config, for the stall threshold of a [`MachineWatch`].
fn watch_config() -> shared_types::config::CellConfig {
    cell_runtime::config::load(&shipped_config()).unwrap()
}

/// Runs a real-time test beside a [`MachineWatch`], and once more if it met a halt that a
/// measured machine stall explains; says so on stderr, with what was measured. `attempt`
/// gets the try's number (1, 2), to name its isolation. Budgets never change; a second such
/// halt fails the test, as does a halt with no stall measured near it.
pub fn retry_once_after_machine_stall<T>(
    what: &str,
    mut attempt: impl FnMut(u32) -> Attempt<T>,
) -> T {
    use std::io::Write;
    let config = watch_config();
    for k in 1..=2 {
        let watch = MachineWatch::start(&config);
        let why = match attempt(k) {
            Attempt::Done(v) => {
                let _ = writeln!(
                    std::io::stderr(),
                    "{what}: try {k} done; {}",
                    watch.summary()
                );
                return v;
            }
            Attempt::MetOverrun(seen) => format!("OVERRUN (a machine pause, not injected): {seen}"),
            Attempt::Halted { reason, at, seen } => {
                let stalls = watch.stalls_near(at);
                let stall_halt = stall::STALL_HALTS.contains(&reason.as_str());
                assert!(
                    stall_halt && !stalls.is_empty(),
                    "{what}: halt {reason} with {}; {}\n{seen}",
                    if stall_halt {
                        "no machine stall measured near it"
                    } else {
                        "a reason no machine stall brings about"
                    },
                    watch.summary()
                );
                let list: Vec<&str> = stalls.iter().map(|s| s.what.as_str()).collect();
                format!(
                    "halt {reason} beside a measured machine stall ({})",
                    list.join(", ")
                )
            }
        };
        // Straight to stderr, past the test harness's capture: a passing test says so too.
        let _ = writeln!(
            std::io::stderr(),
            "{what}: try {k}: {why}; {}",
            watch.summary()
        );
        assert!(k == 1, "{what}: a machine stall again on the re-run: {why}");
        let _ = writeln!(std::io::stderr(), "{what}: re-running once");
    }
    unreachable!()
}

/// Two "hosts" on this machine, each its own iceoryx2 root and prefix, joined by their
/// bridges over Zenoh on loopback: streams across hosts, without a second machine.
pub mod hosts {
    use shared_types::config::BridgeConfig;
    use std::path::{Path, PathBuf};

    /// Writes `dir/NAME.toml`: the shipped config split down to `processes`, with `bridge`
    /// (`cell_runtime::hosts::host_config`).
    pub fn write_config(
        dir: &Path,
        name: &str,
        processes: &[&str],
        bridge: &BridgeConfig,
    ) -> PathBuf {
        let shipped = std::fs::read_to_string(crate::shipped_config()).unwrap();
        let path = dir.join(format!("{name}.toml"));
        let text = cell_runtime::hosts::host_config(&shipped, processes, bridge).unwrap();
        std::fs::write(&path, text).unwrap();
        path
    }

    /// The shipped config's `[[launcher.process]]` names, but `excluded`: what the host that
    /// does not run those runs.
    pub fn shipped_processes_but(excluded: &[&str]) -> Vec<String> {
        let config: shared_types::config::CellConfig =
            cell_runtime::config::load(&crate::shipped_config()).unwrap();
        let names = config.launcher.processes.into_iter().map(|p| p.name);
        names.filter(|n| !excluded.contains(&n.as_str())).collect()
    }

    /// [`write_config`] for processes named by `String`s.
    pub fn write_config_for(
        dir: &Path,
        name: &str,
        processes: &[String],
        bridge: &BridgeConfig,
    ) -> PathBuf {
        let names: Vec<&str> = processes.iter().map(String::as_str).collect();
        write_config(dir, name, &names, bridge)
    }

    pub use cell_runtime::hosts::BridgePair;
}
