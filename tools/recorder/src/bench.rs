//! `cell bench tap`: does the tap move the controller's jitter? One run, two phases with the
//! same load: a 1 kHz `Ticker` loop publishing robot/state and controller/status (as the
//! controller does) plus a 30 Hz camera publisher, first with no tap, then with a `cell tap`
//! child recording everything. Prints the loop's wake-up p99 of both phases and their ratio.

use anyhow::Context;
use bytemuck::Zeroable;
use cell_runtime::clock::monotonic_ns;
use cell_runtime::clock::{Clock, Ticker};
use cell_runtime::node::{CellNode, IpcSettings};
use cell_runtime::rt::setup_rt_thread;
use shared_types::samples::*;
use shared_types::streams;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// Arguments of `cell bench tap`.
#[derive(Debug, Clone, clap::Args)]
#[command(after_help = "Example:\n  cell bench tap --json --seconds 10\n\n\
Prints {\"wakeup_p99_us_tap_off\":..,\"wakeup_p99_us_tap_on\":..,\"ratio\":..}. \
Runs `cell tap` and itself (`cell bench tap --child ...`) as child processes.")]
pub struct BenchTapArgs {
    /// Print one JSON line instead of text.
    #[arg(long)]
    pub json: bool,
    /// Seconds per phase.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Internal: run as the bench's loop or camera child.
    #[arg(long, hide = true, value_name = "loop|camera")]
    pub child: Option<String>,
    #[allow(missing_docs)]
    #[command(flatten)]
    pub cell: cell_runtime::cli::CellArgs,
}

/// The exact p-quantile of wake-up latencies [ns] (nearest rank).
pub fn quantile_ns(samples: &mut [u64], p: f64) -> u64 {
    if samples.is_empty() {
        return 0;
    }
    samples.sort_unstable();
    let rank = ((p.clamp(0.0, 1.0) * samples.len() as f64).ceil() as usize).clamp(1, samples.len());
    samples[rank - 1]
}

fn loop_child(ipc: &IpcSettings, seconds: f64, priority: i32) -> anyhow::Result<i32> {
    let node = CellNode::create("bench_loop", ipc)?;
    let mut state = node.publisher(&streams::ROBOT_STATE)?;
    let mut status = node.publisher(&streams::CONTROLLER_STATUS)?;
    let period = streams::ROBOT_STATE.spec.period_ns();
    let ticks = (seconds * 1e9 / period as f64) as usize;
    let mut latencies = Vec::with_capacity(ticks);
    let rt = setup_rt_thread(priority, 256 * 1024);
    let (mut clock, mut timer) = (Clock::realtime(), Ticker::new(period));
    for i in 0..ticks {
        let tick = timer.wait(&mut clock)?;
        latencies.push(tick.wakeup_latency_ns);
        let phase = i as f64 * 1e-3;
        let now = monotonic_ns();
        let _ = state.publish(now, |s| {
            *s = RobotState::zeroed();
            s.q = [0.3 * phase.sin(), 0.5, -0.4, 1.0, 0.2, -0.7, 0.9];
            s.last_command_sequence = u64::MAX;
        });
        let _ = status.publish(now, |s| {
            *s = ControllerStatus::zeroed();
            s.mode = Mode::HandApproach as u32;
            s.target_hole = -1;
            s.task_error = [0.01 * phase.cos(); 6];
            s.ticks = i as u64;
        });
    }
    let p99 = quantile_ns(&mut latencies, 0.99);
    println!(
        "{}",
        serde_json::json!({"p99_ns": p99, "ticks": ticks, "fifo": rt.fifo.is_ok()})
    );
    Ok(0)
}

fn camera_child(ipc: &IpcSettings, seconds: f64) -> anyhow::Result<i32> {
    let node = CellNode::create("bench_camera", ipc)?;
    let mut camera = node.publisher(&streams::CAMERA_IMAGE)?;
    let mut timer = Ticker::new(streams::CAMERA_IMAGE.spec.period_ns());
    let mut clock = Clock::realtime();
    let end = monotonic_ns() + (seconds * 1e9) as u64;
    let mut n = 0u8;
    while monotonic_ns() < end {
        timer.wait(&mut clock)?;
        n = n.wrapping_add(1);
        let _ = camera.publish(monotonic_ns(), |f| {
            f.q_at_capture = [0.0; JOINTS];
            f.width = IMAGE_WIDTH as u32;
            f.height = IMAGE_HEIGHT as u32;
            f.encoding = encoding::MONO8;
            f.stride = IMAGE_WIDTH as u32;
            // A moving gradient with sensor-like noise (an LCG), so zstd and JPEG work as hard
            // as on a real frame rather than on a flat test pattern.
            let mut lcg = u32::from(n).wrapping_mul(2_654_435_761) | 1;
            for (i, p) in f.pixels.iter_mut().enumerate() {
                lcg = lcg.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                let base = ((i % IMAGE_WIDTH) / 4 + (i / IMAGE_WIDTH) / 8) as u8;
                *p = base.wrapping_add(n).wrapping_add((lcg >> 29) as u8);
            }
        });
    }
    Ok(0)
}

struct Reaped(Option<Child>);

impl Drop for Reaped {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn spawn(exe: &Path, args: &[String], stdout: bool) -> anyhow::Result<Reaped> {
    let child = Command::new(exe)
        .args(args)
        .env(cell_runtime::notify::EVENTS_ENV, "stdout")
        .stdout(if stdout {
            Stdio::piped()
        } else {
            Stdio::null()
        })
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))?;
    Ok(Reaped(Some(child)))
}

