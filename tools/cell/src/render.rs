//! `cell render` and `cell bench render`: one simulated camera frame to PNG, so a person can
//! see what the vision sees; and the renderer's speed.

use anyhow::{Context, Result};
use shared_types::config::CellConfig;
use shared_types::scenario::Scenario;
use std::path::PathBuf;

/// Arguments of `cell render`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  cell render --scenario deploy/scenarios/dim_light.toml --q 0.8,0.6,0.4,-1.4,0.2,0.9,0 --inserted 1,2 --out frame.png"
)]
pub struct RenderArgs {
    /// The scenario (true intrinsics, E_T_C, flank, lighting, noise).
    #[arg(long)]
    scenario: PathBuf,
    /// Joint positions [rad], seven comma-separated values (default: the scenario's start pose).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    q: Option<Vec<f64>>,
    /// Holes with an inserted screw.
    #[arg(long, value_delimiter = ',')]
    inserted: Vec<u32>,
    /// The cell config (its E_T_tool places the tool).
    #[arg(long, default_value = "deploy/config/cell.toml")]
    config: PathBuf,
    /// The PNG to write.
    #[arg(long)]
    out: PathBuf,
}

/// Arguments of `cell bench render`.
#[derive(Debug, clap::Args)]
#[command(after_help = "Example:\n  cell bench render --json")]
pub struct BenchRenderArgs {
    /// Print one JSON line.
    #[arg(long)]
    json: bool,
    /// Frames to render.
    #[arg(long, default_value_t = 200)]
    frames: usize,
}

#[cfg(test)]
impl RenderArgs {
    /// The `--q` values as given, if any.
    pub fn q_values(&self) -> Option<&[f64]> {
        self.q.as_deref()
    }
}

/// Renders one frame.
pub fn run(args: RenderArgs) -> Result<i32> {
    let scenario: Scenario = cell_runtime::config::load(&args.scenario)?;
    let config: CellConfig = cell_runtime::config::load(&args.config)?;
    let q: [f64; 7] = match args.q {
        Some(q) => {
            let n = q.len();
            q.try_into().map_err(|_| {
                anyhow::anyhow!("--q needs exactly 7 comma-separated values, got {n}")
            })?
        }
        None => scenario.robot.start_q,
    };
    anyhow::ensure!(
        q.iter().all(|v| v.is_finite()),
        "--q has a value that is not a finite number"
    );
    cell_camera::tools::render_to_file(
        &scenario,
        &config.calibration.tool_in_flange,
        &q,
        &args.inserted,
        &args.out,
    )
    .with_context(|| format!("rendering {}", args.out.display()))?;
    println!("wrote {}", args.out.display());
    Ok(0)
}

/// Times the renderer.
pub fn bench(args: BenchRenderArgs) -> Result<i32> {
    anyhow::ensure!(args.frames >= 10, "--frames must be at least 10");
    // One thread (real time) is the baseline; two threads is what simulated time uses.
    let one = cell_camera::tools::bench_render(args.frames, false);
    let two = cell_camera::tools::bench_render(args.frames, true);
    let ratio = one.frame_ms_p50 / two.frame_ms_p50;
    if args.json {
        println!(
            "{}",
            serde_json::json!({"frames": one.frames, "frame_ms_p50": one.frame_ms_p50, "frame_ms_p99": one.frame_ms_p99,
                "two_threads": {"frame_ms_p50": two.frame_ms_p50, "frame_ms_p99": two.frame_ms_p99},
                "two_thread_speedup_p50": ratio})
        );
    } else {
        println!(
            "render: one thread p50 {:.2} ms, p99 {:.2} ms; two threads p50 {:.2} ms, p99 {:.2} ms (x{ratio:.2}) over {} frames (goal <= 10 ms)",
            one.frame_ms_p50, one.frame_ms_p99, two.frame_ms_p50, two.frame_ms_p99, one.frames
        );
    }
    Ok(0)
}
