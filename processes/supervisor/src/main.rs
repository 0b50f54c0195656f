//! cell-supervisor: wires kinect/skeleton, vision/screws and controller/status to the mode
//! state machine and publishes supervisor/mode at 100 Hz (each tick, so every change goes out
//! within one tick).

use anyhow::{Context, Result};
use cell_runtime::{
    cli::CellArgs,
    clock::Ticker,
    ports::{Inherited, Latest, Publisher},
    process::{Flow, Process},
    rate_limit::RateLimit,
    sim_clock::Rank,
};
use cell_supervisor::modes::ModeState;
use cell_supervisor::{Supervisor, SupervisorInput};
use clap::Parser;
use shared_types::samples::{
    ControllerStatus, KinectSkeleton, Mode, SampleHeader, ScrewTable, SupervisorMode,
    TransitionReason,
};
use shared_types::streams;

/// The mode supervisor of the screwing cell (Fig. 2 of Cherubini et al., IROS 2013).
#[derive(Debug, Parser)]
#[command(after_help = "Example:\n  cell-supervisor --config deploy/config/cell.toml")]
struct Args {
    #[command(flatten)]
    cell: CellArgs,
}

fn main() -> std::process::ExitCode {
    cell_runtime::cli::process_main::<Args>("cell-supervisor", run)
}

fn run(args: Args) -> Result<()> {
    let cell = Process::start(&args.cell, "supervisor")?;
    let mut ports = Ports::open(&cell)?;
    // supervisor/mode is critical: the loop must not starve behind perception or a hog.
    if let Err(e) = cell_runtime::rt::set_fifo_priority(cell.config.supervisor.rt_priority) {
        cell_runtime::rt_report::warn_fifo_refused("supervisor", e);
    }
    let mut clock = cell.join_clock(Rank::Supervisor, &[])?;
    let mut supervisor = Supervisor::new(&cell.config, clock.now_ns());
    let mut timer = Ticker::new(streams::SUPERVISOR_MODE.spec.period_ns());
    let mut logs = Logs::default();
    cell.run_until_shutdown(None, || {
        let now = timer.wait(&mut clock)?.now_ns;
        ports.step(&mut supervisor, &mut logs, now)?;
        Ok(Flow::Continue)
    })?;
    cell.stopped(None);
    Ok(())
}

/// The supervisor's ports, and what it hands down from its inputs.
struct Ports {
    skeletons: Latest<KinectSkeleton>,
    screws: Latest<ScrewTable>,
    status: Latest<ControllerStatus>,
    mode_out: Publisher<SupervisorMode>,
    /// The last skeleton taken: the supervisor ticks at 100 Hz, the Kinect at 30, and each
    /// new sample is seen once.
    last_skeleton: Option<SampleHeader>,
    inherited: Inherited,
}

impl Ports {
    fn open(cell: &Process) -> Result<Ports> {
        let node = &cell.node;
        let skeletons = node
            .latest(
                &streams::KINECT_SKELETON,
                cell.config
                    .staleness_budget_ns(streams::KINECT_SKELETON.spec),
            )
            .context("opening kinect/skeleton")?;
        let screws = node.latest(
            &streams::VISION_SCREWS,
            cell.config.staleness_budget_ns(streams::VISION_SCREWS.spec),
        )?;
        let status = node.latest(
            &streams::CONTROLLER_STATUS,
            Some(streams::SUPERVISOR_MODE.spec.period_ns() * 5),
        )?;
        let mode_out = node
            .publisher(&streams::SUPERVISOR_MODE)
            .context("opening supervisor/mode")?;
        Ok(Ports {
            skeletons,
            screws,
            status,
            mode_out,
            last_skeleton: None,
            inherited: Inherited::default(),
        })
    }

