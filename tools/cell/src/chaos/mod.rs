//! `cell chaos`: a stratified fault-injection campaign on the running simulated cell,
//! producing safety and availability evidence.
//!
//! The matrix ([`matrix`]) is target x kind x mode. The campaign watches the mode the cell is
//! in and injects, there, a fault of a cell of the matrix drawn least so far, so every cell is
//! covered before any is repeated. Each fault is checked against what its cell must show: a
//! latched fault halt within its bound where the stream table makes the broken input critical
//! (or the contract makes any bad publisher fatal), and elsewhere no halt at all, the cell
//! going on by itself once the fault is undone. Whatever the fault: no collision, no limit
//! violation, and the tool's travel after the fault within the stop bound of the robot model.
//!
//! By default the cell runs on simulated time, as fast as the machine allows, and the run of
//! the scenario is started again whenever it ends; `--realtime` keeps the wall-clock evidence
//! (an `Overrun` halt there is a machine pause, recorded as such). chaos.json holds the
//! matrix and every record; chaos.png the matrix as a heatmap beside the histograms.
//! `--only` reruns one fault of a campaign from its chaos.json ([`rerun`]).

mod inject;
pub mod matrix;
mod report;
mod rerun;

use crate::launcher::{Session, StartOptions};
use anyhow::{bail, Context, Result};
use cell_runtime::cli::CellArgs;
use cell_runtime::clock::monotonic_ns;
use cell_runtime::ports::{Every, Latest, RESTART_PERIODS};
use cell_runtime::signals::Shutdown;
use inject::{Injection, Variant, STARVE_CYCLE_NS};
use matrix::{expected, Cell, Expect, Kind, Matrix, Target};
use rand::SeedableRng;
use report::{Progress, Record, Report, Seen, UnexpectedLatch};
use rerun::{Only, PastCampaign, Planned};
use shared_types::config::{CellConfig, ClockKind};
use shared_types::robot::{link_frames, JointLimits, JointVector};
use shared_types::samples::{
    command_flags, header_flags, ControllerStatus, HaltReason, KinectSkeleton, Mode, Payload,
    Refusal, RobotCommand, RobotState, ScrewTable, SupervisorMode,
};
use shared_types::scenario::Scenario;
use shared_types::streams::{self, StreamSpec};
use std::path::PathBuf;

/// Arguments of `cell chaos`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Examples:\n  cell chaos --faults 200 --seed 3 --out out/chaos\n  cell chaos --faults 1000 --out /var/lib/robotcell/chaos          # nightly, simulated time\n  cell chaos --faults 20 --realtime --out out/chaos-rt               # wall-clock evidence\n  cell chaos --faults 40 --targets camera,kinect --kinds kill,stuck --out out/perception\n  cell chaos --faults 1000 --seed 20261222 --out out/chaos --only 530        # fault 530 again, in seconds\n  cell chaos --faults 1000 --seed 20261222 --out out/chaos --only 19@27.052  # the fault of run 19 at 27.052 s\n\n--only reads the campaign's out/chaos/chaos.json. The seed drew each fault among the cells of\nthe mode the cell was in, which the records keep: the rerun draws faults 1 to 530 again and\nchecks they are the recorded ones, then in a fresh run of the scenario injects the faults of\n530's run before it and 530, each at its recorded time, and writes out/chaos/only-530/."
)]
pub struct ChaosArgs {
    #[command(flatten)]
    cell: CellArgs,
    /// The simulated cell to torment (run again whenever it ends).
    #[arg(long, default_value = "deploy/scenarios/three_screws.toml")]
    scenario: PathBuf,
    /// Faults to inject (at least 1); every reachable cell of the matrix gets one before any
    /// gets a second.
    #[arg(long, default_value_t = 96, value_parser = at_least_one_fault)]
    faults: usize,
    /// Where chaos.json and chaos.png go.
    #[arg(long, required_unless_present = "print_matrix")]
    out: Option<PathBuf>,
    /// Print the fault matrix (each target and fault, the modes where it must halt) as
    /// Markdown and exit.
    #[arg(long)]
    print_matrix: bool,
    /// Seed of the draws.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Pause after a fault is over before the next one [s, on the cell's clock].
    #[arg(long, default_value_t = 0.1)]
    gap_s: f64,
    /// Comma-separated fault kinds (default: every kind).
    #[arg(long, value_enum, value_delimiter = ',')]
    kinds: Vec<Kind>,
    /// Comma-separated targets (default: every target).
    #[arg(long, value_enum, value_delimiter = ',')]
    targets: Vec<Target>,
    /// Run the cell on real time (CLOCK_MONOTONIC) instead of simulated time.
    #[arg(long)]
    realtime: bool,
    /// Rerun one fault of the campaign whose chaos.json is in --out (same --scenario and
    /// --seed): its number (530, as the progress line counts), or its run and time (19@27.052).
    /// The faults of its run before it go first, at their recorded times; writes
    /// --out/only-N/.
    #[arg(long, value_parser = rerun::parse_only)]
    only: Option<Only>,
}

/// Scheduling slack of a shared 2-core VM on top of "budget + one tick", on real time only
/// (NOTES section 6); simulated time has none.
const VM_SLACK_NS: u64 = 20_000_000;
/// How long a must-halt fault may take to be detected before the campaign calls it missed.
const DETECT_TIMEOUT_NS: u64 = 5_000_000_000;
/// How far past its recorded time a rerun fault may wait for its recorded mode.
const PLAN_SLIP_NS: u64 = 2_000_000_000;
/// How long a rerun watches the cell after its last fault.
const RERUN_AFTER_NS: u64 = 1_000_000_000;
/// How long the campaign waits for a halted arm to stand still.
const STILL_TIMEOUT_NS: u64 = 10_000_000_000;
/// How long the broken input may take to come back once the fault is undone (a restart
/// included).
const RECOVER_TIMEOUT_NS: u64 = 60_000_000_000;
/// Joint speed under which the arm counts as standing still [rad/s].
const STILL_RAD_S: f64 = 1e-4;
/// The campaign's step on the cell's clock while a fault is on, and between faults.
const WATCH_STEP_NS: u64 = 2_000_000;
const IDLE_STEP_NS: u64 = 10_000_000;
/// Wall-clock limits that keep a broken cell from hanging the campaign.
const ARM_TIMEOUT_S: f64 = 120.0;
const REARM_TIMEOUT_S: f64 = 60.0;

