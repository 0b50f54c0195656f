//! The controller step, shaped like Ruckig's `update`: one input, one output, one call.
//!
//! Each tick: task (HA, SA, CT, or the halt of eq. 8) -> damped inverse -> null-space term
//! (eq. 6 with eq. 28) -> velocity scaling -> OTG. No clock, no I/O, no allocation.

use crate::damped::DampedInverse;
use crate::hand_approach::hand_approach_task;
use crate::joint_limit_cost::joint_limit_gradient;
use crate::law::joint_velocity;
use crate::otg::{JointState, Otg, OtgError, OtgStatus};
use crate::params::ControllerParams;
use crate::screw_approach::screw_approach_task;
use crate::task::{pose_task, Task};
use crate::tightening::{Tightening, TighteningPhase};
use crate::velocity_limits::{position_bounded_v_max, scale_to_velocity_limits};
use nalgebra::{Vector3, Vector6};
use shared_types::robot::{link_frames, JointVector, LinkFrames};

/// What the supervisor asks for (the modes of the paper's Fig. 2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TaskCommand {
    /// Halting, eq. 8: q_dot = 0, reached by the jerk-limited stop.
    Halt,
    /// Hand approaching towards the hand point `B_X_H` [m] (eq. 9).
    HandApproach {
        /// Hand projected on the flank, in B [m].
        b_x_h: Vector3<f64>,
    },
    /// Screw approaching towards the screw at `B_X_S` [m].
    ScrewApproach {
        /// Screw position in B [m].
        b_x_s: Vector3<f64>,
    },
    /// Collaborative tightening from the pose held when this command first arrives (`E,sa`).
    Tighten,
    /// The retreat of an interrupted tightening (after a halt or a re-arm in CT): back along
    /// the tool axis, never towards the screw.
    Retreat,
}

/// The input of one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepInput {
    /// Measured joint positions [rad].
    pub q: JointVector,
    /// The active mode and its target.
    pub command: TaskCommand,
}

/// The output of one tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepOutput {
    /// The command to send: OTG position [rad], velocity [rad/s], acceleration [rad/s^2].
    pub command: JointState,
    /// Task error `e = s - s*` (zero while halting); units per task (Fig. 3 of the paper).
    pub task_error: Vector6<f64>,
    /// `||e||`.
    pub error_norm: f64,
    /// The law's joint velocity after scaling, before the OTG [rad/s].
    pub law_velocity: JointVector,
    /// Scale applied to meet the velocity limits, in (0, 1].
    pub velocity_scale: f64,
    /// Damping `lambda^2` used by the inverse.
    pub damping: f64,
    /// Tightening phase, while tightening.
    pub tightening: Option<TighteningPhase>,
    /// Tightening progress in [0, 1] (0 outside tightening).
    pub progress: f64,
}

/// Why a tick could not run its task. The output of such a tick is already a stop tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[repr(u8)]
pub enum StepError {
    /// A measured joint position is not finite.
    #[error("measured joint position is not finite")]
    InvalidInput = 1,
    /// The hand point lies outside the realistic workspace (Sect. IV-A).
    #[error("hand point outside the accepted workspace")]
    HandOutOfBounds = 2,
    /// The screw is behind the camera or too near for its features.
    #[error("screw too near or behind the camera")]
    ScrewTooNear = 3,
    /// The task Jacobian is singular and damping is off.
    #[error("task Jacobian singular without damping")]
    SingularTask = 4,
    /// The trajectory generator rejected its input.
    #[error("trajectory generator rejected its input")]
    OtgInvalidInput = 5,
    /// The trajectory generator failed to calculate.
    #[error("trajectory generator failed")]
    OtgCalculation = 6,
}

impl From<OtgError> for StepError {
    fn from(e: OtgError) -> Self {
        match e {
            OtgError::InvalidInput => StepError::OtgInvalidInput,
            OtgError::Calculation => StepError::OtgCalculation,
        }
    }
}

/// The outcome of one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepStatus {
    /// Following a task; its error is above the convergence threshold.
    Moving,
    /// HA or SA error below `converged`.
    Converged,
    /// Tightening finished: retreated and done.
    TighteningDone,
    /// An interrupted tightening has retreated; the screw was not tightened.
    Retreated,
    /// Halting: still braking.
    Stopping,
    /// Halting: at standstill.
    Standstill,
    /// The task failed this tick; the output carries a stop tick. The caller decides to latch.
    Fault(StepError),
}

/// The joint controller: the paper's laws plus the OTG, stepped once per tick.
#[derive(Debug)]
pub struct Controller {
    params: ControllerParams,
    otg: Otg,
    tightening: Option<Tightening>,
}

impl Controller {
    /// A controller at rest at the measured `q` [rad].
    pub fn new(params: ControllerParams, q: &JointVector) -> Self {
        let otg = Otg::new(&params.robot.limits, params.period, q);
        Self {
            params,
            otg,
            tightening: None,
        }
    }

    /// The parameters in use.
    pub fn params(&self) -> &ControllerParams {
        &self.params
    }

    /// Restarts the OTG from the measured state (start-up, and before a fault stop).
    pub fn resync(&mut self, measured: &JointState) {
        self.otg.reset(measured);
    }

