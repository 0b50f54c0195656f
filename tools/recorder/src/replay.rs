//! `cell replay`: republishes recorded streams from their raw channels with the original
//! spacing, so recorded perception drives the real supervisor and controller.
//!
//! The whole file is checked (every CRC, every channel and size) before the first sample goes
//! out: a corrupt recording never reaches a motion. Headers are stamped fresh by the publisher;
//! each sample keeps its recorded age (publish - source time) and carries
//! `header_flags::REPLAYED`, as does whatever a process computes from it: a cell's controller
//! refuses replayed input unless its config says the cell was started for replay.

use crate::read::{for_each_raw, require_streams, RawSample, RecordingReadError};
use crate::tap::{select_streams, TapError};
use cell_runtime::clock::now_ns;
use cell_runtime::node::{CellNode, IpcSettings, NodeCreateError};
use cell_runtime::ports::{PortOpenError, PublishError, Publisher};
use shared_types::samples::Payload;
use shared_types::streams::{self, Stream, StreamSpec};
use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap};
use std::path::PathBuf;

/// Arguments of `cell replay`.
#[derive(Debug, Clone, clap::Args)]
#[command(after_help = "Examples:\n  cell replay run.mcap\n  \
cell replay run.mcap --streams camera/image,kinect/skeleton --speed 0.5\n\n\
Publishes through the stream table's ports, as the second publisher a stream admits; do not \
replay a stream whose live publisher runs, unless you mean to mix them. Every sample is \
flagged as replayed: a controller refuses (latches ReplayedInput on) replayed robot/state, \
supervisor/mode, vision/screws or kinect/skeleton, or anything computed from them, unless \
cell.toml sets controller.accept_replayed_input = true.")]
pub struct ReplayArgs {
    /// The recording.
    #[arg(value_name = "FILE.mcap")]
    pub mcap: PathBuf,
    /// Comma-separated streams to republish.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "camera/image,kinect/skeleton",
        value_name = "a,b"
    )]
    pub streams: Vec<String>,
    /// Playback speed: 1 keeps the recorded spacing, 2 halves it.
    #[arg(long, default_value_t = 1.0, value_name = "X")]
    pub speed: f64,
    /// Replay robot/state, robot/command or supervisor/mode even into a cell whose controller
    /// is armed (they move the arm).
    #[arg(long)]
    pub into_armed_cell: bool,
    #[allow(missing_docs)]
    #[command(flatten)]
    pub cell: cell_runtime::cli::CellArgs,
}

/// Streams a recording may never publish: a re-arm is an operator's act, not data.
pub const NEVER_REPLAYED: [&str; 1] = ["operator/rearm"];
/// Streams that move the arm: replayed into an armed cell only when asked for explicitly.
pub const MOVE_THE_ARM: [&str; 3] = ["robot/state", "robot/command", "supervisor/mode"];

