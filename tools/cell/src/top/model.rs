//! What `cell top` shows, as plain data: one [`Snapshot`] of a running cell, and the
//! judgements behind its colours (age against budget, rate over the last second, who is
//! alive). Nothing here touches shared memory, so all of it is unit-tested.

use serde::Serialize;
use shared_types::samples::{RtRefusal, RtReport};
use std::collections::VecDeque;

/// How the newest sample's age stands against its stream's staleness budget.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AgeLevel {
    /// Within half the budget.
    Fresh,
    /// Over half the budget, within it.
    Warn,
    /// Over the budget.
    Over,
    /// The stream has no budget.
    Unjudged,
}

/// Judges `age_ns` against `budget_ns`: green up to half the budget, yellow up to it, red
/// beyond: yellow warns before a stream goes stale.
pub fn age_level(age_ns: u64, budget_ns: Option<u64>) -> AgeLevel {
    match budget_ns {
        None => AgeLevel::Unjudged,
        Some(budget) if age_ns > budget => AgeLevel::Over,
        Some(budget) if 2 * age_ns > budget => AgeLevel::Warn,
        Some(_) => AgeLevel::Fresh,
    }
}

/// A stream's publish rate over the last window of cell time, from the sequence numbers of
/// the newest sample seen at each poll. Counting sequence numbers, not samples received,
/// means a sample the monitor itself missed still counts: the rate is the publisher's.
#[derive(Debug, Clone)]
pub struct RateWindow {
    window_ns: u64,
    /// (publish time, sequence) of the newest sample at each poll that brought one.
    seen: VecDeque<(u64, u64)>,
}

impl RateWindow {
    /// A window of `window_ns` of cell time.
    pub fn new(window_ns: u64) -> RateWindow {
        RateWindow {
            window_ns,
            seen: VecDeque::new(),
        }
    }

    /// Notes the newest sample. A sequence that goes back (a restarted publisher numbers
    /// from 0 again) starts the window afresh.
    pub fn note(&mut self, publish_ns: u64, sequence: u64) {
        match self.seen.back() {
            Some(&(_, last)) if sequence == last => return,
            Some(&(_, last)) if sequence < last => self.seen.clear(),
            _ => {}
        }
        self.seen.push_back((publish_ns, sequence));
    }

    /// Samples per second published between the newest sample seen at or before the window's
    /// start (or the first one seen) and `now_ns`. `None` until two samples were seen; a
    /// publisher that went silent falls towards 0.
    pub fn rate_hz(&mut self, now_ns: u64) -> Option<f64> {
        let start = now_ns.saturating_sub(self.window_ns);
        while self.seen.len() >= 2 && self.seen[1].0 <= start {
            self.seen.pop_front();
        }
        let (&(t0, s0), &(_, s1)) = (self.seen.front()?, self.seen.back()?);
        if self.seen.len() < 2 {
            return (t0 <= start).then_some(0.0);
        }
        let span = now_ns.saturating_sub(t0);
        (span > 0).then(|| (s1 - s0) as f64 * 1e9 / span as f64)
    }
}

/// One stream of the table, as the monitor sees it.
#[derive(Debug, Clone, Serialize)]
pub struct StreamRow {
    /// Service name.
    pub name: &'static str,
    /// The process that publishes it (the stream table's).
    pub publisher: &'static str,
    /// Whether a node of the publisher is alive; `None` where the publisher is not one of
    /// the cell's processes (`cell rearm`).
    pub publisher_alive: Option<bool>,
    /// Publish rate over the last second of cell time [Hz], once known.
    pub rate_hz: Option<f64>,
    /// The table's nominal rate [Hz].
    pub table_rate_hz: f64,
    /// Time since the newest sample was published [ms]; with no sample yet, the time since
    /// the monitor began to watch (the age is at least that).
    pub age_ms: f64,
    /// No sample seen yet: `age_ms` is a lower bound.
    pub no_sample: bool,
    /// The staleness budget in force [ms] (config, else the table).
    pub budget_ms: Option<f64>,
    /// `age_ms` against `budget_ms`.
    pub level: AgeLevel,
    /// Time since the sensor captured the data behind the newest sample [ms], for streams
    /// that carry sensor data.
    pub data_age_ms: Option<f64>,
    /// Samples that failed validation or came from the future.
    pub invalid: u64,
    /// Samples whose sequence went back.
    pub out_of_order: u64,
    /// A second publisher appeared while the first was live.
    pub publisher_changes: u64,
    /// The publisher restarted.
    pub publisher_restarts: u64,
}