    /// One control tick.
    pub fn step(&mut self, input: &StepInput, out: &mut StepOutput) -> StepStatus {
        if !input.q.iter().all(|v| v.is_finite()) {
            return self.stop(out, Some(StepError::InvalidInput));
        }
        let frames = link_frames(&input.q);
        self.follow_tightening(&input.command, &frames, out);
        let task = match self.task(&input.command, &frames) {
            Ok(Some(task)) => task,
            Ok(None) => return self.stop(out, None),
            Err(e) => return self.stop(out, Some(e)),
        };
        if let Err(e) = self.law(&input.q, &task, out) {
            return self.stop(out, Some(e));
        }
        if let Err(e) = self.otg.track_velocity(&out.law_velocity) {
            return self.stop(out, Some(e.into()));
        }
        out.command = self.otg.state();
        self.status(&input.command, out)
    }

    fn task(&self, command: &TaskCommand, frames: &LinkFrames) -> Result<Option<Task>, StepError> {
        let p = &self.params;
        let e_t_c = &p.robot.e_t_c;
        match command {
            TaskCommand::Halt => Ok(None),
            TaskCommand::HandApproach { b_x_h } if !p.hand.workspace.contains(b_x_h) => {
                Err(StepError::HandOutOfBounds)
            }
            TaskCommand::HandApproach { b_x_h } => Ok(Some(hand_approach_task(
                frames,
                b_x_h,
                &p.hand,
                &p.b_r_e_star,
                e_t_c,
            ))),
            TaskCommand::ScrewApproach { b_x_s } => {
                screw_approach_task(frames, b_x_s, &p.screw, &p.b_r_e_star, e_t_c)
                    .map(Some)
                    .map_err(|_| StepError::ScrewTooNear)
            }
            TaskCommand::Tighten | TaskCommand::Retreat => {
                Ok(self.tightening.map(|ct| pose_task(frames, &ct.target())))
            }
        }
    }

    /// Eq. 6 with eq. 28, then scaling to the velocity limits.
    fn law(&self, q: &JointVector, task: &Task, out: &mut StepOutput) -> Result<(), StepError> {
        let p = &self.params;
        let inverse =
            DampedInverse::new(&task.jacobian, &p.damping).map_err(|_| StepError::SingularTask)?;
        let grad_h = joint_limit_gradient(q, &p.robot.limits);
        let q_dot = joint_velocity(&inverse, &task.error, &grad_h, &p.gains);
        let v_max = p.robot.limits.v_max * p.velocity_fraction;
        // Bounded from the generator's own position, which is what gets commanded.
        let commanded = self.otg.state();
        let v_max = position_bounded_v_max(&commanded, &q_dot, &p.robot.limits, &v_max, p.period);
        (out.law_velocity, out.velocity_scale) = scale_to_velocity_limits(&q_dot, &v_max);
        out.damping = inverse.damping();
        out.task_error = task.error;
        out.error_norm = task.error.norm();
        Ok(())
    }

    /// Starts tightening at `E,sa` on the first Tighten tick and advances it after; turns it
    /// into its retreat on Retreat; keeps it through a halt (so a retreat after it knows where
    /// to go); forgets it on HA and SA.
    fn follow_tightening(
        &mut self,
        command: &TaskCommand,
        frames: &LinkFrames,
        out: &mut StepOutput,
    ) {
        let flange = frames.flange();
        let params = &self.params.tightening;
        let ct = match command {
            TaskCommand::Tighten => self
                .tightening
                .get_or_insert_with(|| Tightening::start(&flange, params)),
            TaskCommand::Retreat => {
                let ct = self
                    .tightening
                    .get_or_insert_with(|| Tightening::retreat_from(&flange, params));
                ct.abandon();
                ct
            }
            TaskCommand::Halt => {
                (out.tightening, out.progress) = (None, 0.0);
                return;
            }
            TaskCommand::HandApproach { .. } | TaskCommand::ScrewApproach { .. } => {
                self.tightening = None;
                (out.tightening, out.progress) = (None, 0.0);
                return;
            }
        };
        ct.advance(&flange);
        (out.tightening, out.progress) = (Some(ct.phase()), ct.progress(&flange));
    }

    fn status(&self, command: &TaskCommand, out: &StepOutput) -> StepStatus {
        match command {
            TaskCommand::Tighten | TaskCommand::Retreat
                if out.tightening == Some(TighteningPhase::Done) =>
            {
                match self.tightening.is_some_and(|ct| ct.dwelt()) {
                    true => StepStatus::TighteningDone,
                    false => StepStatus::Retreated,
                }
            }
            TaskCommand::Tighten | TaskCommand::Retreat => StepStatus::Moving,
            _ if out.error_norm < self.params.converged => StepStatus::Converged,
            _ => StepStatus::Moving,
        }
    }

    /// A tick of the jerk-limited stop; reports `error` as a fault if given.
    fn stop(&mut self, out: &mut StepOutput, error: Option<StepError>) -> StepStatus {
        out.law_velocity = JointVector::zeros();
        (
            out.velocity_scale,
            out.damping,
            out.task_error,
            out.error_norm,
        ) = (1.0, 0.0, Vector6::zeros(), 0.0);
        let braking = self.otg.stop();
        out.command = self.otg.state();
        match (error, braking) {
            (Some(e), _) => StepStatus::Fault(e),
            (None, Err(e)) => StepStatus::Fault(e.into()),
            (None, Ok(OtgStatus::Finished)) => StepStatus::Standstill,
            (None, Ok(OtgStatus::Working)) => StepStatus::Stopping,
        }
    }
}
