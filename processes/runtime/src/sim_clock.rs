//! The simulated clock: one shared-memory segment per cell that world_sim owns and every
//! other process of a simulated cell takes its time from (DESIGN section 5, NOTES section 8).
//!
//! Time moves in world_sim's 1 ms ticks. At each instant the owner releases, one at a time and
//! in a fixed order ([`Rank`]), every participant whose work is due: its deadline has come, or
//! a sample arrived on a stream it wakes on. It waits for each to report before it releases
//! the next, and only when all have reported does it answer the robot link and step the
//! world. So within an instant data flows downstream with no race, every run of a scenario
//! is the same run, a machine pause stops the whole cell's time with it, and the cell runs as
//! fast as its slowest step allows.
//!
//! - A participant that dies is noticed while the owner waits for it (its pid is gone or a
//!   zombie) and leaves the barrier; one that exits leaves on drop.
//! - A participant that takes longer than the stall budget of wall time for one instant is
//!   dropped, so a hung process cannot hang the cell; its `drops` count tells the launcher.
//!   The owner counts only the time it waited itself, so a pause of the whole machine (or of
//!   every process, SIGSTOP) is never taken for a stall.
//! - A participant whose process is stopped (SIGSTOP, a fault `cell chaos` injects) is left
//!   out once it stayed stopped for 100 ms of the owner's waiting, as on real time a stopped
//!   process does no work while time goes on; it rejoins when, continued, it reports again.
//! - The segment holds only atomics; futexes on them do the waiting. Nothing here allocates
//!   after set-up, so the controller's loop may wait on it.

use crate::ipc::IpcSettings;
use crate::monotonic::monotonic_ns;
use crate::procfs::{process_alive, process_stopped};
use shared_types::streams::{StreamSpec, STREAMS};
use std::os::unix::io::AsRawFd;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, AtomicU64, AtomicU8, Ordering::*};

/// Most processes on one clock.
pub const MAX_PARTICIPANTS: usize = 16;
/// Streams whose publications the clock counts (the stream table's rows, by position).
pub const MAX_STREAMS: usize = 16;
const NAME_BYTES: usize = 32;
/// "RCSIMCLK" with a layout version in the low byte.
const MAGIC: u64 = 0x5243_5349_4d43_4c01;
/// Simulated time starts here, not at 0, so that every "0 means not yet" stays unambiguous.
pub const EPOCH_NS: u64 = 1_000_000_000_000;
/// Longest single futex wait: how soon a waiter notices a dead peer or a signal.
const SLICE_NS: u64 = 20_000_000;
/// A wait that is likely to end within this long spins before it sleeps: waking a sleeping
/// vCPU costs tens of microseconds on our VMs, and the controller's round trip happens 1000
/// times per simulated second.
const SPIN_NS: u64 = 60_000;
/// How long a released participant must stay stopped, counting only the owner's own waiting,
/// before the owner goes on without it.
const STOPPED_GRACE_NS: u64 = 100_000_000;
/// Participants due again this soon spin for their release before they sleep.
const SPIN_HORIZON_NS: u64 = 1_000_000;

/// Spins until `done()` or `SPIN_NS` passed; true if done.
fn spin_until(done: impl Fn() -> bool) -> bool {
    let start = monotonic_ns();
    loop {
        for _ in 0..64 {
            if done() {
                return true;
            }
            std::hint::spin_loop();
        }
        if monotonic_ns() - start > SPIN_NS {
            return done();
        }
    }
}

const FREE: u32 = 0;
const CLAIMED: u32 = 1;
const JOINED: u32 = 2;
const DROPPED: u32 = 3;

/// The order in which participants due at the same instant run: upstream first, so a sample
/// published at an instant reaches its readers at that instant. Back edges (controller/status
/// to the supervisor) arrive one instant later, the same way every run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
#[repr(u32)]
pub enum Rank {
    /// The launcher and operator tools (start-up arming, observation).
    Operator = 0,
    /// camera.
    Camera = 1,
    /// kinect.
    Kinect = 2,
    /// screw_vision.
    ScrewVision = 3,
    /// supervisor.
    Supervisor = 4,
    /// controller.
    Controller = 5,
    /// The recorder and other tools that only read.
    Recorder = 6,
}

