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
    let options = cell_vision_eval::EvalOptions {
        frames_per_scene: args.frames_per_scene,
        scenarios,
    };
    let e = cell_vision_eval::eval_vision(&config, &options, &mut |p| {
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
    // Every screw found, within two frames of its hole's first clear view with the screw in.
    let cases_met = e
        .by_case
        .iter()
        .all(|c| c.missed == 0 && c.delay_frames_max <= 2);
    let met = e.frames >= 500
        && e.hole_recall >= 0.99
        && cases_met
        && e.false_insertions == 0
        && e.position_error_mm_p99 <= 2.0;
    Ok(if met { 0 } else { 1 })
}

/// Runs the benchmark.
pub fn bench(args: BenchVisionArgs) -> Result<i32> {
    let config: CellConfig = cell_runtime::config::load(&args.config)?;
    let b = cell_vision_eval::bench_vision(&config, args.frames)?;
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

/// Arguments of `cell eval recording`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  cell run --scenario deploy/scenarios/calibration_error.toml --out out/cal\n  \
cell eval recording out/cal/cell.mcap --json --plot out/cal/vision.png\n\n\
Needs the camera/image (raw, or the JPEG frames `cell tap` records by default), controller/status, world/truth, \
supervisor/mode and vision/screws channels (a simulated run recorded by `cell tap`). To measure what JPEG costs screw vision, \
record with `cell run --raw-images` and compare --jpeg-quality Q against no flag on the same file. \
Exit code 1 when an insertion was missed or falsely seen."
)]
pub struct EvalRecordingArgs {
    /// The recording.
    #[arg(value_name = "FILE.mcap")]
    mcap: PathBuf,
    /// The cell config the run used (its coarse calibration and `[vision]`).
    #[arg(long, default_value = "deploy/config/cell.toml")]
    config: PathBuf,
    /// Print one JSON line.
    #[arg(long)]
    json: bool,
    /// Also draw the timeline (true insertions, detections, misses, false insertions) here.
    #[arg(long, value_name = "FILE.png")]
    plot: Option<PathBuf>,
    /// Send every frame through JPEG at this quality (30..100) before scoring: what screw
    /// vision sees on a compressed recording, measured on the raw frames of the same run.
    #[arg(long, value_name = "Q", value_parser = jpeg_quality)]
    jpeg_quality: Option<u8>,
}

/// `--jpeg-quality`: within the recorder's range (`shared_types::config::JPEG_QUALITY`).
fn jpeg_quality(text: &str) -> Result<u8, String> {
    let range = shared_types::config::JPEG_QUALITY;
    match text.parse::<u8>() {
        Ok(q) if range.contains(&q) => Ok(q),
        _ => Err(format!(
            "{text:?} is not a JPEG quality from {} to {}",
            range.start(),
            range.end()
        )),
    }
}

