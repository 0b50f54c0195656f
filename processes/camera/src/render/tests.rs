use super::*;
use crate::scene::truth_from_scenario;
use crate::scene::{flank_facing_flange, reference_scenario as scenario};
use crate::testing::{blobs, conic_centre, looking_at, Blob};

fn renderer(s: &Scenario) -> SimRenderer {
    let tool = PoseConfig {
        translation: [0.0, 0.0, 0.12],
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    };
    SimRenderer::new(RenderSetup::from_scenario(s, &tool)).unwrap()
}

fn frame() -> Box<[u8; IMAGE_BYTES]> {
    vec![0u8; IMAGE_BYTES]
        .into_boxed_slice()
        .try_into()
        .unwrap()
}

/// Renders the view from camera pose `b_t_c`.
fn view(
    r: &mut SimRenderer,
    truth: &WorldTruth,
    b_t_c: &Pose,
    time_ns: u64,
) -> Box<[u8; IMAGE_BYTES]> {
    let b_t_e = b_t_c * r.robot.e_t_c.inverse();
    r.prepare_at_flange(truth, &b_t_e, time_ns).unwrap();
    let mut px = frame();
    r.draw(&mut px);
    px
}

/// Checks every visible hole: the centroid of its dark blob against the centre of the exact
/// image conic of the hole's rim (the projection of the disc, an ellipse). Returns the largest
/// error [px] and the largest ellipse-centre bias (conic centre vs projected disc centre).
fn hole_centroid_errors(s: &Scenario, b_t_c: &Pose) -> (f64, f64, usize) {
    let mut r = renderer(s);
    let truth = truth_from_scenario(s, &[]).unwrap();
    let px = view(&mut r, &truth, b_t_c, 1_000_000_000);
    let dark: Vec<Blob> = blobs(&px[..], |v| v < 84);
    let k = &s.truth.camera;
    let c_t_b = b_t_c.inverse();
    let (mut worst, mut worst_bias, mut seen) = (0.0f64, 0.0f64, 0);
    for id in 0..s.flank.hole_count() {
        let p = Point3::from(s.flank.hole_position(id));
        let centre = conic_centre(k, &c_t_b, &p, s.flank.hole_diameter_m / 2.0);
        let projected = project(k, &(c_t_b * p)).unwrap();
        let inside =
            centre[0] > 20.0 && centre[0] < 1000.0 && centre[1] > 20.0 && centre[1] < 745.0;
        if !inside {
            continue;
        }
        let blob = dark
            .iter()
            .min_by(|a, b| a.distance(centre).total_cmp(&b.distance(centre)))
            .expect("a dark blob");
        assert!(blob.area > 30, "hole {id} blob of {} px", blob.area);
        worst = worst.max(blob.distance(centre));
        worst_bias = worst_bias
            .max(((centre[0] - projected[0]).powi(2) + (centre[1] - projected[1]).powi(2)).sqrt());
        seen += 1;
    }
    (worst, worst_bias, seen)
}

#[test]
fn hole_centroids_match_the_pinhole_projection_fronto_parallel() {
    let s = scenario();
    let b_t_c = looking_at([0.0, -0.3, 0.5], [0.0, -0.6, 0.5]);
    let (err, bias, seen) = hole_centroid_errors(&s, &b_t_c);
    assert_eq!(seen, 6);
    assert!(
        bias < 1e-9,
        "a fronto-parallel view has no ellipse-centre bias: {bias}"
    );
    assert!(err < 0.5, "centroid error {err} px");
}

#[test]
fn hole_centroids_match_the_exact_ellipse_centre_in_oblique_views() {
    let s = scenario();
    for (eye, target) in [
        ([0.12, -0.35, 0.62], [0.0, -0.6, 0.5]),
        ([-0.2, -0.4, 0.3], [0.02, -0.6, 0.52]),
        ([0.05, -0.5, 0.5], [0.0, -0.6, 0.5]),
    ] {
        let b_t_c = looking_at(eye, target);
        let (err, bias, seen) = hole_centroid_errors(&s, &b_t_c);
        assert!(seen >= 2, "{eye:?}: {seen} holes in view");
        assert!(
            err < 0.5,
            "{eye:?}: centroid error {err} px (ellipse-centre bias {bias} px)"
        );
    }
}

