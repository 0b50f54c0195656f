//! Screw vision measured from the tool side (`cell eval`, `cell bench vision`), so the
//! vision process links neither the renderer nor the scoring.
//!
//! Measurement on rendered frames: the labelled robustness dataset ([`eval_vision`]) and the
//! per-frame speed benchmark ([`bench_vision`]). Frames come from `cell_camera`'s
//! [`SimRenderer`], so both work from a fresh clone. (These two functions read the clock and
//! report progress through a callback; the pipeline itself does neither.)
//!
//! Scoring (`VisionEval`):
//! - **recall**: over holes that are empty, wholly in the image, clear of the tool and in view
//!   for a second frame (a new hole needs two sightings to get an id), the fraction with a
//!   table row detected in this image within half a hole diameter of its true image point;
//! - **insertion delay**: frames from the first frame that shows the screw with its hole in
//!   clear view to the frame whose table says Inserted (a missed insertion counts the frames
//!   left in its scene); also per [`InsertionCase`]: in view, in place from the start, and
//!   put in while the hole was out of view;
//! - **false insertions**: rows turning Inserted where the truth has no new screw;
//! - **position error**: for scenes with true calibration, the distance between a detected
//!   row's base position and the true hole centre [mm].

pub mod recording;
pub mod scenes;
pub mod trajectory;

use cell_camera::scene::{truth_from_scenario, TruthBuildError};
use cell_camera::{RenderError, RenderSetup, SimRenderer};
use cell_screw_vision::{ScrewVision, VisionError};
use scenes::{frame_time, in_clear_view, in_image, truth_model, Scene, ScheduledInsertion};
use shared_types::config::{CellConfig, ConfigError};
use shared_types::samples::{encoding, CameraImage, HoleState, IMAGE_HEIGHT, IMAGE_WIDTH};
use shared_types::scenario::Scenario;

pub use scenes::{builtin_scenes, file_scene, InsertionCase};

#[cfg(test)]
mod tests_config {
    /// `deploy/config/cell.toml`.
    pub fn cell_config() -> shared_types::config::CellConfig {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/config/cell.toml");
        toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
    }
}

/// Why an evaluation or benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The render setup of a scene is invalid.
    #[error("scene {scene}: render setup: {source}")]
    Setup {
        /// The scene.
        scene: String,
        /// What is wrong.
        source: ConfigError,
    },
    /// A frame could not be rendered.
    #[error("scene {scene}: rendering: {source}")]
    Render {
        /// The scene.
        scene: String,
        /// The renderer's error.
        source: RenderError,
    },
    /// The truth could not be built.
    #[error("scene {scene}: truth: {source}")]
    Truth {
        /// The scene.
        scene: String,
        /// The error.
        source: TruthBuildError,
    },
    /// The pipeline failed.
    #[error("scene {scene}: {source}")]
    Vision {
        /// The scene.
        scene: String,
        /// The pipeline's error.
        source: VisionError,
    },
    /// No arm posture shows the scene's flank.
    #[error("scene {scene}: no arm posture faces its flank")]
    Unreachable {
        /// The scene.
        scene: String,
    },
    /// Asked for no frames.
    #[error("asked for {0} frames; at least 1 is needed")]
    NoFrames(usize),
}

/// What to evaluate.
#[derive(Debug, Clone, Default)]
pub struct EvalOptions {
    /// Frames per scene (the built-in scenes are six; 90 each gives 540 frames).
    pub frames_per_scene: usize,
    /// Extra scenes from scenario files (name, scenario), e.g. `deploy/scenarios/*.toml`.
    pub scenarios: Vec<(String, Scenario)>,
}

/// Progress of a long evaluation, for a caller to show.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalProgress<'a> {
    /// The scene being run.
    pub scene: &'a str,
    /// Frames done so far, all scenes.
    pub frames_done: usize,
    /// Frames in all.
    pub frames_total: usize,
}

