//! The null-space term of eq. 6 with the joint-limit cost of eq. 28, and bounded joint
//! velocities at the stretched-arm singularity.

use crate::common::*;
use cell_controller::damped::{DampedInverse, DampingParams};
use cell_controller::joint_limit_cost::{joint_limit_cost, joint_limit_gradient};
use cell_controller::law::{joint_velocity, null_space_term, Gains};
use cell_controller::task::pose_task;
use cell_controller::{
    Controller, ControllerParams, StepInput, StepOutput, StepStatus, TaskCommand,
};
use nalgebra::{Vector3, Vector6};
use proptest::prelude::*;
use shared_types::robot::{link_frames, JointVector, Lwr4};

proptest! {
    /// ||J (I - J^+ J) grad H|| ~ 0: with sigma_min > 0.1, cond(J J^T) < 1e4 and the rounding of
    /// the projection stays near 1e4 eps ||J|| ||grad H|| ~ 1e-12, far under 1e-9.
    #[test]
    fn null_space_term_does_not_move_the_task(q in joint_vector()) {
        prop_assume!(sigma_min(&q) > 0.1);
        let limits = Lwr4::default().limits;
        let t = pose_task(&link_frames(&q), &link_frames(&q).flange());
        let inverse = DampedInverse::new(&t.jacobian, &DampingParams::none()).unwrap();
        let grad_h = joint_limit_gradient(&q, &limits);
        let leak = (t.jacobian * null_space_term(&inverse, &grad_h)).norm();
        prop_assert!(leak < 1e-9, "{}", leak);
    }

    /// On a converged task q_dot = -l2 P grad H and dH/dt = -l2 ||P grad H||^2 <= 0 (P an
    /// orthogonal projector). Per step of dt, H may rise only by the second-order term
    /// 1/2 dq^T diag(1/range^2) dq, and the task stays converged.
    #[test]
    fn joint_limit_cost_never_increases_once_converged(q0 in joint_vector()) {
        prop_assume!(sigma_min(&q0) > 0.1);
        let limits = Lwr4::default().limits;
        let desired = link_frames(&q0).flange();
        let gains = Gains { task: 1.0, joint_limits: 2.0 };
        let (dt, mut q, h0) = (1e-3, q0, joint_limit_cost(&q0, &limits));
        let curvature = limits.range().map(|r| 1.0 / (r * r)).max();
        let mut max_step: f64 = 0.0;
        for _ in 0..1000 {
            let t = pose_task(&link_frames(&q), &desired);
            // Undamped: with damping, I - J# J leaks into the task at first order (NOTES.md section 3).
            let inverse = DampedInverse::new(&t.jacobian, &DampingParams::none()).unwrap();
            let dq = joint_velocity(&inverse, &t.error, &joint_limit_gradient(&q, &limits), &gains) * dt;
            let h = joint_limit_cost(&q, &limits);
            q += dq;
            max_step = max_step.max(dq.norm());
            prop_assert!(joint_limit_cost(&q, &limits) <= h + 0.5 * curvature * dq.norm_squared() + 1e-15);
        }
        // The null-space motion leaves a second-order drift 1/2 M ||dq||^2 per step, which the task
        // gain removes at rate l1 dt: the error settles below 1/2 M max||dq||^2 / (l1 dt), with
        // M = 7 (1.2 m reach + 1 rad) bounding the second derivative of e (||dq||_1^2 <= 7 ||dq||^2).
        let drift = 0.5 * 7.0 * 2.2 * max_step * max_step / (gains.task * dt);
        let error = pose_task(&link_frames(&q), &desired).error.norm();
        prop_assert!(error <= drift, "{} > {}", error, drift);
        prop_assert!(joint_limit_cost(&q, &limits) <= h0);
    }

    /// At q4 = 0 the arm is stretched and J loses rank: damping must be at its maximum, the damped
    /// inverse bounded by max over sigma of sigma / (sigma^2 + lambda^2) (see `damped_gain_bound`),
    /// and the controller's commands inside the velocity limits.
    #[test]
    fn joint_velocity_stays_bounded_when_stretched(mut q in joint_vector(), offset in proptest::array::uniform3(-0.4..0.4f64), rot in proptest::array::uniform3(-0.5..0.5f64)) {
        q[3] = 0.0;
        let mut params = ControllerParams::default();
        params.hand.workspace.min = Vector3::repeat(-2.0);
        params.hand.workspace.max = Vector3::repeat(2.0);
        let flange = link_frames(&q).flange();
        let goal = flange * nalgebra::Translation3::from(Vector3::from(offset)) * cell_controller::se3::rotation_from_theta_u(&Vector3::from(rot));
        let t = pose_task(&link_frames(&q), &goal);
        let inverse = DampedInverse::new(&t.jacobian, &params.damping).unwrap();
        let lambda2 = params.damping.lambda_max.powi(2);
        prop_assert!(inverse.damping() > 0.99 * lambda2, "damping {} at a singularity", inverse.damping());
        let bound = damped_gain_bound(&params.damping);
        for k in 0..6 {
            prop_assert!(inverse.apply(&basis6(k)).norm() <= bound * (1.0 + 1e-9));
        }
        let mut controller = Controller::new(params, &q);
        let b_x_h = goal.translation.vector;
        let mut out = StepOutput::default();
        for _ in 0..50 {
            let status = controller.step(&StepInput { q, command: TaskCommand::HandApproach { b_x_h } }, &mut out);
            prop_assert!(!matches!(status, StepStatus::Fault(_)), "{:?}", status);
            let v_max = params.robot.limits.v_max;
            prop_assert!(out.law_velocity.iter().zip(v_max.iter()).all(|(v, l)| v.abs() <= l * params.velocity_fraction * (1.0 + 1e-12)));
            prop_assert!(out.command.q_dot.iter().zip(v_max.iter()).all(|(v, l)| v.abs() <= *l));
        }
    }
}

/// `sup ||J#||` over Jacobians whose smallest singular value is s in [0, eps): the gain
/// `sigma / (sigma^2 + lambda(s)^2)` over sigma >= s is at most `min(1/(2 lambda), 1/s)`.
fn damped_gain_bound(p: &DampingParams) -> f64 {
    (0..=10_000)
        .map(|i| {
            let s = p.epsilon * i as f64 / 10_000.0;
            let lambda = p.damping(s).sqrt();
            let by_damping = if lambda > 0.0 {
                0.5 / lambda
            } else {
                f64::INFINITY
            };
            by_damping.min(1.0 / s)
        })
        .fold(0.0, f64::max)
        * (1.0 + 1e-3)
}

#[test]
fn halting_reaches_standstill_and_holds() {
    let q = JointVector::from([0.1, 0.7, -0.1, -1.3, 0.1, 0.9, 0.2]);
    let mut controller = Controller::new(ControllerParams::default(), &q);
    controller.resync(&cell_controller::JointState {
        q,
        q_dot: JointVector::repeat(0.3),
        q_ddot: JointVector::zeros(),
    });
    let mut out = StepOutput::default();
    let halt = StepInput {
        q,
        command: TaskCommand::Halt,
    };
    let ticks = (0..2000)
        .take_while(|_| controller.step(&halt, &mut out) == StepStatus::Stopping)
        .count();
    // v/a + a/j = 0.3/5 + 5/50 = 0.16 s at 1 ms.
    assert!(ticks <= 161, "{ticks} ticks");
    assert_eq!(controller.step(&halt, &mut out), StepStatus::Standstill);
    assert_eq!(out.command.q_dot, JointVector::zeros());
    assert_eq!(out.task_error, Vector6::zeros());
}
