//! The state machine of Fig. 2: transitions on sensed data and on successful tightening.
//!
//! - A non-tightened inserted screw seen by the camera starts SA (screw cues win over the
//!   hand: an inserted screw is the operator's finished intention).
//! - Otherwise a validated hand starts HA. With neither, a place the operator worked at and
//!   the camera has not seen since is looked over (HA to that point, reason `LookOver`; see
//!   [`crate::look_over`]); with nothing to look over, the robot halts (eq. 8) and waits.
//! - SA starts only while vision/screws can carry it, HA and the look-over only while
//!   kinect/skeleton can ([`crate::live`]): the controller halts on either when it is stale
//!   in the mode that needs it, so a mode started on a dead input would end in a fault halt.
//! - SA hands over to CT once the controller reports the SA error below `sa_done_error`:
//!   the end of SA must be reproducible, because CT replays the constant E,sa_T_E* (eq. 26).
//!   The screw may already be occluded by the tool then; vision keeps its last position.
//! - CT ends when the controller marks the hole tightened; then Halt, and the cues decide.
//! - A latched controller fault sends the supervisor to Halt, so that after a re-arm the
//!   cell starts again from sensed data instead of replaying a half-done CT.

use nalgebra::Vector3;
use shared_types::samples::{ControllerStatus, HoleState, Mode, ScrewTable, TransitionReason};

/// What the supervisor saw this tick (fresh samples only; stale ones are `None`).
#[derive(Debug, Clone, Copy)]
pub struct Cues<'a> {
    /// The validated hand point on the flank, frame B.
    pub hand: Option<Vector3<f64>>,
    /// A place to look over, frame B ([`crate::look_over::LookOver::next`]).
    pub look_at: Option<Vector3<f64>>,
    /// The newest hole table.
    pub screws: Option<&'a ScrewTable>,
    /// The newest controller status.
    pub status: Option<&'a ControllerStatus>,
    /// Whether the hole table stream is within its budget.
    pub screws_fresh: bool,
    /// Whether the skeleton stream is within its budget.
    pub skeleton_fresh: bool,
    /// Whether the hole table stream may start SA ([`crate::live::LiveInput`]).
    pub screws_live: bool,
    /// Whether the skeleton stream may start HA or a look-over.
    pub skeleton_live: bool,
    /// Now [ns].
    pub now_ns: u64,
}

/// The mode to publish.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModeState {
    /// Current mode.
    pub mode: Mode,
    /// Why it was entered.
    pub reason: TransitionReason,
    /// The SA/CT target hole id, or -1.
    pub target_hole: i32,
    /// The HA target, frame B [m].
    pub hand_point: [f64; 3],
    /// Transitions so far.
    pub transitions: u64,
    /// When the mode was entered [ns].
    pub since_ns: u64,
}

/// Fig. 2.
#[derive(Debug, Clone)]
pub struct ModeMachine {
    state: ModeState,
    sa_done_error: f64,
}

fn tightened(status: Option<&ControllerStatus>, hole: i32) -> bool {
    hole >= 0 && status.is_some_and(|s| s.tightened_mask & (1u64 << hole) != 0)
}

/// The newest inserted screw that is neither tightened in the table nor in the controller's
/// mask, as its hole id.
fn screw_target(screws: Option<&ScrewTable>, status: Option<&ControllerStatus>) -> Option<i32> {
    let t = screws?;
    let row = usize::try_from(t.target).ok()?;
    let hole = t.holes.get(row)?;
    let inserted = HoleState::from_wire(hole.state) == Some(HoleState::Inserted);
    (inserted && !tightened(status, hole.id as i32)).then_some(hole.id as i32)
}

/// The target hole is still in the table, inserted or occluded, and not tightened.
fn target_alive(screws: Option<&ScrewTable>, status: Option<&ControllerStatus>, id: i32) -> bool {
    let Some(t) = screws else { return false };
    let live = t.holes[..t.hole_count as usize].iter().any(|h| {
        h.id as i32 == id
            && matches!(
                HoleState::from_wire(h.state),
                Some(HoleState::Inserted | HoleState::Occluded)
            )
    });
    live && !tightened(status, id)
}

impl ModeMachine {
    /// Starts halted.
    pub fn new(sa_done_error: f64, now_ns: u64) -> Self {
        let state = ModeState {
            mode: Mode::Halt,
            reason: TransitionReason::Startup,
            target_hole: -1,
            hand_point: [0.0; 3],
            transitions: 0,
            since_ns: now_ns,
        };
        ModeMachine {
            state,
            sa_done_error,
        }
    }

