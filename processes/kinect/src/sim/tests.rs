use super::*;
use bytemuck::Zeroable;

const MS: u64 = 1_000_000;
const HAND: [f64; 3] = [0.05, -0.65, 0.55];

fn setup() -> KinectSimSetup {
    KinectSimSetup {
        seed: 7,
        sigma_m: 0.015,
        latency_ns: 0,
        dropout: 0.0,
        wrong_track: 0.0,
        kinect_in_base: PoseConfig {
            translation: [0.0, -2.0, 1.2],
            rotation: [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]],
        },
        glitch: None,
    }
}

/// Steps the sim at 30 Hz for `frames` frames with a still hand; truth at 100 Hz.
fn run(sim: &mut SkeletonSim, frames: usize, mut each: impl FnMut(u64, SimFrame, &KinectSkeleton)) {
    let mut out = KinectSkeleton::zeroed();
    let mut truth_t = 0;
    for i in 0..frames as u64 {
        let now = 1_000 * MS + i * 33 * MS;
        while truth_t <= now {
            sim.push_truth(HandTruth {
                time_ns: truth_t,
                hand: HAND,
                present: true,
            });
            truth_t += 10 * MS;
        }
        let f = sim.step(now, &mut out);
        each(now, f, &out);
    }
}

#[test]
fn the_hand_maps_into_k_through_the_true_b_t_k() {
    let mut s = setup();
    s.sigma_m = 0.0;
    let mut sim = SkeletonSim::new(s).unwrap();
    run(&mut sim, 3, |_, f, out| {
        assert_eq!(f, SimFrame::Publish);
        assert_eq!(out.tracked, 1);
        let h = out.joints[J::RightHand as usize];
        // K_T_B = B_T_K^-1: x_K = x_B, y_K = z_K0 - z_B... (z_K = +y_B, y_K = -z_B).
        let expected = [0.05, -(0.55 - 1.2), -0.65 + 2.0];
        for i in 0..3 {
            assert!((h[i] - expected[i]).abs() < 1e-12, "{h:?} vs {expected:?}");
        }
        assert!(
            out.joints.iter().all(|j| j[2] > 1.0),
            "the body is in front of the Kinect"
        );
    });
}

