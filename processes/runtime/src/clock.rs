//! The one time base of a process: CLOCK_MONOTONIC on real time, world_sim's simulated clock
//! ([`crate::sim_clock`]) on simulated time. Every sample header, staleness age and loop
//! deadline comes from [`now_ns`] or a [`Clock`]; wall-clock facts (compute times, wall
//! durations) keep using [`monotonic_ns`].

use crate::ipc::IpcSettings;
use crate::sim_clock::{Participant, Rank, SimClock, SimClockError, SimWake};
use shared_types::config::ClockKind;
use shared_types::streams::StreamSpec;

static SIM: crate::sim_clock::Installed = crate::sim_clock::Installed::none();

pub use crate::monotonic::monotonic_ns;

/// Now on the cell's clock [ns]: simulated time once this process is on a simulated clock,
/// else CLOCK_MONOTONIC. Allocation-free.
pub fn now_ns() -> u64 {
    match SIM.get() {
        Some(clock) => clock.now_ns(),
        None => monotonic_ns(),
    }
}

/// The simulated clock this process is on, if any.
pub fn simulated() -> Option<SimClock> {
    SIM.get()
}

/// Puts the whole process on `clock`'s time: [`now_ns`] and every publisher's stamps.
pub fn install_sim(clock: SimClock) {
    SIM.set(clock);
}

/// Opens the simulated clock of the cell and puts the process on it, without joining the
/// barrier: for tools that only publish now and then (`cell rearm`) or own the clock.
pub fn observe_sim(ipc: &IpcSettings) -> Result<SimClock, SimClockError> {
    let clock = SimClock::open_or_create(ipc)?;
    install_sim(clock);
    Ok(clock)
}

/// The simulated clock of a cell that runs under `ipc`: its segment exists and its owner is
/// alive, or the launcher has created it and world_sim has not taken it yet. Opens nothing
/// that is not there.
pub fn running_sim_clock(ipc: &IpcSettings) -> Option<SimClock> {
    std::fs::metadata(ipc.sim_clock_path()).ok()?;
    SimClock::open_or_create(ipc)
        .ok()
        .filter(|c| !c.owner_gone())
}

/// For a tool that publishes into or watches a running cell (`cell rearm`, `cell top`): the
/// clock asked for, or when none was, the cell's simulated clock if one runs under `ipc` (its
/// owner is alive, or the launcher has created it and world_sim has not taken it yet), else
/// real time. Puts the process on the clock it returns.
pub fn follow_cell(
    asked: Option<ClockKind>,
    ipc: &IpcSettings,
) -> Result<ClockKind, SimClockError> {
    let kind = match asked {
        Some(kind) => kind,
        None if running_sim_clock(ipc).is_some() => ClockKind::Sim,
        None => ClockKind::Realtime,
    };
    if kind == ClockKind::Sim {
        observe_sim(ipc)?;
    }
    Ok(kind)
}

/// Why a wait on the clock ended without reaching its deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ClockStop {
    /// SIGINT or SIGTERM arrived.
    #[error("interrupted by a signal")]
    Interrupted,
    /// world_sim, which owns simulated time, is gone.
    #[error("world_sim, the owner of simulated time, is gone")]
    OwnerGone,
}

/// A process's clock: real time, or its place on the simulated clock's barrier.
#[derive(Debug)]
pub struct Clock {
    sim: Option<Participant>,
    /// Left the barrier, still on simulated time.
    left: bool,
}

impl Clock {
    /// CLOCK_MONOTONIC.
    pub fn realtime() -> Clock {
        Clock {
            sim: None,
            left: false,
        }
    }

    /// The clock of `kind`. On simulated time this joins the cell's barrier as `name` at
    /// `rank`, woken also by samples on `wake_on`, and puts the process on simulated time.
    pub fn join(
        kind: ClockKind,
        ipc: &IpcSettings,
        name: &str,
        rank: Rank,
        wake_on: &[&StreamSpec],
    ) -> Result<Clock, SimClockError> {
        match kind {
            ClockKind::Realtime => Ok(Clock::realtime()),
            ClockKind::Sim => {
                let clock = observe_sim(ipc)?;
                Ok(Clock {
                    sim: Some(clock.join(name, rank, wake_on)?),
                    left: false,
                })
            }
        }
    }

    /// Leaves the simulated clock's barrier: time goes on without this process, which still
    /// reads simulated time (a launcher that is stopping the cell).
    pub fn leave(&mut self) {
        if self.sim.take().is_some() {
            self.left = true;
        }
    }

    /// Which clock this is.
    pub fn kind(&self) -> ClockKind {
        match self.sim.is_some() || self.left {
            true => ClockKind::Sim,
            false => ClockKind::Realtime,
        }
    }