#[repr(C)]
struct Slot {
    state: AtomicU32,
    pid: AtomicU32,
    rank: AtomicU32,
    /// Bumped by the owner to release the participant (a futex).
    go: AtomicU32,
    /// The last `go` the participant has finished with.
    done: AtomicU32,
    /// 1 once the participant has reported at least once.
    reported: AtomicU32,
    /// Times the owner dropped it for stalling.
    drops: AtomicU32,
    _pad: AtomicU32,
    wake_at_ns: AtomicU64,
    wake_mask: AtomicU64,
    seen_published: AtomicU64,
    releases: AtomicU64,
    busy_wall_ns: AtomicU64,
    name: [AtomicU8; NAME_BYTES],
}

#[repr(C)]
struct Segment {
    magic: AtomicU64,
    now_ns: AtomicU64,
    owner_pid: AtomicU32,
    /// Participants the owner waits for before time starts (set by the launcher).
    expected: AtomicU32,
    pace_realtime: AtomicU32,
    /// Bumped by a participant that reports (a futex the owner sleeps on).
    owner_futex: AtomicU32,
    instants: AtomicU64,
    published: [AtomicU64; MAX_STREAMS],
    slots: [Slot; MAX_PARTICIPANTS],
}

const _: () = assert!(STREAMS.len() <= MAX_STREAMS);

/// Why the clock could not be opened or joined.
#[derive(Debug, thiserror::Error)]
pub enum SimClockError {
    /// The segment file could not be created, opened or mapped.
    #[error("simulated clock {path}: {source}")]
    Io {
        /// The segment file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not a clock of this layout.
    #[error("simulated clock {path}: not a robotcell clock of this version (rebuild every process, or remove the file)")]
    Layout {
        /// The segment file.
        path: PathBuf,
    },
    /// Every slot is taken.
    #[error("simulated clock: all {MAX_PARTICIPANTS} participant slots are taken")]
    Full,
    /// The simulated clock under systemd.
    #[error("refusing the simulated clock under systemd (INVOCATION_ID is set): a deployed cell always runs on real time")]
    UnderSystemd,
}

/// Refuses the simulated clock in a process that systemd started.
pub fn refuse_under_systemd() -> Result<(), SimClockError> {
    match std::env::var_os("INVOCATION_ID") {
        Some(_) => Err(SimClockError::UnderSystemd),
        None => Ok(()),
    }
}

fn futex_wait(word: &AtomicU32, expected: u32, timeout_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (timeout_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (timeout_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: `word` lives in a shared mapping that outlives the call; the kernel only reads
    // it. A shared (not private) futex, since the waker is another process.
    unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAIT,
            expected,
            &ts as *const libc::timespec,
        )
    };
}

fn futex_wake(word: &AtomicU32) {
    // SAFETY: as in futex_wait.
    unsafe { libc::syscall(libc::SYS_futex, word.as_ptr(), libc::FUTEX_WAKE, i32::MAX) };
}

/// A handle on a cell's clock segment, mapped for the life of the process.
#[derive(Debug, Clone, Copy)]
pub struct SimClock {
    seg: &'static Segment,
}

/// The clock a process is on, as one word, so that a tool that runs cells one after another
/// (`cell chaos`) can move to the next cell's clock without a lock on the RT path.
pub(crate) struct Installed(std::sync::atomic::AtomicPtr<Segment>);

impl Installed {
    pub(crate) const fn none() -> Installed {
        Installed(std::sync::atomic::AtomicPtr::new(std::ptr::null_mut()))
    }
    pub(crate) fn get(&self) -> Option<SimClock> {
        let ptr = self.0.load(Acquire);
        // SAFETY: only `set` stores here, a segment mapped for the life of the process.
        (!ptr.is_null()).then(|| SimClock {
            seg: unsafe { &*ptr },
        })
    }
    pub(crate) fn set(&self, clock: SimClock) {
        self.0
            .store(clock.seg as *const Segment as *mut Segment, Release);
    }
}

impl std::fmt::Debug for Segment {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Segment(now {})", self.now_ns.load(Relaxed))
    }
}

