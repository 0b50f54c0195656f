//! Drawing one [`Snapshot`] with ratatui: the stream table, the controller, the screw table
//! and the processes. Pure: the tests draw on ratatui's `TestBackend`.

use super::model::*;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Modifier, Style, Stylize};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Cell, Paragraph, Row, Table};
use ratatui::Frame;

/// The smallest terminal the layout fits.
pub const MIN_WIDTH: u16 = 112;
/// See [`MIN_WIDTH`].
pub const MIN_HEIGHT: u16 = 36;

/// What the keys changed.
#[derive(Debug, Clone, Default)]
pub struct UiState {
    /// `p`: the display holds its last snapshot.
    pub paused: bool,
    /// `r` was pressed: the latch to clear and the inputs that are unhealthy, until `y`/`n`.
    pub confirm_rearm: Option<(String, Vec<String>)>,
    /// The last key's outcome.
    pub message: Option<String>,
    /// `--allow-rearm` was given.
    pub allow_rearm: bool,
}

/// Draws the whole screen.
pub fn draw(frame: &mut Frame, snap: &Snapshot, ui: &UiState) {
    let area = frame.area();
    if area.width < MIN_WIDTH || area.height < MIN_HEIGHT {
        let text = format!(
            "terminal too small: {}x{}; cell top needs at least {MIN_WIDTH}x{MIN_HEIGHT} (q quits)",
            area.width, area.height
        );
        frame.render_widget(Paragraph::new(text).red(), area);
        return;
    }
    let [header, streams, middle, bottom, footer] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(snap.streams.len().max(1) as u16 + 3),
        Constraint::Length(10),
        Constraint::Min(6),
        Constraint::Length(2),
    ])
    .areas(area);
    frame.render_widget(header_line(snap, ui), header);
    frame.render_widget(footer_lines(ui), footer);
    if snap.waiting {
        let text = vec![
            Line::from("waiting for the cell").bold().yellow(),
            Line::from(format!(
                "no iceoryx2 node runs under prefix '{}' in root '{}'; cell top picks the cell up when it starts",
                snap.iox_prefix, snap.iox_root
            )),
        ];
        frame.render_widget(
            Paragraph::new(text).block(Block::bordered()),
            streams.union(middle),
        );
        return;
    }
    frame.render_widget(stream_table(snap), streams);
    let [controller, supervisor] =
        Layout::horizontal([Constraint::Percentage(60), Constraint::Percentage(40)]).areas(middle);
    draw_controller(frame, snap, controller);
    draw_supervisor(frame, snap, supervisor);
    let [screws, processes] =
        Layout::horizontal([Constraint::Percentage(55), Constraint::Percentage(45)]).areas(bottom);
    draw_screws(frame, snap, screws);
    frame.render_widget(process_table(snap), processes);
}

/// The screen as text, [`MIN_WIDTH`] wide and as tall as the layout needs: `--once`'s output.
pub fn as_text(snap: &Snapshot, ui: &UiState) -> std::io::Result<String> {
    let height = MIN_HEIGHT.max(snap.streams.len() as u16 + snap.processes.len() as u16 + 25);
    let mut terminal =
        ratatui::Terminal::new(ratatui::backend::TestBackend::new(MIN_WIDTH, height))?;
    terminal.draw(|f| draw(f, snap, ui))?;
    let buffer = terminal.backend().buffer();
    let lines: Vec<String> = buffer
        .content()
        .chunks(buffer.area.width as usize)
        .map(|row| {
            row.iter()
                .map(|c| c.symbol())
                .collect::<String>()
                .trim_end()
                .to_string()
        })
        .collect();
    Ok(lines.join("\n"))
}

fn header_line(snap: &Snapshot, ui: &UiState) -> Paragraph<'static> {
    let clock = match (snap.clock.kind, snap.clock.stopped) {
        ("none", _) => "clock: -".to_string(),
        ("sim", true) => format!(
            "clock: simulated, stopped at {:.3} s (world_sim is gone)",
            snap.clock.now_s
        ),
        ("sim", false) => format!("clock: simulated, t = {:.3} s", snap.clock.now_s),
        (_, _) => format!("clock: real time, t = {:.3} s", snap.clock.now_s),
    };
    let mut spans = vec![
        Span::from(" robotcell top ").bold().reversed(),
        Span::from(format!(
            "  prefix {}  root {}  {clock}",
            snap.iox_prefix, snap.iox_root
        )),
    ];
    if ui.paused {
        spans.push(Span::from("  PAUSED").bold().yellow());
    }
    Paragraph::new(Line::from(spans))
}

