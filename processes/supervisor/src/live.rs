//! Whether a perception stream can carry a mode that the supervisor would start on it: HA
//! (towards a hand or a place to look over) needs kinect/skeleton, SA needs vision/screws.
//! The controller fault-halts in such a mode once its stream is past the staleness or
//! data-age budget of the stream table, so a mode started on a stream that is past either,
//! or so near it that the next sample is already overdue, is a halt the supervisor asked for.
//!
//! A stream may start a mode while
//! - its newest sample was published within the staleness budget less one period: a live
//!   publisher sends its next sample within that period, so one that has not is gone or
//!   stalled (the same margin as the hand's hold, [`crate::hand::hold_ns`]);
//! - the data behind it (its source time) is within the data-age budget less one period, so
//!   a stuck sensor behind a live publisher starts nothing;
//! - it has been so for one period since it was not, or since its publisher restarted: the
//!   controller then has the new publisher's first sample, and adopts it, before a mode asks
//!   for the stream.
//!
//! A mode already running is not ended here: a stale input in it is the controller's to latch
//! (DESIGN section 2).

use shared_types::config::CellConfig;
use shared_types::samples::SampleHeader;
use shared_types::streams::StreamSpec;

/// What the supervisor's reader of a stream holds at one tick.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StreamView {
    /// The newest valid sample's header, however old.
    pub newest: Option<SampleHeader>,
    /// Publisher restarts the reader has counted so far.
    pub restarts: u64,
}

/// One perception stream, judged for starting a mode that needs it.
#[derive(Debug, Clone)]
pub struct LiveInput {
    /// Newest publish time older than this: the publisher has gone quiet [ns].
    quiet_ns: u64,
    /// Newest source time older than this: the sensor is stuck [ns].
    stuck_ns: u64,
    /// How long the stream must have been live before a mode starts on it [ns].
    settle_ns: u64,
    restarts: u64,
    live_since_ns: Option<u64>,
}

/// A budget less one period; no budget, no limit.
fn margin(budget_ns: Option<u64>, period_ns: u64) -> u64 {
    budget_ns.map_or(u64::MAX, |b| b.saturating_sub(period_ns))
}

impl LiveInput {
    /// The judge of `spec` with the budgets of `config` (the stream table's, as tuned).
    pub fn new(config: &CellConfig, spec: &StreamSpec) -> Self {
        let period = spec.period_ns();
        let budget = config.staleness_budget_ns(spec);
        LiveInput {
            quiet_ns: margin(budget, period),
            stuck_ns: margin(config.data_age_budget_ns(spec).or(budget), period),
            settle_ns: period,
            restarts: 0,
            live_since_ns: None,
        }
    }

    /// Takes the reader's view at `now_ns`; returns whether a mode may start on the stream.
    pub fn update(&mut self, view: &StreamView, now_ns: u64) -> bool {
        let restarted = view.restarts != self.restarts;
        self.restarts = view.restarts;
        let live = view.newest.is_some_and(|h| {
            now_ns.saturating_sub(h.publish_time_ns) <= self.quiet_ns
                && now_ns.saturating_sub(h.source_time_ns) <= self.stuck_ns
        });
        if !live || restarted {
            self.live_since_ns = None;
        }
        if live {
            self.live_since_ns.get_or_insert(now_ns);
        }
        self.live_since_ns
            .is_some_and(|since| now_ns.saturating_sub(since) >= self.settle_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::streams;

    fn config() -> CellConfig {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/config/cell.toml");
        toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
    }

    fn view(published: u64, captured: u64, restarts: u64) -> StreamView {
        let mut h = SampleHeader::default();
        (h.publish_time_ns, h.source_time_ns) = (published, captured);
        StreamView {
            newest: Some(h),
            restarts,
        }
    }

    const MS: u64 = 1_000_000;

    #[test]
    fn a_stream_quiet_for_its_budget_less_a_period_starts_nothing() {
        let c = config();
        let spec = streams::KINECT_SKELETON.spec;
        let (budget, period) = (c.staleness_budget_ns(spec).unwrap(), spec.period_ns());
        let mut l = LiveInput::new(&c, spec);
        let t0 = 1_000 * MS;
        assert!(!l.update(&StreamView::default(), t0), "no data");
        // Live from t0, samples every period: settled after one.
        for i in 0..=3 {
            let t = t0 + i * period;
            assert_eq!(l.update(&view(t, t, 0), t), i >= 1, "at sample {i}");
        }
        let last = t0 + 3 * period;
        let quiet = last + budget - period;
        assert!(l.update(&view(last, last, 0), quiet));
        assert!(
            !l.update(&view(last, last, 0), quiet + 1),
            "a sample overdue: the publisher is gone, though the budget has not run out"
        );
        assert!(quiet + 1 < last + budget);
        // Back: one period before it carries a mode again.
        let back = last + 2 * budget;
        assert!(!l.update(&view(back, back, 0), back));
        assert!(!l.update(&view(back, back, 0), back + period - 1));
        assert!(l.update(&view(back + period, back + period, 0), back + period));
    }

    #[test]
    fn a_stuck_sensor_behind_a_live_publisher_starts_nothing() {
        let c = config();
        let spec = streams::VISION_SCREWS.spec;
        let (age, period) = (c.data_age_budget_ns(spec).unwrap(), spec.period_ns());
        let mut l = LiveInput::new(&c, spec);
        let captured = 500 * MS;
        let mut t = captured;
        let mut started = Vec::new();
        while t < captured + age {
            started.push((t - captured, l.update(&view(t, captured, 0), t)));
            t += period / 3;
        }
        let last_ok = started.iter().rfind(|(_, ok)| *ok).unwrap().0;
        assert!(
            last_ok <= age - period && last_ok + period / 3 > age - period,
            "{started:?}"
        );
    }

    #[test]
    fn a_restarted_publisher_settles_for_a_period_first() {
        let c = config();
        let spec = streams::KINECT_SKELETON.spec;
        let period = spec.period_ns();
        let mut l = LiveInput::new(&c, spec);
        let t = 2_000 * MS;
        l.update(&view(t, t, 0), t);
        assert!(l.update(&view(t + period, t + period, 0), t + period));
        let r = t + 2 * period;
        assert!(!l.update(&view(r, r, 1), r), "a new publisher");
        assert!(l.update(&view(r + period, r + period, 1), r + period));
    }
}
