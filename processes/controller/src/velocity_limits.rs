//! Velocity-limit handling: scale the whole joint velocity, keeping its direction.
//!
//! Scaling (not clipping per joint) keeps `q_dot` on the task's direction, so the task still
//! converges along the same path, only slower (eq. 7 with a smaller effective gain).

use shared_types::robot::JointVector;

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
