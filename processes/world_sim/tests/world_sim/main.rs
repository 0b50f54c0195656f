//! world_sim's integration tests, one test binary with a module per subject: the world's
//! physics and sensors (`world`), and the shipped scenarios (`scenarios`).

mod common;

mod scenarios;
mod world;
