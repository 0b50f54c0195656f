//! `cell plot`: the paper's Fig. 3 from a recording's controller/status raw channel: the six
//! components of e = s - s* on top, the seven joint velocities below, over time, with bands
//! for HA, SA and CT and the screw's hole (vision's, `hole 2`) on each SA/CT band, and the run's
//! fault halts (red, with their reason), re-arms (green) and touches (triangles). A recording of
//! the simulated cell also gets a scatter of where the tool met each screw (world/truth's tool
//! tip minus the hole centre in the flank plane).

use crate::marks::{draw_marks, Mark, MarkKind, Marks};
use crate::read::{decode, for_each_raw_readable, require_streams, RecordingReadError, Truncation};
use cell_runtime::log::hole_name;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use shared_types::samples::{ControllerStatus, HoleEvent, HoleWatch, Mode, WorldTruth, JOINTS};
use shared_types::streams;
use std::path::{Path, PathBuf};

/// Arguments of `cell plot`.
#[derive(Debug, Clone, clap::Args)]
#[command(after_help = "Example:\n  cell plot run.mcap --out fig3.png\n\n\
Reads the raw controller/status channel written by `cell tap`; the file must be complete \
(finished on SIGINT/SIGTERM or --duration).")]
pub struct PlotArgs {
    /// The recording.
    #[arg(value_name = "FILE.mcap")]
    pub mcap: PathBuf,
    /// The PNG to write.
    #[arg(long, default_value = "fig3.png", value_name = "FILE.png")]
    pub out: PathBuf,
    /// Image width [px].
    #[arg(long, default_value_t = 1600)]
    pub width: u32,
    /// Image height [px].
    #[arg(long, default_value_t = 1000)]
    pub height: u32,
}

/// Why the figure could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The recording is unreadable or lacks controller/status.
    #[error(transparent)]
    Read(#[from] RecordingReadError),
    /// Drawing or writing the PNG failed.
    #[error("{path}: drawing failed: {reason}")]
    Draw {
        /// The PNG.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
    /// The image size is unusable.
    #[error("image size {width}x{height} is outside 200x200 .. 10000x10000")]
    Size {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
}

/// One mode band of the figure.
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    /// The mode.
    pub mode: Mode,
    /// Start and end [s from the first status].
    pub start_s: f64,
    /// End [s].
    pub end_s: f64,
    /// Vision's hole for SA and CT, if any.
    pub vision_hole: Option<i32>,
}

/// The curves of Fig. 3.
#[derive(Debug, Clone, Default)]
pub struct Figure3 {
    /// Time of each status [s from the first].
    pub t: Vec<f64>,
    /// Task error e per status.
    pub e: Vec<[f64; 6]>,
    /// Commanded q_dot per status [rad/s].
    pub q_dot: Vec<[f64; JOINTS]>,
    /// HA, SA and CT bands (Halt leaves a gap).
    pub bands: Vec<Band>,
    /// Each touch's hole name and tool tip minus hole centre, base x and z [mm]
    /// (world/truth; empty for a real cell's recording).
    pub offsets_mm: Vec<(String, [f64; 2])>,
    /// Fault halts, re-arms and touches.
    pub marks: Vec<Mark>,
    /// Log time of the first status, t = 0 [ns].
    pub t0_ns: u64,
    /// Where the recording ends early, if it does (the figure shows what came before).
    pub truncated: Option<Truncation>,
}

impl Figure3 {
    /// Builds the curves and bands from statuses in time order (`(log_time_ns, status)`).
    pub fn from_statuses(statuses: impl IntoIterator<Item = (u64, ControllerStatus)>) -> Figure3 {
        let mut fig = Figure3::default();
        let mut t0 = None;
        let mut current: Option<(Mode, i32, f64)> = None;
        let mut marks = Marks::default();
        for (ns, s) in statuses {
            let t = (ns - *t0.get_or_insert(ns)) as f64 * 1e-9;
            marks.on_status(ns, &s);
            fig.t.push(t);
            fig.e.push(s.task_error);
            fig.q_dot.push(s.q_dot);
            let mode = Mode::from_wire(s.mode).unwrap_or(Mode::Halt);
            let key = (mode, s.target_hole);
            if current.map(|(m, h, _)| (m, h)) != Some(key) {
                fig.close_band(current, t);
                current = Some((mode, s.target_hole, t));
            }
        }
        let end = fig.t.last().copied().unwrap_or(0.0);
        fig.close_band(current, end);
        fig.marks = marks.into_sorted();
        fig.t0_ns = t0.unwrap_or(0);
        fig
    }

    /// Adds the touches seen in world/truth samples (`(log_time_ns, truth)` in time order).
    pub fn add_touches<'a>(&mut self, truths: impl IntoIterator<Item = &'a (u64, WorldTruth)>) {
        let mut marks = Marks::default();
        for (ns, w) in truths {
            marks.on_truth(*ns, w);
        }
        self.marks.extend(marks.into_sorted());
        self.marks.sort_by_key(|m| m.log_time_ns);
    }

    fn close_band(&mut self, band: Option<(Mode, i32, f64)>, end_s: f64) {
        let Some((mode, hole, start_s)) = band else {
            return;
        };
        if mode == Mode::Halt {
            return;
        }
        let vision_hole = (mode != Mode::HandApproach && hole >= 0).then_some(hole);
        self.bands.push(Band {
            mode,
            start_s,
            end_s,
            vision_hole,
        });
    }

    /// The band's label, e.g. `SA hole 2`.
    pub fn label(band: &Band) -> String {
        match band.vision_hole {
            Some(h) => format!("{} {}", band.mode.short_name(), hole_name(h)),
            None => band.mode.short_name().to_string(),
        }
    }

    /// The name of the hole touched at `log_time_ns`: the hole of the SA or CT band the
    /// touch falls in (as the log names it), else the world's `true_hole`.
    pub fn touch_name(&self, log_time_ns: u64, true_hole: u32) -> String {
        let t = log_time_ns.saturating_sub(self.t0_ns) as f64 * 1e-9;
        self.bands
            .iter()
            .filter(|b| b.start_s <= t && t <= b.end_s)
            .find_map(|b| b.vision_hole)
            .map_or_else(|| format!("true hole {true_hole}"), hole_name)
    }
}

