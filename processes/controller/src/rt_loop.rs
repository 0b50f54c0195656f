//! One tick of the RT process: read every input without blocking, run [`CellController`], and
//! hand the command and status to the publishing thread.
//!
//! iceoryx2 0.10 allocates a small reference count on every loan (`Publisher::loan_uninit`,
//! found by `tests/controller/rt_loop_no_alloc.rs`), so the RT thread never publishes itself:
//! it writes into a wait-free triple buffer and unparks the publishing thread, which owns the
//! output ports. Reading (`Latest::poll`) does not allocate and stays on the RT thread.
//! Nothing on the RT side allocates, locks, logs or blocks.

use crate::cell::{CellController, CellInputs, CriticalCounts, Input, TickOutcome};
use cell_runtime::clock::Tick;
use cell_runtime::ports::{Freshness, Latest, PublishError, Publisher};
use cell_runtime::rt::LatencyHistogram;
use shared_types::samples::{
    ControllerStatus, KinectSkeleton, Payload, RearmRequest, RobotCommand, RobotState, RtReport,
    ScrewTable, SupervisorMode,
};

/// The controller's input ports, every one opened before the loop starts.
#[derive(Debug)]
pub struct InputPorts {
    /// robot/state.
    pub state: Latest<RobotState>,
    /// supervisor/mode.
    pub mode: Latest<SupervisorMode>,
    /// vision/screws.
    pub screws: Latest<ScrewTable>,
    /// kinect/skeleton (only whether it is fresh: publish and capture time within budget).
    pub skeleton: Latest<KinectSkeleton>,
    /// operator/rearm.
    pub rearm: Latest<RearmRequest>,
}

/// The controller's output ports, owned by the publishing thread.
#[derive(Debug)]
pub struct OutputPorts {
    /// robot/command.
    pub command: Publisher<RobotCommand>,
    /// controller/status.
    pub status: Publisher<ControllerStatus>,
}

/// What one tick hands to the publishing thread.
#[derive(Debug, Clone, Copy)]
pub struct TickOutputs {
    /// The tick's time [ns]; 0 before the first command.
    pub time_ns: u64,
    /// The tick's deadline in the loop's schedule [ns]: the command's source time, so the
    /// robot side can count the periods of motion between two commands (wake-up jitter and
    /// the ticks the publishing thread missed do not blur it).
    pub deadline_ns: u64,
    /// The joint command.
    pub command: RobotCommand,
    /// The status.
    pub status: ControllerStatus,
}

impl Default for TickOutputs {
    fn default() -> Self {
        TickOutputs {
            time_ns: 0,
            deadline_ns: 0,
            command: bytemuck::Zeroable::zeroed(),
            status: bytemuck::Zeroable::zeroed(),
        }
    }
}

impl OutputPorts {
    /// Publishes one tick's outputs (the publishing thread; allocates inside iceoryx2).
    pub fn publish(&mut self, out: &TickOutputs) -> Result<(), PublishError> {
        // The publisher stamps the headers after the fill.
        self.command
            .publish(out.deadline_ns, |c| *c = out.command)?;
        self.status.publish(out.time_ns, |s| *s = out.status)?;
        Ok(())
    }
}

/// Loop statistics, published in controller/status.
#[derive(Debug, Clone, Copy, Default)]
pub struct LoopStats {
    /// Wake-up latencies.
    pub wakeup: LatencyHistogram,
    /// Ticks run.
    pub ticks: u64,
    /// Ticks that woke a period late or computed longer than a period.
    pub overruns: u64,
    /// Compute time of the previous tick [ns].
    pub compute_ns: u64,
    /// Worst compute time [ns].
    pub compute_ns_max: u64,
    /// What the loop thread's real-time set-up achieved.
    pub rt: RtReport,
}

impl LoopStats {
    /// Records a wake-up.
    pub fn woke(&mut self, tick: &Tick) {
        self.ticks += 1;
        self.wakeup.record(tick.wakeup_latency_ns);
        if tick.missed_periods > 0 {
            self.overruns += 1;
        }
    }

    /// Records the compute time of the tick that just ended.
    pub fn computed(&mut self, ns: u64, period_ns: u64) {
        self.compute_ns = ns;
        self.compute_ns_max = self.compute_ns_max.max(ns);
        if ns > period_ns {
            self.overruns += 1;
        }
    }
}

