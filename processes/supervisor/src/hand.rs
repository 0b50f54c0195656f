//! Hand validation (Sect. IV-A): the Kinect hand is used only if it projects to a realistic
//! place on the flank. Samples are also rejected when the tracker jumps faster than a hand
//! moves (OpenNI's wrong tracks), and a new track must stay valid for a while before it counts.
//!
//! A rejected sample does not end a confirmed track at once: one dropout, one low-confidence
//! sample or one wrong-track jump is not the hand gone. The track holds its last valid point
//! for a hold time after its last valid sample arrived, and is lost only when none came within
//! it. The hold is the skeleton's staleness budget less one frame period ([`hold_ns`]), and
//! counts from the publish time as the budget does, so HA never follows a hand longer than
//! that budget after the last valid sample arrived; nothing is extrapolated during it, and a
//! rejected sample never moves the point. A track still being confirmed that jumps starts its
//! confirmation again, so a hand reported at two far points in turn never starts HA.

use nalgebra::{Point3, Vector3};
use shared_types::config::SupervisorConfig;
use shared_types::robot::Pose;
use shared_types::samples::KinectSkeleton;

/// How long a track holds its last valid point: the skeleton's staleness budget less one
/// frame period (a sample that would end the hold is due within that period), or none
/// without a budget.
pub fn hold_ns(budget_ns: Option<u64>, period_ns: u64) -> u64 {
    budget_ns.map_or(0, |b| b.saturating_sub(period_ns))
}

/// Why a skeleton sample gave no hand.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HandRejection {
    /// The tracker has no user.
    NotTracked,
    /// The hand joint's confidence is below the threshold.
    LowConfidence,
    /// The hand is too far from the flank plane to be working on it.
    AwayFromFlank,
    /// The projected hand lies outside the realistic workspace.
    OutOfWorkspace,
    /// The hand jumped faster than a hand moves (a wrong track).
    Jump,
}

/// The validated, filtered hand point on the flank.
#[derive(Debug, Clone)]
pub struct HandTracker {
    config: SupervisorConfig,
    b_t_k: Pose,
    flank_y: f64,
    /// How long the last valid point is held after its sample [ns] ([`hold_ns`]).
    hold_ns: u64,
    /// Last accepted raw point and its time.
    last: Option<(Vector3<f64>, u64)>,
    /// When the last accepted sample was published [ns].
    last_arrival_ns: Option<u64>,
    /// Filtered point on the flank.
    filtered: Vector3<f64>,
    /// When the current track started being valid.
    valid_since_ns: Option<u64>,
    /// Since when consecutive samples have been rejected as jumps.
    jumping_since_ns: Option<u64>,
    user_id: u32,
}

impl HandTracker {
    /// A tracker using the (coarse) B_T_K and the known flank plane y = `flank_y`, holding
    /// its last valid point for `hold_ns`.
    pub fn new(config: SupervisorConfig, b_t_k: Pose, flank_y: f64, hold_ns: u64) -> Self {
        HandTracker {
            config,
            b_t_k,
            flank_y,
            hold_ns,
            last: None,
            last_arrival_ns: None,
            filtered: Vector3::zeros(),
            valid_since_ns: None,
            jumping_since_ns: None,
            user_id: 0,
        }
    }

    /// Takes one skeleton sample (at its source time) and says whether it gave a hand.
    pub fn update(&mut self, skeleton: &KinectSkeleton) -> Result<(), HandRejection> {
        let t = skeleton.header.source_time_ns;
        let result = self.judge(skeleton);
        match result {
            Ok(raw) => {
                self.jumping_since_ns = None;
                self.accept(raw, t);
                self.last_arrival_ns = Some(skeleton.header.publish_time_ns);
            }
            Err(HandRejection::Jump) => {
                // A track still proving itself must do so without contradicting itself: a
                // hand seen at two far points in turn never gets confirmed.
                if !self.confirmed_at(t) {
                    self.valid_since_ns = None;
                }
                // A real hand that keeps being "elsewhere" for the confirmation time is no
                // wrong track: start over from where it is now.
                let since = *self.jumping_since_ns.get_or_insert(t);
                if t.saturating_sub(since) as f64 / 1e9 >= self.config.hand_confirm_s {
                    self.forget();
                }
            }
            // A dropout: the track holds until its hold runs out.
            Err(_) if self.held_at(skeleton.header.publish_time_ns) => {}
            Err(_) => self.forget(),
        }
        result.map(|_| ())
    }