fn io(path: &std::path::Path) -> impl Fn(std::io::Error) -> SimClockError + '_ {
    move |source| SimClockError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Maps `file` (of the segment's size) shared, for the rest of the process.
fn map(file: &std::fs::File, path: &std::path::Path) -> Result<&'static Segment, SimClockError> {
    let size = std::mem::size_of::<Segment>();
    let len = file.metadata().map_err(io(path))?.len();
    if len != size as u64 {
        return Err(SimClockError::Layout { path: path.into() });
    }
    // SAFETY: a fresh shared mapping of a file of exactly `size` bytes; it is never unmapped,
    // so the `'static` reference stays valid. Every field is an atomic, and all-zero bytes
    // are a valid `Segment`.
    let ptr = unsafe {
        libc::mmap(
            std::ptr::null_mut(),
            size,
            libc::PROT_READ | libc::PROT_WRITE,
            libc::MAP_SHARED,
            file.as_raw_fd(),
            0,
        )
    };
    if ptr == libc::MAP_FAILED {
        return Err(io(path)(std::io::Error::last_os_error()));
    }
    // SAFETY: see above.
    Ok(unsafe { &*(ptr as *const Segment) })
}

/// Writes a fresh, initialised segment to a temporary file beside `path`.
fn fresh(path: &std::path::Path) -> Result<(PathBuf, &'static Segment), SimClockError> {
    let tmp = path.with_extension(format!("{}.new", std::process::id()));
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(true)
        .open(&tmp)
        .map_err(io(&tmp))?;
    file.set_len(std::mem::size_of::<Segment>() as u64)
        .map_err(io(&tmp))?;
    let seg = map(&file, &tmp)?;
    seg.now_ns.store(EPOCH_NS, Relaxed);
    seg.magic.store(MAGIC, Release);
    Ok((tmp, seg))
}

impl SimClock {
    /// A fresh clock for a cell that is about to start (the launcher): replaces any stale one
    /// under the same prefix. The owner waits for `expected` participants before time starts;
    /// with `pace_realtime` it paces simulated time to the wall.
    pub fn create(
        settings: &IpcSettings,
        expected: u32,
        pace_realtime: bool,
    ) -> Result<SimClock, SimClockError> {
        refuse_under_systemd()?;
        let path = settings.sim_clock_path();
        let (tmp, seg) = fresh(&path)?;
        seg.expected.store(expected, Relaxed);
        seg.pace_realtime.store(pace_realtime as u32, Relaxed);
        std::fs::rename(&tmp, &path).map_err(io(&path))?;
        Ok(SimClock { seg })
    }

