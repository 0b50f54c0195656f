//! The operator: a hand point on minimum-jerk paths from rest to each hole and back
//! (DESIGN section 5, "Flank"; the paper's operator inserts screws one after another).
//!
//! For insertion `i` of the script the hand leaves `hand_rest` at `at_s`, reaches the point
//! `hand_standoff_m` behind the hole (on the operator's side of the flank, further from the
//! robot than the flank surface) after `move_s`, stays there `dwell_s`, and returns to rest in
//! `move_s`. The screw goes in at [`OperatorSection::insertion_time`] (mid-dwell). Each move is
//! the minimum-jerk profile `s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5` (Flash and Hogan, 1985):
//! zero velocity and acceleration at both ends.

use nalgebra::Vector3;
use shared_types::scenario::{FlankSection, OperatorSection};

/// How many hole pitches from a hole's hand point the hand still counts as at the flank.
pub const PRESENCE_PITCHES: f64 = 2.0;

/// Minimum-jerk progress `s(tau)` for `tau` in [0, 1] (clamped outside).
pub fn min_jerk(tau: f64) -> f64 {
    let t = tau.clamp(0.0, 1.0);
    t * t * t * (10.0 + t * (-15.0 + 6.0 * t))
}

/// Derivative `ds/dtau` of [`min_jerk`] (0 outside [0, 1]).
pub fn min_jerk_rate(tau: f64) -> f64 {
    if !(0.0..=1.0).contains(&tau) {
        return 0.0;
    }
    30.0 * tau * tau * (1.0 - tau) * (1.0 - tau)
}

/// The operator's script is not playable on this flank.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum OperatorBuildError {
    /// The rest position is within reach of the flank, so the hand would never leave it.
    #[error(
        "operator.hand_rest is {distance:.3} m from hole {hole}'s hand point; it must be more than \
         {reach:.3} m ({PRESENCE_PITCHES} pitches) away so the hand can be seen leaving the flank"
    )]
    RestAtTheFlank {
        /// The nearest hole.
        hole: usize,
        /// Distance from rest to that hole's hand point [m].
        distance: f64,
        /// The presence reach [m].
        reach: f64,
    },
}

/// Where the hand is, from the script.
#[derive(Debug, Clone, PartialEq)]
pub struct Operator {
    script: OperatorSection,
    rest: Vector3<f64>,
    hand_points: Vec<Vector3<f64>>,
    reach: f64,
}

/// The hand at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandState {
    /// Hand point, frame B [m].
    pub position: Vector3<f64>,
    /// Its velocity, frame B [m/s].
    pub velocity: Vector3<f64>,
    /// True while the hand is within reach of the flank (see [`Operator::is_present`]).
    pub present: bool,
}

impl Operator {
    /// Builds the hand's paths for `script` on `flank`.
    pub fn new(script: &OperatorSection, flank: &FlankSection) -> Result<Self, OperatorBuildError> {
        let behind = -Vector3::from(flank.normal_towards_robot()) * script.hand_standoff_m;
        let hand_points: Vec<_> = (0..flank.hole_count())
            .map(|id| Vector3::from(flank.hole_position(id)) + behind)
            .collect();
        let rest = Vector3::from(script.hand_rest);
        let reach = PRESENCE_PITCHES * flank.pitch_m;
        let op = Operator {
            script: script.clone(),
            rest,
            hand_points,
            reach,
        };
        if let Some((hole, distance)) = op.nearest_hand_point(&rest) {
            if distance <= reach {
                return Err(OperatorBuildError::RestAtTheFlank {
                    hole,
                    distance,
                    reach,
                });
            }
        }
        Ok(op)
    }

    /// The point the hand holds while inserting into hole `id`, frame B [m].
    pub fn hand_point(&self, id: usize) -> Vector3<f64> {
        self.hand_points[id]
    }

    /// The script.
    pub fn script(&self) -> &OperatorSection {
        &self.script
    }

