//! `cell tap`: a low-priority process that records every stream into MCAP.

use crate::blackbox::{BlackBox, BlackBoxSettings, DumpReport};
use crate::channels::{
    open_channels, record_bytes, AnyChannel, ChannelOpenError, QueuedSample, Sinks,
};
use crate::recorder::{write_options, FoxgloveSettings, RecordError, Recorder, StreamCounts};
use cell_runtime::clock::{monotonic_ns, Clock};
use cell_runtime::node::{CellNode, IpcSettings, NodeCreateError};
use shared_types::config::{CellConfig, JPEG_QUALITY};
use shared_types::samples::SampleHeader;
use shared_types::streams::{self, STREAMS};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Arguments of `cell tap`.
#[derive(Debug, Clone, clap::Args)]
#[command(after_help = "Examples:\n  cell tap --out run.mcap\n  \
cell tap --out perception.mcap --streams camera/image,kinect/skeleton --duration 30\n  \
cell tap --blackbox-only --blackbox /var/lib/robotcell/blackbox\n\n\
Camera frames are recorded as JPEG (foxglove.CompressedImage on /foxglove/camera, every frame, \
with the frame's header and joints), raw as well only with --raw-images. \
Stops and finishes the file on SIGINT/SIGTERM or after --duration; a chunk is finished every \
second, so a SIGKILL loses at most about a second. Counts go to the file's metadata \
(robotcell.tap.counts).")]
pub struct TapArgs {
    /// The MCAP file to write (replaced if it exists).
    #[arg(
        long,
        value_name = "FILE.mcap",
        required_unless_present = "blackbox_only"
    )]
    pub out: Option<PathBuf>,
    /// Keep a black box: the last `recorder.blackbox_before_s` of every stream in memory,
    /// written with the `blackbox_after_s` after it into DIR at every fault halt.
    #[arg(long, value_name = "DIR")]
    pub blackbox: Option<PathBuf>,
    /// Only the black box, no continuous recording (what a deployed cell runs).
    #[arg(long, requires = "blackbox")]
    pub blackbox_only: bool,
    /// Comma-separated stream names to record (default: every stream of the table).
    #[arg(long, value_delimiter = ',', value_name = "a,b")]
    pub streams: Option<Vec<String>>,
    /// Stop after this many seconds.
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Write chunks uncompressed instead of zstd.
    #[arg(long)]
    pub no_compression: bool,
    /// zstd level of the chunks (1 fastest .. 19).
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub zstd_level: u32,
    /// Write only the raw channels, no Foxglove ones (the camera frames are then raw).
    #[arg(long)]
    pub no_foxglove: bool,
    /// Also record every camera frame raw (786 KB each, about 1 GB a minute); by default
    /// the frames are kept only as JPEG on /foxglove/camera, which `cell replay` and `cell
    /// eval recording` decode.
    #[arg(long)]
    pub raw_images: bool,
    /// JPEG quality of the camera frames, 30..100 (default: cell.toml `recorder.jpeg_quality`).
    #[arg(long, value_name = "Q")]
    pub jpeg_quality: Option<u8>,
    /// Rate of the Foxglove transforms and joint states [Hz].
    #[arg(long, default_value_t = 50.0, value_name = "HZ")]
    pub transforms_hz: f64,
    /// Rate of the Foxglove controller channel (mode, latch, e, q_dot) [Hz]; every latch
    /// change is written whatever the rate.
    #[arg(long, default_value_t = 100.0, value_name = "HZ")]
    pub controller_hz: f64,
    /// Run under SCHED_IDLE instead of nice 10 SCHED_OTHER (drops more on a busy machine).
    #[arg(long)]
    pub idle: bool,
    /// Seconds between progress lines on stderr (0: none).
    #[arg(long, default_value_t = 5.0, value_name = "S")]
    pub progress_s: f64,
    #[allow(missing_docs)]
    #[command(flatten)]
    pub cell: cell_runtime::cli::CellArgs,
}

