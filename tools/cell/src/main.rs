//! `cell`: the robotcell command line. Each subcommand lives in its own module; this file
//! only parses and dispatches.

mod accuracy;
mod bench_bridge;
mod bench_control;
mod bench_ipc;
mod bench_run;
mod bench_top;
mod calibrate;
mod chaos;
mod chaos_plot;
mod check;
mod cleanup;
mod install;
mod launcher;
mod own_cell;
mod probe;
mod rearm;
mod recording_plot;
mod render;
mod stats;
mod top;
mod vision;

use clap::{Parser, Subcommand};

/// The robotcell command line: run a cell, check its files, measure it.
#[derive(Debug, Parser)]
#[command(
    name = "cell",
    version,
    after_help = "Examples:\n  cell check deploy/config/cell.toml\n  cell run --config deploy/config/cell.toml\n  cell bench ipc --json"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Start the cell's processes and supervise them until SIGINT/SIGTERM or --duration.
    Run(launcher::RunArgs),
    /// Teach E,sa_T_E* (eq. 26): run SA onto a screw, jog onto it, write the config.
    Calibrate(calibrate::CalibrateArgs),
    /// Inject faults into the running simulated cell and record how it halts (evidence).
    Chaos(chaos::ChaosArgs),
    /// Clear the controller's fault latch (only honoured while every input is healthy).
    Rearm(rearm::RearmArgs),
    /// Watch a running cell live in the terminal: streams, controller, screws, processes.
    Top(top::TopArgs),
    /// Lay the cell out under a root folder (binaries, systemd units, config) for packaging.
    Install(install::InstallArgs),
    /// Remove a stopped cell's shared memory (refused while any of its processes runs).
    Cleanup(cleanup::CleanupArgs),
    /// Record every stream of the table to MCAP (raw and Foxglove channels).
    Tap(cell_recorder::TapArgs),
    /// Draw the paper's Fig. 3 (task error and joint velocities over the modes) from an MCAP.
    Plot(cell_recorder::PlotArgs),
    /// Republish recorded streams with their original timing.
    Replay(cell_recorder::ReplayArgs),
    /// Score a part of the cell, on a labelled dataset it generates or on a recorded run.
    #[command(subcommand)]
    Eval(EvalCommand),
    /// Render one simulated camera frame to PNG.
    Render(render::RenderArgs),
    /// Validate config files and print the stream table.
    Check(check::CheckArgs),
    /// Measure the cell's building blocks.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// IPC commissioning probes: send and check 1024x768 frames between processes.
    #[command(subcommand)]
    Probe(probe::ProbeCommand),
}

#[derive(Debug, Subcommand)]
enum EvalCommand {
    /// Screw vision: hole recall, insertion delay, false insertions, position error.
    Vision(vision::EvalVisionArgs),
    /// Screw vision re-run on a recorded run's camera images, scored against its world/truth.
    Recording(vision::EvalRecordingArgs),
    /// Where the tool lands on N generated cells (calibrated where the camera mount is off).
    Accuracy(accuracy::EvalAccuracyArgs),
}

#[derive(Debug, Subcommand)]
enum BenchCommand {
    /// A camera frame across processes: iceoryx2 zero-copy against a UNIX domain socket.
    Ipc(bench_ipc::BenchIpcArgs),
    /// What a cell-bridge hop adds: a skeleton and a camera frame over Zenoh, beside local iceoryx2.
    Bridge(bench_bridge::BenchBridgeArgs),
    /// The control path: FK + Jacobian, HA and SA steps, the OTG update (medians).
    Control(bench_control::BenchControlArgs),
    /// The simulated camera's renderer (ms per 1024x768 frame).
    Render(render::BenchRenderArgs),
    /// Screw vision per 1024x768 frame on one core.
    Vision(vision::BenchVisionArgs),
    /// The controller-like loop's wake-up p99 with the tap on and off.
    Tap(cell_recorder::BenchTapArgs),
    /// A whole scenario on simulated time: simulated and wall seconds, recorder off and on.
    Run(bench_run::BenchRunArgs),
    /// The controller's wake-up p99 and overruns on real time, without and with `cell top`.
    Top(bench_top::BenchTopArgs),
}