    /// True on simulated time (also after leaving the barrier).
    pub fn is_sim(&self) -> bool {
        self.kind() == ClockKind::Sim
    }

    /// Now on this clock [ns].
    pub fn now_ns(&self) -> u64 {
        now_ns()
    }

    /// Sleeps until `deadline_ns` on this clock and returns the time woken at. On simulated
    /// time this also reports the work due so far as done; `u64::MAX` sleeps until a wake-on
    /// stream has data. An `interruptible` wait ends early on SIGINT or SIGTERM.
    pub fn sleep_until(&mut self, deadline_ns: u64, interruptible: bool) -> Result<u64, ClockStop> {
        match &mut self.sim {
            None if self.left => {
                // Off the barrier: simulated time moves by itself; look at it now and then.
                while now_ns() < deadline_ns {
                    if simulated().is_some_and(|c| c.owner_gone()) {
                        return Err(ClockStop::OwnerGone);
                    }
                    std::thread::sleep(std::time::Duration::from_millis(1));
                }
                Ok(now_ns())
            }
            None => {
                crate::rt::sleep_until(deadline_ns);
                Ok(monotonic_ns())
            }
            Some(p) => match p.wait_until(deadline_ns, interruptible) {
                SimWake::Released(now) => Ok(now),
                SimWake::Interrupted => Err(ClockStop::Interrupted),
                SimWake::OwnerGone => Err(ClockStop::OwnerGone),
            },
        }
    }
}

/// One wake-up of a [`Ticker`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    /// The time woken at, on the ticker's clock [ns].
    pub now_ns: u64,
    /// The deadline this wake-up was for [ns].
    pub deadline_ns: u64,
    /// How late the wake-up came after the deadline [ns] (simulated time: under one world
    /// tick, from rounding the deadline up to an instant).
    pub wakeup_latency_ns: u64,
    /// Whole periods skipped because the wake-up came more than a period late.
    pub missed_periods: u64,
}

/// A periodic schedule on a [`Clock`]: absolute deadlines, `next += period`, and after an
/// overrun a skip to the next deadline still ahead instead of a burst of late ticks.
#[derive(Debug, Clone)]
pub struct Ticker {
    period_ns: u64,
    next_ns: Option<u64>,
}

impl Ticker {
    /// A schedule whose first deadline is one period after the first wait starts.
    pub fn new(period_ns: u64) -> Ticker {
        assert!(period_ns > 0, "a periodic schedule needs a period");
        Ticker {
            period_ns,
            next_ns: None,
        }
    }

    /// The period [ns].
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Sleeps until the next deadline. Not interruptible: a periodic loop looks at its
    /// shutdown flag each tick anyway.
    pub fn wait(&mut self, clock: &mut Clock) -> Result<Tick, ClockStop> {
        let deadline_ns = *self
            .next_ns
            .get_or_insert_with(|| clock.now_ns() + self.period_ns);
        let now_ns = clock.sleep_until(deadline_ns, false)?;
        let wakeup_latency_ns = now_ns.saturating_sub(deadline_ns);
        let missed_periods = wakeup_latency_ns / self.period_ns;
        self.next_ns = Some(deadline_ns + (missed_periods + 1) * self.period_ns);
        Ok(Tick {
            now_ns,
            deadline_ns,
            wakeup_latency_ns,
            missed_periods,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moves_forward() {
        let a = monotonic_ns();
        std::thread::sleep(std::time::Duration::from_millis(2));
        let b = monotonic_ns();
        assert!(b >= a + 2_000_000, "{a} {b}");
    }

    #[test]
    fn the_ticker_keeps_absolute_deadlines_on_real_time() {
        let period = 2_000_000;
        let (mut clock, mut t) = (Clock::realtime(), Ticker::new(period));
        let first = t.wait(&mut clock).unwrap();
        let mut last = first;
        for _ in 0..5 {
            last = t.wait(&mut clock).unwrap();
        }
        assert_eq!((last.deadline_ns - first.deadline_ns) % period, 0);
        assert!(last.deadline_ns >= first.deadline_ns + 5 * period);
        assert!(last.now_ns >= last.deadline_ns);
    }

    #[test]
    fn a_late_tick_skips_ahead_instead_of_bursting() {
        let period = 1_000_000;
        let (mut clock, mut t) = (Clock::realtime(), Ticker::new(period));
        t.wait(&mut clock).unwrap();
        std::thread::sleep(std::time::Duration::from_millis(5));
        let late = t.wait(&mut clock).unwrap();
        assert!(late.missed_periods >= 3, "{late:?}");
        let next = t.wait(&mut clock).unwrap();
        assert_eq!(
            next.deadline_ns,
            late.deadline_ns + (late.missed_periods + 1) * period
        );
    }
}
