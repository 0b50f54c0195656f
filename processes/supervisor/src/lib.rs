//! cell-supervisor: picks the control mode from sensed data (the state machine of Fig. 2).
//!
//! [`Supervisor::tick`] takes the newest fresh samples (kinect/skeleton, vision/screws,
//! controller/status) and returns the `supervisor/mode` to publish. No ports, no clock.
#![warn(missing_docs)]

pub mod hand;
pub mod modes;

use hand::HandTracker;
use modes::{Cues, ModeMachine, ModeState};
use shared_types::config::CellConfig;
use shared_types::samples::{ControllerStatus, KinectSkeleton, ScrewTable};

/// The newest fresh samples of one tick (`None`: missing or stale).
#[derive(Debug, Clone, Copy, Default)]
pub struct SupervisorInput<'a> {
    /// Now [ns].
    pub now_ns: u64,
    /// A skeleton sample not seen before, if one arrived.
    pub new_skeleton: Option<&'a KinectSkeleton>,
    /// Whether the skeleton stream is fresh.
    pub skeleton_fresh: bool,
    /// The newest hole table, however old.
    pub screws: Option<&'a ScrewTable>,
    /// Whether the hole table stream is within its budget.
    pub screws_fresh: bool,
    /// The newest controller status.
    pub status: Option<&'a ControllerStatus>,
}

/// The supervisor: hand validation plus Fig. 2.
#[derive(Debug, Clone)]
pub struct Supervisor {
    hand: HandTracker,
    modes: ModeMachine,
    /// Skeleton samples that gave no hand, by cause, for the log.
    pub rejected_hands: u64,
}

impl Supervisor {
    /// A supervisor for the cell described by `config`, halted at `now_ns`.
    pub fn new(config: &CellConfig, now_ns: u64) -> Self {
        let b_t_k = config.calibration.kinect_in_base.to_pose();
        Supervisor {
            hand: HandTracker::new(config.supervisor, b_t_k, config.flank.distance_m),
            modes: ModeMachine::new(config.supervisor.sa_done_error, now_ns),
            rejected_hands: 0,
        }
    }

    /// One tick; returns the mode state and whether it changed.
    pub fn tick(&mut self, input: &SupervisorInput) -> (&ModeState, bool) {
        if !input.skeleton_fresh {
            self.hand.forget();
        } else if let Some(k) = input.new_skeleton {
            if self.hand.update(k).is_err() {
                self.rejected_hands += 1;
            }
        }
        let cues = Cues {
            hand: self.hand.hand(input.now_ns),
            screws: input.screws.filter(|_| input.screws_fresh),
            status: input.status,
            screws_fresh: input.screws_fresh,
            skeleton_fresh: input.skeleton_fresh,
            now_ns: input.now_ns,
        };
        let changed = self.modes.step(&cues);
        (self.modes.state(), changed)
    }
}
