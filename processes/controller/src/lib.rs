//! cell-controller: the paper's control laws and the 1 kHz joint controller.
//!
//! Cherubini et al., IROS 2013: one task-Jacobian law (eq. 6) for hand approaching (eqs. 9-15),
//! screw approaching by 2 1/2 D visual servoing (eqs. 16-23) and collaborative tightening
//! (eqs. 24-27), with joint-limit avoidance in the null space (eq. 28) and halting (eq. 8).
//! [`Controller::step`] runs one tick: task -> damped inverse -> null space -> velocity scaling
//! -> jerk-limited OTG. Conventions: DESIGN.md section 3 and NOTES.md section 3.
//!
//! ```
//! use cell_controller::{Controller, ControllerParams, StepInput, StepOutput, StepStatus, TaskCommand};
//! use nalgebra::Vector3;
//! use shared_types::robot::JointVector;
//!
//! let q = JointVector::from([0.0, 0.6, 0.0, -1.2, 0.0, 0.8, 0.0]);
//! let mut controller = Controller::new(ControllerParams::default(), &q);
//! let command = TaskCommand::HandApproach { b_x_h: Vector3::new(0.0, -0.9, 0.5) };
//! let mut out = StepOutput::default();
//! let status = controller.step(&StepInput { q, command }, &mut out);
//! assert_eq!(status, StepStatus::Moving);
//! assert!(out.command.q_dot.norm() > 0.0);
//! ```
#![warn(missing_docs)]

pub mod bench;
pub mod cell;
pub mod controller;
pub mod damped;
pub mod hand_approach;
pub mod joint_limit_cost;
pub mod law;
pub mod otg;
pub mod params;
pub mod rt_loop;
pub mod screw_approach;
pub mod se3;
pub mod target;
pub mod task;
pub mod tightening;
pub mod velocity_limits;

pub use controller::{Controller, StepError, StepInput, StepOutput, StepStatus, TaskCommand};
pub use damped::{DampedInverse, DampingParams, TaskJacobian};
pub use law::Gains;
pub use otg::{JointState, Otg, OtgError, OtgStatus};
pub use params::ControllerParams;
