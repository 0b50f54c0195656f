//! `cell run`: start the cell's processes and supervise them like systemd would.
//!
//! Children are looked up beside the `cell` binary, each in a process group of its own (so a
//! terminal's Ctrl-C reaches only the launcher, which then stops them in order), and each with
//! PR_SET_PDEATHSIG, so none is orphaned even if the launcher is SIGKILLed. On SIGINT/SIGTERM
//! or at `--duration`, the controller is stopped first (it brings the arm to rest while its
//! inputs live), then the others in reverse start order: SIGTERM, then SIGKILL after the stop
//! timeout, and every one is reaped.

pub mod motion;
pub mod names;
pub mod observe;
mod policy;
pub mod summary;

use anyhow::{bail, Context, Result};
use cell_runtime::cli::CellArgs;
use cell_runtime::clock::{monotonic_ns, Clock, ClockStop};
use cell_runtime::node::{CellNode, IpcSettings};
use cell_runtime::ports::Publisher;
use cell_runtime::signals::Shutdown;
use cell_runtime::sim_clock::{Rank, SimClock};
use observe::Observer;
use policy::{on_exit, ExitAction, StartHistory};
use shared_types::config::{CellConfig, ClockKind, ProcessRole};
use shared_types::config::{LauncherConfig, ProcessConfig};
use shared_types::samples::{HaltReason, RearmRequest};
use shared_types::scenario::Scenario;
use shared_types::streams;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};
use std::time::Duration;

/// Arguments of `cell run`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Examples:\n  cell run                       # the paper's experiment, three_screws.toml, on simulated time\n  cell run --scenario deploy/scenarios/dim_light.toml --out out/dim\n  cell run --config calibrated.toml --scenario deploy/scenarios/calibration_error.toml\n  cell run --pace realtime       # simulated time paced to the wall, to watch it live\n  cell run --clock realtime      # the simulated cell on CLOCK_MONOTONIC, as a deployment runs"
)]
pub struct RunArgs {
    #[command(flatten)]
    cell: CellArgs,
    /// The simulated experiment, handed to the processes with `takes_scenario`.
    #[arg(long, default_value = "deploy/scenarios/three_screws.toml")]
    scenario: PathBuf,
    /// Where summary.json goes (default: out/<scenario name>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Stop after this many seconds (default: when every scripted screw is touched, or at
    /// the scenario's timeout).
    #[arg(long)]
    duration: Option<f64>,
    /// Do not arm the controller at start-up (then `cell rearm` does it).
    #[arg(long)]
    no_arm: bool,
    /// Do not record the streams to DIR/cell.mcap (and draw no DIR/figure3.png), and keep
    /// no black box (DIR/blackbox/, a file per fault halt: docs/src/operating/recordings.md).
    #[arg(long)]
    no_tap: bool,
    /// Record the camera frames raw as well as JPEG (about 1 GB a minute; see `cell tap
    /// --help`).
    #[arg(long)]
    raw_images: bool,
    /// On simulated time: `fast` runs as fast as the machine allows; `realtime` paces the
    /// clock to the wall, for watching live (after a machine pause it slips, never catches
    /// up, never halts).
    #[arg(long, value_name = "PACE", default_value = "fast", value_parser = ["fast", "realtime"])]
    pace: String,
}

/// How `Session::start` runs the cell.
#[derive(Debug, Clone, Copy)]
pub struct StartOptions<'a> {
    /// Arm the controller once at start-up (the operator's start button).
    pub arm: bool,
    /// Record every stream into this MCAP file (the recorder starts first, stops last).
    pub tap: Option<TapTarget<'a>>,
    /// The time base of every process.
    pub clock: ClockKind,
    /// On simulated time, pace the clock to the wall.
    pub pace_realtime: bool,
}

/// Where and how `cell run` records.
#[derive(Debug, Clone, Copy)]
pub struct TapTarget<'a> {
    /// The MCAP file.
    pub file: &'a Path,
    /// Keep the raw camera frames too (`cell tap --raw-images`).
    pub raw_images: bool,
    /// Keep a black box into this directory (`cell tap --blackbox DIR`).
    pub blackbox: Option<&'a Path>,
}

