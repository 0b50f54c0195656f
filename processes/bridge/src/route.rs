//! One import route's rules, apart from Zenoh and shared memory: what arrives is checked on
//! the wire, its source time moved onto this host's clock (or held back), its payload
//! validated, and its sequence followed. A sequence that goes back is the peer's publisher
//! starting again, so this host's publisher starts again too: readers see a new publisher, as
//! after a local restart. Everything refused is counted by kind and warned about at most once a
//! second.

use crate::import::local_source_time;
use crate::offset::Estimate;
use crate::wire;
use serde_json::json;
use shared_types::streams::StreamSpec;
use shared_types::validate::SampleError;
use std::collections::BTreeMap;
use std::fmt::Display;

/// The least time between two warnings of one route [ns].
pub const WARNING_PERIOD_NS: u64 = 1_000_000_000;

/// This host's end of a route: the typed publisher the samples go out on.
pub trait SamplePort {
    /// Whether the bytes hold a valid payload (finite, in range), before anything is sent.
    fn validate(&mut self, bytes: &[u8]) -> Result<(), SampleError>;
    /// Publishes the bytes with `source_time_ns` on this host's clock.
    fn publish(&mut self, bytes: &[u8], source_time_ns: u64) -> Result<(), String>;
    /// Opens the publisher again: readers see a new publisher.
    fn reopen(&mut self) -> Result<(), String>;
}

/// What one import route has seen.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct ImportCounters {
    /// Samples published on this host.
    pub imported: u64,
    /// Samples refused on the wire, by [`wire::Refusal::kind`].
    pub refused: BTreeMap<&'static str, u64>,
    /// Samples held back for the clock offset, by [`crate::import::Held::kind`].
    pub held: BTreeMap<&'static str, u64>,
    /// Samples whose payload did not validate, or that could not be published.
    pub invalid: u64,
    /// Times the peer's publisher started again (its sequence went back).
    pub peer_restarts: u64,
}

/// What became of one sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Published on this host.
    Imported,
    /// Published after this host's publisher started again.
    ImportedAfterRestart,
    /// Refused or held back: counted, never published.
    Dropped,
}

/// One import route's state.
#[derive(Debug)]
pub struct ImportRoute {
    /// The Zenoh key expression, for messages.
    pub key: String,
    spec: &'static StreamSpec,
    /// `[bridge] max_clock_uncertainty_ms` [ns].
    bound_ns: u64,
    /// The sequence of the last sample taken from the peer.
    last_sequence: Option<u64>,
    counters: ImportCounters,
    last_warning_ns: Option<u64>,
}

impl ImportRoute {
    /// A route of `spec` on `key`, holding back what can halt while the offset is less sure
    /// than `bound_ns`.
    pub fn new(key: &str, spec: &'static StreamSpec, bound_ns: u64) -> ImportRoute {
        ImportRoute {
            key: key.to_string(),
            spec,
            bound_ns,
            last_sequence: None,
            counters: ImportCounters::default(),
            last_warning_ns: None,
        }
    }

    /// What the route has seen so far.
    pub fn counters(&self) -> &ImportCounters {
        &self.counters
    }

    /// Takes one sample from the wire at `now_ns`: publishes it on `port` if it passes.
    pub fn take(
        &mut self,
        port: &mut dyn SamplePort,
        attachment: Option<&[u8]>,
        bytes: &[u8],
        estimate: Option<Estimate>,
        now_ns: u64,
    ) -> Outcome {
        let header = match wire::check(self.spec, attachment, bytes) {
            Ok(h) => h,
            Err(r) => {
                *self.counters.refused.entry(r.kind()).or_default() += 1;
                self.warn(now_ns, &r);
                return Outcome::Dropped;
            }
        };
        let source = match local_source_time(self.spec, &header, estimate, self.bound_ns) {
            Ok(t) => t,
            Err(h) => {
                *self.counters.held.entry(h.kind()).or_default() += 1;
                self.warn(now_ns, &h);
                return Outcome::Dropped;
            }
        };
        if let Err(e) = port.validate(bytes) {
            self.counters.invalid += 1;
            self.warn(now_ns, &e);
            return Outcome::Dropped;
        }
        let restart = self
            .last_sequence
            .is_some_and(|last| header.sequence <= last);
        if restart {
            self.counters.peer_restarts += 1;
            tracing::info!(
                "{}: the peer's publisher started again; so does this host's",
                self.key
            );
            if let Err(e) = port.reopen() {
                self.counters.invalid += 1;
                self.warn(now_ns, &e);
                return Outcome::Dropped;
            }
        }
        self.last_sequence = Some(header.sequence);
        match port.publish(bytes, source) {
            Ok(()) => {
                self.counters.imported += 1;
                match restart {
                    true => Outcome::ImportedAfterRestart,
                    false => Outcome::Imported,
                }
            }
            Err(e) => {
                self.counters.invalid += 1;
                self.warn(now_ns, &e);
                Outcome::Dropped
            }
        }
    }

