//! What `cell run` watches while the cell works: mode transitions, screw events, fault
//! halts and the controller's loop statistics, read from the streams like any tool would.
//! It prints a line per event and produces `summary.json`.

use super::motion::MotionLog;
use super::names::ScrewNames;
use cell_runtime::node::CellNode;
use cell_runtime::ports::{Every, PortOpenError};
use serde::Serialize;
use shared_types::samples::{
    contact, halt_reason_name, ControllerStatus, HoleEvent, HoleWatch, LatchEvent, LatchWatch,
    Mode, ScrewTable, SupervisorMode, TransitionReason, WorldTruth, LATENCY_BUCKETS,
};
use shared_types::streams;

/// One mode change.
#[derive(Debug, Clone, Serialize)]
pub struct Transition {
    /// Seconds since the run started.
    pub t: f64,
    /// Previous mode.
    pub from: &'static str,
    /// New mode.
    pub to: &'static str,
    /// Why.
    pub reason: String,
    /// Vision's hole of the new SA or CT, or of the one left.
    pub vision_hole: Option<u32>,
}

/// A touched screw.
#[derive(Debug, Clone, Serialize)]
pub struct Touch {
    /// Seconds since the run started.
    pub t: f64,
    /// The world's hole id.
    pub true_hole: u32,
    /// Vision's id of the same hole, if vision has seen it.
    pub vision_hole: Option<u32>,
    /// Tool/screw axis offset at the touch [mm].
    pub offset_mm: f64,
    /// Tool tip minus hole centre in the flank plane, base x and z, at the touch [mm].
    pub offset_xz_mm: [f64; 2],
}

/// A latched fault halt of the controller.
#[derive(Debug, Clone, Serialize)]
pub struct FaultHalt {
    /// Seconds since the run started.
    pub t: f64,
    /// The halt reason.
    pub reason: String,
}

/// Loop statistics of the controller over the run, on the cell's clock.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ControllerSummary {
    /// Tick rate on the cell's clock [Hz].
    pub rate_hz: f64,
    /// Ticks run.
    pub ticks: u64,
}

/// The controller loop's wall-clock figures over the run.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ControllerWall {
    /// Overruns reported by the controller.
    pub overruns: u64,
    /// Wake-up latency p99 (upper bound of its histogram bucket) [us].
    pub wakeup_p99_us: f64,
    /// Compute time p99 over the ticks seen [us].
    pub step_p99_us: f64,
}

/// Reads the streams of a running cell into a [`RunLog`].
pub struct Observer {
    modes: Every<SupervisorMode>,
    status: Every<ControllerStatus>,
    truth: Every<WorldTruth>,
    screws: Every<ScrewTable>,
    /// What was seen.
    pub log: RunLog,
}

impl std::ops::Deref for Observer {
    type Target = RunLog;
    fn deref(&self) -> &RunLog {
        &self.log
    }
}

/// What a run did, from its supervisor/mode, controller/status and world/truth samples: live
/// ([`Observer`]) or from a recording (`cell eval recording`).
pub struct RunLog {
    t0_ns: u64,
    mode: Mode,
    transitions_seen: u64,
    /// The supervisor is looking over a place (HA, reason `LookOver`).
    looking: bool,
    /// Mode changes.
    pub transitions: Vec<Transition>,
    /// Touched screws.
    pub touches: Vec<Touch>,
    /// Collisions (rising edges of a collision contact).
    pub collisions: u64,
    /// Fault halts (latch rising edges, start-up latch excluded).
    pub fault_halts: Vec<FaultHalt>,
    latch: LatchWatch,
    /// The newest controller status.
    pub last_status: Option<ControllerStatus>,
    first_status: Option<(u64, u64)>,
    compute_ns: Vec<u64>,
    holes: HoleWatch,
    last_contact: (u32, i32, [f64; 3]),
    /// How the arm moved while HA followed the hand.
    pub motion: MotionLog,
    /// One name per screw.
    pub names: ScrewNames,
    /// Vision's hole of the current SA or CT, or -1.
    target_hole: i32,
}

