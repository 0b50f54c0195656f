//! The command line of `cell-camera` (kept here so `cell` can reuse it).

use cell_runtime::cli::CellArgs;
use clap::{Parser, ValueEnum};
use std::path::PathBuf;

/// Where frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Source {
    /// Render the view from world/truth and q (needs --scenario).
    Sim,
    /// A V4L2 device (--device) or a video / image-sequence file (--file).
    Opencv,
}

/// Publishes camera/image at the stream table's rate (sim) or the device's / --rate (opencv).
#[derive(Debug, Parser)]
#[command(
    name = "cell-camera",
    after_help = "Examples:\n  \
    cell-camera --source sim --scenario deploy/scenarios/three_screws.toml --config deploy/config/cell.toml\n  \
    cell-camera --source opencv --file 'frames_%04d.png' --rate 10 --resize"
)]
pub struct Args {
    /// The cell config and the iceoryx2 root and prefix.
    #[command(flatten)]
    pub cell: CellArgs,
    /// Where frames come from.
    #[arg(long, value_enum, default_value = "sim")]
    pub source: Source,
    /// The scenario (true intrinsics, E_T_C, flank, lighting, noise) for the sim source.
    #[arg(long, required_if_eq("source", "sim"))]
    pub scenario: Option<PathBuf>,
    /// V4L2 device number N (/dev/videoN) for the opencv source.
    #[arg(long, conflicts_with = "file")]
    pub device: Option<i32>,
    /// Video file or image-sequence pattern (e.g. frames_%04d.png) for the opencv source.
    #[arg(long)]
    pub file: Option<PathBuf>,
    /// Scale frames of another size to 1024x768 instead of rejecting them.
    #[arg(long)]
    pub resize: bool,
    /// Frame rate of a file source [Hz].
    #[arg(long, default_value_t = 30.0)]
    pub rate: f64,
    /// Fault injection for safety tests: on SIGUSR1 the camera becomes a stuck sensor. It
    /// stays alive and keeps publishing, but every frame is the next one it captured, with
    /// that frame's capture time and q. The next SIGUSR1 ends it.
    #[arg(long)]
    pub stuck_on_sigusr1: bool,
}