#[test]
fn the_same_seed_gives_the_same_frame_and_another_seed_other_noise() {
    let s = scenario();
    let truth = truth_from_scenario(&s, &[1]).unwrap();
    let b_t_c = looking_at([0.0, -0.35, 0.5], [0.0, -0.6, 0.5]);
    let a = view(&mut renderer(&s), &truth, &b_t_c, 5_000_000);
    let b = view(&mut renderer(&s), &truth, &b_t_c, 5_000_000);
    assert_eq!(checksum(&a[..]), checksum(&b[..]));
    let mut other = s.clone();
    other.scenario.seed += 1;
    let c = view(&mut renderer(&other), &truth, &b_t_c, 5_000_000);
    let differing = a.iter().zip(c.iter()).filter(|(x, y)| x != y).count();
    assert!(differing > IMAGE_BYTES / 2, "{differing} pixels differ");
    // Another instant of the same seed: new noise, same scene.
    let d = view(&mut renderer(&s), &truth, &b_t_c, 38_333_333);
    assert_ne!(checksum(&a[..]), checksum(&d[..]));
}

#[test]
fn noise_has_the_scenario_sigma() {
    let mut s = scenario();
    s.lighting.flicker = 0.0;
    let truth = truth_from_scenario(&s, &[]).unwrap();
    let b_t_c = looking_at([0.3, -0.3, 0.5], [0.3, -0.6, 0.5]);
    let mut clean = s.clone();
    clean.noise.camera_sigma = 0.0;
    let a = view(&mut renderer(&s), &truth, &b_t_c, 7);
    let b = view(&mut renderer(&clean), &truth, &b_t_c, 7);
    let diffs: Vec<f64> = a
        .iter()
        .zip(b.iter())
        .map(|(&x, &y)| x as f64 - y as f64)
        .collect();
    let n = diffs.len() as f64;
    let var = diffs.iter().map(|d| d * d).sum::<f64>() / n;
    // Quantisation adds 1/12 grey level^2 to the variance; the rows reuse one table, so count
    // the independent samples as the table's length.
    let sigma = (var - 1.0 / 12.0).sqrt();
    let tol = s.noise.camera_sigma * (5.0 / (2.0 * tables::NOISE_LEN as f64).sqrt() + 0.02);
    assert!((sigma - s.noise.camera_sigma).abs() < tol, "sigma {sigma}");
}

#[test]
fn screw_tips_are_bright_discs_at_the_projected_tip() {
    let s = scenario();
    let truth = truth_from_scenario(&s, &[4]).unwrap();
    let b_t_c = looking_at([0.03, -0.35, 0.45], [0.0, -0.6, 0.48]);
    let px = view(&mut renderer(&s), &truth, &b_t_c, 0);
    let bright = blobs(&px[..], |v| v > 215);
    let k = &s.truth.camera;
    let tip = Point3::from(s.flank.screw_tip(4));
    let centre = conic_centre(k, &b_t_c.inverse(), &tip, s.flank.screw_diameter_m / 2.0);
    let blob = bright
        .iter()
        .find(|b| b.distance(centre) < 3.0)
        .expect("a bright tip");
    assert!(
        blob.distance(centre) < 0.5,
        "tip centroid {:?} vs {centre:?}",
        blob.centroid
    );
    assert_eq!(bright.len(), 1, "only hole 4 holds a screw");
    // Brighter at the centre than at the rim.
    let at = |x: f64, y: f64| px[y.round() as usize * IMAGE_WIDTH + x.round() as usize] as f64;
    let rim = ((s.flank.screw_diameter_m / 2.0) * k.fx / 0.25 * 0.8).max(1.0);
    assert!(at(centre[0], centre[1]) > at(centre[0] + rim, centre[1]) + 5.0);
}

