//! The live side of `cell top`: read-only ports on every stream of the table, in the tool
//! slots the table reserves, and the node list of the cell's prefix, folded into a
//! [`Snapshot`]. The monitor never joins the simulated clock's barrier and never cleans up
//! after dead nodes, so it does not change the cell it looks at.

use super::model::*;
use crate::stats::percentile;
use anyhow::{Context, Result};
use cell_runtime::clock::now_ns;
use cell_runtime::liveness::Liveness;
use cell_runtime::node::{CellNode, IpcSettings};
use cell_runtime::ports::{Every, Publisher, ReadCounters};
use cell_runtime::rt::LatencyHistogram;
use cell_runtime::sim_clock::{SimClock, EPOCH_NS};
use shared_types::config::CellConfig;
use shared_types::samples::*;
use shared_types::streams::{self, Stream, StreamSpec};
use std::collections::VecDeque;

/// Rates and compute percentiles are taken over this much cell time: the last second.
pub const WINDOW_NS: u64 = 1_000_000_000;

/// One stream: an every-sample reader (so no sample is held, and a big frame is never
/// copied: only its header is kept), the newest header and the rate window.
struct Port<T: Payload> {
    every: Every<T>,
    budget_ns: Option<u64>,
    newest: Option<SampleHeader>,
    rate: RateWindow,
}

impl<T: Payload> Port<T> {
    fn open(node: &CellNode, stream: &Stream<T>, config: &CellConfig) -> Result<Port<T>> {
        Ok(Port {
            every: node
                .every(stream)
                .with_context(|| format!("opening {}", stream.spec.name))?,
            budget_ns: config.staleness_budget_ns(stream.spec),
            newest: None,
            rate: RateWindow::new(WINDOW_NS),
        })
    }

    /// Takes every pending sample, handing each to `keep`.
    fn drain(&mut self, now: u64, mut keep: impl FnMut(&T)) {
        let newest = &mut self.newest;
        self.every.drain(now, |sample| {
            *newest = Some(*sample.header());
            keep(sample);
        });
        if let Some(h) = self.newest {
            self.rate.note(h.publish_time_ns, h.sequence);
        }
    }
}

/// What every port answers, whatever its payload.
trait StreamPort {
    fn spec(&self) -> &'static StreamSpec;
    fn counters(&self) -> ReadCounters;
    fn budget_ns(&self) -> Option<u64>;
    fn newest(&self) -> Option<SampleHeader>;
    fn rate(&mut self) -> &mut RateWindow;
}

impl<T: Payload> StreamPort for Port<T> {
    fn spec(&self) -> &'static StreamSpec {
        self.every.spec()
    }
    fn counters(&self) -> ReadCounters {
        self.every.counters()
    }
    fn budget_ns(&self) -> Option<u64> {
        self.budget_ns
    }
    fn newest(&self) -> Option<SampleHeader> {
        self.newest
    }
    fn rate(&mut self) -> &mut RateWindow {
        &mut self.rate
    }
}

struct Ports {
    robot_state: Port<RobotState>,
    robot_command: Port<RobotCommand>,
    camera_image: Port<CameraImage>,
    kinect_skeleton: Port<KinectSkeleton>,
    vision_screws: Port<ScrewTable>,
    supervisor_mode: Port<SupervisorMode>,
    controller_status: Port<ControllerStatus>,
    operator_rearm: Port<RearmRequest>,
    world_truth: Port<WorldTruth>,
}

impl Ports {
    /// In the order of the stream table.
    fn all(&mut self) -> [&mut dyn StreamPort; 9] {
        [
            &mut self.robot_state,
            &mut self.robot_command,
            &mut self.camera_image,
            &mut self.kinect_skeleton,
            &mut self.vision_screws,
            &mut self.supervisor_mode,
            &mut self.controller_status,
            &mut self.operator_rearm,
            &mut self.world_truth,
        ]
    }
}

/// A monitor attached to one running cell.
pub struct CellWatch {
    config: CellConfig,
    ipc: IpcSettings,
    sim: Option<SimClock>,
    node: CellNode,
    liveness: Liveness,
    ports: Ports,
    rearm: Option<Publisher<RearmRequest>>,
    since_ns: u64,
    book: ProcessBook,
    status: Option<ControllerStatus>,
    compute: VecDeque<(u64, u64)>,
    mode: Option<SupervisorMode>,
    skeleton_tracked: bool,
    screws: Option<Box<ScrewTable>>,
}