fn main() {
    let (cli, matches) = cell_runtime::man::parse_or_write_man_pages::<Cli>();
    let format = cell_runtime::log::LogFormat::of(&matches);
    // Lines name the subcommand that wrote them (`tap`, `chaos`); the launcher's are the cell's.
    let process = match matches.subcommand_name() {
        Some("run") | None => "cell",
        Some(sub) => sub,
    };
    cell_runtime::log::init(process, format, std::io::stderr);
    let result = match cli.command {
        Command::Run(args) => launcher::run(args),
        Command::Check(args) => check::run(args),
        Command::Rearm(args) => rearm::run(args),
        Command::Top(args) => top::run(args),
        Command::Calibrate(args) => calibrate::run(args),
        Command::Chaos(args) => chaos::run(args),
        Command::Install(args) => install::run(args),
        Command::Cleanup(args) => cleanup::run(args),
        Command::Bench(BenchCommand::Ipc(args)) => bench_ipc::run(args),
        Command::Bench(BenchCommand::Bridge(args)) => bench_bridge::run(args),
        Command::Bench(BenchCommand::Control(args)) => bench_control::run(args),
        Command::Bench(BenchCommand::Render(args)) => render::bench(args),
        Command::Render(args) => render::run(args),
        Command::Bench(BenchCommand::Tap(args)) => cell_recorder::bench::run(args),
        Command::Bench(BenchCommand::Vision(args)) => vision::bench(args),
        Command::Bench(BenchCommand::Run(args)) => bench_run::run(args),
        Command::Bench(BenchCommand::Top(args)) => bench_top::run(args),
        Command::Eval(EvalCommand::Vision(args)) => vision::eval(args),
        Command::Eval(EvalCommand::Recording(args)) => vision::eval_recording(args),
        Command::Eval(EvalCommand::Accuracy(args)) => accuracy::run(args),
        Command::Tap(args) => cell_recorder::tap::run(args),
        Command::Plot(args) => cell_recorder::plot::run(args),
        Command::Replay(args) => cell_recorder::replay::run(args),
        Command::Probe(cmd) => probe::run(cmd),
    };
    match result {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("cell: error: {e:#}");
            std::process::exit(2);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn the_cli_is_well_formed_and_every_command_has_an_example() {
        Cli::command().debug_assert();
        fn walk(cmd: &clap::Command, path: &str) {
            let path = format!("{path} {}", cmd.get_name());
            if cmd.get_subcommands().next().is_none() {
                let help = cmd
                    .get_after_help()
                    .map(|h| h.to_string())
                    .unwrap_or_default();
                assert!(help.contains("Example"), "`{path}` --help has no example");
            }
            for sub in cmd.get_subcommands() {
                walk(sub, &path);
            }
        }
        walk(&Cli::command(), "");
    }
}

#[cfg(test)]
mod help_examples {
    use super::Cli;
    use clap::{CommandFactory, Parser};

    /// Every `cell ...` line of every `--help` example section: the line, and its words.
    fn examples(cmd: &clap::Command, out: &mut Vec<(String, Vec<String>)>) {
        if let Some(help) = cmd.get_after_help() {
            for args in cell_runtime::cli::help_examples(&help.to_string(), "cell") {
                let words: Vec<String> = std::iter::once("cell".to_string()).chain(args).collect();
                out.push((words.join(" "), words));
            }
        }
        for sub in cmd.get_subcommands() {
            examples(sub, out);
        }
    }

    /// Every example parses (was: `cell render`'s own example did not parse).
    #[test]
    fn every_help_example_parses() {
        let mut all = Vec::new();
        examples(&Cli::command(), &mut all);
        assert!(all.len() >= 20, "examples found: {}", all.len());
        let failures: Vec<String> = all
            .iter()
            .filter_map(|(line, words)| {
                Cli::try_parse_from(words)
                    .err()
                    .map(|e| format!("{line}\n  {}", e.to_string().lines().next().unwrap_or("")))
            })
            .collect();
        assert!(
            failures.is_empty(),
            "examples that do not parse:\n{}",
            failures.join("\n")
        );
    }

    #[test]
    fn render_takes_seven_comma_separated_values_with_negatives() {
        let cli = Cli::try_parse_from([
            "cell",
            "render",
            "--scenario",
            "s.toml",
            "--q",
            "-0.8,0.6,0.4,-1.4,0.2,0.9,0",
            "--out",
            "f.png",
        ])
        .unwrap();
        let super::Command::Render(args) = cli.command else {
            panic!("not render")
        };
        assert_eq!(args.q_values().map(|q| q.len()), Some(7));
    }
}