/// Time the cell keeps running after the last touch, so the retreat and any late collision
/// are seen.
const SETTLE_NS: u64 = 3_000_000_000;
/// Interval between start-up re-arm requests while the controller refuses them.
const ARM_RETRY_NS: u64 = 500_000_000;

/// Simulated time per look at a stopping child: a process stops within a few of these of
/// the one stopped before it, far inside any staleness budget.
const STOP_STEP_NS: u64 = 1_000_000;

/// How often the launcher looks at its children (on the cell's clock).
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
    scenario_args: Vec<String>,
    processes: Vec<Managed>,
    t0_ns: u64,
    failed: bool,
    /// The run's wall-clock start, for what `summary.json` reports apart as `wall`.
    wall_t0_ns: u64,
}

/// A running cell: the supervised processes plus the streams `cell run` watches.
pub struct Session {
    launcher: Launcher,
    /// The session's own node (observer, re-arm, and whatever a caller opens).
    pub node: CellNode,
    /// What the cell did so far.
    pub observer: Observer,
    arm: Option<Publisher<RearmRequest>>,
    last_arm_ns: u64,
    /// The cell's clock: the launcher is a participant on simulated time.
    pub clock: Clock,
    drops_seen: Vec<(String, u32)>,
    participants_at_stop: Vec<cell_runtime::sim_clock::ParticipantInfo>,
    /// The processes that ignored SIGTERM for their stop timeout and were killed.
    pub killed_at_stop: Vec<String>,
    ipc: IpcSettings,
}

impl Session {
    /// Starts every process of `config` (the file at `config_path`), handing `scenario` to
    /// those that take one. On simulated time the launcher makes the cell's clock first,
    /// announcing how many participants world_sim must wait for, and joins it itself.
    pub fn start(
        config_path: &Path,
        config: &CellConfig,
        ipc: &IpcSettings,
        scenario: &Path,
        options: StartOptions<'_>,
    ) -> Result<Session> {
        let config_path = std::fs::canonicalize(config_path)?;
        let scenario_path = std::fs::canonicalize(scenario).unwrap_or(scenario.to_path_buf());
        let mut specs = config.launcher.processes.clone();
        if let Some(target) = options.tap {
            specs.insert(0, tap_process(target));
        }
        let processes = resolve_binaries(&specs, &binary_dir()?)?;
        let clock = match options.clock {
            ClockKind::Realtime => Clock::realtime(),
            ClockKind::Sim => {
                // Every process but the simulated robot (the owner), plus this launcher.
                let owners = specs
                    .iter()
                    .filter(|p| p.role == ProcessRole::Robot)
                    .count();
                let expected = (specs.len() - owners + 1) as u32;
                SimClock::create(ipc, expected, options.pace_realtime)
                    .context("creating the simulated clock")?;
                Clock::join(ClockKind::Sim, ipc, "launcher", Rank::Operator, &[])?
            }
        };
        let t0_ns = clock.now_ns();
        let mut launcher = Launcher {
            config: config.launcher.clone(),
            child_args: CellArgs::to_child_args(&config_path, ipc, options.clock),
            scenario_args: vec!["--scenario".into(), scenario_path.display().to_string()],
            processes,
            t0_ns,
            failed: false,
            wall_t0_ns: monotonic_ns(),
        };
        launcher.say(&format!(
            "cell {:?}: iceoryx2 root {} prefix {}, {} time",
            config.cell.name,
            ipc.root_path,
            ipc.prefix,
            options.clock.name()
        ));
        let node = CellNode::create(&format!("cell-run-{}", std::process::id()), ipc)?;
        let observer = Observer::new(&node, t0_ns).context("observing the cell")?;
        let arm = options
            .arm
            .then(|| node.publisher(&streams::OPERATOR_REARM))
            .transpose()?;
        for i in 0..launcher.processes.len() {
            launcher.start(i)?;
        }
        Ok(Session {
            launcher,
            node,
            observer,
            arm,
            last_arm_ns: 0,
            clock,
            drops_seen: Vec::new(),
            participants_at_stop: Vec::new(),
            killed_at_stop: Vec::new(),
            ipc: ipc.clone(),
        })
    }

