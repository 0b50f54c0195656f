//! `cell eval accuracy`: where the tool lands on cells nobody tuned for.
//!
//! It generates N random cells ([`cells`]), calibrates `[tightening] approach` (E,sa_T_E*,
//! eq. 26) on those whose true camera mount differs from the config's, as the paper did, runs
//! each on simulated time with `cell run`, and reports the lateral offsets of every touch:
//! the mean vector, p50, p95 and max of the magnitude, and the screws touched. Each cell's
//! files and logs stay in `DIR/cells/NN/`, so any cell can be run again by hand.

pub mod cells;

use crate::own_cell::OwnCell;
use crate::stats::percentile;
use anyhow::{Context, Result};
use cell_recorder::plot::{plot_offsets, OffsetSeries};
use cell_runtime::clock::monotonic_ns;
use cell_runtime::signals::Shutdown;
use cells::GeneratedCell;
use plotters::style::RGBColor;
use serde::Serialize;
use shared_types::config::CellConfig;
use std::path::{Path, PathBuf};

/// The accuracy goals for the touch offsets [mm]: every offset within the first, the mean vector
/// within the second.
pub const GOAL_MAX_MM: f64 = 0.5;
/// See [`GOAL_MAX_MM`].
pub const GOAL_MEAN_MM: f64 = 0.15;

/// Arguments of `cell eval accuracy`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Examples:\n  cell eval accuracy --cells 20 --seed 1            # about 20 min on 2 cores\n  cell eval accuracy --cells 3 --seed 5 --json --out /tmp/acc\n  cell run --config out/accuracy/cells/04/calibrated.toml --scenario out/accuracy/cells/04/scenario.toml"
)]
pub struct EvalAccuracyArgs {
    /// The cell config the generated cells start from.
    #[arg(long, default_value = "deploy/config/cell.toml")]
    config: PathBuf,
    /// Cells to generate and run.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u32).range(1..))]
    cells: u32,
    /// Seed of the generator: cell k is the same for every --cells > k.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Screws `cell calibrate` teaches on, in cells whose camera mount is off.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..))]
    teach_screws: u32,
    /// In cells whose camera mount is off, teach only the approach, as the paper did, and
    /// keep the config's coarse mount (by default the mount is fitted first).
    #[arg(long)]
    keep_camera_mount: bool,
    /// Where accuracy.json, accuracy.png and cells/NN/ go.
    #[arg(long, default_value = "out/accuracy")]
    out: PathBuf,
    /// Print accuracy.json on stdout as well.
    #[arg(long)]
    json: bool,
}

/// One cell's outcome.
#[derive(Debug, Clone, Serialize)]
struct CellResult {
    index: usize,
    name: String,
    grid: [u32; 2],
    pitch_m: f64,
    flank_distance_m: f64,
    camera_off: bool,
    /// Draws rejected for reach before this cell.
    redraws: usize,
    /// The approach the run used [m] (the config's, or the one `cell calibrate` taught).
    approach_m: [f64; 3],
    /// Why the cell could not run to its end, if it could not.
    error: Option<String>,
    screws_total: usize,
    screws_touched: usize,
    collisions: u64,
    fault_halts: usize,
    offset_vectors_mm: Vec<[f64; 2]>,
    offset_max_mm: f64,
    wall_s: f64,
}

/// Offset statistics over a set of touches.
#[derive(Debug, Clone, Serialize, PartialEq)]
struct Stats {
    cells: usize,
    screws_total: usize,
    screws_touched: usize,
    collisions: u64,
    fault_halts: usize,
    /// Mean offset vector, base x and z [mm] (NaN without a touch).
    mean_vector_mm: [f64; 2],
    /// Its magnitude [mm].
    mean_mm: f64,
    p50_mm: f64,
    p95_mm: f64,
    max_mm: f64,
}

impl Stats {
    fn of<'a>(results: impl IntoIterator<Item = &'a CellResult>) -> Stats {
        let results: Vec<&CellResult> = results.into_iter().collect();
        let vectors: Vec<[f64; 2]> = results
            .iter()
            .flat_map(|r| r.offset_vectors_mm.iter().copied())
            .collect();
        let n = vectors.len() as f64;
        let mean = [0, 1].map(|i| vectors.iter().map(|v| v[i]).sum::<f64>() / n);
        let mut magnitudes: Vec<f64> = vectors.iter().map(|v| v[0].hypot(v[1])).collect();
        magnitudes.sort_by(f64::total_cmp);
        Stats {
            cells: results.len(),
            screws_total: results.iter().map(|r| r.screws_total).sum(),
            screws_touched: results.iter().map(|r| r.screws_touched).sum(),
            collisions: results.iter().map(|r| r.collisions).sum(),
            fault_halts: results.iter().map(|r| r.fault_halts).sum(),
            mean_vector_mm: mean,
            mean_mm: mean[0].hypot(mean[1]),
            p50_mm: percentile(&magnitudes, 0.50),
            p95_mm: percentile(&magnitudes, 0.95),
            max_mm: magnitudes.last().copied().unwrap_or(0.0),
        }
    }

    /// Every screw touched without collision, the mean and max within the goals.
    fn meets_goal(&self) -> bool {
        self.screws_touched == self.screws_total
            && self.collisions == 0
            && self.mean_mm < GOAL_MEAN_MM
            && self.max_mm <= GOAL_MAX_MM
    }
}