fn footer_lines(ui: &UiState) -> Paragraph<'static> {
    let keys = match ui.allow_rearm {
        true => "q quit   p pause   r re-arm",
        false => "q quit   p pause   (r re-arm is off: --allow-rearm)",
    };
    let second = match (&ui.confirm_rearm, &ui.message) {
        (Some((latch, unhealthy)), _) => {
            let inputs = match unhealthy.is_empty() {
                true => "every input is healthy".to_string(),
                false => format!("unhealthy: {}", unhealthy.join("; ")),
            };
            Line::from(format!(
                "re-arm, clearing {latch}? {inputs}; the controller refuses while an input is unhealthy [y/n]"
            ))
            .bold()
            .yellow()
        }
        (None, Some(message)) => Line::from(message.clone()),
        (None, None) => Line::from(""),
    };
    Paragraph::new(vec![Line::from(keys).dim(), second])
}

fn level_style(level: AgeLevel) -> Style {
    match level {
        AgeLevel::Fresh => Style::new().green(),
        AgeLevel::Warn => Style::new().yellow(),
        AgeLevel::Over => Style::new().red().add_modifier(Modifier::BOLD),
        AgeLevel::Unjudged => Style::new(),
    }
}

fn opt(value: Option<f64>, decimals: usize) -> String {
    value.map_or("-".to_string(), |v| format!("{v:.decimals$}"))
}

fn stream_table(snap: &Snapshot) -> Table<'static> {
    let rows = snap.streams.iter().map(|s| {
        let alive = match s.publisher_alive {
            Some(true) => Cell::from("alive").green(),
            Some(false) => Cell::from("DEAD").red().bold(),
            None => Cell::from("-"),
        };
        let rate_style = match s.rate_hz {
            Some(r)
                if s.publisher_alive.is_some()
                    && (r - s.table_rate_hz).abs() > 0.2 * s.table_rate_hz =>
            {
                Style::new().yellow()
            }
            _ => Style::new(),
        };
        let age = match s.no_sample {
            true => format!(">{:.0}", s.age_ms),
            false => format!("{:.1}", s.age_ms),
        };
        Row::new(vec![
            Cell::from(s.name),
            Cell::from(s.publisher),
            alive,
            Cell::from(format!("{:>7} / {:<6}", opt(s.rate_hz, 1), s.table_rate_hz))
                .style(rate_style),
            Cell::from(age).style(level_style(s.level)),
            Cell::from(opt(s.budget_ms, 0)),
            Cell::from(opt(s.data_age_ms, 1)),
            Cell::from(s.invalid.to_string()),
            Cell::from(s.out_of_order.to_string()),
            Cell::from(s.publisher_changes.to_string()),
            Cell::from(s.publisher_restarts.to_string()),
        ])
    });
    let header = Row::new([
        "stream",
        "publisher",
        "pub",
        "rate Hz / table",
        "age ms",
        "budget",
        "data age",
        "inval",
        "order",
        "2nd",
        "restart",
    ])
    .bold();
    Table::new(
        rows,
        [
            Constraint::Length(17),
            Constraint::Length(13),
            Constraint::Length(6),
            Constraint::Length(17),
            Constraint::Length(10),
            Constraint::Length(7),
            Constraint::Length(9),
            Constraint::Length(6),
            Constraint::Length(6),
            Constraint::Length(4),
            Constraint::Length(7),
        ],
    )
    .header(header)
    .block(
        Block::bordered()
            .title(" streams (age on the cell's clock; green < budget/2 < yellow < budget < red) "),
    )
}