    /// Ends a run the launcher started and stopped by itself: closes its own ports and
    /// removes the cell's shared memory (its prefix's files and the simulated clock), so
    /// one-shot runs leave nothing in /dev/shm. Call after [`Session::stop`].
    pub fn finish(self) {
        let Session {
            ipc,
            launcher,
            node,
            observer,
            arm,
            clock,
            ..
        } = self;
        // The launcher's own ports and node go first.
        drop((arm, observer, clock, node));
        let say = |m: &str| launcher.say(m);
        match cell_runtime::node::remove_shared_memory(&ipc) {
            Ok(n) => say(&crate::cleanup::removed_message(n, &ipc.prefix)),
            Err(e) => say(&format!("could not clean up /dev/shm: {e}")),
        }
    }

    /// The participants of the simulated clock and their wall-clock figures (as they were
    /// when the cell was told to stop, once it was).
    pub fn participants(&self) -> Vec<cell_runtime::sim_clock::ParticipantInfo> {
        match (
            &self.participants_at_stop[..],
            cell_runtime::clock::simulated(),
        ) {
            ([], Some(sim)) => sim.participants(),
            (seen, _) => seen.to_vec(),
        }
    }

    /// Now on the cell's clock [ns].
    pub fn now_ns(&self) -> u64 {
        self.clock.now_ns()
    }

    /// Seconds of wall time since the session started.
    pub fn wall_elapsed_s(&self) -> f64 {
        (monotonic_ns() - self.launcher.wall_t0_ns) as f64 / 1e9
    }

    /// Waits one launcher period on the cell's clock. On simulated time this is the
    /// launcher's turn at the barrier; a signal or a dead world_sim ends it early (the next
    /// step then sees why).
    pub fn wait_poll(&mut self) {
        self.wait_for(POLL.as_nanos() as u64);
    }

    /// Waits `dt_ns` on the cell's clock (see [`Session::wait_poll`]).
    pub fn wait_for(&mut self, dt_ns: u64) {
        let dt = Duration::from_nanos(dt_ns);
        if !self.clock.is_sim() {
            std::thread::sleep(dt);
            return;
        }
        let next = self.clock.now_ns() + dt_ns;
        match self.clock.sleep_until(next, true) {
            Ok(_) | Err(ClockStop::Interrupted) => {}
            // world_sim is gone: its exit ends the run at the next reap.
            Err(ClockStop::OwnerGone) => std::thread::sleep(dt),
        }
    }

    /// Says so when the simulated clock drops a participant for stalling.
    fn report_drops(&mut self) {
        let Some(sim) = cell_runtime::clock::simulated() else {
            return;
        };
        for p in sim.participants() {
            let seen = self.drops_seen.iter_mut().find(|(n, _)| *n == p.name);
            let before = seen.as_ref().map_or(0, |(_, d)| *d);
            if p.drops > before {
                self.launcher.say(&format!(
                    "{} (pid {}) made no progress (stopped, or stalled past [sim] stall_timeout_ms of wall time): dropped from the simulated clock, which goes on without it until it reports again",
                    p.name, p.pid
                ));
            }
            match seen {
                Some(s) => s.1 = p.drops,
                None => self.drops_seen.push((p.name.clone(), p.drops)),
            }
        }
    }

    /// When the session started [ns].
    pub fn t0_ns(&self) -> u64 {
        self.launcher.t0_ns
    }

    /// Prints a launcher line.
    pub fn say(&self, line: &str) {
        self.launcher.say(line);
    }

