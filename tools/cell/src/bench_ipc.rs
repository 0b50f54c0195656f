//! `cell bench ipc`: one camera frame (header + 1024x768 mono8) from one process to another,
//! through iceoryx2 zero-copy and through a UNIX domain socket, side by side in one run.
//!
//! In both cases the publisher writes the frame once (in place in shared memory, or into its
//! own buffer) and stamps the header; the latency runs from that stamp to the moment the
//! subscriber holds the whole frame. The socket pays the kernel's two copies, iceoryx2 none.
//! Both subscribers check every byte of every frame after taking their timestamp, then
//! acknowledge it; the publisher sends the next frame only after the acknowledgement, so no
//! frame ever waits in a queue (and a slow debug build measures the same thing).

use crate::probe::{check_pattern, fill_frame};
use anyhow::{bail, Context, Result};
use cell_runtime::clock::monotonic_ns;
use cell_runtime::node::{CellNode, IpcSettings};
use shared_types::samples::CameraImage;
use shared_types::streams;
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// Arguments of `cell bench ipc`.
#[derive(Debug, clap::Args)]
#[command(after_help = "Example:\n  cell bench ipc --json\n  cell bench ipc --frames 2000")]
pub struct BenchIpcArgs {
    /// Print one JSON line instead of a table.
    #[arg(long)]
    json: bool,
    /// Frames per transport.
    #[arg(long, default_value_t = 500)]
    frames: usize,
    /// Pause between an acknowledgement and the next frame [ms].
    #[arg(long, default_value_t = 1.0)]
    gap_ms: f64,
    /// Internal: run as the subscribing child of this transport.
    #[arg(long, hide = true, value_parser = ["iceoryx2", "uds"])]
    child: Option<String>,
    /// Internal: the socket path or iceoryx2 root of the child.
    #[arg(long, hide = true)]
    endpoint: Option<String>,
    /// Internal: the iceoryx2 prefix of the child.
    #[arg(long, hide = true)]
    prefix: Option<String>,
}

/// What a subscribing child measured.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct ChildReport {
    frames: usize,
    corrupt: usize,
    p50_ns: u64,
    p99_ns: u64,
}

/// Runs the benchmark, or one child side of it.
pub fn run(args: BenchIpcArgs) -> Result<i32> {
    if let Some(transport) = &args.child {
        pin_to_cpu(1);
        let endpoint = args
            .endpoint
            .as_deref()
            .context("--endpoint is required with --child")?;
        let report = match transport.as_str() {
            "iceoryx2" => child_iceoryx2(
                endpoint,
                args.prefix.as_deref().unwrap_or("bench_"),
                args.frames,
            )?,
            _ => child_uds(endpoint, args.frames)?,
        };
        println!("{}", serde_json::to_string(&report)?);
        return Ok(0);
    }
    anyhow::ensure!(args.frames >= 10, "--frames must be at least 10");
    pin_to_cpu(0);
    let dir = tempfile_dir()?;
    let gap = Duration::from_secs_f64(args.gap_ms.max(0.0) / 1e3);
    let iceoryx2 = parent_iceoryx2(&dir, args.frames, gap)?;
    let uds = parent_uds(&dir, args.frames, gap)?;
    let _ = std::fs::remove_dir_all(&dir);
    if iceoryx2.corrupt + uds.corrupt > 0 {
        bail!(
            "corrupt frames: iceoryx2 {}, uds {}",
            iceoryx2.corrupt,
            uds.corrupt
        );
    }
    print_result(&args, &iceoryx2, &uds);
    Ok(0)
}

fn print_result(args: &BenchIpcArgs, iceoryx2: &ChildReport, uds: &ChildReport) {
    let us = |ns: u64| ns as f64 / 1e3;
    let ratio = uds.p50_ns as f64 / iceoryx2.p50_ns.max(1) as f64;
    let frame_bytes = core::mem::size_of::<CameraImage>();
    if args.json {
        println!(
            "{}",
            serde_json::json!({"frame_bytes": frame_bytes, "frames": args.frames,
                "iceoryx2_p50_us": us(iceoryx2.p50_ns), "iceoryx2_p99_us": us(iceoryx2.p99_ns),
                "uds_p50_us": us(uds.p50_ns), "uds_p99_us": us(uds.p99_ns), "ratio_p50": ratio})
        );
    } else {
        println!(
            "frame: {frame_bytes} bytes, {} frames per transport",
            args.frames
        );
        println!(
            "iceoryx2 (zero-copy): p50 {:8.1} us  p99 {:8.1} us",
            us(iceoryx2.p50_ns),
            us(iceoryx2.p99_ns)
        );
        println!(
            "UNIX socket:          p50 {:8.1} us  p99 {:8.1} us",
            us(uds.p50_ns),
            us(uds.p99_ns)
        );
        println!("ratio of medians (socket / iceoryx2): {ratio:.1}");
    }
}

/// Pins the publisher to CPU 0 and the subscriber to CPU 1 (when there are two), so neither
/// transport pays for migrations or for sharing a core with its peer.
fn pin_to_cpu(cpu: usize) {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let _ = cell_runtime::rt::pin_to_cpu(cpu % cpus);
}

