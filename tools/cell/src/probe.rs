//! `cell probe publish|watch`: commissioning probes for a cell's shared memory.
//!
//! `publish` sends 1024x768 mono8 frames on camera/image whose every byte is a function of
//! the sequence number; `watch` receives them, checks every byte, counts lost and corrupt
//! frames, and reports (JSON lines on stdout) when the publisher's process dies or comes back.

use anyhow::{Context, Result};
use cell_runtime::cli::CellArgs;
use cell_runtime::clock::monotonic_ns;
use cell_runtime::clock::{Clock, Ticker};
use cell_runtime::liveness::Liveness;
use cell_runtime::node::CellNode;
use cell_runtime::ports::Wake;
use cell_runtime::signals::Shutdown;
use shared_types::samples::{encoding, CameraImage, IMAGE_HEIGHT, IMAGE_WIDTH};
use shared_types::streams;
use std::time::Duration;

/// The node name of the probe publisher; `watch` looks for its death under this name.
pub const PUBLISHER_NODE: &str = "probe-publisher";

/// The probes.
#[derive(Debug, clap::Subcommand)]
pub enum ProbeCommand {
    /// Publish pattern frames on camera/image.
    Publish(PublishArgs),
    /// Receive and check pattern frames; report publisher death and return.
    Watch(WatchArgs),
}

/// Arguments of `cell probe publish`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  cell probe publish --rate 30 --iox-root /tmp/rc-probe/ --iox-prefix probe_"
)]
pub struct PublishArgs {
    #[command(flatten)]
    cell: CellArgs,
    /// Frames per second.
    #[arg(long, default_value_t = 30.0)]
    rate: f64,
    /// Stop after this many frames (default: until SIGINT/SIGTERM).
    #[arg(long)]
    count: Option<u64>,
}

/// Arguments of `cell probe watch`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  cell probe watch --iox-root /tmp/rc-probe/ --iox-prefix probe_"
)]
pub struct WatchArgs {
    #[command(flatten)]
    cell: CellArgs,
    /// Liveness sweep period [ms]: how often dead publishers are looked for.
    #[arg(long, default_value_t = 10)]
    sweep_ms: u64,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long)]
    duration: Option<f64>,
}

/// Runs a probe.
pub fn run(cmd: ProbeCommand) -> Result<i32> {
    match cmd {
        ProbeCommand::Publish(args) => publish(args),
        ProbeCommand::Watch(args) => watch(args),
    }
}

/// The pattern repeats in chunks of this many bytes; each chunk starts with its own index.
const CHUNK: usize = 256;

/// The chunk body of frame `sequence` (its first 8 bytes are replaced by the chunk index).
fn tile(sequence: u64) -> [u8; CHUNK] {
    core::array::from_fn(|i| {
        (i as u64)
            .wrapping_mul(31)
            .wrapping_add(sequence.wrapping_mul(7)) as u8
    })
}

/// Writes the pattern of frame `sequence` into `pixels`: every chunk differs from its
/// neighbours (by its index) and from the same chunk of the neighbouring frames.
pub fn fill_pattern(pixels: &mut [u8], sequence: u64) {
    let tile = tile(sequence);
    for (index, chunk) in pixels.chunks_mut(CHUNK).enumerate() {
        chunk.copy_from_slice(&tile[..chunk.len()]);
        let tag = (index as u64).to_le_bytes();
        let n = chunk.len().min(8);
        chunk[..n].copy_from_slice(&tag[..n]);
    }
}

/// True if `pixels` hold exactly the pattern of frame `sequence` (every byte compared).
pub fn check_pattern(pixels: &[u8], sequence: u64) -> bool {
    let tile = tile(sequence);
    pixels.chunks(CHUNK).enumerate().all(|(index, chunk)| {
        let n = chunk.len().min(8);
        chunk[..n] == (index as u64).to_le_bytes()[..n] && chunk[n..] == tile[n..chunk.len()]
    })
}

/// Fills the fixed fields of a camera frame (geometry, encoding, q) and the pattern.
pub fn fill_frame(frame: &mut CameraImage, sequence: u64) {
    frame.q_at_capture = [0.0; 7];
    frame.width = IMAGE_WIDTH as u32;
    frame.height = IMAGE_HEIGHT as u32;
    frame.stride = IMAGE_WIDTH as u32;
    frame.encoding = encoding::MONO8;
    fill_pattern(&mut frame.pixels, sequence);
}

