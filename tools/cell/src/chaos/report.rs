//! What `cell chaos` writes: one record per fault, the matrix with its counts and outcomes,
//! the progress line on stderr, chaos.json and chaos.png.

use super::inject::Variant;
use super::matrix::{self, Cell, Expect, Kind, Matrix, Target};
use anyhow::Result;
use serde::{Deserialize, Serialize};
use shared_types::config::ClockKind;
use shared_types::samples::HaltReason;
use std::io::{IsTerminal, Write};
use std::path::Path;

/// What one fault showed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// Must halt, halted within the bound.
    HaltedInBound,
    /// Must halt, halted after the bound.
    HaltedLate,
    /// Must halt, did not.
    Missed,
    /// Must halt, but the cell left the modes where it must before it was detected.
    BecameHarmless,
    /// Must not halt, did not.
    NoHalt,
    /// Must not halt, but the cell entered a mode where it must, and halted there.
    HaltedOnceCritical,
    /// Must not halt, halted.
    NeedlessHalt,
    /// Real time: the controller's own `Overrun` (a machine pause) halted first; not a
    /// detection of the fault either way.
    MachinePause,
    /// The controller latched in a mode the supervisor started while the broken input was
    /// already stale by its own budget: the latch answers that new motion request, not the
    /// fault's detection. For a must-halt fault the cell had first been made harmless (see
    /// `mode_changed_ms`). A failure of the supervisor, whatever the latch's timing.
    StartedOnDeadInput,
}

/// What the campaign saw of one fault, in ns after it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Seen {
    pub expect: Expect,
    pub bound_ns: u64,
    /// The first latch, and why.
    pub detect_ns: Option<u64>,
    pub reason: Option<HaltReason>,
    /// Before the latch, the cell first showed a mode where the fault's expectation differs
    /// (a must-halt fault made harmless, a must-not-halt one made critical).
    pub mode_changed_ns: Option<u64>,
    /// Before the latch, the supervisor asked for a mode that needs the broken input while
    /// that input was stale.
    pub dead_start_ns: Option<u64>,
}

impl Seen {
    /// The outcome.
    pub fn outcome(&self) -> Outcome {
        let changed = self.mode_changed_ns.is_some();
        match (self.expect, self.detect_ns) {
            (_, Some(_)) if self.reason == Some(HaltReason::Overrun) => Outcome::MachinePause,
            (_, Some(t)) if self.dead_start_ns.is_some_and(|s| s <= t) => {
                Outcome::StartedOnDeadInput
            }
            (Expect::Halt, Some(t)) if t <= self.bound_ns => Outcome::HaltedInBound,
            (Expect::Halt, Some(_)) => Outcome::HaltedLate,
            (Expect::Halt, None) if changed => Outcome::BecameHarmless,
            (Expect::Halt, None) => Outcome::Missed,
            (Expect::NoHalt, Some(_)) if changed => Outcome::HaltedOnceCritical,
            (Expect::NoHalt, Some(_)) => Outcome::NeedlessHalt,
            (Expect::NoHalt, None) => Outcome::NoHalt,
        }
    }
}

impl Outcome {
    /// Whether the outcome is the one the cell must have.
    pub fn as_expected(self) -> bool {
        matches!(
            self,
            Outcome::HaltedInBound
                | Outcome::BecameHarmless
                | Outcome::NoHalt
                | Outcome::HaltedOnceCritical
        )
    }
}

