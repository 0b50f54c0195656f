//! `cell eval vision` and `cell bench vision`: screw vision against its labelled dataset and
//! its speed goal, on frames the command renders itself (so both work from a fresh clone).

use anyhow::Result;
use shared_types::config::CellConfig;
use shared_types::scenario::Scenario;
use std::path::PathBuf;

/// Arguments of `cell eval vision`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  cell eval vision --json\n  cell eval vision --frames-per-scene 200 deploy/scenarios/*.toml"
)]
pub struct EvalVisionArgs {
    /// Print one JSON line.
    #[arg(long)]
    json: bool,
    /// Frames rendered per scene (built-in scenes plus the scenario files).
    #[arg(long, default_value_t = 90)]
    frames_per_scene: usize,
    /// The cell config whose (coarse) calibration the vision uses.
    #[arg(long, default_value = "deploy/config/cell.toml")]
    config: PathBuf,
    /// Scenario files to add as scenes (default: deploy/scenarios/*.toml when present).
    scenarios: Vec<PathBuf>,
}

/// Arguments of `cell bench vision`.
#[derive(Debug, clap::Args)]
#[command(after_help = "Example:\n  cell bench vision --json")]
pub struct BenchVisionArgs {
    /// Print one JSON line.
    #[arg(long)]
    json: bool,
    /// Frames to time.
    #[arg(long, default_value_t = 300)]
    frames: usize,
    /// The cell config.
    #[arg(long, default_value = "deploy/config/cell.toml")]
    config: PathBuf,
}

fn shipped_scenarios() -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir("deploy/scenarios")
        .map(|d| {
            d.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "toml"))
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    files
}

/// Runs the evaluation; exit code 1 if a goal is missed.
pub fn eval(args: EvalVisionArgs) -> Result<i32> {
    let config: CellConfig = cell_runtime::config::load(&args.config)?;
    let files = if args.scenarios.is_empty() {
        shipped_scenarios()
    } else {
        args.scenarios
    };
    let mut scenarios = Vec::new();
    for path in files {
        let s: Scenario = cell_runtime::config::load(&path)?;
        scenarios.push((path.display().to_string(), s));
    }
    let options = cell_screw_vision::EvalOptions {
        frames_per_scene: args.frames_per_scene,
        scenarios,
    };
    let e = cell_screw_vision::eval_vision(&config, &options, &mut |p| {
        if p.frames_done % 30 == 0 || p.frames_done == p.frames_total {
            eprintln!(
                "eval vision: {} {}/{}",
                p.scene, p.frames_done, p.frames_total
            );
        }
    })?;
    if args.json {
        println!("{}", serde_json::to_string(&e)?);
    } else {
        println!("{e:#?}");
    }
    let met = e.frames >= 500
        && e.hole_recall >= 0.99
        && e.insert_detect_delay_frames_max <= 2
        && e.false_insertions == 0
        && e.position_error_mm_p99 <= 2.0;
    Ok(if met { 0 } else { 1 })
}

/// Runs the benchmark.
pub fn bench(args: BenchVisionArgs) -> Result<i32> {
    let config: CellConfig = cell_runtime::config::load(&args.config)?;
    let b = cell_screw_vision::bench_vision(&config, args.frames)?;
    if args.json {
        println!(
            "{}",
            serde_json::json!({"frames": b.frames, "frame_ms_p50": b.frame_ms_p50, "frame_ms_p99": b.frame_ms_p99})
        );
    } else {
        println!("screw vision: p50 {:.2} ms, p99 {:.2} ms per 1024x768 frame on one core (goal p50 <= 2 ms; the paper: 150 ms)", b.frame_ms_p50, b.frame_ms_p99);
    }
    Ok(0)
}
