//! With an exact model, eq. 6 gives e_dot = -lambda_1 e (eq. 7). Applying q_dot for dt (no OTG,
//! damping inactive: a path on which it becomes active is discarded) must give e_{k+1} = (1 - lambda_1 dt) e_k up to the second-order Taylor
//! remainder R_k = O(||dq||^2) of e along the step, and a monotone decrease.
//!
//! Tolerance: with dq = -lambda_1 dt J^+ e, ||R_k|| <= 1/2 M (lambda_1 dt)^2 ||J^+||^2 ||e||^2,
//! M bounding the second derivative of e in q. So ||R_k|| / (lambda_1 dt ||e_k||) is of order
//! lambda_1 dt M ||J^+||^2 ||e|| / 2: with lambda_1 dt = 1e-3, starts within 0.1 rad per joint
//! (||e|| < 0.2), sigma_min(J) > 0.1 and M of the order of the 1.2 m reach (pose) or 1/Z^2
//! (features, Z >= 0.3 m), it stays below 1e-3 of the step: that is the per-step check.

use crate::common::*;
use cell_controller::damped::{DampedInverse, DampingParams};
use cell_controller::joint_limit_cost::joint_limit_gradient;
use cell_controller::law::{joint_velocity, Gains};
use cell_controller::screw_approach::{desired_features, screw_approach_task, ScrewApproachParams};
use cell_controller::task::{pose_task, Task};
use proptest::prelude::*;
use shared_types::robot::{link_frames, JointVector, Lwr4};

const DT: f64 = 1e-3;
const STEPS: usize = 300;
const GAINS: Gains = Gains {
    task: 1.0,
    joint_limits: 0.5,
};

/// Integrates eq. 6 with the default variable damping, discarding the case if it becomes
/// active, and checks the contraction of every step. Returns the error norms.
fn run(mut q: JointVector, task: impl Fn(&JointVector) -> Task) -> Result<Vec<f64>, TestCaseError> {
    let limits = Lwr4::default().limits;
    let mut norms = Vec::with_capacity(STEPS);
    let mut t = task(&q);
    for k in 0..STEPS {
        let inverse = DampedInverse::new(&t.jacobian, &DampingParams::default()).unwrap();
        // Eq. 7 holds while damping is inactive. A start and a goal clear of singularities
        // can still have a path that comes within epsilon of one; such a case is outside the
        // property and is discarded, not passed.
        prop_assume!(
            inverse.damping() == 0.0,
            "the path came within epsilon of a singularity at step {}",
            k
        );
        q += joint_velocity(
            &inverse,
            &t.error,
            &joint_limit_gradient(&q, &limits),
            &GAINS,
        ) * DT;
        let next = task(&q);
        let predicted = t.error * (1.0 - GAINS.task * DT);
        let step = GAINS.task * DT * t.error.norm();
        prop_assert!(
            (next.error - predicted).norm() <= 1e-3 * step,
            "step {}: {} off {}",
            k,
            (next.error - predicted).norm(),
            step
        );
        prop_assert!(
            next.error.norm() < t.error.norm(),
            "not monotone at step {}",
            k
        );
        norms.push(next.error.norm());
        t = next;
    }
    Ok(norms)
}

fn start_and_goal() -> impl Strategy<Value = (JointVector, JointVector)> {
    (joint_vector(), proptest::array::uniform7(-0.1..0.1f64))
        .prop_map(|(q, d)| (q, q + JointVector::from(d)))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn pose_task_error_decays_exponentially((q0, goal) in start_and_goal()) {
        prop_assume!(sigma_min(&q0) > 0.1 && sigma_min(&goal) > 0.1);
        let desired = link_frames(&goal).flange();
        let norms = run(q0, |q| pose_task(&link_frames(q), &desired))?;
        let expected = pose_task(&link_frames(&q0), &desired).error.norm() * (1.0 - DT).powi(STEPS as i32);
        prop_assert!((norms[STEPS - 1] - expected).abs() < 1e-3 * expected);
    }

    #[test]
    fn screw_task_error_decays_exponentially((q0, goal) in start_and_goal(), mount in camera_mount()) {
        prop_assume!(sigma_min(&q0) > 0.1 && sigma_min(&goal) > 0.1);
        let robot = robot_with_camera(mount);
        let params = ScrewApproachParams { e_z_s_star: 0.4, ..Default::default() };
        // The screw where the camera at the goal sees it at s*; the goal's rotation as B_R_E*.
        let s_star = desired_features(params.e_z_s_star, &robot.e_t_c);
        let c_x_s = nalgebra::Vector3::new(s_star[0], s_star[1], 1.0) * s_star[2].exp();
        let b_x_s = robot.camera_pose(&goal).transform_point(&c_x_s.into()).coords;
        let b_r_e_star = robot.flange_pose(&goal).rotation;
        let task = |q: &JointVector| screw_approach_task(&link_frames(q), &b_x_s, &params, &b_r_e_star, &robot.e_t_c).unwrap();
        prop_assert!(task(&goal).error.norm() < 1e-12);
        run(q0, task)?;
    }
}
