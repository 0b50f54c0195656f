//! Typed ports opened from a row of the stream table. This is the only module that runs
//! iceoryx2's service-builder chain; the quality of service comes from the [`StreamSpec`].
//!
//! - [`Publisher`] loans a sample, lets the caller fill it in place, stamps the header and
//!   sends it (and fires the paired event for streams whose readers sleep).
//! - [`Latest`] returns the newest valid sample without blocking, with its age and staleness.
//! - [`Every`] hands over every sample in order, counting gaps (the recorder, probes).
//! - [`DataWait`] sleeps until the paired event fires or a deadline passes.

use crate::clock::now_ns;
use crate::node::CellNode;
use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use shared_types::samples::{header_flags, Payload};
use shared_types::streams::{Stream, StreamSpec};
use shared_types::validate::SampleError;
use std::time::Duration;

/// Event id fired after each sample.
const DATA_EVENT: usize = 0;
/// Event id iceoryx2 fires when the dead-node cleanup removes a dead publisher's notifier.
const PUBLISHER_DEAD_EVENT: usize = 1;
/// Publishers admitted per stream: the owner, and one spare for a restarting owner whose dead
/// predecessor has not been cleaned up yet, or for `cell replay`.
const MAX_PUBLISHERS: usize = 2;
/// Samples a reader may hold while it receives the next one (Latest holds one).
const MAX_BORROWED: usize = 2;
/// A sample stamped this far in the future is implausible [ns].
const FUTURE_TOLERANCE_NS: u64 = 1_000_000;

/// Why a port could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum PortOpenError {
    /// The stream's name is not a valid service name.
    #[error("{stream}: invalid service name")]
    BadName {
        /// The stream.
        stream: &'static str,
    },
    /// iceoryx2 refused (e.g. a layout mismatch: `IncompatibleTypes`, or too many ports).
    #[error("{stream}: cannot open the {what}: {reason}")]
    Iceoryx {
        /// The stream.
        stream: &'static str,
        /// Which part failed (service, publisher, subscriber, event, ...).
        what: &'static str,
        /// iceoryx2's error, as text.
        reason: String,
    },
}

/// Why a sample could not be published.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PublishError {
    /// No shared-memory slot was free (readers hold too many).
    #[error("no sample could be loaned")]
    Loan,
    /// iceoryx2 failed to deliver.
    #[error("the sample could not be sent")]
    Send,
    /// The filled sample failed validation and was not sent.
    #[error("the sample is invalid: {0}")]
    Invalid(SampleError),
}

fn iox_error(stream: &'static str, what: &'static str) -> impl Fn(String) -> PortOpenError {
    move |reason| PortOpenError::Iceoryx {
        stream,
        what,
        reason,
    }
}

fn service_name(spec: &'static StreamSpec) -> Result<ServiceName, PortOpenError> {
    ServiceName::new(spec.name).map_err(|_| PortOpenError::BadName { stream: spec.name })
}

type PubSub<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;
type EventFactory = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

impl CellNode {
    fn pubsub<T: Payload>(&self, spec: &'static StreamSpec) -> Result<PubSub<T>, PortOpenError> {
        self.node
            .service_builder(&service_name(spec)?)
            .publish_subscribe::<T>()
            .enable_safe_overflow(true)
            .history_size(1)
            .subscriber_max_buffer_size(spec.buffer)
            .subscriber_max_borrowed_samples(MAX_BORROWED)
            .max_subscribers(spec.max_subscribers())
            .max_publishers(MAX_PUBLISHERS)
            .open_or_create()
            .map_err(|e| iox_error(spec.name, "service")(format!("{e:?}")))
    }

    fn event(&self, spec: &'static StreamSpec) -> Result<EventFactory, PortOpenError> {
        self.node
            .service_builder(&service_name(spec)?)
            .event()
            .max_notifiers(MAX_PUBLISHERS)
            .max_listeners(spec.max_subscribers())
            .event_id_max_value(PUBLISHER_DEAD_EVENT)
            .notifier_dead_event(EventId::new(PUBLISHER_DEAD_EVENT))
            .disable_notifier_created_event()
            .disable_notifier_dropped_event()
            .open_or_create()
            .map_err(|e| iox_error(spec.name, "event service")(format!("{e:?}")))
    }

