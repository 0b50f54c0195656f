//! Screw vision re-run on a recorded cell run and scored against its `world/truth`: the
//! insertions it saw that were not there and the ones it missed, with their times. A recorded
//! run has the camera motion, lighting and calibration error of a real session, which the
//! rendered dataset only approximates.
//!
//! A table row is matched to the true hole nearest its base position. A coarse calibration
//! biases every row by about the same vector (a few mm to cm), far less than half a pitch, so
//! the nearest hole is the right one; a bias of half a pitch would make this scoring wrong.
//!
//! The tightened holes come from the recorded `controller/status`: where the recorded cell
//! tightened a hole its vision had wrongly flagged, the replay cannot see a later real screw in
//! that hole either, and reports it missed. The status names them by the recorded vision's
//! ids, which are not the replay's (vision numbers holes in the order it first sees them, and
//! JPEG noise or a late start changes that order), so [`RecordedTightened`] keeps where the
//! recorded table put each id, and the replay's own track at that place gets the mark.

use cell_screw_vision::track::Content;
use cell_screw_vision::{ScrewVision, VisionError};
use nalgebra::Vector3;
use shared_types::config::CellConfig;
use shared_types::samples::{CameraImage, HoleState, ScrewTable, WorldTruth};
use std::collections::BTreeMap;

/// The holes the recorded controller had tightened, by the place the recorded vision table
/// gave each of their ids.
#[derive(Debug, Clone, Default)]
pub struct RecordedTightened {
    places: BTreeMap<u32, Vector3<f64>>,
    mask: u64,
}

impl RecordedTightened {
    /// Follows a recorded vision/screws table.
    pub fn on_table(&mut self, table: &ScrewTable) {
        let n = (table.hole_count as usize).min(table.holes.len());
        for hole in &table.holes[..n] {
            self.places
                .insert(hole.id, Vector3::from(hole.base_position));
        }
    }

    /// Follows the recorded controller/status's tightened mask.
    pub fn on_status(&mut self, tightened_mask: u64) {
        self.mask = tightened_mask;
    }

    /// Where the tightened holes are, in frame B.
    pub fn places(&self) -> Vec<Vector3<f64>> {
        (0..64u32)
            .filter(|id| self.mask & (1 << id) != 0)
            .filter_map(|id| self.places.get(&id).copied())
            .collect()
    }
}

/// One insertion event the replayed vision got wrong or right.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct InsertionEvent {
    /// Time of the image [s] from the first image.
    pub t_s: f64,
    /// The true hole.
    pub hole: u32,
    /// The table row's id, when there is one.
    pub vision_id: Option<u32>,
}

/// What the replay found.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct RecordingEval {
    /// Images processed.
    pub frames: usize,
    /// Images rejected by the pipeline (bad frames).
    pub rejected_frames: usize,
    /// True insertions seen in `world/truth`.
    pub insertions: usize,
    /// Each true insertion: when `world/truth` first showed the screw, and the hole.
    pub true_insertions: Vec<InsertionEvent>,
    /// Insertions detected, with the time of detection.
    pub detected: Vec<InsertionEvent>,
    /// True insertions never detected before the hole was tightened or the run ended.
    pub missed: Vec<InsertionEvent>,
    /// Rows turning Inserted while their true hole was empty.
    pub false_insertions: Vec<InsertionEvent>,
    /// Largest delay from the true insertion to its detection [s].
    pub detect_delay_s_max: f64,
    /// Median distance from each table row to its true hole, over every image and row [mm]
    /// (a coarse calibration's bias included, the same with raw and JPEG frames).
    pub position_error_mm_p50: f64,
    /// 99th percentile of the same [mm].
    pub position_error_mm_p99: f64,
    /// Largest of the same [mm].
    pub position_error_mm_max: f64,
}

