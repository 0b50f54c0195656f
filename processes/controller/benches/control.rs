//! Criterion benches of the control path: FK + Jacobian, HA step, SA step, OTG update.

use cell_controller::bench::bench_scene;
use cell_controller::otg::Otg;
use cell_controller::{Controller, ControllerParams, StepInput, StepOutput, TaskCommand};
use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Vector3;
use shared_types::robot::{jacobian_at, link_frames, JointVector};
use std::hint::black_box;

fn fk_jacobian(c: &mut Criterion) {
    let (q, _, _) = bench_scene();
    c.bench_function("fk_jacobian", |b| {
        b.iter(|| jacobian_at(&link_frames(black_box(&q)), &Vector3::new(0.06, 0.0, 0.02)))
    });
}

fn step(c: &mut Criterion, name: &str, command: TaskCommand) {
    let (q0, _, _) = bench_scene();
    let mut controller = Controller::new(ControllerParams::default(), &q0);
    let mut out = StepOutput::default();
    let mut q = q0;
    c.bench_function(name, |b| {
        b.iter(|| {
            black_box(controller.step(&StepInput { q, command }, &mut out));
            q = out.command.q;
        })
    });
}

fn steps(c: &mut Criterion) {
    let (_, hand, screw) = bench_scene();
    step(c, "ha_step", hand);
    step(c, "sa_step", screw);
}

fn otg_update(c: &mut Criterion) {
    let (q, _, _) = bench_scene();
    let params = ControllerParams::default();
    let mut otg = Otg::new(&params.robot.limits, params.period, &q);
    let mut k = 0usize;
    c.bench_function("otg_update", |b| {
        b.iter(|| {
            k += 1;
            let phase = (k % 64) as f64 / 64.0;
            let target = JointVector::from_fn(|j, _| 0.3 * (phase + j as f64).sin());
            black_box(otg.track_velocity(&target).ok())
        })
    });
}

criterion_group!(benches, fk_jacobian, steps, otg_update);
criterion_main!(benches);
