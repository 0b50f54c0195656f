//! The one log format of every cell process and tool: tracing events on stderr, each line
//! naming its time on the cell's clock and the process that wrote it, as text for people or
//! as one JSON object a line for machines (`--log-format json`).
//!
//! Text: `sim    5.590 s supervisor  INFO mode HA -> SA ...` on simulated time (seconds since
//! the simulated clock's start; a recording stamps the same instant
//! [`crate::sim_clock::EPOCH_NS`] later), `2026-12-22T13:08:02.777Z mono 12014.598 s ...` on
//! real time (UTC wall time, then CLOCK_MONOTONIC, the clock of every sample stamp). Colour
//! only on a terminal, and never when `NO_COLOR` is set.

use std::fmt::Write as _;
use std::io::IsTerminal;
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::registry::LookupSpan;

/// How log lines look.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// One line of text a person reads.
    #[default]
    Text,
    /// One JSON object a line.
    Json,
}

/// The environment variable that carries `--log-format` to the processes a launcher starts.
pub const LOG_FORMAT_ENV: &str = "ROBOTCELL_LOG_FORMAT";

/// The `--log-format` argument of every process and of `cell`.
#[derive(Debug, Clone, clap::Args)]
pub struct LogArgs {
    /// How log lines look: `text` for people, `json` for machines (one object a line).
    #[arg(
        long = "log-format",
        id = LOG_FORMAT_ARG,
        env = LOG_FORMAT_ENV,
        value_enum,
        default_value_t = LogFormat::Text,
        value_name = "FORMAT"
    )]
    pub log_format: LogFormat,
}

/// The clap id of `--log-format`, for reading it from any command's matches.
pub const LOG_FORMAT_ARG: &str = "log_format";

impl LogFormat {
    /// The format asked for in `matches` or the subcommand's that has `--log-format`.
    pub fn of(matches: &clap::ArgMatches) -> LogFormat {
        let here = matches
            .try_get_one::<LogFormat>(LOG_FORMAT_ARG)
            .ok()
            .flatten();
        match (here, matches.subcommand()) {
            (Some(format), _) => *format,
            (None, Some((_, sub))) => LogFormat::of(sub),
            (None, None) => LogFormat::default(),
        }
    }

    /// The name `--log-format` takes.
    pub fn name(self) -> &'static str {
        match self {
            LogFormat::Text => "text",
            LogFormat::Json => "json",
        }
    }
}

/// Colour on stderr: only on a terminal, and not when `NO_COLOR` is set (no-color.org).
pub fn stderr_color() -> bool {
    let no_color = std::env::var_os("NO_COLOR").is_some_and(|v| !v.is_empty());
    std::io::stderr().is_terminal() && !no_color
}

static FORMAT: std::sync::OnceLock<LogFormat> = std::sync::OnceLock::new();

/// The format this process logs in, which the processes it starts log in too.
pub fn format() -> LogFormat {
    FORMAT.get().copied().unwrap_or_default()
}

/// Logs through `writer` (`RUST_LOG`, default `info`) in `format`, each line naming `process`.
pub fn init<W>(process: &str, format: LogFormat, writer: W)
where
    W: for<'w> tracing_subscriber::fmt::MakeWriter<'w> + Send + Sync + 'static,
{
    let _ = FORMAT.set(format);
    let filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
    let line = CellLine {
        // The names the launcher and the config give: world_sim, screw_vision.
        process: process.trim_start_matches("cell-").replace('-', "_"),
        format,
    };
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(format == LogFormat::Text && stderr_color())
        .event_format(line)
        .with_writer(writer)
        .init();
}

/// The time of a line on the cell's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LineTime {
    /// Seconds since the simulated clock's start.
    Sim(f64),
    /// Wall time and CLOCK_MONOTONIC seconds.
    Realtime {
        /// UTC wall time.
        wall: std::time::SystemTime,
        /// CLOCK_MONOTONIC [s].
        mono_s: f64,
    },
}