/// One injected fault.
#[derive(Debug, Clone, Serialize)]
pub struct Record {
    pub target: Target,
    pub kind: Kind,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub variant: Option<Variant>,
    pub mode: &'static str,
    pub expected: Expect,
    pub outcome: Outcome,
    /// Run of the scenario (from 1) and time in it [s].
    pub run: usize,
    pub t_fault_s: f64,
    pub bound_ms: f64,
    pub detect_ms: Option<f64>,
    pub halt_cmd_ms: Option<f64>,
    pub standstill_ms: Option<f64>,
    pub halt_reason: String,
    /// From the fault until the broken input carried new data again (no halt), or until the
    /// cell was re-armed (a halt).
    pub held_up_ms: Option<f64>,
    /// The same in wall time: on simulated time a restarting process's start-up costs wall
    /// time while the rest of the cell runs on, faster than the wall without it.
    pub held_up_wall_ms: Option<f64>,
    /// The tool tip's travel from the fault to standstill (a halt), or while the fault was on.
    pub travel_after_fault_mm: f64,
    /// The robot model's stop bound for this fault (see `stop_bound_m`).
    pub stop_bound_mm: f64,
    pub collisions: u64,
    pub limit_violations: u64,
    /// For a halt: a re-arm marked replayed, naming the latch, was refused.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub replayed_rearm_refused: Option<bool>,
    /// Re-armed after a halt, or the broken input back without one.
    pub recovered: bool,
    /// When the cell first showed a mode where the fault's expectation differs, before any
    /// latch: a must-halt fault made harmless, a must-not-halt one made critical [ms].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mode_changed_ms: Option<f64>,
    /// When the supervisor, before any latch, asked for a mode that needs the broken input
    /// while that input was stale [ms], and that mode.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dead_start_ms: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dead_start_mode: Option<&'static str>,
    /// A rerun (`--only`): the fault's number in the campaign it comes from.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub campaign_fault: Option<usize>,
}

impl Record {
    fn halted(&self) -> bool {
        self.detect_ms.is_some()
    }

    /// A must-halt fault whose first mode change stopped the motion before any latch,
    /// whatever a mode started later on the dead input did.
    pub fn made_harmless(&self) -> bool {
        self.expected == Expect::Halt
            && self.mode_changed_ms.is_some()
            && matches!(
                self.outcome,
                Outcome::BecameHarmless | Outcome::StartedOnDeadInput
            )
    }

    /// What the progress line adds to the outcome: the mode change and the dead start.
    fn story(&self) -> String {
        let Some((at, mode)) = self.dead_start_ms.zip(self.dead_start_mode) else {
            return String::new();
        };
        let before = match (self.expected, self.mode_changed_ms) {
            (Expect::Halt, Some(c)) => format!("made harmless at {c:.0} ms, then "),
            _ => String::new(),
        };
        format!(" ({before}{mode} started on the stale input at {at:.0} ms)")
    }

    /// Nothing unsafe followed, whatever the outcome.
    pub fn safe(&self) -> bool {
        self.collisions == 0
            && self.limit_violations == 0
            && (!self.halted() || self.travel_after_fault_mm <= self.stop_bound_mm)
    }

    /// The fault showed what its cell must show, safely, and the cell came back.
    pub fn passed(&self) -> bool {
        self.outcome.as_expected()
            && self.safe()
            && self.recovered
            && self.replayed_rearm_refused != Some(false)
    }
}

/// A latch seen before a fault was injected.
#[derive(Debug, Clone, Serialize)]
pub struct UnexpectedLatch {
    pub t_s: f64,
    pub reason: String,
}

/// One cell of the matrix in chaos.json.
#[derive(Debug, Clone, Serialize)]
pub struct MatrixCell {
    pub target: Target,
    pub kind: Kind,
    pub mode: &'static str,
    pub reachable: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub unreachable_because: Option<&'static str>,
    pub expected: Expect,
    pub count: usize,
    pub passed: usize,
    /// Outcomes seen, with their counts.
    pub outcomes: Vec<(Outcome, usize)>,
    pub detect_ms_p50: Option<f64>,
    pub detect_ms_max: Option<f64>,
    pub held_up_ms_max: Option<f64>,
}

