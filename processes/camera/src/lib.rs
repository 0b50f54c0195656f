//! cell-camera: camera/image at 30 Hz from the sim renderer or an OpenCV device or file
//! (DESIGN sections 1 and 5).
//!
//! - [`render`]: [`SimRenderer`], the pure renderer of the on-board camera's view;
//! - [`source`]: the [`FrameSource`] concept and the sim source; [`opencv_source`]: the real one;
//! - [`gate`]: a frame goes out only with the q of a fresh robot/state;
//! - [`scene`]: truths straight from a scenario; [`tools`]: `cell render`, `cell bench render`.
//!
//! ```
//! use cell_camera::{scene, RenderSetup, SimRenderer};
//! use shared_types::config::PoseConfig;
//! use shared_types::samples::IMAGE_BYTES;
//!
//! let scenario = scene::reference_scenario();
//! let tool = PoseConfig { translation: [0.0, 0.0, 0.12], rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]] };
//! let mut renderer = SimRenderer::new(RenderSetup::from_scenario(&scenario, &tool))?;
//! let truth = scene::truth_from_scenario(&scenario, &[1])?;
//! let mut pixels = vec![0u8; IMAGE_BYTES];
//! renderer.render(&truth, &scenario.robot.start_q, 0, &mut pixels)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![warn(missing_docs)]

pub mod cli;
pub mod gate;
pub mod opencv_source;
pub mod render;
pub mod scene;
pub mod source;
#[cfg(test)]
mod testing;
pub mod tools;

pub use opencv_source::{CaptureInput, OpenCvCapture};
pub use render::{RenderError, RenderSetup, SimRenderer};
pub use source::{CaptureScene, FrameCaptureError, FrameSource, SimSource};
