//! cell-controller: the hard-real-time joint controller. Opens every port, sets up the RT
//! thread, then runs [`rt_loop::run_tick`] on an absolute 1 kHz timer. The outputs go through
//! a wait-free triple buffer to a publishing thread; logging and the systemd watchdog live on
//! a side thread that only reads atomics the loop writes.

use anyhow::{Context, Result};
use cell_controller::cell::{CellController, TickOutcome};
use cell_controller::rt_loop::{
    run_tick, InputPorts, LoopStats, OutputPorts, TickContext, TickOutputs,
};
use cell_controller::ControllerParams;
use cell_runtime::{
    cli::CellArgs,
    clock::{monotonic_ns, Tick, Ticker},
    node::{CellNode, IpcSettings},
    process::{Flow, Process},
    rt, rt_report,
    sim_clock::Rank,
};
use clap::Parser;
use shared_types::config::CellConfig;
use shared_types::samples::{HaltReason, Refusal};
use shared_types::streams;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering::Relaxed};
use std::sync::Arc;
use std::time::Duration;

/// The 1 kHz joint controller of the screwing cell.
#[derive(Debug, Parser)]
#[command(
    after_help = "Example:\n  cell-controller --config deploy/config/cell.toml\n  cell rearm   # clears its fault latch once every input is healthy"
)]
struct Args {
    #[command(flatten)]
    cell: CellArgs,
}

/// Longest a terminating controller keeps stopping before it exits anyway.
const STOP_DEADLINE: Duration = Duration::from_secs(5);

/// What the loop shares with the side thread.
#[derive(Default)]
struct Shared {
    ticks: AtomicU64,
    latch: AtomicU32,
    /// Refused re-arms, replayed samples and targets so far, and the last refusal.
    refused: [AtomicU64; 3],
    last_refusal: AtomicU32,
    done: AtomicBool,
    /// The time of the newest outputs the publishing thread has sent.
    published_ns: AtomicU64,
}

fn open_inputs(node: &CellNode, config: &CellConfig) -> Result<InputPorts> {
    let budget = |spec| config.staleness_budget_ns(spec);
    let data_age = |spec| config.data_age_budget_ns(spec);
    Ok(InputPorts {
        state: node
            .latest(&streams::ROBOT_STATE, budget(streams::ROBOT_STATE.spec))?
            .judging_data_age(data_age(streams::ROBOT_STATE.spec)),
        mode: node.latest(
            &streams::SUPERVISOR_MODE,
            budget(streams::SUPERVISOR_MODE.spec),
        )?,
        screws: node
            .latest(&streams::VISION_SCREWS, budget(streams::VISION_SCREWS.spec))?
            .judging_data_age(data_age(streams::VISION_SCREWS.spec)),
        skeleton: node
            .latest(
                &streams::KINECT_SKELETON,
                budget(streams::KINECT_SKELETON.spec),
            )?
            .judging_data_age(data_age(streams::KINECT_SKELETON.spec)),
        rearm: node.latest(
            &streams::OPERATOR_REARM,
            budget(streams::OPERATOR_REARM.spec),
        )?,
    })
}

/// The publishing thread: owns the output ports (iceoryx2 ports stay on the thread that made
/// them) and publishes each tick's outputs when the RT thread unparks it.
fn publishing_thread(
    ipc: IpcSettings,
    priority: i32,
    mut outputs: triple_buffer::Output<TickOutputs>,
    shared: Arc<Shared>,
) -> Result<std::thread::JoinHandle<()>> {
    let rt_thread = std::thread::current();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let handle = std::thread::spawn(move || {
        let opened = (|| -> Result<(CellNode, OutputPorts)> {
            let node = CellNode::create("controller-out", &ipc)?;
            let command = node.publisher(&streams::ROBOT_COMMAND)?;
            let status = node.publisher(&streams::CONTROLLER_STATUS)?;
            Ok((node, OutputPorts { command, status }))
        })();
        // The output path is as real-time as the loop, one priority below it.
        if let Err(e) = rt::set_fifo_priority((priority - 1).max(1)) {
            rt_report::warn_fifo_refused("publishing thread", e);
        }
        let (_node, mut ports) = match opened {
            Ok(opened) => {
                let _ = ready_tx.send(Ok(()));
                opened
            }
            Err(e) => {
                let _ = ready_tx.send(Err(e));
                return;
            }
        };
        while !shared.done.load(Relaxed) {
            std::thread::park_timeout(Duration::from_millis(5));
            if outputs.update() && outputs.output_buffer().time_ns != 0 {
                if let Err(e) = ports.publish(outputs.output_buffer()) {
                    tracing::error!("publishing the command failed: {e}");
                }
                shared
                    .published_ns
                    .store(outputs.output_buffer().time_ns, Relaxed);
                rt_thread.unpark();
            }
        }
    });
    ready_rx.recv().context("the publishing thread died")??;
    Ok(handle)
}