    /// At most one warning a second per route.
    fn warn(&mut self, now_ns: u64, what: &dyn Display) {
        let quiet = self
            .last_warning_ns
            .is_some_and(|t| now_ns.saturating_sub(t) < WARNING_PERIOD_NS);
        if !quiet {
            self.last_warning_ns = Some(now_ns);
            tracing::warn!(
                "{}: sample refused: {what} (counted; at most one warning a second)",
                self.key
            );
        }
    }

    /// The report line: counters, then the clock estimate.
    pub fn describe(&self, estimate: Option<Estimate>) -> String {
        let c = &self.counters;
        let refused: u64 = c.refused.values().sum();
        let held: u64 = c.held.values().sum();
        let clock = estimate.map_or("no clock estimate yet".to_string(), |e| {
            format!(
                "offset {:.1} us, round trip {:.1} us",
                e.offset_ns as f64 / 1e3,
                e.round_trip_ns as f64 / 1e3
            )
        });
        format!(
            "imported {}, refused {refused}, held back {held}, invalid {}, peer restarts {}; {clock}",
            c.imported, c.invalid, c.peer_restarts
        )
    }

    /// The route's part of the bridge's summary event.
    pub fn summary(&self, estimate: Option<Estimate>) -> serde_json::Value {
        let c = &self.counters;
        json!({
            "imported": c.imported, "refused": c.refused, "held_back": c.held,
            "invalid": c.invalid, "peer_restarts": c.peer_restarts,
            "clock_offset_ns": estimate.map(|e| e.offset_ns),
            "round_trip_ns": estimate.map(|e| e.round_trip_ns),
        })
    }

    /// What a change of which the periodic report logs at INFO is made of: samples refused or
    /// held back, invalid, peer restarts, and whether the clock offset is known.
    pub fn report_state(&self, estimate: Option<Estimate>) -> ReportState {
        let c = &self.counters;
        let refused = c.refused.values().sum::<u64>() + c.held.values().sum::<u64>();
        (refused, c.invalid, c.peer_restarts, estimate.is_some())
    }
}

/// See [`ImportRoute::report_state`].
pub type ReportState = (u64, u64, u64, bool);

/// The periodic report of every import route: at INFO when something changed (a refusal, a
/// bad sample, a peer restart, the clock estimate coming or going) and at least once a minute;
/// at DEBUG otherwise.
#[derive(Debug, Default)]
pub struct Reports {
    last: Vec<ReportState>,
    last_info_ns: Option<u64>,
}

impl Reports {
    /// The longest time between two reports at INFO [ns].
    pub const HEARTBEAT_NS: u64 = 60_000_000_000;

