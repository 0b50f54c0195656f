//! The sim renderer's frame time (budget: at most 10 ms per frame in release).
use cell_camera::scene::{flank_facing_flange, reference_scenario, truth_from_scenario};
use cell_camera::tools::bench_render;
use cell_camera::{RenderSetup, SimRenderer};
use criterion::{criterion_group, criterion_main, Criterion};
use shared_types::config::PoseConfig;
use shared_types::samples::IMAGE_BYTES;

fn render(c: &mut Criterion) {
    let s = reference_scenario();
    let tool = PoseConfig {
        translation: [0.0, 0.0, 0.12],
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    };
    let mut r = SimRenderer::new(RenderSetup::from_scenario(&s, &tool)).unwrap();
    let truth = truth_from_scenario(&s, &[0, 2, 4]).unwrap();
    let flange = flank_facing_flange([0.0, -0.35, 0.5]);
    let mut px: Box<[u8; IMAGE_BYTES]> = vec![0u8; IMAGE_BYTES]
        .into_boxed_slice()
        .try_into()
        .unwrap();
    let mut t = 0u64;
    c.bench_function("render 1024x768 frame", |b| {
        b.iter(|| {
            t += 33_333_333;
            r.prepare_at_flange(&truth, &flange, t).unwrap();
            r.draw(&mut px);
        })
    });
    let b = bench_render(200, false);
    println!(
        "bench_render: p50 {:.2} ms, p99 {:.2} ms over {} frames",
        b.frame_ms_p50, b.frame_ms_p99, b.frames
    );
}

criterion_group!(benches, render);
criterion_main!(benches);