impl Observer {
    /// Opens the readers on `node`; `t0_ns` is the run's start.
    pub fn new(node: &CellNode, t0_ns: u64) -> Result<Observer, PortOpenError> {
        Ok(Observer {
            modes: node.every(&streams::SUPERVISOR_MODE)?,
            status: node.every(&streams::CONTROLLER_STATUS)?,
            truth: node.every(&streams::WORLD_TRUTH)?,
            screws: node.every(&streams::VISION_SCREWS)?,
            log: RunLog::new(t0_ns),
        })
    }

    /// Takes everything new; calls `say` with a line per event.
    pub fn poll(&mut self, now_ns: u64, say: &mut dyn FnMut(String)) {
        let mut modes = Vec::new();
        self.modes.drain(now_ns, |m| modes.push(*m));
        for m in modes {
            self.log.on_mode(&m, say);
        }
        let mut statuses = Vec::new();
        self.status.drain(now_ns, |s| statuses.push(*s));
        for s in statuses {
            self.log.on_status(&s, say);
        }
        let log = &mut self.log;
        self.screws.drain(now_ns, |t| log.on_table(t));
        let mut truths = Vec::new();
        self.truth.drain(now_ns, |w| truths.push(*w));
        for w in truths {
            self.log.on_truth(&w, say);
        }
    }
}

impl RunLog {
    /// Screws in their holes and never touched, as the truth shows now.
    pub fn untouched_screws(&self) -> usize {
        self.holes.untouched()
    }

    /// An empty log of a run that started at `t0_ns`.
    pub fn new(t0_ns: u64) -> RunLog {
        RunLog {
            t0_ns,
            mode: Mode::Halt,
            transitions_seen: 0,
            looking: false,
            transitions: Vec::new(),
            touches: Vec::new(),
            collisions: 0,
            fault_halts: Vec::new(),
            latch: LatchWatch::default(),
            last_status: None,
            first_status: None,
            compute_ns: Vec::new(),
            holes: HoleWatch::default(),
            last_contact: (contact::NONE, -1, [0.0; 3]),
            motion: MotionLog::default(),
            names: ScrewNames::default(),
            target_hole: -1,
        }
    }

    /// The run's start [ns].
    pub fn t0_ns(&self) -> u64 {
        self.t0_ns
    }

    fn t(&self, ns: u64) -> f64 {
        ns.saturating_sub(self.t0_ns) as f64 / 1e9
    }

    /// Takes a supervisor/mode sample.
    pub fn on_mode(&mut self, m: &SupervisorMode, say: &mut dyn FnMut(String)) {
        if Mode::from_wire(m.mode) == Some(Mode::HandApproach)
            && TransitionReason::from_wire(m.reason) != Some(TransitionReason::LookOver)
        {
            self.motion.on_target(m.hand_point);
        }
        if m.transition_count == self.transitions_seen && Mode::from_wire(m.mode) == Some(self.mode)
        {
            return;
        }
        self.transitions_seen = m.transition_count;
        let to = Mode::from_wire(m.mode).unwrap_or(Mode::Halt);
        let reason = TransitionReason::from_wire(m.reason);
        // HA towards a hand and HA towards a place to look over are different motions.
        let looking = reason == Some(TransitionReason::LookOver);
        if to == self.mode && looking == self.looking {
            return;
        }
        self.looking = looking;
        let reason = reason.map_or("?".into(), |r| format!("{r:?}"));
        let t = self.t(m.header.source_time_ns);
        let error = self.last_status.map_or(0.0, |s| {
            s.task_error.iter().map(|e| e * e).sum::<f64>().sqrt()
        });
        // The hole of the new SA or CT, or the one just left (`TighteningDone` has none).
        let (hole, what) = match (m.target_hole, self.target_hole) {
            (new, _) if new >= 0 => (Some(new as u32), ""),
            (_, left) if left >= 0 => (Some(left as u32), "left "),
            _ => (None, ""),
        };
        let hole_text = hole.map_or(String::new(), |h| {
            format!(": {what}{}", self.names.of_vision(h))
        });
        say(format!(
            "mode {} -> {} ({reason}){hole_text}, final error {error:.4}",
            self.mode.short_name(),
            to.short_name(),
        ));
        self.transitions.push(Transition {
            t,
            from: self.mode.short_name(),
            to: to.short_name(),
            reason,
            vision_hole: hole,
        });
        self.mode = to;
        self.target_hole = m.target_hole;
    }

