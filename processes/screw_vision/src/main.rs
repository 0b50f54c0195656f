//! cell-screw-vision: camera/image in, vision/screws out (logic in the library).

use anyhow::Context;
use cell_runtime::clock::{Clock, ClockStop};
use cell_runtime::ports::{DataWait, Every, Inherited, Latest, Publisher};
use cell_runtime::process::{Flow, Process};
use cell_runtime::{cli::CellArgs, notify, sim_clock::Rank};
use cell_screw_vision::{ScrewVision, WarnLimiter};
use clap::Parser;
use shared_types::samples::{CameraImage, ControllerStatus, ScrewTable};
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
    cell_runtime::cli::process_main::<Args>("cell-screw-vision", run)
}

fn run(args: Args) -> anyhow::Result<()> {
    let cell = Process::start(&args.cell, "screw_vision")?;
    let vision = ScrewVision::new(&cell.config).context("setting up the vision pipeline")?;
    let mut ports = Ports::open(&cell)?;
    // On simulated time vision wakes when an image arrives and publishes its table the
    // configured processing time later; on real time, as soon as it is computed.
    let mut clock = cell.join_clock(Rank::ScrewVision, &[streams::CAMERA_IMAGE.spec])?;
    let delay_ns = match clock.is_sim() {
        true => (cell.config.sim.vision_delay_ms * 1e6).round() as u64,
        false => 0,
    };
    let mut work = Work::new(vision, delay_ns);
    info!("screw_vision running");
    cell.run_until_shutdown(Some(serde_json::json!({})), || {
        ports.wait(&mut clock, work.pending_due())?;
        notify::watchdog();
        work.step(&mut ports, clock.now_ns());
        Ok(Flow::Continue)
    })?;
    cell.stopped(None);
    info!("screw_vision stopping");
    Ok(())
}

/// Screw vision's ports.
struct Ports {
    images: Every<CameraImage>,
    wait: DataWait,
    status: Latest<ControllerStatus>,
    screws: Publisher<ScrewTable>,
}

impl Ports {
    fn open(cell: &Process) -> anyhow::Result<Ports> {
        let node = &cell.node;
        Ok(Ports {
            images: node
                .every(&streams::CAMERA_IMAGE)
                .context("opening camera/image")?,
            wait: node
                .data_wait(&streams::CAMERA_IMAGE)
                .context("opening camera/image events")?,
            status: node
                .latest(
                    &streams::CONTROLLER_STATUS,
                    cell.config
                        .staleness_budget_ns(streams::CONTROLLER_STATUS.spec),
                )
                .context("opening controller/status")?,
            screws: node
                .publisher(&streams::VISION_SCREWS)
                .context("opening vision/screws")?,
        })
    }

    /// Until an image arrives (on simulated time: or a pending table falls due).
    fn wait(&self, clock: &mut Clock, due: Option<u64>) -> anyhow::Result<()> {
        if clock.is_sim() {
            match clock.sleep_until(due.unwrap_or(u64::MAX), true) {
                Ok(_) | Err(ClockStop::Interrupted) => {}
                Err(stop) => anyhow::bail!("{stop}"),
            }
        } else {
            self.wait.wait(WAIT);
        }
        Ok(())
    }
}

/// Publishes the hole table of the image captured at `source_ns`, with the header flags its
/// inputs handed down (`inherited`).
fn publish_table(
    screws: &mut Publisher<ScrewTable>,
    vision: &ScrewVision,
    source_ns: u64,
    inherited: u32,
) {
    if let Err(e) = screws.publish_derived(source_ns, inherited, |t| vision.write_table(t)) {
        warn!("vision/screws not published: {e}");
    }
}

/// The pipeline, the table waiting for its publication time, and the warnings' limits.
struct Work {
    vision: ScrewVision,
    delay_ns: u64,
    /// A computed table not yet published: (due time, the image's capture time).
    pending: Option<(u64, u64)>,
    failed: WarnLimiter,
    invalid_warn: WarnLimiter,
    invalid_reported: u64,
    inherited: Inherited,
}

impl Work {
    fn new(vision: ScrewVision, delay_ns: u64) -> Work {
        Work {
            vision,
            delay_ns,
            pending: None,
            failed: WarnLimiter::new(WARN_PERIOD_NS),
            invalid_warn: WarnLimiter::new(WARN_PERIOD_NS),
            invalid_reported: 0,
            inherited: Inherited::default(),
        }
    }

    fn pending_due(&self) -> Option<u64> {
        self.pending.map(|(due, _)| due)
    }

    /// Publishes a table that fell due, then takes every image that arrived.
    fn step(&mut self, ports: &mut Ports, now: u64) {
        if let Some((due, source_ns)) = self.pending {
            if now >= due {
                let flags = self.inherited.flags();
                publish_table(&mut ports.screws, &self.vision, source_ns, flags);
                self.pending = None;
            }
        }
        ports.status.poll(now);
        let mask = ports.status.sample().map_or(0, |s| s.tightened_mask);
        let status_flags = ports.status.sample().map_or(0, |s| s.header.flags);
        self.inherited
            .see("screw vision", "controller/status", status_flags);
        let Ports { images, screws, .. } = ports;
        let Work {
            vision,
            delay_ns,
            pending,
            failed,
            inherited,
            ..
        } = self;
        images.drain(now, |image| {
            if let Some((_, source_ns)) = pending.take() {
                // A new image before the last table was due: that table goes out now.
                publish_table(screws, vision, source_ns, inherited.flags());
            }
            inherited.see("screw vision", "camera/image", image.header.flags);
            match vision.step(image, mask) {
                Ok(_) if *delay_ns == 0 => publish_table(
                    screws,
                    vision,
                    image.header.source_time_ns,
                    inherited.flags(),
                ),
                Ok(_) => *pending = Some((now + *delay_ns, image.header.source_time_ns)),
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
        self.report_rejected(images, now);
    }

    /// The runtime validates every frame (size, encoding, stride, finite q) and drops bad
    /// ones; vision has no latch, so it reports them, and changes or restarts of the camera.
    fn report_rejected(&mut self, images: &Every<CameraImage>, now: u64) {
        let c = images.counters();
        if c.anomalies() <= self.invalid_reported || self.invalid_warn.allow(now).is_none() {
            return;
        }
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
        self.invalid_reported = c.anomalies();
    }
}
