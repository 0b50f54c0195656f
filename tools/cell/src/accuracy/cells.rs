//! Random cells for the accuracy bench (`cell eval accuracy`): cells nobody tuned for.
//!
//! Each cell draws its flank distance, hole grid, screw order and timing, operator, Kinect and
//! camera noise, lighting and calibration errors from ranges that span the shipped scenarios
//! and go past them. The start pose is not drawn: inverse kinematics puts the tool
//! `START_STANDOFF_M` in front of the grid centre's screw tips facing the flank (eq. 3), as
//! far from the joint limits as the arm allows. A draw whose start pose or any screw is out of
//! comfortable reach is drawn again, so every generated cell is one a real integrator could
//! build. Only the ranges below are chosen; nothing is fitted to a shipped scenario.

use anyhow::{bail, Result};
use nalgebra::{Rotation3, Translation3, Unit, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared_types::config::{CellConfig, CheckConfig, PoseConfig};
use shared_types::robot::{JointVector, Lwr4, Pose, ReferencePoint};
use shared_types::scenario::{
    FlankSection, Insertion, LightingSection, NoiseSection, OperatorSection, RobotSection,
    Scenario, ScenarioSection, TruthSection,
};

/// Screws the operator inserts in every cell (the paper's experiment).
pub const SCREWS: usize = 3;
/// How far in front of the screw tips the tool starts [m] (the shipped scenarios' start).
pub const START_STANDOFF_M: f64 = 0.15;
/// Joints keep at least this fraction of their range from either limit, at the start and
/// with the tool on any screw (as the shipped scenarios' checks demand).
pub const MIN_LIMIT_MARGIN: f64 = 0.10;
/// Smallest singular value of the flange Jacobian at those poses (the controller's damping
/// starts at 0.1).
pub const MIN_SIGMA: f64 = 0.1;
/// Draws of one cell before giving up on it.
const MAX_DRAWS: usize = 200;
/// Time the cell has after its last insertion before it counts as failed [s].
const AFTER_LAST_S: f64 = 40.0;

/// The largest calibration errors a cell draws: the paper's coarse calibration, as
/// `calibration_error.toml` states it (5 mm and 2 deg on E_T_C, 2 cm and 1.5 deg on B_T_K).
const CAMERA_ERROR: (f64, f64) = (0.005, 2.0);
const KINECT_ERROR: (f64, f64) = (0.02, 1.5);

/// One generated cell: the true world, and the cell config its integrator would write.
#[derive(Debug, Clone)]
pub struct GeneratedCell {
    /// The scenario (the true world).
    pub scenario: Scenario,
    /// The shipped config with this cell's flank distance (measured when the cell is built).
    pub config: CellConfig,
    /// The true camera mount differs from the config's: the cell must be calibrated.
    pub camera_off: bool,
    /// Draws rejected for reach before this one.
    pub redraws: usize,
}

/// Cell `index` of the bench seeded `seed`: the same whatever `--cells` is, so a handful of
/// cells are the first of the full bench.
pub fn generate(base: &CellConfig, seed: u64, index: usize) -> Result<GeneratedCell> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(index as u64);
    let robot = Lwr4::from_config(base);
    for redraws in 0..MAX_DRAWS {
        let flank = draw_flank(&mut rng);
        let Some(start_q) = start_pose(&robot, &flank) else {
            continue;
        };
        if !every_screw_in_reach(&robot, &flank, &start_q) {
            continue;
        }
        let camera_off = rng.random_bool(1.0 / 3.0);
        let scenario = Scenario {
            scenario: ScenarioSection {
                name: format!("generated_{seed}_{index}"),
                seed: rng.random(),
                timeout_s: 0.0,
            },
            robot: RobotSection {
                start_q: start_q.into(),
            },
            operator: draw_operator(&mut rng, &flank),
            noise: draw_noise(&mut rng),
            lighting: draw_lighting(&mut rng),
            truth: draw_truth(&mut rng, base, camera_off),
            flank,
            kinect_glitch: None,
        };
        let scenario = with_timeout(scenario);
        let mut config = base.clone();
        config.flank.distance_m = flank.distance_m;
        scenario.check("scenario")?;
        config.check("config")?;
        return Ok(GeneratedCell {
            scenario,
            config,
            camera_off,
            redraws,
        });
    }
    bail!("cell {index} of seed {seed}: no draw of {MAX_DRAWS} was in comfortable reach")
}

fn with_timeout(mut s: Scenario) -> Scenario {
    let last = s
        .operator
        .insertions
        .iter()
        .map(|i| i.at_s)
        .fold(0.0, f64::max);
    s.scenario.timeout_s = (last + AFTER_LAST_S).ceil();
    s
}

