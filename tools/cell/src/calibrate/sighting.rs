//! The hole sightings of a calibration run: screw vision's own detector on the camera's images,
//! each detection matched to the surveyed hole it stands for.
//!
//! In simulation world/truth gives the surveyed hole centres; on a real cell they come from the
//! flank's drawing and its measured placement. The match uses the coarse mount's estimate of
//! the hole in B, which is off by millimetres, far less than half the hole pitch.

use super::hand_eye::Sighting;
use anyhow::Result;
use cell_runtime::ports::Latest;
use cell_screw_vision::detect::Detector;
use cell_screw_vision::geometry::{CameraModel, ToolHull};
use nalgebra::Vector3;
use shared_types::config::CellConfig;
use shared_types::robot::JointVector;
use shared_types::samples::{CameraImage, HoleState, WorldTruth};

/// One image in this many is searched (images from nearly the same pose add little).
pub const SIGHT_EVERY: u64 = 5;

/// Collects [`Sighting`]s from the camera stream.
pub struct Sighter {
    images: Latest<CameraImage>,
    model: CameraModel,
    detector: Detector,
    hull: ToolHull,
    last_sequence: Option<u64>,
    images_seen: u64,
    /// What was sighted so far.
    pub sightings: Vec<Sighting>,
}

impl Sighter {
    /// A sighter with the cell's coarse model, reading `images`.
    pub fn new(config: &CellConfig, images: Latest<CameraImage>) -> Result<Sighter> {
        let v = &config.vision;
        Ok(Sighter {
            images,
            model: CameraModel::from_config(config),
            detector: Detector::new(v.hole_diameter_m, v.size_tolerance)?,
            hull: ToolHull::default(),
            last_sequence: None,
            images_seen: 0,
            sightings: Vec::new(),
        })
    }

    /// Looks at the newest image, if it is new and its turn, and keeps the sightings of the
    /// empty holes of `truth` in it.
    pub fn look(&mut self, now_ns: u64, truth: Option<&WorldTruth>) -> Result<()> {
        self.images.poll(now_ns);
        let (Some(image), Some(truth)) = (self.images.sample(), truth) else {
            return Ok(());
        };
        if self.last_sequence == Some(image.header.sequence) {
            return Ok(());
        }
        self.last_sequence = Some(image.header.sequence);
        self.images_seen += 1;
        if !self.images_seen.is_multiple_of(SIGHT_EVERY) {
            return Ok(());
        }
        let view = self.detector.detect_image(image, &self.model)?;
        view.tool_silhouette(&mut self.hull);
        let holes = &truth.holes[..truth.hole_count as usize];
        let gate = match_gate(holes.iter().map(|h| Vector3::from(h.position)));
        let b_t_e = self
            .model
            .robot
            .flange_pose(&JointVector::from(image.q_at_capture));
        for d in &self.detector.detections {
            // A hole the tool's silhouette touches is partly hidden: its centroid is off.
            if self.hull.signed_distance(&d.image_point) < d.footprint.diameter {
                continue;
            }
            let nearest = holes
                .iter()
                .map(|h| (Vector3::from(h.position), h.state))
                .min_by(|a, b| {
                    let da = (a.0 - d.base_position).norm();
                    let db = (b.0 - d.base_position).norm();
                    da.total_cmp(&db)
                });
            if let Some((b_x, state)) = nearest {
                if state == HoleState::Empty as u32 && (b_x - d.base_position).norm() < gate {
                    self.sightings.push(Sighting {
                        b_t_e,
                        pixel: d.image_point,
                        b_x,
                    });
                }
            }
        }
        Ok(())
    }
}

/// A detection matches a surveyed hole only within a quarter of the smallest distance between
/// two holes, so it can never match the wrong one.
fn match_gate(holes: impl Iterator<Item = Vector3<f64>> + Clone) -> f64 {
    let mut least = f64::INFINITY;
    for (i, a) in holes.clone().enumerate() {
        for b in holes.clone().skip(i + 1) {
            least = least.min((a - b).norm());
        }
    }
    least / 4.0
}
