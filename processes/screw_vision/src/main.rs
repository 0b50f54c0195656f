//! cell-screw-vision: camera/image in, vision/screws out (logic in the library).

use anyhow::Context;
use cell_runtime::{cli::CellArgs, clock::monotonic_ns, node::CellNode, notify, signals::Shutdown};
use cell_screw_vision::{ScrewVision, WarnLimiter};
use clap::Parser;
use shared_types::streams;
use std::time::Duration;
use tracing::{info, warn};

/// Finds the flank's holes and newly inserted screws in every camera image (Sobel, erosion,
/// blobs, NCC) and publishes the hole table on vision/screws. Bad frames are counted and
/// dropped with a rate-limited warning; stdout carries JSON event lines.
#[derive(Debug, Parser)]
#[command(
    name = "cell-screw-vision",
    version,
    after_help = "Example:\n  cell-screw-vision --config deploy/config/cell.toml --iox-root /tmp/robotcell/ --iox-prefix rc_"
)]
struct Args {
    #[command(flatten)]
    cell: CellArgs,
}

/// How long one wait for a frame lasts before the shutdown flag is looked at again.
const WAIT: Duration = Duration::from_millis(100);
/// At most one warning about rejected frames per this period [ns].
const WARN_PERIOD_NS: u64 = 2_000_000_000;

fn main() -> std::process::ExitCode {
    cell_runtime::cli::process_main("cell-screw-vision", || run(Args::parse()))
}

fn run(args: Args) -> anyhow::Result<()> {
    let (cell, ipc) = args.cell.load()?;
    let mut vision = ScrewVision::new(&cell).context("setting up the vision pipeline")?;
    let node = CellNode::create("screw_vision", &ipc).context("creating the screw_vision node")?;
    let mut images = node
        .every(&streams::CAMERA_IMAGE)
        .context("opening camera/image")?;
    let wait = node
        .data_wait(&streams::CAMERA_IMAGE)
        .context("opening camera/image events")?;
    let status_budget = cell.staleness_budget_ns(streams::CONTROLLER_STATUS.spec);
    let mut status = node
        .latest(&streams::CONTROLLER_STATUS, status_budget)
        .context("opening controller/status")?;
    let mut screws = node
        .publisher(&streams::VISION_SCREWS)
        .context("opening vision/screws")?;
    let shutdown = Shutdown::install().context("installing signal handlers")?;
    let mut failed = WarnLimiter::new(WARN_PERIOD_NS);
    let (mut invalid_warn, mut invalid_reported) = (WarnLimiter::new(WARN_PERIOD_NS), 0u64);
    info!("screw_vision running");
    println!("{}", serde_json::json!({ "event": "ready" }));
    notify::ready();
    while shutdown.requested().is_none() {
        wait.wait(WAIT);
        notify::watchdog();
        let now = monotonic_ns();
        status.poll(now);
        let mask = status.sample().map_or(0, |s| s.tightened_mask);
        images.drain(now, |image| match vision.step(image, mask) {
            Ok(_) => {
                let published =
                    screws.publish(image.header.source_time_ns, |t| vision.write_table(t));
                if let Err(e) = published {
                    warn!("vision/screws not published: {e}");
                }
            }
            Err(e) => {
                if let Some(hidden) = failed.allow(now) {
                    warn!(
                        "frame {} dropped: {e} ({hidden} more since the last warning)",
                        image.header.sequence
                    );
                }
            }
        });
        // The runtime validates every frame (size, encoding, stride, finite q) and drops bad ones.
        let invalid = images.counters().invalid;
        if invalid > invalid_reported && invalid_warn.allow(now).is_some() {
            let last = images
                .last_rejection()
                .map(|r| format!("{r:?}"))
                .unwrap_or_default();
            warn!("camera/image: {invalid} invalid frames dropped so far, the last: {last}");
            println!(
                "{}",
                serde_json::json!({ "event": "frames_rejected", "total": invalid, "last": last })
            );
            invalid_reported = invalid;
        }
    }
    notify::stopping();
    info!("screw_vision stopping");
    Ok(())
}