    /// Takes a vision/screws sample.
    pub fn on_table(&mut self, t: &ScrewTable) {
        self.names.on_table(t);
    }

    /// Takes a controller/status sample.
    pub fn on_status(&mut self, s: &ControllerStatus, say: &mut dyn FnMut(String)) {
        self.first_status
            .get_or_insert((s.header.source_time_ns, s.ticks));
        self.compute_ns.push(s.compute_ns);
        if let Some(event) = self.latch.update(s) {
            let t = self.t(s.header.source_time_ns);
            match event {
                LatchEvent::Stopping => say("controller stopping".to_string()),
                LatchEvent::FaultHalt(r) => {
                    let reason = halt_reason_name(r);
                    say(format!("FAULT HALT: {reason}"));
                    self.fault_halts.push(FaultHalt { t, reason });
                }
                LatchEvent::AwaitingRearm => say("controller waiting for re-arm".to_string()),
                LatchEvent::Armed { .. } => say("controller armed".to_string()),
            }
        }
        self.last_status = Some(*s);
    }

    /// Takes a world/truth sample.
    pub fn on_truth(&mut self, w: &WorldTruth, say: &mut dyn FnMut(String)) {
        let t = self.t(w.header.source_time_ns);
        let following = self.mode == Mode::HandApproach && !self.looking;
        let hand = (w.hand_present == 1).then_some(w.hand);
        self.motion
            .on_truth(w.header.source_time_ns, w.tool_tip, hand, following);
        self.names.on_truth(w);
        let (touches, holes, names) = (&mut self.touches, &mut self.holes, &mut self.names);
        holes.update(w, |event| match event {
            HoleEvent::Touched {
                hole,
                axis_offset_m,
                offset_xz_m,
            } => {
                let offset_mm = axis_offset_m * 1e3;
                say(format!(
                    "screw in {} touched, axis offset {offset_mm:.2} mm",
                    names.of_true(hole)
                ));
                touches.push(Touch {
                    t,
                    true_hole: hole,
                    vision_hole: names.vision_hole(hole),
                    offset_mm,
                    offset_xz_mm: offset_xz_m.map(|m| m * 1e3),
                });
            }
            HoleEvent::Inserted { hole } => {
                say(format!("screw inserted in {}", names.of_true(hole)))
            }
        });
        let now_contact = (w.contact, w.contact_hole, w.contact_position);
        if w.contact == contact::COLLISION && now_contact != self.last_contact {
            self.collisions += 1;
            let with = match u32::try_from(w.contact_hole) {
                Ok(hole) => format!("the screw in {}", self.names.of_true(hole)),
                Err(_) => "the flank".to_string(),
            };
            say(format!(
                "COLLISION with {with} at {}",
                cell_runtime::log::point_m(w.contact_position)
            ));
        }
        self.last_contact = now_contact;
    }

    /// The controller's loop statistics over the run.
    pub fn controller_summary(&self) -> ControllerSummary {
        let Some(last) = self.last_status else {
            return ControllerSummary::default();
        };
        let (t0, ticks0) = self.first_status.unwrap_or((0, 0));
        let dt = last.header.source_time_ns.saturating_sub(t0) as f64 / 1e9;
        ControllerSummary {
            rate_hz: if dt > 0.0 {
                (last.ticks - ticks0) as f64 / dt
            } else {
                0.0
            },
            ticks: last.ticks,
        }
    }

    /// The controller loop's wall-clock figures over the run.
    pub fn controller_wall(&self) -> ControllerWall {
        let Some(last) = self.last_status else {
            return ControllerWall::default();
        };
        let mut compute = self.compute_ns.clone();
        compute.sort_unstable();
        let p99 = compute
            .get(((compute.len().max(1) - 1) as f64 * 0.99) as usize)
            .copied()
            .unwrap_or(0);
        let buckets: &[u32; LATENCY_BUCKETS] = &last.wakeup_histogram;
        ControllerWall {
            overruns: last.overruns,
            wakeup_p99_us: cell_runtime::rt::LatencyHistogram::quantile_of(buckets, 0.99) as f64
                / 1e3,
            step_p99_us: p99 as f64 / 1e3,
        }
    }
}