impl CellWatch {
    /// Opens a reader on every stream of the table under `ipc`, and a re-arm publisher only
    /// when `allow_rearm`. The process must already be on the cell's clock
    /// ([`cell_runtime::clock::follow_cell`]).
    pub fn attach(config: CellConfig, ipc: IpcSettings, allow_rearm: bool) -> Result<CellWatch> {
        let node = CellNode::create(&format!("top-{}", std::process::id()), &ipc)?;
        let c = &config;
        let ports = Ports {
            robot_state: Port::open(&node, &streams::ROBOT_STATE, c)?,
            robot_command: Port::open(&node, &streams::ROBOT_COMMAND, c)?,
            camera_image: Port::open(&node, &streams::CAMERA_IMAGE, c)?,
            kinect_skeleton: Port::open(&node, &streams::KINECT_SKELETON, c)?,
            vision_screws: Port::open(&node, &streams::VISION_SCREWS, c)?,
            supervisor_mode: Port::open(&node, &streams::SUPERVISOR_MODE, c)?,
            controller_status: Port::open(&node, &streams::CONTROLLER_STATUS, c)?,
            operator_rearm: Port::open(&node, &streams::OPERATOR_REARM, c)?,
            world_truth: Port::open(&node, &streams::WORLD_TRUTH, c)?,
        };
        let rearm = match allow_rearm {
            true => Some(
                node.publisher(&streams::OPERATOR_REARM)
                    .context("opening operator/rearm")?,
            ),
            false => None,
        };
        Ok(CellWatch {
            liveness: Liveness::of(&node)?,
            sim: cell_runtime::clock::simulated(),
            since_ns: now_ns(),
            config,
            ipc,
            node,
            ports,
            rearm,
            book: ProcessBook::default(),
            status: None,
            compute: VecDeque::new(),
            mode: None,
            skeleton_tracked: false,
            screws: None,
        })
    }

    /// Takes everything pending on every stream and lists the nodes once.
    pub fn poll(&mut self) {
        let now = now_ns();
        let p = &mut self.ports;
        p.robot_state.drain(now, |_| {});
        p.robot_command.drain(now, |_| {});
        p.camera_image.drain(now, |_| {});
        p.world_truth.drain(now, |_| {});
        p.operator_rearm.drain(now, |_| {});
        let tracked = &mut self.skeleton_tracked;
        p.kinect_skeleton.drain(now, |s| *tracked = s.tracked == 1);
        let mode = &mut self.mode;
        p.supervisor_mode.drain(now, |m| *mode = Some(*m));
        let screws = &mut self.screws;
        p.vision_screws.drain(now, |t| match screws {
            Some(kept) => **kept = *t,
            None => *screws = Some(Box::new(*t)),
        });
        let (status, compute) = (&mut self.status, &mut self.compute);
        p.controller_status.drain(now, |s| {
            *status = Some(*s);
            compute.push_back((s.header.source_time_ns, s.compute_ns));
        });
        let start = now.saturating_sub(WINDOW_NS);
        while self.compute.front().is_some_and(|&(t, _)| t < start) {
            self.compute.pop_front();
        }
        let nodes = self.liveness.list();
        let own = self.node.name();
        self.book.update(
            nodes
                .alive
                .iter()
                .filter(|n| n.name != own)
                .map(|n| (n.name.as_str(), n.pid)),
            nodes.dead.iter().map(|n| (n.name.as_str(), n.pid)),
        );
    }

    /// The simulated clock's owner is gone (the run ended): cell time stands still.
    pub fn clock_stopped(&self) -> bool {
        self.sim.is_some_and(|c| c.owner_gone())
    }

    /// Asks the controller to clear the latch it reports now, as `cell rearm` does; the
    /// controller honours it only while every input is healthy. Returns what was asked.
    pub fn request_rearm(&mut self) -> Result<Option<HaltReason>> {
        let Some(publisher) = &mut self.rearm else {
            anyhow::bail!("re-arming is off: start cell top with --allow-rearm");
        };
        let Some(latch) = self.status.as_ref().and_then(ControllerStatus::latched) else {
            return Ok(None);
        };
        publisher.publish(now_ns(), |r| r.fill(latch))?;
        Ok(Some(latch))
    }