    /// One supervision step: observe, arm at start-up, reap and restart. Returns why the run
    /// must end when a process's exit ends it.
    pub fn step(&mut self) -> Result<Option<String>> {
        let now = self.clock.now_ns();
        let launcher = &self.launcher;
        self.observer.poll(now, &mut |line| launcher.say(&line));
        self.arm_at_start_up(now)?;
        self.report_drops();
        let reason = self.launcher.supervise(now)?;
        if reason.is_some() {
            self.launcher.failed = true;
        }
        Ok(reason)
    }

    /// The operator's start: re-arm requests until the controller leaves `AwaitingRearm`
    /// once. Never again after that: a later latch needs `cell rearm`.
    fn arm_at_start_up(&mut self, now: u64) -> Result<()> {
        let Some(publisher) = self.arm.as_mut() else {
            return Ok(());
        };
        match self
            .observer
            .last_status
            .map(|s| (s.halt_latched, s.halt_reason))
        {
            Some((0, _)) => self.arm = None,
            Some((1, r))
                if r == HaltReason::AwaitingRearm as u32
                    && now >= self.last_arm_ns + ARM_RETRY_NS =>
            {
                self.last_arm_ns = now;
                publisher.publish(now, |r| r.fill(HaltReason::AwaitingRearm))?;
            }
            _ => {}
        }
        Ok(())
    }

    /// Takes the last samples, then stops every process (the controller first). On simulated
    /// time the launcher stays on the clock while it waits, so time moves one step per look.
    pub fn stop(&mut self, reason: &str) {
        // What the run did ends here: what the processes do while they stop is not part of it.
        let launcher = &self.launcher;
        self.observer
            .poll(self.clock.now_ns(), &mut |line| launcher.say(&line));
        self.participants_at_stop = self.participants();
        self.say(&format!("stopping the cell: {reason}"));
        let clock = &mut self.clock;
        // On simulated time one step of the cell's time per step of the wall: a stop takes
        // as long in the recording as it takes, not the seconds the cell could race through.
        let mut pump = || {
            if clock.is_sim() {
                let _ = clock.sleep_until(clock.now_ns() + STOP_STEP_NS, false);
            }
            std::thread::sleep(Duration::from_nanos(STOP_STEP_NS));
        };
        self.killed_at_stop = self.launcher.stop_all(&mut pump);
        self.clock.leave();
    }

    /// The pid of a running process of the cell, by its `[[launcher.process]]` name.
    pub fn pid_of(&self, name: &str) -> Option<i32> {
        let p = self
            .launcher
            .processes
            .iter()
            .find(|p| p.spec.name == name)?;
        p.child.as_ref().map(|c| c.id() as i32)
    }

    /// Whether every process of the cell is running (none is waiting for a restart).
    pub fn all_running(&self) -> bool {
        self.launcher.processes.iter().all(|p| p.child.is_some())
    }

    /// Whether a process gave up or ended the run.
    pub fn failed(&self) -> bool {
        self.launcher.failed
    }
}

/// The recorder's name among the cell's processes.
const TAP: &str = "tap";

/// The recorder as a process of the cell: `cell tap --out FILE`, at low priority.
fn tap_process(target: TapTarget<'_>) -> ProcessConfig {
    let mut args = vec![
        "tap".into(),
        "--out".into(),
        target.file.display().to_string(),
        "--progress-s".into(),
        "0".into(),
    ];
    if target.raw_images {
        args.push("--raw-images".into());
    }
    if let Some(dir) = target.blackbox {
        args.extend(["--blackbox".into(), dir.display().to_string()]);
    }
    ProcessConfig {
        name: TAP.into(),
        binary: "cell".into(),
        args,
        role: shared_types::config::ProcessRole::Tool,
        takes_scenario: false,
    }
}