/// Scores of the labelled dataset (see the module docs).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct VisionEval {
    /// Frames processed.
    pub frames: usize,
    /// Scenes run.
    pub scenes: usize,
    /// Holes recalled over holes that should be (in [0, 1]).
    pub hole_recall: f64,
    /// Insertions in the dataset.
    pub insertions: usize,
    /// Insertions never detected.
    pub missed_insertions: usize,
    /// Worst insertion delay [frames].
    pub insert_detect_delay_frames_max: usize,
    /// Rows that turned Inserted with no new screw.
    pub false_insertions: usize,
    /// 99th percentile of the base-frame position error with true calibration [mm].
    pub position_error_mm_p99: f64,
    /// The insertion figures of each case.
    pub by_case: Vec<CaseEval>,
}

/// The insertion figures of one [`InsertionCase`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct CaseEval {
    /// The case.
    pub case: InsertionCase,
    /// Scenes whose sweep allowed one (see [`scenes`]).
    pub insertions: usize,
    /// Never detected.
    pub missed: usize,
    /// Median delay of the detected ones, from the hole's first clear view with the screw in
    /// [frames] (NaN with none).
    pub delay_frames_p50: f64,
    /// Worst delay of the detected ones [frames] (0 with none).
    pub delay_frames_max: usize,
}

impl VisionEval {
    /// The figures of `case`.
    pub fn case(&self, case: InsertionCase) -> Option<&CaseEval> {
        self.by_case.iter().find(|c| c.case == case)
    }
}

/// Per-frame time of the pipeline [ms].
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct VisionBench {
    /// Frames timed.
    pub frames: usize,
    /// Median.
    pub frame_ms_p50: f64,
    /// 99th percentile.
    pub frame_ms_p99: f64,
}