/// What one phase measured.
struct Phase {
    p99_ns: u64,
    fifo: bool,
    /// Samples the tap lost (skipped + invalid), summed over the streams; None without a tap.
    tap_dropped: Option<u64>,
}

/// Stops the tap with SIGTERM (so it finishes its file) and reads its summary line.
fn stop_tap(mut tap: Reaped) -> anyhow::Result<u64> {
    let mut child = tap.0.take().expect("spawned");
    // SAFETY: signalling our own child by its pid.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let deadline = monotonic_ns() + 30_000_000_000;
    while child.try_wait()?.is_none() {
        if monotonic_ns() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            anyhow::bail!("the tap did not finish within 30 s of SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut line = String::new();
    std::io::Read::read_to_string(&mut child.stdout.take().context("tap stdout")?, &mut line)?;
    let v: serde_json::Value =
        serde_json::from_str(line.trim()).with_context(|| format!("tap printed {line:?}"))?;
    let streams = v["streams"]
        .as_object()
        .context("tap summary without streams")?;
    Ok(streams.values().filter_map(|s| s["dropped"].as_u64()).sum())
}

fn phase(
    exe: &Path,
    common: &[String],
    seconds: f64,
    tap_out: Option<&Path>,
) -> anyhow::Result<Phase> {
    let child_args = |kind: &str| {
        let mut a: Vec<String> = vec!["bench".into(), "tap".into(), "--child".into(), kind.into()];
        a.extend(["--seconds".into(), seconds.to_string()]);
        a.extend(common.iter().cloned());
        a
    };
    let tap = match tap_out {
        Some(out) => {
            let mut a = vec![
                "tap".into(),
                "--out".into(),
                out.display().to_string(),
                "--progress-s".into(),
                "0".into(),
            ];
            a.extend(common.iter().cloned());
            let tap = spawn(exe, &a, true)?;
            // Let it open its node and subscribe before the publishers start.
            std::thread::sleep(Duration::from_secs(1));
            Some(tap)
        }
        None => None,
    };
    let _camera = spawn(exe, &child_args("camera"), false)?;
    let mut lp = spawn(exe, &child_args("loop"), true)?;
    let out =
        lp.0.take()
            .expect("spawned")
            .wait_with_output()
            .context("waiting for the loop child")?;
    let line = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_str(line.trim())
        .with_context(|| format!("loop child printed {line:?}"))?;
    Ok(Phase {
        p99_ns: v["p99_ns"].as_u64().context("loop child gave no p99")?,
        fifo: v["fifo"].as_bool().unwrap_or(false),
        tap_dropped: tap.map(stop_tap).transpose()?,
    })
}

/// `cell bench tap`.
pub fn run(args: BenchTapArgs) -> anyhow::Result<i32> {
    anyhow::ensure!(
        args.seconds.is_finite() && args.seconds >= 1.0,
        "--seconds must be at least 1, got {}",
        args.seconds
    );
    let (config, ipc) = args.cell.load()?;
    match args.child.as_deref() {
        Some("loop") => return loop_child(&ipc, args.seconds, config.controller.rt_priority),
        Some("camera") => return camera_child(&ipc, args.seconds + 1.0),
        Some(other) => anyhow::bail!("--child {other:?}: expected loop or camera"),
        None => {}
    }
    let exe = std::env::current_exe().context("finding the cell binary")?;
    let dir = tempfile_dir()?;
    let root = format!("{}/", dir.display());
    let prefix = format!("benchtap{}_", std::process::id());
    let common = cell_runtime::cli::CellArgs::to_child_args(
        &args.cell.config,
        &IpcSettings::new(&root, &prefix)?,
        shared_types::config::ClockKind::Realtime,
    );
    let off = phase(&exe, &common, args.seconds, None)?;
    let out: PathBuf = dir.join("bench_tap.mcap");
    let on = phase(&exe, &common, args.seconds, Some(&out))?;
    let _ = std::fs::remove_dir_all(&dir);
    let (off_us, on_us) = (off.p99_ns as f64 * 1e-3, on.p99_ns as f64 * 1e-3);
    let ratio = on_us / off_us.max(1e-3);
    let dropped = on.tap_dropped.unwrap_or(0);
    if args.json {
        println!(
            "{}",
            serde_json::json!({"wakeup_p99_us_tap_off": off_us, "wakeup_p99_us_tap_on": on_us, "ratio": ratio,
                "seconds_per_phase": args.seconds, "loop_sched_fifo": off.fifo && on.fifo, "tap_dropped": dropped})
        );
    } else {
        println!("wake-up p99: tap off {off_us:.1} us, tap on {on_us:.1} us, ratio {ratio:.2} (tap dropped {dropped})");
    }
    Ok(0)
}

fn tempfile_dir() -> anyhow::Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("robotcell-bench-tap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir)
}

#[cfg(test)]
mod tests {
    #[test]
    fn quantiles_are_nearest_rank() {
        let mut v: Vec<u64> = (1..=100).rev().collect();
        assert_eq!(super::quantile_ns(&mut v, 0.99), 99);
        assert_eq!(super::quantile_ns(&mut v, 1.0), 100);
        assert_eq!(super::quantile_ns(&mut [], 0.5), 0);
    }
}