/// Logs latch changes and feeds the systemd watchdog while the loop's tick counter moves.
fn side_thread(shared: Arc<Shared>) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let interval = cell_runtime::notify::watchdog_interval().map(|w| w / 2);
        let (mut ticks, mut latch, mut refused) = (0, u32::MAX, [0u64; 3]);
        while !shared.done.load(Relaxed) {
            std::thread::sleep(
                interval
                    .unwrap_or(Duration::from_millis(100))
                    .min(Duration::from_millis(100)),
            );
            let now = shared.ticks.load(Relaxed);
            if interval.is_some() && now != ticks {
                cell_runtime::notify::watchdog();
            }
            ticks = now;
            let l = shared.latch.load(Relaxed);
            if l != latch {
                match HaltReason::from_wire(l) {
                    Some(HaltReason::None) if latch != u32::MAX => {
                        tracing::info!("re-armed; halt latch cleared")
                    }
                    Some(HaltReason::None) => {}
                    reason => {
                        tracing::warn!("halt latch: {:?}", reason.unwrap_or(HaltReason::None))
                    }
                }
                latch = l;
            }
            let now_refused = shared.refused.each_ref().map(|a| a.load(Relaxed));
            if now_refused != refused {
                refused = now_refused;
                let last = Refusal::from_wire(shared.last_refusal.load(Relaxed));
                tracing::warn!(
                    "refused: {:?} (so far: {} re-arms, {} replayed samples, {} targets)",
                    last.unwrap_or(Refusal::None),
                    refused[0],
                    refused[1],
                    refused[2]
                );
            }
        }
    })
}

fn main() -> std::process::ExitCode {
    cell_runtime::cli::process_main::<Args>("cell-controller", run)
}

fn run(args: Args) -> Result<()> {
    let cell = Process::start(&args.cell, "controller")?;
    let config = &cell.config;
    let ports = open_inputs(&cell.node, config).context("opening the controller's inputs")?;
    let shared = Arc::new(Shared::default());
    let side = side_thread(Arc::clone(&shared));
    let (handoff, outputs) = triple_buffer::triple_buffer(&TickOutputs::default());
    let priority = config.controller.rt_priority;
    let publisher = publishing_thread(cell.ipc.clone(), priority, outputs, Arc::clone(&shared))
        .context("opening the controller's outputs")?;
    let stats = set_up_rt_thread(config);
    let mut clock = cell.join_clock(Rank::Controller, &[])?;
    let publisher_thread = publisher.thread().clone();
    let mut rt_loop = RtLoop::new(config, ports, &shared, handoff, publisher_thread, stats);
    rt_loop.simulated = clock.is_sim();
    let mut ticker = Ticker::new(rt_loop.period_ns);
    // Not `run_until_shutdown`: after SIGTERM the loop goes on until the arm is at rest.
    cell_runtime::notify::ready();
    loop {
        let tick = match ticker.wait(&mut clock) {
            Ok(tick) => tick,
            Err(stop) => {
                tracing::error!("the clock stopped: {stop}");
                break;
            }
        };
        if rt_loop.tick(&tick, cell.shutdown.requested().is_some()) == Flow::Stop {
            break;
        }
    }
    shared.done.store(true, Relaxed);
    rt_loop.publisher.unpark();
    let _ = publisher.join();
    let _ = side.join();
    cell.stopped(None);
    Ok(())
}