    /// Opens the publisher of `stream`.
    pub fn publisher<T: Payload>(&self, stream: &Stream<T>) -> Result<Publisher<T>, PortOpenError> {
        let spec = stream.spec;
        let publisher = self
            .pubsub::<T>(spec)?
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(|e| iox_error(spec.name, "publisher")(format!("{e:?}")))?;
        let notifier = match spec.wakes_readers {
            true => Some(
                self.event(spec)?
                    .notifier_builder()
                    .default_event_id(EventId::new(DATA_EVENT))
                    .create()
                    .map_err(|e| iox_error(spec.name, "notifier")(format!("{e:?}")))?,
            ),
            false => None,
        };
        Ok(Publisher {
            spec,
            publisher,
            notifier,
            sequence: 0,
            flags: 0,
            stream_index: crate::sim_clock::stream_index(spec).unwrap_or(usize::MAX),
        })
    }

    fn subscriber<T: Payload>(
        &self,
        spec: &'static StreamSpec,
        buffer: usize,
    ) -> Result<IoxSubscriber<ipc::Service, T, ()>, PortOpenError> {
        self.pubsub::<T>(spec)?
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(|e| iox_error(spec.name, "subscriber")(format!("{e:?}")))
    }

    /// Opens a newest-sample reader of `stream`, judged against `budget_ns` (usually
    /// `CellConfig::staleness_budget_ns`, else the table's default).
    pub fn latest<T: Payload>(
        &self,
        stream: &Stream<T>,
        budget_ns: Option<u64>,
    ) -> Result<Latest<T>, PortOpenError> {
        let subscriber = self.subscriber::<T>(stream.spec, MAX_BORROWED)?;
        Ok(Latest {
            spec: stream.spec,
            subscriber,
            held: None,
            budget_ns,
            data_age_budget_ns: None,
            track: SequenceTrack::for_stream(stream.spec),
        })
    }

    /// Opens an every-sample reader of `stream`, with the table's full buffer.
    pub fn every<T: Payload>(&self, stream: &Stream<T>) -> Result<Every<T>, PortOpenError> {
        let subscriber = self.subscriber::<T>(stream.spec, stream.spec.buffer)?;
        Ok(Every {
            spec: stream.spec,
            subscriber,
            track: SequenceTrack::for_stream(stream.spec),
        })
    }

    /// Opens a waiter on the event paired with `stream` (only streams that wake readers).
    pub fn data_wait<T: Payload>(&self, stream: &Stream<T>) -> Result<DataWait, PortOpenError> {
        let spec = stream.spec;
        if !spec.wakes_readers {
            return Err(iox_error(spec.name, "event service")(
                "this stream does not wake readers; poll it".into(),
            ));
        }
        let listener = self
            .event(spec)?
            .listener_builder()
            .create()
            .map_err(|e| iox_error(spec.name, "listener")(format!("{e:?}")))?;
        Ok(DataWait { spec, listener })
    }
}

/// How [`Publisher::send`] treats a filled sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum SendMode {
    /// Stamp the header, validate, send.
    Checked,
    /// Stamp the header, send without validating.
    Unchecked,
    /// Send exactly as filled.
    AsIs,
    /// Keep the filled sequence and flags, stamp the given source time and the publish
    /// time, validate, send.
    Imported,
}

/// The publisher of one stream; it numbers and stamps every sample.
#[derive(Debug)]
pub struct Publisher<T: Payload> {
    spec: &'static StreamSpec,
    publisher: IoxPublisher<ipc::Service, T, ()>,
    notifier: Option<Notifier<ipc::Service>>,
    sequence: u64,
    /// [`header_flags`] set on every sample (`cell replay` sets REPLAYED).
    flags: u32,
    /// The stream's row in the table, for the simulated clock's wake-ups.
    stream_index: usize,
}