    /// What the monitor sees now.
    pub fn snapshot(&mut self) -> Snapshot {
        let now = now_ns();
        let since = self.since_ns;
        let book = &self.book;
        let expected: Vec<&str> = self
            .config
            .launcher
            .processes
            .iter()
            .map(|p| p.name.as_str())
            .collect();
        let streams = self
            .ports
            .all()
            .into_iter()
            .map(|port| stream_row(port, now, since, book, &expected))
            .collect();
        Snapshot {
            iox_root: self.ipc.root_path.clone(),
            iox_prefix: self.ipc.prefix.clone(),
            waiting: false,
            clock: ClockView {
                kind: if self.sim.is_some() {
                    "sim"
                } else {
                    "realtime"
                },
                now_s: now.saturating_sub(if self.sim.is_some() { EPOCH_NS } else { 0 }) as f64
                    / 1e9,
                stopped: self.clock_stopped(),
            },
            streams,
            controller: self.status.as_ref().map(|s| self.controller_view(s)),
            supervisor: self.mode.as_ref().map(|m| SupervisorView {
                mode: mode_name(m.mode),
                reason: TransitionReason::from_wire(m.reason)
                    .map_or_else(|| format!("#{}", m.reason), |r| format!("{r:?}")),
                transitions: m.transition_count,
                mode_for_s: now.saturating_sub(m.mode_since_ns) as f64 / 1e9,
            }),
            screws: self.screws.as_deref().map(|t| self.screw_view(t)),
            processes: self.book.rows().to_vec(),
        }
    }

    fn controller_view(&self, s: &ControllerStatus) -> ControllerView {
        let mut compute: Vec<f64> = self.compute.iter().map(|&(_, c)| c as f64).collect();
        compute.sort_by(f64::total_cmp);
        let p99 = percentile(&compute, 0.99);
        ControllerView {
            mode: mode_name(s.mode),
            halt_latched: s.latched().map(|r| format!("{r:?}")),
            target_hole: s.target_hole,
            ticks: s.ticks,
            overruns: s.overruns,
            wakeup_histogram: s.wakeup_histogram.to_vec(),
            wakeup_p99_us: LatencyHistogram::quantile_of(&s.wakeup_histogram, 0.99) as f64 / 1e3,
            compute_p99_us: (!p99.is_nan()).then_some(p99 / 1e3),
            period_us: 1e6 / self.config.controller.rate_hz,
            refused_rearms: s.refused_rearms,
            last_refusal: Refusal::from_wire(s.last_refusal)
                .map_or_else(|| format!("#{}", s.last_refusal), |r| format!("{r:?}")),
            realtime: RealtimeView::of(&s.rt),
        }
    }

    fn screw_view(&self, t: &ScrewTable) -> ScrewView {
        let holes = &t.holes[..(t.hole_count as usize).min(MAX_HOLES)];
        ScrewView {
            holes: holes
                .iter()
                .map(|h| HoleRow {
                    id: h.id,
                    state: HoleState::from_wire(h.state)
                        .map_or_else(|| format!("#{}", h.state), |s| format!("{s:?}"))
                        .to_lowercase(),
                    position_m: h.base_position,
                })
                .collect(),
            target_hole: usize::try_from(t.target)
                .ok()
                .and_then(|i| holes.get(i))
                .map(|h| h.id),
            // The supervisor's validated hand point; before any, it is the base origin,
            // where no hand can be.
            hand_m: self
                .mode
                .map(|m| m.hand_point)
                .filter(|p| self.skeleton_tracked && *p != [0.0; 3]),
        }
    }
}

fn mode_name(wire: u32) -> String {
    Mode::from_wire(wire).map_or_else(|| format!("#{wire}"), |m| m.short_name().to_string())
}

fn stream_row(
    port: &mut dyn StreamPort,
    now: u64,
    since: u64,
    book: &ProcessBook,
    expected: &[&str],
) -> StreamRow {
    let spec = port.spec();
    let newest = port.newest();
    let age_ns = now.saturating_sub(newest.map_or(since, |h| h.publish_time_ns));
    let c = port.counters();
    StreamRow {
        name: spec.name,
        publisher: spec.publisher,
        publisher_alive: expected
            .contains(&spec.publisher)
            .then(|| book.alive(spec.publisher)),
        rate_hz: port.rate().rate_hz(now),
        table_rate_hz: spec.rate_hz,
        age_ms: age_ns as f64 / 1e6,
        no_sample: newest.is_none(),
        budget_ms: port.budget_ns().map(|b| b as f64 / 1e6),
        level: age_level(age_ns, port.budget_ns()),
        data_age_ms: newest
            .filter(|_| spec.carries_sensor_time)
            .map(|h| now.saturating_sub(h.source_time_ns) as f64 / 1e6),
        invalid: c.invalid,
        out_of_order: c.out_of_order,
        publisher_changes: c.publisher_changes,
        publisher_restarts: c.publisher_restarts,
    }
}
