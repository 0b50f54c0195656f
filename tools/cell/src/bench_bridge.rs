//! `cell bench bridge`: the latency a cell-bridge hop adds, beside local iceoryx2,
//! in one run.
//!
//! Two "hosts" on this machine: two iceoryx2 roots and prefixes, one `cell-bridge` each, Zenoh
//! peers on 127.0.0.1. Host A exports kinect/skeleton and camera/image, host B imports them.
//! Each sample is published once on A. Its latency runs from that publish to the moment a
//! reader holds it: read on A itself (local iceoryx2, the baseline) and read on B after the
//! hop. One sample is in flight at a time: the next goes out once both copies arrived, so no
//! sample waits in a queue. The sequence, which the bridge keeps, pairs B's copy with its send.

use crate::probe::{check_pattern, fill_frame};
use crate::stats::percentile;
use anyhow::{bail, ensure, Context, Result};
use cell_runtime::clock::monotonic_ns;
use cell_runtime::hosts::BridgePair;
use cell_runtime::node::{CellNode, IpcSettings};
use cell_runtime::ports::{Every, Publisher};
use shared_types::config::{BridgeConfig, BridgeDirection, BridgeRoute, CellConfig};
use shared_types::samples::{KinectSkeleton, Payload, SKELETON_JOINTS};
use shared_types::streams::{self, Stream};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// Arguments of `cell bench bridge`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Examples:\n  cell bench bridge --json\n  cell bench bridge --samples 1000 --config deploy/config/cell.toml"
)]
pub struct BenchBridgeArgs {
    /// Print one JSON line instead of a table.
    #[arg(long)]
    json: bool,
    /// Samples per stream.
    #[arg(long, default_value_t = 300)]
    samples: usize,
    /// Pause between one sample's arrival and the next send [ms].
    #[arg(long, default_value_t = 2.0)]
    gap_ms: f64,
    /// The cell config the two hosts are split from.
    #[arg(long, default_value = "deploy/config/cell.toml")]
    config: PathBuf,
}

/// Latencies of one stream, local and over the bridge.
#[derive(Debug, serde::Serialize)]
struct StreamResult {
    stream: &'static str,
    sample_bytes: usize,
    samples: usize,
    /// Samples whose bridged copy never came (within [`ARRIVAL_TIMEOUT`]).
    lost: usize,
    /// Bridged samples whose bytes differ from what was sent.
    corrupt: usize,
    local_p50_us: f64,
    local_p99_us: f64,
    bridge_p50_us: f64,
    bridge_p99_us: f64,
    /// Bridge median over local median.
    ratio_p50: f64,
}

/// How long one sample may take to cross before it counts as lost.
const ARRIVAL_TIMEOUT: Duration = Duration::from_secs(2);
/// How long the bridges get to connect and agree on a clock offset.
const WARM_UP: Duration = Duration::from_secs(20);