    /// Opens the cell's clock, creating it if nobody has yet (a process started by hand).
    pub fn open_or_create(settings: &IpcSettings) -> Result<SimClock, SimClockError> {
        refuse_under_systemd()?;
        let path = settings.sim_clock_path();
        match std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&path)
        {
            Ok(file) => {
                let seg = map(&file, &path)?;
                // A creator renames only an initialised file into place.
                if seg.magic.load(Acquire) != MAGIC {
                    return Err(SimClockError::Layout { path });
                }
                Ok(SimClock { seg })
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                let (tmp, seg) = fresh(&path)?;
                // link fails if another process created the clock meanwhile: use theirs.
                let linked = std::fs::hard_link(&tmp, &path);
                let _ = std::fs::remove_file(&tmp);
                match linked {
                    Ok(()) => Ok(SimClock { seg }),
                    Err(_) => SimClock::open_or_create(settings),
                }
            }
            Err(e) => Err(io(&path)(e)),
        }
    }

    /// Removes the cell's clock file (tests and one-shot tools, once every process exited).
    pub fn remove(settings: &IpcSettings) {
        let _ = std::fs::remove_file(settings.sim_clock_path());
    }

    /// Simulated now [ns].
    pub fn now_ns(&self) -> u64 {
        self.seg.now_ns.load(Acquire)
    }

    /// Counts a publication on `spec` (the runtime's publishers call this).
    pub fn note_published(&self, stream_index: usize) {
        if let Some(p) = self.seg.published.get(stream_index) {
            p.fetch_add(1, Release);
        }
    }

    fn published_sum(&self, mask: u64) -> u64 {
        (0..MAX_STREAMS)
            .filter(|i| mask & (1 << i) != 0)
            .map(|i| self.seg.published[i].load(Acquire))
            .fold(0, u64::wrapping_add)
    }

    /// The owner's pid, 0 before world_sim took the clock.
    pub fn owner_pid(&self) -> u32 {
        self.seg.owner_pid.load(Acquire)
    }

    /// True once world_sim took the clock and its process is gone: time will not move again.
    pub fn owner_gone(&self) -> bool {
        let owner = self.owner_pid();
        owner != 0 && !process_alive(owner as i32)
    }

    /// Instants run so far.
    pub fn instants(&self) -> u64 {
        self.seg.instants.load(Relaxed)
    }

    /// Joins as `name`, released at `rank` among those due at an instant, and also whenever
    /// a sample arrives on one of `wake_on`.
    pub fn join(
        &self,
        name: &str,
        rank: Rank,
        wake_on: &[&StreamSpec],
    ) -> Result<Participant, SimClockError> {
        refuse_under_systemd()?;
        let mask = wake_on
            .iter()
            .filter_map(|s| stream_index(s))
            .fold(0u64, |m, i| m | (1 << i));
        let pid = std::process::id();
        let slot = self.claim(pid, name, rank, mask)?;
        Ok(Participant {
            clock: *self,
            slot,
            pid,
            name: name.to_string(),
            rank,
            mask,
        })
    }

    fn claim(&self, pid: u32, name: &str, rank: Rank, mask: u64) -> Result<usize, SimClockError> {
        for (i, s) in self.seg.slots.iter().enumerate() {
            if s.state
                .compare_exchange(FREE, CLAIMED, AcqRel, Relaxed)
                .is_err()
            {
                continue;
            }
            s.pid.store(pid, Relaxed);
            s.rank.store(rank as u32, Relaxed);
            for (b, c) in s.name.iter().zip(name.bytes().chain(std::iter::repeat(0))) {
                b.store(c, Relaxed);
            }
            s.wake_at_ns.store(u64::MAX, Relaxed);
            s.wake_mask.store(mask, Relaxed);
            s.reported.store(0, Relaxed);
            s.drops.store(0, Relaxed);
            s.releases.store(0, Relaxed);
            s.busy_wall_ns.store(0, Relaxed);
            let go = s.go.load(Relaxed);
            s.done.store(go, Relaxed);
            s.state.store(JOINED, Release);
            return Ok(i);
        }
        Err(SimClockError::Full)
    }

    /// Who is on the clock now.
    pub fn participants(&self) -> Vec<ParticipantInfo> {
        self.seg
            .slots
            .iter()
            .filter(|s| matches!(s.state.load(Acquire), JOINED | DROPPED))
            .map(|s| ParticipantInfo {
                name: slot_name(s),
                pid: s.pid.load(Relaxed),
                dropped: s.state.load(Acquire) == DROPPED,
                drops: s.drops.load(Relaxed),
                releases: s.releases.load(Relaxed),
                busy_wall_ns: s.busy_wall_ns.load(Relaxed),
            })
            .collect()
    }

    /// Takes the clock as its owner (world_sim). `stall_timeout_ns` of wall time without a
    /// report drops a participant.
    pub fn own(&self, stall_timeout_ns: u64) -> Owner {
        self.seg.owner_pid.store(std::process::id(), Release);
        let pacer = (self.seg.pace_realtime.load(Relaxed) == 1).then(|| Pacer {
            sim_base: self.now_ns(),
            wall_base: monotonic_ns(),
        });
        Owner {
            clock: *self,
            stall_timeout_ns,
            pacer,
            order: Vec::with_capacity(MAX_PARTICIPANTS),
        }
    }
}

/// The position of a stream in the stream table.
pub fn stream_index(spec: &StreamSpec) -> Option<usize> {
    STREAMS.iter().position(|s| s.name == spec.name)
}

fn slot_name(s: &Slot) -> String {
    let bytes: Vec<u8> = s
        .name
        .iter()
        .map(|b| b.load(Relaxed))
        .take_while(|&b| b != 0)
        .collect();
    String::from_utf8_lossy(&bytes).into_owned()
}

