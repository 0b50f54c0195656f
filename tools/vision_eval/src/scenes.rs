//! The scenes of the labelled dataset, built in code from the cell config (so nothing is tuned
//! to the shipped scenario files, which are added on top when given).
//!
//! Each scene pairs what the cell believes (a [`CellConfig`]: coarse calibration, `[vision]`)
//! with the truth the renderer draws (a [`Scenario`]), a smooth joint-space sweep of the camera
//! over the flank, and screws inserted at known frames, in three ways ([`InsertionCase`]).

use crate::trajectory::{flange_facing, reach, Glance, SineSweep, SEED_Q};
use crate::EvalError;
use cell_screw_vision::geometry::{CameraModel, ToolHull};
use cell_screw_vision::track;
use cell_screw_vision::track::{spot_of, Parts};
use nalgebra::{Rotation3, Vector3};
use shared_types::config::{CellConfig, PoseConfig};
use shared_types::robot::Lwr4;
use shared_types::samples::{IMAGE_HEIGHT, IMAGE_WIDTH};
use shared_types::scenario::{
    FlankSection, Insertion, LightingSection, NoiseSection, OperatorSection, RobotSection,
    Scenario, ScenarioSection, TruthSection,
};

/// Camera frame rate of the dataset [Hz] (the camera/image stream's nominal rate).
pub const FRAME_RATE_HZ: f64 = 30.0;
/// Where in a scene (as fractions of its frames) screws go in with their hole in view.
const INSERTION_AT: [f64; 3] = [0.15, 0.3, 0.85];
/// The part of a scene (as fractions of its frames) in which the camera glances away from the
/// grid and back, so that holes leave the image and return.
const GLANCE: (f64, f64) = (0.4, 0.75);
/// An insertion needs its hole in clear view for this many frames from its frame on (and for
/// two frames before).
const INSERTION_VISIBLE_FRAMES: usize = 4;

/// How a screw of the dataset goes in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum InsertionCase {
    /// Between two images that both show its hole (the paper's case).
    InView,
    /// Before the first image: the hole is never seen empty.
    InPlace,
    /// While its hole, seen empty before, is out of clear view; it comes back later.
    OutOfView,
}

impl InsertionCase {
    /// Every case, in report order.
    pub const ALL: [InsertionCase; 3] = [
        InsertionCase::InView,
        InsertionCase::InPlace,
        InsertionCase::OutOfView,
    ];
}

/// One screw of a scene's script.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScheduledInsertion {
    /// The first frame whose render shows the screw.
    pub frame: usize,
    /// The true hole.
    pub hole: u32,
    /// How it goes in.
    pub case: InsertionCase,
    /// The first frame from `frame` on with its hole in clear view: delays count from here.
    pub visible_from: usize,
}

/// One scene of the dataset.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Name in reports.
    pub name: String,
    /// What the cell believes (coarse calibration, vision settings).
    pub config: CellConfig,
    /// The truth the renderer draws.
    pub scenario: Scenario,
    /// True when the config's calibration equals the truth (positions are scored).
    pub true_calibration: bool,
    /// The camera motion.
    pub sweep: SineSweep,
    /// The screws, in frame order.
    pub insertions: Vec<ScheduledInsertion>,
}

/// How one scene varies from the nominal cell.
#[derive(Debug, Clone, Copy)]
struct Variation {
    name: &'static str,
    sigma: f64,
    lighting: LightingSection,
    /// Camera mount error: translation [m] and rotation vector [rad] applied to the truth.
    mount_error: ([f64; 3], [f64; 3]),
    /// Relative focal length error of the truth.
    focal_error: f64,
    /// Flank distance error of the truth [m].
    flank_error: f64,
    /// Tilt of the camera mount about E's x axis towards the tool [rad] (cell and truth).
    mount_tilt: f64,
    grid: (u32, u32, f64),
    /// Grid centre on the flank, base (x, z) [m].
    centre: [f64; 2],
    standoff: f64,
    amplitude: f64,
}

const NOMINAL: Variation = Variation {
    name: "nominal",
    sigma: 2.0,
    lighting: LightingSection {
        gain: 1.0,
        gradient: 0.2,
        flicker: 0.05,
    },
    mount_error: ([0.0; 3], [0.0; 3]),
    focal_error: 0.0,
    flank_error: 0.0,
    mount_tilt: 0.0,
    grid: (2, 3, 0.05),
    centre: [0.0, 0.7],
    standoff: 0.22,
    amplitude: 1.0,
};