/// `--faults`: a campaign of no faults would report success having shown nothing.
fn at_least_one_fault(text: &str) -> Result<usize, String> {
    match text.parse::<usize>() {
        Ok(0) => Err("0 faults would show nothing; give at least 1".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(format!("{text:?} is not a count of faults: {e}")),
    }
}

/// The readers the campaign watches the cell with.
struct Probe {
    status: Every<ControllerStatus>,
    commands: Every<RobotCommand>,
    states: Every<RobotState>,
    screws: Latest<ScrewTable>,
    skeleton: Latest<KinectSkeleton>,
    mode: Latest<SupervisorMode>,
    last_status: Option<ControllerStatus>,
    last_state: Option<RobotState>,
}

fn judged<T: Payload>(
    session: &Session,
    config: &CellConfig,
    stream: &streams::Stream<T>,
) -> Result<Latest<T>> {
    let spec = stream.spec;
    Ok(session
        .node
        .latest(stream, config.staleness_budget_ns(spec))?
        .judging_data_age(config.data_age_budget_ns(spec)))
}

/// Whether `reader` holds a sample fresh in transport and data whose data is newer than
/// `after_ns`.
fn renewed<T: Payload>(reader: &mut Latest<T>, now: u64, after_ns: u64) -> bool {
    let transport = reader.poll(now).is_fresh();
    let budget = reader.data_age_budget_ns().unwrap_or(u64::MAX);
    reader.sample().is_some_and(|s| {
        let source = s.header().source_time_ns;
        transport && source > after_ns && now.saturating_sub(source) <= budget
    })
}

impl Probe {
    fn open(session: &Session, config: &CellConfig) -> Result<Probe> {
        Ok(Probe {
            status: session.node.every(&streams::CONTROLLER_STATUS)?,
            commands: session.node.every(&streams::ROBOT_COMMAND)?,
            states: session.node.every(&streams::ROBOT_STATE)?,
            screws: judged(session, config, &streams::VISION_SCREWS)?,
            skeleton: judged(session, config, &streams::KINECT_SKELETON)?,
            mode: judged(session, config, &streams::SUPERVISOR_MODE)?,
            last_status: None,
            last_state: None,
        })
    }

    /// Whether `stream` carries data newer than `after_ns` again, fresh.
    fn renewed(&mut self, stream: &StreamSpec, now: u64, after_ns: u64) -> bool {
        match stream.name {
            n if n == streams::VISION_SCREWS.spec.name => renewed(&mut self.screws, now, after_ns),
            n if n == streams::KINECT_SKELETON.spec.name => {
                renewed(&mut self.skeleton, now, after_ns)
            }
            n if n == streams::SUPERVISOR_MODE.spec.name => renewed(&mut self.mode, now, after_ns),
            _ => self
                .last_state
                .is_some_and(|s| s.header.source_time_ns > after_ns),
        }
    }

    /// Whether `stream` is stale now, in transport or data age, as the controller judges it
    /// (only the perception streams a mode needs; the others matter in every mode).
    fn stale(&mut self, stream: &StreamSpec, now: u64) -> bool {
        match stream.name {
            n if n == streams::VISION_SCREWS.spec.name => !renewed(&mut self.screws, now, 0),
            n if n == streams::KINECT_SKELETON.spec.name => !renewed(&mut self.skeleton, now, 0),
            _ => false,
        }
    }

    fn seeds(&mut self, now: u64) -> inject::Seeds {
        self.screws.poll(now);
        self.skeleton.poll(now);
        self.mode.poll(now);
        inject::Seeds {
            state: self.last_state,
            skeleton: self.skeleton.sample().copied(),
            screws: self.screws.sample().copied(),
            mode: self.mode.sample().copied(),
        }
    }

    fn mode(&self) -> Option<Mode> {
        self.last_status.and_then(|s| Mode::from_wire(s.mode))
    }

    fn latched(&self) -> Option<HaltReason> {
        self.last_status
            .filter(|s| s.halt_latched == 1)
            .and_then(|s| HaltReason::from_wire(s.halt_reason))
    }
}

/// The cell's clock, stepped by the campaign: its turn at the barrier on simulated time.
struct Driver<'a> {
    session: &'a mut Session,
    probe: Probe,
    shutdown: &'a Shutdown,
}

