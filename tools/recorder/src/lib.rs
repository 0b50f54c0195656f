//! `cell_recorder`: record every stream of the cell into MCAP, draw the paper's Fig. 3 from a
//! recording, and replay recordings into a cell.
//!
//! - [`tap`]: `cell tap`, a nice-10 process subscribing to every stream of
//!   `shared_types::streams::STREAMS` through one generic [`channels::Channel`] per payload;
//! - [`layout`]: the field layout of every payload, written into each raw channel's schema;
//! - [`recorder`]: the MCAP writer (raw channels, Foxglove channels, flushes, closing counts);
//! - [`foxglove`]: the Foxglove well-known JSON messages derived from the samples;
//! - [`read`]: a checked streaming reader for the raw channels;
//! - [`plot`]: `cell plot`, Fig. 3 (task error, joint velocities, HA/SA/CT bands);
//! - [`marks`]: fault halts, re-arms and touches on a time axis, for Fig. 3 and timelines;
//! - [`replay`]: `cell replay`, original timing through the stream table's publishers;
//! - [`bench`]: `cell bench tap`, the 1 kHz loop's wake-up p99 with the tap off and on.
//!
//! ```
//! use cell_recorder::layout;
//! let v = layout::ROBOT_STATE.to_json();
//! assert_eq!(v["type_name"], "robotcell.RobotState.v2");
//! assert_eq!(v["fields"][1]["name"], "q");
//! assert_eq!(v["fields"][1]["offset"], 32);
//! ```
#![warn(missing_docs)]

pub mod bench;
pub mod blackbox;
pub mod channels;
pub mod foxglove;
pub mod jpeg;
pub mod layout;
pub mod marks;
pub mod plot;
pub mod read;
pub mod recorder;
pub mod replay;
pub mod tap;

pub use bench::BenchTapArgs;
pub use plot::{plot_figure3, PlotArgs};
pub use replay::ReplayArgs;
pub use tap::TapArgs;