fn tempfile_dir() -> Result<std::path::PathBuf> {
    let dir = std::env::temp_dir().join(format!("robotcell-bench-ipc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir)
}

/// A child that is killed and reaped however the parent leaves.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn_child(
    transport: &str,
    endpoint: &str,
    prefix: &str,
    frames: usize,
) -> Result<(Reaped, BufReader<std::process::ChildStdout>)> {
    let exe = std::env::current_exe()?;
    let mut child = Command::new(exe)
        .args([
            "bench",
            "ipc",
            "--child",
            transport,
            "--endpoint",
            endpoint,
            "--prefix",
            prefix,
        ])
        .args(["--frames", &frames.to_string()])
        .stdout(Stdio::piped())
        .spawn()
        .context("starting the subscribing child")?;
    let stdout = BufReader::new(child.stdout.take().context("child stdout")?);
    Ok((Reaped(child), stdout))
}

fn read_line(reader: &mut impl BufRead) -> Result<String> {
    let mut line = String::new();
    reader.read_line(&mut line)?;
    if line.is_empty() {
        bail!("the subscribing child exited early");
    }
    Ok(line.trim().to_string())
}

fn percentile(sorted: &[u64], p: f64) -> u64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn report(mut latencies: Vec<u64>, corrupt: usize) -> ChildReport {
    latencies.sort_unstable();
    ChildReport {
        frames: latencies.len(),
        corrupt,
        p50_ns: percentile(&latencies, 0.5),
        p99_ns: percentile(&latencies, 0.99),
    }
}

fn parent_iceoryx2(dir: &std::path::Path, frames: usize, gap: Duration) -> Result<ChildReport> {
    let root = format!("{}/iox/", dir.display());
    let prefix = format!("bench{}_", std::process::id());
    let ipc = IpcSettings::new(&root, &prefix)?;
    let node = CellNode::create("bench-publisher", &ipc)?;
    let mut publisher = node.publisher(&streams::CAMERA_IMAGE)?;
    let (mut child, mut out) = spawn_child("iceoryx2", &root, &prefix, frames)?;
    anyhow::ensure!(read_line(&mut out)? == "ready", "unexpected child greeting");
    for _ in 0..frames {
        let sequence = publisher.next_sequence();
        publisher.publish(monotonic_ns(), |f| fill_frame(f, sequence))?;
        read_line(&mut out)?;
        std::thread::sleep(gap);
    }
    let report: ChildReport = serde_json::from_str(&read_line(&mut out)?)?;
    let _ = child.0.wait();
    drop((publisher, node));
    let _ = cell_runtime::node::remove_shared_memory(&ipc);
    Ok(report)
}

fn child_iceoryx2(root: &str, prefix: &str, frames: usize) -> Result<ChildReport> {
    let node = CellNode::create("bench-subscriber", &IpcSettings::new(root, prefix)?)?;
    let mut every = node.every(&streams::CAMERA_IMAGE)?;
    println!("ready");
    let (mut latencies, mut corrupt) = (Vec::with_capacity(frames), 0);
    let give_up = monotonic_ns() + 60_000_000_000;
    while latencies.len() < frames && monotonic_ns() < give_up {
        // Busy-poll: the cheapest way to notice a sample, as a 1 kHz loop would.
        every.drain(monotonic_ns(), |frame| {
            latencies.push(monotonic_ns().saturating_sub(frame.header.publish_time_ns));
            corrupt += usize::from(!check_pattern(&frame.pixels, frame.header.sequence));
            println!(".");
        });
        std::hint::spin_loop();
    }
    anyhow::ensure!(
        latencies.len() == frames,
        "only {} of {frames} frames arrived",
        latencies.len()
    );
    Ok(report(latencies, corrupt))
}

fn parent_uds(dir: &std::path::Path, frames: usize, gap: Duration) -> Result<ChildReport> {
    let path = dir.join("frames.sock");
    let listener =
        UnixListener::bind(&path).with_context(|| format!("binding {}", path.display()))?;
    let (mut child, mut out) = spawn_child("uds", &path.display().to_string(), "-", frames)?;
    let (mut stream, _) = listener.accept()?;
    anyhow::ensure!(read_line(&mut out)? == "ready", "unexpected child greeting");
    let mut frame: Box<CameraImage> = bytemuck::zeroed_box();
    for sequence in 0..frames as u64 {
        fill_frame(&mut frame, sequence);
        frame.header.sequence = sequence;
        frame.header.publish_time_ns = monotonic_ns();
        frame.header.source_time_ns = frame.header.publish_time_ns;
        stream.write_all(bytemuck::bytes_of(&*frame))?;
        read_line(&mut out)?;
        std::thread::sleep(gap);
    }
    let report: ChildReport = serde_json::from_str(&read_line(&mut out)?)?;
    let _ = child.0.wait();
    Ok(report)
}

fn child_uds(path: &str, frames: usize) -> Result<ChildReport> {
    let mut stream = UnixStream::connect(path).with_context(|| format!("connecting to {path}"))?;
    println!("ready");
    let mut frame: Box<CameraImage> = bytemuck::zeroed_box();
    let (mut latencies, mut corrupt) = (Vec::with_capacity(frames), 0);
    for _ in 0..frames {
        stream.read_exact(bytemuck::bytes_of_mut(&mut *frame))?;
        latencies.push(monotonic_ns().saturating_sub(frame.header.publish_time_ns));
        corrupt += usize::from(!check_pattern(&frame.pixels, frame.header.sequence));
        println!(".");
    }
    Ok(report(latencies, corrupt))
}
