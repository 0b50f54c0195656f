//! World truths built straight from a scenario, for rendering without a running world_sim
//! (`cell render`, the benchmark, tests).

use bytemuck::Zeroable;
use shared_types::robot::Pose;
use shared_types::samples::{contact, HoleState, TruthHole, WorldTruth, MAX_HOLES};
use shared_types::scenario::Scenario;

/// Why a truth could not be built from a scenario.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TruthBuildError {
    /// An inserted hole id is not in the grid.
    #[error("hole {hole} does not exist; the scenario's grid has {count} holes (0..{count})")]
    NoSuchHole {
        /// The id asked for.
        hole: u32,
        /// Holes in the grid.
        count: usize,
    },
}

/// The truth of a scenario's flank with the holes of `inserted` holding a screw (state
/// Inserted) and every other hole empty; no hand, the tool axis along the flank normal.
pub fn truth_from_scenario(
    scenario: &Scenario,
    inserted: &[u32],
) -> Result<WorldTruth, TruthBuildError> {
    let flank = &scenario.flank;
    let count = flank.hole_count().min(MAX_HOLES);
    if let Some(&hole) = inserted.iter().find(|&&h| h as usize >= count) {
        return Err(TruthBuildError::NoSuchHole { hole, count });
    }
    let mut truth = WorldTruth::zeroed();
    truth.tool_axis = flank.normal_towards_robot().map(|v| -v);
    truth.contact = contact::NONE;
    truth.contact_hole = -1;
    truth.hole_count = count as u32;
    for (id, h) in truth.holes[..count].iter_mut().enumerate() {
        let state = match inserted.contains(&(id as u32)) {
            true => HoleState::Inserted,
            false => HoleState::Empty,
        };
        *h = TruthHole {
            position: flank.hole_position(id),
            state: state as u32,
            id: id as u32,
        };
    }
    Ok(truth)
}

pub use shared_types::robot::flank_facing_rotation;

/// The flange pose `B_T_E` facing the flank with its origin at `position` (frame B) [m].
pub fn flank_facing_flange(position: [f64; 3]) -> Pose {
    Pose::from_parts(
        nalgebra::Translation3::from(position),
        flank_facing_rotation(),
    )
}

/// The built-in scene of the render benchmark and the tests: the paper's set-up (a flank
/// 0.6 m in front of the robot along base -Y, 8 mm holes, 4 mm screws), a 2 x 3 grid at
/// 5 cm pitch around (x, z) = (0, 0.5), the cell camera's intrinsics and mount, and moderate
/// noise and lighting variation. Scenario files (`deploy/scenarios/*.toml`) replace it in runs.
pub fn reference_scenario() -> Scenario {
    use shared_types::config::{CameraConfig, PoseConfig};
    use shared_types::scenario::*;
    let identity = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    Scenario {
        scenario: ScenarioSection {
            name: "camera-reference".into(),
            seed: 42,
            timeout_s: 60.0,
        },
        robot: RobotSection {
            start_q: [0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0],
        },
        flank: FlankSection {
            distance_m: -0.6,
            rows: 2,
            cols: 3,
            pitch_m: 0.05,
            centre_xz: [0.0, 0.5],
            hole_diameter_m: 0.008,
            screw_diameter_m: 0.004,
            screw_protrusion_m: 0.02,
        },
        operator: OperatorSection {
            hand_rest: [0.4, -0.9, 0.3],
            hand_standoff_m: 0.05,
            move_s: 1.5,
            dwell_s: 2.0,
            insertions: vec![Insertion { hole: 1, at_s: 1.0 }],
            in_place: Vec::new(),
        },
        noise: NoiseSection {
            kinect_sigma_m: 0.015,
            kinect_latency_ms: 60.0,
            kinect_dropout: 0.02,
            kinect_wrong_track: 0.005,
            camera_sigma: 2.0,
        },
        lighting: LightingSection {
            gain: 1.0,
            gradient: 0.2,
            flicker: 0.05,
        },
        truth: TruthSection {
            camera_in_flange: PoseConfig {
                translation: [0.0, 0.065, 0.03],
                rotation: identity,
            },
            kinect_in_base: PoseConfig {
                translation: [0.0, -2.0, 1.2],
                rotation: [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]],
            },
            camera: CameraConfig {
                fx: 880.0,
                fy: 880.0,
                cx: 512.0,
                cy: 384.0,
            },
        },
        kinect_glitch: None,
    }
}