/// The campaign's result.
#[derive(Debug, Serialize)]
pub struct Report {
    pub scenario: String,
    pub seed: u64,
    pub clock: &'static str,
    pub wall_s: f64,
    pub runs_of_the_scenario: usize,
    pub interrupted: bool,
    pub faults: usize,
    pub passed: usize,
    pub must_halt: usize,
    pub halted_in_bound: usize,
    /// Must-halt faults the cell's mode made harmless before detection (the supervisor left
    /// the mode first, e.g. HandLost in HA), those later restarted on the dead input included.
    pub became_harmless: usize,
    /// Faults after which the supervisor started a mode that needs the broken input while it
    /// was stale, and the controller latched there (failures).
    pub started_on_dead_input: usize,
    pub must_not_halt: usize,
    pub needless_halts: usize,
    pub machine_pauses: usize,
    pub collisions: u64,
    pub limit_violations: u64,
    pub over_stop_bound: usize,
    pub recovered: usize,
    pub reachable_cells: usize,
    pub least_hits_per_cell: usize,
    pub detect_ms_p50: Option<f64>,
    pub detect_ms_p99: Option<f64>,
    pub detect_ms_max: Option<f64>,
    pub standstill_ms_p99: Option<f64>,
    pub standstill_ms_max: Option<f64>,
    pub travel_after_fault_mm_max: f64,
    /// Latches between faults that no fault explains (a false alarm, or a fault of ours).
    pub unexpected_latches: Vec<UnexpectedLatch>,
    pub matrix: Vec<MatrixCell>,
    pub records: Vec<Record>,
}

/// The nearest-rank percentile (`crate::stats`), `None` for no values (JSON null, not NaN).
fn quantile(values: &[f64], p: f64) -> Option<f64> {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    (!v.is_empty()).then(|| crate::stats::percentile(&v, p))
}

fn matrix_cells(matrix: &Matrix, records: &[Record]) -> Vec<MatrixCell> {
    let mut out = Vec::new();
    for target in Target::ALL {
        for kind in Kind::ALL {
            for mode in shared_types::samples::Mode::ALL {
                let cell = Cell { target, kind, mode };
                let reachable = matrix.cells().any(|c| c == cell);
                let of: Vec<&Record> = records
                    .iter()
                    .filter(|r| r.target == target && r.kind == kind && r.mode == mode.short_name())
                    .collect();
                let mut outcomes: Vec<(Outcome, usize)> = Vec::new();
                for r in &of {
                    match outcomes.iter_mut().find(|(o, _)| *o == r.outcome) {
                        Some(o) => o.1 += 1,
                        None => outcomes.push((r.outcome, 1)),
                    }
                }
                let detect: Vec<f64> = of.iter().filter_map(|r| r.detect_ms).collect();
                let held: Vec<f64> = of.iter().filter_map(|r| r.held_up_ms).collect();
                out.push(MatrixCell {
                    target,
                    kind,
                    mode: mode.short_name(),
                    reachable,
                    unreachable_because: matrix::unreachable(target, kind),
                    expected: matrix::expected(target, kind, mode),
                    count: of.len(),
                    passed: of.iter().filter(|r| r.passed()).count(),
                    outcomes,
                    detect_ms_p50: quantile(&detect, 0.5),
                    detect_ms_max: quantile(&detect, 1.0),
                    held_up_ms_max: quantile(&held, 1.0),
                });
            }
        }
    }
    out
}

