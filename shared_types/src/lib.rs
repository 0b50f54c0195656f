//! The wire contract of robotcell.
//!
//! Everything two processes must agree on lives here: the sample payloads and their common
//! header ([`samples`]), the stream table ([`streams`]), payload validation ([`validate`]),
//! the typed cell configuration ([`config`]), scenario files ([`scenario`]) and the KUKA LWR IV model ([`robot`]).
//! This crate depends on nothing of ours.
#![warn(missing_docs)]

pub mod config;
pub mod robot;
pub mod samples;
pub mod scenario;
pub mod streams;
pub mod validate;