/// Why a replay failed.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The recording is unreadable.
    #[error(transparent)]
    Read(#[from] RecordingReadError),
    /// The stream selection is wrong.
    #[error(transparent)]
    Select(#[from] TapError),
    /// --speed is unusable.
    #[error("--speed must be a finite number in (0, 100], got {0}")]
    Speed(f64),
    /// The node could not be created.
    #[error(transparent)]
    Node(#[from] NodeCreateError),
    /// A stream that must not be replayed, or not into this cell.
    #[error("refusing to replay {stream}: {why}")]
    Refused {
        /// The stream.
        stream: &'static str,
        /// Why.
        why: &'static str,
    },
    /// The simulated cell replayed into stopped (its world_sim, which owns its time, exited).
    #[error("the simulated cell stopped: its world_sim, which owns its time, is gone")]
    CellGone,
    /// A publisher could not be opened.
    #[error(transparent)]
    Port(#[from] PortOpenError),
    /// A recorded sample could not be published.
    #[error("{stream}: publishing a recorded sample failed")]
    Publish {
        /// The stream.
        stream: &'static str,
        /// Why.
        source: PublishError,
    },
    /// Stopped by a signal.
    #[error("stopped")]
    Stopped,
}

trait AnyPublisher {
    fn publish(&mut self, data: &[u8], source_ns: u64) -> Result<u64, PublishError>;
}

impl<T: Payload> AnyPublisher for Publisher<T> {
    fn publish(&mut self, data: &[u8], source_ns: u64) -> Result<u64, PublishError> {
        Publisher::publish(self, source_ns, |s| {
            bytemuck::bytes_of_mut(s).copy_from_slice(data)
        })
    }
}

fn open_publisher(
    node: &CellNode,
    spec: &'static StreamSpec,
) -> Result<Box<dyn AnyPublisher>, PortOpenError> {
    fn open<T: Payload + 'static>(
        node: &CellNode,
        s: &Stream<T>,
    ) -> Result<Box<dyn AnyPublisher>, PortOpenError> {
        let mut publisher = node.publisher(s)?;
        // Recorded data never passes for live data (the controller refuses it).
        publisher.mark_replayed();
        Ok(Box::new(publisher))
    }
    let mut found = None;
    macro_rules! pick {
        ($h:ident) => {
            if found.is_none() && streams::$h.spec.name == spec.name {
                found = Some(open(node, &streams::$h));
            }
        };
    }
    shared_types::for_each_stream!(pick);
    found.expect("every stream of the table has a typed handle")
}

/// Samples may sit in the file up to one reader buffer out of time order (the tap drains
/// stream by stream); they are re-sorted within this window [ns]: twice the longest buffer
/// span of the streams at 10 Hz or more (160 ms, supervisor/mode and world/truth). Slower
/// streams (operator/rearm) hardly ever have two samples pending, so they do not set it.
pub fn reorder_window_ns() -> u64 {
    let spans = streams::STREAMS.iter().filter(|s| s.rate_hz >= 10.0);
    spans
        .map(|s| s.buffer as u64 * s.period_ns())
        .max()
        .unwrap_or(0)
        * 2
}

/// One sample waiting to go out, ordered by log time then file order.
#[derive(Debug, PartialEq, Eq, PartialOrd, Ord)]
struct Pending {
    log_time: u64,
    order: u64,
    age_ns: u64,
    stream: usize,
    data: Vec<u8>,
}

/// Maps recorded log times onto the wall clock at `speed`.
#[derive(Debug, Clone, Copy)]
pub struct Timeline {
    log0: u64,
    wall0: u64,
    speed: f64,
}

impl Timeline {
    /// The first sample (log time `log0`) goes out at `wall0`.
    pub fn new(log0: u64, wall0: u64, speed: f64) -> Timeline {
        Timeline { log0, wall0, speed }
    }
    /// When the sample logged at `log_time` is due [ns, CLOCK_MONOTONIC].
    pub fn due(&self, log_time: u64) -> u64 {
        self.wall0 + (log_time.saturating_sub(self.log0) as f64 / self.speed) as u64
    }
}

struct Player<'a> {
    publishers: Vec<(&'static StreamSpec, Box<dyn AnyPublisher>)>,
    heap: BinaryHeap<Reverse<Pending>>,
    timeline: Option<Timeline>,
    speed: f64,
    order: u64,
    published: BTreeMap<&'static str, u64>,
    stop: &'a dyn Fn() -> bool,
}

impl Player<'_> {
    fn push(&mut self, raw: RawSample<'_>) -> Result<(), ReplayError> {
        let stream = self
            .publishers
            .iter()
            .position(|(s, _)| s.name == raw.spec.name)
            .expect("selected");
        self.order += 1;
        let age_ns = raw.log_time.saturating_sub(raw.publish_time);
        let p = Pending {
            log_time: raw.log_time,
            order: self.order,
            age_ns,
            stream,
            data: raw.data.to_vec(),
        };
        let newest = p.log_time;
        self.heap.push(Reverse(p));
        while self
            .heap
            .peek()
            .is_some_and(|Reverse(p)| p.log_time + reorder_window_ns() <= newest)
        {
            self.pop()?;
        }
        Ok(())
    }

    fn pop(&mut self) -> Result<(), ReplayError> {
        let Some(Reverse(p)) = self.heap.pop() else {
            return Ok(());
        };
        let timeline = *self
            .timeline
            .get_or_insert_with(|| Timeline::new(p.log_time, now_ns(), self.speed));
        let due = timeline.due(p.log_time);
        loop {
            if (self.stop)() {
                return Err(ReplayError::Stopped);
            }
            let now = now_ns();
            if now >= due {
                break;
            }
            match cell_runtime::clock::simulated() {
                // A simulated cell's time moves by itself; look at it again shortly, and stop
                // when the cell, and so its time, is gone.
                Some(clock) => {
                    if clock.owner_gone() {
                        return Err(ReplayError::CellGone);
                    }
                    std::thread::sleep(std::time::Duration::from_millis(1));
                }
                None => cell_runtime::rt::sleep_until(due.min(now + 100_000_000)),
            }
        }
        let (spec, publisher) = &mut self.publishers[p.stream];
        let source = now_ns().saturating_sub(p.age_ns);
        publisher
            .publish(&p.data, source)
            .map_err(|source| ReplayError::Publish {
                stream: spec.name,
                source,
            })?;
        *self.published.entry(spec.name).or_insert(0) += 1;
        Ok(())
    }
}

/// Replays `streams` of the recording into the cell at `ipc`, until done or `stop()`.
/// Returns the samples published per stream.
pub fn replay(
    ipc: &IpcSettings,
    mcap: &std::path::Path,
    names: &[String],
    speed: f64,
    stop: &dyn Fn() -> bool,
) -> Result<BTreeMap<&'static str, u64>, ReplayError> {
    if !(speed.is_finite() && speed > 0.0 && speed <= 100.0) {
        return Err(ReplayError::Speed(speed));
    }
    let selected = select_streams(Some(names))?;
    if let Some(stream) = selected
        .iter()
        .copied()
        .find(|s| NEVER_REPLAYED.contains(s))
    {
        return Err(ReplayError::Refused {
            stream,
            why: "a re-arm is an operator's act; a recording can never re-arm a cell",
        });
    }
    let wanted = |name: &str| selected.contains(&name);
    // Check the whole file before anything is published.
    let summary = for_each_raw::<ReplayError>(mcap, &wanted, |_| Ok(()))?;
    require_streams(mcap, &summary, &selected)?;
    let node = CellNode::create("replay", ipc)?;
    let mut publishers = Vec::new();
    for name in &selected {
        let spec = streams::find(name).expect("selected from the table");
        publishers.push((spec, open_publisher(&node, spec)?));
    }
    let mut player = Player {
        publishers,
        heap: BinaryHeap::new(),
        timeline: None,
        speed,
        order: 0,
        published: BTreeMap::new(),
        stop,
    };
    for_each_raw::<ReplayError>(mcap, &wanted, |raw| player.push(raw))?;
    while !player.heap.is_empty() {
        player.pop()?;
    }
    Ok(player.published)
}