impl StreamRow {
    /// Why this input is unhealthy, if it is: past its budget, or its publisher dead.
    pub fn unhealthy(&self) -> Option<String> {
        if self.publisher_alive == Some(false) {
            return Some(format!("{}: {} is dead", self.name, self.publisher));
        }
        (self.level == AgeLevel::Over).then(|| {
            format!(
                "{}: {}{:.0} ms old (budget {:.0} ms)",
                self.name,
                if self.no_sample {
                    "no sample, over "
                } else {
                    ""
                },
                self.age_ms,
                self.budget_ms.unwrap_or(0.0)
            )
        })
    }
}

/// The controller, from controller/status.
#[derive(Debug, Clone, Serialize)]
pub struct ControllerView {
    /// The mode it ran on its newest tick.
    pub mode: String,
    /// The latched fault halt's reason, or `None`.
    pub halt_latched: Option<String>,
    /// The hole being approached or tightened, or -1.
    pub target_hole: i32,
    /// Loop ticks since start.
    pub ticks: u64,
    /// Ticks late by a whole period or whose compute overran it.
    pub overruns: u64,
    /// Wake-up latency histogram since start (bucket i: [2^i, 2^(i+1)) us).
    pub wakeup_histogram: Vec<u32>,
    /// Upper edge of the bucket holding the wake-up p99 [us].
    pub wakeup_p99_us: f64,
    /// Compute p99 over the ticks seen in the last second [us].
    pub compute_p99_us: Option<f64>,
    /// The loop period [us].
    pub period_us: f64,
    /// Re-arms refused so far.
    pub refused_rearms: u64,
    /// What it refused last.
    pub last_refusal: String,
    /// Its control thread's real-time set-up.
    pub realtime: RealtimeView,
}

/// The control thread's real-time set-up, from controller/status.
#[derive(Debug, Clone, Serialize)]
pub struct RealtimeView {
    /// Scheduling policy, as `chrt` names it.
    pub policy: String,
    /// Real-time priority (0 under SCHED_OTHER).
    pub priority: i32,
    /// Whether all of its memory is locked.
    pub memory_locked: bool,
    /// The CPUs it may run on, `0-1` or `1`.
    pub cpus: String,
    /// Each refused step, why, and the setting that fixes it.
    pub refused: Vec<RtRefusalView>,
}

/// A real-time set-up step the kernel refused.
#[derive(Debug, Clone, Serialize)]
pub struct RtRefusalView {
    /// `SCHED_FIFO` or `mlockall`.
    pub step: &'static str,
    /// The diagnosis.
    pub reason: String,
    /// What to change, in an integrator's words.
    pub remedy: &'static str,
}

impl RealtimeView {
    /// The view of a controller's [`RtReport`].
    pub fn of(rt: &RtReport) -> RealtimeView {
        let refused = [
            ("SCHED_FIFO", rt.fifo_refusal),
            ("mlockall", rt.memory_refusal),
        ]
        .into_iter()
        .filter(|&(_, code)| code != 0)
        .map(|(step, code)| {
            let refusal = RtRefusal::from_wire(code).unwrap_or(RtRefusal::Other);
            RtRefusalView {
                step,
                reason: format!("{refusal:?}"),
                remedy: refusal.remedy(),
            }
        })
        .collect();
        RealtimeView {
            policy: rt.policy_name(),
            priority: rt.priority,
            memory_locked: rt.memory_locked == 1,
            cpus: rt.cpu_list(),
            refused,
        }
    }
}

/// The supervisor's last decision, from supervisor/mode.
#[derive(Debug, Clone, Serialize)]
pub struct SupervisorView {
    /// The mode it asks for.
    pub mode: String,
    /// Why it last changed mode.
    pub reason: String,
    /// Changes so far.
    pub transitions: u64,
    /// How long the mode has lasted [s, cell time].
    pub mode_for_s: f64,
}

/// One hole of screw vision's table.
#[derive(Debug, Clone, Serialize)]
pub struct HoleRow {
    /// Stable hole id.
    pub id: u32,
    /// empty, inserted, tightened or occluded.
    pub state: String,
    /// Centre in frame B [m].
    pub position_m: [f64; 3],
}

/// Screw vision's table, the SA target and the operator's hand.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ScrewView {
    /// The holes.
    pub holes: Vec<HoleRow>,
    /// Id of the hole screw vision proposes (the newest untightened screw).
    pub target_hole: Option<u32>,
    /// The hand in frame B while the Kinect tracks it (the supervisor's HA target) [m].
    pub hand_m: Option<[f64; 3]>,
}

/// One iceoryx2 node of the cell's prefix.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ProcessRow {
    /// Node name.
    pub name: String,
    /// Its newest process id.
    pub pid: i32,
    /// Alive in the newest node list.
    pub alive: bool,
    /// Restarts seen by this monitor: new process ids under the name.
    pub restarts_seen: u32,
}

