//! Inverse kinematics of the LWR IV by damped least squares on the geometric Jacobian, with
//! the joint-limit gradient of eq. 28 in the null space: the joint positions that put a
//! reference point's frame (the flange, the tool tip) at a pose, as far from the limits as the
//! redundancy allows. For start poses of scenarios and their checks; the controller never
//! solves IK (it servoes with the Jacobian directly, eqs. 13 and 22).

use super::{JointVector, Lwr4, Pose, ReferencePoint};
use nalgebra::{Matrix6, Vector3, Vector6};

/// How close a solution must come: position [m] and rotation [rad].
pub const IK_TOLERANCE: (f64, f64) = (1e-10, 1e-10);
/// Iterations before giving up.
const MAX_ITERATIONS: usize = 5000;
/// The longest joint step of one iteration [rad]: small steps keep the linearisation valid
/// far from the target.
const MAX_STEP_RAD: f64 = 0.05;

/// Why no joint positions were found.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("no joint positions within the limits reach the pose: {position_m:.4} m and {rotation_rad:.4} rad off after {iterations} iterations")]
pub struct IkError {
    /// Position error left [m].
    pub position_m: f64,
    /// Rotation error left [rad].
    pub rotation_rad: f64,
    /// Iterations run.
    pub iterations: usize,
}

impl Lwr4 {
    /// Joint positions reached from `seed` that put `point`'s frame at `target` (frame B),
    /// within the position limits. `point`'s frame is the tool's or the camera's own, or the
    /// flange's axes at the point.
    pub fn inverse_kinematics(
        &self,
        target: &Pose,
        point: ReferencePoint,
        seed: &JointVector,
    ) -> Result<JointVector, IkError> {
        let l = &self.limits;
        let clamp = |q: JointVector| q.zip_zip_map(&l.q_min, &l.q_max, |q, lo, hi| q.clamp(lo, hi));
        let mut q = clamp(*seed);
        let mut left = (f64::INFINITY, f64::INFINITY);
        for _ in 0..MAX_ITERATIONS {
            let e = pose_error(target, &self.point_pose(&q, point));
            left = (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm());
            if left.0 < IK_TOLERANCE.0 && left.1 < IK_TOLERANCE.1 {
                return Ok(q);
            }
            let j = self.jacobian(&q, point);
            let jjt = j * j.transpose() + Matrix6::identity() * 1e-12;
            let Some(inverse) = jjt.try_inverse().map(|m| j.transpose() * m) else {
                break;
            };
            // Eq. 28's gradient, pushed into the null space of the task.
            let grad = JointVector::from_fn(|i, _| {
                (q[i] - (l.q_min[i] + l.q_max[i]) / 2.0) / (l.q_max[i] - l.q_min[i]).powi(2)
            });
            let null = grad - inverse * (j * grad);
            let dq = inverse * (e * 0.2) - null * 0.1;
            q = clamp(q + dq * (MAX_STEP_RAD / dq.norm()).min(1.0));
        }
        Err(IkError {
            position_m: left.0,
            rotation_rad: left.1,
            iterations: MAX_ITERATIONS,
        })
    }

    /// The frame of `point` at `q`.
    fn point_pose(&self, q: &JointVector, point: ReferencePoint) -> Pose {
        match point {
            ReferencePoint::ToolTip => self.tool_pose(q),
            ReferencePoint::Camera => self.camera_pose(q),
            _ => {
                let mut pose = self.flange_pose(q);
                pose.translation.vector += pose.rotation * self.point_in_flange(point);
                pose
            }
        }
    }
}

/// The error (v, w) in base axes from `current` to `target`: the position difference and
/// 1/2 sum_i r_i x r*_i over the columns of the current and desired rotations.
fn pose_error(target: &Pose, current: &Pose) -> Vector6<f64> {
    let dp = target.translation.vector - current.translation.vector;
    let (r, rd) = (current.rotation.matrix(), target.rotation.matrix());
    let dr = (0..3).fold(Vector3::zeros(), |acc, i| {
        acc + r.column(i).cross(&rd.column(i)) * 0.5
    });
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Translation3};

    fn robot() -> Lwr4 {
        Lwr4 {
            e_t_tool: Pose::from_parts(Translation3::new(0.0, 0.0, 0.12), Default::default()),
            ..Lwr4::default()
        }
    }

    #[test]
    fn a_reachable_pose_is_reached_from_a_seed_nearby() {
        let robot = robot();
        let q_true = JointVector::from([0.37, -0.91, 1.22, -1.40, 0.24, 0.48, 0.63]);
        let target = robot.tool_pose(&q_true);
        let seed = q_true.map(|q| q + 0.2);
        let q = robot
            .inverse_kinematics(&target, ReferencePoint::ToolTip, &seed)
            .unwrap();
        let reached = robot.tool_pose(&q);
        assert!((reached.translation.vector - target.translation.vector).norm() < 1e-6);
        let turn = (reached.rotation * target.rotation.inverse()).angle();
        assert!(turn < 1e-6, "{turn}");
        let l = robot.limits;
        assert!((0..7).all(|i| q[i] >= l.q_min[i] && q[i] <= l.q_max[i]));
    }

    #[test]
    fn a_pose_out_of_reach_is_an_error_that_says_how_far() {
        let robot = robot();
        let far = Pose::from_parts(Translation3::new(2.0, 0.0, 0.5), Rotation3::identity());
        let e = robot
            .inverse_kinematics(&far, ReferencePoint::ToolTip, &JointVector::zeros())
            .unwrap_err();
        assert!(e.position_m > 0.5, "{e}");
        assert!(e.to_string().contains("no joint positions"), "{e}");
    }
}