/// Reads controller/status from `mcap_path` and draws Fig. 3 into `png_path` (1600x1000).
pub fn plot_figure3(mcap_path: &Path, png_path: &Path) -> Result<Figure3, PlotError> {
    plot_figure3_sized(mcap_path, png_path, 1600, 1000)
}

/// As [`plot_figure3`], at a chosen size.
pub fn plot_figure3_sized(
    mcap_path: &Path,
    png_path: &Path,
    width: u32,
    height: u32,
) -> Result<Figure3, PlotError> {
    if !(200..=10_000).contains(&width) || !(200..=10_000).contains(&height) {
        return Err(PlotError::Size { width, height });
    }
    let name = streams::CONTROLLER_STATUS.spec.name;
    let truth = streams::WORLD_TRUTH.spec.name;
    let mut statuses = Vec::new();
    let mut truths = Vec::new();
    let wanted = |t: &str| t == name || t == truth;
    let summary = for_each_raw_readable::<PlotError>(mcap_path, &wanted, |raw| {
        match raw.spec.name == name {
            true => statuses.push((raw.log_time, decode::<ControllerStatus>(&raw))),
            false => truths.push((raw.log_time, decode::<WorldTruth>(&raw))),
        }
        Ok(())
    })?;
    require_streams(mcap_path, &summary, &[name])?;
    statuses.sort_by_key(|(t, _)| *t);
    truths.sort_by_key(|(t, _)| *t);
    let mut fig = Figure3::from_statuses(statuses);
    fig.truncated = summary.truncated;
    fig.offsets_mm = touch_offsets_mm(&truths)
        .into_iter()
        .map(|(ns, hole, v)| (fig.touch_name(ns, hole), v))
        .collect();
    fig.add_touches(&truths);
    draw(&fig, png_path, width, height).map_err(|reason| PlotError::Draw {
        path: png_path.into(),
        reason,
    })?;
    Ok(fig)
}

/// Where the tool met each screw, from `(log_time_ns, world/truth)` in time order: when, the
/// world's hole, and tool tip minus hole centre in the flank plane [mm].
pub fn touch_offsets_mm(truths: &[(u64, WorldTruth)]) -> Vec<(u64, u32, [f64; 2])> {
    let mut watch = HoleWatch::default();
    let mut offsets = Vec::new();
    for (ns, w) in truths {
        watch.update(w, |event| {
            if let HoleEvent::Touched {
                hole, offset_xz_m, ..
            } = event
            {
                offsets.push((*ns, hole, offset_xz_m.map(|m| m * 1e3)));
            }
        });
    }
    offsets
}

/// Registers DejaVu Sans as plotters' "sans-serif", once per process; every PNG of the
/// project calls it before drawing text.
pub fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // DejaVu Sans from the `dejavu` crate: no system fonts needed.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