/// A participant as the launcher sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParticipantInfo {
    /// Its name.
    pub name: String,
    /// Its pid.
    pub pid: u32,
    /// Dropped from the barrier for stalling or being stopped (until it reports again).
    pub dropped: bool,
    /// Times it was dropped.
    pub drops: u32,
    /// Times it was released.
    pub releases: u64,
    /// Wall time it spent released [ns].
    pub busy_wall_ns: u64,
}

/// How a participant's wait ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimWake {
    /// Released at this simulated time [ns].
    Released(u64),
    /// SIGINT or SIGTERM arrived while waiting (only for an interruptible wait).
    Interrupted,
    /// The owner (world_sim) died: simulated time will not move again.
    OwnerGone,
}

/// One process's place on the clock.
#[derive(Debug)]
pub struct Participant {
    clock: SimClock,
    slot: usize,
    pid: u32,
    name: String,
    rank: Rank,
    mask: u64,
}

impl Participant {
    fn slot(&self) -> &'static Slot {
        &self.clock.seg.slots[self.slot]
    }

    /// The clock.
    pub fn clock(&self) -> SimClock {
        self.clock
    }

    /// Reports that everything due until now is done and that the next work is due at
    /// `deadline_ns` (`u64::MAX`: only when a wake-on stream has data), then blocks until the
    /// owner releases it. An `interruptible` wait also returns when a signal arrives.
    pub fn wait_until(&mut self, deadline_ns: u64, interruptible: bool) -> SimWake {
        let s = self.slot();
        if s.state.load(Acquire) == DROPPED && s.pid.load(Relaxed) == self.pid {
            // Dropped for being slow, and back: due at once.
            s.state.store(JOINED, Release);
        } else if s.state.load(Acquire) != JOINED || s.pid.load(Relaxed) != self.pid {
            // The owner took us for dead; come back in a new slot.
            match self.clock.claim(self.pid, &self.name, self.rank, self.mask) {
                Ok(i) => self.slot = i,
                Err(_) => return SimWake::OwnerGone,
            }
            return self.wait_until(deadline_ns, interruptible);
        }
        s.wake_at_ns.store(deadline_ns, Relaxed);
        s.seen_published
            .store(self.clock.published_sum(self.mask), Relaxed);
        s.reported.store(1, Relaxed);
        let go = s.go.load(Acquire);
        s.done.store(go, Release);
        let seg = self.clock.seg;
        seg.owner_futex.fetch_add(1, Release);
        futex_wake(&seg.owner_futex);
        // Due again within a tick (the controller): the release is about to come.
        if deadline_ns <= self.clock.now_ns() + SPIN_HORIZON_NS
            && spin_until(|| s.go.load(Acquire) != go)
        {
            return SimWake::Released(self.clock.now_ns());
        }
        loop {
            futex_wait(&s.go, go, SLICE_NS);
            if s.go.load(Acquire) != go {
                return SimWake::Released(self.clock.now_ns());
            }
            if self.clock.owner_gone() {
                return SimWake::OwnerGone;
            }
            if interruptible && crate::signals::requested_anywhere() {
                return SimWake::Interrupted;
            }
            if s.state.load(Acquire) != JOINED || s.pid.load(Relaxed) != self.pid {
                return self.wait_until(deadline_ns, interruptible);
            }
        }
    }
}

impl Drop for Participant {
    fn drop(&mut self) {
        let s = self.slot();
        if s.pid.load(Relaxed) == self.pid {
            s.done.store(s.go.load(Acquire), Release);
            s.state.store(FREE, Release);
            let seg = self.clock.seg;
            seg.owner_futex.fetch_add(1, Release);
            futex_wake(&seg.owner_futex);
        }
    }
}

/// Paces simulated time to the wall; behind the wall it slips, never catching up.
#[derive(Debug)]
struct Pacer {
    sim_base: u64,
    wall_base: u64,
}

impl Pacer {
    fn pace(&mut self, sim_ns: u64) {
        let target = self.wall_base + (sim_ns - self.sim_base);
        let wall = monotonic_ns();
        if wall < target {
            crate::rt::sleep_until(target);
        } else {
            (self.sim_base, self.wall_base) = (sim_ns, wall);
        }
    }
}

