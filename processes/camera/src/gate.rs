//! Which frames go out: a frame is published only with the q of a fresh robot/state, so no
//! image ever carries a wrong `q_at_capture`; every other frame is skipped and counted.

use cell_runtime::ports::Freshness;

/// Why a frame was skipped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SkipReason {
    /// No valid robot/state has arrived yet.
    NoRobotState,
    /// The newest robot/state is past its staleness budget.
    RobotStateStale,
    /// The source could not prepare the frame (e.g. the sim has no world/truth yet).
    SourceNotReady,
}

impl SkipReason {
    /// A short name for logs and the summary.
    pub fn name(self) -> &'static str {
        match self {
            SkipReason::NoRobotState => "no_robot_state",
            SkipReason::RobotStateStale => "robot_state_stale",
            SkipReason::SourceNotReady => "source_not_ready",
        }
    }
}

/// Counts of what the camera did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameCounters {
    /// Frames published.
    pub published: u64,
    /// Frames skipped: no robot/state yet.
    pub no_robot_state: u64,
    /// Frames skipped: robot/state stale.
    pub robot_state_stale: u64,
    /// Frames skipped: the source was not ready.
    pub source_not_ready: u64,
}

impl FrameCounters {
    /// Counts a skip.
    pub fn skip(&mut self, reason: SkipReason) {
        match reason {
            SkipReason::NoRobotState => self.no_robot_state += 1,
            SkipReason::RobotStateStale => self.robot_state_stale += 1,
            SkipReason::SourceNotReady => self.source_not_ready += 1,
        }
    }

    /// Every skipped frame.
    pub fn skipped(&self) -> u64 {
        self.no_robot_state + self.robot_state_stale + self.source_not_ready
    }
}

/// The q to stamp on a frame captured now, given the robot/state reader's verdict.
pub fn q_at_capture(freshness: Freshness, q: Option<&[f64; 7]>) -> Result<[f64; 7], SkipReason> {
    match (freshness, q) {
        (Freshness::Fresh { .. }, Some(q)) => Ok(*q),
        (Freshness::Stale { .. }, _) => Err(SkipReason::RobotStateStale),
        _ => Err(SkipReason::NoRobotState),
    }
}

pub use cell_runtime::rate_limit::RateLimit;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_fresh_states_give_a_q() {
        let q = [0.1; 7];
        assert_eq!(
            q_at_capture(Freshness::Fresh { age_ns: 1 }, Some(&q)),
            Ok(q)
        );
        assert_eq!(
            q_at_capture(Freshness::Stale { age_ns: 1 }, Some(&q)),
            Err(SkipReason::RobotStateStale)
        );
        assert_eq!(
            q_at_capture(Freshness::NoData, None),
            Err(SkipReason::NoRobotState)
        );
        let mut c = FrameCounters::default();
        c.skip(SkipReason::RobotStateStale);
        c.skip(SkipReason::NoRobotState);
        assert_eq!((c.skipped(), c.robot_state_stale), (2, 1));
    }

    #[test]
    fn warnings_are_rate_limited() {
        let mut r = RateLimit::new(1_000);
        assert_eq!(r.allow(10), Some(0));
        assert_eq!(r.allow(500), None);
        assert_eq!(r.allow(900), None);
        assert_eq!(r.allow(1_010), Some(2));
    }
}