fn band_color(mode: Mode) -> RGBColor {
    match mode {
        Mode::HandApproach => RGBColor(255, 228, 196),
        Mode::ScrewApproach => RGBColor(204, 229, 255),
        Mode::CollaborativeTightening => RGBColor(210, 245, 210),
        Mode::Halt => WHITE,
    }
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((0.0f64, 0.0f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let pad = ((hi - lo) * 0.08).max(1e-3);
    (lo - pad, hi + pad)
}

fn draw(fig: &Figure3, path: &Path, width: u32, height: u32) -> Result<(), String> {
    register_font();
    let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    // The offsets, if any, in a square strip on the right.
    let curves = if fig.offsets_mm.is_empty() {
        root.clone()
    } else {
        let (left, right) = root.split_horizontally(width - (height / 2).min(width / 3));
        let (scatter, _) = right.split_vertically(height / 2);
        let touches = OffsetSeries {
            name: "",
            color: RED,
            touches: fig
                .offsets_mm
                .iter()
                .map(|(name, v)| (name.clone(), *v))
                .collect(),
        };
        offsets_panel(&scatter, "tool tip - hole at each touch", &[touches])?;
        left
    };
    let (top, bottom) = curves.split_vertically(height / 2);
    let t_end = fig.t.last().copied().unwrap_or(1.0).max(1e-3);
    const E_NAMES: [&str; 6] = ["e1", "e2", "e3", "e4", "e5", "e6"];
    const Q_NAMES: [&str; 7] = [
        "joint 1", "joint 2", "joint 3", "joint 4", "joint 5", "joint 6", "joint 7",
    ];
    panel(
        &top,
        fig,
        t_end,
        "task error e = s - s*",
        "e",
        &E_NAMES,
        |i, k| fig.e[i][k],
        true,
    )?;
    panel(
        &bottom,
        fig,
        t_end,
        "joint velocities q_dot",
        "dq/dt [rad/s]",
        &Q_NAMES,
        |i, k| fig.q_dot[i][k],
        false,
    )?;
    root.present().map_err(|e| e.to_string())
}

#[allow(clippy::too_many_arguments)]
fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    fig: &Figure3,
    t_end: f64,
    title: &str,
    y_label: &str,
    names: &[&str],
    value: impl Fn(usize, usize) -> f64,
    labels: bool,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let n = fig.t.len();
    let (lo, hi) = range(
        (0..n)
            .flat_map(|i| (0..names.len()).map(move |k| (i, k)))
            .map(|(i, k)| value(i, k)),
    );
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .margin_right(LEGEND_STRIP_PX)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_end, lo..hi)
        .map_err(err)?;
    for b in &fig.bands {
        let rect = Rectangle::new(
            [(b.start_s, lo), (b.end_s, hi)],
            band_color(b.mode).filled(),
        );
        chart.draw_series(std::iter::once(rect)).map_err(err)?;
    }
    // Each band's label centred on it, only where it fits inside the band.
    let px_per_s = chart.plotting_area().dim_in_pixel().0 as f64 / t_end;
    let style = ("sans-serif", 16)
        .into_font()
        .color(&BLACK)
        .pos(Pos::new(HPos::Center, VPos::Top));
    for b in fig.bands.iter().filter(|_| labels) {
        let label = Figure3::label(b);
        let (text_px, _) = area.estimate_text_size(&label, &style).map_err(err)?;
        if (b.end_s - b.start_s) * px_per_s < text_px as f64 + 4.0 {
            continue;
        }
        let at = ((b.start_s + b.end_s) / 2.0, hi - (hi - lo) * 0.02);
        let style = style.clone();
        chart
            .draw_series(std::iter::once(Text::new(label, at, style)))
            .map_err(err)?;
    }
    // The grid over the bands, the curves over both.
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc(y_label)
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(err)?;
    let touch_y = hi - (hi - lo) * 0.06;
    draw_marks(
        &mut chart,
        &fig.marks,
        fig.t0_ns,
        (lo, hi),
        |_| touch_y,
        labels,
    )?;
    // Decimate to about two points per pixel column; the shape survives, the file stays small.
    let step = (n / 4000).max(1);
    let mut legend = Vec::new();
    for (k, name) in names.iter().enumerate() {
        let color = Palette99::pick(k).to_rgba();
        let points = (0..n).step_by(step).map(|i| (fig.t[i], value(i, k)));
        chart
            .draw_series(LineSeries::new(points, color.stroke_width(2)))
            .map_err(err)?;
        legend.push((name.to_string(), Glyph::Line(color)));
    }
    if labels {
        let has = |is: fn(&MarkKind) -> bool| fig.marks.iter().any(|m| is(&m.kind));
        if has(|k| matches!(k, MarkKind::FaultHalt(_))) {
            legend.push((
                "fault halt".into(),
                Glyph::Line(RGBColor(200, 0, 0).to_rgba()),
            ));
        }
        if has(|k| matches!(k, MarkKind::Rearm)) {
            legend.push(("re-arm".into(), Glyph::Line(RGBColor(0, 150, 0).to_rgba())));
        }
        if has(|k| matches!(k, MarkKind::Touch(_))) {
            legend.push(("touch".into(), Glyph::Triangle));
        }
    }
    legend_strip(area, &legend).map_err(err)
}

