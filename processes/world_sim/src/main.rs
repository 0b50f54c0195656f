//! cell-world-sim: the simulated robot, operator and flank of one scenario, at 1 kHz.

use anyhow::Context;
use cell_runtime::ports::{Latest, Publisher};
use cell_runtime::process::{Flow, Process};
use cell_runtime::sim_clock::{Departure, Owner};
use cell_runtime::{cli::CellArgs, clock, config, rt};
use cell_world_sim::contact::{ContactKind, ContactWith};
use cell_world_sim::{robot::JointCommand, WorldEvents, WorldSim};
use clap::Parser;
use shared_types::config::ClockKind;
use shared_types::samples::{RobotCommand, RobotState, WorldTruth};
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
    let cell = Process::start(&args.cell, "world_sim")?;
    let scenario: Scenario = config::load(&args.scenario)?;
    let watchdog_ns = cell
        .config
        .staleness_budget_ns(streams::ROBOT_COMMAND.spec)
        .context("robot/command has no staleness budget; the watchdog needs one")?;
    let world = WorldSim::new(&scenario, &cell.config, watchdog_ns)
        .with_context(|| format!("{}", args.scenario.display()))?;
    let mut robot = Robot::open(&cell, world, watchdog_ns)?;
    let setup = rt::setup_rt_thread(cell.config.controller.rt_priority, 256 * 1024);
    cell_runtime::rt_report::announce(&setup);
    let stall_ns = (cell.config.sim.stall_timeout_ms * 1e6) as u64;
    let mut owner = own_sim_clock(&cell, stall_ns)?;
    info!(scenario = %scenario.scenario.name, watchdog_ms = watchdog_ns as f64 / 1e6, clock = cell.clock.name(), "world_sim running");
    // Simulated time starts in the first step, once the process has said it is ready.
    let mut first = true;
    cell.run_until_shutdown(None, || {
        if std::mem::take(&mut first) {
            if let Some(owner) = owner.as_mut() {
                robot.start_sim_time(owner, 3 * stall_ns)?;
            }
        }
        robot.tick(owner.as_mut())?;
        Ok(Flow::Continue)
    })?;
    cell.stopped(None);
    let world = &robot.world;
    let fault_events = world.robot().fault_events();
    let (touches, collisions) = (world.touches(), world.collisions());
    info!(touches, collisions, fault_events, "world_sim stopped");
    Ok(())
}

/// On simulated time world_sim owns the clock: the robot is the clock master, as on FRI.
fn own_sim_clock(cell: &Process, stall_ns: u64) -> anyhow::Result<Option<Owner>> {
    Ok(match cell.clock {
        ClockKind::Realtime => None,
        ClockKind::Sim => {
            let clock = clock::observe_sim(&cell.ipc).context("opening the simulated clock")?;
            Some(clock.own(stall_ns))
        }
    })
}

/// The simulated robot and world, with their ports and their 1 kHz schedule.
struct Robot {
    world: WorldSim,
    state: Publisher<RobotState>,
    truth: Publisher<WorldTruth>,
    commands: Latest<RobotCommand>,
    /// world/truth goes out every this many ticks.
    truth_every: u64,
    period_ns: u64,
    wall: clock::Clock,
    timer: clock::Ticker,
    departures: Vec<Departure>,
    tick: u64,
}

impl Robot {
    fn open(cell: &Process, world: WorldSim, watchdog_ns: u64) -> anyhow::Result<Robot> {
        let node = &cell.node;
        let period_ns = streams::ROBOT_STATE.spec.period_ns();
        Ok(Robot {
            world,
            state: node
                .publisher(&streams::ROBOT_STATE)
                .context("opening robot/state")?,
            truth: node
                .publisher(&streams::WORLD_TRUTH)
                .context("opening world/truth")?,
            commands: node
                .latest(&streams::ROBOT_COMMAND, Some(watchdog_ns))
                .context("opening robot/command")?,
            truth_every: (streams::ROBOT_STATE.spec.rate_hz / streams::WORLD_TRUTH.spec.rate_hz)
                .round() as u64,
            period_ns,
            wall: clock::Clock::realtime(),
            timer: clock::Ticker::new(period_ns),
            departures: Vec::new(),
            tick: 0,
        })
    }

    /// The first state is there before anyone runs; time starts once all are on the clock.
    fn start_sim_time(&mut self, owner: &mut Owner, wait_ns: u64) -> anyhow::Result<()> {
        let now = clock::now_ns();
        self.state.publish(now, |s| self.world.fill_state(s))?;
        self.truth.publish(now, |t| self.world.fill_truth(t))?;
        let missing = owner.wait_for_start(wait_ns);
        if missing > 0 {
            warn!(
                missing,
                "simulated time starts without every announced participant"
            );
        }
        Ok(())
    }

    /// One tick. Real time: the timer's deadline. Simulated time: the next instant, once every
    /// participant has finished this one (the command for this tick included).
    fn tick(&mut self, mut owner: Option<&mut Owner>) -> anyhow::Result<()> {
        let (now, periods) = match owner.as_deref_mut() {
            None => {
                let wake = self.timer.wait(&mut self.wall)?;
                (wake.now_ns, wake.missed_periods + 1)
            }
            Some(owner) => {
                if owner.run_instant(&mut self.departures) == 0 {
                    // Nobody left on the clock (a cell that is stopping): time goes on at
                    // the wall's pace instead of racing ahead.
                    self.timer.wait(&mut self.wall)?;
                }
                for d in self.departures.drain(..) {
                    warn!("simulated clock: {d:?}");
                }
                (clock::now_ns() + self.period_ns, 1)
            }
        };
        self.commands.poll(clock::now_ns());
        let command = self.commands.sample().map(JointCommand::from);
        let events = self.world.advance(now, command.as_ref(), periods);
        if let Some(owner) = owner {
            owner.advance_to(now);
        }
        log_events(&events);
        let world = &self.world;
        self.state
            .publish(now, |s| world.fill_state(s))
            .context("publishing robot/state")?;
        if self.tick.is_multiple_of(self.truth_every) {
            self.truth
                .publish(now, |t| world.fill_truth(t))
                .context("publishing world/truth")?;
        }
        self.tick += 1;
        Ok(())
    }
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