/// The whole report, accuracy.json.
#[derive(Debug, Serialize)]
struct Report {
    seed: u64,
    goal_max_mm: f64,
    goal_mean_mm: f64,
    goal_met: bool,
    all: Stats,
    /// Cells run with the config's camera mount and the shipped approach.
    camera_exact: Stats,
    /// Cells whose camera mount is off, calibrated first.
    camera_off_calibrated: Stats,
    cells: Vec<CellResult>,
}

/// Generates, calibrates where needed, runs and reports.
pub fn run(args: EvalAccuracyArgs) -> Result<i32> {
    let shutdown = Shutdown::install()?;
    let base: CellConfig = cell_runtime::config::load(&args.config)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut results = Vec::new();
    for index in 0..args.cells as usize {
        if let Some(sig) = shutdown.requested() {
            eprintln!("accuracy: signal {sig}, stopping after {index} cells");
            break;
        }
        let cell = cells::generate(&base, args.seed, index)?;
        let dir = args.out.join("cells").join(format!("{index:02}"));
        let result = run_cell(&args, &cell, index, &dir)?;
        eprintln!("{}", progress_line(&result, args.cells));
        results.push(result);
    }
    let all = Stats::of(&results);
    let report = Report {
        seed: args.seed,
        goal_max_mm: GOAL_MAX_MM,
        goal_mean_mm: GOAL_MEAN_MM,
        goal_met: all.meets_goal(),
        all,
        camera_exact: Stats::of(results.iter().filter(|r| !r.camera_off)),
        camera_off_calibrated: Stats::of(results.iter().filter(|r| r.camera_off)),
        cells: results,
    };
    let text = serde_json::to_string_pretty(&report)?;
    let json_path = args.out.join("accuracy.json");
    std::fs::write(&json_path, &text).with_context(|| format!("{}", json_path.display()))?;
    let png = args.out.join("accuracy.png");
    plot(&report, &png)?;
    if args.json {
        println!("{text}");
    }
    let a = &report.all;
    eprintln!(
        "accuracy: {} cells, {}/{} screws touched, {} collisions; offsets mean ({:+.3}, {:+.3}) mm = {:.3} mm, p50 {:.3}, p95 {:.3}, max {:.3} mm; goal (max <= {GOAL_MAX_MM}, mean < {GOAL_MEAN_MM}) {}; {} and {}",
        a.cells,
        a.screws_touched,
        a.screws_total,
        a.collisions,
        a.mean_vector_mm[0],
        a.mean_vector_mm[1],
        a.mean_mm,
        a.p50_mm,
        a.p95_mm,
        a.max_mm,
        if report.goal_met { "met" } else { "NOT met" },
        json_path.display(),
        png.display()
    );
    Ok(0)
}

/// Writes the cell's files, calibrates it if its camera mount is off, and runs it.
fn run_cell(
    args: &EvalAccuracyArgs,
    cell: &GeneratedCell,
    index: usize,
    dir: &Path,
) -> Result<CellResult> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let scenario_path = dir.join("scenario.toml");
    let config_path = dir.join("cell.toml");
    let header = format!(
        "# Generated by `cell eval accuracy --seed {}`, cell {index}.\n",
        args.seed
    );
    std::fs::write(
        &scenario_path,
        header.clone() + &toml::to_string(&cell.scenario)?,
    )?;
    std::fs::write(&config_path, header + &toml::to_string(&cell.config)?)?;
    let started = monotonic_ns();
    let own = OwnCell::new(&format!("acc{index}_"))?;
    let s = &cell.scenario;
    let mut result = CellResult {
        index,
        name: s.scenario.name.clone(),
        grid: [s.flank.rows, s.flank.cols],
        pitch_m: s.flank.pitch_m,
        flank_distance_m: s.flank.distance_m,
        camera_off: cell.camera_off,
        redraws: cell.redraws,
        approach_m: cell.config.tightening.approach,
        error: None,
        screws_total: s.operator.screw_count(),
        screws_touched: 0,
        collisions: 0,
        fault_halts: 0,
        offset_vectors_mm: Vec::new(),
        offset_max_mm: 0.0,
        wall_s: 0.0,
    };
    let run_config = match cell.camera_off {
        false => config_path,
        true => {
            let calibrated = dir.join("calibrated.toml");
            let mut cmd = own.command("calibrate", &config_path)?;
            cmd.arg("--scenario")
                .arg(&scenario_path)
                .arg("--out")
                .arg(&calibrated)
                .args(["--screws", &args.teach_screws.to_string()]);
            if !args.keep_camera_mount {
                cmd.arg("--camera-mount");
            }
            let output = own.output(&mut cmd)?;
            log(&dir.join("calibrate.log"), &output)?;
            if !output.status.success() {
                result.error = Some(format!(
                    "cell calibrate failed (see {})",
                    dir.join("calibrate.log").display()
                ));
                result.wall_s = (monotonic_ns() - started) as f64 / 1e9;
                return Ok(result);
            }
            let taught: CellConfig = cell_runtime::config::load(&calibrated)?;
            result.approach_m = taught.tightening.approach;
            calibrated
        }
    };
    let (summary, output) = own.run_summary(&run_config, &scenario_path, dir, false)?;
    log(&dir.join("run.log"), &output)?;
    result.screws_touched = summary["screws_touched"].as_u64().unwrap_or(0) as usize;
    result.collisions = summary["collisions"].as_u64().unwrap_or(0);
    result.fault_halts = summary["fault_halts"].as_array().map_or(0, Vec::len);
    result.offset_vectors_mm = serde_json::from_value(summary["offset_vectors_mm"].clone())
        .context("summary.json has no offset_vectors_mm")?;
    result.offset_max_mm = result
        .offset_vectors_mm
        .iter()
        .map(|v| v[0].hypot(v[1]))
        .fold(0.0, f64::max);
    result.wall_s = (monotonic_ns() - started) as f64 / 1e9;
    Ok(result)
}