#[test]
fn the_tool_occludes_the_screw_when_the_camera_is_close() {
    // A camera tilted 25 deg towards the tool axis sees the tool tip (as an eye-in-hand camera
    // aimed at the screw does); with the shipped mount (parallel axes, 6.5 cm off-axis) the
    // tool stays outside the 47 deg field of view, and this test would find no tool pixels.
    let mut s = scenario();
    let tilt = 25f64.to_radians();
    s.truth.camera_in_flange.rotation = [
        [1.0, 0.0, 0.0],
        [0.0, tilt.cos(), -tilt.sin()],
        [0.0, tilt.sin(), tilt.cos()],
    ];
    let mut r = renderer(&s);
    let truth = truth_from_scenario(&s, &[4]).unwrap();
    // The tool's end face 3 mm short of the screw tip, on its axis.
    let flange = flank_facing_flange([0.0, -0.6 + 0.02 + 0.003 + 0.12, 0.475]);
    r.prepare_at_flange(&truth, &flange, 0).unwrap();
    assert!(r.frame.tool_span.is_some(), "the tool is in view");
    let mut close = frame();
    r.draw(&mut close);
    let tool_grey = |px: &[u8]| px.iter().filter(|&&v| (25..=95).contains(&v)).count();
    let dark_close = tool_grey(&close[..]);
    assert!(
        dark_close > IMAGE_BYTES / 100,
        "{dark_close} tool-grey pixels"
    );
    // The screw tip, just in front of the tool's end face on the tool axis, is hidden.
    assert!(
        blobs(&close[..], |v| v > 215).is_empty(),
        "the tip is behind the tool"
    );
    // Far from the flank the same mount shows the screw beside the tool.
    let far = flank_facing_flange([0.0, -0.6 + 0.30, 0.50]);
    r.prepare_at_flange(&truth, &far, 0).unwrap();
    let mut far_px = frame();
    r.draw(&mut far_px);
    assert_eq!(
        blobs(&far_px[..], |v| v > 215).len(),
        1,
        "the tip is visible from afar"
    );
}

#[test]
fn bad_inputs_are_named() {
    let s = scenario();
    let mut r = renderer(&s);
    let mut truth = truth_from_scenario(&s, &[]).unwrap();
    let q = [0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0];
    let mut short = vec![0u8; 100];
    assert_eq!(
        r.render(&truth, &q, 0, &mut short),
        Err(RenderError::PixelBuffer { len: 100 })
    );
    let mut px = frame();
    let bad_q = [0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert!(matches!(
        r.render(&truth, &bad_q, 0, &mut px[..]),
        Err(RenderError::Joints(SampleError::NotFinite { index: 1, .. }))
    ));
    truth.holes[2].position[1] = -0.5;
    assert!(matches!(
        r.render(&truth, &q, 0, &mut px[..]),
        Err(RenderError::HoleOffFlank { id: 2, .. })
    ));
    truth.hole_count = 99;
    assert!(matches!(
        r.render(&truth, &q, 0, &mut px[..]),
        Err(RenderError::Truth(_))
    ));
    let mut setup = r.setup().clone();
    setup.camera_sigma = f64::NAN;
    assert_eq!(
        SimRenderer::new(setup).unwrap_err().key,
        "noise.camera_sigma"
    );
}

#[test]
fn rendering_from_q_uses_the_forward_kinematics() {
    let s = scenario();
    let truth = truth_from_scenario(&s, &[0]).unwrap();
    let q = [0.1, 0.4, -0.2, -1.3, 0.1, 0.9, 0.3];
    let mut r = renderer(&s);
    let mut from_q = frame();
    r.render(&truth, &q, 9, &mut from_q[..]).unwrap();
    let b_t_e = Lwr4::default().flange_pose(&JointVector::from(q));
    r.prepare_at_flange(&truth, &b_t_e, 9).unwrap();
    let mut from_pose = frame();
    r.draw(&mut from_pose);
    assert_eq!(checksum(&from_q[..]), checksum(&from_pose[..]));
}

fn checksum(px: &[u8]) -> u64 {
    px.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    })
}
