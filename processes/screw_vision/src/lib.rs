//! cell-screw-vision: holes and newly inserted screws from camera images (paper, section IV-B).
//!
//! Each camera image goes through [`ScrewVision::step`]: hole detection (Sobel, erosion,
//! connected components; [`detect`]), projection of each centroid into frame B through the
//! image's `q_at_capture`, the coarse E_T_C and the known flank plane ([`geometry`]), the hole
//! table with stable ids ([`track`]), kept consistent with each view under a coarse calibration
//! by an affine drift fit ([`drift`]), and insertion detection by the normalised correlation of
//! hole patches between consecutive images ([`patch`]). [`ScrewVision::write_table`] fills the
//! `vision/screws` sample. The library opens no port, reads no clock and no file.
//!
//! ```
//! use cell_screw_vision::ScrewVision;
//! # fn config() -> shared_types::config::CellConfig {
//! #     let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"),
//! #         "/../../deploy/config/cell.toml")).unwrap();
//! #     toml::from_str(&text).unwrap()
//! # }
//! let mut vision = ScrewVision::new(&config())?;
//! let mut image: Box<shared_types::samples::CameraImage> = bytemuck::zeroed_box();
//! image.width = 1024;
//! image.height = 768;
//! image.stride = 1024;
//! image.encoding = shared_types::samples::encoding::MONO8;
//! image.q_at_capture = [0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0];
//! let report = vision.step(&image, 0)?;
//! assert_eq!(report.detections, 0); // a black frame shows no hole
//! let mut table = bytemuck::Zeroable::zeroed();
//! vision.write_table(&mut table);
//! assert_eq!(table.target, -1);
//! # Ok::<(), cell_screw_vision::VisionError>(())
//! ```
#![warn(missing_docs)]

pub mod detect;
pub mod drift;
pub mod error;
pub mod geometry;
pub mod patch;
#[cfg(test)]
mod testing;
pub mod track;

use detect::Detector;
pub use error::VisionError;
use geometry::{CameraModel, ToolHull};
use opencv::prelude::*;
use patch::GreyImage;
use shared_types::config::CellConfig;
use shared_types::samples::{
    CameraImage, Hole, ScrewTable, IMAGE_HEIGHT, IMAGE_WIDTH, JOINTS, MAX_HOLES,
};
use shared_types::validate::Validate;
use track::{Content, FrameContext, InsertionRule, Parts, Tracker};

/// What one step did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepReport {
    /// Holes detected in the image.
    pub detections: usize,
    /// Holes in the table.
    pub holes: usize,
}

/// The screw vision pipeline and its hole table.
#[derive(Debug)]
pub struct ScrewVision {
    model: CameraModel,
    detector: Detector,
    tracker: Tracker,
    hull: ToolHull,
    image_sequence: u64,
    q_at_capture: [f64; JOINTS],
}

impl ScrewVision {
    /// A pipeline for the cell `config` (its coarse calibration, flank and `[vision]`).
    pub fn new(config: &CellConfig) -> Result<ScrewVision, VisionError> {
        let v = &config.vision;
        let ratio = v.screw_diameter_m / v.hole_diameter_m;
        let rule = InsertionRule {
            ncc_threshold: v.ncc_threshold,
            min_brightening: ratio * ratio / 4.0,
        };
        Ok(ScrewVision {
            model: CameraModel::from_config(config),
            detector: Detector::new(v.hole_diameter_m, v.size_tolerance)?,
            tracker: Tracker::new(
                Parts {
                    hole_diameter_m: v.hole_diameter_m,
                    screw_diameter_m: v.screw_diameter_m,
                    screw_protrusion_m: v.screw_protrusion_m,
                },
                rule,
            ),
            hull: ToolHull::default(),
            image_sequence: 0,
            q_at_capture: [0.0; JOINTS],
        })
    }

    /// The camera model in use.
    pub fn model(&self) -> &CameraModel {
        &self.model
    }

    /// The hole table.
    pub fn tracker(&self) -> &Tracker {
        &self.tracker
    }

