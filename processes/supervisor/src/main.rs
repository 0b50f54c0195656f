//! cell-supervisor: wires kinect/skeleton, vision/screws and controller/status to the mode
//! state machine and publishes supervisor/mode at 100 Hz (each tick, so every change goes out
//! within one tick).

use anyhow::{Context, Result};
use cell_runtime::{
    cli::CellArgs,
    clock::{Clock, Ticker},
    node::CellNode,
    ports::Inherited,
    rate_limit::RateLimit,
    signals::Shutdown,
    sim_clock::Rank,
};
use cell_supervisor::{Supervisor, SupervisorInput};
use clap::Parser;
use shared_types::samples::{Mode, TransitionReason};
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
    let shutdown = Shutdown::install()?;
    let (config, ipc) = args.cell.load()?;
    let node = CellNode::create("supervisor", &ipc)?;
    let budget = |spec| config.staleness_budget_ns(spec);
    let mut skeletons = node
        .latest(
            &streams::KINECT_SKELETON,
            budget(streams::KINECT_SKELETON.spec),
        )
        .context("opening kinect/skeleton")?;
    let mut last_skeleton = None;
    let mut screws = node.latest(&streams::VISION_SCREWS, budget(streams::VISION_SCREWS.spec))?;
    let mut status = node.latest(
        &streams::CONTROLLER_STATUS,
        Some(streams::SUPERVISOR_MODE.spec.period_ns() * 5),
    )?;
    let mut mode_out = node
        .publisher(&streams::SUPERVISOR_MODE)
        .context("opening supervisor/mode")?;
    // supervisor/mode is critical: the loop must not starve behind perception or a hog.
    if let Err(e) = cell_runtime::rt::set_fifo_priority(config.supervisor.rt_priority) {
        cell_runtime::rt_report::warn_fifo_refused("supervisor", e);
    }
    let mut clock = Clock::join(args.cell.clock(), &ipc, "supervisor", Rank::Supervisor, &[])?;
    let mut supervisor = Supervisor::new(&config, clock.now_ns());
    let mut timer = Ticker::new(streams::SUPERVISOR_MODE.spec.period_ns());
    let mut inherited = Inherited::default();
    // The supervisor has no latch (the controller halts on its inputs): it reports what its
    // readers reject, and publisher changes and restarts, at most once a second.
    let mut reported = [0u64; 3];
    let mut report_limit = RateLimit::new(1_000_000_000);
    let mut last_places = (0, 0);
    cell_runtime::notify::ready();
    while shutdown.requested().is_none() {
        let now = timer.wait(&mut clock)?.now_ns;
        let skeleton_fresh = skeletons.poll(now).is_fresh();
        let screws_fresh = screws.poll(now).is_fresh();
        let status_fresh = status.poll(now).is_fresh();
        // The supervisor ticks at 100 Hz, the Kinect at 30: each new sample is seen once.
        let new_skeleton = skeletons
            .sample()
            .filter(|k| Some(k.header) != last_skeleton);
        last_skeleton = skeletons.sample().map(|k| k.header);
        let input = SupervisorInput {
            now_ns: now,
            new_skeleton,
            skeleton_fresh,
            screws: screws.sample(),
            screws_fresh,
            status: status.sample().filter(|_| status_fresh),
            skeleton_restarts: skeletons.counters().publisher_restarts,
            screws_restarts: screws.counters().publisher_restarts,
        };
        let counts = [
            ("kinect/skeleton", skeletons.counters()),
            ("vision/screws", screws.counters()),
            ("controller/status", status.counters()),
        ];
        for (i, (stream, c)) in counts.iter().enumerate() {
            if c.anomalies() > reported[i] && report_limit.allow(now).is_some() {
                tracing::warn!(
                    "{stream}: {} invalid, {} out of order, {} publisher changes, {} restarts so far",
                    c.invalid,
                    c.out_of_order,
                    c.publisher_changes,
                    c.publisher_restarts
                );
                reported[i] = c.anomalies();
            }
        }
        // A skeleton the supervisor refuses ([`Supervisor::takes`]) hands nothing down.
        let used_skeleton = skeletons.sample().filter(|k| supervisor.takes(k));
        for (stream, flags) in [
            ("kinect/skeleton", used_skeleton.map(|k| k.header.flags)),
            ("vision/screws", screws.sample().map(|t| t.header.flags)),
            ("controller/status", status.sample().map(|c| c.header.flags)),
        ] {
            inherited.see("the supervisor", stream, flags.unwrap_or(0));
        }
        let (state, changed) = supervisor.tick(&input);
        let state = *state;
        let places = (
            supervisor.look_over.places().count(),
            supervisor.look_over.given_up,
        );
        if places != last_places {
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
            last_places = places;
        }
        if changed {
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
        mode_out.publish_derived(now, inherited.flags(), |m| {
            m.mode = state.mode as u32;
            m.reason = state.reason as u32;
            m.transition_count = state.transitions;
            m.mode_since_ns = state.since_ns;
            m.hand_point = state.hand_point;
            m.target_hole = state.target_hole;
            m.reserved = 0;
        })?;
    }
    cell_runtime::notify::stopping();
    Ok(())
}