impl Driver<'_> {
    fn now(&self) -> u64 {
        self.session.now_ns()
    }

    /// Moves the cell on by `dt_ns` of its clock and drains every reader, handing what
    /// arrived to `seen` (when a fault is on).
    fn advance(&mut self, dt_ns: u64, mut seen: Option<&mut Watch>) -> Result<()> {
        if self.shutdown.requested().is_some() {
            bail!(Interrupted);
        }
        self.session.wait_for(dt_ns);
        if let Some(reason) = self.session.step()? {
            bail!("the cell stopped: {reason}");
        }
        let now = self.now();
        let probe = &mut self.probe;
        // The mode asked for first: the controller halts on it in the tick it arrives, so
        // the status of that tick may show the latch and never the mode.
        probe.mode.poll(now);
        if let Some(w) = seen.as_deref_mut() {
            let stale = probe.stale(w.cell.target.stream(), now);
            if let Some(m) = probe.mode.sample() {
                w.asked(m, stale);
            }
        }
        probe.status.drain(now, |s| {
            if let Some(w) = seen.as_deref_mut() {
                w.status(s);
            }
            probe.last_status = Some(*s);
        });
        probe.commands.drain(now, |c| {
            if let Some(w) = seen.as_deref_mut() {
                w.command(c);
            }
        });
        probe.states.drain(now, |s| {
            if let Some(w) = seen.as_deref_mut() {
                w.state(s);
            }
            probe.last_state = Some(*s);
        });
        Ok(())
    }

    fn idle(&mut self, seconds: f64) -> Result<()> {
        let until = self.now() + (seconds * 1e9) as u64;
        while self.now() < until {
            self.advance(IDLE_STEP_NS, None)?;
        }
        Ok(())
    }

    fn wait_armed(&mut self) -> Result<()> {
        let deadline = monotonic_ns() + (ARM_TIMEOUT_S * 1e9) as u64;
        while self.probe.last_status.is_none_or(|s| s.halt_latched == 1) {
            if monotonic_ns() > deadline {
                bail!(
                    "the controller never armed within {ARM_TIMEOUT_S} s of wall time (latch: {:?}); see the launcher's lines above",
                    self.probe.latched()
                );
            }
            self.advance(IDLE_STEP_NS, None)?;
        }
        Ok(())
    }

    /// A replayed sample taints every process that took it: all it publishes is marked
    /// replayed until it restarts. As an operator would, restart those readers
    /// of `stream` (SIGTERM; the launcher starts them again), not the controller.
    fn restart_tainted(&mut self, stream: &StreamSpec) {
        for reader in stream.readers.iter().filter(|r| **r != "controller") {
            if let Some(pid) = self.session.pid_of(reader) {
                // SAFETY: signalling a child of this campaign's launcher, by its pid.
                unsafe { libc::kill(pid, libc::SIGTERM) };
            }
        }
    }

    /// Asks for a re-arm of the latch until the controller takes it; false at the timeout.
    fn rearm(&mut self) -> Result<bool> {
        let mut request = self.session.node.publisher(&streams::OPERATOR_REARM)?;
        let deadline = monotonic_ns() + (REARM_TIMEOUT_S * 1e9) as u64;
        let mut next = 0;
        while monotonic_ns() < deadline {
            self.advance(IDLE_STEP_NS, None)?;
            let Some(latch) = self.probe.latched() else {
                return Ok(true);
            };
            let now = self.now();
            if now >= next {
                next = now + 300_000_000;
                request.publish(now, |r| r.fill(latch))?;
            }
        }
        Ok(false)
    }

    /// Publishes a re-arm marked replayed that names the latch, at standstill, and says
    /// whether the controller refused it (still latched 200 ms later, counted as replayed).
    fn replayed_rearm_refused(&mut self) -> Result<Option<bool>> {
        let Some((latch, before)) = self.probe.latched().zip(self.probe.last_status) else {
            return Ok(None);
        };
        let mut request = self.session.node.publisher(&streams::OPERATOR_REARM)?;
        request.mark_replayed();
        request.publish(self.now(), |r| r.fill(latch))?;
        self.idle(0.2)?;
        let after = self.probe.last_status.context("no controller/status")?;
        Ok(Some(
            after.halt_latched == 1
                && after.refused_rearms > before.refused_rearms
                && after.last_refusal == Refusal::ReplayedSample as u32,
        ))
    }
}

/// Ctrl-C or SIGTERM arrived.
#[derive(Debug)]
struct Interrupted;
impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("interrupted by a signal")
    }
}
impl std::error::Error for Interrupted {}

/// What the campaign saw while one fault was on.
struct Watch {
    cell: Cell,
    t_fault: u64,
    config_tip: shared_types::robot::Pose,
    detect: Option<(u64, u32)>,
    halt_cmd: Option<u64>,
    still: Option<u64>,
    /// When a status or the asked mode, before the latch, first showed a mode where the
    /// fault must not halt (for a must-halt fault: it became harmless) or must (for a
    /// must-not-halt one: a halt is then owed).
    mode_changed: Option<u64>,
    /// The supervisor's newest mode needs the broken input.
    asks_critical: bool,
    /// When, before the latch, the supervisor switched to a mode that needs the broken
    /// input while that input was stale, and to which mode.
    dead_start: Option<(u64, Mode)>,
    last_tip: Option<nalgebra::Point3<f64>>,
    travel_m: f64,
    q_dot_at_fault: Option<[f64; 7]>,
    fault_events: Option<(u32, u32)>,
    last_state_ns: u64,
}

impl Watch {
    fn new(cell: Cell, t_fault: u64, config: &CellConfig) -> Watch {
        Watch {
            cell,
            t_fault,
            config_tip: config.calibration.tool_in_flange.to_pose(),
            detect: None,
            halt_cmd: None,
            still: None,
            mode_changed: None,
            asks_critical: expected(cell.target, cell.kind, cell.mode) == Expect::Halt,
            dead_start: None,
            last_tip: None,
            travel_m: 0.0,
            q_dot_at_fault: None,
            fault_events: None,
            last_state_ns: 0,
        }
    }

    fn status(&mut self, s: &ControllerStatus) {
        let t = s.header.source_time_ns;
        if t < self.t_fault {
            return;
        }
        if self.detect.is_none() && s.halt_latched == 1 {
            self.detect = Some((t, s.halt_reason));
        }
        self.saw_mode(Mode::from_wire(s.mode), t);
    }