/// Runs the benchmark.
pub fn run(args: BenchBridgeArgs) -> Result<i32> {
    ensure!(args.samples >= 10, "--samples must be at least 10");
    let cell_toml = std::fs::read_to_string(&args.config)
        .with_context(|| format!("reading {}", args.config.display()))?;
    let config: CellConfig = cell_runtime::config::load(&args.config)?;
    let dir = std::env::temp_dir().join(format!("robotcell-bench-bridge-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let result = measure(&args, &cell_toml, &config, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    let results = result?;
    print_results(&args, &results);
    Ok(0)
}

fn measure(
    args: &BenchBridgeArgs,
    cell_toml: &str,
    config: &CellConfig,
    dir: &Path,
) -> Result<Vec<StreamResult>> {
    let (skeleton, image) = (&streams::KINECT_SKELETON, &streams::CAMERA_IMAGE);
    let a_processes = [skeleton.spec.publisher, image.spec.publisher];
    let b_processes: Vec<&str> = config
        .launcher
        .processes
        .iter()
        .map(|p| p.name.as_str())
        .filter(|p| !a_processes.contains(p))
        .collect();
    let pair = BridgePair::new(vec![
        BridgeRoute::new(skeleton.spec.name, BridgeDirection::Export),
        BridgeRoute::new(image.spec.name, BridgeDirection::Export),
    ])?;
    let a = Host::new(dir, "a")?;
    let b = Host::new(dir, "b")?;
    let _bridge_a = a.start_bridge(cell_toml, &a_processes, &pair.a)?;
    let _bridge_b = b.start_bridge(cell_toml, &b_processes, &pair.b)?;
    let node_a = CellNode::create("bench-host-a", &a.ipc)?;
    let node_b = CellNode::create("bench-host-b", &b.ipc)?;
    let mut out = Pair::open(&node_a, &node_b, skeleton)?;
    let fill_skeleton = |k: &mut KinectSkeleton, seq: u64| {
        k.tracked = 1;
        k.user_id = 1;
        for (j, p) in k.joints.iter_mut().enumerate() {
            *p = [0.05 * j as f64, 0.3 + (seq % 100) as f64 * 1e-3, 1.6];
        }
        k.confidence = [0.9; SKELETON_JOINTS];
    };
    let same_skeleton = |k: &KinectSkeleton| {
        let mut want: KinectSkeleton = bytemuck::Zeroable::zeroed();
        fill_skeleton(&mut want, k.header.sequence);
        want.joints == k.joints
    };
    let skeleton_result = out.run(args, fill_skeleton, same_skeleton)?;
    let mut frames = Pair::open(&node_a, &node_b, image)?;
    let image_result = frames.run(args, fill_frame, |f| {
        check_pattern(&f.pixels, f.header.sequence)
    })?;
    Ok(vec![skeleton_result, image_result])
}

/// One simulated host: its own iceoryx2 root and prefix.
struct Host {
    dir: PathBuf,
    root: String,
    prefix: String,
    ipc: IpcSettings,
}

impl Host {
    fn new(dir: &Path, name: &str) -> Result<Host> {
        let root = format!("{}/iox_{name}/", dir.display());
        let prefix = format!("benchbr{}{name}_", std::process::id());
        let ipc = IpcSettings::new(&root, &prefix)?;
        Ok(Host {
            dir: dir.to_path_buf(),
            root,
            prefix,
            ipc,
        })
    }

    /// Writes this host's config and starts its bridge; returns once it is ready.
    fn start_bridge(
        &self,
        cell_toml: &str,
        processes: &[&str],
        bridge: &BridgeConfig,
    ) -> Result<Reaped> {
        let path = self.dir.join(format!("{}.toml", self.prefix));
        std::fs::write(
            &path,
            cell_runtime::hosts::host_config(cell_toml, processes, bridge)?,
        )?;
        let exe = std::env::current_exe()?.with_file_name("cell-bridge");
        ensure!(
            exe.is_file(),
            "{} is not built (cargo build --release --workspace --bins)",
            exe.display()
        );
        let mut child = Command::new(&exe)
            .args([
                "--config",
                &path.display().to_string(),
                "--iox-root",
                &self.root,
                "--iox-prefix",
                &self.prefix,
            ])
            .env(cell_runtime::notify::EVENTS_ENV, "stdout")
            .stdout(Stdio::piped())
            .spawn()
            .with_context(|| format!("starting {}", exe.display()))?;
        let mut stdout = BufReader::new(child.stdout.take().context("bridge stdout")?);
        let child = Reaped(child);
        let mut line = String::new();
        while !line.contains("\"ready\"") {
            line.clear();
            if stdout.read_line(&mut line)? == 0 {
                bail!(
                    "the bridge of host {} exited before it was ready",
                    self.prefix
                );
            }
        }
        // Keep draining its stdout so that it never blocks on a full pipe.
        std::thread::spawn(move || std::io::copy(&mut stdout, &mut std::io::sink()));
        Ok(child)
    }
}

impl Drop for Host {
    fn drop(&mut self) {
        let _ = cell_runtime::node::remove_shared_memory(&self.ipc);
    }
}

/// A child that is killed and reaped however the benchmark ends.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A publisher on host A, its local reader, and the reader on host B behind the bridges.
struct Pair<T: Payload> {
    stream: &'static Stream<T>,
    publisher: Publisher<T>,
    local: Every<T>,
    remote: Every<T>,
}

impl<T: Payload> Pair<T> {
    fn open(a: &CellNode, b: &CellNode, stream: &'static Stream<T>) -> Result<Pair<T>> {
        Ok(Pair {
            stream,
            publisher: a.publisher(stream)?,
            local: a.every(stream)?,
            remote: b.every(stream)?,
        })
    }

    /// Publishes until a copy reaches host B (the bridges connected and know the offset).
    fn warm_up(&mut self, fill: &impl Fn(&mut T, u64)) -> Result<()> {
        let give_up = monotonic_ns() + WARM_UP.as_nanos() as u64;
        loop {
            let seq = self.publisher.next_sequence();
            self.publisher.publish(monotonic_ns(), |s| fill(s, seq))?;
            std::thread::sleep(Duration::from_millis(20));
            self.local.drain(monotonic_ns(), |_| {});
            if self.remote.drain(monotonic_ns(), |_| {}) > 0 {
                return Ok(());
            }
            ensure!(
                monotonic_ns() < give_up,
                "{}: nothing crossed the bridge in {WARM_UP:?}",
                self.stream.spec.name
            );
        }
    }

    fn run(
        &mut self,
        args: &BenchBridgeArgs,
        fill: impl Fn(&mut T, u64),
        same: impl Fn(&T) -> bool,
    ) -> Result<StreamResult> {
        self.warm_up(&fill)?;
        let gap = Duration::from_secs_f64(args.gap_ms.max(0.0) / 1e3);
        let (mut local, mut bridged) = (
            Vec::with_capacity(args.samples),
            Vec::with_capacity(args.samples),
        );
        let (mut lost, mut corrupt) = (0, 0);
        for _ in 0..args.samples {
            let seq = self.publisher.next_sequence();
            let sent = monotonic_ns();
            self.publisher.publish(sent, |s| fill(s, seq))?;
            let (mut local_at, mut remote_at) = (None, None);
            let give_up = sent + ARRIVAL_TIMEOUT.as_nanos() as u64;
            while (local_at.is_none() || remote_at.is_none()) && monotonic_ns() < give_up {
                self.local.drain(monotonic_ns(), |s| {
                    if s.header().sequence == seq {
                        local_at = Some(monotonic_ns());
                    }
                });
                self.remote.drain(monotonic_ns(), |s| {
                    if s.header().sequence == seq {
                        remote_at = Some(monotonic_ns());
                        corrupt += usize::from(!same(s));
                    }
                });
                std::hint::spin_loop();
            }
            local.extend(local_at.map(|t| (t - sent) as f64));
            match remote_at {
                Some(t) => bridged.push((t - sent) as f64),
                None => lost += 1,
            }
            std::thread::sleep(gap);
        }
        ensure!(
            !bridged.is_empty(),
            "{}: no sample crossed after the warm-up",
            self.stream.spec.name
        );
        local.sort_by(f64::total_cmp);
        bridged.sort_by(f64::total_cmp);
        let us = |v: &[f64], p| percentile(v, p) / 1e3;
        Ok(StreamResult {
            stream: self.stream.spec.name,
            sample_bytes: size_of::<T>(),
            samples: args.samples,
            lost,
            corrupt,
            local_p50_us: us(&local, 0.5),
            local_p99_us: us(&local, 0.99),
            bridge_p50_us: us(&bridged, 0.5),
            bridge_p99_us: us(&bridged, 0.99),
            ratio_p50: percentile(&bridged, 0.5) / percentile(&local, 0.5).max(1.0),
        })
    }
}

fn print_results(args: &BenchBridgeArgs, results: &[StreamResult]) {
    if args.json {
        println!(
            "{}",
            serde_json::json!({"samples": args.samples, "transport": "zenoh tcp 127.0.0.1, peer to peer", "streams": results})
        );
        return;
    }
    println!(
        "{} samples per stream; latency from the publish on host A to a reader holding it",
        args.samples
    );
    for r in results {
        println!(
            "{:16} {:7} B  local iceoryx2 p50 {:8.1} us p99 {:8.1} us | bridge p50 {:8.1} us p99 {:8.1} us | ratio of medians {:.0}, lost {}, corrupt {}",
            r.stream, r.sample_bytes, r.local_p50_us, r.local_p99_us, r.bridge_p50_us, r.bridge_p99_us, r.ratio_p50, r.lost, r.corrupt
        );
    }
}
