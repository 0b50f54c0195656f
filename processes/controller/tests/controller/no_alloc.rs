//! 10,000 controller steps under `assert_no_alloc`, cycling through every mode (HA, SA, CT, halt)
//! in closed loop (measured q = last command). Debug builds only: the crate's default
//! `disable_release` feature turns the check off in release.

use assert_no_alloc::{assert_no_alloc, reset_violation_count, violation_count};
use cell_controller::bench::bench_scene;
use cell_controller::{
    Controller, ControllerParams, StepInput, StepOutput, StepStatus, TaskCommand,
};

#[test]
fn ten_thousand_steps_do_not_allocate() {
    let (mut q, hand, screw) = bench_scene();
    let mut controller = Controller::new(ControllerParams::default(), &q);
    let mut out = StepOutput::default();
    let mut statuses = [0usize; 4];
    // The detector works in this build (an allocation and its free each count).
    reset_violation_count();
    assert_no_alloc(|| drop(std::hint::black_box(Vec::<u8>::with_capacity(8))));
    assert!(violation_count() > 0, "assert_no_alloc is not active");
    reset_violation_count();
    assert_no_alloc(|| {
        for k in 0..10_000 {
            let command = [hand, screw, TaskCommand::Tighten, TaskCommand::Halt][(k / 2500) % 4];
            let status = controller.step(&StepInput { q, command }, &mut out);
            q = out.command.q;
            statuses[(k / 2500) % 4] += !matches!(status, StepStatus::Fault(_)) as usize;
        }
    });
    assert_eq!(violation_count(), 0, "allocations inside the control loop");
    assert_eq!(statuses, [2500; 4], "every mode ran without a fault");
}
