//! Joint limits of the LWR IV (NOTES.md section 2) and the assumed acceleration and jerk limits.

use super::{JointVector, JOINTS};

/// Per-joint limits, symmetric in velocity, acceleration and jerk.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lower position limits [rad].
    pub q_min: JointVector,
    /// Upper position limits [rad].
    pub q_max: JointVector,
    /// Velocity limits [rad/s], |q_dot_i| <= v_max_i.
    pub v_max: JointVector,
    /// Acceleration limits [rad/s^2].
    pub a_max: JointVector,
    /// Jerk limits [rad/s^3].
    pub j_max: JointVector,
}

/// A limit set that cannot describe a robot.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum JointLimitsError {
    /// The position range of a joint is empty or not finite.
    #[error("joint {joint}: position range [{min}, {max}] rad is empty or not finite")]
    EmptyRange {
        /// Joint index, 0-based.
        joint: usize,
        /// The lower limit [rad].
        min: f64,
        /// The upper limit [rad].
        max: f64,
    },
    /// A velocity, acceleration or jerk limit is not strictly positive and finite.
    #[error("joint {joint}: {quantity} limit {value} must be positive and finite")]
    NotPositive {
        /// Joint index, 0-based.
        joint: usize,
        /// "velocity", "acceleration" or "jerk".
        quantity: &'static str,
        /// The offending value.
        value: f64,
    },
}

fn deg(values: [f64; JOINTS]) -> JointVector {
    JointVector::from(values).map(f64::to_radians)
}

impl JointLimits {
    /// The LWR IV datasheet limits, with assumed acceleration and jerk limits.
    ///
    /// Positions +-170/120 deg and velocities (110, 110, 128, 128, 204, 184, 184) deg/s are
    /// KUKA's. KUKA publishes no acceleration or jerk limits, so these are **assumptions**, chosen
    /// conservative for a collaborative cell: 5 rad/s^2 and 50 rad/s^3 on every joint, i.e. a
    /// joint reaches 1 rad/s in 0.3 s and a full jerk-limited stop from the fastest joint's
    /// 3.56 rad/s takes at most v/a + a/j = 0.81 s.
    pub fn lwr4() -> Self {
        let range = deg([170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 170.0]);
        Self {
            q_min: -range,
            q_max: range,
            v_max: deg([110.0, 110.0, 128.0, 128.0, 204.0, 184.0, 184.0]),
            a_max: JointVector::repeat(5.0),
            j_max: JointVector::repeat(50.0),
        }
    }

    /// Midpoints `q_i,mid` of the position ranges [rad] (eq. 28).
    pub fn midpoint(&self) -> JointVector {
        (self.q_min + self.q_max) * 0.5
    }

    /// Widths `q_i,max - q_i,min` of the position ranges [rad] (eq. 28).
    pub fn range(&self) -> JointVector {
        self.q_max - self.q_min
    }

    /// True when every joint of `q` lies inside its position range.
    pub fn contains(&self, q: &JointVector) -> bool {
        (0..JOINTS).all(|i| q[i] >= self.q_min[i] && q[i] <= self.q_max[i])
    }

    /// Smallest distance of any joint of `q` to its nearer limit, as a fraction of that
    /// joint's range (0.5 at the midpoints, negative outside).
    pub fn margin(&self, q: &JointVector) -> f64 {
        (0..JOINTS)
            .map(|i| {
                (q[i] - self.q_min[i]).min(self.q_max[i] - q[i]) / (self.q_max[i] - self.q_min[i])
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// Checks that every range is non-empty and every rate limit positive and finite.
    pub fn validate(&self) -> Result<(), JointLimitsError> {
        for joint in 0..JOINTS {
            let (min, max) = (self.q_min[joint], self.q_max[joint]);
            if !(min.is_finite() && max.is_finite() && min < max) {
                return Err(JointLimitsError::EmptyRange { joint, min, max });
            }
            let rates = [
                ("velocity", self.v_max[joint]),
                ("acceleration", self.a_max[joint]),
                ("jerk", self.j_max[joint]),
            ];
            for (quantity, value) in rates {
                if !(value.is_finite() && value > 0.0) {
                    return Err(JointLimitsError::NotPositive {
                        joint,
                        quantity,
                        value,
                    });
                }
            }
        }
        Ok(())
    }
}

impl Default for JointLimits {
    fn default() -> Self {
        Self::lwr4()
    }
}