impl<T: Payload> Publisher<T> {
    /// The stream.
    pub fn spec(&self) -> &'static StreamSpec {
        self.spec
    }

    /// The sequence number the next sample will carry.
    pub fn next_sequence(&self) -> u64 {
        self.sequence
    }

    /// Marks every sample this publisher sends as replayed ([`header_flags::REPLAYED`]):
    /// `cell replay`'s publishers, so no consumer can take recorded data for live data.
    pub fn mark_replayed(&mut self) {
        self.flags |= header_flags::REPLAYED;
    }

    /// Loans a slot, lets `fill` write the payload in place, validates it, stamps the header
    /// (sequence, `source_time_ns`, publish time, flags) and sends it. Returns the sequence
    /// sent. `fill` sees the slot's previous contents: write every field that matters.
    pub fn publish(
        &mut self,
        source_time_ns: u64,
        fill: impl FnOnce(&mut T),
    ) -> Result<u64, PublishError> {
        self.send(source_time_ns, 0, fill, SendMode::Checked)
    }

    /// As [`Publisher::publish`], for a sample computed from inputs whose header flags were
    /// `inherited`: a result of replayed data is replayed data too.
    pub fn publish_derived(
        &mut self,
        source_time_ns: u64,
        inherited: u32,
        fill: impl FnOnce(&mut T),
    ) -> Result<u64, PublishError> {
        let inherited = inherited & header_flags::ALL;
        self.send(source_time_ns, inherited, fill, SendMode::Checked)
    }

    /// As [`Publisher::publish`], but sends even an invalid sample. For fault injection only
    /// (`cell chaos`): consumers must cope with what this sends.
    pub fn publish_unvalidated(
        &mut self,
        source_time_ns: u64,
        fill: impl FnOnce(&mut T),
    ) -> Result<u64, PublishError> {
        self.send(source_time_ns, 0, fill, SendMode::Unchecked)
    }

    /// Sends exactly what `fill` writes, header included: no stamping, no validation. For
    /// fault injection only (`cell chaos` replays a frozen header with it).
    pub fn publish_as_is(&mut self, fill: impl FnOnce(&mut T)) -> Result<u64, PublishError> {
        self.send(0, 0, fill, SendMode::AsIs)
    }

    /// Sends a sample that arrived from another host (`cell-bridge`): `fill` writes its bytes
    /// as the peer sent them; their sequence and flags stay, the source time becomes
    /// `source_time_ns` (the peer's, moved onto this host's clock) and the publish time the
    /// import's, so a reader's staleness measures the whole path. Validated like any sample.
    pub fn publish_imported(
        &mut self,
        source_time_ns: u64,
        fill: impl FnOnce(&mut T),
    ) -> Result<u64, PublishError> {
        self.send(source_time_ns, 0, fill, SendMode::Imported)
    }

    fn send(
        &mut self,
        source_time_ns: u64,
        inherited: u32,
        fill: impl FnOnce(&mut T),
        how: SendMode,
    ) -> Result<u64, PublishError> {
        let mut sample = self
            .publisher
            .loan_uninit()
            .map_err(|_| PublishError::Loan)?;
        // SAFETY: the slot lives in a shared-memory segment that the OS zero-filled when it was
        // created and that only ever holds `T` values written by publishers of this service;
        // `T: Pod`, so every byte pattern in it is a valid `T`. Large frames are thus filled in
        // place, never built on the stack (NOTES section 4).
        let payload: &mut T = unsafe { &mut *sample.payload_mut().as_mut_ptr() };
        fill(payload);
        let mut sequence = self.sequence;
        if how == SendMode::Imported {
            let publish_time_ns = now_ns();
            let header = payload.header_mut();
            sequence = header.sequence;
            header.source_time_ns = source_time_ns.min(publish_time_ns);
            header.publish_time_ns = publish_time_ns;
        } else if how != SendMode::AsIs {
            let publish_time_ns = now_ns();
            *payload.header_mut() = shared_types::samples::SampleHeader {
                sequence,
                source_time_ns: source_time_ns.min(publish_time_ns),
                publish_time_ns,
                flags: self.flags | inherited,
                reserved: 0,
            };
        }
        if matches!(how, SendMode::Checked | SendMode::Imported) {
            payload.validate().map_err(PublishError::Invalid)?;
        }
        // SAFETY: see above; the payload is a fully written `T`.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|_| PublishError::Send)?;
        self.sequence += 1;
        if let Some(clock) = crate::clock::simulated() {
            clock.note_published(self.stream_index);
        }
        if let Some(notifier) = &self.notifier {
            // A reader that misses a wake-up still finds the sample on its next wait.
            let _ = notifier.notify();
        }
        Ok(sequence)
    }
}

