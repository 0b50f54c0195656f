//! Applying and undoing one fault of the matrix on a running cell, on either clock.
//!
//! Process faults are signals to a child of the campaign's own launcher, by pid. Starvation
//! is a duty cycle of SIGSTOP and SIGCONT driven from the campaign's loop on the cell's clock,
//! so it starves alike on simulated and real time (on simulated time a stopped participant is
//! left out of the barrier, as a stopped process does no work while time goes on). A rogue
//! publisher is a second publisher of the target's stream in this process.

use super::matrix::{Kind, Target};
use anyhow::{Context, Result};
use cell_runtime::ports::{Latest, Publisher};
use shared_types::samples::{KinectSkeleton, Payload, RobotState, ScrewTable, SupervisorMode};
use shared_types::streams::{self, Stream};

/// CPU starvation: the process runs `STARVE_RUN_NS` out of every `STARVE_CYCLE_NS` of the
/// cell's clock; the rest of the time it is stopped, as behind a hog at higher priority.
pub const STARVE_CYCLE_NS: u64 = 300_000_000;
const STARVE_RUN_NS: u64 = 5_000_000;

/// What a bad sample is, taken in turn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// A NaN in a number the reader checks.
    Nan,
    /// A number far outside its plausible range.
    OutOfRange,
    /// A live sample's copy marked replayed (`header_flags::REPLAYED`).
    Replayed,
}

impl Variant {
    /// The `n`-th bad sample's variant.
    pub fn nth(n: usize) -> Variant {
        [Variant::Nan, Variant::OutOfRange, Variant::Replayed][n % 3]
    }
}

/// A payload the campaign knows how to spoil.
pub trait Spoil: Payload {
    /// Writes `value` into a number the validation checks.
    fn spoil(&mut self, value: f64);
}

impl Spoil for RobotState {
    fn spoil(&mut self, value: f64) {
        self.q[0] = value;
    }
}
impl Spoil for KinectSkeleton {
    fn spoil(&mut self, value: f64) {
        self.confidence[0] = value as f32;
    }
}
impl Spoil for ScrewTable {
    fn spoil(&mut self, value: f64) {
        self.q_at_capture[0] = value;
    }
}
impl Spoil for SupervisorMode {
    fn spoil(&mut self, value: f64) {
        self.hand_point[0] = value;
    }
}

/// A second publisher on a stream, with a reader of the live one to copy from.
struct Rogue<T: Spoil> {
    out: Publisher<T>,
    live: Latest<T>,
    kind: Kind,
    variant: Variant,
    frozen: Option<T>,
    last_ns: u64,
    period_ns: u64,
}

impl<T: Spoil> Rogue<T> {
    fn open(
        session: &crate::launcher::Session,
        stream: &Stream<T>,
        kind: Kind,
        variant: Variant,
        seed: Option<T>,
    ) -> Result<Box<Self>> {
        let mut out = session.node.publisher(stream)?;
        if kind == Kind::BadSample && variant == Variant::Replayed {
            out.mark_replayed();
        }
        Ok(Box::new(Rogue {
            out,
            live: session.node.latest(stream, None)?,
            kind,
            variant,
            frozen: seed,
            last_ns: 0,
            period_ns: stream.spec.period_ns(),
        }))
    }

    /// Sends at the stream's rate: copies of the newest live sample, or of the seed (the
    /// campaign's own newest sample) until one came.
    fn send(&mut self, now: u64) {
        self.live.poll(now);
        let Some(live) = self.live.sample().copied().or(self.frozen) else {
            return;
        };
        if self.last_ns != 0 && now < self.last_ns + self.period_ns {
            return;
        }
        self.last_ns = now;
        let frozen = *self.frozen.get_or_insert(live);
        let _ = match (self.kind, self.variant) {
            // The same sample as it was, header and all.
            (Kind::FrozenPublisher, _) => self.out.publish_as_is(|s| *s = frozen),
            (_, Variant::Replayed) => self.out.publish(now, |s| *s = live),
            (_, v) => {
                let value = if v == Variant::Nan { f64::NAN } else { 1e9 };
                self.out.publish_unvalidated(now, |s| {
                    *s = live;
                    s.spoil(value);
                })
            }
        };
    }
}

