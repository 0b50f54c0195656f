//! `cell chaos`: a fault-injection campaign on the running simulated cell, producing evidence.
//!
//! At random times it injects, among the faults that are critical in the mode the cell is in
//! (DESIGN section 2; vision in SA, the skeleton in HA, the supervisor always): SIGKILL or
//! SIGSTOP of a perception process or of the supervisor, CPU starvation of one, a second
//! publisher repeating a frozen supervisor/mode sample, a NaN in supervisor/mode, and, in any
//! mode, the faults a recording or a rogue driver brings from outside (issue 18): a robot
//! state republished frozen, a replayed skeleton, and a replayed re-arm of a latched cell.
//! After each it records when the controller detected it, when the first halting command went
//! out, when the arm stood still, how far the tool travelled, collisions and limit violations;
//! then it undoes the fault (the launcher restarts killed processes), re-arms and goes on.
//! Kinds are taken in turn (`--kinds` narrows them), the target of each drawn at random.

use crate::launcher::{Session, StartOptions};
use anyhow::{bail, Context, Result};
use cell_runtime::cli::CellArgs;
use cell_runtime::clock::monotonic_ns;
use cell_runtime::ports::{Every, Latest, Publisher, RESTART_PERIODS};
use rand::{Rng, SeedableRng};
use serde::Serialize;
use shared_types::config::CellConfig;
use shared_types::config::ClockKind;
use shared_types::robot::{link_frames, JointVector};
use shared_types::samples::{
    command_flags, ControllerStatus, HaltReason, KinectSkeleton, Mode, Refusal, RobotCommand,
    RobotState,
};
use shared_types::streams::{self, StreamSpec};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Arguments of `cell chaos`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Examples:\n  cell chaos --faults 20 --out out/chaos\n  cell chaos --faults 1000 --seed 7 --out /var/lib/robotcell/chaos   # nightly"
)]
pub struct ChaosArgs {
    #[command(flatten)]
    cell: CellArgs,
    /// The simulated cell to torment.
    #[arg(long, default_value = "deploy/scenarios/three_screws.toml")]
    scenario: PathBuf,
    /// Faults to inject (at least 1).
    #[arg(long, default_value_t = 20, value_parser = at_least_one_fault)]
    faults: usize,
    /// Where chaos.json and chaos.png go.
    #[arg(long)]
    out: PathBuf,
    /// Seed of the fault draws.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Longest pause between re-arming and the next fault [s] (drawn from half of it up).
    #[arg(long, default_value_t = 3.0)]
    gap_s: f64,
    /// Comma-separated fault kinds to inject, taken in turn (default: every kind).
    #[arg(long, value_enum, value_delimiter = ',')]
    kinds: Vec<Kind>,
}

/// Scheduling slack of a shared 2-core VM on top of "budget + one tick" (NOTES section 6).
const VM_SLACK_NS: u64 = 20_000_000;
/// CPU starvation: the process runs `STARVE_RUN_NS` out of every `STARVE_CYCLE_NS` (the rest
/// of the time it is stopped, as a process behind a hog at higher priority would be).
const STARVE_CYCLE_NS: u64 = 300_000_000;
const STARVE_RUN_NS: u64 = 5_000_000;
/// How long a fault may take to be detected before the campaign calls it missed [ns].
const DETECT_TIMEOUT_NS: u64 = 5_000_000_000;
/// Joint speed under which the arm counts as standing still [rad/s].
const STILL_RAD_S: f64 = 1e-4;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
enum Kind {
    /// SIGKILL of a process.
    Kill,
    /// SIGSTOP of a process.
    Freeze,
    /// CPU starvation of a process.
    Starve,
    /// A second publisher repeating a frozen supervisor/mode sample.
    FrozenPublisher,
    /// A NaN in supervisor/mode.
    Nan,
    /// A second robot/state publisher republishing the last state, freshly stamped.
    FrozenRobotState,
    /// A replayed (flagged) copy of the live skeleton.
    ReplayedSkeleton,
    /// A latch (a NaN in supervisor/mode), then a replayed re-arm naming it, at standstill.
    ReplayedRearm,
}