/// Why a tap could not run.
#[derive(Debug, thiserror::Error)]
pub enum TapError {
    /// A name given to --streams is not in the table.
    #[error("--streams: unknown stream {name:?}; the table has: {known}")]
    UnknownStream {
        /// The name given.
        name: String,
        /// The names the table has.
        known: String,
    },
    /// A number argument is out of range.
    #[error("{flag} must be a finite number {what}, got {value}")]
    BadNumber {
        /// The flag.
        flag: &'static str,
        /// The requirement.
        what: &'static str,
        /// The value given.
        value: f64,
    },
    /// The output file could not be created.
    #[error("cannot create {path}")]
    Create {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The node could not be created.
    #[error(transparent)]
    Node(#[from] NodeCreateError),
    /// A stream could not be tapped.
    #[error(transparent)]
    Channel(#[from] ChannelOpenError),
    /// Writing failed.
    #[error("{path}: recording failed")]
    Write {
        /// The file.
        path: PathBuf,
        /// What failed.
        source: RecordError,
    },
}

/// What a finished tap wrote.
#[derive(Debug)]
pub struct TapSummary {
    /// Counts per stream, in table order.
    pub counts: Vec<(&'static str, StreamCounts)>,
    /// How long it recorded [s].
    pub seconds: f64,
    /// The black-box files written (or failed), in order.
    pub blackbox: Vec<DumpReport>,
}

/// A tap's settings after checking.
#[derive(Debug, Clone)]
pub struct TapOptions {
    /// The continuous recording's MCAP file (None: black box only).
    pub out: Option<PathBuf>,
    /// The black box, if kept.
    pub blackbox: Option<BlackBoxSettings>,
    /// The streams to record (names from the table).
    pub streams: Vec<&'static str>,
    /// Stop after this long.
    pub duration: Option<Duration>,
    /// zstd level of the chunks, or None for uncompressed.
    pub zstd_level: Option<u32>,
    /// The Foxglove channels.
    pub foxglove: FoxgloveSettings,
    /// Time between polls of all streams.
    pub poll_period: Duration,
    /// Time between progress lines (None: quiet).
    pub progress: Option<Duration>,
}

/// Poll period: 5 ms drains a 1 kHz stream's 128-sample buffer long before it fills.
const POLL_PERIOD: Duration = Duration::from_millis(5);
/// Chunks are finished at least this often (the most a SIGKILL can lose).
pub const FLUSH_PERIOD_NS: u64 = 1_000_000_000;

fn positive(flag: &'static str, value: f64) -> Result<f64, TapError> {
    match value.is_finite() && value > 0.0 {
        true => Ok(value),
        false => Err(TapError::BadNumber {
            flag,
            what: "above 0",
            value,
        }),
    }
}

/// The JPEG quality: `--jpeg-quality`, else the config's (checked when it was loaded).
fn jpeg_quality(flag: Option<u8>, config: &CellConfig) -> Result<u8, TapError> {
    match flag {
        None => Ok(config.recorder.jpeg_quality),
        Some(q) if JPEG_QUALITY.contains(&q) => Ok(q),
        Some(q) => Err(TapError::BadNumber {
            flag: "--jpeg-quality",
            what: "from 30 to 100 (shared_types::config::JPEG_QUALITY)",
            value: q.into(),
        }),
    }
}

/// Checks `--streams` against the table.
pub fn select_streams(names: Option<&[String]>) -> Result<Vec<&'static str>, TapError> {
    let Some(names) = names else {
        return Ok(STREAMS.iter().map(|s| s.name).collect());
    };
    names
        .iter()
        .map(|n| {
            streams::find(n.trim())
                .map(|s| s.name)
                .ok_or_else(|| TapError::UnknownStream {
                    name: n.clone(),
                    known: STREAMS
                        .iter()
                        .map(|s| s.name)
                        .collect::<Vec<_>>()
                        .join(", "),
                })
        })
        .collect()
}

impl TapOptions {
    /// Checks the arguments and takes the calibration from the cell config.
    pub fn from_args(args: &TapArgs, config: &CellConfig) -> Result<TapOptions, TapError> {
        let duration = args
            .duration
            .map(|d| positive("--duration", d))
            .transpose()?;
        let cal = &config.calibration;
        let foxglove = FoxgloveSettings {
            enabled: !args.no_foxglove,
            e_t_tool: cal.tool_in_flange.to_pose(),
            e_t_c: cal.camera_in_flange.to_pose(),
            b_t_k: cal.kinect_in_base.to_pose(),
            transforms_hz: positive("--transforms-hz", args.transforms_hz)?,
            jpeg_quality: jpeg_quality(args.jpeg_quality, config)?,
            raw_images: args.raw_images,
            controller_hz: positive("--controller-hz", args.controller_hz)?,
        };
        let recorder = &config.recorder;
        Ok(TapOptions {
            out: (!args.blackbox_only).then(|| args.out.clone()).flatten(),
            blackbox: args.blackbox.as_ref().map(|dir| BlackBoxSettings {
                dir: dir.clone(),
                before_ns: (recorder.blackbox_before_s * 1e9) as u64,
                after_ns: (recorder.blackbox_after_s * 1e9) as u64,
                foxglove: foxglove.clone(),
                clock_name: "",
            }),
            streams: select_streams(args.streams.as_deref())?,
            duration: duration.map(Duration::from_secs_f64),
            zstd_level: match (args.no_compression, args.zstd_level) {
                (true, _) => None,
                (false, level @ 1..=19) => Some(level),
                (false, level) => {
                    return Err(TapError::BadNumber {
                        flag: "--zstd-level",
                        what: "from 1 to 19",
                        value: level.into(),
                    })
                }
            },
            foxglove,
            poll_period: POLL_PERIOD,
            progress: (args.progress_s > 0.0).then(|| Duration::from_secs_f64(args.progress_s)),
        })
    }
}

fn realtime_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

fn start_metadata(streams: &[&str], clock: &Clock) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("clock".into(), clock_name(clock).into());
    m.insert("clock_at_start_ns".into(), clock.now_ns().to_string());
    m.insert("log_time".into(), "sample header publish_time_ns".into());
    m.insert("publish_time".into(), "sample header source_time_ns".into());
    m.insert("monotonic_at_start_ns".into(), monotonic_ns().to_string());
    m.insert("realtime_at_start_ns".into(), realtime_ns().to_string());
    m.insert("streams".into(), streams.join(","));
    m
}

/// The tap's progress line every `--progress-s`: at INFO when a stream starts or drops samples
/// and at least once a minute, at DEBUG otherwise, so a journal stays quiet while all is well.
#[derive(Debug, Default)]
struct Progress {
    /// Received and dropped per channel at the last report.
    seen: Vec<(u64, u64)>,
    last_info_s: Option<f64>,
}

impl Progress {
    const HEARTBEAT_S: f64 = 60.0;

    fn report(&mut self, elapsed: f64, channels: &Channels) {
        let now: Vec<(u64, u64)> = channels
            .iter()
            .map(|c| (c.counts().received, c.counts().dropped()))
            .collect();
        let before = std::mem::replace(&mut self.seen, now.clone());
        let (mut started, mut dropping) = (Vec::new(), Vec::new());
        for (i, c) in channels.iter().enumerate() {
            let (received, dropped) = now[i];
            let (received_before, dropped_before) = before.get(i).copied().unwrap_or((0, 0));
            if received_before == 0 && received > 0 {
                started.push(c.spec().name);
            }
            if dropped > dropped_before {
                dropping.push(format!("{} +{}", c.spec().name, dropped - dropped_before));
            }
        }
        let received: u64 = now.iter().map(|n| n.0).sum();
        let dropped: u64 = now.iter().map(|n| n.1).sum();
        let live = now.iter().filter(|n| n.0 > 0).count();
        let mut line = format!(
            "{elapsed:.1} s: {received} samples from {live} of {} streams, {dropped} dropped",
            now.len()
        );
        // Names while they are few, so the line stays short however many streams there are.
        let few = |what: &str, items: &[String]| match items.len() {
            0 => String::new(),
            1..=3 => format!("; {what}: {}", items.join(", ")),
            n => format!("; {what}: {}", cell_runtime::log::plural(n, "stream")),
        };
        let started: Vec<String> = started.iter().map(|s| s.to_string()).collect();
        line += &few("new", &started);
        line += &few("dropping", &dropping);
        let heartbeat = self
            .last_info_s
            .is_none_or(|t| elapsed - t >= Self::HEARTBEAT_S);
        if !started.is_empty() || !dropping.is_empty() || heartbeat {
            self.last_info_s = Some(elapsed);
            tracing::info!("{line}");
        } else {
            tracing::debug!("{line}");
        }
    }
}

/// Records until `stop()` says so or the duration passes; `on_ready` runs once every stream
/// is subscribed. Polls and log times follow `clock`: on simulated time the tap is a
/// participant of the barrier, so it keeps every sample however fast the cell runs. The
/// caller decides the process priority (see [`run`]).
pub fn record(
    ipc: &IpcSettings,
    options: &TapOptions,
    clock: &mut Clock,
    stop: &dyn Fn() -> bool,
    on_ready: impl FnOnce(),
) -> Result<TapSummary, TapError> {
    let path = options.out.clone().unwrap_or_default();
    let werr = |source| TapError::Write {
        path: path.clone(),
        source,
    };
    let mut recorder = match &options.out {
        Some(out) => {
            let file = File::create(out).map_err(|source| TapError::Create {
                path: out.clone(),
                source,
            })?;
            let recorder = Recorder::new(
                BufWriter::with_capacity(1 << 20, file),
                write_options(options.zstd_level),
                options.foxglove.clone(),
                FLUSH_PERIOD_NS,
                start_metadata(&options.streams, clock),
            );
            Some(recorder.map_err(werr)?)
        }
        None => None,
    };
    let mut blackbox = match &options.blackbox {
        Some(settings) => Some(start_blackbox(settings, &options.streams, clock)?),
        None => None,
    };
    let node = CellNode::create("tap", ipc)?;
    let selected = |name: &str| options.streams.contains(&name);
    let mut channels = open_channels(&node, recorder.as_mut(), &selected)?;
    let writer = recorder.map(start_writer);
    on_ready();
    let start = clock.now_ns();
    let mut next_progress = options.progress.map(|p| start + p.as_nanos() as u64);
    let mut progress = Progress::default();
    let end = options.duration.map(|d| start + d.as_nanos() as u64);
    let mut dumps = Vec::new();
    let queue = writer.as_ref().map(|w| &w.queue);
    let mut stopped_by_writer = false;
    loop {
        let now = clock.now_ns();
        if poll_all(now, &mut channels, queue, &mut blackbox).is_err() {
            stopped_by_writer = true;
            break;
        }
        if let Some(b) = blackbox.as_mut() {
            dumps.extend(b.tick(now, false).into_iter().inspect(report_dump));
        }
        if let (Some(at), Some(p)) = (next_progress, options.progress) {
            if now >= at {
                progress.report((now - start) as f64 * 1e-9, &channels);
                next_progress = Some(at + p.as_nanos() as u64);
            }
        }
        if stop() || end.is_some_and(|e| now >= e) {
            break;
        }
        if clock.is_sim() {
            // Interrupted: look at stop() again; the owner gone: nothing more will come.
            let next = now + options.poll_period.as_nanos() as u64;
            if clock.sleep_until(next, true) == Err(cell_runtime::clock::ClockStop::OwnerGone) {
                break;
            }
        } else {
            std::thread::sleep(options.poll_period);
        }
    }
    // One last drain, so what arrived during the final sleep is kept.
    let now = clock.now_ns();
    if !stopped_by_writer {
        stopped_by_writer = poll_all(now, &mut channels, queue, &mut blackbox).is_err();
    }
    let counts: Vec<_> = channels
        .iter()
        .map(|c| (c.spec().name, c.counts()))
        .collect();
    if let Some(b) = blackbox {
        dumps.extend(b.finish(now).into_iter().inspect(report_dump));
    }
    if let Some(w) = writer {
        let recorder = w.join().map_err(werr)?;
        recorder.finish(&counts).map_err(werr)?;
    } else if stopped_by_writer {
        return Err(werr(RecordError::WriterGone));
    }
    Ok(TapSummary {
        counts,
        seconds: (now - start) as f64 * 1e-9,
        blackbox: dumps,
    })
}

type Channels = Vec<Box<dyn AnyChannel>>;
type FileRecorder = Recorder<BufWriter<File>>;

/// Samples queued to the writer thread at most: a few seconds of every stream, so that the
/// thread that drains the readers (which only copies) never waits for JPEG, zstd or the disk.
const QUEUE_SAMPLES: usize = 16_384;

/// The continuous recording's writer thread: JPEG, zstd and the disk, off the thread that
/// drains the readers. The tap runs at nice 10; a thread that both drained and encoded used
/// its whole share and, beside a CPU hog, came back to 128-sample buffers too late.
struct Writer {
    queue: std::sync::mpsc::SyncSender<QueuedSample>,
    handle: std::thread::JoinHandle<Result<FileRecorder, RecordError>>,
}

impl Writer {
    /// Waits for the queue to be written; returns the recorder to finish.
    fn join(self) -> Result<FileRecorder, RecordError> {
        drop(self.queue);
        self.handle.join().unwrap_or(Err(RecordError::WriterGone))
    }
}

fn start_writer(mut recorder: FileRecorder) -> Writer {
    let (queue, samples) = std::sync::mpsc::sync_channel::<QueuedSample>(QUEUE_SAMPLES);
    let handle = std::thread::spawn(move || {
        for s in samples {
            record_bytes(&mut recorder, s.spec, s.bytes())?;
            let t = bytemuck::pod_read_unaligned::<SampleHeader>(&s.bytes()[..HEADER_BYTES]);
            recorder.flush_if_due(t.publish_time_ns)?;
        }
        Ok(recorder)
    });
    Writer { queue, handle }
}

const HEADER_BYTES: usize = std::mem::size_of::<SampleHeader>();

fn poll_all(
    now: u64,
    channels: &mut Channels,
    recording: Option<&std::sync::mpsc::SyncSender<QueuedSample>>,
    blackbox: &mut Option<BlackBox>,
) -> Result<(), RecordError> {
    let mut sinks = Sinks {
        recording,
        blackbox: blackbox.as_mut(),
    };
    for c in channels.iter_mut() {
        c.poll(now, &mut sinks)?;
    }
    Ok(())
}

fn clock_name(clock: &Clock) -> &'static str {
    match clock.is_sim() {
        true => "simulated (world_sim's clock, ns)",
        false => "CLOCK_MONOTONIC",
    }
}

fn start_blackbox(
    settings: &BlackBoxSettings,
    streams: &[&'static str],
    clock: &Clock,
) -> Result<BlackBox, TapError> {
    let mut settings = settings.clone();
    settings.clock_name = clock_name(clock);
    let specs: Vec<_> = streams.iter().filter_map(|n| streams::find(n)).collect();
    let dir = settings.dir.clone();
    let b = BlackBox::start(&specs, settings).map_err(|source| TapError::Create {
        path: dir.clone(),
        source,
    })?;
    let bytes = b.ring_bytes();
    let total: usize = bytes.iter().map(|(_, n)| n).sum();
    let largest = bytes.iter().max_by_key(|(_, n)| *n);
    tracing::info!(
        "black box into {}: {:.0} MB a ring ({} {:.0} MB), up to 6 rings while dumping",
        dir.display(),
        total as f64 / 1e6,
        largest.map_or("-", |(s, _)| s),
        largest.map_or(0.0, |(_, n)| *n as f64 / 1e6),
    );
    Ok(b)
}

fn report_dump(r: &DumpReport) {
    let reasons: Vec<String> = r
        .halts
        .iter()
        .map(|h| shared_types::samples::halt_reason_name(h.reason))
        .collect();
    let seconds = r.window_ns.1.saturating_sub(r.window_ns.0) as f64 * 1e-9;
    match &r.error {
        None => tracing::info!(
            "black box: wrote {} ({}: {}; {seconds:.1} s)",
            r.path.display(),
            cell_runtime::log::plural(r.halts.len(), "halt"),
            reasons.join(", ")
        ),
        Some(e) => tracing::error!("black box: FAILED to write {}: {e}", r.path.display()),
    }
}

/// Lowers the calling process's priority: nice 10 (SCHED_OTHER), or SCHED_IDLE.
pub fn lower_priority(idle: bool) -> std::io::Result<()> {
    // SAFETY: plain syscalls on the calling process.
    unsafe {
        if libc::setpriority(libc::PRIO_PROCESS, 0, 10) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        if idle {
            let param = libc::sched_param { sched_priority: 0 };
            if libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) != 0 {
                return Err(std::io::Error::last_os_error());
            }
        }
    }
    Ok(())
}

/// `cell tap`: record until SIGINT/SIGTERM or --duration, then print the counts as JSON.
pub fn run(args: TapArgs) -> anyhow::Result<i32> {
    use anyhow::Context;
    let (config, ipc) = args.cell.load()?;
    let options = TapOptions::from_args(&args, &config)?;
    if let Err(e) = lower_priority(args.idle) {
        tracing::warn!("cannot lower the priority: {e}");
    }
    let shutdown =
        cell_runtime::signals::Shutdown::install().context("installing signal handlers")?;
    let ready = || {
        let into = match &options.out {
            Some(out) => out.display().to_string(),
            None => "the black box only".into(),
        };
        tracing::info!(
            "recording {} into {into}",
            cell_runtime::log::plural(options.streams.len(), "stream")
        );
        cell_runtime::notify::ready();
    };
    let mut clock = Clock::join(
        args.cell.clock(),
        &ipc,
        "tap",
        cell_runtime::sim_clock::Rank::Recorder,
        &[],
    )?;
    let stop = || shutdown.requested().is_some();
    let summary = record(&ipc, &options, &mut clock, &stop, ready)?;
    let received: u64 = summary.counts.iter().map(|(_, c)| c.received).sum();
    let dropped: u64 = summary.counts.iter().map(|(_, c)| c.dropped()).sum();
    tracing::info!(
        "finished after {:.1} s: {received} samples, {dropped} dropped, {}",
        summary.seconds,
        cell_runtime::log::plural(summary.blackbox.len(), "black-box dump")
    );
    cell_runtime::notify::event_line(summary_json(options.out.as_deref(), &summary));
    Ok(0)
}

/// The summary event `cell tap` puts on the events channel (`ROBOTCELL_EVENTS`).
pub fn summary_json(out: Option<&Path>, s: &TapSummary) -> serde_json::Value {
    let streams: serde_json::Map<String, serde_json::Value> = s
        .counts
        .iter()
        .map(|(n, c)| {
            (
                n.to_string(),
                serde_json::json!({"received": c.received, "dropped": c.dropped(),
                "skipped": c.skipped, "invalid": c.invalid}),
            )
        })
        .collect();
    let blackbox: Vec<serde_json::Value> = s
        .blackbox
        .iter()
        .map(|r| {
            let halts: Vec<String> = r
                .halts
                .iter()
                .map(|h| shared_types::samples::halt_reason_name(h.reason))
                .collect();
            serde_json::json!({"file": r.path.display().to_string(), "halts": halts,
                "window_ns": [r.window_ns.0, r.window_ns.1], "error": r.error})
        })
        .collect();
    serde_json::json!({"event": "tap_finished", "file": out.map(|o| o.display().to_string()),
        "seconds": s.seconds, "streams": streams, "blackbox": blackbox})
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stream_selection_is_checked_against_the_table() {
        assert_eq!(select_streams(None).unwrap().len(), STREAMS.len());
        let picked =
            select_streams(Some(&["camera/image".into(), "kinect/skeleton".into()])).unwrap();
        assert_eq!(picked, vec!["camera/image", "kinect/skeleton"]);
        let err = select_streams(Some(&["camera/imag".into()]))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("camera/imag") && err.contains("robot/state"),
            "{err}"
        );
        assert!(positive("--duration", f64::NAN).is_err());
        assert!(positive("--duration", -1.0).is_err());
    }
}