    /// One tick: read every input, step the state machine, publish supervisor/mode.
    fn step(&mut self, supervisor: &mut Supervisor, logs: &mut Logs, now: u64) -> Result<()> {
        let skeleton_fresh = self.skeletons.poll(now).is_fresh();
        let screws_fresh = self.screws.poll(now).is_fresh();
        let status_fresh = self.status.poll(now).is_fresh();
        let new_skeleton = self
            .skeletons
            .sample()
            .filter(|k| Some(k.header) != self.last_skeleton);
        self.last_skeleton = self.skeletons.sample().map(|k| k.header);
        let input = SupervisorInput {
            now_ns: now,
            new_skeleton,
            skeleton_fresh,
            screws: self.screws.sample(),
            screws_fresh,
            status: self.status.sample().filter(|_| status_fresh),
            skeleton_restarts: self.skeletons.counters().publisher_restarts,
            screws_restarts: self.screws.counters().publisher_restarts,
        };
        logs.anomalies(self, now);
        // A skeleton the supervisor refuses ([`Supervisor::takes`]) hands nothing down.
        let used_skeleton = self.skeletons.sample().filter(|k| supervisor.takes(k));
        for (stream, flags) in [
            ("kinect/skeleton", used_skeleton.map(|k| k.header.flags)),
            (
                "vision/screws",
                self.screws.sample().map(|t| t.header.flags),
            ),
            (
                "controller/status",
                self.status.sample().map(|c| c.header.flags),
            ),
        ] {
            self.inherited
                .see("the supervisor", stream, flags.unwrap_or(0));
        }
        let (state, changed) = supervisor.tick(&input);
        let state = *state;
        logs.look_over(supervisor);
        if changed {
            log_transition(&state);
        }
        self.mode_out
            .publish_derived(now, self.inherited.flags(), |m| {
                m.mode = state.mode as u32;
                m.reason = state.reason as u32;
                m.transition_count = state.transitions;
                m.mode_since_ns = state.since_ns;
                m.hand_point = state.hand_point;
                m.target_hole = state.target_hole;
                m.reserved = 0;
            })?;
        Ok(())
    }
}

/// What the supervisor logs besides its transitions. It has no latch (the controller halts on
/// its inputs): it reports what its readers reject, and publisher changes and restarts, at
/// most once a second; and the places left to look over when they change.
struct Logs {
    reported: [u64; 3],
    limit: RateLimit,
    places: (usize, u64),
}

impl Default for Logs {
    fn default() -> Logs {
        Logs {
            reported: [0; 3],
            limit: RateLimit::new(1_000_000_000),
            places: (0, 0),
        }
    }
}

impl Logs {
    fn anomalies(&mut self, ports: &Ports, now: u64) {
        let counts = [
            ("kinect/skeleton", ports.skeletons.counters()),
            ("vision/screws", ports.screws.counters()),
            ("controller/status", ports.status.counters()),
        ];
        for (i, (stream, c)) in counts.iter().enumerate() {
            if c.anomalies() > self.reported[i] && self.limit.allow(now).is_some() {
                tracing::warn!(
                    "{stream}: {} invalid, {} out of order, {} publisher changes, {} restarts so far",
                    c.invalid,
                    c.out_of_order,
                    c.publisher_changes,
                    c.publisher_restarts
                );
                self.reported[i] = c.anomalies();
            }
        }
    }

    fn look_over(&mut self, supervisor: &Supervisor) {
        let places = (
            supervisor.look_over.places().count(),
            supervisor.look_over.given_up,
        );
        if places == self.places {
            return;
        }
        let points: Vec<String> = supervisor
            .look_over
            .places()
            .map(|p| cell_runtime::log::point_m(p.point.into()))
            .collect();
        let left = match points.is_empty() {
            true => "nothing left to look over".to_string(),
            false => format!(
                "{} to look over: {}",
                cell_runtime::log::plural(places.0, "place"),
                points.join(", ")
            ),
        };
        tracing::info!("look-over: {left}; {} given up", places.1);
        self.places = places;
    }
}

/// One line per mode change, naming the hole as vision does, or HA's target point.
fn log_transition(state: &ModeState) {
    let mode = Mode::from_wire(state.mode as u32).unwrap_or(Mode::Halt);
    let reason = TransitionReason::from_wire(state.reason as u32);
    let reason = reason.map_or("?".to_string(), |r| format!("{r:?}"));
    match (mode, state.target_hole) {
        (Mode::HandApproach, _) => tracing::info!(
            "mode HA ({reason}): towards {}",
            cell_runtime::log::point_m(state.hand_point)
        ),
        (_, hole) if hole >= 0 => tracing::info!(
            vision_hole = hole,
            "mode {} ({reason}): hole {hole}",
            mode.short_name()
        ),
        _ => tracing::info!("mode {} ({reason})", mode.short_name()),
    }
}