/// Renders and runs the dataset: the built-in scenes derived from `config` plus the scenario
/// files of `options`, and scores the pipeline against the truth.
pub fn eval_vision(
    config: &CellConfig,
    options: &EvalOptions,
    progress: &mut dyn FnMut(EvalProgress<'_>),
) -> Result<VisionEval, EvalError> {
    let n = options.frames_per_scene;
    if n == 0 {
        return Err(EvalError::NoFrames(n));
    }
    let mut scenes = builtin_scenes(config, n)?;
    for (name, s) in &options.scenarios {
        scenes.push(file_scene(name, config, s, n)?);
    }
    let total = scenes.len() * n;
    let mut score = Score::default();
    let mut image: Box<CameraImage> = blank_image();
    for (i, scene) in scenes.iter().enumerate() {
        run_scene(scene, n, &mut image, &mut score, &mut |k| {
            progress(EvalProgress {
                scene: &scene.name,
                frames_done: i * n + k,
                frames_total: total,
            })
        })?;
    }
    Ok(score.finish(scenes.len()))
}

/// Times [`ScrewVision::step`] on `frames` rendered frames of the nominal built-in scene (one
/// OpenCV thread, as on a loaded cell PC core). Rendering is not timed.
pub fn bench_vision(config: &CellConfig, frames: usize) -> Result<VisionBench, EvalError> {
    if frames == 0 {
        return Err(EvalError::NoFrames(frames));
    }
    let threads = opencv::core::get_num_threads().unwrap_or(1);
    let _ = opencv::core::set_num_threads(1);
    let result = bench_frames(config, frames);
    let _ = opencv::core::set_num_threads(threads);
    result
}

fn bench_frames(config: &CellConfig, frames: usize) -> Result<VisionBench, EvalError> {
    let scene = builtin_scenes(config, frames)?.swap_remove(0);
    let mut renderer = renderer_for(&scene)?;
    let mut vision = vision_for(&scene)?;
    let mut image = blank_image();
    let mut ms = Vec::with_capacity(frames);
    for k in 0..frames {
        render_frame(&scene, &mut renderer, k, &mut image)?;
        let start = std::time::Instant::now();
        vision
            .step(&image, 0)
            .map_err(|source| vision_error(&scene, source))?;
        ms.push(start.elapsed().as_secs_f64() * 1e3);
    }
    Ok(VisionBench {
        frames,
        frame_ms_p50: percentile(&mut ms, 0.5),
        frame_ms_p99: percentile(&mut ms, 0.99),
    })
}

fn blank_image() -> Box<CameraImage> {
    let mut image: Box<CameraImage> = bytemuck::zeroed_box();
    image.width = IMAGE_WIDTH as u32;
    image.height = IMAGE_HEIGHT as u32;
    image.stride = IMAGE_WIDTH as u32;
    image.encoding = encoding::MONO8;
    image
}

fn renderer_for(scene: &Scene) -> Result<SimRenderer, EvalError> {
    let setup =
        RenderSetup::from_scenario(&scene.scenario, &scene.config.calibration.tool_in_flange);
    SimRenderer::new(setup).map_err(|source| EvalError::Setup {
        scene: scene.name.clone(),
        source,
    })
}

fn vision_for(scene: &Scene) -> Result<ScrewVision, EvalError> {
    ScrewVision::new(&scene.config).map_err(|source| vision_error(scene, source))
}

fn vision_error(scene: &Scene, source: VisionError) -> EvalError {
    EvalError::Vision {
        scene: scene.name.clone(),
        source,
    }
}

/// Holes holding a screw at frame `k`.
fn inserted_at(scene: &Scene, k: usize) -> Vec<u32> {
    scene
        .insertions
        .iter()
        .filter(|s| s.frame <= k)
        .map(|s| s.hole)
        .collect()
}

fn render_frame(
    scene: &Scene,
    renderer: &mut SimRenderer,
    k: usize,
    image: &mut CameraImage,
) -> Result<(), EvalError> {
    let truth = truth_from_scenario(&scene.scenario, &inserted_at(scene, k)).map_err(|source| {
        EvalError::Truth {
            scene: scene.name.clone(),
            source,
        }
    })?;
    let t = frame_time(k);
    let q = scene.sweep.at(t);
    let time_ns = (t * 1e9) as u64;
    renderer
        .render(&truth, &q, time_ns, &mut image.pixels)
        .map_err(|source| EvalError::Render {
            scene: scene.name.clone(),
            source,
        })?;
    image.q_at_capture = q;
    image.header.sequence = k as u64;
    image.header.source_time_ns = time_ns;
    image.header.publish_time_ns = time_ns;
    Ok(())
}

fn run_scene(
    scene: &Scene,
    frames: usize,
    image: &mut CameraImage,
    score: &mut Score,
    progress: &mut dyn FnMut(usize),
) -> Result<(), EvalError> {
    let mut renderer = renderer_for(scene)?;
    let mut vision = vision_for(scene)?;
    let truth = truth_model(&scene.config, &scene.scenario);
    let holes = scene.scenario.flank.hole_count();
    let mut labels = SceneLabels::new(holes);
    for k in 0..frames {
        render_frame(scene, &mut renderer, k, image)?;
        vision
            .step(image, 0)
            .map_err(|source| vision_error(scene, source))?;
        let seen: Vec<Option<[f64; 2]>> = (0..holes)
            .map(|id| in_clear_view(scene, &truth, k, id))
            .collect();
        let in_image: Vec<Option<[f64; 2]>> = (0..holes)
            .map(|id| in_image(scene, &truth, k, id))
            .collect();
        score.frame(scene, k, &vision, &seen, &labels.previous_seen);
        labels.note_insertions(scene, k, &vision, &in_image, score);
        labels.previous_seen = seen;
        score.frames += 1;
        if k % 10 == 9 || k + 1 == frames {
            progress(k + 1);
        }
    }
    labels.finish(scene, frames, score);
    Ok(())
}

/// Per-scene bookkeeping of insertions.
struct SceneLabels {
    previous_seen: Vec<Option<[f64; 2]>>,
    /// Row ids already counted as inserted.
    counted: Vec<u32>,
    /// Hole ids whose insertion was detected.
    detected: Vec<u32>,
}

impl SceneLabels {
    fn new(holes: usize) -> SceneLabels {
        SceneLabels {
            previous_seen: vec![None; holes],
            counted: Vec::new(),
            detected: Vec::new(),
        }
    }

    fn note_insertions(
        &mut self,
        scene: &Scene,
        k: usize,
        vision: &ScrewVision,
        in_image: &[Option<[f64; 2]>],
        score: &mut Score,
    ) {
        for t in vision.tracker().holes() {
            let id = t.id.unwrap_or_default();
            let inserted = matches!(
                t.content,
                cell_screw_vision::track::Content::Inserted { .. }
            );
            if !inserted || self.counted.contains(&id) {
                continue;
            }
            self.counted.push(id);
            // Which true hole is it? The nearest true image point within a hole diameter (a
            // hole the tracker judges may be near the border or the tool, out of clear view).
            let p = [t.image_point.x, t.image_point.y];
            let hole = nearest_hole(in_image, p, t.diameter_px);
            let insertion = hole.and_then(|h| {
                scene
                    .insertions
                    .iter()
                    .find(|s| s.hole as usize == h && s.frame <= k)
            });
            match insertion {
                Some(s) if !self.detected.contains(&s.hole) => {
                    self.detected.push(s.hole);
                    score.count(s, k, false);
                }
                _ => score.false_insertions += 1,
            }
        }
    }

    fn finish(&self, scene: &Scene, frames: usize, score: &mut Score) {
        for s in &scene.insertions {
            if !self.detected.contains(&s.hole) {
                score.count(s, frames, true);
            }
        }
    }
}

fn nearest_hole(seen: &[Option<[f64; 2]>], p: [f64; 2], gate: f64) -> Option<usize> {
    seen.iter()
        .enumerate()
        .filter_map(|(i, s)| s.map(|s| (i, (s[0] - p[0]).hypot(s[1] - p[1]))))
        .filter(|&(_, d)| d < gate)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i)
}

