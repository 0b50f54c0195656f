//! The PNG of `cell eval recording`: per true hole, when its screw went in, when vision saw it,
//! and what vision got wrong, on one time axis, with the run's fault halts, re-arms and
//! touches marked as Fig. 3 marks them.

use anyhow::{anyhow, Result};
use cell_recorder::marks::{draw_marks, Mark};
use cell_vision_eval::recording::{InsertionEvent, RecordingEval};
use plotters::prelude::*;
use std::path::Path;

/// Draws `e` as a timeline to `path` (PNG), with `marks` timed from `t0_ns` (the first
/// scored image's log time, where `e`'s times start).
pub fn timeline(path: &Path, e: &RecordingEval, marks: &[Mark], t0_ns: u64) -> Result<()> {
    cell_recorder::plot::register_font();
    let all = || {
        e.true_insertions
            .iter()
            .chain(&e.detected)
            .chain(&e.missed)
            .chain(&e.false_insertions)
    };
    let mark_s = marks
        .iter()
        .map(|m| m.log_time_ns.saturating_sub(t0_ns) as f64 * 1e-9);
    let t_max = all().map(|ev| ev.t_s).chain(mark_s).fold(1.0, f64::max) * 1.05;
    let touched = marks.iter().filter_map(|m| match m.kind {
        cell_recorder::marks::MarkKind::Touch(hole) => Some(hole),
        _ => None,
    });
    let holes = all().map(|ev| ev.hole).chain(touched).max().unwrap_or(0) + 1;
    let root = BitMapBackend::new(path, (1200, 140 + 40 * holes)).into_drawing_area();
    root.fill(&WHITE).map_err(|err| anyhow!("{err}"))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "screw vision on a recording: {} insertions, {} detected, {} missed, {} false",
                e.insertions,
                e.detected.len(),
                e.missed.len(),
                e.false_insertions.len()
            ),
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_max, -0.5..holes as f64 - 0.5)
        .map_err(|err| anyhow!("{err}"))?;
    chart
        .configure_mesh()
        .x_desc("time from the first image [s]")
        .y_desc("true hole")
        .y_labels(holes as usize)
        .y_label_formatter(&|y| format!("{}", y.round()))
        .draw()
        .map_err(|err| anyhow!("{err}"))?;
    let at = |ev: &InsertionEvent| (ev.t_s, ev.hole as f64);
    // A ring for the truth and a smaller dot for vision, so a detection shows inside its ring.
    let series: [(&str, &Vec<InsertionEvent>, RGBColor, bool, u32); 4] = [
        ("screw in (truth)", &e.true_insertions, BLACK, false, 10),
        ("detected", &e.detected, GREEN, true, 6),
        ("missed", &e.missed, RED, false, 14),
        ("false insertion", &e.false_insertions, RED, true, 6),
    ];
    for (label, events, color, filled, radius) in series {
        let style = if filled {
            color.filled()
        } else {
            color.stroke_width(2)
        };
        chart
            .draw_series(events.iter().map(|ev| Circle::new(at(ev), radius, style)))
            .map_err(|err| anyhow!("{err}"))?
            .label(label)
            .legend(move |(x, y)| Circle::new((x, y), 6, style));
    }
    let rows = (-0.5, holes as f64 - 0.5);
    draw_marks(&mut chart, marks, t0_ns, rows, |hole| hole as f64, true).map_err(|e| anyhow!(e))?;
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|err| anyhow!("{err}"))?;
    root.present()
        .map_err(|err| anyhow!("writing {}: {err}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_timeline_is_a_png() {
        let ev = |t_s, hole| InsertionEvent {
            t_s,
            hole,
            vision_id: Some(hole),
        };
        let e = RecordingEval {
            frames: 100,
            insertions: 2,
            true_insertions: vec![ev(1.0, 1), ev(20.0, 4)],
            detected: vec![ev(1.1, 1)],
            missed: vec![ev(20.0, 4)],
            false_insertions: vec![ev(15.0, 7)],
            ..Default::default()
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("vision.png");
        let marks = [
            Mark {
                log_time_ns: 5_000_000_000,
                kind: cell_recorder::marks::MarkKind::FaultHalt("VisionStale".into()),
            },
            Mark {
                log_time_ns: 9_000_000_000,
                kind: cell_recorder::marks::MarkKind::Touch(1),
            },
        ];
        timeline(&path, &e, &marks, 0).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
    }
}