    /// The supervisor's newest mode (the one the controller's staleness checks follow), and
    /// whether the broken input is stale now.
    fn asked(&mut self, m: &SupervisorMode, input_stale: bool) {
        let t = m.header.source_time_ns;
        if t < self.t_fault {
            return;
        }
        let mode = Mode::from_wire(m.mode);
        self.saw_mode(mode, t);
        let critical = mode.is_some_and(|m| self.critical_in(m));
        // Entering a mode that needs an input already stale is a motion request the
        // supervisor had no data for, not the cell's answer to the fault.
        let started = critical && !self.asks_critical && input_stale && self.detect.is_none();
        if let Some(m) = mode.filter(|_| started && self.dead_start.is_none()) {
            self.dead_start = Some((t, m));
        }
        self.asks_critical = critical;
    }

    /// The fault must halt in `mode`.
    fn critical_in(&self, mode: Mode) -> bool {
        expected(self.cell.target, self.cell.kind, mode) == Expect::Halt
    }

    fn saw_mode(&mut self, mode: Option<Mode>, t: u64) {
        let injected = self.critical_in(self.cell.mode);
        if self.detect.is_none()
            && self.mode_changed.is_none()
            && mode.is_some_and(|m| self.critical_in(m) != injected)
        {
            self.mode_changed = Some(t);
        }
    }

    fn command(&mut self, c: &RobotCommand) {
        if self.halt_cmd.is_none()
            && c.flags & command_flags::FAULT_HALT != 0
            && c.header.source_time_ns >= self.t_fault
        {
            self.halt_cmd = Some(c.header.source_time_ns);
        }
    }

    fn state(&mut self, s: &RobotState) {
        // A rogue robot/state (the fault itself) is not the arm: its samples repeat an old
        // measurement or come marked replayed.
        let rogue = s.header.flags & header_flags::REPLAYED != 0
            || s.header.source_time_ns <= self.last_state_ns;
        if s.header.source_time_ns < self.t_fault || rogue {
            return;
        }
        self.last_state_ns = s.header.source_time_ns;
        self.q_dot_at_fault.get_or_insert(s.q_dot);
        let events = self
            .fault_events
            .get_or_insert((s.fault_events, s.fault_events));
        events.1 = s.fault_events;
        let tip: nalgebra::Point3<f64> = (link_frames(&JointVector::from(s.q)).flange()
            * self.config_tip)
            .translation
            .vector
            .into();
        // The stop's travel: from the fault to standstill.
        if self.still.is_none() {
            self.travel_m += self.last_tip.map_or(0.0, |p| (tip - p).norm());
        }
        self.last_tip = Some(tip);
        let at_rest = s.q_dot.iter().all(|v| v.abs() < STILL_RAD_S);
        if self.detect.is_some() && at_rest && self.still.is_none() {
            self.still = Some(s.header.source_time_ns);
        }
    }
}

/// The detection bound of a fault: the budget of what it breaks, plus one period of the
/// stream (its last sample may predate the fault by that much), plus one controller tick,
/// plus the VM's slack on real time.
fn bound_ns(config: &CellConfig, target: Target, kind: Kind, clock: ClockKind) -> u64 {
    let tick = (1e9 / config.controller.rate_hz) as u64;
    let slack = if clock == ClockKind::Realtime {
        VM_SLACK_NS
    } else {
        0
    };
    let stream = target.stream();
    let period = stream.period_ns();
    let budget = match kind {
        // The first rogue sample goes out once a live one came to copy, at the campaign's
        // next step.
        Kind::FrozenPublisher | Kind::BadSample => period + WATCH_STEP_NS,
        Kind::Stuck => config.data_age_budget_ns(stream).unwrap_or(0) + period,
        Kind::Kill | Kind::Freeze => config.staleness_budget_ns(stream).unwrap_or(0) + period,
        Kind::Starve => config.staleness_budget_ns(stream).unwrap_or(0) + period + STARVE_CYCLE_NS,
    };
    budget + tick + slack
}

/// The stop bound of the robot model: how far the tool tip can travel from the fault to
/// standstill, if every joint keeps accelerating at its limit from its speed at the fault
/// for the whole detection bound, and then stops jerk-limited, with the longest lever from
/// any joint's origin to the tip.
fn stop_bound_m(
    config: &CellConfig,
    limits: &JointLimits,
    q: &[f64; 7],
    q_dot: &[f64; 7],
    bound_ns: u64,
) -> f64 {
    let frames = link_frames(&JointVector::from(*q));
    let tip = (frames.flange() * config.calibration.tool_in_flange.to_pose())
        .translation
        .vector;
    let lever = frames
        .origins
        .iter()
        .chain(std::iter::once(&nalgebra::Vector3::zeros()))
        .map(|o| (tip - o).norm())
        .fold(0.0, f64::max);
    let t = bound_ns as f64 / 1e9;
    let angle: f64 = (0..7)
        .map(|j| {
            let (v_max, a, jerk) = (limits.v_max[j], limits.a_max[j], limits.j_max[j]);
            let v0 = q_dot[j].abs().min(v_max);
            let v1 = (v0 + a * t).min(v_max);
            let before = (v0 + v1) / 2.0 * t;
            let stop = v1 * v1 / (2.0 * a) + v1 * a / jerk;
            before + stop
        })
        .sum();
    lever * angle
}

/// The campaign's state across runs of the scenario.
struct Campaign<'a> {
    args: &'a ChaosArgs,
    config: CellConfig,
    clock: ClockKind,
    matrix: Matrix,
    rng: rand_chacha::ChaCha8Rng,
    records: Vec<Record>,
    unexpected: Vec<UnexpectedLatch>,
    bad_samples: usize,
    progress: Progress,
    runs: usize,
    /// `--only`: the faults to inject again, in one run, instead of drawing.
    plan: Option<Vec<Planned>>,
}

