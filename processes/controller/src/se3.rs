//! SE(3) utilities: theta-u (the paper's angle/axis vector, ref. [12]), exp and log.
//!
//! theta-u is the rotation vector `theta u` with theta in [0, pi]. Its extraction switches to
//! the symmetric part of R beyond 2 pi / 3, where the antisymmetric part `sin(theta) u` loses
//! its precision, so it stays exact to rounding both near 0 and near pi.

use nalgebra::{Matrix3, Rotation3, Vector3, Vector6};
use shared_types::robot::Pose;

/// `sin(x) / x`, exact near 0.
pub fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-4 {
        1.0 - x * x / 6.0
    } else {
        x.sin() / x
    }
}

/// `alpha(theta) / theta^2` with `alpha = 1 - sinc(theta) / sinc^2(theta / 2)` (NOTES.md section 3).
///
/// Equal to `(1 - (theta/2) cot(theta/2)) / theta^2`; a series below 1e-2 avoids the 0/0.
pub fn alpha_over_theta2(theta: f64) -> f64 {
    if theta < 1e-2 {
        let t2 = theta * theta;
        1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0
    } else {
        let half = sinc(0.5 * theta);
        (1.0 - sinc(theta) / (half * half)) / (theta * theta)
    }
}

/// The skew-symmetric matrix `[v]x`, with `[v]x w = v x w`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    v.cross_matrix()
}

/// theta-u of a rotation matrix, theta in [0, pi].
pub fn theta_u(r: &Rotation3<f64>) -> Vector3<f64> {
    let m = r.matrix();
    let sin_u = Vector3::new(
        m[(2, 1)] - m[(1, 2)],
        m[(0, 2)] - m[(2, 0)],
        m[(1, 0)] - m[(0, 1)],
    ) * 0.5;
    let cos = ((m.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    let theta = sin_u.norm().atan2(cos);
    if cos > -0.5 {
        sin_u / sinc(theta)
    } else {
        axis_near_pi(m, cos, &sin_u) * theta
    }
}

/// The unit axis from the symmetric part `(R + R^T)/2 - cos I = (1 - cos) u u^T`, with the sign
/// of the antisymmetric part.
fn axis_near_pi(m: &Matrix3<f64>, cos: f64, sin_u: &Vector3<f64>) -> Vector3<f64> {
    let uu = ((m + m.transpose()) * 0.5 - Matrix3::identity() * cos) / (1.0 - cos);
    let k = uu.diagonal().imax();
    let u = uu.column(k) / uu[(k, k)].max(0.0).sqrt();
    let u = u.normalize();
    if u.dot(sin_u) < 0.0 {
        -u
    } else {
        u
    }
}

/// The rotation of a theta-u vector (Rodrigues): `I + sinc(theta)[tu]x + sinc^2(theta/2)/2 [tu]x^2`.
pub fn rotation_from_theta_u(tu: &Vector3<f64>) -> Rotation3<f64> {
    let theta = tu.norm();
    let k = skew(tu);
    let half = sinc(0.5 * theta);
    let m = Matrix3::identity() + k * sinc(theta) + k * k * (0.5 * half * half);
    Rotation3::from_matrix_unchecked(m)
}

/// Exponential of a twist `xi = (v, w)` (body twist, linear first): the pose it moves to in unit time.
pub fn exp(xi: &Vector6<f64>) -> Pose {
    let (v, w) = (
        xi.fixed_rows::<3>(0).into_owned(),
        xi.fixed_rows::<3>(3).into_owned(),
    );
    let theta = w.norm();
    let k = skew(&w);
    let half = sinc(0.5 * theta);
    // V = I + (1 - cos)/theta^2 [w]x + (theta - sin)/theta^3 [w]x^2
    let third = if theta < 1e-3 {
        1.0 / 6.0 - theta * theta / 120.0
    } else {
        (theta - theta.sin()) / theta.powi(3)
    };
    let jac = Matrix3::identity() + k * (0.5 * half * half) + k * k * third;
    Pose::from_parts((jac * v).into(), rotation_from_theta_u(&w))
}

/// Logarithm of a pose: the twist `(v, w)` with `exp(log(T)) = T`, w = theta-u of the rotation.
pub fn log(t: &Pose) -> Vector6<f64> {
    let w = theta_u(&t.rotation);
    let k = skew(&w);
    let inv = Matrix3::identity() - k * 0.5 + k * k * alpha_over_theta2(w.norm());
    let v = inv * t.translation.vector;
    Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

/// Pose error of `current` from `desired`, both `B_T_x`: `(B_X - B_X*, theta-u of x*_R_x)`.
///
/// The rotation part is theta-u of `x*_R_x = B_R_x*^T B_R_x`, the same convention as the
/// camera's `c*Rc` (DESIGN.md section 3), so it evolves with the interaction matrix `L_w`.
pub fn pose_error(current: &Pose, desired: &Pose) -> Vector6<f64> {
    let dp = current.translation.vector - desired.translation.vector;
    let tu = theta_u(&(desired.rotation.inverse() * current.rotation));
    Vector6::new(dp.x, dp.y, dp.z, tu.x, tu.y, tu.z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn vec3(r: f64) -> impl Strategy<Value = Vector3<f64>> {
        proptest::array::uniform3(-r..r).prop_map(Vector3::from)
    }

    #[test]
    fn theta_u_is_exact_at_the_edges() {
        for theta in [
            0.0,
            1e-12,
            1e-7,
            1e-3,
            2.0,
            3.0,
            std::f64::consts::PI - 1e-9,
        ] {
            let tu = Vector3::new(0.48, -0.6, 0.64) * theta;
            let back = theta_u(&rotation_from_theta_u(&tu));
            assert!(
                (back - tu).norm() < 1e-12 * (1.0 + theta),
                "theta {theta}: {back}"
            );
        }
    }

    proptest! {
        #[test]
        fn theta_u_inverts_rodrigues(axis in vec3(1.0), theta in 0.0..std::f64::consts::PI) {
            prop_assume!(axis.norm() > 1e-3);
            let tu = axis.normalize() * theta;
            let r = rotation_from_theta_u(&tu);
            prop_assert!((r.matrix() * r.matrix().transpose() - Matrix3::identity()).amax() < 1e-14);
            let back = theta_u(&r);
            prop_assert!((back - tu).norm() < 1e-12, "{} vs {}", back, tu);
        }

        #[test]
        fn log_inverts_exp(v in vec3(1.0), w in vec3(1.7)) {
            let xi = Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z);
            let back = log(&exp(&xi));
            prop_assert!((back - xi).norm() < 1e-12, "{} vs {}", back, xi);
        }

        #[test]
        fn pose_error_is_zero_on_target_and_signed(w in vec3(1.5), t in vec3(1.0)) {
            let desired = exp(&Vector6::new(t.x, t.y, t.z, w.x, w.y, w.z));
            prop_assert!(pose_error(&desired, &desired).norm() < 1e-15);
            let small = Vector3::new(0.01, -0.02, 0.03);
            let moved = Pose::from_parts(desired.translation, desired.rotation * rotation_from_theta_u(&small));
            prop_assert!((pose_error(&moved, &desired).fixed_rows::<3>(3) - small).norm() < 1e-12);
        }
    }
}