/// One block character per histogram bucket, by log count.
fn histogram_bars(histogram: &[u32]) -> String {
    const BARS: [char; 8] = ['▁', '▂', '▃', '▄', '▅', '▆', '▇', '█'];
    let top = histogram.iter().copied().max().unwrap_or(0).max(1) as f64;
    histogram
        .iter()
        .map(|&c| match c {
            0 => "    ".to_string(),
            c => {
                let level = ((c as f64).ln_1p() / top.ln_1p() * 7.0).round() as usize;
                format!("{0}{0}{0} ", BARS[level.min(7)])
            }
        })
        .collect()
}

/// The lower edge of each bucket [us, or ms with an `m`], four characters wide.
fn histogram_labels(buckets: usize) -> String {
    (0..buckets)
        .map(|i| {
            let us = 1u64 << i;
            let label = match us {
                us if us < 1000 => us.to_string(),
                us => format!("{}m", us / 1000),
            };
            format!("{label:<4}")
        })
        .collect()
}

/// The control thread's scheduling, locked memory and CPUs, green; where the kernel refused a
/// step, yellow, with a second line naming each refusal (`--json` carries the remedies).
fn realtime_lines(rt: &RealtimeView) -> Vec<Line<'static>> {
    let memory = if rt.memory_locked {
        "locked"
    } else {
        "not locked"
    };
    let summary = format!(
        "real time: {} {}, memory {memory}, CPUs {}",
        rt.policy, rt.priority, rt.cpus
    );
    if rt.refused.is_empty() {
        return vec![Line::from(summary).green()];
    }
    let refused: Vec<String> = rt
        .refused
        .iter()
        .map(|r| format!("{} ({})", r.step, r.reason))
        .collect();
    vec![
        Line::from(summary).yellow(),
        Line::from(format!("refused: {}", refused.join(", "))).yellow(),
    ]
}

fn draw_controller(frame: &mut Frame, snap: &Snapshot, area: Rect) {
    let block = Block::bordered().title(" controller (controller/status) ");
    let Some(c) = &snap.controller else {
        frame.render_widget(
            Paragraph::new("no controller/status yet").block(block),
            area,
        );
        return;
    };
    let latch = match &c.halt_latched {
        Some(reason) => Span::from(format!("FAULT HALT LATCHED: {reason}"))
            .red()
            .bold(),
        None => Span::from("no halt latched").green(),
    };
    let target = match c.target_hole {
        -1 => String::new(),
        hole => format!("  target {}", cell_runtime::log::hole_name(hole)),
    };
    let compute_style = match c.compute_p99_us {
        Some(p99) if p99 > c.period_us => Style::new().red(),
        Some(p99) if 2.0 * p99 > c.period_us => Style::new().yellow(),
        _ => Style::new(),
    };
    let mut lines = vec![
        Line::from(vec![
            Span::from(format!("mode {}", c.mode)).bold(),
            Span::from(format!("{target}   ")),
            latch,
        ]),
        Line::from(vec![
            Span::from(format!("ticks {}   overruns {}   ", c.ticks, c.overruns)),
            Span::styled(
                format!(
                    "compute p99 {} us / period {:.0} us",
                    opt(c.compute_p99_us, 1),
                    c.period_us
                ),
                compute_style,
            ),
        ]),
        Line::from(format!(
            "wake-up latency since start [us]: p99 < {:.0} us",
            c.wakeup_p99_us
        )),
        Line::from(histogram_bars(&c.wakeup_histogram)).cyan(),
        Line::from(histogram_labels(c.wakeup_histogram.len())).dim(),
        Line::from(format!(
            "re-arms refused {} (last refusal: {})",
            c.refused_rearms, c.last_refusal
        )),
    ];
    lines.extend(realtime_lines(&c.realtime));
    frame.render_widget(Paragraph::new(lines).block(block), area);
}

fn draw_supervisor(frame: &mut Frame, snap: &Snapshot, area: Rect) {
    let block = Block::bordered().title(" supervisor (supervisor/mode) ");
    let lines = match &snap.supervisor {
        None => vec![Line::from("no supervisor/mode yet")],
        Some(s) => vec![
            Line::from(format!("asks for {}", s.mode)).bold(),
            Line::from(format!("last transition: {}", s.reason)),
            Line::from(format!(
                "{} transitions, this mode for {:.1} s",
                s.transitions, s.mode_for_s
            )),
        ],
    };
    frame.render_widget(Paragraph::new(lines).block(block), area);
}

