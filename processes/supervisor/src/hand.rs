//! Hand validation (Sect. IV-A): the Kinect hand is used only if it projects to a realistic
//! place on the flank. Samples are also rejected when the tracker jumps faster than a hand
//! moves (OpenNI's wrong tracks), and a new track must stay valid for a while before it counts.

use nalgebra::{Point3, Vector3};
use shared_types::config::SupervisorConfig;
use shared_types::robot::Pose;
use shared_types::samples::KinectSkeleton;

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
    /// Last accepted raw point and its time.
    last: Option<(Vector3<f64>, u64)>,
    /// Filtered point on the flank.
    filtered: Vector3<f64>,
    /// When the current track started being valid.
    valid_since_ns: Option<u64>,
    /// Since when consecutive samples have been rejected as jumps.
    jumping_since_ns: Option<u64>,
    user_id: u32,
}

impl HandTracker {
    /// A tracker using the (coarse) B_T_K and the known flank plane y = `flank_y`.
    pub fn new(config: SupervisorConfig, b_t_k: Pose, flank_y: f64) -> Self {
        HandTracker {
            config,
            b_t_k,
            flank_y,
            last: None,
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
            }
            Err(HandRejection::Jump) => {
                // A real hand that keeps being "elsewhere" for the confirmation time is no
                // wrong track: start over from where it is now.
                let since = *self.jumping_since_ns.get_or_insert(t);
                if t.saturating_sub(since) as f64 / 1e9 >= self.config.hand_confirm_s {
                    self.forget();
                }
            }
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
        self.valid_since_ns = None;
        self.jumping_since_ns = None;
    }

    /// The hand point on the flank, frame B [m], once the track has been valid for
    /// `hand_confirm_s` as of `now_ns`.
    pub fn hand(&self, now_ns: u64) -> Option<Vector3<f64>> {
        let since = self.valid_since_ns?;
        let confirm_ns = (self.config.hand_confirm_s * 1e9) as u64;
        (now_ns >= since + confirm_ns).then_some(self.filtered)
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
            rt_priority: 40,
        }
    }

    /// Identity B_T_K, so K points are B points.
    fn tracker() -> HandTracker {
        HandTracker::new(config(), Pose::identity(), -0.6)
    }

    fn sample(t_ms: u64, hand: [f64; 3], user: u32) -> KinectSkeleton {
        let mut k = KinectSkeleton::zeroed();
        k.header.source_time_ns = t_ms * 1_000_000;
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