/// The header flags a process's outputs inherit from its inputs. Once a replayed sample has
/// entered a process's state (a tracker, a state machine), everything it computes later
/// carries it too, so the mark stays until the process restarts.
#[derive(Debug, Default, Clone, Copy)]
pub struct Inherited {
    flags: u32,
}

impl Inherited {
    /// Takes in the flags of an input of `stream` read by `process`; warns once when a
    /// replayed sample first enters.
    pub fn see(&mut self, process: &str, stream: &str, flags: u32) {
        let new = flags & header_flags::ALL & !self.flags;
        if new & header_flags::REPLAYED != 0 {
            tracing::warn!(
                "{stream}: a replayed sample entered {process}; everything it publishes is \
                 marked replayed until it restarts"
            );
        }
        self.flags |= new;
    }

    /// The flags to publish with ([`Publisher::publish_derived`]).
    pub fn flags(&self) -> u32 {
        self.flags
    }
}

/// Counts of what a reader dropped or noticed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReadCounters {
    /// Valid samples taken.
    pub received: u64,
    /// Samples that failed validation or were stamped in the future.
    pub invalid: u64,
    /// Samples whose sequence did not move forward (repeats, replays of old data).
    pub out_of_order: u64,
    /// Sequence numbers never seen: overwritten before we read them, or lost.
    pub skipped: u64,
    /// Times the sample origin changed while the previous publisher was still live (its last
    /// sample younger than the stream's nominal period times [`RESTART_PERIODS`]): two
    /// publishers on a one-publisher stream, a fault.
    pub publisher_changes: u64,
    /// Times the origin changed after the previous publisher had gone quiet: a restart.
    pub publisher_restarts: u64,
    /// Valid samples taken that carry [`header_flags::REPLAYED`] (recorded data).
    pub replayed: u64,
}

impl ReadCounters {
    /// Samples rejected plus changes and restarts of the publisher: what a reader that does
    /// not latch should at least report.
    pub fn anomalies(&self) -> u64 {
        self.invalid + self.out_of_order + self.publisher_changes + self.publisher_restarts
    }
}

/// A new publisher that appears within this many nominal periods of the old one's last sample
/// is a second publisher, not a restart (a restart takes a process start, far longer).
pub const RESTART_PERIODS: u64 = 3;

/// Why the last rejected sample was rejected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rejection {
    /// It failed validation.
    Invalid(SampleError),
    /// Its publish time lies in the future.
    FromTheFuture {
        /// Its publish time [ns].
        publish_ns: u64,
    },
    /// Its sequence did not move forward.
    OutOfOrder {
        /// The last sequence accepted.
        last: u64,
        /// The sequence received.
        got: u64,
    },
}

#[derive(Debug, Default)]
struct SequenceTrack {
    origin: Option<UniquePublisherId>,
    last_sequence: u64,
    last_publish_ns: u64,
    /// How close after the old publisher's last sample a new origin counts as concurrent [ns].
    concurrent_ns: u64,
    counters: ReadCounters,
    last_rejection: Option<Rejection>,
}

