//! cell-screw-vision: camera/image in, vision/screws out (logic in the library).

use anyhow::Context;
use cell_runtime::clock::{Clock, ClockStop};
use cell_runtime::ports::Inherited;
use cell_runtime::{cli::CellArgs, node::CellNode, notify, signals::Shutdown, sim_clock::Rank};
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

/// Publishes the hole table of the image captured at `source_ns`, with the header flags its
/// inputs handed down (`inherited`).
fn publish_table(
    screws: &mut cell_runtime::ports::Publisher<shared_types::samples::ScrewTable>,
    vision: &ScrewVision,
    source_ns: u64,
    inherited: u32,
) {
    if let Err(e) = screws.publish_derived(source_ns, inherited, |t| vision.write_table(t)) {
        warn!("vision/screws not published: {e}");
    }
}

fn main() -> std::process::ExitCode {
    cell_runtime::cli::process_main::<Args>("cell-screw-vision", run)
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
    // On simulated time vision wakes when an image arrives and publishes its table the
    // configured processing time later; on real time, as soon as it is computed.
    let mut clock = Clock::join(
        args.cell.clock(),
        &ipc,
        "screw_vision",
        Rank::ScrewVision,
        &[streams::CAMERA_IMAGE.spec],
    )?;
    let delay_ns = match clock.is_sim() {
        true => (cell.sim.vision_delay_ms * 1e6).round() as u64,
        false => 0,
    };
    // A computed table not yet published: (due time, the image's capture time).
    let mut pending: Option<(u64, u64)> = None;
    let mut failed = WarnLimiter::new(WARN_PERIOD_NS);
    let (mut invalid_warn, mut invalid_reported) = (WarnLimiter::new(WARN_PERIOD_NS), 0u64);
    let mut inherited = Inherited::default();
    info!("screw_vision running");
    notify::announce_ready(serde_json::json!({}));
    while shutdown.requested().is_none() {
        if clock.is_sim() {
            match clock.sleep_until(pending.map_or(u64::MAX, |(due, _)| due), true) {
                Ok(_) | Err(ClockStop::Interrupted) => {}
                Err(stop) => anyhow::bail!("{stop}"),
            }
        } else {
            wait.wait(WAIT);
        }
        notify::watchdog();
        let now = clock.now_ns();
        if let Some((due, source_ns)) = pending {
            if now >= due {
                publish_table(&mut screws, &vision, source_ns, inherited.flags());
                pending = None;
            }
        }
        status.poll(now);
        let mask = status.sample().map_or(0, |s| s.tightened_mask);
        let status_flags = status.sample().map_or(0, |s| s.header.flags);
        inherited.see("screw vision", "controller/status", status_flags);
        images.drain(now, |image| {
            if let Some((_, source_ns)) = pending.take() {
                // A new image before the last table was due: that table goes out now.
                publish_table(&mut screws, &vision, source_ns, inherited.flags());
            }
            inherited.see("screw vision", "camera/image", image.header.flags);
            match vision.step(image, mask) {
                Ok(_) if delay_ns == 0 => publish_table(
                    &mut screws,
                    &vision,
                    image.header.source_time_ns,
                    inherited.flags(),
                ),
                Ok(_) => pending = Some((now + delay_ns, image.header.source_time_ns)),
                Err(e) => {
                    if let Some(hidden) = failed.allow(now) {
                        warn!(
                            "frame {} dropped: {e} ({hidden} more since the last warning)",
                            image.header.sequence
                        );
                    }
                }
            }
        });
        // The runtime validates every frame (size, encoding, stride, finite q) and drops bad
        // ones; vision has no latch, so it reports them, and changes or restarts of the camera.
        let c = images.counters();
        if c.anomalies() > invalid_reported && invalid_warn.allow(now).is_some() {
            let last = images
                .last_rejection()
                .map(|r| format!("{r:?}"))
                .unwrap_or_default();
            warn!(
                "camera/image: {} invalid frames dropped so far (the last: {last}), {} out of \
                 order, {} publisher changes, {} restarts",
                c.invalid, c.out_of_order, c.publisher_changes, c.publisher_restarts
            );
            notify::announce(
                "frames_rejected",
                serde_json::json!({ "total": c.invalid, "last": last,
                    "publisher_changes": c.publisher_changes, "publisher_restarts": c.publisher_restarts }),
            );
            invalid_reported = c.anomalies();
        }
    }
    notify::stopping();
    info!("screw_vision stopping");
    Ok(())
}
