//! Velocity-limit handling: scale the whole joint velocity, keeping its direction.
//!
//! Scaling (not clipping per joint) keeps `q_dot` on the task's direction, so the task still
//! converges along the same path, only slower (eq. 7 with a smaller effective gain).

use crate::otg::JointState;
use shared_types::robot::{JointLimits, JointVector};

/// The fastest a joint may move towards a position limit `distance` [rad] ahead and still
/// stop before it with a jerk-limited stop at acceleration `a` and jerk `j`: the `v` whose
/// stopping distance `v^2 / (2a) + v a / (2j)` (the ramp to `a` included) is `distance`.
pub fn braking_speed(distance: f64, a: f64, j: f64) -> f64 {
    if distance.is_nan() || distance <= 0.0 {
        return 0.0;
    }
    let lag = a / (2.0 * j);
    a * ((lag * lag + 2.0 * distance / a).sqrt() - lag)
}

/// Distance [rad] a joint moving at `v` >= 0 with acceleration `a0` travels before a
/// jerk-limited stop (jerk `j`, deceleration up to `a_max`) brings it to rest: the jerk ramp
/// from `a0` to `-a_max`, the constant deceleration, the ramp back to 0. Where the stop is too
/// short to reach `-a_max` the full profile is taken, which only overestimates.
pub fn stopping_distance(v: f64, a0: f64, a_max: f64, j: f64) -> f64 {
    let v = v.max(0.0);
    let t1 = ((a0 + a_max) / j).max(0.0);
    let v1 = v + a0 * t1 - 0.5 * j * t1 * t1;
    let s1 = v * t1 + 0.5 * a0 * t1 * t1 - j * t1.powi(3) / 6.0;
    let t3 = a_max / j;
    let v3 = a_max * t3 / 2.0;
    let t2 = ((v1 - v3) / a_max).max(0.0);
    let s2 = v1 * t2 - 0.5 * a_max * t2 * t2;
    let s3 = v3 * t3 - 0.5 * a_max * t3 * t3 + j * t3.powi(3) / 6.0;
    (s1 + s2 + s3).max(0.0)
}

/// `v_max`, lowered for each joint that `q_dot` drives towards a position limit, from the
/// generator's `state` (what gets commanded) and its `period` [s]:
/// - to 0 once the joint's jerk-limited stop from its current velocity and acceleration, plus
///   two periods of travel, would no longer end before the limit (the generator then brakes
///   at full deceleration);
/// - else to the speed that stops before the limit at half the acceleration limit, so the
///   approach slows smoothly instead of braking hard at the end.
///
/// Eq. 28's gradient keeps joints from their limits only softly; this bound keeps a task that
/// pulls a joint into its limit (an HA target out of reach) from commanding past it: the task
/// stalls there instead.
pub fn position_bounded_v_max(
    state: &JointState,
    q_dot: &JointVector,
    limits: &JointLimits,
    v_max: &JointVector,
    period: f64,
) -> JointVector {
    JointVector::from_fn(|i, _| {
        let (ahead, v, a) = match q_dot[i] {
            d if d > 0.0 => (
                limits.q_max[i] - state.q[i],
                state.q_dot[i],
                state.q_ddot[i],
            ),
            d if d < 0.0 => (
                state.q[i] - limits.q_min[i],
                -state.q_dot[i],
                -state.q_ddot[i],
            ),
            _ => return v_max[i],
        };
        let (a_max, j_max) = (limits.a_max[i], limits.j_max[i]);
        let stop = stopping_distance(v, a, a_max, j_max) + 2.0 * period * v.abs();
        if stop >= ahead || ahead.is_nan() {
            return 0.0;
        }
        v_max[i].min(braking_speed(ahead, a_max / 2.0, j_max))
    })
}