#[test]
fn joint_noise_has_the_scenario_sigma() {
    let s = setup();
    let mut exact = SkeletonSim::new(KinectSimSetup { sigma_m: 0.0, ..s }).unwrap();
    let mut truth = KinectSkeleton::zeroed();
    run(&mut exact, 1, |_, _, out| truth = *out);
    let mut sim = SkeletonSim::new(s).unwrap();
    let mut residuals = Vec::new();
    run(&mut sim, 2000, |_, _, out| {
        for (j, t) in out.joints.iter().zip(&truth.joints) {
            residuals.extend((0..3).map(|i| j[i] - t[i]));
        }
    });
    let n = residuals.len() as f64;
    let mean = residuals.iter().sum::<f64>() / n;
    let sigma = (residuals.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
    // Five standard errors: sigma / sqrt(n) for the mean, sigma / sqrt(2 n) for sigma.
    assert!(mean.abs() < 5.0 * s.sigma_m / n.sqrt(), "mean {mean}");
    assert!(
        (sigma - s.sigma_m).abs() < 5.0 * s.sigma_m / (2.0 * n).sqrt(),
        "sigma {sigma}"
    );
}

#[test]
fn the_published_pose_is_the_latency_old() {
    let mut s = setup();
    (s.sigma_m, s.latency_ns) = (0.0, 95 * MS);
    let mut sim = SkeletonSim::new(s).unwrap();
    let mut out = KinectSkeleton::zeroed();
    // The hand moves along base x at 1 m/s; truth every 10 ms.
    for t in (0..=2_000).step_by(10) {
        sim.push_truth(HandTruth {
            time_ns: t * MS,
            hand: [t as f64 / 1e3 * 0.1, -0.65, 0.55],
            present: true,
        });
    }
    let now = 1_500 * MS;
    assert_eq!(sim.step(now, &mut out), SimFrame::Publish);
    // The newest truth at or before now - 95 ms is the one at 1400 ms.
    let x = out.joints[J::RightHand as usize][0];
    assert!((x - 0.14).abs() < 1e-12, "x = {x}");
    assert_eq!(sim.capture_time(now), 1_405 * MS);
    // Before any truth is old enough, the user is not tracked.
    let mut fresh = SkeletonSim::new(s).unwrap();
    fresh.push_truth(HandTruth {
        time_ns: 1_000 * MS,
        hand: HAND,
        present: true,
    });
    assert_eq!(fresh.step(1_050 * MS, &mut out), SimFrame::Publish);
    assert_eq!(out.tracked, 0);
}

#[test]
fn a_seed_gives_one_sequence_and_another_seed_another() {
    let mut s = setup();
    (s.dropout, s.wrong_track) = (0.1, 0.02);
    let collect = |s: KinectSimSetup| {
        let mut v = Vec::new();
        run(&mut SkeletonSim::new(s).unwrap(), 300, |_, f, out| {
            v.push((f, *out))
        });
        v
    };
    assert_eq!(collect(s), collect(s));
    assert_ne!(collect(s), collect(KinectSimSetup { seed: 8, ..s }));
}

#[test]
fn dropouts_come_at_the_scenario_rate() {
    let mut s = setup();
    s.dropout = 0.2;
    let n = 5000;
    let (mut dropped, mut untracked) = (0usize, 0usize);
    run(&mut SkeletonSim::new(s).unwrap(), n, |_, f, out| match f {
        SimFrame::Dropped => dropped += 1,
        SimFrame::Publish if out.tracked == 0 => untracked += 1,
        _ => {}
    });
    let rate = (dropped + untracked) as f64 / n as f64;
    let se = (s.dropout * (1.0 - s.dropout) / n as f64).sqrt();
    assert!((rate - s.dropout).abs() < 5.0 * se, "dropout rate {rate}");
    assert!(dropped > 0 && untracked > 0, "both kinds of dropout occur");
}

#[test]
fn wrong_tracks_move_the_hand_change_the_user_and_lower_the_confidence() {
    let mut s = setup();
    (s.sigma_m, s.wrong_track) = (0.0, 0.02);
    let mut sim = SkeletonSim::new(s).unwrap();
    let (mut wrong_frames, mut users) = (0, std::collections::BTreeSet::new());
    let mut exact = KinectSkeleton::zeroed();
    run(
        &mut SkeletonSim::new(KinectSimSetup {
            wrong_track: 0.0,
            ..s
        })
        .unwrap(),
        1,
        |_, _, o| exact = *o,
    );
    run(&mut sim, 3000, |_, _, out| {
        users.insert(out.user_id);
        let h = out.joints[J::RightHand as usize];
        let e = exact.joints[J::RightHand as usize];
        let jump = ((0..3).map(|i| (h[i] - e[i]).powi(2)).sum::<f64>()).sqrt();
        let unsure = out.confidence[J::RightHand as usize] < CONFIDENCE.0;
        assert_eq!(
            jump > 0.05,
            unsure,
            "a wrong hand is reported with lower confidence"
        );
        wrong_frames += unsure as usize;
    });
    let c = sim.counters();
    assert!(c.wrong_tracks >= 3, "{c:?}");
    assert!(
        users.len() as u64 >= c.wrong_tracks,
        "each wrong track changes the user id"
    );
    let (lo, hi) = (WRONG_TRACK_S.0 * 30.0, WRONG_TRACK_S.1 * 30.0 + 1.0);
    let per_track = wrong_frames as f64 / c.wrong_tracks as f64;
    assert!(
        per_track >= lo / 2.0 && per_track <= hi,
        "{per_track} frames per wrong track"
    );
}

#[test]
fn a_glitch_changes_every_second_frame_from_its_start_and_leaves_the_noise_alone() {
    use shared_types::scenario::{GlitchPattern, KinectGlitchSection};
    let clean = setup();
    let with = |pattern, teleport_m| KinectSimSetup {
        glitch: Some(KinectGlitchSection {
            pattern,
            from_s: 0.33,
            teleport_m,
        }),
        ..clean
    };
    let collect = |s: KinectSimSetup| {
        let mut v = Vec::new();
        run(&mut SkeletonSim::new(s).unwrap(), 40, |_, _, out| {
            v.push(*out)
        });
        v
    };
    let reference = collect(clean);
    let flicker = collect(with(GlitchPattern::Flicker, 0.0));
    let teleport = collect(with(GlitchPattern::Teleport, 0.3));
    // 0.33 s at 33 ms a frame: frames 0..=9 are before the glitch.
    for i in 0..reference.len() {
        let changed = i >= 10 && (i - 10) % 2 == 1;
        assert_eq!(flicker[i].tracked == 0, changed, "flicker, frame {i}");
        let (h, r) = (
            teleport[i].joints[J::RightHand as usize],
            reference[i].joints[J::RightHand as usize],
        );
        // B_T_K maps base X onto K's x: the jump is 0.3 m along x_K, nothing else.
        let moved = [h[0] - r[0], h[1] - r[1], h[2] - r[2]];
        let expected = if changed { [0.3, 0.0, 0.0] } else { [0.0; 3] };
        for k in 0..3 {
            assert!(
                (moved[k] - expected[k]).abs() < 1e-12,
                "frame {i}: {moved:?}"
            );
        }
        let mut others = teleport[i];
        others.joints[J::RightHand as usize] = r;
        assert_eq!(others, reference[i], "only the hand moves, frame {i}");
        if !changed {
            assert_eq!(flicker[i], reference[i], "frame {i}");
        }
    }
}

#[test]
fn a_glitch_out_of_range_is_refused_with_its_key() {
    use shared_types::scenario::{GlitchPattern, KinectGlitchSection};
    let bad = KinectSimSetup {
        glitch: Some(KinectGlitchSection {
            pattern: GlitchPattern::Teleport,
            from_s: 0.0,
            teleport_m: f64::NAN,
        }),
        ..setup()
    };
    let e = SkeletonSim::new(bad).unwrap_err();
    assert!(e.to_string().contains("kinect_glitch.teleport_m"), "{e}");
}