/// How one run of the scenario ended.
enum RunEnd {
    /// The scenario is over: start it again.
    Over { injected: usize },
    /// Every fault is done.
    Done,
}

impl Campaign<'_> {
    fn one_run(
        &mut self,
        ipc: &cell_runtime::node::IpcSettings,
        scenario: &Scenario,
        shutdown: &Shutdown,
    ) -> Result<RunEnd> {
        let options = StartOptions {
            arm: true,
            tap: None,
            clock: self.clock,
            pace_realtime: false,
        };
        let mut session = Session::start(
            &self.args.cell.config,
            &self.config,
            ipc,
            &self.args.scenario,
            options,
        )?;
        self.runs += 1;
        let result = Probe::open(&session, &self.config).and_then(|probe| {
            let mut driver = Driver {
                session: &mut session,
                probe,
                shutdown,
            };
            match self.plan.clone() {
                Some(plan) => self.inject_planned(&mut driver, &plan),
                None => self.inject_during(&mut driver, scenario),
            }
        });
        session.stop(match &result {
            Ok(RunEnd::Done) => "campaign done",
            Ok(RunEnd::Over { .. }) => "the scenario is over; the campaign starts it again",
            Err(_) => "the campaign stopped",
        });
        session.finish();
        result
    }

    fn inject_during(&mut self, d: &mut Driver<'_>, scenario: &Scenario) -> Result<RunEnd> {
        d.wait_armed()?;
        let t0 = d.now();
        let end = t0 + (scenario.scenario.timeout_s * 1e9) as u64;
        let screws = scenario.operator.insertions.len();
        let mut injected = 0;
        let mut next_ns = t0;
        loop {
            if self.records.len() >= self.args.faults {
                return Ok(RunEnd::Done);
            }
            let now = d.now();
            let all_touched = d.session.observer.touches.len() >= screws;
            if now >= end
                || (all_touched && d.probe.mode() == Some(Mode::Halt) && !self.wants(Mode::Halt))
            {
                return Ok(RunEnd::Over { injected });
            }
            d.advance(IDLE_STEP_NS, None)?;
            if self.rearm_unexpected(d)? {
                continue;
            }
            let Some(mode) = d.probe.mode() else { continue };
            // A fault lands on a cell in its steady state: no process waiting for a restart.
            if d.now() < next_ns || !d.session.all_running() || self.keep_free_for_ha(d, mode) {
                continue;
            }
            let Some(cell) = self.matrix.draw(mode, &mut self.rng) else {
                continue;
            };
            let variant = (cell.kind == Kind::BadSample).then(|| {
                self.bad_samples += 1;
                Variant::nth(self.bad_samples - 1)
            });
            let record = self.inject(d, cell, variant)?;
            self.matrix.drawn(cell);
            self.progress.fault(&record);
            self.records.push(record);
            injected += 1;
            next_ns = d.now() + (self.args.gap_s * 1e9) as u64;
        }
    }

    /// A latch nobody injected is a finding of its own, never a detection: records it and
    /// re-arms. Returns whether there was one.
    fn rearm_unexpected(&mut self, d: &mut Driver<'_>) -> Result<bool> {
        let Some(reason) = d.probe.latched() else {
            return Ok(false);
        };
        let t_s = d.now().saturating_sub(d.session.t0_ns()) as f64 / 1e9;
        self.progress.say(&format!(
            "the controller latched {reason:?} by itself at {t_s:.3} s"
        ));
        self.unexpected.push(UnexpectedLatch {
            t_s,
            reason: format!("{reason:?}"),
        });
        if !d.rearm()? {
            bail!("the controller stayed latched ({reason:?}) after an unexpected halt");
        }
        Ok(true)
    }

    /// `--only`: the planned faults of one run, each at its recorded time and in its
    /// recorded mode (a cell that went another way may reach it a little later).
    fn inject_planned(&mut self, d: &mut Driver<'_>, plan: &[Planned]) -> Result<RunEnd> {
        d.wait_armed()?;
        let last = plan.last().map(|p| p.number);
        for p in plan {
            let at = d.session.t0_ns() + (p.t_fault_s * 1e9).round() as u64;
            while d.now() < at {
                d.advance((at - d.now()).min(IDLE_STEP_NS), None)?;
                self.rearm_unexpected(d)?;
            }
            let give_up = d.now() + PLAN_SLIP_NS;
            let ready = |d: &Driver<'_>| {
                d.probe.mode() == Some(p.cell.mode)
                    && d.session.all_running()
                    && d.probe.latched().is_none()
            };
            while !ready(d) && d.now() < give_up {
                d.advance(WATCH_STEP_NS, None)?;
                self.rearm_unexpected(d)?;
            }
            let t_s = |t: u64| t.saturating_sub(d.session.t0_ns()) as f64 / 1e9;
            if !ready(d) {
                let why = format!(
                    "fault {} ({}): the cell was in {} from {:.3} s to {:.3} s, not in its recorded mode",
                    p.number,
                    p.describe(),
                    d.probe.mode().map_or("?", Mode::short_name),
                    p.t_fault_s,
                    t_s(d.now())
                );
                if Some(p.number) == last {
                    bail!("could not rerun {why}");
                }
                self.progress.say(&format!("skipped {why}"));
                continue;
            }
            if d.now() > at {
                self.progress.say(&format!(
                    "fault {} ({}) lands at {:.3} s, {:.0} ms after its recorded time",
                    p.number,
                    p.describe(),
                    t_s(d.now()),
                    (d.now() - at) as f64 / 1e6
                ));
            }
            let mut record = self.inject(d, p.cell, p.variant)?;
            record.campaign_fault = Some(p.number);
            self.progress.fault(&record);
            self.records.push(record);
        }
        // A latch soon after, once the record is closed, is the campaign's next finding.
        let until = d.now() + RERUN_AFTER_NS;
        while d.now() < until {
            d.advance(IDLE_STEP_NS, None)?;
            self.rearm_unexpected(d)?;
        }
        Ok(RunEnd::Done)
    }

    fn wants(&self, mode: Mode) -> bool {
        self.matrix.wanted_modes().contains(&mode)
    }

    /// HA is the rarest mode (the hand comes a few times a run, for a second or two), and a
    /// fault begun in Halt just before it would use the window up: while HA's cells are
    /// wanted, a hand in view in Halt keeps the campaign waiting for HA.
    fn keep_free_for_ha(&self, d: &mut Driver<'_>, mode: Mode) -> bool {
        if mode != Mode::Halt || !self.wants(Mode::HandApproach) {
            return false;
        }
        let now = d.now();
        d.probe.skeleton.poll(now).is_fresh()
            && d.probe.skeleton.sample().is_some_and(|k| k.tracked == 1)
    }

    fn inject(
        &mut self,
        d: &mut Driver<'_>,
        cell: Cell,
        variant: Option<Variant>,
    ) -> Result<Record> {
        let fault = Fault {
            cell,
            variant,
            expect: expected(cell.target, cell.kind, cell.mode),
            bound: bound_ns(&self.config, cell.target, cell.kind, self.clock),
            collisions_before: d.session.observer.collisions,
            t_fault: d.now(),
            wall_fault: monotonic_ns(),
            state: d.probe.last_state.context("no robot/state")?,
        };
        let mut watch = Watch::new(cell, fault.t_fault, &self.config);
        let seeds = d.probe.seeds(fault.t_fault);
        let mut inj = Injection::apply(
            d.session,
            cell.target,
            cell.kind,
            variant.unwrap_or(Variant::Nan),
            &seeds,
            fault.t_fault,
        )?;
        let held = fault.hold(d, &mut inj, &mut watch);
        let t_undo = d.now();
        inj.undo();
        held?;
        if variant == Some(Variant::Replayed) {
            d.restart_tainted(cell.target.stream());
        }
        let back = Back::wait(d, &mut watch, cell.target.stream(), t_undo)?;
        Ok(fault.record(&self.config, self.runs, &watch, &back, d))
    }
}