/// Feeds recorded images to a [`ScrewVision`] and scores its table against the truth.
#[derive(Debug)]
pub struct RecordingScore {
    vision: ScrewVision,
    /// A recorded tightened place marks the replay's track within this distance [m]: one
    /// hole diameter, far above the two tables' difference on the same images and far below
    /// a pitch.
    match_radius_m: f64,
    eval: RecordingEval,
    t0_ns: Option<u64>,
    /// Per true hole: the time its screw went in, until detected or tightened.
    pending: Vec<Option<f64>>,
    truth_state: Vec<u32>,
    /// Vision ids already counted as inserted.
    counted: u64,
    /// Every row's distance to its true hole [mm].
    position_mm: Vec<f64>,
}

impl RecordingScore {
    /// A scorer running screw vision as the run's config builds it.
    pub fn new(config: &CellConfig) -> Result<RecordingScore, VisionError> {
        Ok(RecordingScore {
            vision: ScrewVision::new(config)?,
            match_radius_m: config.vision.hole_diameter_m,
            eval: RecordingEval::default(),
            t0_ns: None,
            pending: Vec::new(),
            truth_state: Vec::new(),
            counted: 0,
            position_mm: Vec::new(),
        })
    }

    /// The replay's ids of the tracks at the recorded tightened places.
    fn own_mask(&self, tightened: &[Vector3<f64>]) -> u64 {
        let mut mask = 0u64;
        for place in tightened {
            let nearest = self
                .vision
                .tracker()
                .holes()
                .filter_map(|t| Some((t.id?, (t.base_position - place).norm())))
                .filter(|&(id, d)| id < 64 && d <= self.match_radius_m)
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((id, _)) = nearest {
                mask |= 1 << id;
            }
        }
        mask
    }

    /// Runs one recorded image, published at `log_time_ns`, with the places of the holes the
    /// recorded controller had tightened and the newest truth at that time.
    pub fn image(
        &mut self,
        log_time_ns: u64,
        image: &CameraImage,
        tightened: &[Vector3<f64>],
        truth: &WorldTruth,
    ) -> Result<(), VisionError> {
        let tightened_mask = self.own_mask(tightened);
        let t0 = *self.t0_ns.get_or_insert(log_time_ns);
        let t = log_time_ns.saturating_sub(t0) as f64 * 1e-9;
        self.follow_truth(t, truth);
        self.eval.frames += 1;
        if let Err(e) = self.vision.step(image, tightened_mask) {
            return match e {
                VisionError::Frame(_) => {
                    self.eval.rejected_frames += 1;
                    Ok(())
                }
                other => Err(other),
            };
        }
        let holes = &truth.holes[..(truth.hole_count as usize).min(truth.holes.len())];
        for track in self.vision.tracker().holes().filter(|t| t.id.is_some()) {
            if let Some(hole) = nearest(holes, &track.base_position) {
                let error = track.base_position - Vector3::from(holes[hole].position);
                self.position_mm.push(error.norm() * 1e3);
            }
        }
        for track in self.vision.tracker().holes() {
            let (Some(id), Content::Inserted { .. }) = (track.id, track.content) else {
                continue;
            };
            if id >= 64 || self.counted & (1 << id) != 0 {
                continue;
            }
            self.counted |= 1 << id;
            let Some(hole) = nearest(holes, &track.base_position) else {
                continue;
            };
            let event = InsertionEvent {
                t_s: t,
                hole: holes[hole].id,
                vision_id: Some(id),
            };
            match self.pending.get_mut(hole).and_then(Option::take) {
                Some(since) => {
                    self.eval.detect_delay_s_max = self.eval.detect_delay_s_max.max(t - since);
                    self.eval.detected.push(event);
                }
                None if holes[hole].state == HoleState::Empty as u32 => {
                    self.eval.false_insertions.push(event)
                }
                // Inserted before the vision ever saw it empty, or seen twice: not false.
                None => {}
            }
        }
        Ok(())
    }

    /// Images processed so far.
    pub fn frames(&self) -> usize {
        self.eval.frames
    }

    /// Ends the replay: insertions still pending are missed.
    pub fn finish(mut self) -> RecordingEval {
        let errors = &mut self.position_mm;
        self.eval.position_error_mm_p50 = crate::percentile(errors, 0.5);
        self.eval.position_error_mm_p99 = crate::percentile(errors, 0.99);
        self.eval.position_error_mm_max = errors.last().copied().unwrap_or(f64::NAN);
        for (hole, since) in self.pending.iter().enumerate() {
            if let Some(t) = since {
                self.eval.missed.push(InsertionEvent {
                    t_s: *t,
                    hole: hole as u32,
                    vision_id: None,
                });
            }
        }
        self.eval
    }

