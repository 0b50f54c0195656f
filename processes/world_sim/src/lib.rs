//! cell-world-sim: the robot stand-in, the operator, the flank and its screws, and the contacts
//! between tool, flank and screws (DESIGN section 5, the simulated cell of Cherubini et al.,
//! IROS 2013).
//!
//! - [`robot`]: a position-controlled LWR IV behind FRI at 1 kHz, with limit enforcement and a
//!   command watchdog that stops the arm by itself;
//! - [`operator`]: the hand on minimum-jerk paths to each hole, and the screw insertions;
//! - [`contact`]: touches (14 mm face on the 4 mm screw tip, axes within 5 mm) and collisions;
//! - [`world`]: all of them in one step call, filling robot/state and world/truth.
//!
//! Nothing here opens a port, reads a clock or touches a file: `main.rs` does, and passes the
//! time in.
//!
//! ```
//! use cell_world_sim::robot::{JointCommand, RobotSim, RobotSimParams};
//! use shared_types::robot::JointVector;
//! use shared_types::samples::robot_status;
//!
//! let q0 = JointVector::from([0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0]);
//! let mut arm = RobotSim::new(RobotSimParams::lwr4(40_000_000), &q0);
//! let c = JointCommand { sequence: 0, publish_time_ns: 1_000_000, source_time_ns: 1_000_000, q: q0,
//!     q_dot: JointVector::zeros(), q_ddot: JointVector::zeros() };
//! arm.tick(1_000_000, Some(&c));
//! assert_eq!(arm.status(), 0);
//! // No new command for longer than the 40 ms budget: the watchdog takes over.
//! arm.tick(100_000_000, Some(&c));
//! assert_ne!(arm.status() & robot_status::LINK_LOST, 0);
//! ```
#![warn(missing_docs)]

pub mod contact;
pub mod operator;
pub mod robot;
pub mod world;

pub use world::{WorldBuildError, WorldEvents, WorldSim};