    /// The current state.
    pub fn state(&self) -> &ModeState {
        &self.state
    }

    /// One decision; returns true if the mode or its target changed.
    pub fn step(&mut self, cues: &Cues) -> bool {
        let (mode, reason, target) = self.decide(cues);
        let looking = mode == Mode::HandApproach && reason == TransitionReason::LookOver;
        if let Some(h) = if looking { cues.look_at } else { cues.hand } {
            self.state.hand_point = [h.x, h.y, h.z];
        }
        // HA towards a hand and HA towards a place are told apart; other reasons only
        // annotate a mode.
        let s = &self.state;
        let look_changed = (reason == TransitionReason::LookOver) != self.looking();
        let changed = mode != s.mode || target != s.target_hole || look_changed;
        if changed {
            self.state.mode = mode;
            self.state.reason = reason;
            self.state.target_hole = target;
            self.state.transitions += 1;
            self.state.since_ns = cues.now_ns;
        }
        changed
    }

    fn decide(&self, cues: &Cues) -> (Mode, TransitionReason, i32) {
        let s = &self.state;
        if cues.status.is_some_and(|st| st.halt_latched == 1) {
            return (Mode::Halt, TransitionReason::ControllerHalted, -1);
        }
        match s.mode {
            Mode::CollaborativeTightening if tightened(cues.status, s.target_hole) => {
                (Mode::Halt, TransitionReason::TighteningDone, -1)
            }
            Mode::CollaborativeTightening => (s.mode, s.reason, s.target_hole),
            // Stale vision is the controller's fault to latch (DESIGN section 2), not a reason
            // to leave SA quietly: the supervisor holds SA until fresh data says otherwise.
            Mode::ScrewApproach if !cues.screws_fresh => (s.mode, s.reason, s.target_hole),
            Mode::ScrewApproach if target_alive(cues.screws, cues.status, s.target_hole) => {
                if self.sa_done(cues.status, s.target_hole) {
                    (
                        Mode::CollaborativeTightening,
                        TransitionReason::ScrewReached,
                        s.target_hole,
                    )
                } else {
                    (s.mode, s.reason, s.target_hole)
                }
            }
            Mode::ScrewApproach => self.decide_from_cues(cues, TransitionReason::ScrewLost),
            // Likewise a silent Kinect in HA: the controller halts on it.
            Mode::HandApproach if !cues.skeleton_fresh => (s.mode, s.reason, s.target_hole),
            Mode::HandApproach if self.looking() => {
                self.decide_from_cues(cues, TransitionReason::LookedOver)
            }
            Mode::HandApproach => self.decide_from_cues(cues, TransitionReason::HandLost),
            Mode::Halt => self.decide_from_cues(cues, s.reason),
        }
    }

    /// Halt or HA: the cues decide; `lost` is the reason when nothing is seen. A mode starts
    /// only on an input that can carry it; the HA running goes on.
    fn decide_from_cues(
        &self,
        cues: &Cues,
        lost: TransitionReason,
    ) -> (Mode, TransitionReason, i32) {
        let screw = screw_target(cues.screws, cues.status).filter(|_| cues.screws_live);
        if let Some(hole) = screw {
            return (Mode::ScrewApproach, TransitionReason::ScrewSeen, hole);
        }
        let in_ha = self.state.mode == Mode::HandApproach;
        let follows_hand = in_ha && !self.looking();
        if cues.hand.is_some() && (cues.skeleton_live || follows_hand) {
            let reason = match self.state.mode {
                Mode::HandApproach if !self.looking() => self.state.reason,
                _ => TransitionReason::HandSeen,
            };
            return (Mode::HandApproach, reason, -1);
        }
        if cues.look_at.is_some() && (cues.skeleton_live || self.looking()) {
            return (Mode::HandApproach, TransitionReason::LookOver, -1);
        }
        let reason = match self.state.mode {
            Mode::Halt => self.state.reason,
            _ => lost,
        };
        (Mode::Halt, reason, -1)
    }

    /// HA towards a place to look over, not a hand.
    pub fn looking(&self) -> bool {
        self.state.mode == Mode::HandApproach && self.state.reason == TransitionReason::LookOver
    }

