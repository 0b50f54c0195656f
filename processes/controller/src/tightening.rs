//! Collaborative tightening, eqs. 24-27: an open-loop constant relative pose from the pose
//! `E,sa` where screw approaching ended, then a retreat along the tool axis.
//!
//! The phases advance on the measured flange pose, never on a clock: Approach until the pose
//! task has converged on `B_T_E* = B_T_E,sa E,sa_T_E*` (eq. 26), Dwell for a number of ticks
//! (the screw is touched or tightened), Retreat to `B_T_E* Tz(-retreat)`, then Done.

use crate::se3::pose_error;
use nalgebra::{Translation3, Vector3};
use shared_types::robot::Pose;

/// Tightening settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TighteningParams {
    /// `E,sa_T_E*` (eq. 26): a pure translation, since the tool stays orthogonal to the flank [m].
    pub approach: Vector3<f64>,
    /// Retreat distance back along the tool axis z_E after the dwell [m].
    pub retreat: f64,
    /// Ticks to stay on the screw.
    pub dwell_ticks: u32,
    /// Pose-error norm under which a leg counts as reached (m and rad mixed, as `e`).
    pub reached: f64,
}

impl Default for TighteningParams {
    /// 0.06 m forward (E_Z_S* minus the tool length of the defaults), 0.5 s dwell at 1 kHz,
    /// 0.06 m retreat, reached at 0.5 mm: placeholders for the cell configuration.
    fn default() -> Self {
        Self {
            approach: Vector3::new(0.0, 0.0, 0.06),
            retreat: 0.06,
            dwell_ticks: 500,
            reached: 5e-4,
        }
    }
}

/// Where tightening is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum TighteningPhase {
    /// Moving from `E,sa` onto the screw.
    Approach = 0,
    /// On the screw.
    Dwell = 1,
    /// Backing off along the tool axis.
    Retreat = 2,
    /// Back off and finished.
    Done = 3,
}

/// The tightening target generator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tightening {
    contact: Pose,
    retreated: Pose,
    params: TighteningParams,
    phase: TighteningPhase,
    dwell_left: u32,
    /// The dwell ran to its end: the screw was touched or tightened.
    dwelt: bool,
}

impl Tightening {
    /// Starts from the flange pose `B_T_E,sa` at the end of screw approaching.
    pub fn start(b_t_e_sa: &Pose, params: &TighteningParams) -> Self {
        let contact = b_t_e_sa * Translation3::from(params.approach);
        let retreated = contact * Translation3::new(0.0, 0.0, -params.retreat);
        Self {
            contact,
            retreated,
            params: *params,
            phase: TighteningPhase::Approach,
            dwell_left: params.dwell_ticks,
            dwelt: false,
        }
    }

    /// A retreat only, from the flange pose `b_t_e` back along the tool axis, for a
    /// tightening whose anchor `E,sa` was lost (the controller restarted mid-CT).
    pub fn retreat_from(b_t_e: &Pose, params: &TighteningParams) -> Self {
        let mut ct = Self::start(b_t_e, params);
        ct.retreated = b_t_e * Translation3::new(0.0, 0.0, -params.retreat);
        ct.phase = TighteningPhase::Retreat;
        ct
    }

    /// Gives the screw up after an interruption: straight to the retreat (to the pose planned
    /// at the start, back along the tool axis), never approaching again.
    pub fn abandon(&mut self) {
        if self.phase != TighteningPhase::Done {
            self.phase = TighteningPhase::Retreat;
        }
    }

    /// Whether the dwell on the screw ran to its end.
    pub fn dwelt(&self) -> bool {
        self.dwelt
    }

    /// The current phase.
    pub fn phase(&self) -> TighteningPhase {
        self.phase
    }

    /// The desired flange pose `B_T_E*` of the current phase (eq. 25).
    pub fn target(&self) -> Pose {
        match self.phase {
            TighteningPhase::Approach | TighteningPhase::Dwell => self.contact,
            TighteningPhase::Retreat | TighteningPhase::Done => self.retreated,
        }
    }