/// `q_dot` scaled by `k = min(1, min_i v_max_i / |q_dot_i|)`, and k.
pub fn scale_to_velocity_limits(q_dot: &JointVector, v_max: &JointVector) -> (JointVector, f64) {
    let k = q_dot
        .iter()
        .zip(v_max.iter())
        .fold(1.0f64, |k, (v, limit)| {
            if v.abs() * k > *limit {
                limit / v.abs()
            } else {
                k
            }
        });
    (q_dot * k, k)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::otg::Otg;

    /// The closed form against the generator's own stop, from several moving states.
    #[test]
    fn stopping_distance_covers_the_generator_s_stop() {
        let limits = JointLimits::lwr4();
        for (v, a) in [(1.0, 0.0), (1.0, 5.0), (0.2, -3.0), (0.05, 5.0), (1.9, 2.0)] {
            let mut state = JointState::default();
            state.q_dot[0] = v;
            state.q_ddot[0] = a;
            let mut otg = Otg::new(&limits, 0.001, &JointVector::zeros());
            otg.reset(&state);
            for _ in 0..3000 {
                otg.stop().unwrap();
            }
            let travelled = otg.state().q[0];
            let predicted = stopping_distance(v, a, limits.a_max[0], limits.j_max[0]);
            assert!(
                predicted >= travelled - 1e-6 && predicted < travelled * 2.5 + 1e-3,
                "v {v}, a {a}: the stop took {travelled} rad, predicted {predicted}"
            );
        }
    }

    #[test]
    fn braking_speed_stops_within_the_distance() {
        let (a, j) = (2.5, 50.0);
        for d in [1e-4, 1e-3, 0.01, 0.1, 1.0] {
            let v = braking_speed(d, a, j);
            let stop = v * v / (2.0 * a) + v * a / (2.0 * j);
            assert!(
                (stop - d).abs() < 1e-12 * d.max(1.0),
                "{d}: {v} stops in {stop}"
            );
        }
        assert_eq!(braking_speed(0.0, a, j), 0.0);
        assert_eq!(braking_speed(-0.1, a, j), 0.0);
        assert_eq!(braking_speed(f64::NAN, a, j), 0.0);
    }

    /// A task that keeps pulling joints into their limits, through the real trajectory
    /// generator at 1 kHz: no commanded position ever passes a limit, and the arm stops.
    #[test]
    fn a_task_pulling_into_a_limit_stalls_before_it() {
        let limits = JointLimits::lwr4();
        let v_max = limits.v_max * 0.5;
        let start = JointVector::from([2.8, 1.9, -2.7, 1.6, 0.0, -1.8, 2.9]);
        let pull = JointVector::from([1.0, 1.0, -1.0, 1.0, 0.0, -1.0, 1.0]) * 10.0;
        let mut otg = Otg::new(&limits, 0.001, &start);
        let mut last = otg.state();
        for _ in 0..5000 {
            let s = otg.state();
            let bound = position_bounded_v_max(&s, &pull, &limits, &v_max, 0.001);
            let (target, _) = scale_to_velocity_limits(&pull, &bound);
            otg.track_velocity(&target).unwrap();
            last = otg.state();
            assert!(limits.contains(&last.q), "{:?} left the limits", last.q);
        }
        let JointState { q_dot, .. } = last;
        assert!(q_dot.amax() < 1e-3, "still moving: {q_dot:?}");
        // Scaling keeps the direction, so every joint stops when the nearest one (joint 7,
        // 0.067 rad from its limit) does, and that one stops close to its limit.
        let stalled = limits.q_max[6] - last.q[6];
        assert!(
            stalled < 0.02,
            "joint 7 stopped {stalled} rad before its limit"
        );
    }

    #[test]
    fn scaling_keeps_direction_and_meets_every_limit() {
        let v_max = JointVector::from([1.0, 1.0, 2.0, 2.0, 3.0, 3.0, 3.0]);
        let q_dot = JointVector::from([0.5, -4.0, 1.0, 0.0, 6.0, -1.0, 0.2]);
        let (scaled, k) = scale_to_velocity_limits(&q_dot, &v_max);
        assert!((k - 0.25).abs() < 1e-15);
        assert!((scaled - q_dot * 0.25).norm() < 1e-15);
        assert!(scaled.iter().zip(v_max.iter()).all(|(v, l)| v.abs() <= *l));
        let (same, one) = scale_to_velocity_limits(&(q_dot * 0.1), &v_max);
        assert_eq!((same, one), (q_dot * 0.1, 1.0));
    }
}
