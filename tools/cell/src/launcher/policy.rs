//! What the launcher does when a child exits: systemd's policy, as DESIGN section 2.5 wants
//! it. Perception and the supervisor restart (Restart=always, with a start limit); the
//! controller is never restarted and never stopped because perception died; the robot side's
//! exit ends the run. Pure logic, no processes.

use shared_types::config::{LauncherConfig, ProcessRole};
use std::collections::VecDeque;

/// The decision for one exit.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ExitAction {
    /// Start it again after the delay [ns].
    Restart {
        /// Delay before the restart [ns].
        after_ns: u64,
    },
    /// Too many starts within the interval: leave it down (systemd's start-limit-hit).
    GiveUp,
    /// The run cannot go on without it: stop the cell.
    EndRun,
}

/// The start history of one process.
#[derive(Debug, Clone, Default)]
pub struct StartHistory {
    starts_ns: VecDeque<u64>,
}

impl StartHistory {
    /// Records a start at `now_ns`.
    pub fn started(&mut self, now_ns: u64) {
        self.starts_ns.push_back(now_ns);
    }

    /// Starts within the `interval_ns` before `now_ns`.
    pub fn starts_within(&mut self, now_ns: u64, interval_ns: u64) -> usize {
        while self
            .starts_ns
            .front()
            .is_some_and(|&t| now_ns.saturating_sub(t) > interval_ns)
        {
            self.starts_ns.pop_front();
        }
        self.starts_ns.len()
    }
}

/// Decides what to do after a process of `role` exited at `now_ns`.
pub fn on_exit(
    role: ProcessRole,
    config: &LauncherConfig,
    history: &mut StartHistory,
    now_ns: u64,
) -> ExitAction {
    match role {
        ProcessRole::Perception | ProcessRole::Supervisor => {
            let interval_ns = (config.start_limit_interval_s * 1e9) as u64;
            if history.starts_within(now_ns, interval_ns) >= config.start_limit_burst as usize {
                ExitAction::GiveUp
            } else {
                ExitAction::Restart {
                    after_ns: config.restart_delay_ms * 1_000_000,
                }
            }
        }
        ProcessRole::Controller | ProcessRole::Robot => ExitAction::EndRun,
        ProcessRole::Tool => ExitAction::GiveUp,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> LauncherConfig {
        LauncherConfig {
            restart_delay_ms: 500,
            start_limit_burst: 3,
            start_limit_interval_s: 10.0,
            stop_timeout_ms: 1000,
            tool_stop_timeout_ms: 10_000,
            processes: vec![],
        }
    }

    const S: u64 = 1_000_000_000;

    #[test]
    fn perception_restarts_until_the_start_limit() {
        let c = config();
        let mut h = StartHistory::default();
        h.started(0);
        assert_eq!(
            on_exit(ProcessRole::Perception, &c, &mut h, S),
            ExitAction::Restart {
                after_ns: 500_000_000
            }
        );
        h.started(2 * S);
        assert!(matches!(
            on_exit(ProcessRole::Supervisor, &c, &mut h, 3 * S),
            ExitAction::Restart { .. }
        ));
        h.started(4 * S);
        assert_eq!(
            on_exit(ProcessRole::Perception, &c, &mut h, 5 * S),
            ExitAction::GiveUp
        );
    }

    #[test]
    fn old_starts_fall_out_of_the_interval() {
        let c = config();
        let mut h = StartHistory::default();
        for t in [0, S, 2 * S] {
            h.started(t);
        }
        assert!(matches!(
            on_exit(ProcessRole::Perception, &c, &mut h, 30 * S),
            ExitAction::Restart { .. }
        ));
    }

    #[test]
    fn the_controller_and_the_robot_are_never_restarted() {
        let c = config();
        let mut h = StartHistory::default();
        h.started(0);
        assert_eq!(
            on_exit(ProcessRole::Controller, &c, &mut h, S),
            ExitAction::EndRun
        );
        assert_eq!(
            on_exit(ProcessRole::Robot, &c, &mut h, S),
            ExitAction::EndRun
        );
    }
}