/// The nodes seen since the monitor started. A node that vanished from the list (someone
/// cleaned it up after its process died) stays, marked dead, so a kill is seen whoever
/// cleans up.
#[derive(Debug, Clone, Default)]
pub struct ProcessBook {
    rows: Vec<ProcessRow>,
}

impl ProcessBook {
    /// Takes in one node list: the live nodes and the dead ones not yet cleaned up.
    pub fn update<'a>(
        &mut self,
        alive: impl IntoIterator<Item = (&'a str, i32)>,
        dead: impl IntoIterator<Item = (&'a str, i32)>,
    ) {
        for row in &mut self.rows {
            row.alive = false;
        }
        for (name, pid) in alive {
            match self.rows.iter_mut().find(|r| r.name == name) {
                Some(row) if row.alive => {} // a second live node of the name: keep the first
                Some(row) => {
                    if row.pid != pid {
                        row.restarts_seen += 1;
                        row.pid = pid;
                    }
                    row.alive = true;
                }
                None => self.rows.push(ProcessRow {
                    name: name.to_string(),
                    pid,
                    alive: true,
                    restarts_seen: 0,
                }),
            }
        }
        for (name, pid) in dead {
            if !self.rows.iter().any(|r| r.name == name) {
                self.rows.push(ProcessRow {
                    name: name.to_string(),
                    pid,
                    alive: false,
                    restarts_seen: 0,
                });
            }
        }
    }

    /// Whether a live node belongs to `process`: its name, or its name and a dash (the
    /// controller publishes from `controller-out`).
    pub fn alive(&self, process: &str) -> bool {
        self.rows.iter().any(|r| {
            r.alive
                && (r.name == process
                    || r.name
                        .strip_prefix(process)
                        .is_some_and(|rest| rest.starts_with('-')))
        })
    }

    /// The rows, in the order first seen.
    pub fn rows(&self) -> &[ProcessRow] {
        &self.rows
    }
}

/// The clock the cell runs on, as the header shows it.
#[derive(Debug, Clone, Serialize)]
pub struct ClockView {
    /// `sim` or `realtime`.
    pub kind: &'static str,
    /// Now on that clock [s]: simulated time since the run began, or CLOCK_MONOTONIC.
    pub now_s: f64,
    /// The simulated clock's owner (world_sim) is gone: time stands still.
    pub stopped: bool,
}

/// One look at the cell: what `cell top` draws and `--once --json` prints.
#[derive(Debug, Clone, Serialize)]
pub struct Snapshot {
    /// The iceoryx2 root path.
    pub iox_root: String,
    /// The iceoryx2 prefix.
    pub iox_prefix: String,
    /// No node runs under the prefix yet: nothing else is filled.
    pub waiting: bool,
    /// The cell's clock.
    pub clock: ClockView,
    /// One row per stream of the table.
    pub streams: Vec<StreamRow>,
    /// The controller, once it published.
    pub controller: Option<ControllerView>,
    /// The supervisor, once it published.
    pub supervisor: Option<SupervisorView>,
    /// Screw vision's table, once it published.
    pub screws: Option<ScrewView>,
    /// The nodes of the prefix.
    pub processes: Vec<ProcessRow>,
}

impl Snapshot {
    /// Before the cell is there.
    pub fn waiting(iox_root: &str, iox_prefix: &str) -> Snapshot {
        Snapshot {
            iox_root: iox_root.to_string(),
            iox_prefix: iox_prefix.to_string(),
            waiting: true,
            clock: ClockView {
                kind: "none",
                now_s: 0.0,
                stopped: false,
            },
            streams: Vec::new(),
            controller: None,
            supervisor: None,
            screws: None,
            processes: Vec::new(),
        }
    }