fn variations() -> [Variation; 6] {
    [
        NOMINAL,
        Variation {
            name: "noisy",
            sigma: 8.0,
            grid: (3, 4, 0.04),
            centre: [0.1, 0.65],
            standoff: 0.2,
            ..NOMINAL
        },
        Variation {
            name: "dim",
            sigma: 4.0,
            lighting: LightingSection {
                gain: 0.3,
                gradient: 0.6,
                flicker: 0.2,
            },
            ..NOMINAL
        },
        Variation {
            name: "calibration-error",
            mount_error: ([0.004, -0.003, 0.005], [0.015, -0.01, 0.02]),
            focal_error: 0.02,
            flank_error: 0.004,
            centre: [-0.1, 0.65],
            ..NOMINAL
        },
        Variation {
            name: "tool-in-view",
            mount_tilt: 0.42,
            standoff: 0.15,
            grid: (3, 3, 0.03),
            ..NOMINAL
        },
        Variation {
            name: "fast-near",
            sigma: 5.0,
            lighting: LightingSection {
                gain: 0.6,
                gradient: 0.4,
                flicker: 0.1,
            },
            centre: [0.1, 0.6],
            standoff: 0.12,
            amplitude: 1.6,
            ..NOMINAL
        },
    ]
}

/// The built-in scenes, `frames` frames each, derived from `config`.
pub fn builtin_scenes(config: &CellConfig, frames: usize) -> Result<Vec<Scene>, EvalError> {
    variations()
        .iter()
        .enumerate()
        .map(|(i, v)| builtin_scene(config, v, 1000 + i as u64, frames))
        .collect()
}

fn builtin_scene(
    base: &CellConfig,
    v: &Variation,
    seed: u64,
    frames: usize,
) -> Result<Scene, EvalError> {
    let mut config = base.clone();
    let tilt = Rotation3::from_scaled_axis(Vector3::new(v.mount_tilt, 0.0, 0.0));
    config.calibration.camera_in_flange = rotate(&base.calibration.camera_in_flange, &tilt);
    let t = &config.calibration.camera_in_flange;
    let err = Rotation3::from_scaled_axis(Vector3::from(v.mount_error.1));
    let mut true_mount = rotate(t, &err);
    for (i, e) in v.mount_error.0.iter().enumerate() {
        true_mount.translation[i] += e;
    }
    let mut camera = config.camera;
    camera.fx *= 1.0 + v.focal_error;
    camera.fy *= 1.0 + v.focal_error;
    let (rows, cols, pitch) = v.grid;
    let scenario = Scenario {
        scenario: ScenarioSection {
            name: v.name.into(),
            seed,
            timeout_s: 60.0,
        },
        robot: RobotSection { start_q: SEED_Q },
        flank: FlankSection {
            distance_m: config.flank.distance_m + v.flank_error,
            rows,
            cols,
            pitch_m: pitch,
            centre_xz: v.centre,
            hole_diameter_m: config.vision.hole_diameter_m,
            screw_diameter_m: config.vision.screw_diameter_m,
            screw_protrusion_m: config.vision.screw_protrusion_m,
        },
        operator: OperatorSection {
            hand_rest: [0.4, -0.9, 0.3],
            hand_standoff_m: 0.05,
            move_s: 1.0,
            dwell_s: 1.0,
            insertions: vec![Insertion { hole: 0, at_s: 0.0 }],
            in_place: Vec::new(),
        },
        noise: NoiseSection {
            kinect_sigma_m: 0.0,
            kinect_latency_ms: 0.0,
            kinect_dropout: 0.0,
            kinect_wrong_track: 0.0,
            camera_sigma: v.sigma,
        },
        lighting: v.lighting,
        truth: TruthSection {
            camera_in_flange: true_mount,
            kinect_in_base: config.calibration.kinect_in_base,
            camera,
        },
        kinect_glitch: None,
    };
    let true_calibration =
        v.mount_error == ([0.0; 3], [0.0; 3]) && v.focal_error == 0.0 && v.flank_error == 0.0;
    scene_for(
        v.name,
        config,
        scenario,
        true_calibration,
        v.standoff,
        v.amplitude,
        frames,
    )
}

