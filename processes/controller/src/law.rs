//! The task-Jacobian law of eq. 6 with the joint-limit term of eq. 28.

use crate::damped::DampedInverse;
use nalgebra::Vector6;
use shared_types::robot::JointVector;

/// The two gains of eq. 6.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// Task gain `lambda_1` [1/s]: with an exact model the error decays as `exp(-lambda_1 t)` (eq. 7).
    pub task: f64,
    /// Null-space gain `lambda_2` [rad^2/s] on the joint-limit gradient.
    pub joint_limits: f64,
}

impl Default for Gains {
    fn default() -> Self {
        Self {
            task: 1.0,
            joint_limits: 0.5,
        }
    }
}

/// Damped task-space law, eq. 6: `q_dot = -l1 J# e - l2 (I - J^+ J) grad H`, [rad/s].
///
/// The task term uses the damped `J#`; the null-space term uses the near-exact projector of
/// [`DampedInverse::project_null`], so damping does not leak grad H into the task.
pub fn joint_velocity(
    inverse: &DampedInverse,
    error: &Vector6<f64>,
    grad_h: &JointVector,
    gains: &Gains,
) -> JointVector {
    -inverse.apply(&(error * gains.task)) - null_space_term(inverse, grad_h) * gains.joint_limits
}

/// The null-space term `(I - J^+ J) grad H` of eq. 6 alone.
pub fn null_space_term(inverse: &DampedInverse, grad_h: &JointVector) -> JointVector {
    inverse.project_null(grad_h)
}
