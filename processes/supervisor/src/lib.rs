//! cell-supervisor: picks the control mode from sensed data (the state machine of Fig. 2).
//!
//! [`Supervisor::tick`] takes the newest fresh samples (kinect/skeleton, vision/screws,
//! controller/status) and returns the `supervisor/mode` to publish. No ports, no clock.
#![warn(missing_docs)]

pub mod hand;
pub mod look_over;
pub mod modes;

use hand::HandTracker;
use look_over::LookOver;
use modes::{Cues, ModeMachine, ModeState};
use shared_types::config::CellConfig;
use shared_types::samples::{header_flags, ControllerStatus, KinectSkeleton, ScrewTable};
use shared_types::streams;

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
    /// Places the operator worked at that the camera has not seen since.
    pub look_over: LookOver,
    modes: ModeMachine,
    /// Skeleton samples that gave no hand, by cause, for the log.
    pub rejected_hands: u64,
    /// The cell was started for replay (`controller.accept_replayed_input`).
    accept_replayed: bool,
}

impl Supervisor {
    /// A supervisor for the cell described by `config`, halted at `now_ns`.
    pub fn new(config: &CellConfig, now_ns: u64) -> Self {
        let b_t_k = config.calibration.kinect_in_base.to_pose();
        let skeleton = streams::KINECT_SKELETON.spec;
        let hold = hand::hold_ns(config.staleness_budget_ns(skeleton), skeleton.period_ns());
        Supervisor {
            hand: HandTracker::new(config.supervisor, b_t_k, config.flank.distance_m, hold),
            look_over: LookOver::new(config),
            modes: ModeMachine::new(config.supervisor.sa_done_error, now_ns),
            rejected_hands: 0,
            accept_replayed: config.controller.accept_replayed_input,
        }
    }

    /// Whether a skeleton sample may enter the hand tracker. A replayed one may only in a cell
    /// started for replay: elsewhere the controller halts on it, and no state of the
    /// supervisor keeps it, so a re-arm after the replay ends starts from live data only.
    pub fn takes(&self, skeleton: &KinectSkeleton) -> bool {
        self.accept_replayed || skeleton.header.flags & header_flags::REPLAYED == 0
    }

    /// One tick; returns the mode state and whether it changed.
    pub fn tick(&mut self, input: &SupervisorInput) -> (&ModeState, bool) {
        if !input.skeleton_fresh {
            self.hand.forget();
        } else if let Some(k) = input.new_skeleton.filter(|k| self.takes(k)) {
            if self.hand.update(k).is_err() {
                self.rejected_hands += 1;
            }
        }
        let hand = self.hand.hand(input.now_ns);
        self.look_over.track_hand(hand, input.now_ns);
        let screws = input.screws.filter(|_| input.screws_fresh);
        if let Some(t) = screws {
            self.look_over.see(t);
        }
        let cues = Cues {
            hand,
            look_at: self.look_over.next(self.modes.looking(), input.now_ns),
            screws,
            status: input.status,
            screws_fresh: input.screws_fresh,
            skeleton_fresh: input.skeleton_fresh,
            now_ns: input.now_ns,
        };
        let changed = self.modes.step(&cues);
        (self.modes.state(), changed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;
    use shared_types::samples::Mode;

    fn cell(accept_replayed: bool) -> CellConfig {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/config/cell.toml");
        let mut c: CellConfig = toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        c.controller.accept_replayed_input = accept_replayed;
        c
    }

    /// A tracked hand 4 cm behind the flank at the grid centre, in the Kinect frame.
    fn skeleton(c: &CellConfig, t_ns: u64, flags: u32) -> KinectSkeleton {
        let mut k: KinectSkeleton = bytemuck::Zeroable::zeroed();
        let b = Point3::new(0.4, c.flank.distance_m - 0.04, 0.7);
        let in_k = c
            .calibration
            .kinect_in_base
            .to_pose()
            .inverse_transform_point(&b);
        k.joints[c.supervisor.hand_joint] = [in_k.x, in_k.y, in_k.z];
        k.confidence = [1.0; shared_types::samples::SKELETON_JOINTS];
        (k.tracked, k.user_id) = (1, 1);
        (k.header.source_time_ns, k.header.publish_time_ns) = (t_ns, t_ns);
        k.header.flags = flags;
        k
    }

    /// Mode after a second of the same hand, every sample flagged `flags`.
    fn mode_after_a_second(c: &CellConfig, flags: u32) -> Mode {
        let mut s = Supervisor::new(c, 0);
        for i in 1..=30u64 {
            let t = i * 33_333_333;
            let k = skeleton(c, t, flags);
            let input = SupervisorInput {
                now_ns: t,
                new_skeleton: Some(&k),
                skeleton_fresh: true,
                screws_fresh: true,
                ..Default::default()
            };
            s.tick(&input);
        }
        s.modes.state().mode
    }

    #[test]
    fn a_replayed_hand_moves_only_a_cell_started_for_replay() {
        assert_eq!(mode_after_a_second(&cell(false), 0), Mode::HandApproach);
        let replayed = header_flags::REPLAYED;
        assert_eq!(mode_after_a_second(&cell(false), replayed), Mode::Halt);
        assert_eq!(
            mode_after_a_second(&cell(true), replayed),
            Mode::HandApproach
        );
    }
}
