//! Online trajectory generation with rsruckig: velocity smoothing and the jerk-limited stop.
//!
//! The paper fed q_dot to Reflexxes for smoothing (Sect. V); Ruckig's velocity interface plays
//! that part. `Ruckig::<7, ThrowErrorHandler>` keeps every vector on the stack, so a cycle does
//! not allocate; only an error builds a message (rsruckig formats it) and we drop it for a code.
//! The velocity interface ignores `max_velocity` (NOTES.md section 5): targets must already
//! be within the velocity limits, which the controller ensures by scaling.

use rsruckig::prelude::*;
use shared_types::robot::{JointLimits, JointVector};

/// A joint-space kinematic state: positions [rad], velocities [rad/s], accelerations [rad/s^2].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointState {
    /// Positions [rad].
    pub q: JointVector,
    /// Velocities [rad/s].
    pub q_dot: JointVector,
    /// Accelerations [rad/s^2].
    pub q_ddot: JointVector,
}

/// Ruckig refused or failed a cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum OtgError {
    /// The input (state, target or limits) is invalid.
    #[error("trajectory generator rejected its input")]
    InvalidInput,
    /// No trajectory could be calculated.
    #[error("trajectory generator failed to calculate a trajectory")]
    Calculation,
}

/// Whether the generated motion has reached its target.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OtgStatus {
    /// Still moving towards the target velocity.
    Working,
    /// The target velocity is reached.
    Finished,
}

/// Jerk-limited joint-velocity generator over the 7 joints.
#[derive(Debug)]
pub struct Otg {
    ruckig: Ruckig<7, ThrowErrorHandler>,
    input: InputParameter<7>,
    output: OutputParameter<7>,
}

impl Otg {
    /// A generator stepping by `period` [s], at rest at `q`, limited by `limits`.
    pub fn new(limits: &JointLimits, period: f64, q: &JointVector) -> Self {
        let mut input = InputParameter::new(None);
        input.control_interface = ControlInterface::Velocity;
        input.synchronization = Synchronization::None;
        copy(&mut input.max_velocity, &limits.v_max);
        copy(&mut input.max_acceleration, &limits.a_max);
        copy(&mut input.max_jerk, &limits.j_max);
        let mut otg = Self {
            ruckig: Ruckig::new(None, period),
            input,
            output: OutputParameter::new(None),
        };
        otg.reset(&JointState {
            q: *q,
            ..Default::default()
        });
        otg
    }

    /// Restarts from `state`, e.g. the measured state before a stop (DESIGN.md section 2).
    pub fn reset(&mut self, state: &JointState) {
        copy(&mut self.input.current_position, &state.q);
        copy(&mut self.input.current_velocity, &state.q_dot);
        copy(&mut self.input.current_acceleration, &state.q_ddot);
        self.ruckig.reset();
    }

    /// The state the generator is at (the last commanded one).
    pub fn state(&self) -> JointState {
        JointState {
            q: vector(&self.input.current_position),
            q_dot: vector(&self.input.current_velocity),
            q_ddot: vector(&self.input.current_acceleration),
        }
    }

    /// One cycle towards `target` joint velocity [rad/s] with zero final acceleration.
    pub fn track_velocity(&mut self, target: &JointVector) -> Result<OtgStatus, OtgError> {
        copy(&mut self.input.target_velocity, target);
        copy(&mut self.input.target_acceleration, &JointVector::zeros());
        let result = self
            .ruckig
            .update(&self.input, &mut self.output)
            .map_err(|e| match e {
                RuckigError::ValidationError(_) => OtgError::InvalidInput,
                RuckigError::CalculatorError(_) => OtgError::Calculation,
            })?;
        self.output.pass_to_input(&mut self.input);
        match result {
            RuckigResult::Working => Ok(OtgStatus::Working),
            RuckigResult::Finished => Ok(OtgStatus::Finished),
            RuckigResult::ErrorInvalidInput => Err(OtgError::InvalidInput),
            _ => Err(OtgError::Calculation),
        }
    }

    /// One cycle of the jerk-limited stop to standstill (eq. 8's q_dot = 0, reached smoothly).
    pub fn stop(&mut self) -> Result<OtgStatus, OtgError> {
        self.track_velocity(&JointVector::zeros())
    }

    /// Duration [s] of the trajectory currently followed.
    pub fn duration(&self) -> f64 {
        self.output.trajectory.get_duration()
    }
}

fn copy(dst: &mut DataArrayOrVec<f64, 7>, src: &JointVector) {
    for (d, s) in dst.iter_mut().zip(src.iter()) {
        *d = *s;
    }
}

fn vector(src: &DataArrayOrVec<f64, 7>) -> JointVector {
    JointVector::from_fn(|i, _| src[i])
}