    fn sa_done(&self, status: Option<&ControllerStatus>, hole: i32) -> bool {
        status.is_some_and(|s| {
            let norm = s.task_error.iter().map(|e| e * e).sum::<f64>().sqrt();
            s.mode == Mode::ScrewApproach as u32
                && s.target_hole == hole
                && norm < self.sa_done_error
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;

    fn table(hole: u32, state: HoleState) -> ScrewTable {
        let mut t = ScrewTable::zeroed();
        t.hole_count = 2;
        t.holes[0].id = 7;
        t.holes[1].id = hole;
        t.holes[1].state = state as u32;
        t.target = if state == HoleState::Inserted { 1 } else { -1 };
        t
    }

    fn status(mode: Mode, hole: i32, error: f64, mask: u64) -> ControllerStatus {
        let mut s = ControllerStatus::zeroed();
        s.mode = mode as u32;
        s.target_hole = hole;
        s.task_error[2] = error;
        s.tightened_mask = mask;
        s
    }

    fn cues<'a>(
        hand: bool,
        screws: Option<&'a ScrewTable>,
        st: Option<&'a ControllerStatus>,
    ) -> Cues<'a> {
        Cues {
            hand: hand.then(|| Vector3::new(0.0, -0.6, 0.5)),
            look_at: None,
            screws,
            status: st,
            screws_fresh: true,
            skeleton_fresh: true,
            screws_live: true,
            skeleton_live: true,
            now_ns: 0,
        }
    }

    #[test]
    fn the_paper_cycle_halt_ha_sa_ct_halt() {
        let mut m = ModeMachine::new(0.002, 0);
        assert!(!m.step(&cues(false, None, None)));
        assert_eq!(m.state().mode, Mode::Halt);
        assert!(m.step(&cues(true, None, None)));
        assert_eq!(
            (m.state().mode, m.state().reason),
            (Mode::HandApproach, TransitionReason::HandSeen)
        );
        let inserted = table(3, HoleState::Inserted);
        m.step(&cues(true, Some(&inserted), None));
        assert_eq!(
            (m.state().mode, m.state().target_hole),
            (Mode::ScrewApproach, 3)
        );
        let far = status(Mode::ScrewApproach, 3, 0.05, 0);
        m.step(&cues(false, Some(&inserted), Some(&far)));
        assert_eq!(m.state().mode, Mode::ScrewApproach);
        let occluded = table(3, HoleState::Occluded);
        let near = status(Mode::ScrewApproach, 3, 0.001, 0);
        m.step(&cues(false, Some(&occluded), Some(&near)));
        assert_eq!(
            (m.state().mode, m.state().reason),
            (
                Mode::CollaborativeTightening,
                TransitionReason::ScrewReached
            )
        );
        let tightening = status(Mode::CollaborativeTightening, 3, 0.0, 0);
        m.step(&cues(true, None, Some(&tightening)));
        assert_eq!(
            m.state().mode,
            Mode::CollaborativeTightening,
            "CT runs open loop"
        );
        let done = status(Mode::CollaborativeTightening, 3, 0.0, 1 << 3);
        m.step(&cues(false, Some(&occluded), Some(&done)));
        assert_eq!(
            (m.state().mode, m.state().reason),
            (Mode::Halt, TransitionReason::TighteningDone)
        );
        assert_eq!(m.state().transitions, 4);
    }

    #[test]
    fn stale_perception_holds_the_mode_so_the_controller_latches() {
        let mut m = ModeMachine::new(0.002, 0);
        let inserted = table(3, HoleState::Inserted);
        m.step(&cues(false, Some(&inserted), None));
        assert_eq!(m.state().mode, Mode::ScrewApproach);
        let stale = Cues {
            screws: None,
            screws_fresh: false,
            ..cues(false, None, None)
        };
        m.step(&stale);
        assert_eq!(
            m.state().mode,
            Mode::ScrewApproach,
            "SA is held while vision is silent"
        );
        let mut h = ModeMachine::new(0.002, 0);
        h.step(&cues(true, None, None));
        let silent = Cues {
            hand: None,
            skeleton_fresh: false,
            ..cues(false, None, None)
        };
        h.step(&silent);
        assert_eq!(
            h.state().mode,
            Mode::HandApproach,
            "HA is held while the Kinect is silent"
        );
    }

    #[test]
    fn a_mode_starts_only_on_an_input_that_can_carry_it_and_a_running_one_goes_on() {
        let place = Vector3::new(0.3, -0.6, 0.7);
        let inserted = table(3, HoleState::Inserted);
        let dead_kinect = |hand, at, screws| Cues {
            look_at: at,
            skeleton_live: false,
            ..cues(hand, screws, None)
        };
        let mut m = ModeMachine::new(0.002, 0);
        m.step(&dead_kinect(false, Some(place), None));
        assert_eq!(m.state().mode, Mode::Halt, "no look-over on a dead Kinect");
        m.step(&dead_kinect(true, None, None));
        assert_eq!(m.state().mode, Mode::Halt, "no HA on a dead Kinect");
        m.step(&dead_kinect(false, Some(place), Some(&inserted)));
        assert_eq!(m.state().mode, Mode::ScrewApproach, "vision is live");
        let mut h = ModeMachine::new(0.002, 0);
        h.step(&cues(true, None, None));
        h.step(&dead_kinect(true, Some(place), None));
        assert_eq!(
            (h.state().mode, h.state().reason),
            (Mode::HandApproach, TransitionReason::HandSeen),
            "HA running goes on"
        );
        h.step(&dead_kinect(false, Some(place), None));
        assert_eq!(
            (h.state().mode, h.state().reason),
            (Mode::Halt, TransitionReason::HandLost),
            "no look-over from HA on a dead Kinect"
        );
        let mut l = ModeMachine::new(0.002, 0);
        l.step(&Cues {
            look_at: Some(place),
            ..cues(false, None, None)
        });
        l.step(&dead_kinect(false, Some(place), None));
        assert!(l.looking(), "a look-over running goes on");
        let dead_vision = Cues {
            screws_live: false,
            ..cues(true, Some(&inserted), None)
        };
        let mut s = ModeMachine::new(0.002, 0);
        s.step(&dead_vision);
        assert_eq!(
            s.state().mode,
            Mode::HandApproach,
            "no SA on dead vision: the hand"
        );
    }

    #[test]
    fn a_tightened_screw_is_never_a_target_again() {
        let mut m = ModeMachine::new(0.002, 0);
        let inserted = table(3, HoleState::Inserted);
        let done = status(Mode::Halt, -1, 0.0, 1 << 3);
        m.step(&cues(false, Some(&inserted), Some(&done)));
        assert_eq!(m.state().mode, Mode::Halt);
    }

    #[test]
    fn losing_the_screw_in_sa_falls_back_to_the_hand_or_halt() {
        let mut m = ModeMachine::new(0.002, 0);
        let inserted = table(3, HoleState::Inserted);
        m.step(&cues(false, Some(&inserted), None));
        m.step(&cues(true, None, None));
        assert_eq!(
            (m.state().mode, m.state().reason),
            (Mode::HandApproach, TransitionReason::HandSeen)
        );
        m.step(&cues(false, None, None));
        assert_eq!(
            (m.state().mode, m.state().reason),
            (Mode::Halt, TransitionReason::HandLost)
        );
    }

    #[test]
    fn a_latched_controller_sends_the_supervisor_to_halt() {
        let mut m = ModeMachine::new(0.002, 0);
        let inserted = table(3, HoleState::Inserted);
        m.step(&cues(false, Some(&inserted), None));
        let mut latched = status(Mode::Halt, -1, 0.0, 0);
        latched.halt_latched = 1;
        m.step(&cues(true, Some(&inserted), Some(&latched)));
        assert_eq!(
            (m.state().mode, m.state().reason),
            (Mode::Halt, TransitionReason::ControllerHalted)
        );
    }

    #[test]
    fn with_nothing_to_do_the_arm_looks_over_a_place_and_a_hand_or_screw_takes_over() {
        let mut m = ModeMachine::new(0.002, 0);
        let place = Vector3::new(0.3, -0.6, 0.7);
        let look = |at: Option<Vector3<f64>>, hand: bool, screws| Cues {
            look_at: at,
            ..cues(hand, screws, None)
        };
        assert!(m.step(&look(Some(place), false, None)));
        assert_eq!(
            (m.state().mode, m.state().reason, m.state().hand_point),
            (
                Mode::HandApproach,
                TransitionReason::LookOver,
                [0.3, -0.6, 0.7]
            )
        );
        assert!(
            m.step(&look(Some(place), true, None)),
            "a hand ends the look-over"
        );
        assert_eq!(m.state().reason, TransitionReason::HandSeen);
        assert_eq!(m.state().hand_point, [0.0, -0.6, 0.5]);
        assert!(
            m.step(&look(Some(place), false, None)),
            "a lost hand leaves the place"
        );
        assert_eq!(m.state().reason, TransitionReason::LookOver);
        assert!(m.step(&look(None, false, None)));
        assert_eq!(
            (m.state().mode, m.state().reason),
            (Mode::Halt, TransitionReason::LookedOver)
        );
        let inserted = table(3, HoleState::Inserted);
        m.step(&look(Some(place), false, None));
        m.step(&look(Some(place), false, Some(&inserted)));
        assert_eq!(
            (m.state().mode, m.state().target_hole),
            (Mode::ScrewApproach, 3),
            "a screw seen while looking is served"
        );
    }
}