/// A scene for a scenario file: its truth, the cell's `config`, the same kind of sweep.
pub fn file_scene(
    name: &str,
    config: &CellConfig,
    scenario: &Scenario,
    frames: usize,
) -> Result<Scene, EvalError> {
    let truth_is_config = scenario.truth.camera_in_flange == config.calibration.camera_in_flange
        && scenario.truth.camera == config.camera
        && scenario.flank.distance_m == config.flank.distance_m;
    scene_for(
        name,
        config.clone(),
        scenario.clone(),
        truth_is_config,
        0.22,
        1.0,
        frames,
    )
}

fn rotate(p: &PoseConfig, r: &Rotation3<f64>) -> PoseConfig {
    let m = p.to_pose().rotation * r;
    let mut out = *p;
    for i in 0..3 {
        for j in 0..3 {
            out.rotation[i][j] = m[(i, j)];
        }
    }
    out
}

fn scene_for(
    name: &str,
    config: CellConfig,
    scenario: Scenario,
    true_calibration: bool,
    standoff: f64,
    amplitude: f64,
    frames: usize,
) -> Result<Scene, EvalError> {
    let truth = truth_model(&config, &scenario);
    let f = &scenario.flank;
    // Nearer the flank where the arm cannot fold back far enough (its elbow stops at 120 deg).
    let centre = [standoff, 0.18, 0.15, 0.12, 0.1]
        .iter()
        .filter(|&&d| d <= standoff)
        .find_map(|&d| {
            let target = flange_facing(
                &truth.robot,
                f.distance_m,
                f.centre_xz[0],
                f.centre_xz[1],
                d,
            );
            reach(&truth.robot, &target)
        })
        .ok_or_else(|| EvalError::Unreachable { scene: name.into() })?;
    // Base, shoulder and elbow sweep the camera across the grid; the wrist tilts it.
    let a = [0.06, 0.05, 0.04, 0.06, 0.05, 0.06, 0.08].map(|x| x * amplitude);
    // The glance turns the base by the angle that moves the view by one image width at the
    // grid: every hole leaves the image at its peak.
    let view_width = standoff * IMAGE_WIDTH as f64 / scenario.truth.camera.fx;
    let glance = Glance {
        angle: view_width / f.centre_xz[0].hypot(f.distance_m),
        from_s: frame_time((GLANCE.0 * frames as f64) as usize),
        to_s: frame_time((GLANCE.1 * frames as f64) as usize),
    };
    let sweep = SineSweep::new(centre, a, (3.0, 7.0), scenario.scenario.seed).with_glance(glance);
    let mut scene = Scene {
        name: name.into(),
        config,
        scenario,
        true_calibration,
        sweep,
        insertions: Vec::new(),
    };
    scene.insertions = schedule_insertions(&scene, &truth, frames);
    Ok(scene)
}

/// The camera model of the truth (true mount, intrinsics and flank), for labelling.
pub fn truth_model(config: &CellConfig, scenario: &Scenario) -> CameraModel {
    CameraModel {
        robot: Lwr4 {
            e_t_c: scenario.truth.camera_in_flange.to_pose(),
            e_t_tool: config.calibration.tool_in_flange.to_pose(),
            ..Lwr4::default()
        },
        intrinsics: scenario.truth.camera,
        flank_y: scenario.flank.distance_m,
        tool_diameter_m: config.vision.tool_diameter_m,
    }
}

/// Time of frame `k` [s].
pub fn frame_time(k: usize) -> f64 {
    k as f64 / FRAME_RATE_HZ
}

/// The hole's true image point at frame `k` when it is in the image at all.
pub fn in_image(scene: &Scene, truth: &CameraModel, k: usize, id: usize) -> Option<[f64; 2]> {
    let view = truth.view(&scene.sweep.at(frame_time(k)));
    let b_x = Vector3::from(scene.scenario.flank.hole_position(id));
    let p = view.project(&b_x).filter(track::in_image)?;
    Some([p.x, p.y])
}