/// Runs the cell until a signal, the duration, the end of the experiment, or a process whose
/// exit ends the run. Exit code 0 only if every scripted screw was touched without collision.
pub fn run(args: RunArgs) -> Result<i32> {
    let shutdown = Shutdown::install()?;
    let (config, ipc) = args.cell.load()?;
    let sim = config.launcher.processes.iter().any(|p| p.takes_scenario);
    let scenario: Option<Scenario> = match sim {
        true => Some(cell_runtime::config::load(&args.scenario)?),
        false => None,
    };
    let out = match &scenario {
        Some(s) => args
            .out
            .clone()
            .unwrap_or_else(|| PathBuf::from("out").join(&s.scenario.name)),
        None => args.out.clone().unwrap_or_else(|| PathBuf::from("out")),
    };
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let mcap = (!args.no_tap)
        .then(|| std::path::absolute(out.join("cell.mcap")))
        .transpose()?;
    let blackbox = std::path::absolute(out.join("blackbox"))?;
    let clock = clock_of(&args.cell, &config)?;
    let mut session = Session::start(
        &args.cell.config,
        &config,
        &ipc,
        &args.scenario,
        StartOptions {
            arm: !args.no_arm,
            tap: mcap.as_deref().map(|file| TapTarget {
                file,
                raw_images: args.raw_images,
                blackbox: Some(&blackbox),
            }),
            clock,
            pace_realtime: args.pace == "realtime",
        },
    )?;
    let t0_ns = session.t0_ns();
    let screws = scenario.as_ref().map_or(0, |s| s.operator.screw_count());
    let timeout_s = args
        .duration
        .or(scenario.as_ref().map(|s| s.scenario.timeout_s));
    let end_ns = timeout_s.map(|s| t0_ns + (s * 1e9) as u64);
    let mut done_at: Option<u64> = None;
    let reason = loop {
        if let Some(reason) = session.step()? {
            break reason;
        }
        let now = session.now_ns();
        if screws > 0 && session.observer.touches.len() >= screws {
            let settled = *done_at.get_or_insert(now) + SETTLE_NS;
            if now >= settled {
                break "every scripted screw was touched".to_string();
            }
        }
        if let Some(sig) = shutdown.requested() {
            break format!("signal {sig}");
        }
        if end_ns.is_some_and(|end| now >= end) {
            break "time is up".to_string();
        }
        session.wait_poll();
    };
    // The run ends here; stopping the processes is not part of it.
    let (duration_s, wall_duration_s) = (
        (session.now_ns() - t0_ns) as f64 / 1e9,
        session.wall_elapsed_s(),
    );
    session.stop(&reason);
    let unfinished = mcap.is_some() && session.killed_at_stop.iter().any(|n| n == TAP);
    if let (true, Some(mcap)) = (unfinished, &mcap) {
        session.say(&format!(
            "the tap was killed before it finished {}: the file is unfinished (its finished chunks \
             are readable); raise [launcher] tool_stop_timeout_ms",
            mcap.display()
        ));
    } else if let Some(mcap) = &mcap {
        match cell_recorder::plot_figure3(mcap, &out.join("figure3.png")) {
            Ok(_) => session.say(&format!(
                "recorded {}; Fig. 3 in {}",
                mcap.display(),
                out.join("figure3.png").display()
            )),
            Err(e) => session.say(&format!("no figure: {e}")),
        }
    }
    let Some(scenario) = scenario else {
        let failed = session.failed() || unfinished;
        session.finish();
        return Ok(if failed { 1 } else { 0 });
    };
    let summary = summary::Summary::new(
        &scenario.scenario.name,
        screws,
        &session.observer,
        summary::RunTimes {
            clock,
            duration_s,
            wall_duration_s,
            participants: session.participants(),
        },
    );
    summary.write(&out)?;
    let offsets: Vec<String> = summary
        .screws
        .iter()
        .map(|s| format!("{} {:.3}", s.name, s.offset_mm))
        .collect();
    session.say(&format!(
        "{} of {} screws touched, {}, {}; axis offsets [mm]: {}; summary in {}",
        summary.screws_touched,
        summary.screws_total,
        cell_runtime::log::plural(summary.collisions as usize, "collision"),
        cell_runtime::log::plural(summary.fault_halts.len(), "fault halt"),
        offsets.join(", "),
        out.join("summary.json").display()
    ));
    let failed = session.failed() || unfinished;
    session.finish();
    Ok(if summary.success() && !failed { 0 } else { 1 })
}

