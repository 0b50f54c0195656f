//! What happened during a run, as marks on a time axis: fault halts with their reason,
//! re-arms and screw touches. Fig. 3 and `cell eval recording`'s timeline draw
//! the same marks, from the same recorded samples.

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use shared_types::samples::{
    halt_reason_name, ControllerStatus, HoleEvent, HoleWatch, LatchEvent, LatchWatch, WorldTruth,
};

/// What a mark stands for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MarkKind {
    /// A fault halt latched, with its reason.
    FaultHalt(String),
    /// A fault halt's latch cleared (not the start-up arming).
    Rearm,
    /// The tool touched the screw in this hole (world/truth; simulated cells only).
    Touch(u32),
}

/// One mark.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mark {
    /// When, as the recording's log time [ns].
    pub log_time_ns: u64,
    /// What.
    pub kind: MarkKind,
}

/// Collects marks from controller/status and world/truth, each stream in its log order.
#[derive(Debug, Clone, Default)]
pub struct Marks {
    marks: Vec<Mark>,
    latch: LatchWatch,
    holes: HoleWatch,
}

impl Marks {
    /// Takes a controller/status sample.
    pub fn on_status(&mut self, log_time_ns: u64, s: &ControllerStatus) {
        let kind = match self.latch.update(s) {
            Some(LatchEvent::FaultHalt(reason)) => MarkKind::FaultHalt(halt_reason_name(reason)),
            Some(LatchEvent::Armed { after_fault: true }) => MarkKind::Rearm,
            _ => return,
        };
        self.marks.push(Mark { log_time_ns, kind });
    }

    /// Takes a world/truth sample.
    pub fn on_truth(&mut self, log_time_ns: u64, w: &WorldTruth) {
        let marks = &mut self.marks;
        self.holes.update(w, |event| {
            if let HoleEvent::Touched { hole, .. } = event {
                marks.push(Mark {
                    log_time_ns,
                    kind: MarkKind::Touch(hole),
                });
            }
        });
    }

    /// The marks in time order.
    pub fn into_sorted(mut self) -> Vec<Mark> {
        self.marks.sort_by_key(|m| m.log_time_ns);
        self.marks
    }
}

/// Whether a mark is of one kind.
type KindTest = fn(&MarkKind) -> bool;