fn draw_screws(frame: &mut Frame, snap: &Snapshot, area: Rect) {
    let block = Block::bordered().title(" screws (vision/screws, frame B) ");
    let Some(view) = &snap.screws else {
        frame.render_widget(Paragraph::new("no vision/screws yet").block(block), area);
        return;
    };
    let [table_area, hand_area] =
        Layout::vertical([Constraint::Min(2), Constraint::Length(1)]).areas(block.inner(area));
    frame.render_widget(block, area);
    let rows = view.holes.iter().map(|h| {
        let style = match h.state.as_str() {
            "inserted" => Style::new().yellow(),
            "tightened" => Style::new().green(),
            "occluded" => Style::new().dim(),
            _ => Style::new(),
        };
        let [x, y, z] = h.position_m;
        let target = match view.target_hole == Some(h.id) {
            true => "<- target",
            false => "",
        };
        Row::new(vec![
            Cell::from(h.id.to_string()),
            Cell::from(h.state.clone()).style(style),
            Cell::from(format!("{x:+.4} {y:+.4} {z:+.4}")),
            Cell::from(target).bold(),
        ])
    });
    let table = Table::new(
        rows,
        [
            Constraint::Length(4),
            Constraint::Length(10),
            Constraint::Length(24),
            Constraint::Length(13),
        ],
    )
    .header(Row::new(["hole", "state", "x y z [m]", ""]).bold());
    frame.render_widget(table, table_area);
    let hand = match view.hand_m {
        Some([x, y, z]) => format!("hand (frame B): {x:+.3} {y:+.3} {z:+.3} m"),
        None => "hand: not seen".to_string(),
    };
    frame.render_widget(Paragraph::new(hand), hand_area);
}

fn process_table(snap: &Snapshot) -> Table<'static> {
    let rows = snap.processes.iter().map(|p| {
        let alive = match p.alive {
            true => Cell::from("alive").green(),
            false => Cell::from("DEAD").red().bold(),
        };
        Row::new(vec![
            Cell::from(p.name.clone()),
            Cell::from(p.pid.to_string()),
            alive,
            Cell::from(p.restarts_seen.to_string()),
        ])
    });
    Table::new(
        rows,
        [
            Constraint::Length(18),
            Constraint::Length(8),
            Constraint::Length(6),
            Constraint::Length(13),
        ],
    )
    .header(Row::new(["node", "pid", "state", "restarts seen"]).bold())
    .block(Block::bordered().title(" processes (iceoryx2 nodes) "))
}

#[cfg(test)]
mod tests {
    use super::super::model::tests::row;
    use super::*;
    use ratatui::backend::TestBackend;
    use ratatui::style::Color;
    use ratatui::Terminal;