#[derive(Debug, Default)]
struct Score {
    frames: usize,
    expected: usize,
    recalled: usize,
    /// Per case of [`InsertionCase::ALL`]: the delays of the detected ones and of the missed
    /// ones (frames left in the scene).
    cases: [(Vec<usize>, Vec<usize>); 3],
    false_insertions: usize,
    position_mm: Vec<f64>,
}

impl Score {
    /// Insertion `s`, detected at frame `k` or, when `missed`, not by then.
    fn count(&mut self, s: &ScheduledInsertion, k: usize, missed: bool) {
        let i = InsertionCase::ALL
            .iter()
            .position(|&c| c == s.case)
            .unwrap_or(0);
        let (detected, missing) = &mut self.cases[i];
        let delay = k.saturating_sub(s.visible_from);
        match missed {
            true => missing.push(delay),
            false => detected.push(delay),
        }
    }

    fn frame(
        &mut self,
        scene: &Scene,
        k: usize,
        vision: &ScrewVision,
        seen: &[Option<[f64; 2]>],
        previous: &[Option<[f64; 2]>],
    ) {
        let inserted = inserted_at(scene, k);
        let flank = &scene.scenario.flank;
        for (id, s) in seen.iter().enumerate() {
            let (Some(p), Some(_)) = (s, previous[id]) else {
                continue;
            };
            if inserted.contains(&(id as u32)) {
                continue;
            }
            self.expected += 1;
            let row = vision.tracker().holes().find(|t| {
                let d = (t.image_point.x - p[0]).hypot(t.image_point.y - p[1]);
                t.detected() && d < t.diameter_px / 2.0 && t.state() == HoleState::Empty
            });
            if let Some(t) = row {
                self.recalled += 1;
                if scene.true_calibration {
                    let truth = nalgebra::Vector3::from(flank.hole_position(id));
                    self.position_mm
                        .push((t.base_position - truth).norm() * 1e3);
                }
            }
        }
    }