/// What happened to one participant during an instant.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Departure {
    /// Its process is gone: it left the barrier.
    Died {
        /// Its name.
        name: String,
        /// Its pid.
        pid: u32,
    },
    /// Its process is stopped (SIGSTOP): left out until it reports again.
    Stopped {
        /// Its name.
        name: String,
        /// Its pid.
        pid: u32,
    },
    /// It did not report within the stall budget: dropped until it reports again.
    Dropped {
        /// Its name.
        name: String,
        /// Its pid.
        pid: u32,
        /// Wall time waited [ns].
        waited_ns: u64,
    },
}

/// world_sim's side of the clock.
#[derive(Debug)]
pub struct Owner {
    clock: SimClock,
    stall_timeout_ns: u64,
    pacer: Option<Pacer>,
    order: Vec<(u32, [u8; NAME_BYTES], usize)>,
}

impl Owner {
    /// The clock.
    pub fn clock(&self) -> SimClock {
        self.clock
    }

    /// Waits (wall time, at most `timeout_ns`) until the participants the launcher announced
    /// have all reported once, so that every run starts from the same instant. Returns how
    /// many were still missing.
    pub fn wait_for_start(&mut self, timeout_ns: u64) -> u32 {
        let seg = self.clock.seg;
        let deadline = monotonic_ns() + timeout_ns;
        loop {
            let ticket = seg.owner_futex.load(Acquire);
            let ready = seg
                .slots
                .iter()
                .filter(|s| s.state.load(Acquire) == JOINED && s.reported.load(Acquire) == 1)
                .count() as u32;
            let missing = seg.expected.load(Relaxed).saturating_sub(ready);
            if missing == 0 || monotonic_ns() >= deadline {
                if let Some(p) = &mut self.pacer {
                    (p.sim_base, p.wall_base) = (self.clock.now_ns(), monotonic_ns());
                }
                return missing;
            }
            futex_wait(&seg.owner_futex, ticket, SLICE_NS);
        }
    }

    /// Runs the current instant: releases every participant due now, in rank order, and
    /// waits for each; adds those that died or were dropped meanwhile to `departures`.
    /// Returns how many participants are on the clock.
    pub fn run_instant(&mut self, departures: &mut Vec<Departure>) -> usize {
        let seg = self.clock.seg;
        let now = self.clock.now_ns();
        self.order.clear();
        for (i, s) in seg.slots.iter().enumerate() {
            if s.state.load(Acquire) == JOINED {
                let mut name = [0u8; NAME_BYTES];
                for (n, b) in name.iter_mut().zip(&s.name) {
                    *n = b.load(Relaxed);
                }
                self.order.push((s.rank.load(Relaxed), name, i));
            }
        }
        self.order.sort_unstable();
        for k in 0..self.order.len() {
            let i = self.order[k].2;
            let s = &seg.slots[i];
            if s.state.load(Acquire) != JOINED || s.done.load(Acquire) != s.go.load(Acquire) {
                continue;
            }
            let mask = s.wake_mask.load(Relaxed);
            let data =
                mask != 0 && self.clock.published_sum(mask) != s.seen_published.load(Relaxed);
            if s.wake_at_ns.load(Relaxed) <= now || data {
                if let Some(d) = self.release(s) {
                    departures.push(d);
                }
            }
        }
        self.order.len()
    }

