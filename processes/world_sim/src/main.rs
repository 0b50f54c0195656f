//! cell-world-sim: the simulated robot, operator and flank of one scenario, at 1 kHz.

use anyhow::Context;
use cell_runtime::{cli::CellArgs, clock, config, node::CellNode, notify, rt, signals::Shutdown};
use cell_world_sim::contact::{ContactKind, ContactWith};
use cell_world_sim::{robot::JointCommand, WorldEvents, WorldSim};
use clap::Parser;
use shared_types::config::ClockKind;
use shared_types::{scenario::Scenario, streams};
use tracing::{info, warn};

/// Simulates the arm behind FRI (limits, watchdog), the operator and the flank of a scenario;
/// publishes robot/state at 1 kHz and world/truth at 100 Hz.
#[derive(Debug, Parser)]
#[command(
    name = "cell-world-sim",
    version,
    after_help = "Example:\n  cell-world-sim --scenario deploy/scenarios/three_screws.toml --config deploy/config/cell.toml"
)]
struct Args {
    /// The scenario to simulate (deploy/scenarios/*.toml).
    #[arg(long, value_name = "FILE")]
    scenario: std::path::PathBuf,
    #[command(flatten)]
    cell: CellArgs,
}

fn main() -> std::process::ExitCode {
    cell_runtime::cli::process_main::<Args>("cell-world-sim", run)
}

fn run(args: Args) -> anyhow::Result<()> {
    let (cell, ipc) = args.cell.load()?;
    let scenario: Scenario = config::load(&args.scenario)?;
    let watchdog_ns = cell
        .staleness_budget_ns(streams::ROBOT_COMMAND.spec)
        .context("robot/command has no staleness budget; the watchdog needs one")?;
    let mut world = WorldSim::new(&scenario, &cell, watchdog_ns)
        .with_context(|| format!("{}", args.scenario.display()))?;
    let node = CellNode::create("world_sim", &ipc).context("creating the world_sim node")?;
    let mut state = node
        .publisher(&streams::ROBOT_STATE)
        .context("opening robot/state")?;
    let mut truth = node
        .publisher(&streams::WORLD_TRUTH)
        .context("opening world/truth")?;
    let mut commands = node
        .latest(&streams::ROBOT_COMMAND, Some(watchdog_ns))
        .context("opening robot/command")?;
    let shutdown = Shutdown::install().context("installing signal handlers")?;
    let setup = rt::setup_rt_thread(cell.controller.rt_priority, 256 * 1024);
    cell_runtime::rt_report::announce(&setup);
    let truth_every =
        (streams::ROBOT_STATE.spec.rate_hz / streams::WORLD_TRUTH.spec.rate_hz).round() as u64;
    let period_ns = streams::ROBOT_STATE.spec.period_ns();
    // On simulated time world_sim owns the clock: the robot is the clock master, as on FRI.
    let mut owner = match args.cell.clock() {
        ClockKind::Realtime => None,
        ClockKind::Sim => {
            let clock = clock::observe_sim(&ipc).context("opening the simulated clock")?;
            Some(clock.own((cell.sim.stall_timeout_ms * 1e6) as u64))
        }
    };
    info!(scenario = %scenario.scenario.name, watchdog_ms = watchdog_ns as f64 / 1e6, clock = args.cell.clock().name(), "world_sim running");
    notify::ready();
    let (mut wall, mut timer) = (clock::Clock::realtime(), clock::Ticker::new(period_ns));
    let mut departures = Vec::new();
    if let Some(owner) = owner.as_mut() {
        // The first state is there before anyone runs; time starts once all are on the clock.
        let now = clock::now_ns();
        state.publish(now, |s| world.fill_state(s))?;
        truth.publish(now, |t| world.fill_truth(t))?;
        let missing = owner.wait_for_start(3 * (cell.sim.stall_timeout_ms * 1e6) as u64);
        if missing > 0 {
            warn!(
                missing,
                "simulated time starts without every announced participant"
            );
        }
    }
    let mut tick = 0u64;
    while shutdown.requested().is_none() {
        // Real time: the timer's deadline. Simulated time: the next instant, once every
        // participant has finished this one (the command for this tick included).
        let (now, periods) = match owner.as_mut() {
            None => {
                let wake = timer.wait(&mut wall)?;
                (wake.now_ns, wake.missed_periods + 1)
            }
            Some(owner) => {
                if owner.run_instant(&mut departures) == 0 {
                    // Nobody left on the clock (a cell that is stopping): time goes on at
                    // the wall's pace instead of racing ahead.
                    timer.wait(&mut wall)?;
                }
                for d in departures.drain(..) {
                    warn!("simulated clock: {d:?}");
                }
                (clock::now_ns() + period_ns, 1)
            }
        };
        commands.poll(clock::now_ns());
        let command = commands.sample().map(JointCommand::from);
        let events = world.advance(now, command.as_ref(), periods);
        if let Some(owner) = owner.as_mut() {
            owner.advance_to(now);
        }
        log_events(&events);
        state
            .publish(now, |s| world.fill_state(s))
            .context("publishing robot/state")?;
        if tick.is_multiple_of(truth_every) {
            truth
                .publish(now, |t| world.fill_truth(t))
                .context("publishing world/truth")?;
        }
        tick += 1;
    }
    notify::stopping();
    info!(
        touches = world.touches(),
        collisions = world.collisions(),
        fault_events = world.robot().fault_events(),
        "world_sim stopped"
    );
    Ok(())
}

/// Logs what happened; events are rare, so the loop formats nothing on a normal tick.
fn log_events(e: &WorldEvents) {
    if let Some(v) = e.robot.violation {
        warn!(joint = v.joint, kind = ?v.kind, value = v.value, limit = v.limit, "command breaks a limit; clamped");
    }
    if e.robot.link_lost {
        warn!("no fresh robot/command within the watchdog budget: braking to standstill");
    }
    if e.robot.stopped {
        info!("standstill reached on the robot side");
    }
    if e.robot.resumed {
        info!("following robot/command");
    }
    // world_sim knows the true holes only; `cell run` names them as vision does.
    if let Some(hole) = e.inserted {
        info!(true_hole = hole, "screw inserted in true hole {hole}");
    }
    if let Some(c) = e.contact {
        let what = match (c.kind, c.with) {
            (ContactKind::Touched, ContactWith::Screw(h)) => {
                format!("touched the screw in true hole {h}")
            }
            (ContactKind::Collision, ContactWith::Screw(h)) => {
                format!("COLLISION with the screw in true hole {h}")
            }
            (_, ContactWith::Flank) => "COLLISION with the flank".to_string(),
        };
        info!(
            "{what}: axis offset {:.3} mm, depth {:.3} mm",
            c.axis_offset_m * 1e3,
            c.depth_m * 1e3
        );
    }
}