/// Re-runs screw vision on a recording and scores it; exit code 1 on a missed or false
/// insertion.
pub fn eval_recording(args: EvalRecordingArgs) -> Result<i32> {
    use crate::launcher::{
        observe::RunLog,
        summary::{HandCounts, TouchOffsets},
    };
    use cell_recorder::read::{decode, for_each_raw_readable, require_streams};
    use cell_vision_eval::recording::RecordingScore;
    use shared_types::samples::{
        CameraImage, ControllerStatus, SampleHeader, ScrewTable, SupervisorMode, WorldTruth,
    };
    use shared_types::streams::{
        CAMERA_IMAGE, CONTROLLER_STATUS, SUPERVISOR_MODE, VISION_SCREWS, WORLD_TRUTH,
    };

    let config: CellConfig = cell_runtime::config::load(&args.config)?;
    let names = [
        CAMERA_IMAGE.spec.name,
        CONTROLLER_STATUS.spec.name,
        WORLD_TRUTH.spec.name,
        SUPERVISOR_MODE.spec.name,
        VISION_SCREWS.spec.name,
    ];
    let mut score = RecordingScore::new(&config)?;
    let mut truth: Option<Box<WorldTruth>> = None;
    let mut tightened = cell_vision_eval::recording::RecordedTightened::default();
    let mut image: Box<CameraImage> = bytemuck::zeroed_box();
    let mut jpeg = args.jpeg_quality.map(cell_recorder::jpeg::JpegEncoder::new);
    // The run as `cell run` saw it, for the hand counts: times from the first sample.
    let mut log: Option<RunLog> = None;
    let mut last_ns = 0;
    let quiet = &mut |_: String| {};
    // Fault halts, re-arms and touches for the timeline, timed from the first scored image.
    let mut marks = cell_recorder::marks::Marks::default();
    let mut first_scored_ns = None;
    let wanted = |t: &str| names.contains(&t);
    let summary = for_each_raw_readable::<anyhow::Error>(&args.mcap, &wanted, |raw| {
        // Every payload starts with its header.
        let header_bytes = &raw.data[..std::mem::size_of::<SampleHeader>()];
        let source_ns = bytemuck::pod_read_unaligned::<SampleHeader>(header_bytes).source_time_ns;
        let run = log.get_or_insert_with(|| RunLog::new(source_ns));
        last_ns = last_ns.max(source_ns);
        match raw.spec.name {
            n if n == SUPERVISOR_MODE.spec.name => {
                run.on_mode(&decode::<SupervisorMode>(&raw), quiet);
            }
            n if n == VISION_SCREWS.spec.name => {
                let table = decode::<ScrewTable>(&raw);
                run.on_table(&table);
                tightened.on_table(&table);
            }
            n if n == WORLD_TRUTH.spec.name => {
                let w = decode::<WorldTruth>(&raw);
                run.on_truth(&w, quiet);
                marks.on_truth(raw.log_time, &w);
                truth = Some(Box::new(w));
            }
            n if n == CONTROLLER_STATUS.spec.name => {
                let status = decode::<ControllerStatus>(&raw);
                run.on_status(&status, quiet);
                marks.on_status(raw.log_time, &status);
                tightened.on_status(status.tightened_mask);
            }
            _ => {
                let Some(truth) = truth.as_deref() else {
                    return Ok(()); // nothing to score against yet
                };
                first_scored_ns.get_or_insert(raw.log_time);
                bytemuck::bytes_of_mut(image.as_mut()).copy_from_slice(raw.data);
                if let Some(encoder) = jpeg.as_mut() {
                    cell_recorder::jpeg::round_trip(encoder, &mut image)?;
                }
                score.image(raw.log_time, &image, &tightened.places(), truth)?;
                let frames = score.frames();
                if frames.is_multiple_of(300) {
                    eprintln!("eval recording: {frames} images");
                }
            }
        }
        Ok(())
    })?;
    require_streams(&args.mcap, &summary, &names)?;
    if let Some(t) = &summary.truncated {
        eprintln!("eval recording: warning: {}: {t}", args.mcap.display());
    }
    let e = score.finish();
    // The hand counts and the touch offsets, as `summary.json` has them.
    let run_figures = log.map(|run| {
        let end_s = last_ns.saturating_sub(run.t0_ns()) as f64 / 1e9;
        (HandCounts::of(&run, end_s), TouchOffsets::of(&run.touches))
    });
    if let Some(png) = &args.plot {
        let marks = marks.into_sorted();
        crate::recording_plot::timeline(png, &e, &marks, first_scored_ns.unwrap_or(0))?;
        eprintln!("eval recording: timeline in {}", png.display());
    }
    if args.json {
        let mut line = serde_json::to_value(&e)?;
        if let (Some((hand, offsets)), Some(map)) = (&run_figures, line.as_object_mut()) {
            for part in [serde_json::to_value(hand)?, serde_json::to_value(offsets)?] {
                map.extend(part.as_object().cloned().unwrap_or_default());
            }
        }
        if let Some(map) = line.as_object_mut() {
            let at = summary.truncated.as_ref().map(|t| t.offset);
            map.insert("truncated_at_byte".into(), at.into());
        }
        println!("{line}");
    } else {
        println!("{e:#?}");
        if let Some((hand, offsets)) = &run_figures {
            println!("{hand:#?}\n{offsets:#?}");
        }
    }
    Ok(if e.missed.is_empty() && e.false_insertions.is_empty() {
        0
    } else {
        1
    })
}
