//! Rate-limited warnings, so a stream of bad input cannot flood the log.

/// Lets one warning through per `interval_ns`, counting the ones held back.
#[derive(Debug, Clone, Copy)]
pub struct RateLimit {
    interval_ns: u64,
    last_ns: Option<u64>,
    held: u64,
}

impl RateLimit {
    /// One message per `interval_ns`.
    pub fn new(interval_ns: u64) -> RateLimit {
        RateLimit {
            interval_ns,
            last_ns: None,
            held: 0,
        }
    }

    /// `Some(held back since the last one)` when a message may be logged at `now_ns`.
    pub fn allow(&mut self, now_ns: u64) -> Option<u64> {
        match self.last_ns {
            Some(last) if now_ns < last + self.interval_ns => {
                self.held += 1;
                None
            }
            _ => {
                self.last_ns = Some(now_ns);
                Some(core::mem::take(&mut self.held))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn one_message_per_interval_with_the_count_held_back() {
        let mut r = super::RateLimit::new(1_000);
        assert_eq!(r.allow(0), Some(0));
        assert_eq!(r.allow(10), None);
        assert_eq!(r.allow(999), None);
        assert_eq!(r.allow(1_000), Some(2));
    }
}