    fn healthy() -> Snapshot {
        let mut snap = Snapshot::waiting("/tmp/rc/iox/", "rc_");
        snap.waiting = false;
        snap.clock = ClockView {
            kind: "sim",
            now_s: 12.5,
            stopped: false,
        };
        snap.streams = shared_types::streams::STREAMS
            .iter()
            .map(|s| row(s.name, s.publisher, s.rate_hz))
            .collect();
        snap.streams[7].publisher_alive = None;
        snap.controller = Some(ControllerView {
            mode: "HA".into(),
            halt_latched: None,
            target_hole: -1,
            ticks: 12_345,
            overruns: 0,
            wakeup_histogram: vec![0, 3, 900, 40, 2, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
            wakeup_p99_us: 16.0,
            compute_p99_us: Some(45.0),
            period_us: 1000.0,
            refused_rearms: 0,
            last_refusal: "None".into(),
            realtime: RealtimeView::of(&shared_types::samples::RtReport {
                policy: shared_types::samples::RtReport::SCHED_FIFO,
                priority: 50,
                memory_locked: 1,
                cpus: 0b10,
                ..Default::default()
            }),
        });
        snap.supervisor = Some(SupervisorView {
            mode: "HA".into(),
            reason: "HandSeen".into(),
            transitions: 3,
            mode_for_s: 2.5,
        });
        snap.screws = Some(ScrewView {
            holes: vec![
                HoleRow {
                    id: 0,
                    state: "tightened".into(),
                    position_m: [0.45, 0.6, 0.7],
                },
                HoleRow {
                    id: 4,
                    state: "inserted".into(),
                    position_m: [0.5, 0.6, 0.7],
                },
            ],
            target_hole: Some(4),
            hand_m: Some([0.4, 0.55, 0.72]),
        });
        snap.processes = vec![ProcessRow {
            name: "camera".into(),
            pid: 4242,
            alive: true,
            restarts_seen: 0,
        }];
        snap
    }

    fn render(snap: &Snapshot, ui: &UiState, width: u16, height: u16) -> Terminal<TestBackend> {
        let mut terminal = Terminal::new(TestBackend::new(width, height)).unwrap();
        terminal.draw(|f| draw(f, snap, ui)).unwrap();
        terminal
    }

    fn lines(terminal: &Terminal<TestBackend>) -> Vec<String> {
        let buffer = terminal.backend().buffer();
        let width = buffer.area.width as usize;
        buffer
            .content()
            .chunks(width)
            .map(|row| row.iter().map(|c| c.symbol()).collect())
            .collect()
    }

    fn line_with<'a>(screen: &'a [String], text: &str) -> &'a str {
        screen
            .iter()
            .find(|l| l.contains(text))
            .unwrap_or_else(|| panic!("no line with {text:?} in\n{}", screen.join("\n")))
    }

    /// The foreground colour where `text` starts on the first line that holds it.
    fn colour_of(terminal: &Terminal<TestBackend>, text: &str) -> Color {
        let screen = lines(terminal);
        let (y, line) = screen
            .iter()
            .enumerate()
            .find(|(_, l)| l.contains(text))
            .unwrap_or_else(|| panic!("no {text:?}"));
        let x = line[..line.find(text).unwrap()].chars().count();
        terminal.backend().buffer()[(x as u16, y as u16)].fg
    }

    #[test]
    fn a_healthy_cell_shows_every_stream_the_mode_and_the_screws() {
        let snap = healthy();
        let t = render(&snap, &UiState::default(), MIN_WIDTH, MIN_HEIGHT);
        let screen = lines(&t);
        for s in shared_types::streams::STREAMS {
            assert!(
                line_with(&screen, s.name).contains(s.publisher),
                "{}",
                s.name
            );
        }
        assert!(line_with(&screen, "robot/state").contains("1000.0 / 1000"));
        assert!(line_with(&screen, "clock: simulated").contains("t = 12.500 s"));
        assert!(line_with(&screen, "mode HA").contains("no halt latched"));
        assert!(line_with(&screen, "last transition").contains("HandSeen"));
        assert!(line_with(&screen, "compute p99").contains("45.0 us / period 1000 us"));
        assert!(line_with(&screen, "<- target").contains("inserted"));
        assert!(line_with(&screen, "hand (frame B)").contains("+0.400 +0.550 +0.720"));
        assert!(line_with(&screen, "4242").contains("camera"));
        assert!(!screen
            .iter()
            .any(|l| l.contains("DEAD") || l.contains("LATCHED")));
        assert_eq!(colour_of(&t, "no halt latched"), Color::Green);
        assert!(line_with(&screen, "r re-arm is off").contains("--allow-rearm"));
        assert!(line_with(&screen, "real time:").contains("SCHED_FIFO 50, memory locked, CPUs 1"));
        assert!(!screen.iter().any(|l| l.contains("refused: ")));
        assert_eq!(colour_of(&t, "real time:"), Color::Green);
    }

    #[test]
    fn a_refused_real_time_set_up_is_named_in_yellow() {
        let mut snap = healthy();
        snap.controller.as_mut().unwrap().realtime =
            RealtimeView::of(&shared_types::samples::RtReport {
                fifo_refusal: shared_types::samples::RtRefusal::NoGroupBudget as u32,
                cpus: 0b11,
                ..Default::default()
            });
        let t = render(&snap, &UiState::default(), MIN_WIDTH, MIN_HEIGHT);
        let screen = lines(&t);
        let summary = line_with(&screen, "real time:");
        assert!(
            summary.contains("SCHED_OTHER 0, memory not locked, CPUs 0-1"),
            "{summary}"
        );
        let refused = line_with(&screen, "refused: SCHED_FIFO");
        assert!(refused.contains("SCHED_FIFO (NoGroupBudget)"), "{refused}");
        assert_eq!(colour_of(&t, "real time:"), Color::Yellow);
    }

    #[test]
    fn a_latched_cell_shows_the_reason_in_red_and_the_rearm_prompt_names_the_bad_inputs() {
        let mut snap = healthy();
        let c = snap.controller.as_mut().unwrap();
        c.halt_latched = Some("VisionStale".into());
        c.mode = "Halt".into();
        snap.supervisor.as_mut().unwrap().mode = "SA".into();
        let vision = snap
            .streams
            .iter_mut()
            .find(|s| s.name == "vision/screws")
            .unwrap();
        vision.age_ms = 640.0;
        vision.level = AgeLevel::Over;
        let ui = UiState {
            allow_rearm: true,
            confirm_rearm: Some(("VisionStale".into(), snap.unhealthy_inputs())),
            ..UiState::default()
        };
        let t = render(&snap, &ui, 160, 40);
        let screen = lines(&t);
        assert!(line_with(&screen, "mode Halt").contains("FAULT HALT LATCHED: VisionStale"));
        assert_eq!(colour_of(&t, "FAULT HALT LATCHED"), Color::Red);
        assert!(line_with(&screen, "vision/screws").contains("640.0"));
        assert_eq!(colour_of(&t, "640.0"), Color::Red);
        let prompt = line_with(&screen, "re-arm, clearing VisionStale?");
        assert!(
            prompt.contains("unhealthy: vision/screws: 640 ms old (budget 200 ms)"),
            "{prompt}"
        );
    }

    #[test]
    fn a_dead_publisher_shows_dead_and_its_stream_silent() {
        let mut snap = healthy();
        let camera = snap
            .streams
            .iter_mut()
            .find(|s| s.name == "camera/image")
            .unwrap();
        camera.publisher_alive = Some(false);
        camera.rate_hz = Some(0.0);
        let vision = snap
            .streams
            .iter_mut()
            .find(|s| s.name == "vision/screws")
            .unwrap();
        vision.age_ms = 130.0;
        vision.level = AgeLevel::Warn;
        snap.processes[0].alive = false;
        let t = render(&snap, &UiState::default(), MIN_WIDTH, MIN_HEIGHT);
        let screen = lines(&t);
        let camera_row = line_with(&screen, "camera/image");
        assert!(
            camera_row.contains("DEAD") && camera_row.contains("0.0 / 30"),
            "{camera_row}"
        );
        assert_eq!(colour_of(&t, "DEAD"), Color::Red);
        assert_eq!(colour_of(&t, "130.0"), Color::Yellow);
        assert!(line_with(&screen, "4242").contains("DEAD"));
    }

    #[test]
    fn waiting_and_too_small_say_so_instead_of_drawing_the_cell() {
        let t = render(
            &Snapshot::waiting("/tmp/x/", "nobody_"),
            &UiState::default(),
            MIN_WIDTH,
            MIN_HEIGHT,
        );
        let screen = lines(&t);
        line_with(&screen, "waiting for the cell");
        assert!(line_with(&screen, "no iceoryx2 node").contains("'nobody_'"));
        let t = render(&healthy(), &UiState::default(), 60, 20);
        let screen = lines(&t);
        assert!(line_with(&screen, "terminal too small").contains("60x20"));
        assert!(screen
            .join("")
            .contains(&format!("{MIN_WIDTH}x{MIN_HEIGHT}")));
    }

    #[test]
    fn the_histogram_row_has_one_bar_per_bucket_under_its_label() {
        let bars = histogram_bars(&[0, 1, 1000, 0]);
        assert_eq!(bars.chars().count(), 16);
        assert!(bars.starts_with("    ") && bars.contains("███"));
        assert_eq!(
            histogram_labels(12),
            "1   2   4   8   16  32  64  128 256 512 1m  2m  "
        );
    }
}
