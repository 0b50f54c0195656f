//! The [`FrameSource`] concept: where frames come from, sim or real, behind one interface.
//!
//! A frame is taken in three stages so that the publisher can fill the shared-memory sample
//! in place and only with a frame that is known good:
//! 1. [`FrameSource::grab`] takes the frame and stamps its capture instant;
//! 2. [`FrameSource::prepare`] receives the joint state at capture (and, for the sim, the
//!    world truth) and does everything that can fail;
//! 3. [`FrameSource::write`] writes the prepared 1024x768 mono8 frame; it cannot fail.

use crate::render::{RenderError, RenderSetup, SimRenderer};
use shared_types::config::ConfigError;
use shared_types::samples::{WorldTruth, IMAGE_BYTES};

/// What the process knows at capture.
#[derive(Debug, Clone, Copy)]
pub struct CaptureScene<'a> {
    /// Capture instant [ns, CLOCK_MONOTONIC].
    pub time_ns: u64,
    /// Joint positions of the newest fresh robot/state [rad].
    pub q: &'a [f64; 7],
    /// The newest world/truth, when the source subscribes to it (sim only).
    pub truth: Option<&'a WorldTruth>,
}

/// Why a frame could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum FrameCaptureError {
    /// The device or file could not be opened.
    #[error("{input}: cannot open: {reason}")]
    Open {
        /// The device or file.
        input: String,
        /// Why.
        reason: String,
    },
    /// A frame could not be read or converted.
    #[error("{input}: cannot read a frame: {reason}")]
    Read {
        /// The device or file.
        input: String,
        /// Why.
        reason: String,
    },
    /// A frame is not 1024x768 and resizing was not asked for.
    #[error("{input}: frames are {width}x{height}, the cell needs 1024x768 (pass --resize to scale them)")]
    WrongSize {
        /// The device or file.
        input: String,
        /// Frame width [px].
        width: i32,
        /// Frame height [px].
        height: i32,
    },
    /// The sim source has no world/truth yet.
    #[error("no world/truth received yet")]
    NoTruth,
    /// The sim renderer refused the inputs.
    #[error(transparent)]
    Render(#[from] RenderError),
}

/// A source of camera frames (DESIGN section 5: sim renderer or OpenCV device or file).
pub trait FrameSource {
    /// True when the caller paces the grabs at the stream rate (sim, files); false when
    /// [`FrameSource::grab`] blocks until the device delivers.
    fn paced_by_caller(&self) -> bool;
    /// True when [`CaptureScene::truth`] is needed (the caller then subscribes world/truth).
    fn needs_truth(&self) -> bool;
    /// Stage 1: takes the next frame. `clock` reads CLOCK_MONOTONIC and is read once the frame
    /// has arrived; returns the capture instant, or `None` at the end of a file.
    fn grab(&mut self, clock: &dyn Fn() -> u64) -> Result<Option<u64>, FrameCaptureError>;
    /// Stage 2: readies the grabbed frame for the scene at capture. An error skips this frame
    /// only (the caller counts it and goes on).
    fn prepare(&mut self, scene: &CaptureScene<'_>) -> Result<(), FrameCaptureError>;
    /// Stage 3: writes the prepared frame, row-major mono8, in place.
    fn write(&mut self, pixels: &mut [u8; IMAGE_BYTES]);
}

/// The sim source: renders each frame from world/truth and q with [`SimRenderer`].
#[derive(Debug)]
pub struct SimSource {
    renderer: SimRenderer,
    capture_ns: u64,
}

impl SimSource {
    /// Builds the renderer's tables for `setup`; it draws on two threads when the cell
    /// runs on simulated time (`simulated`), on one otherwise.
    pub fn new(setup: RenderSetup, simulated: bool) -> Result<SimSource, ConfigError> {
        Ok(SimSource {
            renderer: SimRenderer::new(setup)?.with_two_threads(simulated),
            capture_ns: 0,
        })
    }
}

impl FrameSource for SimSource {
    fn paced_by_caller(&self) -> bool {
        true
    }

    fn needs_truth(&self) -> bool {
        true
    }

    fn grab(&mut self, clock: &dyn Fn() -> u64) -> Result<Option<u64>, FrameCaptureError> {
        self.capture_ns = clock();
        Ok(Some(self.capture_ns))
    }

    fn prepare(&mut self, scene: &CaptureScene<'_>) -> Result<(), FrameCaptureError> {
        let truth = scene.truth.ok_or(FrameCaptureError::NoTruth)?;
        Ok(self.renderer.prepare(truth, scene.q, scene.time_ns)?)
    }

    fn write(&mut self, pixels: &mut [u8; IMAGE_BYTES]) {
        self.renderer.draw(pixels);
    }
}