/// One fault as injected: what it must show, and the cell at the moment it began.
struct Fault {
    cell: Cell,
    variant: Option<Variant>,
    expect: Expect,
    /// The detection bound [ns].
    bound: u64,
    collisions_before: u64,
    /// When it began, on the cell's clock and on the wall [ns].
    t_fault: u64,
    wall_fault: u64,
    state: RobotState,
}

impl Fault {
    /// Holds the fault: until the halt and standstill, or for the whole bound and more when it
    /// must not halt (long enough that a critical one would have).
    fn hold(&self, d: &mut Driver<'_>, inj: &mut Injection, watch: &mut Watch) -> Result<()> {
        let hold_until = match self.expect {
            Expect::Halt => self.t_fault + DETECT_TIMEOUT_NS,
            Expect::NoHalt => self.t_fault + 2 * self.bound,
        };
        loop {
            d.advance(WATCH_STEP_NS, Some(watch))?;
            let now = d.now();
            inj.keep_going(now);
            let halted_still = match (watch.detect, watch.still) {
                (Some(_), Some(_)) => true,
                (Some((t, _)), None) => now > t + STILL_TIMEOUT_NS,
                _ => false,
            };
            let harmless = self.expect == Expect::Halt
                && watch.mode_changed.is_some()
                && now > self.t_fault + self.bound;
            if halted_still || harmless || now >= hold_until {
                return Ok(());
            }
        }
    }

    /// The fault's record, from what was watched and how the cell came back.
    fn record(
        &self,
        config: &CellConfig,
        run: usize,
        watch: &Watch,
        back: &Back,
        d: &Driver<'_>,
    ) -> Record {
        let (t_fault, cell) = (self.t_fault, self.cell);
        let stop_bound = stop_bound_m(
            config,
            &JointLimits::lwr4(),
            &self.state.q,
            &watch.q_dot_at_fault.unwrap_or(self.state.q_dot),
            self.bound,
        );
        let ms = |a: u64, b: u64| b.saturating_sub(a) as f64 / 1e6;
        let reason = watch.detect.and_then(|(_, r)| HaltReason::from_wire(r));
        let after = |t: u64| t.saturating_sub(t_fault);
        let outcome = Seen {
            expect: self.expect,
            bound_ns: self.bound,
            detect_ns: watch.detect.map(|(t, _)| after(t)),
            reason,
            mode_changed_ns: watch.mode_changed.map(after),
            dead_start_ns: watch.dead_start.map(|(t, _)| after(t)),
        }
        .outcome();
        let events = watch.fault_events.map_or(0, |(a, b)| b.saturating_sub(a)) as u64;
        Record {
            target: cell.target,
            kind: cell.kind,
            variant: self.variant,
            mode: cell.mode.short_name(),
            expected: self.expect,
            outcome,
            t_fault_s: t_fault.saturating_sub(d.session.t0_ns()) as f64 / 1e9,
            run,
            bound_ms: self.bound as f64 / 1e6,
            detect_ms: watch.detect.map(|(t, _)| ms(t_fault, t)),
            halt_cmd_ms: watch.halt_cmd.map(|t| ms(t_fault, t)),
            standstill_ms: watch.detect.zip(watch.still).map(|((d, _), s)| ms(d, s)),
            halt_reason: reason.map_or("none".into(), |r| format!("{r:?}")),
            held_up_ms: match back.halted {
                true => Some(ms(t_fault, back.t_back)),
                false => back.back_ns.map(|b| ms(t_fault, b)),
            },
            held_up_wall_ms: match back.halted {
                true => Some(ms(self.wall_fault, back.wall_back)),
                false => back.back_wall.map(|b| ms(self.wall_fault, b)),
            },
            travel_after_fault_mm: watch.travel_m * 1e3,
            stop_bound_mm: stop_bound * 1e3,
            collisions: d.session.observer.collisions - self.collisions_before,
            limit_violations: events,
            replayed_rearm_refused: back.replayed_rearm_refused,
            recovered: back.recovered,
            mode_changed_ms: watch.mode_changed.map(|t| ms(t_fault, t)),
            dead_start_ms: watch.dead_start.map(|(t, _)| ms(t_fault, t)),
            dead_start_mode: watch.dead_start.map(|(_, m)| m.short_name()),
            campaign_fault: None,
        }
    }
}