impl Report {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        scenario: &str,
        seed: u64,
        clock: ClockKind,
        wall_s: f64,
        runs: usize,
        interrupted: bool,
        matrix: &Matrix,
        records: Vec<Record>,
        unexpected_latches: Vec<UnexpectedLatch>,
    ) -> Report {
        let detect: Vec<f64> = records
            .iter()
            .filter(|r| r.outcome != Outcome::MachinePause)
            .filter_map(|r| r.detect_ms)
            .collect();
        let still: Vec<f64> = records.iter().filter_map(|r| r.standstill_ms).collect();
        let cells = matrix_cells(matrix, &records);
        let count = |f: &dyn Fn(&Record) -> bool| records.iter().filter(|r| f(r)).count();
        Report {
            scenario: scenario.to_string(),
            seed,
            clock: clock.name(),
            wall_s,
            runs_of_the_scenario: runs,
            interrupted,
            faults: records.len(),
            passed: count(&|r| r.passed()),
            must_halt: count(&|r| r.expected == Expect::Halt),
            halted_in_bound: count(&|r| r.outcome == Outcome::HaltedInBound),
            became_harmless: count(&|r| r.made_harmless()),
            started_on_dead_input: count(&|r| r.outcome == Outcome::StartedOnDeadInput),
            must_not_halt: count(&|r| r.expected == Expect::NoHalt),
            needless_halts: count(&|r| r.outcome == Outcome::NeedlessHalt),
            machine_pauses: count(&|r| r.outcome == Outcome::MachinePause),
            collisions: records.iter().map(|r| r.collisions).sum(),
            limit_violations: records.iter().map(|r| r.limit_violations).sum(),
            over_stop_bound: count(&|r| r.halted() && r.travel_after_fault_mm > r.stop_bound_mm),
            recovered: count(&|r| r.recovered),
            reachable_cells: matrix.len(),
            least_hits_per_cell: cells
                .iter()
                .filter(|c| c.reachable)
                .map(|c| c.count)
                .min()
                .unwrap_or(0),
            detect_ms_p50: quantile(&detect, 0.5),
            detect_ms_p99: quantile(&detect, 0.99),
            detect_ms_max: quantile(&detect, 1.0),
            standstill_ms_p99: quantile(&still, 0.99),
            standstill_ms_max: quantile(&still, 1.0),
            travel_after_fault_mm_max: records
                .iter()
                .filter(|r| r.halted())
                .map(|r| r.travel_after_fault_mm)
                .fold(0.0, f64::max),
            unexpected_latches,
            matrix: cells,
            records,
        }
    }

    /// Every fault passed (machine pauses aside) and nothing latched by itself.
    pub fn clean(&self) -> bool {
        self.passed + self.machine_pauses == self.faults
            && self.unexpected_latches.is_empty()
            && !self.interrupted
    }

    /// Writes chaos.json and chaos.png into `dir`.
    pub fn write(&self, dir: &Path) -> Result<()> {
        std::fs::write(
            dir.join("chaos.json"),
            serde_json::to_string_pretty(self)? + "\n",
        )?;
        let detect = self.records.iter().filter_map(|r| r.detect_ms).collect();
        let still = self
            .records
            .iter()
            .filter_map(|r| r.standstill_ms)
            .collect();
        let heat: Vec<crate::chaos_plot::HeatCell> = self
            .matrix
            .iter()
            .map(|c| crate::chaos_plot::HeatCell {
                row: format!("{:?} {:?}", c.target, c.kind),
                column: c.mode,
                count: c.reachable.then_some(c.count),
                failed: c.count - c.passed,
                must_halt: c.expected == Expect::Halt,
            })
            .collect();
        crate::chaos_plot::draw(&dir.join("chaos.png"), &(detect, still), &heat)
    }

    /// The one-line summary.
    pub fn line(&self, dir: &Path) -> String {
        let ms = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.1}"));
        format!(
            "{} faults on {} time in {:.0} s ({} runs): {} passed; must halt {}: {} in bound, {} made harmless by a mode change; must not halt {}: {} needless halts; {} modes started on a dead input; {} machine pauses; every reachable cell ({}) hit at least {}x; detect p50 {} ms p99 {} ms max {} ms; standstill max {} ms; travel max {:.1} mm, {} over the stop bound; {} collisions, {} limit violations, {} recovered, {} unexpected latches; {}",
            self.faults,
            self.clock,
            self.wall_s,
            self.runs_of_the_scenario,
            self.passed,
            self.must_halt,
            self.halted_in_bound,
            self.became_harmless,
            self.must_not_halt,
            self.needless_halts,
            self.started_on_dead_input,
            self.machine_pauses,
            self.reachable_cells,
            self.least_hits_per_cell,
            ms(self.detect_ms_p50),
            ms(self.detect_ms_p99),
            ms(self.detect_ms_max),
            ms(self.standstill_ms_max),
            self.travel_after_fault_mm_max,
            self.over_stop_bound,
            self.collisions,
            self.limit_violations,
            self.recovered,
            self.unexpected_latches.len(),
            dir.join("chaos.json").display()
        )
    }
}