/// Width of the strip right of each panel that holds its legend, so the legend covers no
/// curve, band label or marker [px].
const LEGEND_STRIP_PX: u32 = 110;

/// What a legend entry shows.
enum Glyph {
    Line(RGBAColor),
    Triangle,
}

/// The legend, top to bottom, in the strip right of the plotting area.
fn legend_strip<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    entries: &[(String, Glyph)],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let x = area.dim_in_pixel().0 as i32 - LEGEND_STRIP_PX as i32 + 8;
    for (i, (name, glyph)) in entries.iter().enumerate() {
        let y = 60 + 20 * i as i32;
        match glyph {
            Glyph::Line(color) => area.draw(&PathElement::new(
                vec![(x, y), (x + 20, y)],
                color.stroke_width(2),
            ))?,
            Glyph::Triangle => area.draw(&TriangleMarker::new((x + 10, y), 6, BLACK.filled()))?,
        }
        let font = ("sans-serif", 14).into_font().color(&BLACK);
        area.draw(&Text::new(name.clone(), (x + 26, y - 7), font))?;
    }
    Ok(())
}

/// The circle drawn around the holes [mm]: the accuracy goal every touch must meet.
const OFFSET_CIRCLE_MM: f64 = 0.5;

/// One group of touches in an offsets scatter: a legend name, a colour, and each touch's
/// label (empty for none) and tool tip minus hole centre, base x and z [mm].
pub struct OffsetSeries<'a> {
    /// Legend entry (empty: none).
    pub name: &'a str,
    /// Dot colour.
    pub color: RGBColor,
    /// The touches.
    pub touches: Vec<(String, [f64; 2])>,
}

/// Draws `series` as one square scatter of touch offsets into `path`, with the 0.5 mm goal
/// circle (`cell eval accuracy`).
pub fn plot_offsets(
    path: &Path,
    caption: &str,
    series: &[OffsetSeries<'_>],
    side: u32,
) -> Result<(), PlotError> {
    register_font();
    let draw = || {
        let root = BitMapBackend::new(path, (side, side)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        offsets_panel(&root, caption, series)?;
        root.present().map_err(|e| e.to_string())
    };
    draw().map_err(|reason| PlotError::Draw {
        path: path.into(),
        reason,
    })
}

fn offsets_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    caption: &str,
    series: &[OffsetSeries<'_>],
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let reach = series
        .iter()
        .flat_map(|s| s.touches.iter().flat_map(|(_, v)| v.map(f64::abs)))
        .fold(OFFSET_CIRCLE_MM * 2.0, f64::max)
        * 1.15;
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(50)
        .build_cartesian_2d(-reach..reach, -reach..reach)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("base x [mm]")
        .y_desc("base z [mm]")
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(err)?;
    let circle = (0..=72).map(|i| {
        let a = i as f64 * std::f64::consts::TAU / 72.0;
        (OFFSET_CIRCLE_MM * a.cos(), OFFSET_CIRCLE_MM * a.sin())
    });
    chart
        .draw_series(LineSeries::new(circle, BLACK.mix(0.5)))
        .map_err(err)?
        .label(format!("{OFFSET_CIRCLE_MM} mm"))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.mix(0.5)));
    for s in series {
        let color = s.color;
        let dots = s
            .touches
            .iter()
            .map(|(_, [dx, dz])| Circle::new((*dx, *dz), 5, color.filled()));
        let drawn = chart.draw_series(dots).map_err(err)?;
        if !s.name.is_empty() {
            drawn
                .label(s.name)
                .legend(move |(x, y)| Circle::new((x + 10, y), 5, color.filled()));
        }
        for (label, [dx, dz]) in s.touches.iter().filter(|(l, _)| !l.is_empty()) {
            let text = Text::new(
                label.clone(),
                (*dx + reach * 0.03, *dz + reach * 0.03),
                ("sans-serif", 14).into_font().color(&BLACK),
            );
            chart.draw_series([text]).map_err(err)?;
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.8))
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(err)
}

