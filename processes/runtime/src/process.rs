//! What every process of the cell does around its own work: load the config its arguments
//! name, create its iceoryx2 node, install the SIGINT/SIGTERM handlers, join the cell's clock,
//! say it is ready, run its step until it is asked to stop, and say it is stopping. A process's
//! `main.rs` then states only its ports and its step:
//!
//! ```no_run
//! # use cell_runtime::{cli::CellArgs, clock::Ticker, process::{Flow, Process}, sim_clock::Rank};
//! # fn run(args: CellArgs) -> anyhow::Result<()> {
//! let cell = Process::start(&args, "example")?;
//! let mut state = cell.node.latest(&shared_types::streams::ROBOT_STATE, None)?;
//! let mut clock = cell.join_clock(Rank::Supervisor, &[])?;
//! let mut timer = Ticker::new(10_000_000);
//! cell.run_until_shutdown(None, || {
//!     let now = timer.wait(&mut clock)?.now_ns;
//!     state.poll(now);
//!     Ok(Flow::Continue)
//! })?;
//! cell.stopped(None);
//! # Ok(())
//! # }
//! ```

use crate::cli::CellArgs;
use crate::clock::Clock;
use crate::ipc::IpcSettings;
use crate::node::CellNode;
use crate::notify;
use crate::signals::Shutdown;
use crate::sim_clock::Rank;
use anyhow::Context;
use shared_types::config::{CellConfig, ClockKind};
use shared_types::streams::StreamSpec;

/// Whether a process's loop goes on after a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Run the next step.
    Continue,
    /// The process's work is over (its source ended, its clock stopped).
    Stop,
}

/// A started process of the cell: its config, where its cell's shared state lives, its node,
/// its shutdown signal and the clock it was asked to run on.
pub struct Process {
    /// The cell config its `--config` names.
    pub config: CellConfig,
    /// Its iceoryx2 root and prefix.
    pub ipc: IpcSettings,
    /// Its iceoryx2 node, named for the process.
    pub node: CellNode,
    /// SIGINT and SIGTERM.
    pub shutdown: Shutdown,
    /// `--clock`.
    pub clock: ClockKind,
    name: String,
}

impl Process {
    /// Loads the config, creates the node `name` and installs the signal handlers.
    pub fn start(args: &CellArgs, name: &str) -> anyhow::Result<Process> {
        let (config, ipc) = args.load()?;
        let node =
            CellNode::create(name, &ipc).with_context(|| format!("creating the {name} node"))?;
        let shutdown = Shutdown::install().context("installing signal handlers")?;
        Ok(Process {
            config,
            ipc,
            node,
            shutdown,
            clock: args.clock(),
            name: name.to_string(),
        })
    }

    /// Joins the cell's clock (the simulated clock's barrier at `rank`, woken early by a
    /// sample on `wake_on`; or real time), once the process's ports are open.
    pub fn join_clock(&self, rank: Rank, wake_on: &[&StreamSpec]) -> anyhow::Result<Clock> {
        Ok(Clock::join(
            self.clock, &self.ipc, &self.name, rank, wake_on,
        )?)
    }

    /// Says the process is ready (to systemd, and as a `ready` event with `fields` when
    /// given), then runs `step` until SIGINT or SIGTERM, or until it returns [`Flow::Stop`].
    pub fn run_until_shutdown(
        &self,
        ready: Option<serde_json::Value>,
        mut step: impl FnMut() -> anyhow::Result<Flow>,
    ) -> anyhow::Result<()> {
        match ready {
            Some(fields) => notify::announce_ready(fields),
            None => notify::ready(),
        }
        while self.shutdown.requested().is_none() {
            if step()? == Flow::Stop {
                break;
            }
        }
        Ok(())
    }

    /// Says the process is stopping (to systemd, and as a `summary` event when given).
    pub fn stopped(&self, summary: Option<serde_json::Value>) {
        match summary {
            Some(fields) => notify::announce_summary(fields),
            None => notify::stopping(),
        }
    }
}