/// How the cell came back after a fault was undone.
struct Back {
    /// When the broken input carried new data again, on the cell's clock and the wall.
    back_ns: Option<u64>,
    back_wall: Option<u64>,
    halted: bool,
    replayed_rearm_refused: Option<bool>,
    recovered: bool,
    /// When the recovery ended, on the cell's clock and the wall.
    t_back: u64,
    wall_back: u64,
}

impl Back {
    /// Waits for new data on the broken input and, after a halt, re-arms: a re-arm marked
    /// replayed first, which must be refused, then a real one.
    fn wait(
        d: &mut Driver<'_>,
        watch: &mut Watch,
        stream: &StreamSpec,
        t_undo: u64,
    ) -> Result<Back> {
        let (mut back_ns, mut back_wall) = (None, None);
        let deadline = t_undo + RECOVER_TIMEOUT_NS;
        while d.now() < deadline {
            d.advance(WATCH_STEP_NS, Some(watch))?;
            if d.probe.renewed(stream, d.now(), t_undo) {
                back_ns = Some(d.now());
                back_wall = Some(monotonic_ns());
                break;
            }
        }
        // A rogue's last sample is younger than the restart window, so the live publisher's
        // next one counts as a change of publisher: let it come before re-arming.
        let window_s = (RESTART_PERIODS + 1) as f64 * stream.period_ns() as f64 / 1e9;
        d.idle(window_s)?;
        let halted = watch.detect.is_some() || d.probe.latched().is_some();
        let replayed_rearm_refused = match halted {
            true => d.replayed_rearm_refused()?,
            false => None,
        };
        let recovered = match halted {
            true => d.rearm()?,
            false => back_ns.is_some(),
        };
        Ok(Back {
            back_ns,
            back_wall,
            halted,
            replayed_rearm_refused,
            recovered,
            t_back: d.now(),
            wall_back: monotonic_ns(),
        })
    }
}

/// Starts the camera and the Kinect with their stuck-sensor switches (`--stuck-on-sigusr1`),
/// so that SIGUSR1 sticks them instead of ending them.
fn with_stuck_switches(config: &mut CellConfig) -> Result<()> {
    for name in [Target::Camera.process(), Target::Kinect.process()] {
        let p = config
            .launcher
            .processes
            .iter_mut()
            .find(|p| p.name == name)
            .with_context(|| format!("the config's [[launcher.process]] has no {name:?}, which the campaign injects stuck-sensor faults into"))?;
        let switch = "--stuck-on-sigusr1".to_string();
        if !p.args.contains(&switch) {
            p.args.push(switch);
        }
    }
    Ok(())
}

/// `--only`: the faults to inject again, from the campaign's chaos.json in `out`, which
/// must have run the same scenario, seed and clock, and whose draws up to the fault `matrix`
/// and the seed must give again.
fn rerun_plan(
    args: &ChaosArgs,
    out: &std::path::Path,
    only: Only,
    scenario: &Scenario,
    clock: ClockKind,
    matrix: &Matrix,
) -> Result<Vec<Planned>> {
    let path = out.join("chaos.json");
    let past = PastCampaign::load(&path)?;
    let (name, shown) = (&scenario.scenario.name, path.display());
    if past.scenario != *name || past.seed != args.seed || past.clock != clock.name() {
        bail!(
            "{shown} is a campaign of scenario {:?}, seed {}, {} time; this one is {name:?}, seed {}, {} time: give the campaign's own --scenario, --seed and clock",
            past.scenario,
            past.seed,
            past.clock,
            args.seed,
            clock.name()
        );
    }
    let number = past.number_of(only)?;
    if number > args.faults {
        bail!("--only {number} is past --faults {}", args.faults);
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed);
    past.draw_again(&mut matrix.clone(), &mut rng, number)
        .with_context(|| format!("{shown} and --seed {}", args.seed))?;
    let plan = past.plan(number)?;
    if let Some(p) = plan.last() {
        eprintln!(
            "chaos: rerunning fault {} of {shown} (seed {} draws faults 1 to {} again as recorded): {}, after the {} faults of its run before it",
            p.number,
            args.seed,
            p.number,
            p.describe(),
            plan.len() - 1
        );
    }
    Ok(plan)
}

