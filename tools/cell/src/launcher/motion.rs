//! How the arm moved while HA followed the hand, from world/truth's
//! tool tip and hand and supervisor/mode's HA target: the tool's path, how often it turned
//! back, and how far HA's target strayed from the true hand.
//!
//! A turn back is two successive windows of [`WINDOW_S`] whose tool displacements point
//! more than 90 degrees apart, each at least [`STEP_MIN_M`] long (a window that moves less
//! keeps the last direction, so a stop and a return count too). An arm that oscillates
//! turns back twice per period; one that approaches a hand and stops does not turn back.

use nalgebra::Vector3;
use serde::Serialize;

/// The window over which the tool's direction is judged [s]: a tenth of a second, shorter
/// than the stop-and-go of a noisy hand (HA episodes of 0.02 to 0.5 s) and longer than a
/// tick of any stream.
pub const WINDOW_S: f64 = 0.1;
/// The least displacement in a window that has a direction [m] (5 mm/s): below it the tool
/// is at rest, and the sim's exact truth moves the tip by nothing at all.
pub const STEP_MIN_M: f64 = 0.0005;

/// The motion figures of a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct HaMotion {
    /// Tool-tip path while HA followed the hand [m].
    pub path_m: f64,
    /// Times the tool turned back while HA followed the hand.
    pub reversals: usize,
    /// Largest distance in the flank plane (base x and z) between HA's target and the true
    /// hand [m]; 0 without HA. Chasing a hand that jumps by `d` puts it at `d/2` or more.
    pub target_off_hand_max_m: f64,
}

/// Accumulates [`HaMotion`] from the samples, in time order.
#[derive(Debug, Clone, Default)]
pub struct MotionLog {
    motion: HaMotion,
    last_tip: Option<Vector3<f64>>,
    window: Option<(u64, Vector3<f64>)>,
    direction: Option<Vector3<f64>>,
    true_hand: Option<Vector3<f64>>,
}

impl MotionLog {
    /// The figures so far.
    pub fn motion(&self) -> HaMotion {
        self.motion
    }

    /// A world/truth sample at `t_ns`: the tool tip, and the hand if the Kinect can see it;
    /// `following` says whether HA follows the hand now.
    pub fn on_truth(&mut self, t_ns: u64, tip: [f64; 3], hand: Option<[f64; 3]>, following: bool) {
        self.true_hand = hand.map(Vector3::from);
        let tip = Vector3::from(tip);
        if !following {
            (self.last_tip, self.window, self.direction) = (None, None, None);
            return;
        }
        if let Some(last) = self.last_tip {
            self.motion.path_m += (tip - last).norm();
        }
        self.last_tip = Some(tip);
        let Some((t0, p0)) = self.window else {
            self.window = Some((t_ns, tip));
            return;
        };
        if (t_ns.saturating_sub(t0) as f64 / 1e9) < WINDOW_S {
            return;
        }
        let step = tip - p0;
        if step.norm() >= STEP_MIN_M {
            if self.direction.is_some_and(|d| d.dot(&step) < 0.0) {
                self.motion.reversals += 1;
            }
            self.direction = Some(step);
        }
        self.window = Some((t_ns, tip));
    }

    /// HA's target while it follows the hand (supervisor/mode's `hand_point`, frame B).
    pub fn on_target(&mut self, target: [f64; 3]) {
        let Some(hand) = self.true_hand else { return };
        let off = (target[0] - hand.x).hypot(target[2] - hand.z);
        let max = &mut self.motion.target_off_hand_max_m;
        *max = max.max(off);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// The tool at 100 Hz along x(t) for `secs`, HA following throughout.
    fn run(secs: f64, x: impl Fn(f64) -> f64) -> HaMotion {
        let mut log = MotionLog::default();
        for i in 0..=(secs * 100.0) as u64 {
            let t = i as f64 / 100.0;
            log.on_truth(
                i * 10 * MS,
                [x(t), -0.5, 0.7],
                Some([0.3, -0.55, 0.7]),
                true,
            );
        }
        log.motion()
    }

    #[test]
    fn an_approach_that_stops_never_turns_back_and_an_oscillation_does() {
        // 0.2 m at 0.1 m/s, then at rest.
        let approach = run(4.0, |t| 0.1 * t.min(2.0));
        assert_eq!(approach.reversals, 0);
        assert!((approach.path_m - 0.2).abs() < 1e-9, "{approach:?}");
        // 2 cm back and forth at 1 Hz for 4 s: two turns a period.
        let wobble = run(4.0, |t| 0.01 * (std::f64::consts::TAU * t).sin());
        assert!((7..=8).contains(&wobble.reversals), "{wobble:?}");
        // Tremor under the step: no direction, no turn.
        let tremor = run(4.0, |t| 1e-4 * (std::f64::consts::TAU * 5.0 * t).sin());
        assert_eq!(tremor.reversals, 0, "{tremor:?}");
    }

    #[test]
    fn a_stop_and_a_return_counts_and_motion_outside_ha_does_not() {
        let mut log = MotionLog::default();
        let mut at =
            |i: u64, x: f64, following| log.on_truth(i * 10 * MS, [x, -0.5, 0.7], None, following);
        for i in 0..=100 {
            let x = match i {
                0..=30 => 0.001 * i as f64,
                31..=60 => 0.03,
                _ => 0.03 - 0.001 * (i - 60) as f64,
            };
            at(i, x, true);
        }
        // Outside HA the tool may go anywhere.
        for i in 101..=200 {
            at(i, 0.5 * (i as f64).sin(), false);
        }
        let m = log.motion();
        assert_eq!(m.reversals, 1, "{m:?}");
        assert!((m.path_m - 0.07).abs() < 1e-9, "{m:?}");
    }

    #[test]
    fn the_target_is_compared_with_the_true_hand_in_the_flank_plane() {
        let mut log = MotionLog::default();
        log.on_target([1.0, -0.6, 1.0]);
        assert_eq!(log.motion().target_off_hand_max_m, 0.0, "no hand seen yet");
        log.on_truth(0, [0.0; 3], Some([0.3, -0.55, 0.7]), true);
        // 5 cm off along the flank's normal (y) does not count: HA projects the hand on it.
        log.on_target([0.33, -0.6, 0.74]);
        assert!((log.motion().target_off_hand_max_m - 0.05).abs() < 1e-12);
        log.on_target([0.3, -0.6, 0.7]);
        assert!(
            (log.motion().target_off_hand_max_m - 0.05).abs() < 1e-12,
            "a maximum"
        );
    }
}