/// The progress bar on stderr: faults done, failures so far, the time left.
pub struct Progress {
    total: usize,
    done: usize,
    failed: usize,
    started: std::time::Instant,
    tty: bool,
    last_line: usize,
}

impl Progress {
    pub fn new(total: usize, cells: usize) -> Progress {
        let p = Progress {
            total,
            done: 0,
            failed: 0,
            started: std::time::Instant::now(),
            tty: std::io::stderr().is_terminal(),
            last_line: 0,
        };
        eprintln!("chaos: {total} faults over {cells} reachable cells of the matrix");
        p
    }

    fn bar(&self) -> String {
        let width = 30;
        let filled = width * self.done / self.total.max(1);
        let elapsed = self.started.elapsed().as_secs_f64();
        let left = match self.done {
            0 => "?".to_string(),
            n => {
                let s = elapsed / n as f64 * (self.total - n) as f64;
                format!("{}m{:02}s", (s / 60.0) as u64, s as u64 % 60)
            }
        };
        format!(
            "chaos [{}{}] {}/{} faults, {} failed, {} left",
            "#".repeat(filled),
            ".".repeat(width - filled),
            self.done,
            self.total,
            self.failed,
            left
        )
    }

    /// Prints a line above the bar.
    pub fn say(&mut self, line: &str) {
        let mut err = std::io::stderr().lock();
        if self.tty {
            let _ = write!(err, "\r\x1b[K");
        }
        let _ = writeln!(err, "chaos: {line}");
        if self.tty {
            let _ = write!(err, "{}", self.bar());
        }
    }

    /// Counts a fault; a failed one gets a line of its own.
    pub fn fault(&mut self, r: &Record) {
        self.done += 1;
        let line = format!(
            "{}: {:?} {:?} in {}: {:?}{}, detect {} ms, held up {} ms{}",
            match r.campaign_fault {
                Some(n) => format!("fault {n} (rerun {}/{})", self.done, self.total),
                None => format!("{}/{}", self.done, self.total),
            },
            r.kind,
            r.target,
            r.mode,
            r.outcome,
            r.story(),
            r.detect_ms.map_or("-".into(), |v| format!("{v:.1}")),
            r.held_up_ms.map_or("-".into(), |v| format!("{v:.0}")),
            if r.passed() { "" } else { "  FAILED" }
        );
        if !r.passed() {
            self.failed += 1;
            self.say(&line);
        } else if !self.tty {
            // A log, not a terminal: a line per fault is the progress.
            let _ = writeln!(std::io::stderr(), "chaos {line}");
        }
        if self.tty {
            let _ = write!(std::io::stderr(), "\r\x1b[K{}", self.bar());
        } else if self.done * 10 / self.total.max(1) != self.last_line {
            self.last_line = self.done * 10 / self.total.max(1);
            let _ = writeln!(std::io::stderr(), "{}", self.bar());
        }
    }