/// Whether the cell under `ipc` has a controller that reports itself armed (within 1 s).
fn controller_armed(ipc: &IpcSettings) -> anyhow::Result<bool> {
    let node = CellNode::create(&format!("replay-check-{}", std::process::id()), ipc)?;
    let mut status = node.latest(&streams::CONTROLLER_STATUS, None)?;
    let give_up = cell_runtime::clock::monotonic_ns() + 1_000_000_000;
    while cell_runtime::clock::monotonic_ns() < give_up {
        status.poll(now_ns());
        if let Some(s) = status.sample() {
            return Ok(s.halt_latched == 0);
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    Ok(false)
}

/// `cell replay`.
pub fn run(args: ReplayArgs) -> anyhow::Result<i32> {
    let (_, ipc) = args.cell.load()?;
    // Into a simulated cell (best run with `cell run --pace realtime`), on its clock.
    cell_runtime::clock::follow_cell(args.cell.clock, &ipc)?;
    let moving = args
        .streams
        .iter()
        .find(|s| MOVE_THE_ARM.contains(&s.as_str()));
    if let (Some(stream), false) = (moving, args.into_armed_cell) {
        if controller_armed(&ipc)? {
            anyhow::bail!(
                "refusing to replay {stream} into a cell whose controller is armed (it moves the arm); halt the cell first, or pass --into-armed-cell"
            );
        }
    }
    let shutdown = cell_runtime::signals::Shutdown::install()?;
    let result = replay(&ipc, &args.mcap, &args.streams, args.speed, &|| {
        shutdown.requested().is_some()
    });
    let published = match result {
        Ok(p) => p,
        Err(ReplayError::Stopped) => {
            eprintln!("replay: stopped by signal");
            return Ok(0);
        }
        // The cell ended its run first: nothing is left to replay into.
        Err(ReplayError::CellGone) => {
            eprintln!(
                "replay: the simulated cell stopped; the rest of the recording is not replayed"
            );
            return Ok(0);
        }
        Err(e) => return Err(e.into()),
    };
    println!(
        "{}",
        serde_json::json!({"event": "replay_finished", "published": published})
    );
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_timeline_scales_recorded_gaps() {
        let t = Timeline::new(1_000, 50_000, 2.0);
        assert_eq!(t.due(1_000), 50_000);
        assert_eq!(t.due(3_000), 51_000);
        assert_eq!(t.due(0), 50_000);
    }

    #[test]
    fn the_reorder_window_covers_every_reader_buffer() {
        for s in streams::STREAMS.iter().filter(|s| s.rate_hz >= 10.0) {
            assert!(
                reorder_window_ns() >= s.buffer as u64 * s.period_ns(),
                "{}",
                s.name
            );
        }
    }
}