/// The clock of a `cell run` or `cell calibrate`: `--clock`, else the config's (`[sim]
/// clock`, simulated time by default when the launcher runs a simulated robot).
pub fn clock_of(args: &CellArgs, config: &CellConfig) -> Result<ClockKind> {
    match args.clock {
        Some(ClockKind::Sim) if !config.has_simulated_robot() => bail!(
            "--clock sim: {} has no simulated robot to own the clock (a [[launcher.process]] with role = \"robot\" and takes_scenario = true)",
            args.config.display()
        ),
        Some(kind) => Ok(kind),
        None => Ok(config.clock()?),
    }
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
    /// A launcher line: the log's time is the cell's clock.
    fn say(&self, line: &str) {
        tracing::info!("{line}");
    }

    fn start(&mut self, i: usize) -> Result<()> {
        let parent = std::process::id() as libc::pid_t;
        let p = &mut self.processes[i];
        let mut cmd = Command::new(&p.binary);
        cmd.args(&p.spec.args).args(&self.child_args);
        if p.spec.takes_scenario {
            cmd.args(&self.scenario_args);
        }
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
        let now = cell_runtime::clock::now_ns();
        p.history.started(now);
        let line = format!("started {} (pid {})", p.spec.name, child.id());
        p.child = Some(child);
        p.restart_at_ns = None;
        self.say(&line);
        Ok(())
    }

    /// Reaps exits and applies the policy. Returns why the run must end, if it must.
    fn supervise(&mut self, now: u64) -> Result<Option<String>> {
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

    /// SIGTERM each child (the controller first, then in reverse start order), SIGKILL it
    /// after the stop timeout (a tool's own: the recorder finishes its file), reap it.
    /// `pump` passes the time between looks at a stopping child: a wall-clock sleep, or on
    /// simulated time the launcher's turn at the barrier, so that the cell's time moves in
    /// small steps while it stops and no process outlives its inputs for long.
    /// Returns the names of the children it had to kill.
    fn stop_all(&mut self, pump: &mut dyn FnMut()) -> Vec<String> {
        let mut killed = Vec::new();
        // The controller first, so it brings the arm to rest while its inputs are all alive;
        // then the rest in reverse start order.
        let mut order: Vec<usize> = (0..self.processes.len()).rev().collect();
        order.sort_by_key(|&i| self.processes[i].spec.role != ProcessRole::Controller);
        for i in order {
            let Some(mut child) = self.processes[i].child.take() else {
                continue;
            };
            let name = self.processes[i].spec.name.clone();
            let timeout = Duration::from_millis(match self.processes[i].spec.role {
                ProcessRole::Tool => self.config.tool_stop_timeout_ms,
                _ => self.config.stop_timeout_ms,
            });
            // SAFETY: signalling our own child by its pid.
            unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
            let status = wait_with_timeout(&mut child, timeout, pump).unwrap_or_else(|| {
                self.say(&format!(
                    "{name} ignored SIGTERM for {} ms; killing it",
                    timeout.as_millis()
                ));
                let _ = child.kill();
                killed.push(name.clone());
                child.wait().unwrap_or_else(|_| ExitStatus::from_raw(0))
            });
            self.say(&format!("stopped {name} ({})", describe(status)));
        }
        killed
    }
}

fn wait_with_timeout(
    child: &mut Child,
    timeout: Duration,
    pump: &mut dyn FnMut(),
) -> Option<ExitStatus> {
    let deadline = monotonic_ns() + timeout.as_nanos() as u64;
    loop {
        if let Ok(Some(status)) = child.try_wait() {
            return Some(status);
        }
        if monotonic_ns() >= deadline {
            return None;
        }
        pump();
    }
}
