//! The controller tutorial: build an input, loop `step` until the task converges, print ||e||.
//!
//! Perfect tracking stands in for the robot: the next measured q is the last commanded one.

use cell_controller::{
    Controller, ControllerParams, StepInput, StepOutput, StepStatus, TaskCommand,
};
use nalgebra::Vector3;
use shared_types::robot::JointVector;

fn main() {
    let mut q = JointVector::from([0.1, 0.7, -0.1, -1.3, 0.1, 0.9, 0.2]);
    let mut controller = Controller::new(ControllerParams::default(), &q);
    let command = TaskCommand::HandApproach {
        b_x_h: Vector3::new(0.1, -0.9, 0.45),
    };
    let mut out = StepOutput::default();

    for tick in 0..20_000 {
        let status = controller.step(&StepInput { q, command }, &mut out);
        if tick % 100 == 0 || status != StepStatus::Moving {
            println!(
                "{:6.3} s | ||e|| = {:.6} | {:?}",
                tick as f64 * 1e-3,
                out.error_norm,
                status
            );
        }
        match status {
            StepStatus::Moving => q = out.command.q,
            StepStatus::Converged => break,
            other => panic!("unexpected status {other:?}"),
        }
    }
}