    fn judge(&mut self, skeleton: &KinectSkeleton) -> Result<Vector3<f64>, HandRejection> {
        let c = self.config;
        if skeleton.tracked != 1 {
            return Err(HandRejection::NotTracked);
        }
        if skeleton.user_id != self.user_id {
            // A new track (possibly a wrong one): it must prove itself from scratch.
            self.user_id = skeleton.user_id;
            self.forget();
        }
        if f64::from(skeleton.confidence[c.hand_joint]) < c.min_confidence {
            return Err(HandRejection::LowConfidence);
        }
        let k = skeleton.joints[c.hand_joint];
        let b = self
            .b_t_k
            .transform_point(&Point3::new(k[0], k[1], k[2]))
            .coords;
        if (b.y - self.flank_y).abs() > c.max_hand_from_flank_m {
            return Err(HandRejection::AwayFromFlank);
        }
        let on_flank = Vector3::new(b.x, self.flank_y, b.z);
        let inside = (0..3).all(|i| {
            on_flank[i] >= c.hand_workspace_min[i] && on_flank[i] <= c.hand_workspace_max[i]
        });
        if !inside {
            return Err(HandRejection::OutOfWorkspace);
        }
        if let Some((previous, t0)) = self.last {
            let dt = skeleton.header.source_time_ns.saturating_sub(t0) as f64 / 1e9;
            // Noise alone moves the point by a few sigma per frame; allow that on top.
            let allowed = c.max_hand_speed_m_s * dt + 0.1;
            if (on_flank - previous).norm() > allowed {
                return Err(HandRejection::Jump);
            }
        }
        Ok(on_flank)
    }

    fn accept(&mut self, raw: Vector3<f64>, t: u64) {
        let tau = self.config.hand_filter_tau_s;
        match self.last {
            Some((_, t0)) if tau > 0.0 => {
                let dt = t.saturating_sub(t0) as f64 / 1e9;
                let alpha = dt / (tau + dt);
                self.filtered += alpha * (raw - self.filtered);
            }
            _ => self.filtered = raw,
        }
        self.last = Some((raw, t));
        self.valid_since_ns.get_or_insert(t);
    }

    /// Drops the track (lost, or a new user).
    pub fn forget(&mut self) {
        self.last = None;
        self.last_arrival_ns = None;
        self.valid_since_ns = None;
        self.jumping_since_ns = None;
    }

    /// The last valid sample arrived at most the hold before `t_ns`.
    fn held_at(&self, t_ns: u64) -> bool {
        self.last_arrival_ns
            .is_some_and(|t0| t_ns.saturating_sub(t0) <= self.hold_ns)
    }

    /// The hand point on the flank, frame B [m], once the track has been valid for
    /// `hand_confirm_s` as of `now_ns`, and while its last valid sample is within the hold.
    pub fn hand(&self, now_ns: u64) -> Option<Vector3<f64>> {
        if !self.held_at(now_ns) {
            return None;
        }
        self.confirmed_at(now_ns).then_some(self.filtered)
    }