fn log(path: &Path, output: &std::process::Output) -> Result<()> {
    let text = [&output.stdout[..], &output.stderr[..]].concat();
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

fn progress_line(r: &CellResult, total: u32) -> String {
    let calibration = if r.camera_off {
        "camera mount off, calibrated"
    } else {
        "camera mount exact"
    };
    let outcome = match &r.error {
        Some(e) => e.clone(),
        None => format!(
            "{}/{} touched, {} collisions, max offset {:.3} mm",
            r.screws_touched, r.screws_total, r.collisions, r.offset_max_mm
        ),
    };
    format!(
        "accuracy: cell {}/{total} {}: {}x{} grid, flank {:.3} m, {calibration}: {outcome} ({:.0} s)",
        r.index + 1,
        r.name,
        r.grid[0],
        r.grid[1],
        -r.flank_distance_m,
        r.wall_s
    )
}

fn plot(report: &Report, png: &Path) -> Result<()> {
    let of = |camera_off: bool| {
        report
            .cells
            .iter()
            .filter(|r| r.camera_off == camera_off)
            .flat_map(|r| r.offset_vectors_mm.iter().map(|v| (String::new(), *v)))
            .collect()
    };
    let series = [
        OffsetSeries {
            name: "camera mount exact",
            color: RGBColor(200, 30, 30),
            touches: of(false),
        },
        OffsetSeries {
            name: "camera mount off, calibrated",
            color: RGBColor(30, 90, 200),
            touches: of(true),
        },
    ];
    let a = &report.all;
    let caption = format!(
        "{} cells (seed {}): mean {:.2} mm, p95 {:.2}, max {:.2} mm",
        a.cells, report.seed, a.mean_mm, a.p95_mm, a.max_mm
    );
    Ok(plot_offsets(png, &caption, &series, 640)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(camera_off: bool, offsets: Vec<[f64; 2]>) -> CellResult {
        CellResult {
            index: 0,
            name: "c".into(),
            grid: [2, 3],
            pitch_m: 0.05,
            flank_distance_m: -0.6,
            camera_off,
            redraws: 0,
            approach_m: [0.0; 3],
            error: None,
            screws_total: 3,
            screws_touched: offsets.len(),
            collisions: 0,
            fault_halts: 0,
            offset_max_mm: 0.0,
            offset_vectors_mm: offsets,
            wall_s: 1.0,
        }
    }

    #[test]
    fn statistics_cover_every_touch_and_judge_the_goal() {
        let a = result(false, vec![[0.1, 0.0], [0.0, 0.2], [-0.3, 0.4]]);
        let b = result(true, vec![[0.2, 0.0], [0.0, 0.0], [0.0, -0.1]]);
        let s = Stats::of([&a, &b]);
        assert_eq!((s.screws_total, s.screws_touched), (6, 6));
        assert!((s.mean_vector_mm[0] - 0.0).abs() < 1e-12);
        assert!((s.mean_vector_mm[1] - 0.5 / 6.0).abs() < 1e-12);
        assert_eq!(s.max_mm, 0.5);
        assert_eq!(s.p50_mm, 0.1);
        assert_eq!(s.p95_mm, 0.5);
        assert!(s.meets_goal());
        let short = result(false, vec![[0.1, 0.0]]);
        assert!(!Stats::of([&short]).meets_goal(), "2 screws untouched");
        let far = result(false, vec![[0.6, 0.0], [0.0, 0.0], [0.0, 0.0]]);
        assert!(!Stats::of([&far]).meets_goal(), "0.6 mm");
    }
}