    fn follow_truth(&mut self, t: f64, truth: &WorldTruth) {
        let n = (truth.hole_count as usize).min(truth.holes.len());
        self.pending.resize(n, None);
        self.truth_state.resize(n, HoleState::Empty as u32);
        for (i, h) in truth.holes[..n].iter().enumerate() {
            let before = self.truth_state[i];
            if before == HoleState::Empty as u32 && h.state == HoleState::Inserted as u32 {
                self.eval.insertions += 1;
                self.eval.true_insertions.push(InsertionEvent {
                    t_s: t,
                    hole: h.id,
                    vision_id: None,
                });
                self.pending[i] = Some(t);
            }
            if h.state == HoleState::Tightened as u32 {
                if let Some(since) = self.pending[i].take() {
                    self.eval.missed.push(InsertionEvent {
                        t_s: since,
                        hole: h.id,
                        vision_id: None,
                    });
                }
            }
            self.truth_state[i] = h.state;
        }
    }
}

fn nearest(holes: &[shared_types::samples::TruthHole], p: &Vector3<f64>) -> Option<usize> {
    holes
        .iter()
        .map(|h| (Vector3::from(h.position) - p).norm())
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests_config::cell_config;
    use shared_types::samples::{encoding, TruthHole, IMAGE_HEIGHT, IMAGE_WIDTH};

    fn black_image(sequence: u64) -> Box<CameraImage> {
        let mut image: Box<CameraImage> = bytemuck::zeroed_box();
        image.header.sequence = sequence;
        image.width = IMAGE_WIDTH as u32;
        image.height = IMAGE_HEIGHT as u32;
        image.stride = IMAGE_WIDTH as u32;
        image.encoding = encoding::MONO8;
        image.q_at_capture = [0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0];
        image
    }

    fn truth(states: &[HoleState]) -> WorldTruth {
        let mut t: WorldTruth = bytemuck::Zeroable::zeroed();
        t.hole_count = states.len() as u32;
        for (i, s) in states.iter().enumerate() {
            t.holes[i] = TruthHole {
                position: [0.05 * i as f64, -0.6, 0.7],
                state: *s as u32,
                id: i as u32,
            };
        }
        t
    }

    #[test]
    fn an_insertion_the_camera_never_shows_is_missed_at_its_time() {
        let mut score = RecordingScore::new(&cell_config()).unwrap();
        let (empty, inserted) = (HoleState::Empty, HoleState::Inserted);
        let ns = 33_000_000u64;
        for k in 0..10u64 {
            let states = if k < 4 {
                [empty, empty]
            } else {
                [empty, inserted]
            };
            score
                .image(k * ns, &black_image(k), &[], &truth(&states))
                .unwrap();
        }
        // Tightened without ever being seen: missed at once, not again at the end.
        score
            .image(
                10 * ns,
                &black_image(10),
                &[],
                &truth(&[empty, HoleState::Tightened]),
            )
            .unwrap();
        let e = score.finish();
        assert_eq!((e.frames, e.insertions), (11, 1));
        assert!(e.detected.is_empty() && e.false_insertions.is_empty());
        assert_eq!(e.missed.len(), 1, "{e:?}");
        assert_eq!(e.missed[0].hole, 1);
        assert!((e.missed[0].t_s - 4.0 * 0.033).abs() < 1e-9);
    }

    #[test]
    fn a_rejected_frame_is_counted_and_scores_nothing() {
        let mut score = RecordingScore::new(&cell_config()).unwrap();
        let mut bad = black_image(0);
        bad.q_at_capture[2] = f64::NAN;
        score
            .image(0, &bad, &[], &truth(&[HoleState::Empty]))
            .unwrap();
        let e = score.finish();
        assert_eq!((e.frames, e.rejected_frames), (1, 1));
    }
}
