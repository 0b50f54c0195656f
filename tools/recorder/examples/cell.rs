//! The wiring of the recorder's subcommands, as the `cell` CLI does it: one line each.
//! Also a stand-in `cell` for trying them before the CLI has them:
//! `cargo run --release -p cell_recorder --example cell -- bench tap --json`.

use clap::{Parser, Subcommand};

/// The recorder's part of the `cell` command line.
#[derive(Debug, Parser)]
#[command(
    name = "cell",
    after_help = "Example:\n  cell tap --out run.mcap --duration 10"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Record every stream into MCAP.
    Tap(cell_recorder::TapArgs),
    /// Draw the paper's Fig. 3 from a recording.
    Plot(cell_recorder::PlotArgs),
    /// Republish recorded streams with their original timing.
    Replay(cell_recorder::ReplayArgs),
    /// Measurements.
    #[command(subcommand)]
    Bench(Bench),
}

#[derive(Debug, Subcommand)]
enum Bench {
    /// The 1 kHz loop's wake-up p99 with the tap off and on.
    Tap(cell_recorder::BenchTapArgs),
}

fn main() {
    let result = match Cli::parse().command {
        Command::Tap(args) => cell_recorder::tap::run(args),
        Command::Plot(args) => cell_recorder::plot::run(args),
        Command::Replay(args) => cell_recorder::replay::run(args),
        Command::Bench(Bench::Tap(args)) => cell_recorder::bench::run(args),
    };
    match result {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("cell: error: {e:#}");
            std::process::exit(2);
        }
    }
}
