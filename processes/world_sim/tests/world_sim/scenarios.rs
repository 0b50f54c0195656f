//! The shipped scenarios load, pass `CheckConfig`, start in a comfortable flank-facing pose,
//! and every hole of every scenario is reachable with the tool tip on its screw tip.

use crate::common::*;
use cell_world_sim::WorldSim;
use nalgebra::Vector3;
use shared_types::robot::{link_frames, JointLimits, JointVector, Lwr4, ReferencePoint};

/// Joints keep at least this fraction of their range from either limit.
const MIN_LIMIT_MARGIN: f64 = 0.10;
/// Smallest singular value of the flange Jacobian that counts as well away from singularity
/// (the controller's damping starts at 0.1).
const MIN_SIGMA: f64 = 0.1;

#[test]
fn the_four_scenarios_ship_and_load() {
    let names: Vec<String> = scenarios().into_iter().map(|(n, _)| n).collect();
    for expected in [
        "calibration_error.toml",
        "dim_light.toml",
        "noisy_kinect.toml",
        "three_screws.toml",
    ] {
        assert!(
            names.iter().any(|n| n == expected),
            "{expected} missing from {names:?}"
        );
    }
}

#[test]
fn every_scenario_builds_a_world_with_the_cell_config() {
    let cell = cell();
    for (name, s) in scenarios() {
        let world = WorldSim::new(&s, &cell, 40_000_000).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(
            !world.hand().present,
            "{name}: the hand starts at rest, away from the flank"
        );
        assert_eq!(
            s.flank.distance_m, cell.flank.distance_m,
            "{name}: the flank is where the config says"
        );
    }
}

#[test]
fn seeds_layouts_and_scripts_differ_between_scenarios() {
    let all = scenarios();
    for (i, (a, sa)) in all.iter().enumerate() {
        for (b, sb) in &all[i + 1..] {
            assert_ne!(
                sa.scenario.seed, sb.scenario.seed,
                "{a} and {b} share a seed"
            );
            let layout = |s: &shared_types::scenario::Scenario| {
                (
                    s.flank.rows,
                    s.flank.cols,
                    s.flank.pitch_m.to_bits(),
                    s.flank.centre_xz.map(f64::to_bits),
                )
            };
            assert_ne!(layout(sa), layout(sb), "{a} and {b} share a grid");
            let order = |s: &shared_types::scenario::Scenario| {
                s.operator
                    .insertions
                    .iter()
                    .map(|i| i.hole)
                    .collect::<Vec<_>>()
            };
            assert_ne!(order(sa), order(sb), "{a} and {b} insert in the same order");
        }
    }
}

#[test]
fn every_start_pose_faces_the_flank_comfortably() {
    let cell = cell();
    let robot = Lwr4::from_config(&cell);
    let limits = JointLimits::lwr4();
    for (name, s) in scenarios() {
        let q = JointVector::from(s.robot.start_q);
        let z = link_frames(&q).flange().rotation * Vector3::z();
        let angle = z.angle(&-Vector3::y()).to_degrees();
        assert!(angle < 3.0, "{name}: flange z is {angle:.2} deg off -Y_B");
        assert!(
            limits.margin(&q) > MIN_LIMIT_MARGIN,
            "{name}: margin {}",
            limits.margin(&q)
        );
        assert!(
            robot.sigma_min(&q, ReferencePoint::Flange) > MIN_SIGMA,
            "{name}: sigma_min {}",
            robot.sigma_min(&q, ReferencePoint::Flange)
        );
        // The tool tip is 0.1-0.2 m in front of the screw tips, over the grid.
        let tip = robot.tool_pose(&q).translation.vector;
        let tip_plane = s.flank.screw_tip(0)[1];
        let gap = tip.y - tip_plane;
        assert!(
            (0.1..=0.2).contains(&gap),
            "{name}: the tool is {gap:.3} m from the screw tips"
        );
        let [cx, cz] = s.flank.centre_xz;
        assert!(
            (tip.x - cx).hypot(tip.z - cz) < 0.05,
            "{name}: the tool is not over the grid"
        );
    }
}