impl SequenceTrack {
    fn for_stream(spec: &StreamSpec) -> Self {
        SequenceTrack {
            concurrent_ns: RESTART_PERIODS * spec.period_ns(),
            ..Default::default()
        }
    }

    /// Judges one sample; `Ok` means take it.
    fn admit<T: Payload>(&mut self, origin: UniquePublisherId, payload: &T, now_ns: u64) -> bool {
        let verdict = self.judge(origin, payload, now_ns);
        match verdict {
            Ok(()) => {
                self.counters.received += 1;
                if payload.header().flags & header_flags::REPLAYED != 0 {
                    self.counters.replayed += 1;
                }
            }
            Err(r) => {
                match r {
                    Rejection::OutOfOrder { .. } => self.counters.out_of_order += 1,
                    _ => self.counters.invalid += 1,
                }
                self.last_rejection = Some(r);
            }
        }
        verdict.is_ok()
    }

    fn judge<T: Payload>(
        &mut self,
        origin: UniquePublisherId,
        payload: &T,
        now_ns: u64,
    ) -> Result<(), Rejection> {
        payload.validate().map_err(Rejection::Invalid)?;
        let header = payload.header();
        // `now_ns` was read before the receive; a sample sent since then is not from the future,
        // so look at the clock again before calling it implausible.
        if header.publish_time_ns > now_ns + FUTURE_TOLERANCE_NS
            && header.publish_time_ns > crate::clock::now_ns() + FUTURE_TOLERANCE_NS
        {
            return Err(Rejection::FromTheFuture {
                publish_ns: header.publish_time_ns,
            });
        }
        let seq = header.sequence;
        if self.origin != Some(origin) {
            if self.origin.is_some() {
                let quiet = header.publish_time_ns.saturating_sub(self.last_publish_ns);
                if quiet < self.concurrent_ns {
                    self.counters.publisher_changes += 1;
                } else {
                    self.counters.publisher_restarts += 1;
                }
            }
            self.origin = Some(origin);
        } else if seq <= self.last_sequence {
            return Err(Rejection::OutOfOrder {
                last: self.last_sequence,
                got: seq,
            });
        } else {
            self.counters.skipped += seq - self.last_sequence - 1;
        }
        self.last_sequence = seq;
        self.last_publish_ns = header.publish_time_ns;
        Ok(())
    }
}

/// How old the newest sample of a [`Latest`] is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Freshness {
    /// No valid sample yet.
    NoData,
    /// Within budget (or the stream has none).
    Fresh {
        /// Age since publish [ns].
        age_ns: u64,
    },
    /// Past its budget.
    Stale {
        /// Age since publish [ns].
        age_ns: u64,
    },
}

impl Freshness {
    /// True for [`Freshness::Fresh`].
    pub fn is_fresh(self) -> bool {
        matches!(self, Freshness::Fresh { .. })
    }
}

/// Returns the newest valid sample of a stream without blocking.
#[derive(Debug)]
pub struct Latest<T: Payload> {
    spec: &'static StreamSpec,
    subscriber: IoxSubscriber<ipc::Service, T, ()>,
    held: Option<Sample<ipc::Service, T, ()>>,
    budget_ns: Option<u64>,
    data_age_budget_ns: Option<u64>,
    track: SequenceTrack,
}

impl<T: Payload> Latest<T> {
    /// Takes everything pending, keeps the newest valid sample, and says how fresh it is.
    /// Bad samples are counted and dropped; they never replace a good one.
    pub fn poll(&mut self, now_ns: u64) -> Freshness {
        // A receive error (e.g. a broken connection) leaves the held sample to age and go stale.
        while let Ok(Some(sample)) = self.subscriber.receive() {
            if self.track.admit(sample.origin(), sample.payload(), now_ns) {
                self.held = Some(sample);
            }
        }
        self.freshness(now_ns)
    }

