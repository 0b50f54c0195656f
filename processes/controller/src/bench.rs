//! Timing of the control path for `cell bench control`: medians over batches.
//!
//! The only module of the crate that reads a clock, because it is a benchmark.

use crate::controller::{Controller, StepInput, StepOutput, TaskCommand};
use crate::otg::Otg;
use crate::params::ControllerParams;
use nalgebra::Vector3;
use shared_types::robot::{jacobian_at, link_frames, JointVector};
use std::hint::black_box;
use std::time::Instant;

/// Median cost of each stage [ns per call].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlBenchReport {
    /// Forward kinematics of all links plus the 6x7 camera-point Jacobian.
    pub fk_jacobian_ns: f64,
    /// One HA controller step (FK, task, damped inverse, null space, scaling, OTG).
    pub ha_step_ns: f64,
    /// One SA controller step (FK, 2 1/2 D task, damped inverse, null space, scaling, OTG).
    pub sa_step_ns: f64,
    /// One OTG velocity update with a new target (a recalculation every call).
    pub otg_update_ns: f64,
}

const BATCHES: usize = 15;

/// A pose facing the flank (where hand approaching from the home pose of `step_loop` converges),
/// a hand 0.14 m off on the flank, and a screw 0.35 m in front of the camera at that pose.
pub fn bench_scene() -> (JointVector, TaskCommand, TaskCommand) {
    let q = JointVector::from([1.0885, 0.6841, 0.9259, -1.8691, 0.3399, -0.9470, -0.7553]);
    let camera = ControllerParams::default().robot.camera_pose(&q);
    let b_x_s = camera
        .transform_point(&Vector3::new(0.03, -0.02, 0.35).into())
        .coords;
    let hand = TaskCommand::HandApproach {
        b_x_h: Vector3::new(0.2, -0.9, 0.35),
    };
    (q, hand, TaskCommand::ScrewApproach { b_x_s })
}

/// Runs each stage `iterations` times in `BATCHES` batches and reports the batch medians.
pub fn run(iterations: usize) -> ControlBenchReport {
    let per_batch = (iterations / BATCHES).max(1);
    let (q, hand, screw) = bench_scene();
    ControlBenchReport {
        fk_jacobian_ns: median_ns(per_batch, |_| {
            let frames = link_frames(black_box(&q));
            black_box(jacobian_at(&frames, &Vector3::new(0.06, 0.0, 0.02)));
        }),
        ha_step_ns: closed_loop_ns(per_batch, &q, hand),
        sa_step_ns: closed_loop_ns(per_batch, &q, screw),
        otg_update_ns: otg_ns(per_batch, &q),
    }
}

/// Steps a controller whose measured q is its own last command (perfect tracking).
fn closed_loop_ns(per_batch: usize, q0: &JointVector, command: TaskCommand) -> f64 {
    let mut controller = Controller::new(ControllerParams::default(), q0);
    let mut out = StepOutput::default();
    let mut q = *q0;
    median_ns(per_batch, |i| {
        if i == 0 {
            controller = Controller::new(ControllerParams::default(), q0);
            q = *q0;
        }
        black_box(controller.step(&StepInput { q, command }, &mut out));
        q = out.command.q;
    })
}

fn otg_ns(per_batch: usize, q0: &JointVector) -> f64 {
    let params = ControllerParams::default();
    let mut otg = Otg::new(&params.robot.limits, params.period, q0);
    median_ns(per_batch, |i| {
        let phase = (i % 64) as f64 / 64.0;
        let target = JointVector::from_fn(|j, _| 0.3 * (phase + j as f64).sin());
        black_box(otg.track_velocity(&target).ok());
    })
}

/// Median over batches of the mean time per call; `f` gets the index within the batch.
fn median_ns(per_batch: usize, mut f: impl FnMut(usize)) -> f64 {
    let mut batches = [0.0; BATCHES];
    for batch in batches.iter_mut() {
        let start = Instant::now();
        for i in 0..per_batch {
            f(i);
        }
        *batch = start.elapsed().as_nanos() as f64 / per_batch as f64;
    }
    batches.sort_by(f64::total_cmp);
    batches[BATCHES / 2]
}