/// The hole's true image point at frame `k` when the pipeline can judge it: its patch (hole,
/// where a screw's tip would show, and a margin) wholly in the image and clear of the tool.
pub fn in_clear_view(scene: &Scene, truth: &CameraModel, k: usize, id: usize) -> Option<[f64; 2]> {
    let view = truth.view(&scene.sweep.at(frame_time(k)));
    let b_x = Vector3::from(scene.scenario.flank.hole_position(id));
    let v = &scene.config.vision;
    let parts = Parts {
        hole_diameter_m: scene.scenario.flank.hole_diameter_m,
        screw_diameter_m: v.screw_diameter_m,
        screw_protrusion_m: scene.scenario.flank.screw_protrusion_m,
    };
    let spot = spot_of(&b_x, &parts, &view)?;
    let (_, side) = spot.patch_square();
    let mut hull = ToolHull::default();
    view.tool_silhouette(&mut hull);
    let clear = hull.signed_distance(&spot.hole) > side;
    (spot.fits(IMAGE_WIDTH, IMAGE_HEIGHT) && clear).then_some([spot.hole.x, spot.hole.y])
}

/// The script of a scene: a screw in place from the start, three in view, and one while its
/// hole is out of view, each in a hole the sweep shows clearly; a case the sweep gives no
/// chance for is left out (the report counts what was scheduled).
fn schedule_insertions(
    scene: &Scene,
    truth: &CameraModel,
    frames: usize,
) -> Vec<ScheduledInsertion> {
    let holes = scene.scenario.flank.hole_count();
    let seed = scene.scenario.scenario.seed as usize;
    let clear: Vec<Vec<bool>> = (0..holes)
        .map(|id| {
            (0..frames)
                .map(|k| in_clear_view(scene, truth, k, id).is_some())
                .collect()
        })
        .collect();
    // In clear view for `len` frames from frame `k` on.
    let clear_for = |id: usize, k: usize, len: usize| {
        k + len <= frames && clear[id][k..k + len].iter().all(|&c| c)
    };
    let clear_run = |id: usize, k: usize| clear_for(id, k, INSERTION_VISIBLE_FRAMES);
    let mut out: Vec<ScheduledInsertion> = Vec::new();
    let free = |out: &[ScheduledInsertion], id: usize| out.iter().all(|s| s.hole as usize != id);
    if let Some((id, v)) = (0..holes)
        .map(|j| (j + seed) % holes)
        .find_map(|id| (0..frames).find(|&k| clear_run(id, k)).map(|v| (id, v)))
    {
        out.push(ScheduledInsertion {
            frame: 0,
            hole: id as u32,
            case: InsertionCase::InPlace,
            visible_from: v,
        });
    }
    for (n, at) in INSERTION_AT.iter().enumerate() {
        let start = (at * frames as f64) as usize;
        'frames: for k in start..(start + 10).min(frames.saturating_sub(INSERTION_VISIBLE_FRAMES)) {
            for j in 0..holes {
                let id = (j + n * 5 + seed) % holes;
                // In view from two frames before: the screw appears between two images of it.
                if free(&out, id) && k >= 2 && clear_for(id, k - 2, INSERTION_VISIBLE_FRAMES + 2) {
                    out.push(ScheduledInsertion {
                        frame: k,
                        hole: id as u32,
                        case: InsertionCase::InView,
                        visible_from: k,
                    });
                    break 'frames;
                }
            }
        }
    }
    // Seen empty (judged in a clear run), out of the image for two frames (so no look at all
    // can show the screw going in), then back in a clear run.
    'holes: for j in 0..holes {
        let id = (j + seed + 3) % holes;
        if !free(&out, id) {
            continue;
        }
        let Some(seen) = (0..frames).find(|&k| clear_run(id, k)) else {
            continue;
        };
        for k in seen + INSERTION_VISIBLE_FRAMES + 1..frames {
            if in_image(scene, truth, k - 1, id).is_some()
                || in_image(scene, truth, k, id).is_some()
            {
                continue;
            }
            if let Some(v) = (k + 1..frames).find(|&f| clear[id][f]) {
                if clear_run(id, v) {
                    out.push(ScheduledInsertion {
                        frame: k,
                        hole: id as u32,
                        case: InsertionCase::OutOfView,
                        visible_from: v,
                    });
                    break 'holes;
                }
            }
        }
    }
    out.sort_by_key(|s| s.frame);
    out
}
