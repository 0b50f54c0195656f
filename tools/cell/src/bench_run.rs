//! `cell bench run`: how fast the simulated cell runs a scenario, with the recorder off and
//! on, in one invocation: simulated seconds, wall seconds and their ratio per run, medians
//! over the runs, and what the recorder costs.

use crate::own_cell::OwnCell;
use anyhow::{bail, Result};
use cell_runtime::clock::monotonic_ns;
use serde_json::json;
use std::path::PathBuf;

/// Arguments of `cell bench run`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  cell bench run --json\n  cell bench run --scenario deploy/scenarios/dim_light.toml --runs 3 --json"
)]
pub struct BenchRunArgs {
    /// The scenario to run on simulated time.
    #[arg(long, default_value = "deploy/scenarios/three_screws.toml")]
    scenario: PathBuf,
    /// The cell config.
    #[arg(long, default_value = "deploy/config/cell.toml")]
    config: PathBuf,
    /// Runs of each variant (recorder off, recorder on).
    #[arg(long, default_value_t = 1)]
    runs: usize,
    /// Print one JSON line.
    #[arg(long)]
    json: bool,
}

/// One run's figures.
#[derive(Debug, Clone, Copy)]
struct Figures {
    sim_s: f64,
    wall_s: f64,
    process_wall_s: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Runs `cell run` once in a cell of its own and reads its summary.
fn one_run(args: &BenchRunArgs, tap: bool, k: usize) -> Result<Figures> {
    let cell = OwnCell::new(&format!("br{k}_{}_", tap as u8))?;
    let out = tempfile::tempdir()?;
    let started = monotonic_ns();
    let (s, _) = cell.run_summary(&args.config, &args.scenario, out.path(), tap)?;
    let process_wall_s = (monotonic_ns() - started) as f64 / 1e9;
    Ok(Figures {
        sim_s: s["duration_s"].as_f64().unwrap_or(0.0),
        wall_s: s["wall"]["duration_s"].as_f64().unwrap_or(f64::NAN),
        process_wall_s,
    })
}

/// Runs the variants and prints the figures.
pub fn run(args: BenchRunArgs) -> Result<i32> {
    if args.runs == 0 {
        bail!("--runs must be at least 1");
    }
    let mut variants = Vec::new();
    for tap in [false, true] {
        let mut figures = Vec::new();
        for k in 0..args.runs {
            eprintln!(
                "bench run: {} run {}/{} ({})",
                args.scenario.display(),
                k + 1,
                args.runs,
                if tap { "recorder on" } else { "recorder off" }
            );
            figures.push(one_run(&args, tap, k)?);
        }
        let sim_s = median(figures.iter().map(|f| f.sim_s).collect());
        let wall_s = median(figures.iter().map(|f| f.wall_s).collect());
        let process_wall_s = median(figures.iter().map(|f| f.process_wall_s).collect());
        variants.push(json!({
            "tap": tap,
            "runs": args.runs,
            "sim_s": sim_s,
            "wall_s": wall_s,
            "process_wall_s": process_wall_s,
            "realtime_factor": sim_s / wall_s,
        }));
    }
    let (off, on) = (&variants[0], &variants[1]);
    let report = json!({
        "scenario": args.scenario.display().to_string(),
        "sim_s": off["sim_s"],
        "wall_s": off["wall_s"],
        "realtime_factor": off["realtime_factor"],
        "with_tap": on,
        "tap_wall_ratio": on["wall_s"].as_f64().unwrap_or(0.0) / off["wall_s"].as_f64().unwrap_or(1.0),
    });
    if args.json {
        println!("{report}");
    } else {
        println!(
            "{}: {:.1} s simulated in {:.1} s of wall time (x{:.2}); with the recorder {:.1} s (x{:.2})",
            args.scenario.display(),
            report["sim_s"].as_f64().unwrap_or(0.0),
            report["wall_s"].as_f64().unwrap_or(0.0),
            report["realtime_factor"].as_f64().unwrap_or(0.0),
            on["wall_s"].as_f64().unwrap_or(0.0),
            on["realtime_factor"].as_f64().unwrap_or(0.0),
        );
    }
    Ok(0)
}