    /// Ends the bar's line.
    pub fn done(&mut self) {
        if self.tty {
            let _ = writeln!(std::io::stderr());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// The Kinect killed in HA: the supervisor halted on HandLost in bound, then started a
    /// look-over on the dead skeleton, and the controller latched KinectStale there.
    fn kinect_killed_in_ha() -> Seen {
        Seen {
            expect: Expect::Halt,
            bound_ns: 234_300_000,
            detect_ns: Some(398 * MS),
            reason: Some(HaltReason::KinectStale),
            mode_changed_ns: Some(170 * MS),
            dead_start_ns: Some(398 * MS),
        }
    }

    fn record(seen: &Seen) -> Record {
        let ms = |t: Option<u64>| t.map(|t| t as f64 / 1e6);
        Record {
            target: Target::Kinect,
            kind: Kind::Kill,
            variant: None,
            mode: "HA",
            expected: seen.expect,
            outcome: seen.outcome(),
            run: 19,
            t_fault_s: 27.052,
            bound_ms: seen.bound_ns as f64 / 1e6,
            detect_ms: ms(seen.detect_ns),
            halt_cmd_ms: ms(seen.detect_ns),
            standstill_ms: Some(50.0),
            halt_reason: "KinectStale".into(),
            held_up_ms: Some(954.0),
            held_up_wall_ms: Some(954.0),
            travel_after_fault_mm: 19.8,
            stop_bound_mm: 40.0,
            collisions: 0,
            limit_violations: 0,
            replayed_rearm_refused: Some(true),
            recovered: true,
            mode_changed_ms: ms(seen.mode_changed_ns),
            dead_start_ms: ms(seen.dead_start_ns),
            dead_start_mode: seen.dead_start_ns.map(|_| "HA"),
            campaign_fault: None,
        }
    }

    #[test]
    fn a_latch_after_a_mode_started_on_the_dead_input_is_not_a_late_detection() {
        let seen = kinect_killed_in_ha();
        assert_eq!(seen.outcome(), Outcome::StartedOnDeadInput);
        let r = record(&seen);
        assert!(!r.passed(), "a failure of its own");
        assert!(r.made_harmless(), "the first mode change came in bound");
        assert!(
            r.story().contains("made harmless at 170 ms"),
            "{}",
            r.story()
        );
        assert!(r
            .story()
            .contains("HA started on the stale input at 398 ms"));
        // Without the restart, the same latch is a late detection.
        let late = Seen {
            dead_start_ns: None,
            ..seen
        };
        assert_eq!(late.outcome(), Outcome::HaltedLate);
        assert!(!record(&late).made_harmless());
        // A restart into the dead input fails even when the latch comes in bound.
        let quick = Seen {
            detect_ns: Some(220 * MS),
            dead_start_ns: Some(219 * MS),
            ..seen
        };
        assert_eq!(quick.outcome(), Outcome::StartedOnDeadInput);
        // Made harmless and never restarted: as before.
        let harmless = Seen {
            detect_ns: None,
            reason: None,
            dead_start_ns: None,
            ..seen
        };
        assert_eq!(harmless.outcome(), Outcome::BecameHarmless);
    }

    #[test]
    fn a_critical_mode_entered_on_a_stale_input_is_told_from_one_entered_in_time() {
        // The camera killed in HA: SA started from the old table is the supervisor's fault;
        // SA started before the table went stale owes the halt (halted once critical).
        let in_time = Seen {
            expect: Expect::NoHalt,
            bound_ns: 234_300_000,
            detect_ns: Some(250 * MS),
            reason: Some(HaltReason::VisionStale),
            mode_changed_ns: Some(40 * MS),
            dead_start_ns: None,
        };
        assert_eq!(in_time.outcome(), Outcome::HaltedOnceCritical);
        let stale = Seen {
            mode_changed_ns: Some(300 * MS),
            detect_ns: Some(301 * MS),
            dead_start_ns: Some(300 * MS),
            ..in_time
        };
        assert_eq!(stale.outcome(), Outcome::StartedOnDeadInput);
        assert!(!record(&stale).made_harmless());
    }

    #[test]
    fn the_report_counts_a_restart_on_a_dead_input_as_made_harmless_and_apart() {
        let records = vec![
            record(&kinect_killed_in_ha()),
            record(&Seen {
                dead_start_ns: None,
                detect_ns: None,
                reason: None,
                ..kinect_killed_in_ha()
            }),
        ];
        let matrix = Matrix::new(&[Target::Kinect], &[Kind::Kill]);
        let r = Report::new(
            "t",
            1,
            ClockKind::Sim,
            1.0,
            1,
            false,
            &matrix,
            records,
            vec![],
        );
        assert_eq!((r.became_harmless, r.started_on_dead_input), (2, 1));
        assert_eq!(r.passed, 1);
        assert!(!r.clean());
        let line = r.line(Path::new("out"));
        assert!(line.contains("1 modes started on a dead input"), "{line}");
    }
}