    /// The freshness of the held sample at `now_ns`, without receiving.
    pub fn freshness(&self, now_ns: u64) -> Freshness {
        let Some(sample) = &self.held else {
            return Freshness::NoData;
        };
        let age_ns = now_ns.saturating_sub(sample.payload().header().publish_time_ns);
        match self.budget_ns {
            Some(budget) if age_ns > budget => Freshness::Stale { age_ns },
            _ => Freshness::Fresh { age_ns },
        }
    }

    /// The newest valid sample, however old.
    pub fn sample(&self) -> Option<&T> {
        self.held.as_ref().map(|s| s.payload())
    }

    /// The staleness budget in force [ns].
    pub fn budget_ns(&self) -> Option<u64> {
        self.budget_ns
    }

    /// Judges the age of the data behind a sample (now minus its source time) against
    /// `budget_ns` (usually `CellConfig::data_age_budget_ns`) instead of the staleness budget.
    pub fn judging_data_age(mut self, budget_ns: Option<u64>) -> Self {
        self.data_age_budget_ns = budget_ns;
        self
    }

    /// The budget the data behind a sample is judged against: the data-age budget if given,
    /// else the staleness budget (where the source time is the publish time).
    pub fn data_age_budget_ns(&self) -> Option<u64> {
        self.data_age_budget_ns.or(self.budget_ns)
    }

    /// What was dropped so far.
    pub fn counters(&self) -> ReadCounters {
        self.track.counters
    }

    /// Why the last rejected sample was rejected.
    pub fn last_rejection(&self) -> Option<Rejection> {
        self.track.last_rejection
    }

    /// The stream.
    pub fn spec(&self) -> &'static StreamSpec {
        self.spec
    }
}

/// Hands over every sample of a stream, in order, counting what was lost.
#[derive(Debug)]
pub struct Every<T: Payload> {
    spec: &'static StreamSpec,
    subscriber: IoxSubscriber<ipc::Service, T, ()>,
    track: SequenceTrack,
}

impl<T: Payload> Every<T> {
    /// Calls `on_sample` for each pending valid sample; returns how many it was given.
    pub fn drain(&mut self, now_ns: u64, mut on_sample: impl FnMut(&T)) -> usize {
        let mut taken = 0;
        while let Ok(Some(sample)) = self.subscriber.receive() {
            if self.track.admit(sample.origin(), sample.payload(), now_ns) {
                on_sample(sample.payload());
                taken += 1;
            }
        }
        taken
    }

    /// What was dropped so far.
    pub fn counters(&self) -> ReadCounters {
        self.track.counters
    }

    /// Why the last rejected sample was rejected.
    pub fn last_rejection(&self) -> Option<Rejection> {
        self.track.last_rejection
    }

    /// The stream.
    pub fn spec(&self) -> &'static StreamSpec {
        self.spec
    }
}

/// What ended a [`DataWait::wait`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// A publisher sent data.
    Data,
    /// iceoryx2's dead-node cleanup removed a dead publisher of the stream.
    PublisherDied,
    /// The deadline passed with nothing.
    Deadline,
    /// A signal interrupted the wait.
    Interrupted,
}

/// Sleeps until the event paired with a stream fires.
#[derive(Debug)]
pub struct DataWait {
    spec: &'static StreamSpec,
    listener: Listener<ipc::Service>,
}

impl DataWait {
    /// Blocks until data arrives, a publisher is found dead, or `deadline` passes.
    pub fn wait(&self, deadline: Duration) -> Wake {
        let mut wake = Wake::Deadline;
        let mut note = |activation: EventActivation| {
            if activation.id.as_value() == PUBLISHER_DEAD_EVENT {
                wake = Wake::PublisherDied;
            } else if wake == Wake::Deadline {
                wake = Wake::Data;
            }
        };
        match self.listener.timed_wait(&mut note, deadline) {
            Ok(_) => wake,
            Err(_) => Wake::Interrupted,
        }
    }

    /// The stream.
    pub fn spec(&self) -> &'static StreamSpec {
        self.spec
    }
}
