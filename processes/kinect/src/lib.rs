//! cell-kinect: kinect/skeleton at 30 Hz from the sim source or a UDP skeleton bridge
//! (DESIGN sections 1 and 5; paper section IV-A).
//!
//! - [`body`]: a plausible 15-joint operator around a hand point;
//! - [`sim`]: [`SkeletonSim`], the sim Kinect (noise, latency, dropouts, wrong tracks, and
//!   glitches on purpose);
//! - [`udp`]: strict parsing of the bridge's JSON datagrams.
//!
//! ```
//! use cell_kinect::sim::{HandTruth, KinectSimSetup, SimFrame, SkeletonSim};
//! use shared_types::config::PoseConfig;
//! use shared_types::samples::{KinectSkeleton, SkeletonJoint};
//!
//! let setup = KinectSimSetup {
//!     seed: 1, sigma_m: 0.015, latency_ns: 0, dropout: 0.0, wrong_track: 0.0,
//!     kinect_in_base: PoseConfig { translation: [0.0, -2.0, 1.2],
//!         rotation: [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]] },
//!     glitch: None,
//! };
//! let mut sim = SkeletonSim::new(setup)?;
//! sim.push_truth(HandTruth { time_ns: 0, hand: [0.0, -0.65, 0.5], present: true });
//! let mut out: KinectSkeleton = bytemuck::Zeroable::zeroed();
//! assert_eq!(sim.step(33_000_000, &mut out), SimFrame::Publish);
//! assert!((out.joints[SkeletonJoint::RightHand as usize][2] - 1.35).abs() < 0.1); // depth in K
//! # Ok::<(), shared_types::config::ConfigError>(())
//! ```
#![warn(missing_docs)]

pub mod body;
pub mod cli;
pub mod sim;
pub mod udp;

pub use sim::{KinectSimSetup, SkeletonSim};

pub use cell_runtime::rate_limit::RateLimit;
