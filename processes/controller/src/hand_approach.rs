//! Hand approaching, eqs. 9-15: place the hand point H at `C_X_H*` in the camera frame, with
//! the flange rotation fixed by eq. 3.

use crate::task::{pose_task, Task};
use nalgebra::{Rotation3, Translation3, Vector3};
use shared_types::robot::{LinkFrames, Pose};

pub use shared_types::robot::flank_facing_rotation;

/// Axis-aligned box of realistic hand positions in B [m]; samples outside are rejected (Sect. IV-A).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandWorkspace {
    /// Lower corner `B_X` [m].
    pub min: Vector3<f64>,
    /// Upper corner `B_X` [m].
    pub max: Vector3<f64>,
}

impl HandWorkspace {
    /// True when `b_x_h` lies inside the box (and is finite).
    pub fn contains(&self, b_x_h: &Vector3<f64>) -> bool {
        (0..3).all(|i| b_x_h[i] >= self.min[i] && b_x_h[i] <= self.max[i])
    }
}

/// Hand-approach settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandApproachParams {
    /// Desired hand position in the camera frame, `C_X_H*` [m] (eq. 11).
    pub c_x_h_star: Vector3<f64>,
    /// Hand positions accepted as realistic, in B [m].
    pub workspace: HandWorkspace,
}

impl Default for HandApproachParams {
    /// The hand 0.35 m in front of the camera on its axis; a 1.6 m x 1.2 m x 1.4 m box in front
    /// of the robot. Both are placeholders for the cell configuration.
    fn default() -> Self {
        Self {
            c_x_h_star: Vector3::new(0.0, 0.0, 0.35),
            workspace: HandWorkspace {
                min: Vector3::new(-0.8, -1.2, 0.0),
                max: Vector3::new(0.8, 0.0, 1.4),
            },
        }
    }
}

/// The hand orthogonally projected on the flank, in B: eq. 9 with the flank `Y_B = B_Y_H`.
pub fn hand_on_flank(b_t_k: &Pose, k_x_hand: &Vector3<f64>, b_y_h: f64) -> Vector3<f64> {
    let b_x = b_t_k.transform_point(&(*k_x_hand).into()).coords;
    Vector3::new(b_x.x, b_y_h, b_x.z)
}

/// `B_T_E* = B_T_H H_T_C* C_T_E`, eqs. 11-14, with `H_R_B = I` and `H_R_C* = B_R_E* E_R_C` (eq. 12).
pub fn hand_approach_target(
    b_x_h: &Vector3<f64>,
    c_x_h_star: &Vector3<f64>,
    b_r_e_star: &Rotation3<f64>,
    e_t_c: &Pose,
) -> Pose {
    let h_r_c = b_r_e_star * e_t_c.rotation;
    let h_t_c = Pose::from_parts(Translation3::from(-(h_r_c * c_x_h_star)), h_r_c);
    let b_t_h = Pose::from_parts(Translation3::from(*b_x_h), Rotation3::identity());
    b_t_h * h_t_c * e_t_c.inverse()
}

/// The HA task (eqs. 10, 14, 15): the flange pose task towards [`hand_approach_target`].
pub fn hand_approach_task(
    frames: &LinkFrames,
    b_x_h: &Vector3<f64>,
    params: &HandApproachParams,
    b_r_e_star: &Rotation3<f64>,
    e_t_c: &Pose,
) -> Task {
    pose_task(
        frames,
        &hand_approach_target(b_x_h, &params.c_x_h_star, b_r_e_star, e_t_c),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::rotation_from_theta_u;

    #[test]
    fn target_puts_the_hand_at_its_desired_camera_position() {
        let e_t_c = Pose::from_parts(
            Translation3::new(0.06, -0.01, 0.02),
            rotation_from_theta_u(&Vector3::new(0.1, -0.2, 1.3)),
        );
        let hand = Vector3::new(0.2, -0.7, 0.5);
        let c_x_h_star = Vector3::new(0.01, -0.02, 0.3);
        let b_t_e = hand_approach_target(&hand, &c_x_h_star, &flank_facing_rotation(), &e_t_c);
        let c_x_h = (b_t_e * e_t_c).inverse_transform_point(&hand.into()).coords;
        assert!((c_x_h - c_x_h_star).norm() < 1e-15, "{c_x_h}");
        assert!((b_t_e.rotation.matrix() - flank_facing_rotation().matrix()).amax() < 1e-15);
    }

    #[test]
    fn eq3_points_the_tool_along_minus_base_y() {
        let z_e = flank_facing_rotation() * Vector3::z();
        assert_eq!(z_e, Vector3::new(0.0, -1.0, 0.0));
        assert!((flank_facing_rotation().matrix().determinant() - 1.0).abs() < 1e-15);
    }
}
