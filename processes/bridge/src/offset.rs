//! The clock offset to a peer, from round trips (NTP's on-wire calculation with its clock
//! filter): a probe leaves at local `t0`, the peer stamps `t1` on its clock, the answer is
//! back at `t2`. If the two legs take as long, the peer's clock reads `t1` at local
//! `(t0 + t2) / 2`; the legs' asymmetry can be at most the round trip, so the estimate is
//! good to half of it. Of the recent probes the one with the shortest round trip wins.

/// Probes kept; the best of them is the estimate.
pub const WINDOW: usize = 8;

/// One round trip [ns]: sent and received on this host's clock, stamped on the peer's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Probe {
    /// Local time the probe left.
    pub sent_ns: u64,
    /// The peer's clock when it answered.
    pub peer_ns: u64,
    /// Local time the answer came back.
    pub received_ns: u64,
}

/// The offset to a peer's clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Estimate {
    /// The peer's clock minus this host's [ns].
    pub offset_ns: i64,
    /// How far off the offset can be: half the probe's round trip [ns].
    pub uncertainty_ns: u64,
    /// The probe's round trip [ns].
    pub round_trip_ns: u64,
    /// When the probe came back [ns, local].
    pub at_ns: u64,
}

impl Estimate {
    /// A time on the peer's clock, on this host's (0 stays 0).
    pub fn to_local(&self, peer_ns: u64) -> u64 {
        if peer_ns == 0 {
            return 0;
        }
        (peer_ns as i128 - self.offset_ns as i128).clamp(1, u64::MAX as i128) as u64
    }
}

/// The recent probes to one peer.
#[derive(Debug, Clone, Default)]
pub struct OffsetTracker {
    probes: [Option<Estimate>; WINDOW],
    next: usize,
}

impl OffsetTracker {
    /// Takes a probe's answer; one that came back before it left is ignored.
    pub fn add(&mut self, p: Probe) {
        let Some(round_trip_ns) = p.received_ns.checked_sub(p.sent_ns) else {
            return;
        };
        let midpoint = (p.sent_ns as i128 + p.received_ns as i128) / 2;
        let offset_ns = (p.peer_ns as i128 - midpoint).clamp(i64::MIN as i128, i64::MAX as i128);
        self.probes[self.next] = Some(Estimate {
            offset_ns: offset_ns as i64,
            uncertainty_ns: round_trip_ns.div_ceil(2),
            round_trip_ns,
            at_ns: p.received_ns,
        });
        self.next = (self.next + 1) % WINDOW;
    }

    /// The best estimate among probes answered within `max_age_ns` of `now_ns`: none when
    /// the peer stopped answering (it died, or the link did).
    pub fn estimate(&self, now_ns: u64, max_age_ns: u64) -> Option<Estimate> {
        self.probes
            .iter()
            .flatten()
            .filter(|e| now_ns.saturating_sub(e.at_ns) <= max_age_ns)
            .min_by_key(|e| e.round_trip_ns)
            .copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_symmetric_round_trip_gives_the_offset_exactly() {
        let mut t = OffsetTracker::default();
        // The peer's clock is 5 s ahead; each leg takes 100 us.
        t.add(Probe {
            sent_ns: 1_000_000,
            peer_ns: 5_001_100_000,
            received_ns: 1_200_000,
        });
        let e = t.estimate(1_200_000, 1_000_000_000).unwrap();
        assert_eq!(e.offset_ns, 5_000_000_000);
        assert_eq!((e.round_trip_ns, e.uncertainty_ns), (200_000, 100_000));
        assert_eq!(e.to_local(5_002_000_000), 2_000_000);
    }

    #[test]
    fn the_shortest_round_trip_wins_and_its_error_stays_within_half_of_it() {
        let mut t = OffsetTracker::default();
        // Asymmetric legs: 9 ms out, 1 ms back, true offset -3 s.
        t.add(Probe {
            sent_ns: 10_000_000_000,
            peer_ns: 7_009_000_000,
            received_ns: 10_010_000_000,
        });
        // A quick symmetric one.
        t.add(Probe {
            sent_ns: 11_000_000_000,
            peer_ns: 8_000_050_000,
            received_ns: 11_000_100_000,
        });
        let e = t.estimate(11_000_100_000, 5_000_000_000).unwrap();
        assert_eq!(e.offset_ns, -3_000_000_000);
        let slow = OffsetTracker {
            probes: [t.probes[0], None, None, None, None, None, None, None],
            next: 1,
        };
        let s = slow.estimate(10_010_000_000, 1).unwrap();
        assert!((s.offset_ns + 3_000_000_000).unsigned_abs() <= s.uncertainty_ns);
    }

    #[test]
    fn a_peer_that_stops_answering_leaves_no_estimate() {
        let mut t = OffsetTracker::default();
        assert!(t.estimate(0, 1).is_none());
        t.add(Probe {
            sent_ns: 100,
            peer_ns: 150,
            received_ns: 200,
        });
        assert!(t.estimate(200 + 1_000, 1_000).is_some());
        assert!(t.estimate(200 + 1_001, 1_000).is_none());
        // An answer "before" its probe is nonsense and ignored.
        t.add(Probe {
            sent_ns: 300,
            peer_ns: 0,
            received_ns: 299,
        });
        assert!(t.estimate(299, 0).is_none());
    }
}
