//! What the machine did while a real-time test ran. This VM pauses as a whole and loses CPU
//! to its neighbours (NOTES section 8); a real-time cell meets that as a halt it did not
//! deserve. A real-time test runs with a [`MachineWatch`]: a thread that wakes every
//! millisecond and notes every wake-up that came late by more than a stall, and samples the
//! CPU steal of `/proc/stat`. A halt that coincides with a stall so measured lets the test
//! run once more; a halt with no measured stall fails it. No budget moves either way.

use shared_types::config::CellConfig;
use shared_types::streams;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// One measured stall of the machine.
#[derive(Clone, Debug)]
pub struct Stall {
    pub at: Instant,
    pub what: String,
}

/// How far back and ahead of a halt a stall counts as its cause: the controller detects a
/// stale robot state one budget after the stall began, and the test reads the launcher's
/// report of it some lines later.
const NEAR: Duration = Duration::from_secs(2);

/// The share of CPU time stolen over a sample that counts as a stall.
const STEAL_SHARE: f64 = 0.25;

/// How often steal is sampled.
const STEAL_PERIOD: Duration = Duration::from_millis(100);

/// Watches the machine from `start` until dropped.
pub struct MachineWatch {
    stalls: Arc<Mutex<Vec<Stall>>>,
    worst_gap: Arc<Mutex<Duration>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    started: Instant,
}

/// (steal, total) jiffies of all CPUs, from the first line of /proc/stat.
fn cpu_jiffies() -> Option<(u64, u64)> {
    let text = std::fs::read_to_string("/proc/stat").ok()?;
    let line = text.lines().next()?;
    let v: Vec<u64> = line
        .split_whitespace()
        .skip(1)
        .filter_map(|f| f.parse().ok())
        .collect();
    Some((*v.get(7)?, v.iter().take(8).sum()))
}

impl MachineWatch {
    /// A wake-up later than a quarter of the robot/state staleness budget of `config` is a
    /// stall: four of them in a row starve the controller into `RobotStateStale`.
    pub fn start(config: &CellConfig) -> MachineWatch {
        let budget = config
            .staleness_budget_ns(streams::ROBOT_STATE.spec)
            .expect("robot/state has a staleness budget");
        let late = Duration::from_nanos(budget / 4);
        let stalls = Arc::new(Mutex::new(Vec::new()));
        let worst_gap = Arc::new(Mutex::new(Duration::ZERO));
        let stop = Arc::new(AtomicBool::new(false));
        let (s, w, halt) = (stalls.clone(), worst_gap.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let period = Duration::from_millis(1);
            let mut last = Instant::now();
            let mut steal_at = last;
            let mut steal_was = cpu_jiffies();
            while !halt.load(Ordering::Relaxed) {
                std::thread::sleep(period);
                let now = Instant::now();
                let gap = now - last;
                last = now;
                if gap > *w.lock().unwrap() {
                    *w.lock().unwrap() = gap;
                }
                if gap > late + period {
                    let what = format!("a {:.0} ms wake-up gap", gap.as_secs_f64() * 1e3);
                    s.lock().unwrap().push(Stall {
                        at: now - gap,
                        what,
                    });
                }
                if now - steal_at >= STEAL_PERIOD {
                    let steal_now = cpu_jiffies();
                    if let (Some((s0, t0)), Some((s1, t1))) = (steal_was, steal_now) {
                        let share = (s1 - s0) as f64 / (t1 - t0).max(1) as f64;
                        if share >= STEAL_SHARE {
                            let what = format!(
                                "{:.0} % CPU steal over {:.0} ms",
                                share * 100.0,
                                (now - steal_at).as_secs_f64() * 1e3
                            );
                            s.lock().unwrap().push(Stall { at: steal_at, what });
                        }
                    }
                    steal_was = steal_now;
                    steal_at = now;
                }
            }
        });
        MachineWatch {
            stalls,
            worst_gap,
            stop,
            thread: Some(thread),
            started: Instant::now(),
        }
    }

    /// The stalls measured within [`NEAR`] of `at`.
    pub fn stalls_near(&self, at: Instant) -> Vec<Stall> {
        let stalls = self.stalls.lock().unwrap();
        stalls
            .iter()
            .filter(|s| s.at + NEAR >= at && s.at <= at + NEAR)
            .cloned()
            .collect()
    }

    /// One line: how long it watched, its worst wake-up gap, and how many stalls it saw.
    pub fn summary(&self) -> String {
        format!(
            "{:.0} s watched, worst wake-up gap {:.1} ms, {} stalls",
            self.started.elapsed().as_secs_f64(),
            self.worst_gap.lock().unwrap().as_secs_f64() * 1e3,
            self.stalls.lock().unwrap().len()
        )
    }
}

impl Drop for MachineWatch {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Halts that a machine stall can bring about in a real-time cell, by the controller's reason:
/// its own late wake-up, a robot state or supervisor starved past its budget, the robot side
/// stopping itself, or its limit check after two ticks fell into one (NOTES section 8).
pub const STALL_HALTS: [&str; 5] = [
    "Overrun",
    "RobotStateStale",
    "RobotLinkLost",
    "SupervisorSilent",
    "RobotFault",
];