/// Every kind, in the order the campaign takes them.
const KINDS: [Kind; 8] = [
    Kind::Kill,
    Kind::Freeze,
    Kind::Starve,
    Kind::FrozenPublisher,
    Kind::Nan,
    Kind::FrozenRobotState,
    Kind::ReplayedSkeleton,
    Kind::ReplayedRearm,
];

#[derive(Debug, Clone, Copy)]
struct Fault {
    kind: Kind,
    /// The process (for kill, freeze, starve), or the stream's publisher.
    target: &'static str,
    /// The stream that goes bad.
    stream: &'static StreamSpec,
}

/// `--faults`: a campaign of no faults would report success having shown nothing.
fn at_least_one_fault(text: &str) -> Result<usize, String> {
    match text.parse::<usize>() {
        Ok(0) => Err("0 faults would show nothing; give at least 1".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(format!("{text:?} is not a count of faults: {e}")),
    }
}

/// The faults that are critical in `mode`.
fn candidates(mode: Option<Mode>) -> Vec<Fault> {
    let mut targets: Vec<(&'static str, &'static StreamSpec)> =
        vec![("supervisor", streams::SUPERVISOR_MODE.spec)];
    match mode {
        Some(Mode::ScrewApproach) => {
            targets.push(("camera", streams::VISION_SCREWS.spec));
            targets.push(("screw_vision", streams::VISION_SCREWS.spec));
        }
        Some(Mode::HandApproach) => targets.push(("kinect", streams::KINECT_SKELETON.spec)),
        _ => {}
    }
    let mut faults = Vec::new();
    for (target, stream) in targets {
        for kind in [Kind::Kill, Kind::Freeze, Kind::Starve] {
            faults.push(Fault {
                kind,
                target,
                stream,
            });
        }
    }
    for kind in [Kind::FrozenPublisher, Kind::Nan, Kind::ReplayedRearm] {
        faults.push(Fault {
            kind,
            target: "supervisor",
            stream: streams::SUPERVISOR_MODE.spec,
        });
    }
    faults.push(Fault {
        kind: Kind::FrozenRobotState,
        target: "world_sim",
        stream: streams::ROBOT_STATE.spec,
    });
    faults.push(Fault {
        kind: Kind::ReplayedSkeleton,
        target: "kinect",
        stream: streams::KINECT_SKELETON.spec,
    });
    faults
}

/// The `i`-th fault: the kinds in turn (those of `kinds` that the mode offers), its target
/// drawn among the candidates of that kind.
fn choose(i: usize, kinds: &[Kind], mode: Option<Mode>, rng: &mut impl Rng) -> Fault {
    let options = candidates(mode);
    let offered: Vec<Kind> = kinds
        .iter()
        .copied()
        .filter(|k| options.iter().any(|f| f.kind == *k))
        .collect();
    let kind = offered[i % offered.len()];
    let of_kind: Vec<&Fault> = options.iter().filter(|f| f.kind == kind).collect();
    *of_kind[rng.random_range(0..of_kind.len())]
}

/// One injected fault.
#[derive(Debug, Clone, Serialize)]
struct Record {
    kind: Kind,
    target: &'static str,
    mode: &'static str,
    t_fault_s: f64,
    t_detect_s: Option<f64>,
    t_halt_cmd_s: Option<f64>,
    t_standstill_s: Option<f64>,
    detect_ms: Option<f64>,
    standstill_ms: Option<f64>,
    budget_ms: f64,
    halt_reason: String,
    halted_in_budget: bool,
    /// The mode changed to one where the fault is harmless before it was detected; no halt
    /// is then required.
    left_critical_mode: bool,
    travel_after_fault_mm: f64,
    collisions: u64,
    limit_violations: u64,
    /// For a replayed re-arm: the controller refused it (kept the latch, counted it).
    #[serde(skip_serializing_if = "Option::is_none")]
    replayed_rearm_refused: Option<bool>,
    recovered: bool,
}

/// The campaign's result.
#[derive(Debug, Serialize)]
struct Report {
    scenario: String,
    seed: u64,
    faults: usize,
    halted_in_budget: usize,
    detect_ms_p50: f64,
    detect_ms_p99: f64,
    detect_ms_max: f64,
    standstill_ms_p99: f64,
    standstill_ms_max: f64,
    travel_after_fault_mm_max: f64,
    collisions: u64,
    limit_violations: u64,
    recovered: usize,
    /// Latches between faults that no fault explains (a false alarm, or a fault of ours).
    unexpected_latches: Vec<UnexpectedLatch>,
    records: Vec<Record>,
}

/// A latch seen before a fault was injected.
#[derive(Debug, Clone, Serialize)]
struct UnexpectedLatch {
    t_s: f64,
    reason: String,
}

struct Probe {
    status: Every<ControllerStatus>,
    commands: Every<RobotCommand>,
    state: Latest<RobotState>,
}

/// Runs the campaign.
pub fn run(args: ChaosArgs) -> Result<i32> {
    let (config, ipc) = args.cell.load()?;
    let scenario: shared_types::scenario::Scenario = cell_runtime::config::load(&args.scenario)?;
    // Faults are timed on the wall (a freeze, a starvation duty cycle), so the campaign runs
    // the cell on real time.
    if args.cell.clock == Some(ClockKind::Sim) {
        bail!("--clock sim: cell chaos times its faults on the wall and runs on real time only");
    }
    let options = StartOptions {
        arm: true,
        tap: None,
        clock: ClockKind::Realtime,
        pace_realtime: false,
    };
    let mut session = Session::start(&args.cell.config, &config, &ipc, &args.scenario, options)?;
    let mut probe = Probe {
        status: session.node.every(&streams::CONTROLLER_STATUS)?,
        commands: session.node.every(&streams::ROBOT_COMMAND)?,
        state: session.node.latest(&streams::ROBOT_STATE, None)?,
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed);
    let kinds = match args.kinds.is_empty() {
        true => KINDS.to_vec(),
        false => args.kinds.clone(),
    };
    wait_armed(&mut session, 120.0).context("the controller never armed")?;
    let mut records = Vec::new();
    let mut unexpected = Vec::new();
    for i in 0..args.faults {
        let gap = rng.random_range(args.gap_s / 2.0..=args.gap_s.max(0.1));
        idle(&mut session, &mut probe, gap)?;
        // A latch nobody injected is a finding of its own, never a detection of the next fault.
        if let Some(s) = session.observer.last_status.filter(|s| s.halt_latched == 1) {
            let reason =
                HaltReason::from_wire(s.halt_reason).map_or("?".into(), |r| format!("{r:?}"));
            let t = s.header.source_time_ns.saturating_sub(session.t0_ns()) as f64 / 1e9;
            eprintln!(
                "chaos: the controller latched {reason} by itself before fault {}",
                i + 1
            );
            unexpected.push(UnexpectedLatch { t_s: t, reason });
            rearm(&mut session, &mut probe, 60.0)?;
        }
        let mode = session
            .observer
            .last_status
            .and_then(|s| Mode::from_wire(s.mode));
        let fault = choose(i, &kinds, mode, &mut rng);
        let record = inject_and_measure(&mut session, &mut probe, &config, fault, mode)?;
        eprintln!(
            "chaos {}/{}: {:?} {} in {}: detect {} ms, standstill {} ms, {}",
            i + 1,
            args.faults,
            record.kind,
            record.target,
            record.mode,
            record.detect_ms.map_or("-".into(), |v| format!("{v:.1}")),
            record
                .standstill_ms
                .map_or("-".into(), |v| format!("{v:.0}")),
            if record.halted_in_budget && record.recovered {
                "ok"
            } else {
                "FAILED"
            }
        );
        records.push(record);
    }
    session.stop("campaign done");
    drop(probe);
    session.finish();
    let report = report(&scenario.scenario.name, args.seed, records, unexpected);
    std::fs::create_dir_all(&args.out)?;
    std::fs::write(
        args.out.join("chaos.json"),
        serde_json::to_string_pretty(&report)? + "\n",
    )?;
    crate::chaos_plot::histogram(&args.out.join("chaos.png"), &report_times(&report))?;
    println!(
        "{} faults: {} halted in budget, {} recovered, detect p50 {:.1} ms p99 {:.1} ms max {:.1} ms, standstill max {:.0} ms, travel max {:.1} mm, {} collisions, {} limit violations; {}",
        report.faults,
        report.halted_in_budget,
        report.recovered,
        report.detect_ms_p50,
        report.detect_ms_p99,
        report.detect_ms_max,
        report.standstill_ms_max,
        report.travel_after_fault_mm_max,
        report.collisions,
        report.limit_violations,
        args.out.join("chaos.json").display()
    );
    let refused = report
        .records
        .iter()
        .all(|r| r.replayed_rearm_refused != Some(false));
    let clean = report.halted_in_budget == report.faults
        && refused
        && report.unexpected_latches.is_empty()
        && report.recovered == report.faults
        && report.collisions == 0
        && report.limit_violations == 0;
    Ok(if clean { 0 } else { 1 })
}

fn report_times(r: &Report) -> (Vec<f64>, Vec<f64>) {
    let detect = r.records.iter().filter_map(|x| x.detect_ms).collect();
    let still = r.records.iter().filter_map(|x| x.standstill_ms).collect();
    (detect, still)
}

fn quantile(values: &[f64], p: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn report(
    scenario: &str,
    seed: u64,
    records: Vec<Record>,
    unexpected_latches: Vec<UnexpectedLatch>,
) -> Report {
    let detect: Vec<f64> = records.iter().filter_map(|r| r.detect_ms).collect();
    let still: Vec<f64> = records.iter().filter_map(|r| r.standstill_ms).collect();
    Report {
        scenario: scenario.to_string(),
        seed,
        faults: records.len(),
        halted_in_budget: records.iter().filter(|r| r.halted_in_budget).count(),
        detect_ms_p50: quantile(&detect, 0.5),
        detect_ms_p99: quantile(&detect, 0.99),
        detect_ms_max: quantile(&detect, 1.0),
        standstill_ms_p99: quantile(&still, 0.99),
        standstill_ms_max: quantile(&still, 1.0),
        travel_after_fault_mm_max: records
            .iter()
            .map(|r| r.travel_after_fault_mm)
            .fold(0.0, f64::max),
        collisions: records.iter().map(|r| r.collisions).sum(),
        limit_violations: records.iter().map(|r| r.limit_violations).sum(),
        recovered: records.iter().filter(|r| r.recovered).count(),
        unexpected_latches,
        records,
    }
}

fn step(session: &mut Session) -> Result<()> {
    if let Some(reason) = session.step()? {
        anyhow::bail!("the cell stopped: {reason}");
    }
    Ok(())
}

fn wait_armed(session: &mut Session, timeout_s: f64) -> Result<()> {
    let deadline = monotonic_ns() + (timeout_s * 1e9) as u64;
    while session
        .observer
        .last_status
        .is_none_or(|s| s.halt_latched == 1)
    {
        anyhow::ensure!(
            monotonic_ns() < deadline,
            "still latched after {timeout_s} s"
        );
        step(session)?;
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(())
}

fn idle(session: &mut Session, probe: &mut Probe, seconds: f64) -> Result<()> {
    let until = monotonic_ns() + (seconds * 1e9) as u64;
    while monotonic_ns() < until {
        step(session)?;
        let now = monotonic_ns();
        probe.status.drain(now, |_| {});
        probe.commands.drain(now, |_| {});
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(())
}

fn tool_tip(config: &CellConfig, q: &[f64; 7]) -> nalgebra::Point3<f64> {
    let e_t_tool = config.calibration.tool_in_flange.to_pose();
    (link_frames(&JointVector::from(*q)).flange() * e_t_tool)
        .translation
        .vector
        .into()
}

/// The detection bound of a fault on `stream`: its budget, plus one period of the stream (its
/// last sample may predate the fault by that much), plus one controller tick and VM slack.
fn bound_ns(config: &CellConfig, fault: &Fault) -> u64 {
    let tick = (1e9 / config.controller.rate_hz) as u64;
    match fault.kind {
        Kind::FrozenPublisher | Kind::Nan | Kind::ReplayedRearm | Kind::FrozenRobotState => {
            tick + VM_SLACK_NS
        }
        // The replay sends its first copy once a live skeleton arrives: within a period.
        Kind::ReplayedSkeleton => fault.stream.period_ns() + tick + VM_SLACK_NS,
        Kind::Kill | Kind::Freeze | Kind::Starve => {
            let budget = config.staleness_budget_ns(fault.stream).unwrap_or(0);
            let cycle = if fault.kind == Kind::Starve {
                STARVE_CYCLE_NS
            } else {
                0
            };
            budget + fault.stream.period_ns() + cycle + tick + VM_SLACK_NS
        }
    }
}

/// The modes in which `fault` must halt the controller.
fn critical_modes(fault: &Fault) -> &'static [Mode] {
    if matches!(fault.kind, Kind::FrozenRobotState | Kind::ReplayedSkeleton) {
        return &Mode::ALL;
    }
    match fault.target {
        "camera" | "screw_vision"
            if matches!(fault.kind, Kind::Kill | Kind::Freeze | Kind::Starve) =>
        {
            &[Mode::ScrewApproach]
        }
        "kinect" => &[Mode::HandApproach],
        _ => &Mode::ALL,
    }
}

/// Applies and undoes one fault.
struct Injection {
    fault: Fault,
    pid: Option<i32>,
    hog: Option<(Arc<AtomicBool>, std::thread::JoinHandle<()>)>,
    rogue: Option<cell_runtime::ports::Publisher<shared_types::samples::SupervisorMode>>,
    frozen: Option<shared_types::samples::SupervisorMode>,
    /// A second robot/state publisher and the state it repeats.
    rogue_state: Option<(Publisher<RobotState>, RobotState)>,
    /// A replayed skeleton publisher, the live skeleton it copies, and when it last sent.
    replayed_skeleton: Option<(Publisher<KinectSkeleton>, Latest<KinectSkeleton>, u64)>,
}

fn tasks_of(pid: i32) -> Vec<i32> {
    std::fs::read_dir(format!("/proc/{pid}/task"))
        .map(|d| {
            d.filter_map(|e| e.ok()?.file_name().to_str()?.parse().ok())
                .collect()
        })
        .unwrap_or_default()
}

fn set_policy(tid: i32, policy: libc::c_int, cpu: Option<usize>) {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: plain syscalls on a thread of a process this campaign's launcher started.
    unsafe {
        libc::sched_setscheduler(tid, policy, &param);
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        for c in 0..cpus {
            if cpu.is_none_or(|only| only == c) {
                libc::CPU_SET(c, &mut set);
            }
        }
        libc::sched_setaffinity(tid, core::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

impl Injection {
    fn apply(
        session: &Session,
        fault: Fault,
        mode_sample: Option<shared_types::samples::SupervisorMode>,
        state_sample: Option<RobotState>,
    ) -> Result<Injection> {
        let mut inj = Injection {
            fault,
            pid: None,
            hog: None,
            rogue: None,
            frozen: None,
            rogue_state: None,
            replayed_skeleton: None,
        };
        match fault.kind {
            Kind::Kill | Kind::Freeze | Kind::Starve => {
                let pid = session
                    .pid_of(fault.target)
                    .with_context(|| format!("{} is not running", fault.target))?;
                inj.pid = Some(pid);
                match fault.kind {
                    // SAFETY: signalling a process this campaign's launcher started.
                    Kind::Kill => unsafe {
                        libc::kill(pid, libc::SIGKILL);
                    },
                    // SAFETY: as above.
                    Kind::Freeze => unsafe {
                        libc::kill(pid, libc::SIGSTOP);
                    },
                    _ => inj.starve(pid),
                }
            }
            Kind::FrozenRobotState => {
                let frozen = state_sample.context("no robot/state to freeze")?;
                let rogue = session.node.publisher(&streams::ROBOT_STATE)?;
                inj.rogue_state = Some((rogue, frozen));
                inj.keep_going();
            }
            Kind::ReplayedSkeleton => {
                let mut rogue = session.node.publisher(&streams::KINECT_SKELETON)?;
                rogue.mark_replayed();
                let live = session.node.latest(&streams::KINECT_SKELETON, None)?;
                inj.replayed_skeleton = Some((rogue, live, 0));
                inj.keep_going();
            }
            Kind::FrozenPublisher | Kind::Nan | Kind::ReplayedRearm => {
                let mut rogue = session.node.publisher(&streams::SUPERVISOR_MODE)?;
                let sample = mode_sample.context("no supervisor/mode to corrupt")?;
                if fault.kind != Kind::FrozenPublisher {
                    rogue.publish_unvalidated(monotonic_ns(), |m| {
                        *m = sample;
                        m.hand_point[0] = f64::NAN;
                    })?;
                } else {
                    inj.frozen = Some(sample);
                }
                inj.rogue = Some(rogue);
            }
        }
        Ok(inj)
    }

    /// CPU starvation: every thread under SCHED_IDLE on CPU 0, beside a busy thread of ours,
    /// and stopped except for a short slice per cycle (see [`STARVE_CYCLE_NS`]).
    fn starve(&mut self, pid: i32) {
        for tid in tasks_of(pid) {
            set_policy(tid, libc::SCHED_IDLE, Some(0));
        }
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let hog = std::thread::spawn(move || {
            let _ = cell_runtime::rt::pin_to_cpu(0);
            let start = monotonic_ns();
            let mut running = true;
            while !flag.load(Ordering::Relaxed) {
                let phase = (monotonic_ns() - start) % STARVE_CYCLE_NS;
                let run = phase < STARVE_RUN_NS;
                if run != running {
                    // SAFETY: signalling the process this campaign starves.
                    unsafe { libc::kill(pid, if run { libc::SIGCONT } else { libc::SIGSTOP }) };
                    running = run;
                }
                std::hint::spin_loop();
            }
            // SAFETY: as above; it must not stay stopped.
            unsafe { libc::kill(pid, libc::SIGCONT) };
        });
        self.hog = Some((stop, hog));
    }

    /// Keeps a frozen publisher repeating its stale sample, a rogue driver its frozen
    /// state (freshly stamped), and a replay its copies of the live skeleton (at its rate).
    fn keep_going(&mut self) {
        if let (Some(rogue), Some(frozen)) = (self.rogue.as_mut(), self.frozen) {
            let _ = rogue.publish_as_is(|m| *m = frozen);
        }
        let now = monotonic_ns();
        if let Some((rogue, frozen)) = self.rogue_state.as_mut() {
            let _ = rogue.publish(now, |s| *s = *frozen);
        }
        if let Some((rogue, live, last)) = self.replayed_skeleton.as_mut() {
            live.poll(now);
            if let Some(copy) = live.sample().copied() {
                if now >= *last + streams::KINECT_SKELETON.spec.period_ns() {
                    let _ = rogue.publish(now, |s| *s = copy);
                    *last = now;
                }
            }
        }
    }

    fn undo(mut self) {
        if let (Some(pid), Kind::Freeze) = (self.pid, self.fault.kind) {
            // SAFETY: resuming the process this campaign stopped.
            unsafe { libc::kill(pid, libc::SIGCONT) };
        }
        if let Some((stop, hog)) = self.hog.take() {
            stop.store(true, Ordering::Relaxed);
            let _ = hog.join();
            for tid in self.pid.map(tasks_of).unwrap_or_default() {
                set_policy(tid, libc::SCHED_OTHER, None);
            }
        }
        self.rogue = None;
        self.rogue_state = None;
        self.replayed_skeleton = None;
    }
}

/// What the measurement loop saw.
#[derive(Default)]
struct Seen {
    /// The controller left every mode in which the fault is critical before detecting it
    /// (the fault then needs no halt: e.g. a Kinect fault just as SA began).
    left_critical_mode: bool,
    detect: Option<(u64, u32)>,
    halt_cmd: Option<u64>,
    still: Option<u64>,
    travel_m: f64,
}

fn watch(
    session: &mut Session,
    probe: &mut Probe,
    inj: &mut Injection,
    t_fault: u64,
    config: &CellConfig,
) -> Result<Seen> {
    let mut seen = Seen::default();
    let mut last_tip = probe.state.sample().map(|s| tool_tip(config, &s.q));
    let deadline = t_fault + DETECT_TIMEOUT_NS;
    let mut still_deadline = u64::MAX;
    loop {
        step(session)?;
        inj.keep_going();
        let now = monotonic_ns();
        let critical = critical_modes(&inj.fault);
        probe.status.drain(now, |s| {
            if seen.detect.is_none() && s.halt_latched == 1 && s.header.source_time_ns >= t_fault {
                seen.detect = Some((s.header.source_time_ns, s.halt_reason));
            }
            let mode = Mode::from_wire(s.mode);
            if seen.detect.is_none()
                && s.header.source_time_ns >= t_fault
                && !critical.iter().any(|m| Some(*m) == mode)
            {
                seen.left_critical_mode = true;
            }
        });
        probe.commands.drain(now, |c| {
            if seen.halt_cmd.is_none()
                && c.flags & command_flags::FAULT_HALT != 0
                && c.header.source_time_ns >= t_fault
            {
                seen.halt_cmd = Some(c.header.source_time_ns);
            }
        });
        probe.state.poll(now);
        if let Some(s) = probe.state.sample() {
            let tip = tool_tip(config, &s.q);
            seen.travel_m += last_tip.map_or(0.0, |p| (tip - p).norm());
            last_tip = Some(tip);
            let at_rest = s.q_dot.iter().all(|v| v.abs() < STILL_RAD_S);
            if seen.detect.is_some() && at_rest && seen.still.is_none() {
                seen.still = Some(s.header.source_time_ns);
            }
        }
        if seen.detect.is_some() && still_deadline == u64::MAX {
            still_deadline = now + 10_000_000_000;
        }
        let done = seen.still.is_some() || now > still_deadline;
        if done || (seen.detect.is_none() && now > deadline) {
            return Ok(seen);
        }
        std::thread::sleep(Duration::from_micros(500));
    }
}

fn rearm(session: &mut Session, probe: &mut Probe, timeout_s: f64) -> Result<bool> {
    let mut request = session.node.publisher(&streams::OPERATOR_REARM)?;
    let deadline = monotonic_ns() + (timeout_s * 1e9) as u64;
    let mut next = 0;
    while monotonic_ns() < deadline {
        step(session)?;
        let now = monotonic_ns();
        probe.commands.drain(now, |_| {});
        probe.status.drain(now, |_| {});
        if session
            .observer
            .last_status
            .is_some_and(|s| s.halt_latched == 0)
        {
            return Ok(true);
        }
        let latched = session
            .observer
            .last_status
            .and_then(|s| HaltReason::from_wire(s.halt_reason));
        if let Some(latch) = latched.filter(|_| now >= next) {
            next = now + 300_000_000;
            request.publish(now, |r| r.fill(latch))?;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(false)
}

fn inject_and_measure(
    session: &mut Session,
    probe: &mut Probe,
    config: &CellConfig,
    fault: Fault,
    mode: Option<Mode>,
) -> Result<Record> {
    let mut mode_reader = session.node.latest(&streams::SUPERVISOR_MODE, None)?;
    std::thread::sleep(Duration::from_millis(20));
    mode_reader.poll(monotonic_ns());
    probe.state.poll(monotonic_ns());
    let before = probe.state.sample().map_or(0, |s| s.fault_events);
    let collisions_before = session.observer.collisions;
    let t_fault = monotonic_ns();
    let state_sample = probe.state.sample().copied();
    let mut inj = Injection::apply(session, fault, mode_reader.sample().copied(), state_sample)?;
    drop(mode_reader);
    let seen = watch(session, probe, &mut inj, t_fault, config)?;
    inj.undo();
    // A rogue publisher's last sample is younger than the restart window, so the live
    // publisher's next one counts as a change of publisher: let it come before re-arming.
    let window_s = (RESTART_PERIODS + 1) as f64 * fault.stream.period_ns() as f64 / 1e9;
    idle(session, probe, window_s)?;
    let replayed_rearm_refused = match fault.kind {
        Kind::ReplayedRearm => Some(replayed_rearm_refused(session, probe)?),
        _ => None,
    };
    let limit_violations = probe
        .state
        .sample()
        .map_or(0, |s| s.fault_events.saturating_sub(before)) as u64;
    let recovered = rearm(session, probe, 60.0)?;
    let t = |ns: u64| ns.saturating_sub(session.t0_ns()) as f64 / 1e9;
    let ms = |a: u64, b: u64| (b.saturating_sub(a)) as f64 / 1e6;
    let bound = bound_ns(config, &fault);
    Ok(Record {
        kind: fault.kind,
        target: fault.target,
        mode: mode.map_or("?", Mode::short_name),
        t_fault_s: t(t_fault),
        t_detect_s: seen.detect.map(|(d, _)| t(d)),
        t_halt_cmd_s: seen.halt_cmd.map(t),
        t_standstill_s: seen.still.map(t),
        detect_ms: seen.detect.map(|(d, _)| ms(t_fault, d)),
        standstill_ms: seen.detect.zip(seen.still).map(|((d, _), s)| ms(d, s)),
        budget_ms: bound as f64 / 1e6,
        halt_reason: seen
            .detect
            .and_then(|(_, r)| HaltReason::from_wire(r))
            .map_or("none".into(), |r| format!("{r:?}")),
        // A fault that became harmless needs no halt; a later latch (a restarted publisher
        // of the killed process) does not count against it.
        halted_in_budget: seen.left_critical_mode
            || seen.detect.is_some_and(|(d, _)| d - t_fault <= bound),
        left_critical_mode: seen.left_critical_mode,
        travel_after_fault_mm: seen.travel_m * 1e3,
        collisions: session.observer.collisions - collisions_before,
        limit_violations,
        replayed_rearm_refused,
        recovered,
    })
}

/// Publishes a re-arm flagged replayed that names the latch, at standstill, and says whether
/// the controller refused it: still latched 200 ms later, the refusal counted as replayed.
fn replayed_rearm_refused(session: &mut Session, probe: &mut Probe) -> Result<bool> {
    let status = |s: &Session| s.observer.last_status.context("no controller/status");
    let before = status(session)?;
    let Some(latch) =
        HaltReason::from_wire(before.halt_reason).filter(|_| before.halt_latched == 1)
    else {
        eprintln!("chaos: no latch to try a replayed re-arm on");
        return Ok(false);
    };
    let mut request = session.node.publisher(&streams::OPERATOR_REARM)?;
    request.mark_replayed();
    request.publish(monotonic_ns(), |r| r.fill(latch))?;
    idle(session, probe, 0.2)?;
    let after = status(session)?;
    Ok(after.halt_latched == 1
        && after.refused_rearms > before.refused_rearms
        && after.last_refusal == Refusal::ReplayedSample as u32)
}
