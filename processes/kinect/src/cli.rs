//! The command line of `cell-kinect` (kept here so `cell` can reuse it).

use cell_runtime::cli::CellArgs;
use clap::{Parser, ValueEnum};
use std::path::PathBuf;

/// Where skeletons come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Source {
    /// Build skeletons from world/truth's hand (needs --scenario).
    Sim,
    /// Receive JSON skeleton datagrams (format: processes/kinect/README.md).
    Udp,
}

/// Publishes kinect/skeleton at 30 Hz (sim) or per received datagram (udp).
#[derive(Debug, Parser)]
#[command(
    name = "cell-kinect",
    after_help = "Examples:\n  \
    cell-kinect --source sim --scenario deploy/scenarios/three_screws.toml --config deploy/config/cell.toml\n  \
    cell-kinect --source udp --udp-bind 127.0.0.1:7701"
)]
pub struct Args {
    /// The cell config and the iceoryx2 root and prefix.
    #[command(flatten)]
    pub cell: CellArgs,
    /// Where skeletons come from.
    #[arg(long, value_enum, default_value = "sim")]
    pub source: Source,
    /// The scenario (noise, latency, dropouts, wrong tracks, true B_T_K) for the sim source.
    #[arg(long, required_if_eq("source", "sim"))]
    pub scenario: Option<PathBuf>,
    /// Address and port to receive datagrams on (port 0: any free port, printed when ready).
    #[arg(long, value_name = "ADDR:PORT", default_value = "127.0.0.1:7701")]
    pub udp_bind: String,
    /// Fault injection for safety tests (sim source): on SIGUSR1 the Kinect becomes a stuck
    /// sensor. It keeps publishing at its rate, but always the skeleton it held then, with
    /// that skeleton's capture time. The next SIGUSR1 ends it.
    #[arg(long)]
    pub stuck_on_sigusr1: bool,
}