fn publish(args: PublishArgs) -> Result<i32> {
    let shutdown = Shutdown::install()?;
    let (_, ipc) = args.cell.load()?;
    anyhow::ensure!(
        args.rate > 0.0 && args.rate <= 1000.0,
        "--rate {} is outside (0, 1000]",
        args.rate
    );
    let node = CellNode::create(PUBLISHER_NODE, &ipc)?;
    let mut publisher = node
        .publisher(&streams::CAMERA_IMAGE)
        .context("opening camera/image")?;
    cell_runtime::notify::ready();
    let (mut clock, mut timer) = (Clock::realtime(), Ticker::new((1e9 / args.rate) as u64));
    while shutdown.requested().is_none() && args.count.is_none_or(|n| publisher.next_sequence() < n)
    {
        timer.wait(&mut clock)?;
        let sequence = publisher.next_sequence();
        publisher
            .publish(monotonic_ns(), |frame| fill_frame(frame, sequence))
            .context("publishing a frame")?;
    }
    cell_runtime::notify::stopping();
    Ok(0)
}

#[derive(Debug, Default)]
struct WatchCounts {
    received: u64,
    corrupt: u64,
}

fn watch(args: WatchArgs) -> Result<i32> {
    let shutdown = Shutdown::install()?;
    let (_, ipc) = args.cell.load()?;
    let node = CellNode::create("probe-watch", &ipc)?;
    let mut frames = node
        .every(&streams::CAMERA_IMAGE)
        .context("opening camera/image")?;
    let wait = node
        .data_wait(&streams::CAMERA_IMAGE)
        .context("opening the camera/image event")?;
    let liveness = Liveness::of(&node)?;
    let sweep_ns = args.sweep_ms.max(1) * 1_000_000;
    let end_ns = args.duration.map(|s| monotonic_ns() + (s * 1e9) as u64);
    let mut counts = WatchCounts::default();
    let mut last_sweep = 0;
    let mut last_progress = monotonic_ns();
    let mut publisher_dead = false;
    println!(
        "{}",
        serde_json::json!({"event": "ready", "t_ns": monotonic_ns()})
    );
    cell_runtime::notify::ready();
    while shutdown.requested().is_none() && end_ns.is_none_or(|end| monotonic_ns() < end) {
        let woke = wait.wait(Duration::from_nanos(sweep_ns));
        let now = monotonic_ns();
        let taken = frames.drain(now, |frame| {
            counts.received += 1;
            if !check_pattern(&frame.pixels, frame.header.sequence) {
                counts.corrupt += 1;
            }
        });
        if taken > 0 && publisher_dead {
            publisher_dead = false;
            println!("{}", serde_json::json!({"event": "resumed", "t_ns": now}));
        }
        if now >= last_progress + 1_000_000_000 {
            last_progress = now;
            let c = frames.counters();
            println!(
                "{}",
                serde_json::json!({"event": "progress", "received": counts.received,
                    "corrupt": counts.corrupt, "lost": c.skipped, "t_ns": now})
            );
        }
        if woke == Wake::PublisherDied || now >= last_sweep + sweep_ns {
            last_sweep = now;
            for dead in liveness
                .sweep()
                .dead
                .iter()
                .filter(|d| d.name == PUBLISHER_NODE)
            {
                publisher_dead = true;
                let detected = monotonic_ns();
                println!(
                    "{}",
                    serde_json::json!({"event": "publisher_dead", "pid": dead.pid,
                        "cleaned": dead.cleaned, "t_ns": detected})
                );
            }
        }
    }
    let c = frames.counters();
    println!(
        "{}",
        serde_json::json!({"event": "summary", "received": counts.received, "corrupt": counts.corrupt,
            "lost": c.skipped, "invalid": c.invalid, "out_of_order": c.out_of_order,
            "publisher_changes": c.publisher_changes, "publisher_restarts": c.publisher_restarts})
    );
    cell_runtime::notify::stopping();
    Ok(if counts.corrupt == 0 && c.skipped == 0 && c.invalid == 0 {
        0
    } else {
        1
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pattern_tells_frames_and_corruption_apart() {
        let mut pixels = vec![0u8; 4096];
        fill_pattern(&mut pixels, 5);
        assert!(check_pattern(&pixels, 5));
        assert!(!check_pattern(&pixels, 6));
        pixels[4000] ^= 1;
        assert!(!check_pattern(&pixels, 5));
        pixels[4000] ^= 1;
        pixels.swap(0, 256);
        assert!(!check_pattern(&pixels, 5), "swapped chunks are caught");
    }
}
