//! The controller's integration tests, one test binary with a module per subject (one build
//! and link instead of eight; nextest still runs each test in its own process).
//!
//! The allocator counts allocations inside `assert_no_alloc` sections only (the two no-alloc
//! tests); every other test allocates freely.

#[global_allocator]
static ALLOCATOR: assert_no_alloc::AllocDisabler = assert_no_alloc::AllocDisabler;

mod common;
mod isolation;

mod convergence;
mod examples_and_bench;
mod frozen_inputs;
mod interaction_matrix;
mod no_alloc;
mod otg;
mod redundancy;
mod rt_loop_no_alloc;