    /// The track has been valid for `hand_confirm_s` as of `now_ns`.
    fn confirmed_at(&self, now_ns: u64) -> bool {
        let confirm_ns = (self.config.hand_confirm_s * 1e9) as u64;
        self.valid_since_ns
            .is_some_and(|since| now_ns >= since + confirm_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;

    pub(crate) fn config() -> SupervisorConfig {
        SupervisorConfig {
            hand_joint: 8,
            min_confidence: 0.5,
            hand_workspace_min: [-0.8, -1.2, 0.0],
            hand_workspace_max: [0.8, 0.0, 1.4],
            max_hand_from_flank_m: 0.3,
            max_hand_speed_m_s: 2.5,
            hand_filter_tau_s: 0.0,
            hand_confirm_s: 0.1,
            sa_done_error: 0.002,
            look_over_images: 8,
            look_over_s: 6.0,
            look_over_stay_s: 1.0,
            rt_priority: 40,
        }
    }

    /// The shipped skeleton's: a 200 ms budget at 30 Hz.
    const HOLD_MS: u64 = 167;

    /// Identity B_T_K, so K points are B points.
    fn tracker() -> HandTracker {
        HandTracker::new(config(), Pose::identity(), -0.6, HOLD_MS * 1_000_000)
    }

    fn dropout(t_ms: u64) -> KinectSkeleton {
        let mut k = sample(t_ms, [0.1, -0.7, 0.5], 1);
        k.confidence[8] = 0.2;
        k
    }

    /// Frames every 33 ms from `from` to `to` [ms]: `frame(t)`'s sample, and the hand after it.
    fn run(
        h: &mut HandTracker,
        from: u64,
        to: u64,
        frame: impl Fn(u64) -> KinectSkeleton,
    ) -> Vec<(u64, Option<Vector3<f64>>)> {
        (from..=to)
            .step_by(33)
            .map(|t| {
                let _ = h.update(&frame(t));
                (t, h.hand(t * 1_000_000))
            })
            .collect()
    }

    #[test]
    fn a_dropout_shorter_than_the_hold_keeps_the_hand_where_it_was() {
        let mut h = tracker();
        run(&mut h, 0, 300, |t| sample(t, [0.1, -0.7, 0.5], 1));
        // Four frames (132 ms) of low confidence, then the hand again: never lost, and held
        // where the last valid sample put it.
        let seen = run(&mut h, 333, 432, dropout);
        assert!(
            seen.iter()
                .all(|(_, p)| *p == Some(Vector3::new(0.1, -0.6, 0.5))),
            "{seen:?}"
        );
        let back = run(&mut h, 465, 465, |t| sample(t, [0.12, -0.7, 0.5], 1));
        assert!(back[0].1.is_some(), "no new confirmation after a dropout");
    }

    #[test]
    fn the_hand_is_lost_within_the_skeleton_budget_after_its_last_valid_sample() {
        let mut h = tracker();
        run(&mut h, 0, 300, |t| sample(t, [0.1, -0.7, 0.5], 1));
        let last_valid = 297;
        let seen = run(&mut h, 333, 1000, dropout);
        let lost = seen
            .iter()
            .find(|(_, p)| p.is_none())
            .expect("never lost")
            .0;
        assert!(
            lost > last_valid + HOLD_MS - 33,
            "lost at {lost} ms, before the hold"
        );
        assert!(
            lost <= last_valid + 200,
            "lost at {lost} ms, after the 200 ms budget"
        );
        // Asked between frames, too: never past the hold.
        assert_eq!(h.hand((last_valid + HOLD_MS + 1) * 1_000_000), None);
        // Lost means lost: the next valid sample starts a new confirmation.
        let again = run(&mut h, 1033, 1033, |t| sample(t, [0.1, -0.7, 0.5], 1));
        assert_eq!(again[0].1, None);
    }

    #[test]
    fn samples_valid_every_other_frame_give_a_steady_hand() {
        let mut h = tracker();
        let seen = run(&mut h, 0, 2000, |t| match (t / 33) % 2 {
            0 => sample(t, [0.1, -0.7, 0.5], 1),
            _ => dropout(t),
        });
        let confirmed: Vec<_> = seen.iter().filter(|(t, _)| *t > 300).collect();
        assert!(confirmed
            .iter()
            .all(|(_, p)| *p == Some(Vector3::new(0.1, -0.6, 0.5))));
    }

    #[test]
    fn a_hand_teleporting_between_two_points_is_not_chased() {
        let mut h = tracker();
        run(&mut h, 0, 300, |t| sample(t, [0.1, -0.7, 0.5], 1));
        // Every other frame the tracker puts the hand 0.6 m away (18 m/s): a wrong track.
        let seen = run(&mut h, 333, 2000, |t| match (t / 33) % 2 {
            0 => sample(t, [0.1, -0.7, 0.5], 1),
            _ => sample(t, [0.7, -0.7, 0.5], 1),
        });
        for (t, p) in seen {
            let p = p.unwrap_or_else(|| panic!("lost at {t} ms"));
            assert!((p.x - 0.1).abs() < 1e-12, "chased to {p} at {t} ms");
        }
    }

    #[test]
    fn a_new_hand_teleporting_between_two_points_is_never_confirmed() {
        let mut h = tracker();
        let seen = run(&mut h, 0, 2000, |t| match (t / 33) % 2 {
            0 => sample(t, [0.1, -0.7, 0.5], 1),
            _ => sample(t, [0.7, -0.7, 0.5], 1),
        });
        assert!(seen.iter().all(|(_, p)| p.is_none()), "{seen:?}");
        // The same hand without the jumps is confirmed as usual.
        let steady = run(&mut h, 2033, 2300, |t| sample(t, [0.1, -0.7, 0.5], 1));
        assert!(steady.last().unwrap().1.is_some(), "{steady:?}");
    }

    fn sample(t_ms: u64, hand: [f64; 3], user: u32) -> KinectSkeleton {
        let mut k = KinectSkeleton::zeroed();
        k.header.source_time_ns = t_ms * 1_000_000;
        k.header.publish_time_ns = k.header.source_time_ns;
        k.tracked = 1;
        k.user_id = user;
        k.confidence = [0.9; 15];
        k.joints[8] = hand;
        k
    }

    #[test]
    fn a_hand_near_the_flank_is_projected_onto_it_after_confirmation() {
        let mut h = tracker();
        assert_eq!(h.update(&sample(0, [0.1, -0.7, 0.5], 1)), Ok(()));
        assert_eq!(h.hand(50_000_000), None, "not yet confirmed");
        h.update(&sample(120, [0.1, -0.7, 0.5], 1)).unwrap();
        let p = h.hand(120_000_000).unwrap();
        assert_eq!(p, Vector3::new(0.1, -0.6, 0.5));
    }

    #[test]
    fn unrealistic_hands_are_rejected() {
        let mut h = tracker();
        assert_eq!(
            h.update(&sample(0, [0.1, -1.5, 0.5], 1)),
            Err(HandRejection::AwayFromFlank)
        );
        assert_eq!(
            h.update(&sample(0, [2.0, -0.7, 0.5], 1)),
            Err(HandRejection::OutOfWorkspace)
        );
        let mut low = sample(0, [0.1, -0.7, 0.5], 1);
        low.confidence[8] = 0.2;
        assert_eq!(h.update(&low), Err(HandRejection::LowConfidence));
        let mut lost = sample(0, [0.1, -0.7, 0.5], 1);
        lost.tracked = 0;
        assert_eq!(h.update(&lost), Err(HandRejection::NotTracked));
        assert_eq!(h.hand(1_000_000_000), None);
    }

    #[test]
    fn a_jump_is_rejected_and_a_new_user_must_be_confirmed_again() {
        let mut h = tracker();
        h.update(&sample(0, [0.0, -0.7, 0.5], 1)).unwrap();
        h.update(&sample(200, [0.0, -0.7, 0.5], 1)).unwrap();
        // 0.6 m in 33 ms is 18 m/s: a wrong track.
        assert_eq!(
            h.update(&sample(233, [0.6, -0.7, 0.5], 1)),
            Err(HandRejection::Jump)
        );
        assert_eq!(h.hand(233_000_000).unwrap().x, 0.0);
        h.update(&sample(266, [0.6, -0.7, 0.5], 2)).unwrap();
        assert_eq!(h.hand(266_000_000), None, "a new user starts unconfirmed");
    }

    #[test]
    fn a_hand_that_stays_elsewhere_is_reacquired() {
        let mut h = tracker();
        h.update(&sample(0, [0.0, -0.7, 0.5], 1)).unwrap();
        let mut t = 33;
        while h.update(&sample(t, [0.6, -0.7, 0.5], 1)).is_err() {
            t += 33;
            assert!(t < 1000, "never reacquired");
        }
        assert!(
            t as f64 >= 100.0,
            "reacquired only after the confirmation time, at {t} ms"
        );
    }
}
