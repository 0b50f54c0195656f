//! Keeps the tutorial's loop and the bench entry point from rotting.

use cell_controller::bench::{bench_scene, run};
use cell_controller::{Controller, ControllerParams, StepInput, StepOutput, StepStatus};

#[test]
fn step_loop_converges_on_the_hand() {
    let (mut q, hand, _) = bench_scene();
    let params = ControllerParams::default();
    let mut controller = Controller::new(params, &q);
    let mut out = StepOutput::default();
    let mut norms = Vec::new();
    let converged = (0..20_000).any(|_| {
        let status = controller.step(&StepInput { q, command: hand }, &mut out);
        q = out.command.q;
        norms.push(out.error_norm);
        status == StepStatus::Converged
    });
    assert!(converged, "not converged, last ||e|| = {:?}", norms.last());
    // After the OTG transient the error decays: compare 1 s apart.
    assert!(norms[norms.len() - 1] < params.converged && norms[1000] < norms[0]);
}

#[test]
fn bench_run_reports_positive_times() {
    let r = run(150);
    println!("{r:?}");
    for ns in [
        r.fk_jacobian_ns,
        r.ha_step_ns,
        r.sa_step_ns,
        r.otg_update_ns,
    ] {
        assert!(ns.is_finite() && ns > 0.0, "{r:?}");
    }
}

/// The paper's sequence through the step API with the OTG in the loop: SA converges on the
/// screw, then CT approaches, dwells, retreats and reports done with progress 1.
#[test]
fn screw_approach_then_tightening_completes() {
    use cell_controller::TaskCommand;
    let (mut q, _, screw) = bench_scene();
    let mut controller = Controller::new(ControllerParams::default(), &q);
    let mut out = StepOutput::default();
    let mut run =
        |command: TaskCommand, until: StepStatus, q: &mut shared_types::robot::JointVector| {
            let mut progress = Vec::new();
            let reached = (0..30_000).any(|_| {
                let status = controller.step(&StepInput { q: *q, command }, &mut out);
                assert!(!matches!(status, StepStatus::Fault(_)), "{status:?}");
                *q = out.command.q;
                progress.push(out.progress);
                status == until
            });
            assert!(reached, "{command:?} never reached {until:?}");
            progress
        };
    run(screw, StepStatus::Converged, &mut q);
    let progress = run(TaskCommand::Tighten, StepStatus::TighteningDone, &mut q);
    assert_eq!(progress.last(), Some(&1.0));
    assert!(
        progress.windows(2).all(|w| w[1] >= w[0] - 1e-3),
        "progress goes back"
    );
}