    fn nearest_hand_point(&self, p: &Vector3<f64>) -> Option<(usize, f64)> {
        self.hand_points
            .iter()
            .map(|h| (h - p).norm())
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(&b.1))
    }

    /// Presence (`WorldTruth::hand_present`): the hand is within [`PRESENCE_PITCHES`] hole
    /// pitches of some hole's hand point, i.e. it is working on the grid rather than at rest
    /// or on its way. The Kinect sees it either way; this says whether it is *at the flank*.
    pub fn is_present(&self, p: &Vector3<f64>) -> bool {
        self.nearest_hand_point(p)
            .is_some_and(|(_, d)| d <= self.reach)
    }

    /// The hand at `t_s` seconds from the start of the scenario.
    pub fn hand(&self, t_s: f64) -> HandState {
        let (position, velocity) = self.path(t_s);
        HandState {
            position,
            velocity,
            present: self.is_present(&position),
        }
    }

    fn path(&self, t: f64) -> (Vector3<f64>, Vector3<f64>) {
        let o = &self.script;
        let at_rest = (self.rest, Vector3::zeros());
        // The insertion whose out-and-back window holds t (windows do not overlap: CheckConfig).
        let Some(ins) = o
            .insertions
            .iter()
            .rev()
            .find(|ins| t >= ins.at_s && t < ins.at_s + 2.0 * o.move_s + o.dwell_s)
        else {
            return at_rest;
        };
        let target = self.hand_points[ins.hole as usize];
        let local = t - ins.at_s;
        let (from, to, tau) = if local < o.move_s {
            (self.rest, target, local / o.move_s)
        } else if local < o.move_s + o.dwell_s {
            return (target, Vector3::zeros());
        } else {
            (target, self.rest, (local - o.move_s - o.dwell_s) / o.move_s)
        };
        let d = to - from;
        (
            from + d * min_jerk(tau),
            d * (min_jerk_rate(tau) / o.move_s),
        )
    }

    /// Holes whose screw goes in during `(t0_s, t1_s]`, with their insertion index.
    pub fn insertions_between(
        &self,
        t0_s: f64,
        t1_s: f64,
    ) -> impl Iterator<Item = (usize, u32)> + '_ {
        self.script
            .insertions
            .iter()
            .enumerate()
            .filter(move |(i, _)| {
                let at = self.script.insertion_time(*i);
                at > t0_s && at <= t1_s
            })
            .map(|(i, ins)| (i, ins.hole))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::scenario::Insertion;

    fn flank() -> FlankSection {
        FlankSection {
            distance_m: -0.6,
            rows: 2,
            cols: 3,
            pitch_m: 0.05,
            centre_xz: [0.45, 0.6],
            hole_diameter_m: 0.008,
            screw_diameter_m: 0.004,
            screw_protrusion_m: 0.02,
        }
    }

    fn script() -> OperatorSection {
        OperatorSection {
            hand_rest: [0.7, -0.95, 0.85],
            hand_standoff_m: 0.04,
            move_s: 1.5,
            dwell_s: 2.0,
            insertions: vec![
                Insertion { hole: 4, at_s: 2.0 },
                Insertion {
                    hole: 0,
                    at_s: 20.0,
                },
            ],
            in_place: Vec::new(),
        }
    }

    #[test]
    fn min_jerk_has_zero_velocity_and_acceleration_at_its_ends() {
        assert_eq!(
            (min_jerk(0.0), min_jerk(1.0), min_jerk(0.5)),
            (0.0, 1.0, 0.5)
        );
        let h = 1e-6;
        for tau in [0.0, 1.0] {
            assert_eq!(min_jerk_rate(tau), 0.0);
            // Second derivative by central differences of the rate, one-sided at the ends.
            let acc = (min_jerk_rate((tau + h).min(1.0)) - min_jerk_rate((tau - h).max(0.0))) / h;
            assert!(acc.abs() < 1e-4, "{tau}: {acc}");
        }
        // The rate is the derivative of the position.
        for k in 1..20 {
            let tau = k as f64 / 20.0;
            let fd = (min_jerk(tau + h) - min_jerk(tau - h)) / (2.0 * h);
            assert!((fd - min_jerk_rate(tau)).abs() < 1e-6);
        }
    }

    #[test]
    fn the_hand_reaches_the_hole_from_behind_and_returns_to_rest() {
        let (f, s) = (flank(), script());
        let op = Operator::new(&s, &f).unwrap();
        let rest = Vector3::from(s.hand_rest);
        let hole = Vector3::from(f.hole_position(4));
        // Behind the flank: further from the robot (origin) along Y than the surface.
        let point = op.hand_point(4);
        assert!((point - hole).norm() - s.hand_standoff_m < 1e-12);
        assert!(point.y < f.distance_m && point.y.abs() > f.distance_m.abs());
        assert_eq!(op.hand(0.0).position, rest);
        assert!(!op.hand(0.0).present);
        let arrive = 2.0 + s.move_s;
        for t in [arrive, arrive + 1.0, arrive + s.dwell_s - 1e-9] {
            let h = op.hand(t);
            assert!((h.position - point).norm() < 1e-9, "{t}");
            assert!(h.velocity.norm() < 1e-6 && h.present);
        }
        let back = arrive + s.dwell_s + s.move_s;
        assert!((op.hand(back).position - rest).norm() < 1e-12);
        // Zero velocity at both ends of each move, smooth in between.
        for t in [2.0, arrive, arrive + s.dwell_s, back] {
            assert!(op.hand(t).velocity.norm() < 1e-9, "{t}");
        }
        assert!(op.hand(2.0 + s.move_s / 2.0).velocity.norm() > 0.0);
    }

    #[test]
    fn screws_go_in_at_the_scripts_insertion_times() {
        let (f, s) = (flank(), script());
        let op = Operator::new(&s, &f).unwrap();
        let t0 = s.insertion_time(0);
        assert_eq!(t0, 2.0 + 1.5 + 1.0);
        assert_eq!(op.insertions_between(0.0, t0 - 1e-3).count(), 0);
        assert_eq!(
            op.insertions_between(t0 - 1e-3, t0).collect::<Vec<_>>(),
            vec![(0, 4)]
        );
        let t1 = s.insertion_time(1);
        assert_eq!(
            op.insertions_between(t0, t1).collect::<Vec<_>>(),
            vec![(1, 0)]
        );
        // The hand is at the hole when its screw goes in.
        assert!((op.hand(t1).position - op.hand_point(0)).norm() < 1e-12);
    }

    #[test]
    fn a_rest_at_the_flank_is_rejected() {
        let mut s = script();
        s.hand_rest = [0.46, -0.65, 0.6];
        let e = Operator::new(&s, &flank()).unwrap_err();
        assert!(
            matches!(e, OperatorBuildError::RestAtTheFlank { .. }),
            "{e}"
        );
        assert!(e.to_string().contains("operator.hand_rest"));
    }
}
