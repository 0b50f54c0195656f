//! `cell_runtime`: the plumbing every robotcell process uses.
//!
//! - [`ipc`]: where a cell's shared state lives (its iceoryx2 root and prefix);
//! - [`node`]: one iceoryx2 node per process, under the cell's own root path and prefix;
//! - [`ports`]: typed publishers and readers opened from the stream table;
//! - [`liveness`]: finding and cleaning up dead nodes;
//! - [`config`]: TOML files into typed, checked structs, with errors that name file and key;
//! - [`hosts`]: one cell config split across hosts, each with its own `[bridge]`;
//! - [`rt`]: mlockall, SCHED_FIFO, pre-faulting, an absolute-deadline periodic timer;
//! - [`rt_report`]: what that set-up achieved, and why the kernel refused a step;
//! - [`clock`], [`sim_clock`]: the time base, CLOCK_MONOTONIC or world_sim's simulated clock;
//! - [`monotonic`], [`procfs`]: CLOCK_MONOTONIC and process states, which the simulated clock
//!   reads while it waits;
//! - [`signals`], [`notify`]: SIGINT/SIGTERM, sd_notify;
//! - [`process`]: what every process does around its own work (config, node, clock, ready,
//!   loop, stopping).
//!
//! A process writes, in its `main.rs`:
//!
//! ```no_run
//! use cell_runtime::{clock::monotonic_ns, node::{CellNode, IpcSettings}};
//! use shared_types::streams;
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let settings = IpcSettings::new("/tmp/robotcell-doc/", "doc_")?;
//! let node = CellNode::create("example", &settings)?;
//! let mut state = node.latest(&streams::ROBOT_STATE, streams::ROBOT_STATE.spec.staleness_budget_ns())?;
//! if state.poll(monotonic_ns()).is_fresh() {
//!     println!("q = {:?}", state.sample().map(|s| s.q));
//! }
//! # Ok(())
//! # }
//! ```
#![warn(missing_docs)]

pub mod cli;
pub mod clock;
pub mod config;
pub mod hosts;
pub mod ipc;
pub mod liveness;
pub mod log;
pub mod man;
pub mod monotonic;
pub mod node;
pub mod notify;
pub mod ports;
pub mod process;
pub mod procfs;
pub mod rate_limit;
pub mod rt;
pub mod rt_report;
pub mod signals;
pub mod sim_clock;
