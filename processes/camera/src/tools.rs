//! What the `cell` CLI wires: `cell render` (one frame to a PNG) and `cell bench render`.
//!
//! These touch files and the clock, so they live apart from the pure renderer.

use crate::render::{RenderError, RenderSetup, SimRenderer};
use crate::scene::{flank_facing_flange, reference_scenario, truth_from_scenario, TruthBuildError};
use opencv::core::{Mat, Vector, CV_8UC1};
use opencv::prelude::*;
use shared_types::config::{ConfigError, PoseConfig};
use shared_types::samples::{IMAGE_BYTES, IMAGE_HEIGHT, IMAGE_WIDTH};
use shared_types::scenario::Scenario;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Why `cell render` failed.
#[derive(Debug, thiserror::Error)]
pub enum RenderToFileError {
    /// The scenario or the tool mount is invalid.
    #[error("render setup: {0}")]
    Setup(#[from] ConfigError),
    /// The inserted list names a hole the grid lacks.
    #[error(transparent)]
    Truth(#[from] TruthBuildError),
    /// The frame could not be rendered (e.g. q not finite).
    #[error(transparent)]
    Render(#[from] RenderError),
    /// OpenCV could not write the file.
    #[error("{}: cannot write the image: {reason}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// OpenCV's message, or "unsupported extension".
        reason: String,
    },
}

/// Renders the frame the camera sees at `q` [rad] in `scenario`, with screws in the holes
/// `inserted`, and writes it to `out` (the format follows the extension, e.g. `.png`).
pub fn render_to_file(
    scenario: &Scenario,
    tool_in_flange: &PoseConfig,
    q: &[f64; 7],
    inserted: &[u32],
    out: &Path,
) -> Result<(), RenderToFileError> {
    let mut renderer = SimRenderer::new(RenderSetup::from_scenario(scenario, tool_in_flange))?;
    let truth = truth_from_scenario(scenario, inserted)?;
    let mut pixels = vec![0u8; IMAGE_BYTES];
    renderer.render(&truth, q, 0, &mut pixels)?;
    write_mono8(out, &pixels)
}

/// Writes one 1024x768 mono8 frame with OpenCV's `imwrite`.
pub fn write_mono8(out: &Path, pixels: &[u8]) -> Result<(), RenderToFileError> {
    let fail = |reason: String| RenderToFileError::Write {
        path: out.to_path_buf(),
        reason,
    };
    let mat = Mat::new_rows_cols_with_data(IMAGE_HEIGHT as i32, IMAGE_WIDTH as i32, pixels)
        .map_err(|e| fail(e.message.clone()))?;
    debug_assert_eq!(mat.typ(), CV_8UC1);
    let name = out
        .to_str()
        .ok_or_else(|| fail("the path is not UTF-8".into()))?;
    match opencv::imgcodecs::imwrite(name, &mat, &Vector::new()) {
        Ok(true) => Ok(()),
        Ok(false) => Err(fail(
            "OpenCV wrote nothing (unknown extension or unwritable)".into(),
        )),
        Err(e) => Err(fail(e.message)),
    }
}

/// Frame times of the renderer [ms].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderBench {
    /// Frames rendered.
    pub frames: usize,
    /// Median frame time [ms].
    pub frame_ms_p50: f64,
    /// 99th percentile frame time [ms].
    pub frame_ms_p99: f64,
}

/// Times `frames` renders (prepare + draw) of the reference scene, the camera 0.25 to 0.35 m
/// from the flank, moving along it, with three screws in view; on one thread or on two.
pub fn bench_render(frames: usize, two_threads: bool) -> RenderBench {
    let scenario = reference_scenario();
    let tool = PoseConfig {
        translation: [0.0, 0.0, 0.12],
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    };
    let mut renderer = SimRenderer::new(RenderSetup::from_scenario(&scenario, &tool))
        .expect("the reference scenario is valid")
        .with_two_threads(two_threads);
    let truth = truth_from_scenario(&scenario, &[0, 2, 4]).expect("holes of the grid");
    let mut pixels: Box<[u8; IMAGE_BYTES]> = vec![0u8; IMAGE_BYTES]
        .into_boxed_slice()
        .try_into()
        .expect("one frame");
    let mut ms = Vec::with_capacity(frames.max(1));
    for i in 0..frames.max(1) {
        let phase = i as f64 / frames.max(1) as f64 * core::f64::consts::TAU;
        let flange =
            flank_facing_flange([0.03 * phase.sin(), -0.6 + 0.25 + 0.05 * phase.cos(), 0.5]);
        let start = Instant::now();
        renderer
            .prepare_at_flange(&truth, &flange, i as u64 * 33_333_333)
            .expect("a valid truth");
        renderer.draw(&mut pixels);
        ms.push(start.elapsed().as_secs_f64() * 1e3);
    }
    ms.sort_by(f64::total_cmp);
    let at = |p: f64| ms[((ms.len() - 1) as f64 * p).round() as usize];
    RenderBench {
        frames: ms.len(),
        frame_ms_p50: at(0.5),
        frame_ms_p99: at(0.99),
    }
}