/// Runs the campaign.
pub fn run(args: ChaosArgs) -> Result<i32> {
    if args.print_matrix {
        print!("{}", matrix::markdown());
        return Ok(0);
    }
    let campaign_out = args.out.clone().context("--out is needed")?;
    let shutdown = Shutdown::install()?;
    let (mut config, ipc) = args.cell.load()?;
    let scenario: Scenario = cell_runtime::config::load(&args.scenario)?;
    let clock = match (args.realtime, args.cell.clock) {
        (true, Some(ClockKind::Sim)) => bail!("--realtime and --clock sim contradict each other"),
        (true, _) | (_, Some(ClockKind::Realtime)) => ClockKind::Realtime,
        _ => ClockKind::Sim,
    };
    let kinds = if args.kinds.is_empty() {
        Kind::ALL.to_vec()
    } else {
        args.kinds.clone()
    };
    let targets = if args.targets.is_empty() {
        Target::ALL.to_vec()
    } else {
        args.targets.clone()
    };
    if kinds.contains(&Kind::Stuck) {
        with_stuck_switches(&mut config)?;
    }
    let matrix = Matrix::new(&targets, &kinds);
    if matrix.is_empty() {
        bail!("no reachable cell of the matrix among --targets {targets:?} x --kinds {kinds:?}");
    }
    let plan = match args.only {
        Some(only) => Some(rerun_plan(
            &args,
            &campaign_out,
            only,
            &scenario,
            clock,
            &matrix,
        )?),
        None => None,
    };
    let out = match plan.as_ref().and_then(|p| p.last()) {
        Some(p) => campaign_out.join(format!("only-{}", p.number)),
        None => campaign_out,
    };
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let faults = plan.as_ref().map_or(args.faults, Vec::len);
    // A rerun's records carry the run they come from.
    let runs = plan
        .iter()
        .flatten()
        .last()
        .map_or(0, |p| p.past.run.saturating_sub(1));
    let mut campaign = Campaign {
        args: &args,
        progress: Progress::new(faults, matrix.len()),
        config,
        clock,
        matrix,
        rng: rand_chacha::ChaCha8Rng::seed_from_u64(args.seed),
        records: Vec::new(),
        unexpected: Vec::new(),
        bad_samples: 0,
        runs,
        plan: plan.clone(),
    };
    let wall = monotonic_ns();
    let mut idle_runs = 0;
    let ended: Result<()> = loop {
        match campaign.one_run(&ipc, &scenario, &shutdown) {
            Ok(RunEnd::Done) => break Ok(()),
            Ok(RunEnd::Over { injected: 0 }) if idle_runs >= 1 => {
                break Err(anyhow::anyhow!(
                    "two whole runs of {} without a fault: the cell never reached {:?}, which the matrix's cells still need",
                    args.scenario.display(),
                    campaign.matrix.wanted_modes()
                ))
            }
            Ok(RunEnd::Over { injected }) => idle_runs = if injected == 0 { idle_runs + 1 } else { 0 },
            Err(e) => break Err(e),
        }
    };
    campaign.progress.done();
    let interrupted = ended.as_ref().err().is_some_and(|e| e.is::<Interrupted>());
    let runs = match plan {
        Some(_) => 1,
        None => campaign.runs,
    };
    let report = Report::new(
        &scenario.scenario.name,
        args.seed,
        clock,
        (monotonic_ns() - wall) as f64 / 1e9,
        runs,
        interrupted,
        &campaign.matrix,
        campaign.records,
        campaign.unexpected,
    );
    report.write(&out)?;
    println!("{}", report.line(&out));
    let rerun_passed = plan.as_ref().and_then(|p| p.last()).map(|p| {
        let again = report
            .records
            .iter()
            .find(|r| r.campaign_fault == Some(p.number));
        let ms = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.1} ms"));
        println!(
            "chaos: fault {} ({}): recorded {:?} (detect {}), rerun {} (detect {})",
            p.number,
            p.describe(),
            p.past.outcome,
            ms(p.past.detect_ms),
            again.map_or("not injected".into(), |r| format!("{:?}", r.outcome)),
            ms(again.and_then(|r| r.detect_ms))
        );
        again.is_some_and(|r| r.passed()) && report.unexpected_latches.is_empty()
    });
    match ended {
        Ok(()) => Ok(match rerun_passed.unwrap_or(report.clean()) {
            true => 0,
            false => 1,
        }),
        Err(e) if interrupted => {
            eprintln!("chaos: {e}; {} records written", report.records.len());
            Ok(130)
        }
        Err(e) => Err(e.context(format!(
            "the campaign stopped after {} faults (records so far in {})",
            report.records.len(),
            out.join("chaos.json").display()
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stop_bound_grows_with_speed_and_the_detection_bound() {
        let config: CellConfig =
            toml::from_str(include_str!("../../../../deploy/config/cell.toml")).unwrap();
        let limits = JointLimits::lwr4();
        let q = [0.37, -0.91, 1.22, -1.40, 0.24, 0.48, 0.63];
        let at_rest = stop_bound_m(&config, &limits, &q, &[0.0; 7], 0);
        assert_eq!(at_rest, 0.0);
        let slow = stop_bound_m(&config, &limits, &q, &[0.1; 7], 200_000_000);
        let fast = stop_bound_m(&config, &limits, &q, &[0.5; 7], 200_000_000);
        let later = stop_bound_m(&config, &limits, &q, &[0.1; 7], 400_000_000);
        assert!(
            0.0 < slow && slow < fast && slow < later,
            "{slow} {fast} {later}"
        );
    }

    #[test]
    fn bounds_add_the_budget_of_what_the_fault_breaks() {
        let config: CellConfig =
            toml::from_str(include_str!("../../../../deploy/config/cell.toml")).unwrap();
        let sim = |t, k| bound_ns(&config, t, k, ClockKind::Sim);
        let screws = streams::VISION_SCREWS.spec;
        assert_eq!(
            sim(Target::Camera, Kind::Kill),
            config.staleness_budget_ns(screws).unwrap() + screws.period_ns() + 1_000_000
        );
        assert!(sim(Target::Camera, Kind::Starve) > sim(Target::Camera, Kind::Kill));
        assert_eq!(
            bound_ns(&config, Target::Camera, Kind::Kill, ClockKind::Realtime),
            sim(Target::Camera, Kind::Kill) + VM_SLACK_NS
        );
        assert!(sim(Target::Kinect, Kind::Stuck) > sim(Target::Kinect, Kind::Kill));
    }
}