    /// Whether the report of `now` (each route's state) goes out at INFO.
    pub fn at_info(&mut self, now: Vec<ReportState>, now_ns: u64) -> bool {
        let changed = now != self.last;
        let heartbeat = self
            .last_info_ns
            .is_none_or(|t| now_ns.saturating_sub(t) >= Self::HEARTBEAT_NS);
        self.last = now;
        if changed || heartbeat {
            self.last_info_ns = Some(now_ns);
        }
        changed || heartbeat
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;
    use shared_types::samples::KinectSkeleton;
    use shared_types::streams::KINECT_SKELETON;

    /// A port that records what it was asked to do.
    #[derive(Default)]
    struct FakePort {
        published: Vec<u64>,
        reopened: u32,
        invalid: bool,
        cannot_reopen: bool,
    }

    impl SamplePort for FakePort {
        fn validate(&mut self, _bytes: &[u8]) -> Result<(), SampleError> {
            match self.invalid {
                true => Err(SampleError::NotFinite {
                    field: "hand",
                    index: 0,
                }),
                false => Ok(()),
            }
        }
        fn publish(&mut self, _bytes: &[u8], source_time_ns: u64) -> Result<(), String> {
            self.published.push(source_time_ns);
            Ok(())
        }
        fn reopen(&mut self) -> Result<(), String> {
            self.reopened += 1;
            match self.cannot_reopen {
                true => Err("no publisher".into()),
                false => Ok(()),
            }
        }
    }

    fn skeleton(sequence: u64) -> Vec<u8> {
        let mut k = KinectSkeleton::zeroed();
        k.header.sequence = sequence;
        k.header.source_time_ns = 9_000;
        k.header.publish_time_ns = 9_500;
        bytemuck::bytes_of(&k).to_vec()
    }

    fn sure(offset_ns: i64) -> Option<Estimate> {
        Some(Estimate {
            offset_ns,
            uncertainty_ns: 10,
            round_trip_ns: 20,
            at_ns: 1,
        })
    }

    fn route() -> (ImportRoute, String) {
        let attachment = wire::attachment(KINECT_SKELETON.spec);
        (ImportRoute::new("k", KINECT_SKELETON.spec, 100), attachment)
    }

    #[test]
    fn a_sample_that_passes_is_published_on_the_local_clock() {
        let (mut r, a) = route();
        let mut port = FakePort::default();
        let out = r.take(&mut port, Some(a.as_bytes()), &skeleton(1), sure(4_000), 0);
        assert_eq!(out, Outcome::Imported);
        assert_eq!(port.published, [5_000]);
        assert_eq!(r.counters().imported, 1);
    }

    #[test]
    fn what_the_wire_check_refuses_is_counted_by_kind_and_never_published() {
        let (mut r, a) = route();
        let mut port = FakePort::default();
        let bytes = skeleton(1);
        let foreign = "robotcell-bridge/1 robotcell.KinectSkeleton.v1 464";
        for attachment in [None, Some(foreign.as_bytes())] {
            let out = r.take(&mut port, attachment, &bytes, sure(0), 0);
            assert_eq!(out, Outcome::Dropped);
        }
        let short = &bytes[..bytes.len() - 1];
        assert_eq!(
            r.take(&mut port, Some(a.as_bytes()), short, sure(0), 0),
            Outcome::Dropped
        );
        assert!(port.published.is_empty());
        let refused = &r.counters().refused;
        assert_eq!(refused.get("no_attachment"), Some(&1), "{refused:?}");
        assert_eq!(refused.get("type"), Some(&1), "{refused:?}");
        assert_eq!(refused.get("size"), Some(&1), "{refused:?}");
        assert_eq!(r.counters().imported, 0);
    }

    #[test]
    fn without_a_sure_clock_offset_a_sample_that_can_halt_is_held_back() {
        let (mut r, a) = route();
        let mut port = FakePort::default();
        let bytes = skeleton(1);
        assert_eq!(
            r.take(&mut port, Some(a.as_bytes()), &bytes, None, 0),
            Outcome::Dropped
        );
        let unsure = Some(Estimate {
            uncertainty_ns: 101,
            ..sure(0).unwrap()
        });
        let out = r.take(&mut port, Some(a.as_bytes()), &bytes, unsure, 0);
        assert_eq!(out, Outcome::Dropped);
        assert!(port.published.is_empty());
        let held = &r.counters().held;
        assert_eq!(held.get("no_offset"), Some(&1), "{held:?}");
        assert_eq!(held.get("uncertain_offset"), Some(&1), "{held:?}");
    }

    #[test]
    fn an_invalid_payload_is_counted_and_never_published() {
        let (mut r, a) = route();
        let mut port = FakePort {
            invalid: true,
            ..Default::default()
        };
        let out = r.take(&mut port, Some(a.as_bytes()), &skeleton(1), sure(0), 0);
        assert_eq!(out, Outcome::Dropped);
        assert!(port.published.is_empty());
        assert_eq!(r.counters().invalid, 1);
    }

    #[test]
    fn a_sequence_that_goes_back_restarts_this_hosts_publisher_first() {
        let (mut r, a) = route();
        let mut port = FakePort::default();
        let a = Some(a.as_bytes());
        assert_eq!(
            r.take(&mut port, a, &skeleton(7), sure(0), 0),
            Outcome::Imported
        );
        assert_eq!(
            r.take(&mut port, a, &skeleton(8), sure(0), 0),
            Outcome::Imported
        );
        assert_eq!(port.reopened, 0);
        let after = r.take(&mut port, a, &skeleton(1), sure(0), 0);
        assert_eq!(after, Outcome::ImportedAfterRestart);
        assert_eq!(port.reopened, 1);
        assert_eq!(r.counters().peer_restarts, 1);
        // The new publisher numbers on from there.
        assert_eq!(
            r.take(&mut port, a, &skeleton(2), sure(0), 0),
            Outcome::Imported
        );
        assert_eq!(port.published.len(), 4);
    }

    #[test]
    fn a_publisher_that_cannot_start_again_drops_the_sample() {
        let (mut r, a) = route();
        let mut port = FakePort::default();
        let a = Some(a.as_bytes());
        r.take(&mut port, a, &skeleton(5), sure(0), 0);
        port.cannot_reopen = true;
        assert_eq!(
            r.take(&mut port, a, &skeleton(5), sure(0), 0),
            Outcome::Dropped
        );
        assert_eq!(port.published.len(), 1);
        assert_eq!(r.counters().invalid, 1);
    }

    #[test]
    fn the_report_goes_out_at_info_on_a_change_and_once_a_minute() {
        let mut reports = Reports::default();
        let quiet = vec![(0, 0, 0, true)];
        assert!(reports.at_info(quiet.clone(), 0), "the first report");
        assert!(!reports.at_info(quiet.clone(), 5_000_000_000));
        assert!(
            reports.at_info(vec![(1, 0, 0, true)], 10_000_000_000),
            "a refusal"
        );
        assert!(!reports.at_info(vec![(1, 0, 0, true)], 15_000_000_000));
        assert!(
            reports.at_info(vec![(1, 0, 0, false)], 20_000_000_000),
            "clock lost"
        );
        let minute = 20_000_000_000 + Reports::HEARTBEAT_NS;
        assert!(
            reports.at_info(vec![(1, 0, 0, false)], minute),
            "the heartbeat"
        );
    }
}