/// A rogue on one of the controller's inputs.
enum AnyRogue {
    State(Box<Rogue<RobotState>>),
    Skeleton(Box<Rogue<KinectSkeleton>>),
    Screws(Box<Rogue<ScrewTable>>),
    Mode(Box<Rogue<SupervisorMode>>),
}

impl AnyRogue {
    fn send(&mut self, now: u64) {
        match self {
            AnyRogue::State(r) => r.send(now),
            AnyRogue::Skeleton(r) => r.send(now),
            AnyRogue::Screws(r) => r.send(now),
            AnyRogue::Mode(r) => r.send(now),
        }
    }
}

/// The campaign's newest sample of each controller input: what a rogue copies first.
#[derive(Debug, Default, Clone, Copy)]
pub struct Seeds {
    pub state: Option<RobotState>,
    pub skeleton: Option<KinectSkeleton>,
    pub screws: Option<ScrewTable>,
    pub mode: Option<SupervisorMode>,
}

/// One applied fault.
pub struct Injection {
    kind: Kind,
    pid: Option<i32>,
    rogue: Option<AnyRogue>,
    start_ns: u64,
    running: bool,
}

fn signal(pid: i32, sig: libc::c_int) {
    // SAFETY: signalling a child of this campaign's launcher, by its pid.
    unsafe { libc::kill(pid, sig) };
}

impl Injection {
    /// Applies `kind` to `target` at `now` on the cell's clock.
    pub fn apply(
        session: &crate::launcher::Session,
        target: Target,
        kind: Kind,
        variant: Variant,
        seeds: &Seeds,
        now: u64,
    ) -> Result<Injection> {
        let mut inj = Injection {
            kind,
            pid: None,
            rogue: None,
            start_ns: now,
            running: true,
        };
        match kind {
            Kind::Kill | Kind::Freeze | Kind::Starve | Kind::Stuck => {
                let pid = session
                    .pid_of(target.process())
                    .with_context(|| format!("{} is not running", target.process()))?;
                inj.pid = Some(pid);
                match kind {
                    Kind::Kill => signal(pid, libc::SIGKILL),
                    Kind::Freeze | Kind::Starve => {
                        signal(pid, libc::SIGSTOP);
                        inj.running = false;
                    }
                    _ => signal(pid, libc::SIGUSR1),
                }
            }
            Kind::FrozenPublisher | Kind::BadSample => {
                let rogue = match target {
                    Target::WorldSim => AnyRogue::State(Rogue::open(
                        session,
                        &streams::ROBOT_STATE,
                        kind,
                        variant,
                        seeds.state,
                    )?),
                    Target::Kinect => AnyRogue::Skeleton(Rogue::open(
                        session,
                        &streams::KINECT_SKELETON,
                        kind,
                        variant,
                        seeds.skeleton,
                    )?),
                    Target::ScrewVision => AnyRogue::Screws(Rogue::open(
                        session,
                        &streams::VISION_SCREWS,
                        kind,
                        variant,
                        seeds.screws,
                    )?),
                    Target::Supervisor => AnyRogue::Mode(Rogue::open(
                        session,
                        &streams::SUPERVISOR_MODE,
                        kind,
                        variant,
                        seeds.mode,
                    )?),
                    Target::Camera => {
                        anyhow::bail!("no rogue camera/image: {kind:?} on camera is unreachable")
                    }
                };
                inj.rogue = Some(rogue);
                inj.keep_going(now);
            }
        }
        Ok(inj)
    }

    /// Keeps the fault up at `now`: the starvation's duty cycle, the rogue's samples.
    pub fn keep_going(&mut self, now: u64) {
        if let (Kind::Starve, Some(pid)) = (self.kind, self.pid) {
            let run = (now - self.start_ns) % STARVE_CYCLE_NS < STARVE_RUN_NS;
            if run != self.running {
                signal(pid, if run { libc::SIGCONT } else { libc::SIGSTOP });
                self.running = run;
            }
        }
        if let Some(rogue) = self.rogue.as_mut() {
            rogue.send(now);
        }
    }

    /// Undoes the fault (a killed process is the launcher's to restart).
    pub fn undo(self) {
        match (self.kind, self.pid) {
            (Kind::Freeze | Kind::Starve, Some(pid)) => signal(pid, libc::SIGCONT),
            (Kind::Stuck, Some(pid)) => signal(pid, libc::SIGUSR1),
            _ => {}
        }
    }
}
