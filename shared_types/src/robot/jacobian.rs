//! The 6x7 geometric Jacobian (Siciliano et al. [13] of the paper, section 3.1.3).

use super::{Jacobian, LinkFrames, JOINTS};
use nalgebra::Vector3;

/// Geometric Jacobian of the point `E_X` (flange coordinates [m]) for the frames of one
/// configuration: column i is `(z_{i-1} x (p - o_{i-1}), z_{i-1})`, rows (v, w) in base axes.
pub fn jacobian_at(frames: &LinkFrames, e_x: &Vector3<f64>) -> Jacobian {
    let p = frames.origins[JOINTS - 1] + frames.rotations[JOINTS - 1] * e_x;
    let mut j = Jacobian::zeros();
    for i in 1..=JOINTS {
        let z = frames.joint_axis(i);
        let v = z.cross(&(p - frames.joint_origin(i)));
        j.fixed_view_mut::<3, 1>(0, i - 1).copy_from(&v);
        j.fixed_view_mut::<3, 1>(3, i - 1).copy_from(&z);
    }
    j
}