/// `cell plot`.
pub fn run(args: PlotArgs) -> anyhow::Result<i32> {
    let fig = plot_figure3_sized(&args.mcap, &args.out, args.width, args.height)?;
    if let Some(t) = &fig.truncated {
        eprintln!("cell plot: warning: {}: {t}", args.mcap.display());
    }
    let bands: Vec<String> = fig.bands.iter().map(Figure3::label).collect();
    let t = |m: &Mark| m.log_time_ns.saturating_sub(fig.t0_ns) as f64 * 1e-9;
    let marks: Vec<serde_json::Value> = fig
        .marks
        .iter()
        .map(|m| match &m.kind {
            MarkKind::FaultHalt(reason) => serde_json::json!({"t_s": t(m), "fault_halt": reason}),
            MarkKind::Rearm => serde_json::json!({"t_s": t(m), "rearm": true}),
            MarkKind::Touch(hole) => serde_json::json!({"t_s": t(m), "touch_true_hole": hole}),
        })
        .collect();
    println!(
        "{}",
        serde_json::json!({"event": "plot_written", "file": args.out.display().to_string(),
            "statuses": fig.t.len(), "seconds": fig.t.last().copied().unwrap_or(0.0), "bands": bands,
            "offsets_mm": fig.offsets_mm, "marks": marks,
            "truncated_at_byte": fig.truncated.as_ref().map(|t| t.offset)})
    );
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;

    #[test]
    fn a_touch_is_a_hole_turning_tightened_and_its_offset_is_tip_minus_hole() {
        use shared_types::samples::HoleState;
        let mut w = WorldTruth::zeroed();
        w.hole_count = 2;
        w.holes[0].position = [0.40, -0.60, 0.70];
        w.holes[1].id = 1;
        w.holes[1].position = [0.44, -0.60, 0.70];
        w.tool_tip = [0.4003, -0.58, 0.6996];
        let mut seq = vec![(0, w)];
        w.holes[1].state = HoleState::Inserted as u32;
        seq.push((1, w));
        w.holes[1].state = HoleState::Tightened as u32;
        w.tool_tip = [0.4401, -0.58, 0.7002];
        seq.push((2, w));
        seq.push((3, w)); // still tightened: no second touch
        let offsets = touch_offsets_mm(&seq);
        assert_eq!(offsets.len(), 1, "{offsets:?}");
        let (ns, hole, [dx, dz]) = offsets[0];
        assert_eq!((ns, hole), (2, 1));
        assert!(
            (dx - 0.1).abs() < 1e-9 && (dz - 0.2).abs() < 1e-9,
            "{dx} {dz}"
        );
    }

    fn status(mode: Mode, hole: i32) -> ControllerStatus {
        let mut s = ControllerStatus::zeroed();
        s.mode = mode as u32;
        s.target_hole = hole;
        s
    }

    #[test]
    fn bands_follow_mode_and_target_and_skip_halt() {
        let seq = [
            (Mode::Halt, -1),
            (Mode::HandApproach, -1),
            (Mode::HandApproach, -1),
            (Mode::ScrewApproach, 0),
            (Mode::CollaborativeTightening, 0),
            (Mode::ScrewApproach, 1),
            (Mode::ScrewApproach, 1),
        ];
        let fig = Figure3::from_statuses(
            seq.iter()
                .enumerate()
                .map(|(i, &(m, h))| (1_000_000_000 + i as u64 * 500_000_000, status(m, h))),
        );
        let labels: Vec<String> = fig.bands.iter().map(Figure3::label).collect();
        assert_eq!(labels, ["HA", "SA hole 0", "CT hole 0", "SA hole 1"]);
        // A touch during CT takes the band's name; one outside any band, the true hole's.
        assert_eq!(fig.touch_name(1_000_000_000 + 1_800_000_000, 7), "hole 0");
        assert_eq!(
            fig.touch_name(1_000_000_000 + 200_000_000, 7),
            "true hole 7"
        );
        assert_eq!((fig.bands[0].start_s, fig.bands[0].end_s), (0.5, 1.5));
        assert_eq!(fig.bands[3].end_s, 3.0);
        assert_eq!(fig.t.len(), seq.len());
    }
}
