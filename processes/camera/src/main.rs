//! cell-camera: publishes camera/image, stamped with the capture instant and the q at capture.
use anyhow::{bail, Context};
use cell_camera::cli::{Args, Source};
use cell_camera::gate::{q_at_capture, FrameCounters, RateLimit, SkipReason};
use cell_camera::{CaptureInput, CaptureScene, FrameSource, OpenCvCapture, RenderSetup, SimSource};
use cell_runtime::clock::{now_ns, Clock, Ticker};
use cell_runtime::ports::{Latest, Publisher};
use cell_runtime::process::{Flow, Process};
use cell_runtime::signals::StuckSwitch;
use cell_runtime::{cli, sim_clock::Rank};
use shared_types::config::ClockKind;
use shared_types::samples::{
    encoding, CameraImage, RobotState, WorldTruth, IMAGE_HEIGHT, IMAGE_WIDTH,
};
use shared_types::streams;
use std::process::ExitCode;

fn open_source(
    args: &Args,
    config: &shared_types::config::CellConfig,
) -> anyhow::Result<Box<dyn FrameSource>> {
    Ok(match args.source {
        Source::Sim => {
            let (path, scenario) = cli::sim_scenario(args.scenario.as_deref())?;
            let setup = RenderSetup::from_scenario(&scenario, &config.calibration.tool_in_flange);
            let simulated = args.cell.clock() == ClockKind::Sim;
            Box::new(
                SimSource::new(setup, simulated).with_context(|| format!("{}", path.display()))?,
            )
        }
        Source::Opencv => {
            cli::device_needs_realtime(args.cell.clock(), "opencv")?;
            let input = match (args.device, &args.file) {
                (Some(i), _) => CaptureInput::Device(i),
                (None, Some(f)) => CaptureInput::File(f.clone()),
                (None, None) => bail!("--source opencv needs --device N or --file PATH"),
            };
            Box::new(OpenCvCapture::open(input, args.resize)?)
        }
    })
}

/// The frame a stuck camera repeats (`--stuck-on-sigusr1`), with its capture time.
#[derive(Default)]
struct StuckFrame {
    frame: Option<Box<CameraImage>>,
    capture_ns: u64,
}

impl StuckFrame {
    fn hold(&mut self, image: &CameraImage, capture_ns: u64) {
        tracing::warn!("stuck: repeating the frame captured at {capture_ns} ns");
        let mut copy: Box<CameraImage> = bytemuck::zeroed_box();
        // Byte copies: a 786 KB frame never passes through the stack (NOTES section 4).
        bytemuck::bytes_of_mut(copy.as_mut()).copy_from_slice(bytemuck::bytes_of(image));
        (self.frame, self.capture_ns) = (Some(copy), capture_ns);
    }
}

fn main() -> ExitCode {
    cli::process_main::<Args>("cell-camera", run)
}

fn run(args: Args) -> anyhow::Result<()> {
    if !(args.rate.is_finite() && (1.0..=1000.0).contains(&args.rate)) {
        bail!("--rate {} is outside [1, 1000] Hz", args.rate);
    }
    let cell = Process::start(&args.cell, "camera")?;
    let mut source = open_source(&args, &cell.config)?;
    let mut ports = Ports::open(&cell, source.needs_truth())?;
    let (period, mut clock) = match args.source {
        Source::Sim => (
            streams::CAMERA_IMAGE.spec.period_ns(),
            cell.join_clock(Rank::Camera, &[])?,
        ),
        Source::Opencv => ((1e9 / args.rate).round() as u64, Clock::realtime()),
    };
    // On simulated time the exposure and read-out take the configured time; on real time
    // they take what they take.
    let latency_ns = match clock.is_sim() {
        true => (cell.config.sim.camera_latency_ms * 1e6).round() as u64,
        false => 0,
    };
    let mut frames = Frames::new(StuckSwitch::install(args.stuck_on_sigusr1)?, latency_ns);
    let mut timer = source.paced_by_caller().then(|| Ticker::new(period));
    let ready = serde_json::json!({"source": format!("{:?}", args.source)});
    cell.run_until_shutdown(Some(ready), || {
        if let Some(timer) = timer.as_mut() {
            timer.wait(&mut clock)?;
        }
        frames.step(source.as_mut(), &mut ports, &mut clock)
    })?;
    let c = frames.counters;
    cell.stopped(Some(serde_json::json!({"published": c.published,
        "no_robot_state": c.no_robot_state, "robot_state_stale": c.robot_state_stale,
        "source_not_ready": c.source_not_ready})));
    Ok(())
}

