//! The KUKA LWR IV model: forward kinematics, the geometric Jacobian and the joint limits.
//!
//! Conventions (DESIGN.md section 3): `a_T_b` maps points of frame b into frame a, units are SI,
//! and twists and Jacobian rows are ordered (v, w), linear first, in base axes B. Frame E is the
//! flange (link 7 of the DH chain); the tool and the camera are rigid offsets `E_T_tool` and
//! `E_T_C` from it, both part of the cell calibration.
//!
//! ```
//! use shared_types::robot::{JointVector, Lwr4, ReferencePoint};
//!
//! let robot = Lwr4::default();
//! let q = JointVector::from([0.3, 0.5, -0.4, 1.0, 0.2, -0.7, 0.9]);
//! let b_t_e = robot.flange_pose(&q);
//! assert!((b_t_e.translation.vector.z - 1.019071).abs() < 1e-6);
//! let j = robot.jacobian(&q, ReferencePoint::Camera);
//! assert_eq!(j.shape(), (6, 7));
//! ```

mod dh;
mod ik;
mod jacobian;
mod limits;
#[cfg(test)]
mod tests;

use nalgebra::{IsometryMatrix3, Matrix3, Rotation3, SMatrix, SVector, Translation3, Vector3};

pub use dh::{link_frames, LinkFrames, DH_ALPHA, DH_D};
pub use ik::{IkError, IK_TOLERANCE};
pub use jacobian::jacobian_at;
pub use limits::{JointLimits, JointLimitsError};

/// Number of joints of the LWR IV.
pub const JOINTS: usize = 7;

/// A joint-space vector: positions [rad], velocities [rad/s], ... One entry per joint.
///
/// Converts from and into the wire's `[f64; 7]` with `JointVector::from(a)` and `a = v.into()`.
pub type JointVector = SVector<f64, JOINTS>;

/// A 6x7 geometric Jacobian, rows (v, w) in base axes.
pub type Jacobian = SMatrix<f64, 6, JOINTS>;

/// A rigid transform `a_T_b` stored with a rotation matrix (the Jacobian needs the axes).
pub type Pose = IsometryMatrix3<f64>;

/// `B_R_E*` of eq. 3: the tool perpendicular to the flank, the flange's z axis along base -Y
/// (towards a flank at negative y) and its x axis up along base Z, as in the paper's Fig. 1.
pub fn flank_facing_rotation() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0))
}

/// The point whose velocity a Jacobian maps to (its origin, for the angular rows nothing changes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReferencePoint {
    /// The flange origin, frame E.
    Flange,
    /// The tool tip, origin of `E_T_tool`.
    ToolTip,
    /// The camera optical centre, origin of `E_T_C`.
    Camera,
    /// Any point given in flange coordinates `E_X` [m].
    FlangeOffset(Vector3<f64>),
}

/// The KUKA LWR IV with its limits and the calibrated tool and camera mounts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lwr4 {
    /// Joint position, velocity, acceleration and jerk limits.
    pub limits: JointLimits,
    /// Pose of the tool tip in the flange frame, `E_T_tool`.
    pub e_t_tool: Pose,
    /// Pose of the camera in the flange frame, `E_T_C` (calibrated, eq. 13 uses its inverse).
    pub e_t_c: Pose,
}

impl Default for Lwr4 {
    /// The LWR IV limits with placeholder mounts: a 0.10 m tool along E's z axis, and a camera
    /// 0.06 m off the tool axis along E's x axis, 0.02 m forward, axes parallel to E.
    /// Both are assumptions until `deploy/config/cell.toml` supplies the calibration.
    fn default() -> Self {
        Self {
            limits: JointLimits::lwr4(),
            e_t_tool: Pose::from_parts(Translation3::new(0.0, 0.0, 0.10), Default::default()),
            e_t_c: Pose::from_parts(Translation3::new(0.06, 0.0, 0.02), Default::default()),
        }
    }
}

impl Lwr4 {
    /// The LWR IV with the cell's calibrated tool and camera mounts (`[calibration]`
    /// `tool_in_flange` and `camera_in_flange`), the model every process uses.
    pub fn from_config(config: &crate::config::CellConfig) -> Self {
        Self {
            limits: JointLimits::lwr4(),
            e_t_tool: config.calibration.tool_in_flange.to_pose(),
            e_t_c: config.calibration.camera_in_flange.to_pose(),
        }
    }

    /// Every link frame `B_T_1 .. B_T_7` at `q` [rad].
    pub fn link_frames(&self, q: &JointVector) -> LinkFrames {
        link_frames(q)
    }

    /// Flange pose `B_T_E` at `q` (eq. 10: s = B_P_E is read from it).
    pub fn flange_pose(&self, q: &JointVector) -> Pose {
        link_frames(q).flange()
    }

    /// Tool-tip pose `B_T_tool = B_T_E E_T_tool`.
    pub fn tool_pose(&self, q: &JointVector) -> Pose {
        self.flange_pose(q) * self.e_t_tool
    }

    /// Camera pose `B_T_C = B_T_E E_T_C`.
    pub fn camera_pose(&self, q: &JointVector) -> Pose {
        self.flange_pose(q) * self.e_t_c
    }

    /// The reference point in flange coordinates, `E_X` [m].
    pub fn point_in_flange(&self, point: ReferencePoint) -> Vector3<f64> {
        match point {
            ReferencePoint::Flange => Vector3::zeros(),
            ReferencePoint::ToolTip => self.e_t_tool.translation.vector,
            ReferencePoint::Camera => self.e_t_c.translation.vector,
            ReferencePoint::FlangeOffset(e_x) => e_x,
        }
    }

    /// Geometric Jacobian of `point` at `q`: rows (v, w) in base axes, v the velocity of the point.
    pub fn jacobian(&self, q: &JointVector, point: ReferencePoint) -> Jacobian {
        jacobian_at(&link_frames(q), &self.point_in_flange(point))
    }

    /// Smallest singular value of `point`'s Jacobian at `q`: how far the arm is from a
    /// singularity there (the controller's damping starts at 0.1).
    pub fn sigma_min(&self, q: &JointVector, point: ReferencePoint) -> f64 {
        self.jacobian(q, point)
            .svd(false, false)
            .singular_values
            .min()
    }

    /// The flange pose that puts the tool tip at `tip` (frame B) facing the flank (eq. 3).
    pub fn flange_for_tool_tip(&self, tip: &Vector3<f64>) -> Pose {
        let tool = Pose::from_parts(
            Translation3::from(*tip),
            flank_facing_rotation() * self.e_t_tool.rotation,
        );
        tool * self.e_t_tool.inverse()
    }
}