    /// Advances the phase on the measured flange pose; call once per tick.
    pub fn advance(&mut self, b_t_e: &Pose) -> TighteningPhase {
        let reached = pose_error(b_t_e, &self.target()).norm() < self.params.reached;
        self.phase = match self.phase {
            TighteningPhase::Approach if reached => TighteningPhase::Dwell,
            TighteningPhase::Dwell if self.dwell_left == 0 => {
                self.dwelt = true;
                TighteningPhase::Retreat
            }
            TighteningPhase::Dwell => {
                self.dwell_left -= 1;
                TighteningPhase::Dwell
            }
            TighteningPhase::Retreat if reached => TighteningPhase::Done,
            phase => phase,
        };
        self.phase
    }

    /// Path fraction covered, in [0, 1]: approach and retreat legs weighted by their lengths.
    pub fn progress(&self, b_t_e: &Pose) -> f64 {
        let (approach, retreat) = (self.params.approach.norm(), self.params.retreat.abs());
        let total = approach + retreat;
        if total <= 0.0 {
            return if self.phase == TighteningPhase::Done {
                1.0
            } else {
                0.0
            };
        }
        let left = (self.target().translation.vector - b_t_e.translation.vector).norm();
        let covered = match self.phase {
            TighteningPhase::Approach => (approach - left).max(0.0),
            TighteningPhase::Dwell => approach,
            TighteningPhase::Retreat => approach + (retreat - left).max(0.0),
            TighteningPhase::Done => total,
        };
        (covered / total).clamp(0.0, 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hand_approach::flank_facing_rotation;

    #[test]
    fn phases_follow_the_pose_and_progress_is_monotone() {
        let sa = Pose::from_parts(Translation3::new(0.1, -0.5, 0.6), flank_facing_rotation());
        let params = TighteningParams {
            dwell_ticks: 2,
            ..Default::default()
        };
        let mut ct = Tightening::start(&sa, &params);
        // eq. 26 moves along z_E, which eq. 3 points along -Y_B.
        assert!((ct.target().translation.vector - Vector3::new(0.1, -0.56, 0.6)).norm() < 1e-15);
        assert_eq!(ct.progress(&sa), 0.0);
        assert_eq!(ct.advance(&sa), TighteningPhase::Approach);
        let contact = ct.target();
        let halfway = contact * Translation3::new(0.0, 0.0, -0.03);
        assert!((ct.progress(&halfway) - 0.25).abs() < 1e-12);
        let phases: Vec<_> = (0..4).map(|_| ct.advance(&contact)).collect();
        use TighteningPhase::*;
        assert_eq!(phases, [Dwell, Dwell, Dwell, Retreat]);
        assert!((ct.target().translation.vector - sa.translation.vector).norm() < 1e-15);
        assert!((ct.progress(&halfway) - 0.75).abs() < 1e-12);
        assert_eq!(ct.advance(&ct.target()), Done);
        assert_eq!(ct.progress(&sa), 1.0);
        assert!(ct.dwelt());
    }

    #[test]
    fn an_abandoned_tightening_only_retreats() {
        let sa = Pose::from_parts(Translation3::new(0.1, -0.5, 0.6), flank_facing_rotation());
        let params = TighteningParams::default();
        let mut ct = Tightening::start(&sa, &params);
        let halfway = ct.target() * Translation3::new(0.0, 0.0, -0.03);
        ct.advance(&halfway);
        ct.abandon();
        assert_eq!(ct.phase(), TighteningPhase::Retreat);
        // The retreat target lies back along the tool axis, not on the screw.
        let back = ct.target().translation.vector - halfway.translation.vector;
        let axis = halfway.rotation * Vector3::z();
        assert!(back.dot(&axis) < 0.0, "backs off: {back:?}");
        assert_eq!(ct.advance(&ct.target()), TighteningPhase::Done);
        assert!(!ct.dwelt(), "the screw was never reached");
        // Without its anchor: a retreat from where the flange is.
        let lost = Tightening::retreat_from(&halfway, &params);
        let back = lost.target().translation.vector - halfway.translation.vector;
        assert!((back + axis * params.retreat).norm() < 1e-12);
    }
}