/// The camera's ports: the joints at capture, the truth a simulated source renders, and the
/// frames out.
struct Ports {
    state: Latest<RobotState>,
    truth: Option<Latest<WorldTruth>>,
    images: Publisher<CameraImage>,
}

impl Ports {
    fn open(cell: &Process, needs_truth: bool) -> anyhow::Result<Ports> {
        let node = &cell.node;
        let budget = cell.config.staleness_budget_ns(streams::ROBOT_STATE.spec);
        let state = node
            .latest(&streams::ROBOT_STATE, budget)
            .context("opening robot/state")?;
        let truth = match needs_truth {
            true => Some(
                node.latest(&streams::WORLD_TRUTH, None)
                    .context("opening world/truth")?,
            ),
            false => None,
        };
        let images = node
            .publisher(&streams::CAMERA_IMAGE)
            .context("opening camera/image")?;
        Ok(Ports {
            state,
            truth,
            images,
        })
    }
}

/// One frame after another: grabbed, stamped with the joints at capture, written, published;
/// or repeated while the camera is stuck on purpose.
struct Frames {
    stuck_switch: StuckSwitch,
    stuck: StuckFrame,
    latency_ns: u64,
    counters: FrameCounters,
    warn: RateLimit,
}

impl Frames {
    fn new(stuck_switch: StuckSwitch, latency_ns: u64) -> Frames {
        Frames {
            stuck_switch,
            stuck: StuckFrame::default(),
            latency_ns,
            counters: FrameCounters::default(),
            warn: RateLimit::new(1_000_000_000),
        }
    }

    fn step(
        &mut self,
        source: &mut dyn FrameSource,
        ports: &mut Ports,
        clock: &mut Clock,
    ) -> anyhow::Result<Flow> {
        let Some(capture_ns) = source.grab(&now_ns)? else {
            return Ok(Flow::Stop);
        };
        let stuck_now = self.stuck_switch.stuck();
        if !stuck_now {
            self.stuck.frame = None;
        }
        if let Some(frame) = &self.stuck.frame {
            let sent = ports.images.publish(self.stuck.capture_ns, |image| {
                bytemuck::bytes_of_mut(image).copy_from_slice(bytemuck::bytes_of(frame.as_ref()))
            });
            if let Err(e) = sent {
                tracing::warn!("camera/image not sent: {e}");
            }
            return Ok(Flow::Continue);
        }
        let now = now_ns();
        let freshness = ports.state.poll(now);
        let truth_sample = ports.truth.as_mut().and_then(|t| {
            t.poll(now);
            t.sample()
        });
        let prepared = q_at_capture(freshness, ports.state.sample().map(|s| &s.q)).and_then(|q| {
            let scene = CaptureScene {
                time_ns: capture_ns,
                q: &q,
                truth: truth_sample,
            };
            source.prepare(&scene).map(|()| q).map_err(|e| {
                tracing::debug!("frame not prepared: {e}");
                SkipReason::SourceNotReady
            })
        });
        let q = match prepared {
            Ok(q) => q,
            Err(reason) => {
                self.counters.skip(reason);
                if let Some(held) = self.warn.allow(now) {
                    tracing::warn!("frame skipped: {} ({held} more held back)", reason.name());
                }
                return Ok(Flow::Continue);
            }
        };
        if self.latency_ns > 0 {
            clock.sleep_until(capture_ns + self.latency_ns, false)?;
        }
        let stuck = &mut self.stuck;
        let sent = ports.images.publish(capture_ns, |image| {
            image.q_at_capture = q;
            (image.width, image.height, image.stride) =
                (IMAGE_WIDTH as u32, IMAGE_HEIGHT as u32, IMAGE_WIDTH as u32);
            image.encoding = encoding::MONO8;
            source.write(&mut image.pixels);
            if stuck_now {
                stuck.hold(image, capture_ns);
            }
        });
        match sent {
            Ok(_) => self.counters.published += 1,
            Err(e) => tracing::warn!("camera/image not sent: {e}"),
        }
        Ok(Flow::Continue)
    }
}