/// A sample with its freshness. Fresh means both its transport (publish time) is within the
/// staleness budget and its data (source time) within the data-age budget: a publisher that keeps republishing its last sample,
/// or a stuck sensor behind a live driver, goes stale like a dead one.
fn input<T: Payload>(reader: &Latest<T>, freshness: Freshness, now_ns: u64) -> Input<&T> {
    let Some(sample) = reader.sample() else {
        return Input::Missing;
    };
    match freshness {
        Freshness::NoData => Input::Missing,
        Freshness::Fresh { .. } => {
            let source_age = now_ns.saturating_sub(sample.header().source_time_ns);
            match reader.data_age_budget_ns() {
                Some(budget) if source_age > budget => Input::Stale(sample),
                _ => Input::Fresh(sample),
            }
        }
        Freshness::Stale { .. } => Input::Stale(sample),
    }
}

/// Adds what `reader` counted to `counts`; returns its publisher restarts.
fn count<T: Payload>(counts: &mut CriticalCounts, reader: &Latest<T>) -> u64 {
    let c = reader.counters();
    counts.rejected += c.invalid + c.out_of_order + c.publisher_changes;
    counts.replayed += c.replayed;
    c.publisher_restarts
}

/// The counts of every critical input: robot/state, supervisor/mode, vision/screws and
/// kinect/skeleton.
fn critical_counts(ports: &InputPorts) -> CriticalCounts {
    let mut counts = CriticalCounts::default();
    counts.restarts = count(&mut counts, &ports.state) + count(&mut counts, &ports.mode);
    counts.screws_restarts = count(&mut counts, &ports.screws);
    counts.skeleton_restarts = count(&mut counts, &ports.skeleton);
    counts
}

/// What the loop knows of a tick before it reads any input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TickContext {
    /// The tick's time on the process's clock [ns].
    pub now_ns: u64,
    /// The deadline the tick woke for [ns] (at or before `now_ns`).
    pub deadline_ns: u64,
    /// SIGTERM or SIGINT arrived.
    pub terminate: bool,
    /// The loop woke later than the robot/state budget (real time only).
    pub overrun: bool,
}

/// Runs one tick, writing its outputs into `out` (untouched on `NoState`).
pub fn run_tick(
    ports: &mut InputPorts,
    cell: &mut CellController,
    stats: &LoopStats,
    tick: TickContext,
    out: &mut TickOutputs,
) -> TickOutcome {
    let TickContext {
        now_ns,
        deadline_ns,
        terminate,
        overrun,
    } = tick;
    let skeleton = ports.skeleton.poll(now_ns);
    let rearm = ports.rearm.poll(now_ns);
    let state = ports.state.poll(now_ns);
    let mode = ports.mode.poll(now_ns);
    let screws = ports.screws.poll(now_ns);
    // Counted after this tick's reads: a sample that trips a fault latches in the tick it
    // arrived in, so it never drives a task unopposed.
    let critical = critical_counts(ports);
    let rearm_requests = ports.rearm.counters().received;
    let inputs = CellInputs {
        state: input(&ports.state, state, now_ns),
        mode: input(&ports.mode, mode, now_ns),
        screws: input(&ports.screws, screws, now_ns),
        // Its data age too: a stuck Kinect behind a live driver halts HA like a dead one.
        skeleton_fresh: matches!(input(&ports.skeleton, skeleton, now_ns), Input::Fresh(_)),
        critical,
        rearm_requests,
        rearm: input(&ports.rearm, rearm, now_ns),
        terminate,
        overrun,
    };
    let outcome = cell.tick(&inputs, &mut out.command, &mut out.status);
    if outcome != TickOutcome::NoState {
        out.time_ns = now_ns;
        out.deadline_ns = deadline_ns.min(now_ns);
        let status = &mut out.status;
        status.ticks = stats.ticks;
        status.overruns = stats.overruns;
        status.wakeup_histogram = stats.wakeup.buckets;
        status.compute_ns = stats.compute_ns;
        status.compute_ns_max = stats.compute_ns_max;
        status.wakeup_ns_max = stats.wakeup.max_ns;
        status.rt = stats.rt;
    }
    outcome
}