    /// The controller's inputs that are unhealthy now, each with why: those whose staleness
    /// halts the controller always, or in the mode the supervisor asks for. A re-arm would be
    /// refused for them (the controller decides; this only warns).
    pub fn unhealthy_inputs(&self) -> Vec<String> {
        let asked = self.supervisor.as_ref().and_then(|s| {
            shared_types::samples::Mode::ALL
                .into_iter()
                .find(|m| m.short_name() == s.mode)
        });
        self.streams
            .iter()
            .filter(|s| {
                shared_types::streams::find(s.name).is_some_and(|spec| spec.halts_in(asked))
            })
            .filter_map(StreamRow::unhealthy)
            .collect()
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn ages_are_judged_against_half_the_budget_and_the_budget() {
        assert_eq!(age_level(99 * MS, Some(200 * MS)), AgeLevel::Fresh);
        assert_eq!(age_level(101 * MS, Some(200 * MS)), AgeLevel::Warn);
        assert_eq!(age_level(200 * MS, Some(200 * MS)), AgeLevel::Warn);
        assert_eq!(age_level(201 * MS, Some(200 * MS)), AgeLevel::Over);
        assert_eq!(age_level(10_000 * MS, None), AgeLevel::Unjudged);
    }

    #[test]
    fn the_rate_counts_sequence_numbers_and_falls_when_the_publisher_stops() {
        let mut rate = RateWindow::new(1000 * MS);
        assert_eq!(rate.rate_hz(0), None);
        // A 1 kHz publisher seen every 100 ms: the monitor misses 99 of 100 samples.
        for k in 0..=30u64 {
            rate.note(k * 100 * MS, k * 100);
        }
        let hz = rate.rate_hz(3000 * MS).unwrap();
        assert!((hz - 1000.0).abs() < 1e-9, "{hz}");
        // Silent since 3 s: at 3.5 s the last second held half the samples, after 4 s none.
        let half = rate.rate_hz(3500 * MS).unwrap();
        assert!((half - 500.0).abs() < 60.0, "{half}");
        assert_eq!(rate.rate_hz(4100 * MS), Some(0.0));
    }

    #[test]
    fn a_restarted_publisher_starts_the_rate_afresh() {
        let mut rate = RateWindow::new(1000 * MS);
        rate.note(0, 500);
        rate.note(100 * MS, 503);
        rate.note(200 * MS, 0);
        assert_eq!(
            rate.rate_hz(200 * MS),
            None,
            "one sample of the new publisher"
        );
        rate.note(300 * MS, 3);
        let hz = rate.rate_hz(300 * MS).unwrap();
        assert!((hz - 30.0).abs() < 1e-9, "{hz}");
    }

    #[test]
    fn the_book_keeps_dead_nodes_and_counts_new_pids_as_restarts() {
        let mut book = ProcessBook::default();
        book.update([("camera", 10), ("controller-out", 11)], []);
        assert!(book.alive("camera") && book.alive("controller"));
        assert!(!book.alive("control"), "a prefix of a name is not the name");
        // Killed and cleaned up by the launcher: gone from the list, still a row.
        book.update([("controller-out", 11)], []);
        assert!(!book.alive("camera"));
        assert_eq!(book.rows()[0].restarts_seen, 0);
        book.update([("camera", 12), ("controller-out", 11)], []);
        assert!(book.alive("camera"));
        assert_eq!(book.rows()[0].pid, 12);
        assert_eq!(book.rows()[0].restarts_seen, 1);
        // Dead, not cleaned up yet, never seen alive.
        book.update([], [("kinect", 13)]);
        assert_eq!(book.rows().len(), 3);
        assert!(book.rows().iter().all(|r| !r.alive));
    }

    /// A row of a healthy stream.
    pub(crate) fn row(name: &'static str, publisher: &'static str, rate: f64) -> StreamRow {
        let spec = shared_types::streams::find(name).unwrap();
        StreamRow {
            name,
            publisher,
            publisher_alive: Some(true),
            rate_hz: Some(rate),
            table_rate_hz: spec.rate_hz,
            age_ms: 1.0,
            no_sample: false,
            budget_ms: spec.staleness_budget_ms,
            level: age_level(MS, spec.staleness_budget_ns()),
            data_age_ms: None,
            invalid: 0,
            out_of_order: 0,
            publisher_changes: 0,
            publisher_restarts: 0,
        }
    }

    #[test]
    fn unhealthy_inputs_name_the_inputs_that_halt_in_the_asked_mode_and_are_stale_or_dead() {
        let mut snap = Snapshot::waiting("/tmp/iox/", "rc_");
        snap.streams = vec![
            row("robot/state", "world_sim", 1000.0),
            row("kinect/skeleton", "kinect", 30.0),
            row("vision/screws", "screw_vision", 30.0),
            row("camera/image", "camera", 0.0),
            row("operator/rearm", "cell rearm", 0.0),
        ];
        snap.supervisor = Some(SupervisorView {
            mode: "SA".into(),
            reason: "ScrewSeen".into(),
            transitions: 2,
            mode_for_s: 1.0,
        });
        assert!(snap.unhealthy_inputs().is_empty());
        snap.streams[0].age_ms = 45.0;
        snap.streams[0].level = AgeLevel::Over;
        // The skeleton halts only in HA; the supervisor asks for SA.
        snap.streams[1].publisher_alive = Some(false);
        snap.streams[2].publisher_alive = Some(false);
        // The camera is no controller input; a re-arm request is old between requests.
        snap.streams[3].publisher_alive = Some(false);
        snap.streams[4].age_ms = 7600.0;
        snap.streams[4].level = AgeLevel::Over;
        let unhealthy = snap.unhealthy_inputs();
        assert_eq!(
            unhealthy,
            vec![
                "robot/state: 45 ms old (budget 40 ms)".to_string(),
                "vision/screws: screw_vision is dead".to_string()
            ]
        );
    }
}