/// Flank 0.52-0.68 m away, 2-3 rows by 2-4 columns (at least 4 holes), pitch 40-70 mm, the
/// grid 0.30-0.45 m to either side and 0.62-0.78 m up.
fn draw_flank(rng: &mut impl Rng) -> FlankSection {
    let (rows, cols) = loop {
        let (r, c) = (rng.random_range(2..=3), rng.random_range(2..=4));
        if r * c >= 4 {
            break (r, c);
        }
    };
    let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    FlankSection {
        distance_m: -rng.random_range(0.52..0.68),
        rows,
        cols,
        pitch_m: rng.random_range(0.04..0.07),
        centre_xz: [
            side * rng.random_range(0.30..0.45),
            rng.random_range(0.62..0.78),
        ],
        hole_diameter_m: 0.008,
        screw_diameter_m: 0.004,
        screw_protrusion_m: 0.02,
    }
}

/// The operator rests 0.3-0.4 m outward of the grid, 0.35-0.45 m behind the flank plane and
/// 0.1-0.2 m above; inserts `SCREWS` screws into random holes, the first at 2.5-4 s, then
/// every 14-24 s (a quick operator inserts while the arm still serves the last screw).
fn draw_operator(rng: &mut impl Rng, flank: &FlankSection) -> OperatorSection {
    let [cx, cz] = flank.centre_xz;
    let mut holes: Vec<u32> = (0..flank.hole_count() as u32).collect();
    let mut at_s = rng.random_range(2.5..4.0);
    let mut insertions = Vec::new();
    for _ in 0..SCREWS.min(holes.len()) {
        let hole = holes.swap_remove(rng.random_range(0..holes.len()));
        insertions.push(Insertion { hole, at_s });
        at_s += rng.random_range(14.0..24.0);
    }
    OperatorSection {
        hand_rest: [
            cx + cx.signum() * rng.random_range(0.30..0.40),
            flank.distance_m - rng.random_range(0.35..0.45),
            cz + rng.random_range(0.10..0.20),
        ],
        hand_standoff_m: rng.random_range(0.035..0.05),
        move_s: rng.random_range(1.3..1.8),
        dwell_s: rng.random_range(1.8..2.5),
        insertions,
        in_place: Vec::new(),
    }
}

/// From a clean Kinect to noisy_kinect's, and camera noise from clean to dim_light's.
fn draw_noise(rng: &mut impl Rng) -> NoiseSection {
    NoiseSection {
        kinect_sigma_m: rng.random_range(0.005..0.035),
        kinect_latency_ms: rng.random_range(30.0..90.0),
        kinect_dropout: rng.random_range(0.0..0.12),
        kinect_wrong_track: rng.random_range(0.0..0.02),
        camera_sigma: rng.random_range(1.5..4.0),
    }
}

/// From bright to dim_light's.
fn draw_lighting(rng: &mut impl Rng) -> LightingSection {
    LightingSection {
        gain: rng.random_range(0.35..1.2),
        gradient: rng.random_range(0.0..0.5),
        flicker: rng.random_range(0.0..0.05),
    }
}

/// The true extrinsics: the Kinect always somewhat off, the camera mount off only when
/// `camera_off` (then the cell is calibrated before its run); intrinsics as configured.
fn draw_truth(rng: &mut impl Rng, base: &CellConfig, camera_off: bool) -> TruthSection {
    let c = &base.calibration;
    let camera = c.camera_in_flange.to_pose();
    let camera = match camera_off {
        true => camera * pose_error(rng, CAMERA_ERROR, 0.4),
        false => camera,
    };
    let kinect = c.kinect_in_base.to_pose();
    TruthSection {
        camera_in_flange: PoseConfig::from_pose(&camera),
        kinect_in_base: PoseConfig::from_pose(&(kinect * pose_error(rng, KINECT_ERROR, 0.0))),
        camera: base.camera,
    }
}

/// A rigid error in a random direction: translation and angle between `least` and 1 of
/// `(largest m, largest deg)`.
fn pose_error(rng: &mut impl Rng, (metres, degrees): (f64, f64), least: f64) -> Pose {
    let mut direction = || loop {
        let v = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0));
        if (0.1..=1.0).contains(&v.norm()) {
            break Unit::new_normalize(v);
        }
    };
    let (axis, shift) = (direction(), direction());
    let angle = degrees.to_radians() * rng.random_range(least..1.0);
    let length = metres * rng.random_range(least..1.0);
    Pose::from_parts(
        Translation3::from(shift.into_inner() * length),
        Rotation3::from_axis_angle(&axis, angle),
    )
}