    fn release(&self, s: &Slot) -> Option<Departure> {
        let seg = self.clock.seg;
        let go = s.go.load(Acquire).wrapping_add(1);
        let started = monotonic_ns();
        s.go.store(go, Release);
        futex_wake(&s.go);
        let pid = s.pid.load(Relaxed);
        let mut waited = 0u64;
        // The owner's own waiting when the peer was first seen stopped.
        let mut stopped_since: Option<u64> = None;
        spin_until(|| s.done.load(Acquire) == go);
        loop {
            let ticket = seg.owner_futex.load(Acquire);
            if s.done.load(Acquire) == go || s.state.load(Acquire) != JOINED {
                s.releases.fetch_add(1, Relaxed);
                s.busy_wall_ns.fetch_add(monotonic_ns() - started, Relaxed);
                return None;
            }
            // A stopped process (SIGSTOP) does no work until SIGCONT, on any clock: time goes
            // on without it, as on real time, and it rejoins when it reports again. Only once
            // it stayed stopped for `STOPPED_GRACE_NS` of our own waiting: a pause of the
            // whole cell continues its processes one after another, and the owner may be
            // continued before the peer it waits for.
            match (process_stopped(pid as i32), stopped_since) {
                (false, _) => stopped_since = None,
                (true, None) => stopped_since = Some(waited),
                (true, Some(since)) if waited - since >= STOPPED_GRACE_NS => {
                    s.drops.fetch_add(1, Relaxed);
                    s.state.store(DROPPED, Release);
                    return Some(Departure::Stopped {
                        name: slot_name(s),
                        pid,
                    });
                }
                (true, Some(_)) => {}
            }
            let before = monotonic_ns();
            futex_wait(&seg.owner_futex, ticket, SLICE_NS);
            let slept = monotonic_ns() - before;
            // A wait far longer than asked for is the owner being paused, not the peer.
            waited += slept.min(2 * SLICE_NS);
            if slept >= SLICE_NS / 2 && !process_alive(pid as i32) {
                s.done.store(go, Release);
                s.state.store(FREE, Release);
                return Some(Departure::Died {
                    name: slot_name(s),
                    pid,
                });
            }
            if waited > self.stall_timeout_ns {
                s.drops.fetch_add(1, Relaxed);
                s.state.store(DROPPED, Release);
                return Some(Departure::Dropped {
                    name: slot_name(s),
                    pid,
                    waited_ns: waited,
                });
            }
        }
    }

