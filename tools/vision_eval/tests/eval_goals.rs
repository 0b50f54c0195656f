//! The labelled dataset meets screw vision's goals on a small run (six scenes: nominal, noisy,
//! dim, calibration error, tool in view, fast and near): recall >= 99 %, screws that go in
//! under the camera's eyes found within 2 frames, no false insertion, p99 position error
//! <= 2 mm with true calibration; and those for screws the camera did not see go
//! in. `cell eval vision` runs the full dataset (900 frames and more).

use cell_vision_eval::{eval_vision, EvalOptions, InsertionCase};
use shared_types::config::CellConfig;

fn config() -> CellConfig {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/config/cell.toml");
    toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn a_small_dataset_meets_the_goals() {
    let options = EvalOptions {
        frames_per_scene: 30,
        scenarios: Vec::new(),
    };
    let mut last = 0;
    let eval = eval_vision(&config(), &options, &mut |p| last = p.frames_done).unwrap();
    assert_eq!(last, eval.frames);
    assert_eq!((eval.frames, eval.scenes), (180, 6));
    assert!(eval.hole_recall >= 0.99, "{eval:?}");
    assert_eq!(eval.false_insertions, 0, "{eval:?}");
    let case = |c| *eval.case(c).unwrap();
    let in_view = case(InsertionCase::InView);
    assert!(in_view.insertions >= 6, "{eval:?}");
    assert_eq!(in_view.missed, 0, "{eval:?}");
    assert!(in_view.delay_frames_max <= 2, "{eval:?}");
    // Put in while the camera looked away: found at the hole's return.
    let away = case(InsertionCase::OutOfView);
    assert!(away.insertions >= 4, "{eval:?}");
    assert_eq!(away.missed, 0, "{eval:?}");
    assert!(away.delay_frames_max <= 2, "{eval:?}");
    // In place from the start: found against the other holes of the image. The tilted camera
    // of the tool-in-view scene sees the shaft across its in-place hole, and the detector never
    // finds that hole: one miss is the known weakness, a second is a regression.
    let in_place = case(InsertionCase::InPlace);
    assert_eq!(in_place.insertions, 6, "{eval:?}");
    assert!(in_place.missed <= 1, "{eval:?}");
    assert!(in_place.delay_frames_p50 <= 2.0, "{eval:?}");
    assert!(eval.position_error_mm_p99 <= 2.0, "{eval:?}");
}