/// Joint seeds for the start pose: every base rotation, elbow either way. The solution
/// kept is the one farthest from the joint limits.
fn seeds() -> impl Iterator<Item = JointVector> {
    (-5..=5).flat_map(|k| {
        [1.0, -1.0].map(|elbow| {
            JointVector::from([
                0.5 * k as f64,
                0.6 * elbow,
                0.0,
                -1.4 * elbow,
                0.0,
                0.6,
                0.0,
            ])
        })
    })
}

/// The tool `START_STANDOFF_M` in front of the grid centre's screw tips, facing the flank,
/// with a comfortable margin from the limits and from singularity; None if unreachable.
pub fn start_pose(robot: &Lwr4, flank: &FlankSection) -> Option<JointVector> {
    let towards_robot = Vector3::from(flank.normal_towards_robot());
    let [x, z] = flank.centre_xz;
    let tip_y = flank.distance_m + towards_robot.y * flank.screw_protrusion_m;
    let tip = Vector3::new(x, tip_y, z) + towards_robot * START_STANDOFF_M;
    let target = robot.flange_for_tool_tip(&tip);
    let limits = &robot.limits;
    seeds()
        .filter_map(|seed| {
            robot
                .inverse_kinematics(&target, ReferencePoint::Flange, &seed)
                .ok()
        })
        .filter(|q| comfortable(robot, q))
        .max_by(|a, b| limits.margin(a).total_cmp(&limits.margin(b)))
}

fn comfortable(robot: &Lwr4, q: &JointVector) -> bool {
    robot.limits.margin(q) > MIN_LIMIT_MARGIN
        && robot.sigma_min(q, ReferencePoint::Flange) > MIN_SIGMA
}

/// Every hole's screw tip can take the tool, comfortably, reached from the start pose.
pub fn every_screw_in_reach(robot: &Lwr4, flank: &FlankSection, start: &JointVector) -> bool {
    (0..flank.hole_count()).all(|id| {
        let target = robot.flange_for_tool_tip(&Vector3::from(flank.screw_tip(id)));
        robot
            .inverse_kinematics(&target, ReferencePoint::Flange, start)
            .is_ok_and(|q| comfortable(robot, &q))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> CellConfig {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/config/cell.toml");
        cell_runtime::config::load(std::path::Path::new(path)).unwrap()
    }

    #[test]
    fn cells_are_valid_reachable_and_repeatable() {
        let base = shipped();
        let robot = Lwr4::from_config(&base);
        for index in 0..4 {
            let cell = generate(&base, 7, index).unwrap();
            let s = &cell.scenario;
            let q = JointVector::from(s.robot.start_q);
            assert!(comfortable(&robot, &q), "cell {index}: start {q:?}");
            let tip = robot.tool_pose(&q).translation.vector;
            let gap = tip.y - s.flank.screw_tip(0)[1];
            assert!(
                (gap - START_STANDOFF_M).abs() < 1e-6,
                "cell {index}: gap {gap}"
            );
            assert!(every_screw_in_reach(&robot, &s.flank, &q));
            assert_eq!(s.operator.insertions.len(), SCREWS);
            assert_eq!(cell.config.flank.distance_m, s.flank.distance_m);
            let again = generate(&base, 7, index).unwrap();
            assert_eq!(
                again.scenario, cell.scenario,
                "cell {index} is not repeatable"
            );
        }
    }

    #[test]
    fn cells_differ_and_some_need_calibrating() {
        let base = shipped();
        let cells: Vec<GeneratedCell> = (0..12).map(|i| generate(&base, 1, i).unwrap()).collect();
        let off = cells.iter().filter(|c| c.camera_off).count();
        assert!((1..12).contains(&off), "{off} of 12 cells need calibrating");
        for c in cells.iter().filter(|c| !c.camera_off) {
            assert_eq!(
                c.scenario.truth.camera_in_flange,
                base.calibration.camera_in_flange
            );
        }
        let distances: Vec<u64> = cells
            .iter()
            .map(|c| c.scenario.flank.distance_m.to_bits())
            .collect();
        let mut unique = distances.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), distances.len());
        let other_seed = generate(&base, 2, 0).unwrap();
        assert_ne!(other_seed.scenario.flank, cells[0].scenario.flank);
    }

    #[test]
    fn a_camera_error_is_within_the_paper_s_coarse_calibration() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..100 {
            let e = pose_error(&mut rng, CAMERA_ERROR, 0.4);
            let (t, a) = (e.translation.vector.norm(), e.rotation.angle().to_degrees());
            assert!((0.002..=0.005).contains(&t), "{t}");
            assert!((0.8..=2.0).contains(&a), "{a}");
        }
    }
}