    /// Moves simulated time to `to_ns` (after the world stepped and before it publishes).
    pub fn advance_to(&mut self, to_ns: u64) {
        if let Some(p) = &mut self.pacer {
            p.pace(to_ns);
        }
        let seg = self.clock.seg;
        seg.now_ns.store(to_ns, Release);
        seg.instants.fetch_add(1, Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::streams;
    use std::sync::{Arc, Mutex};

    const MS: u64 = 1_000_000;

    fn settings(test: &str) -> IpcSettings {
        IpcSettings::new(
            "/tmp/robotcell-simclock-tests/",
            &format!("sc{}_{test}_", std::process::id()),
        )
        .unwrap()
    }

    /// A periodic participant that logs `(now, name)` at every release.
    fn periodic(
        clock: SimClock,
        name: &'static str,
        rank: Rank,
        period: u64,
        until: u64,
        log: Arc<Mutex<Vec<(u64, &'static str)>>>,
    ) -> std::thread::JoinHandle<()> {
        let mut p = clock.join(name, rank, &[]).unwrap();
        std::thread::spawn(move || {
            let mut next = EPOCH_NS + period;
            loop {
                let SimWake::Released(now) = p.wait_until(next, false) else {
                    return;
                };
                log.lock().unwrap().push((now, name));
                next += period;
                if now >= until {
                    return;
                }
            }
        })
    }

    fn run_owner(clock: SimClock, instants: u64) {
        let mut owner = clock.own(5_000 * MS);
        assert_eq!(owner.wait_for_start(10_000 * MS), 0);
        let mut departures = Vec::new();
        for _ in 0..instants {
            owner.run_instant(&mut departures);
            owner.advance_to(clock.now_ns() + MS);
        }
        owner.run_instant(&mut departures);
        assert!(departures.is_empty(), "{departures:?}");
    }

    fn one_run(test: &str) -> Vec<(u64, &'static str)> {
        let ipc = settings(test);
        let clock = SimClock::create(&ipc, 2, false).unwrap();
        let log = Arc::new(Mutex::new(Vec::new()));
        let until = EPOCH_NS + 12 * MS;
        // Joined in the opposite order to their ranks: the rank decides, not the join.
        let b = periodic(
            clock,
            "controller",
            Rank::Controller,
            2 * MS,
            until,
            log.clone(),
        );
        let a = periodic(clock, "camera", Rank::Camera, 3 * MS, until, log.clone());
        run_owner(clock, 12);
        a.join().unwrap();
        b.join().unwrap();
        SimClock::remove(&ipc);
        let log = log.lock().unwrap().clone();
        log
    }

    #[test]
    fn due_participants_run_one_at_a_time_in_rank_order_every_run_alike() {
        let log = one_run("order");
        let t = |ms: u64| EPOCH_NS + ms * MS;
        let expected = vec![
            (t(2), "controller"),
            (t(3), "camera"),
            (t(4), "controller"),
            (t(6), "camera"),
            (t(6), "controller"),
            (t(8), "controller"),
            (t(9), "camera"),
            (t(10), "controller"),
            (t(12), "camera"),
            (t(12), "controller"),
        ];
        assert_eq!(log, expected);
        assert_eq!(one_run("order2"), expected, "a second run is the same run");
    }

    #[test]
    fn a_sample_wakes_its_reader_at_the_same_instant() {
        let ipc = settings("data");
        let clock = SimClock::create(&ipc, 2, false).unwrap();
        let index = stream_index(streams::CAMERA_IMAGE.spec).unwrap();
        let mut camera = clock.join("camera", Rank::Camera, &[]).unwrap();
        let mut vision = clock
            .join(
                "screw_vision",
                Rank::ScrewVision,
                &[streams::CAMERA_IMAGE.spec],
            )
            .unwrap();
        let seen = Arc::new(Mutex::new(Vec::new()));
        let seen2 = seen.clone();
        let v = std::thread::spawn(move || {
            while let SimWake::Released(now) = vision.wait_until(u64::MAX, false) {
                seen2.lock().unwrap().push(now);
                if seen2.lock().unwrap().len() == 2 {
                    return;
                }
            }
        });
        let c = std::thread::spawn(move || {
            for k in [5u64, 9] {
                let SimWake::Released(_) = camera.wait_until(EPOCH_NS + k * MS, false) else {
                    return;
                };
                clock.note_published(index);
            }
            camera.wait_until(u64::MAX, false);
        });
        run_owner(clock, 10);
        v.join().unwrap();
        assert_eq!(
            *seen.lock().unwrap(),
            vec![EPOCH_NS + 5 * MS, EPOCH_NS + 9 * MS]
        );
        drop(c);
        SimClock::remove(&ipc);
    }

    #[test]
    fn a_stalled_participant_is_dropped_and_time_goes_on() {
        let ipc = settings("stall");
        let clock = SimClock::create(&ipc, 1, false).unwrap();
        let mut slow = clock.join("slow", Rank::Supervisor, &[]).unwrap();
        let t = std::thread::spawn(move || {
            if let SimWake::Released(_) = slow.wait_until(EPOCH_NS + MS, false) {
                std::thread::sleep(std::time::Duration::from_millis(600));
            }
            // Back after the drop: it reports again and rejoins.
            slow.wait_until(EPOCH_NS + 3 * MS, false)
        });
        let mut owner = clock.own(200 * MS);
        assert_eq!(owner.wait_for_start(10_000 * MS), 0);
        let mut departures = Vec::new();
        let started = monotonic_ns();
        for _ in 0..4 {
            owner.run_instant(&mut departures);
            owner.advance_to(clock.now_ns() + MS);
        }
        let waited = monotonic_ns() - started;
        assert!(
            matches!(&departures[..], [Departure::Dropped { name, .. }] if name == "slow"),
            "{departures:?}"
        );
        assert!(
            waited < 590 * MS,
            "the owner went on before the stall ended ({waited} ns)"
        );
        assert_eq!(clock.participants()[0].drops, 1);
        // It rejoins and is released again.
        while clock.participants()[0].dropped {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
        owner.run_instant(&mut departures);
        assert_eq!(t.join().unwrap(), SimWake::Released(clock.now_ns()));
        SimClock::remove(&ipc);
    }

    #[test]
    fn a_participant_that_leaves_is_not_waited_for() {
        let ipc = settings("leave");
        let clock = SimClock::create(&ipc, 0, false).unwrap();
        let gone = clock.join("gone", Rank::Camera, &[]).unwrap();
        drop(gone);
        let mut owner = clock.own(100 * MS);
        let mut departures = Vec::new();
        owner.run_instant(&mut departures);
        assert!(departures.is_empty() && clock.participants().is_empty());
        SimClock::remove(&ipc);
    }

    #[test]
    fn a_foreign_file_is_refused() {
        let ipc = settings("foreign");
        std::fs::write(ipc.sim_clock_path(), b"not a clock").unwrap();
        let err = SimClock::open_or_create(&ipc).unwrap_err();
        assert!(matches!(err, SimClockError::Layout { .. }), "{err}");
        SimClock::remove(&ipc);
    }
}