    fn finish(mut self, scenes: usize) -> VisionEval {
        VisionEval {
            frames: self.frames,
            scenes,
            hole_recall: if self.expected == 0 {
                0.0
            } else {
                self.recalled as f64 / self.expected as f64
            },
            insertions: self.cases.iter().map(|c| c.0.len() + c.1.len()).sum(),
            missed_insertions: self.cases.iter().map(|c| c.1.len()).sum(),
            insert_detect_delay_frames_max: self
                .cases
                .iter()
                .flat_map(|c| c.0.iter().chain(&c.1))
                .copied()
                .max()
                .unwrap_or(0),
            false_insertions: self.false_insertions,
            position_error_mm_p99: percentile(&mut self.position_mm, 0.99),
            by_case: InsertionCase::ALL
                .iter()
                .zip(self.cases)
                .map(|(&case, (detected, missed))| {
                    let mut delays: Vec<f64> = detected.iter().map(|&d| d as f64).collect();
                    CaseEval {
                        case,
                        insertions: detected.len() + missed.len(),
                        missed: missed.len(),
                        delay_frames_p50: percentile(&mut delays, 0.5),
                        delay_frames_max: detected.iter().copied().max().unwrap_or(0),
                    }
                })
                .collect(),
        }
    }
}

/// The `p` quantile (nearest rank) of `values`; NaN when empty.
pub(crate) fn percentile(values: &mut [f64], p: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_unstable_by(f64::total_cmp);
    let rank = ((p * values.len() as f64).ceil() as usize).clamp(1, values.len());
    values[rank - 1]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests_config::cell_config;
    use cell_screw_vision::geometry::ToolHull;
    use cell_screw_vision::track::Content;

    fn scene(name: &str, frames: usize) -> Scene {
        let scenes = builtin_scenes(&cell_config(), frames).unwrap();
        scenes.into_iter().find(|s| s.name == name).unwrap()
    }

    #[test]
    fn percentiles_use_nearest_rank() {
        let mut v = [5.0, 1.0, 3.0, 2.0, 4.0];
        assert_eq!(percentile(&mut v, 0.5), 3.0);
        assert_eq!(percentile(&mut v, 0.99), 5.0);
        assert!(percentile(&mut [], 0.5).is_nan());
    }

    #[test]
    fn a_zero_frame_request_is_refused() {
        let config = cell_config();
        assert!(matches!(
            bench_vision(&config, 0),
            Err(EvalError::NoFrames(0))
        ));
        let options = EvalOptions::default();
        assert!(matches!(
            eval_vision(&config, &options, &mut |_| {}),
            Err(EvalError::NoFrames(0))
        ));
    }

    /// Over a sweep of the camera, each id stays on one true hole and no hole gets two ids.
    #[test]
    fn ids_stay_on_their_holes_while_the_camera_moves() {
        let frames = 24;
        let scene = scene("noisy", frames);
        let truth = truth_model(&scene.config, &scene.scenario);
        let (mut renderer, mut vision) =
            (renderer_for(&scene).unwrap(), vision_for(&scene).unwrap());
        let mut image = blank_image();
        let mut owner: Vec<Option<usize>> = vec![None; 64];
        let mut moved = 0.0f64;
        let mut first: Option<nalgebra::Vector2<f64>> = None;
        for k in 0..frames {
            render_frame(&scene, &mut renderer, k, &mut image).unwrap();
            vision.step(&image, 0).unwrap();
            let view = truth.view(&image.q_at_capture);
            for t in vision.tracker().holes().filter(|t| t.detected()) {
                let id = t.id.unwrap() as usize;
                let hole = (0..scene.scenario.flank.hole_count())
                    .filter_map(|h| {
                        let p = view.project(&scene.scenario.flank.hole_position(h).into())?;
                        Some((h, (p - t.image_point).norm()))
                    })
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .unwrap();
                assert!(
                    hole.1 < t.diameter_px / 4.0,
                    "frame {k}: id {id} is {} px from hole {}",
                    hole.1,
                    hole.0
                );
                assert_eq!(
                    *owner[id].get_or_insert(hole.0),
                    hole.0,
                    "id {id} changed hole"
                );
                if id == 0 {
                    let f = *first.get_or_insert(t.image_point);
                    moved = moved.max((t.image_point - f).norm());
                }
            }
        }
        let mut holes: Vec<usize> = owner.iter().flatten().copied().collect();
        let n = holes.len();
        holes.dedup();
        assert_eq!(holes.len(), n, "a hole got two ids: {owner:?}");
        assert!(n >= 4, "only {n} holes tracked");
        assert!(moved > 30.0, "the camera barely moved ({moved} px)");
    }

    /// A step in the lighting is no screw; a screw appearing is found within two frames.
    #[test]
    fn a_lighting_change_is_no_screw_but_a_new_screw_is() {
        let mut scene = scene("nominal", 40);
        scene.insertions.retain(|s| s.case == InsertionCase::InView);
        let mut bright = renderer_for(&scene).unwrap();
        let mut dim_scenario = scene.scenario.clone();
        dim_scenario.lighting.gain = 0.35;
        dim_scenario.lighting.gradient = 0.6;
        let dim_scene = Scene {
            scenario: dim_scenario,
            ..scene.clone()
        };
        let mut dim = renderer_for(&dim_scene).unwrap();
        let mut vision = vision_for(&scene).unwrap();
        let mut image = blank_image();
        let first = scene
            .insertions
            .iter()
            .find(|s| s.case == InsertionCase::InView)
            .unwrap();
        let (first_insertion, hole) = (first.frame, first.hole);
        for k in 0..first_insertion + 2 {
            // Lights dim for frames 5..15, then come back.
            let renderer = if (5..15).contains(&k) {
                &mut dim
            } else {
                &mut bright
            };
            render_frame(&scene, renderer, k, &mut image).unwrap();
            vision.step(&image, 0).unwrap();
            let inserted: Vec<_> = vision
                .tracker()
                .holes()
                .filter(|t| matches!(t.content, Content::Inserted { .. }))
                .collect();
            if k < first_insertion {
                assert!(inserted.is_empty(), "frame {k}: {inserted:?}");
            }
        }
        let truth = truth_model(&scene.config, &scene.scenario);
        let p = in_clear_view(&scene, &truth, first_insertion + 1, hole as usize).unwrap();
        let found = vision.tracker().holes().find(|t| {
            matches!(t.content, Content::Inserted { .. })
                && (t.image_point.x - p[0]).hypot(t.image_point.y - p[1]) < t.diameter_px / 2.0
        });
        assert!(
            found.is_some(),
            "hole {hole} not inserted by frame {}",
            first_insertion + 1
        );
        let mut table = bytemuck::Zeroable::zeroed();
        vision.write_table(&mut table);
        let shared_types::samples::ScrewTable { target, holes, .. } = table;
        assert!(target >= 0);
        assert_eq!(holes[target as usize].state, HoleState::Inserted as u32);
    }

    /// Holes under the tool's image are Occluded and not judged; the others are.
    #[test]
    fn holes_under_the_tool_are_occluded() {
        let frames = 64;
        let scene = scene("tool-in-view", frames);
        let truth = truth_model(&scene.config, &scene.scenario);
        let (mut renderer, mut vision) =
            (renderer_for(&scene).unwrap(), vision_for(&scene).unwrap());
        let mut image = blank_image();
        let (mut occluded, mut clear) = (0, 0);
        // The sweep brings the tool over holes from about frame 45 on.
        for k in 40..frames {
            render_frame(&scene, &mut renderer, k, &mut image).unwrap();
            vision.step(&image, 0).unwrap();
            let view = truth.view(&image.q_at_capture);
            let mut hull = ToolHull::default();
            view.tool_silhouette(&mut hull);
            for t in vision.tracker().holes() {
                let Some(p) = view.project(&t.base_position) else {
                    continue;
                };
                if hull.signed_distance(&p) < 0.0 {
                    assert_eq!(t.state(), HoleState::Occluded, "frame {k}: {t:?}");
                    assert_eq!(t.correlation, 1.0);
                    occluded += 1;
                } else if !t.occluded {
                    clear += 1;
                }
            }
        }
        assert!(
            occluded > 0 && clear > 0,
            "occluded {occluded}, clear {clear}"
        );
    }
}