    /// Processes one image; `tightened_mask` is `controller/status.tightened_mask` (bit i: hole
    /// id i is tightened). A rejected frame leaves the table as it was.
    pub fn step(
        &mut self,
        image: &CameraImage,
        tightened_mask: u64,
    ) -> Result<StepReport, VisionError> {
        image.validate().map_err(VisionError::Frame)?;
        let view = self.detector.detect_image(image, &self.model)?;
        view.tool_silhouette(&mut self.hull);
        let small = self.detector.small();
        let half = GreyImage {
            pixels: small.data_bytes()?,
            width: IMAGE_WIDTH / 2,
            height: IMAGE_HEIGHT / 2,
            stride: IMAGE_WIDTH / 2,
        };
        let ctx = FrameContext {
            view: &view,
            half,
            tool: &self.hull,
            image_sequence: image.header.sequence,
            tightened_mask,
        };
        self.tracker.update(&self.detector.detections, &ctx);
        self.image_sequence = image.header.sequence;
        self.q_at_capture = image.q_at_capture;
        Ok(StepReport {
            detections: self.detector.detections.len(),
            holes: self.tracker.holes().count(),
        })
    }

    /// Fills the payload of a `vision/screws` sample (not the header) from the last image: rows
    /// in id order, and `target` = the row of the newest inserted, untightened screw or -1. An
    /// occluded inserted screw stays the target: its position is known from before.
    pub fn write_table(&self, out: &mut ScrewTable) {
        out.image_sequence = self.image_sequence;
        out.q_at_capture = self.q_at_capture;
        let mut n = 0;
        for t in self.tracker.holes().take(MAX_HOLES) {
            let p = t.image_point;
            out.holes[n] = Hole {
                id: t.id.unwrap_or_default(),
                state: t.state() as u32,
                base_position: t.base_position.into(),
                image_point: [
                    p.x.clamp(0.0, IMAGE_WIDTH as f64),
                    p.y.clamp(0.0, IMAGE_HEIGHT as f64),
                ],
                correlation: t.correlation.clamp(-1.0, 1.0),
            };
            n += 1;
        }
        out.holes[..n].sort_unstable_by_key(|h| h.id);
        out.holes[n..].fill(bytemuck::Zeroable::zeroed());
        out.hole_count = n as u32;
        out.target = self.target_row(&out.holes[..n]);
    }

    fn target_row(&self, rows: &[Hole]) -> i32 {
        let newest = self
            .tracker
            .holes()
            .filter_map(|t| match t.content {
                Content::Inserted { since } => Some((since, t.id?)),
                _ => None,
            })
            .max();
        newest
            .and_then(|(_, id)| rows.iter().position(|h| h.id == id))
            .map_or(-1, |i| i as i32)
    }
}

/// At most one warning per period (the runtime's rate limit).
pub use cell_runtime::rate_limit::RateLimit as WarnLimiter;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::cell_config;
    use shared_types::validate::SampleError;

    fn image() -> Box<CameraImage> {
        let mut image: Box<CameraImage> = bytemuck::zeroed_box();
        image.width = IMAGE_WIDTH as u32;
        image.height = IMAGE_HEIGHT as u32;
        image.stride = IMAGE_WIDTH as u32;
        image.encoding = shared_types::samples::encoding::MONO8;
        image.q_at_capture = [-1.4, -0.5, 0.2, 1.7, 0.1, -0.9, 0.3];
        image
    }

    #[test]
    fn bad_frames_are_rejected_by_name_and_leave_the_table_alone() {
        let mut vision = ScrewVision::new(&cell_config()).unwrap();
        let mut good = image();
        good.header.sequence = 4;
        vision.step(&good, 0).unwrap();
        let mut bad = image();
        bad.width = 640;
        bad.header.sequence = 5;
        let e = vision.step(&bad, 0).unwrap_err();
        assert!(
            matches!(
                e,
                VisionError::Frame(SampleError::WrongSize { field: "width", .. })
            ),
            "{e}"
        );
        let mut nan = image();
        nan.q_at_capture[3] = f64::NAN;
        let e = vision.step(&nan, 0).unwrap_err();
        assert!(matches!(
            e,
            VisionError::Frame(SampleError::NotFinite {
                field: "q_at_capture",
                index: 3
            })
        ));
        let mut mono16 = image();
        mono16.encoding = 2;
        assert!(vision.step(&mono16, 0).is_err());
        let mut table: ScrewTable = bytemuck::Zeroable::zeroed();
        vision.write_table(&mut table);
        assert_eq!(table.image_sequence, 4);
        assert_eq!(table.q_at_capture, good.q_at_capture);
    }

    #[test]
    fn warnings_are_rate_limited_and_count_what_they_hid() {
        let mut w = WarnLimiter::new(1_000);
        assert_eq!(w.allow(0), Some(0));
        assert_eq!(w.allow(10), None);
        assert_eq!(w.allow(999), None);
        assert_eq!(w.allow(1_000), Some(2));
    }
}