impl LineTime {
    /// Now, on the clock this process runs on.
    pub fn now() -> LineTime {
        match crate::clock::simulated() {
            Some(sim) => {
                let ns = sim.now_ns().saturating_sub(crate::sim_clock::EPOCH_NS);
                LineTime::Sim(ns as f64 * 1e-9)
            }
            None => LineTime::Realtime {
                wall: std::time::SystemTime::now(),
                mono_s: crate::clock::monotonic_ns() as f64 * 1e-9,
            },
        }
    }
}

impl std::fmt::Display for LineTime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LineTime::Sim(s) => write!(f, "sim {s:8.3} s"),
            LineTime::Realtime { wall, mono_s } => write!(
                f,
                "{} mono {mono_s:.3} s",
                humantime::format_rfc3339_millis(*wall)
            ),
        }
    }
}

/// The event formatter of [`init`].
struct CellLine {
    process: String,
    format: LogFormat,
}

impl<S, N> FormatEvent<S, N> for CellLine
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        _ctx: &FmtContext<'_, S, N>,
        mut writer: Writer<'_>,
        event: &Event<'_>,
    ) -> std::fmt::Result {
        let mut fields = Fields::default();
        event.record(&mut fields);
        let meta = event.metadata();
        let time = LineTime::now();
        let line = match self.format {
            LogFormat::Text => text_line(
                time,
                &self.process,
                *meta.level(),
                &fields,
                writer.has_ansi_escapes(),
            ),
            LogFormat::Json => json_line(time, &self.process, *meta.level(), meta.target(), fields),
        };
        writeln!(writer, "{line}")
    }
}

/// An event's message and its other fields, in order.
#[derive(Debug, Default)]
pub struct Fields {
    /// The message.
    pub message: String,
    /// The other fields, by name.
    pub rest: Vec<(&'static str, serde_json::Value)>,
}

impl Visit for Fields {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        let text = format!("{value:?}");
        match field.name() {
            "message" => self.message = text,
            name => self.rest.push((name, text.into())),
        }
    }
    fn record_str(&mut self, field: &Field, value: &str) {
        match field.name() {
            "message" => self.message = value.to_string(),
            name => self.rest.push((name, value.into())),
        }
    }
    fn record_f64(&mut self, field: &Field, value: f64) {
        self.rest.push((field.name(), value.into()));
    }
    fn record_i64(&mut self, field: &Field, value: i64) {
        self.rest.push((field.name(), value.into()));
    }
    fn record_u64(&mut self, field: &Field, value: u64) {
        self.rest.push((field.name(), value.into()));
    }
    fn record_bool(&mut self, field: &Field, value: bool) {
        self.rest.push((field.name(), value.into()));
    }
}

/// Fields for machines that the message already says in words: the JSON lines keep them.
pub const MACHINE_ONLY: [&str; 3] = ["event", "vision_hole", "true_hole"];

/// `sim    5.590 s supervisor  INFO message key=value ...`.
pub fn text_line(
    time: LineTime,
    process: &str,
    level: Level,
    fields: &Fields,
    color: bool,
) -> String {
    let mut line = format!("{time} {process:<12} ");
    let level_text = format!("{level:>5}");
    match (color, level) {
        (true, Level::ERROR) => write!(line, "\x1b[31m{level_text}\x1b[0m"),
        (true, Level::WARN) => write!(line, "\x1b[33m{level_text}\x1b[0m"),
        _ => write!(line, "{level_text}"),
    }
    .ok();
    write!(line, " {}", fields.message).ok();
    let shown = fields
        .rest
        .iter()
        .filter(|(n, _)| !MACHINE_ONLY.contains(n));
    for (name, value) in shown {
        match value {
            serde_json::Value::String(s) => write!(line, " {name}={s}"),
            other => write!(line, " {name}={other}"),
        }
        .ok();
    }
    line
}