/// Locks memory, takes SCHED_FIFO and the configured CPU for this (the RT) thread, and says
/// what it got: once at start in the journal, and in every controller/status for `cell top`.
fn set_up_rt_thread(config: &CellConfig) -> LoopStats {
    let setup = rt::setup_rt_thread(config.controller.rt_priority, 512 * 1024);
    if let Some(cpu) = config.controller.cpu {
        rt::pin_to_cpu(cpu).unwrap_or_else(|e| tracing::warn!("{e}"));
    }
    LoopStats {
        rt: rt_report::announce(&setup),
        ..LoopStats::default()
    }
}

/// The RT thread's state between ticks. A tick allocates, locks and logs nothing.
struct RtLoop {
    ports: InputPorts,
    control: CellController,
    shared: Arc<Shared>,
    handoff: triple_buffer::Input<TickOutputs>,
    /// The publishing thread, unparked when a tick's outputs are ready.
    publisher: std::thread::Thread,
    out: TickOutputs,
    stats: LoopStats,
    period_ns: u64,
    state_budget_ns: u64,
    simulated: bool,
    /// After SIGTERM: the latest the loop goes on stopping the arm.
    stop_by: Option<u64>,
}

impl RtLoop {
    fn new(
        config: &CellConfig,
        ports: InputPorts,
        shared: &Arc<Shared>,
        handoff: triple_buffer::Input<TickOutputs>,
        publisher: std::thread::Thread,
        stats: LoopStats,
    ) -> RtLoop {
        RtLoop {
            ports,
            control: CellController::new(ControllerParams::from_config(config)),
            shared: Arc::clone(shared),
            handoff,
            publisher,
            out: TickOutputs::default(),
            stats,
            period_ns: (1e9 / config.controller.rate_hz) as u64,
            state_budget_ns: config
                .staleness_budget_ns(streams::ROBOT_STATE.spec)
                .unwrap_or(u64::MAX),
            simulated: false,
            stop_by: None,
        }
    }

    /// One tick: the control step, its outputs handed to the publishing thread, and what the
    /// side thread reads. `terminate` once SIGTERM came; [`Flow::Stop`] when the arm is at
    /// rest after it, or the stop deadline passed.
    fn tick(&mut self, tick: &Tick, terminate: bool) -> Flow {
        self.stats.woke(tick);
        let started = monotonic_ns();
        let now = tick.now_ns;
        let context = TickContext {
            now_ns: now,
            deadline_ns: tick.deadline_ns,
            terminate,
            overrun: tick.wakeup_latency_ns > self.state_budget_ns,
        };
        let outcome = run_tick(
            &mut self.ports,
            &mut self.control,
            &self.stats,
            context,
            &mut self.out,
        );
        if outcome != TickOutcome::NoState {
            self.handoff.write(self.out);
            self.publisher.unpark();
            if self.simulated {
                // Lockstep: the command of this tick is out before the tick is reported done.
                while self.shared.published_ns.load(Relaxed) != now {
                    std::thread::park_timeout(Duration::from_millis(1));
                }
            }
        }
        self.stats
            .computed(monotonic_ns() - started, self.period_ns);
        self.share();
        if !terminate {
            return Flow::Continue;
        }
        let deadline = *self
            .stop_by
            .get_or_insert(now + STOP_DEADLINE.as_nanos() as u64);
        let at_rest = matches!(
            outcome,
            TickOutcome::Commanded {
                halted_at_rest: true
            } | TickOutcome::NoState
        );
        match at_rest || now >= deadline {
            true => Flow::Stop,
            false => Flow::Continue,
        }
    }

    /// What the side thread logs and feeds the watchdog from.
    fn share(&self) {
        let (shared, control) = (&self.shared, &self.control);
        shared.ticks.store(self.stats.ticks, Relaxed);
        shared
            .latch
            .store(control.latch().map_or(0, |r| r as u32), Relaxed);
        let refused = [
            control.refused_rearms,
            control.refused_replayed,
            control.refused_targets,
        ];
        for (a, n) in shared.refused.iter().zip(refused) {
            a.store(n, Relaxed);
        }
        shared
            .last_refusal
            .store(control.last_refusal as u32, Relaxed);
    }
}