/// A chart with seconds on x.
pub type TimeChart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Draws `marks` on `chart`, whose x axis is seconds from `t0_ns`, over y in `lo..hi`: a red
/// vertical line per fault halt, a green one per re-arm, a black triangle per touch at
/// `touch_y(hole)`. With `labels`, each line carries its reason, and the legend names the
/// kinds drawn.
pub fn draw_marks<DB: DrawingBackend>(
    chart: &mut TimeChart<'_, DB>,
    marks: &[Mark],
    t0_ns: u64,
    (lo, hi): (f64, f64),
    touch_y: impl Fn(u32) -> f64,
    labels: bool,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let t = |m: &Mark| m.log_time_ns.saturating_sub(t0_ns) as f64 * 1e-9;
    let fault_red = RGBColor(200, 0, 0);
    let rearm_green = RGBColor(0, 150, 0);
    let line = |colour: RGBColor, is: KindTest| {
        marks
            .iter()
            .filter(move |m| is(&m.kind))
            .map(move |m| PathElement::new(vec![(t(m), lo), (t(m), hi)], colour.stroke_width(2)))
    };
    let kinds: [(&str, RGBColor, KindTest); 2] = [
        ("fault halt", fault_red, |k| {
            matches!(k, MarkKind::FaultHalt(_))
        }),
        ("re-arm", rearm_green, |k| matches!(k, MarkKind::Rearm)),
    ];
    for (name, colour, is) in kinds {
        if !marks.iter().any(|m| is(&m.kind)) {
            continue;
        }
        let drawn = chart.draw_series(line(colour, is)).map_err(err)?;
        if labels {
            drawn.label(name).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
        }
    }
    if labels {
        let text_y = hi - (hi - lo) * 0.12;
        // A little right of the line, so the line does not strike the text through.
        let x = chart.x_range();
        let dx = (x.end - x.start) * 0.01;
        let texts = marks.iter().filter_map(|m| match &m.kind {
            MarkKind::FaultHalt(reason) => Some(Text::new(
                reason.clone(),
                (t(m) + dx, text_y),
                ("sans-serif", 14).into_font().color(&fault_red),
            )),
            _ => None,
        });
        chart.draw_series(texts).map_err(err)?;
    }
    let touches: Vec<(f64, f64)> = marks
        .iter()
        .filter_map(|m| match m.kind {
            MarkKind::Touch(hole) => Some((t(m), touch_y(hole))),
            _ => None,
        })
        .collect();
    if !touches.is_empty() {
        let drawn = chart
            .draw_series(
                touches
                    .iter()
                    .map(|&p| TriangleMarker::new(p, 8, BLACK.filled())),
            )
            .map_err(err)?;
        if labels {
            drawn
                .label("touch")
                .legend(|(x, y)| TriangleMarker::new((x + 10, y), 6, BLACK.filled()));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::samples::HaltReason;

    fn status(latched: bool, reason: HaltReason) -> ControllerStatus {
        let mut s: ControllerStatus = bytemuck::Zeroable::zeroed();
        s.halt_latched = latched as u32;
        s.halt_reason = reason as u32;
        s
    }

    /// The pixel columns of a 400 px wide chart over 0..10 s where `colour` appears.
    fn columns_with(marks: &[Mark], colour: (u8, u8, u8)) -> Vec<usize> {
        let (w, h) = (400usize, 100usize);
        let mut buffer = vec![255u8; w * h * 3];
        {
            let root =
                BitMapBackend::with_buffer(&mut buffer, (w as u32, h as u32)).into_drawing_area();
            let mut chart = ChartBuilder::on(&root)
                .build_cartesian_2d(0.0..10.0, 0.0..1.0)
                .unwrap();
            draw_marks(&mut chart, marks, 1_000, (0.0, 1.0), |_| 0.5, false).unwrap();
            root.present().unwrap();
        }
        let mut columns: Vec<usize> = buffer
            .chunks(3)
            .enumerate()
            .filter(|(_, p)| (p[0], p[1], p[2]) == colour)
            .map(|(i, _)| i % w)
            .collect();
        columns.sort();
        columns.dedup();
        columns
    }

    #[test]
    fn a_fault_halt_is_a_red_line_and_a_rearm_a_green_one_at_their_times() {
        let at = |s: f64, kind| Mark {
            log_time_ns: 1_000 + (s * 1e9) as u64,
            kind,
        };
        let marks = [
            at(5.0, MarkKind::FaultHalt("KinectStale".into())),
            at(8.0, MarkKind::Rearm),
        ];
        let red = columns_with(&marks, (200, 0, 0));
        assert!(
            !red.is_empty() && red.iter().all(|&x| (198..=202).contains(&x)),
            "{red:?}"
        );
        let green = columns_with(&marks, (0, 150, 0));
        assert!(
            !green.is_empty() && green.iter().all(|&x| (318..=322).contains(&x)),
            "{green:?}"
        );
        assert!(columns_with(&marks[1..], (200, 0, 0)).is_empty());
    }

    #[test]
    fn fault_halts_and_rearms_are_marked_and_the_start_up_latch_and_the_stop_are_not() {
        let mut marks = Marks::default();
        let sequence = [
            (true, HaltReason::AwaitingRearm),
            (false, HaltReason::None),
            (false, HaltReason::None),
            (true, HaltReason::VisionStale),
            (true, HaltReason::VisionStale),
            (false, HaltReason::None),
            (true, HaltReason::Terminated),
        ];
        for (k, (latched, reason)) in sequence.into_iter().enumerate() {
            marks.on_status(k as u64 * 10, &status(latched, reason));
        }
        assert_eq!(
            marks.into_sorted(),
            vec![
                Mark {
                    log_time_ns: 30,
                    kind: MarkKind::FaultHalt("VisionStale".into())
                },
                Mark {
                    log_time_ns: 50,
                    kind: MarkKind::Rearm
                },
            ]
        );
    }
}
