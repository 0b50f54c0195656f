//! The labelled dataset meets the goals of issue 5 on a small run (72 frames, six scenes:
//! nominal, noisy, dim, calibration error, tool in view, fast and near): recall >= 99 %,
//! insertions found within 2 frames, no false insertion, p99 position error <= 2 mm with true
//! calibration. `cell eval vision` runs the full dataset (540 frames and more).

use cell_vision_eval::{eval_vision, EvalOptions};
use shared_types::config::CellConfig;

fn config() -> CellConfig {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/config/cell.toml");
    toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn a_small_dataset_meets_the_goals() {
    let options = EvalOptions {
        frames_per_scene: 12,
        scenarios: Vec::new(),
    };
    let mut last = 0;
    let eval = eval_vision(&config(), &options, &mut |p| last = p.frames_done).unwrap();
    assert_eq!(last, eval.frames);
    assert_eq!((eval.frames, eval.scenes), (72, 6));
    assert!(eval.insertions >= 6, "{eval:?}");
    assert!(eval.hole_recall >= 0.99, "{eval:?}");
    assert_eq!(eval.missed_insertions, 0, "{eval:?}");
    assert!(eval.insert_detect_delay_frames_max <= 2, "{eval:?}");
    assert_eq!(eval.false_insertions, 0, "{eval:?}");
    assert!(eval.position_error_mm_p99 <= 2.0, "{eval:?}");
}