#[test]
fn every_hole_is_reachable_with_the_tool_on_its_screw_tip() {
    let cell = cell();
    let robot = Lwr4::from_config(&cell);
    let limits = JointLimits::lwr4();
    for (name, s) in scenarios() {
        let start = JointVector::from(s.robot.start_q);
        for id in 0..s.flank.hole_count() {
            let target = robot.flange_for_tool_tip(&Vector3::from(s.flank.screw_tip(id)));
            let (q, err) = ik(&target, &start);
            assert!(err < 1e-9, "{name} hole {id}: IK error {err}");
            assert!(
                limits.contains(&q),
                "{name} hole {id}: {q:?} outside the limits"
            );
            assert!(
                limits.margin(&q) > MIN_LIMIT_MARGIN,
                "{name} hole {id}: margin {}",
                limits.margin(&q)
            );
            assert!(
                robot.sigma_min(&q, ReferencePoint::Flange) > MIN_SIGMA,
                "{name} hole {id}: sigma_min {}",
                robot.sigma_min(&q, ReferencePoint::Flange)
            );
        }
    }
}

fn rotation_angle_deg(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> f64 {
    use nalgebra::{Matrix3, Rotation3};
    let m = |r: &[[f64; 3]; 3]| Rotation3::from_matrix_unchecked(Matrix3::from_fn(|i, j| r[i][j]));
    m(a).rotation_to(&m(b)).angle().to_degrees()
}

fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (Vector3::from(*a) - Vector3::from(*b)).norm()
}

#[test]
fn truths_are_the_config_or_off_by_the_stated_errors() {
    let cell = cell();
    let c = &cell.calibration;
    for (name, s) in scenarios() {
        let t = &s.truth;
        let (camera_mm, camera_deg) = (
            distance(
                &t.camera_in_flange.translation,
                &c.camera_in_flange.translation,
            ) * 1e3,
            rotation_angle_deg(&t.camera_in_flange.rotation, &c.camera_in_flange.rotation),
        );
        let (kinect_mm, kinect_deg) = (
            distance(&t.kinect_in_base.translation, &c.kinect_in_base.translation) * 1e3,
            rotation_angle_deg(&t.kinect_in_base.rotation, &c.kinect_in_base.rotation),
        );
        let expected = match name.as_str() {
            "calibration_error.toml" => (5.0, 2.0, 20.0, 1.5),
            _ => (0.0, 0.0, 0.0, 0.0),
        };
        let got = (camera_mm, camera_deg, kinect_mm, kinect_deg);
        for (g, e) in [
            (got.0, expected.0),
            (got.1, expected.1),
            (got.2, expected.2),
            (got.3, expected.3),
        ] {
            assert!(
                (g - e).abs() < 1e-6,
                "{name}: truth off by {got:?}, expected {expected:?}"
            );
        }
        assert_eq!(
            t.camera, cell.camera,
            "{name}: the intrinsics are the config's"
        );
    }
}

#[test]
fn noise_and_light_are_what_each_scenario_is_about() {
    let all = scenarios();
    let get = |n: &str| all.iter().find(|(name, _)| name == n).unwrap().1.clone();
    let (base, noisy, dim) = (
        get("three_screws.toml"),
        get("noisy_kinect.toml"),
        get("dim_light.toml"),
    );
    assert_eq!(base.noise.kinect_sigma_m, 0.015);
    assert!(noisy.noise.kinect_sigma_m > 2.0 * base.noise.kinect_sigma_m);
    assert!(noisy.noise.kinect_dropout > base.noise.kinect_dropout);
    assert!(noisy.noise.kinect_wrong_track > base.noise.kinect_wrong_track);
    assert!(dim.lighting.gain <= 0.4 && dim.lighting.gradient > base.lighting.gradient);
    assert_eq!(
        base.operator.insertions.len(),
        3,
        "the paper's three screws"
    );
}