/// `{"clock":"sim","t_s":5.59,"process":"supervisor","level":"INFO","target":...,
/// "message":...,..fields}`; on real time also `"wall"` (RFC 3339, UTC).
pub fn json_line(
    time: LineTime,
    process: &str,
    level: Level,
    target: &str,
    fields: Fields,
) -> String {
    let mut object = serde_json::Map::new();
    match time {
        LineTime::Sim(s) => {
            object.insert("clock".into(), "sim".into());
            object.insert("t_s".into(), s.into());
        }
        LineTime::Realtime { wall, mono_s } => {
            object.insert("clock".into(), "mono".into());
            object.insert("t_s".into(), mono_s.into());
            let wall = humantime::format_rfc3339_micros(wall).to_string();
            object.insert("wall".into(), wall.into());
        }
    }
    object.insert("process".into(), process.into());
    object.insert("level".into(), level.as_str().into());
    object.insert("target".into(), target.into());
    object.insert("message".into(), fields.message.into());
    for (name, value) in fields.rest {
        object.insert(name.into(), value);
    }
    serde_json::Value::Object(object).to_string()
}

/// `n thing` or `n things`, for counts in log lines.
pub fn plural(n: usize, thing: &str) -> String {
    match n {
        1 => format!("1 {thing}"),
        _ => format!("{n} {thing}s"),
    }
}

/// The one name of a screw's hole wherever a person reads it: vision's hole id, `hole 2`.
pub fn hole_name(vision_hole: impl std::fmt::Display) -> String {
    format!("hole {vision_hole}")
}

/// A point in frame B as a person reads it: `(0.406, -0.600, 0.680) m`.
pub fn point_m(p: [f64; 3]) -> String {
    format!("({:.3}, {:.3}, {:.3}) m", p[0], p[1], p[2])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fields(message: &str, rest: &[(&'static str, serde_json::Value)]) -> Fields {
        Fields {
            message: message.into(),
            rest: rest.to_vec(),
        }
    }

    #[test]
    fn a_text_line_names_its_clock_and_process_once_and_has_no_escapes_without_colour() {
        let f = fields(
            "ready",
            &[
                ("event", "ready".into()),
                ("hole", 4.into()),
                ("source", "Sim".into()),
            ],
        );
        let line = text_line(LineTime::Sim(5.5), "world_sim", Level::INFO, &f, false);
        assert_eq!(
            line,
            "sim    5.500 s world_sim     INFO ready hole=4 source=Sim"
        );
        let warn = text_line(LineTime::Sim(5.5), "camera", Level::WARN, &f, true);
        assert!(warn.contains("\x1b[33m"), "{warn}");
        let plain = text_line(LineTime::Sim(5.5), "camera", Level::WARN, &f, false);
        assert!(!plain.contains('\x1b'), "{plain}");
    }

    #[test]
    fn counts_and_points_read_as_words_and_metres() {
        assert_eq!(plural(1, "place"), "1 place");
        assert_eq!(plural(0, "place"), "0 places");
        assert_eq!(plural(2, "halt"), "2 halts");
        assert_eq!(point_m([0.4056, -0.6, 0.68]), "(0.406, -0.600, 0.680) m");
    }

    #[test]
    fn a_real_time_line_gives_utc_wall_time_and_the_monotonic_clock() {
        let wall = std::time::UNIX_EPOCH + std::time::Duration::from_millis(1_800_000_000_123);
        let t = LineTime::Realtime { wall, mono_s: 12.5 };
        assert_eq!(t.to_string(), "2027-01-15T08:00:00.123Z mono 12.500 s");
    }

    #[test]
    fn a_json_line_is_one_object_with_the_clock_process_and_fields() {
        let f = fields("mode HA -> SA", &[("vision_hole", 2.into())]);
        let line = json_line(
            LineTime::Sim(5.59),
            "supervisor",
            Level::INFO,
            "cell_supervisor",
            f,
        );
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert_eq!(v["clock"], "sim");
        assert_eq!(v["t_s"], 5.59);
        assert_eq!(v["process"], "supervisor");
        assert_eq!(v["level"], "INFO");
        assert_eq!(v["message"], "mode HA -> SA");
        assert_eq!(v["vision_hole"], 2);
        assert!(!line.contains('\n'));
    }
}
