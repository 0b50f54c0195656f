//! Properties of the LWR IV model: check values, an independent 4x4 DH product, and the
//! Jacobian against central finite differences of the forward kinematics.

use super::*;
use nalgebra::{Matrix4, Rotation3, UnitQuaternion};
use proptest::prelude::*;

/// Central differences with step H have truncation error <= H^2/6 max|f'''|. Link positions are
/// sums of sines and cosines of q scaled by the reach (< 1.3 m), so |f'''| < 1.3 m and the
/// truncation is < 3e-11; rounding adds eps |f| / H < 3e-11. 1e-8 leaves a wide margin and
/// still sits two decades under a 1e-6 tolerance.
const H: f64 = 1e-5;
const FD_TOL: f64 = 1e-8;

fn dh_matrix(q: f64, d: f64, alpha: f64) -> Matrix4<f64> {
    let (s, c) = q.sin_cos();
    let (sa, ca) = alpha.sin_cos();
    Matrix4::new(
        c,
        -s * ca,
        s * sa,
        0.0,
        s,
        c * ca,
        -c * sa,
        0.0,
        0.0,
        sa,
        ca,
        d,
        0.0,
        0.0,
        0.0,
        1.0,
    )
}

fn joint_vector() -> impl Strategy<Value = JointVector> {
    let l = JointLimits::lwr4();
    proptest::array::uniform7(0.0..1.0f64).prop_map(move |u| {
        JointVector::from_fn(|i, _| l.q_min[i] + u[i] * (l.q_max[i] - l.q_min[i]))
    })
}

fn offset_pose() -> impl Strategy<Value = Pose> {
    (
        proptest::array::uniform3(-0.2..0.2f64),
        proptest::array::uniform3(-3.0..3.0f64),
    )
        .prop_map(|(t, r)| {
            let rot = Rotation3::new(Vector3::from(r));
            Pose::from_parts(Translation3::from(Vector3::from(t)), rot)
        })
}

#[test]
fn flange_height_at_zero_is_the_sum_of_offsets() {
    let p = Lwr4::default()
        .flange_pose(&JointVector::zeros())
        .translation
        .vector;
    assert!((p - Vector3::new(0.0, 0.0, 1.1785)).norm() < 1e-12, "{p}");
}

#[test]
fn flange_matches_kdl_check_value() {
    let q = JointVector::from([0.3, 0.5, -0.4, 1.0, 0.2, -0.7, 0.9]);
    let p = Lwr4::default().flange_pose(&q).translation.vector;
    // The check value is printed to 6 decimals, so it is exact to 5e-7 per axis.
    assert!(
        (p - Vector3::new(0.084378, -0.129355, 1.019071)).amax() < 1e-6,
        "{p}"
    );
}

#[test]
fn lwr4_limits_are_valid_and_centred() {
    let l = JointLimits::lwr4();
    assert_eq!(l.validate(), Ok(()));
    assert_eq!(l.midpoint(), JointVector::zeros());
    assert!((l.q_max[1] - 120f64.to_radians()).abs() < 1e-15);
    assert!((l.v_max[4] - 204f64.to_radians()).abs() < 1e-15);
    let mut bad = l;
    bad.j_max[3] = 0.0;
    assert!(matches!(
        bad.validate(),
        Err(JointLimitsError::NotPositive { joint: 3, .. })
    ));
}

proptest! {
    #[test]
    fn frames_equal_a_plain_dh_product(q in joint_vector()) {
        let frames = link_frames(&q);
        let mut t = Matrix4::identity();
        for i in 0..JOINTS {
            t *= dh_matrix(q[i], DH_D[i], DH_ALPHA[i]);
            let f = frames.frame(i + 1).to_homogeneous();
            prop_assert!((f - t).amax() < 1e-14, "frame {}: {} vs {}", i + 1, f, t);
        }
    }

    #[test]
    fn jacobian_equals_finite_differences(q in joint_vector(), tool in offset_pose(), cam in offset_pose()) {
        let robot = Lwr4 { e_t_tool: tool, e_t_c: cam, ..Lwr4::default() };
        for point in [ReferencePoint::Flange, ReferencePoint::ToolTip, ReferencePoint::Camera] {
            let j = robot.jacobian(&q, point);
            let e_x = robot.point_in_flange(point);
            let fd = finite_difference_jacobian(&q, &e_x);
            prop_assert!((j - fd).amax() < FD_TOL, "{:?}: {}", point, j - fd);
        }
    }
}

fn point_pose(q: &JointVector, e_x: &Vector3<f64>) -> Pose {
    link_frames(q).flange() * Translation3::from(*e_x)
}

fn finite_difference_jacobian(q: &JointVector, e_x: &Vector3<f64>) -> Jacobian {
    let mut j = Jacobian::zeros();
    for i in 0..JOINTS {
        let mut dq = JointVector::zeros();
        dq[i] = H;
        let (plus, minus) = (point_pose(&(q + dq), e_x), point_pose(&(q - dq), e_x));
        let v = (plus.translation.vector - minus.translation.vector) / (2.0 * H);
        // R+ R-^T = exp(2H [w]x) with w in base axes.
        let delta =
            UnitQuaternion::from_rotation_matrix(&(plus.rotation * minus.rotation.inverse()));
        let w = delta.scaled_axis() / (2.0 * H);
        j.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
        j.fixed_view_mut::<3, 1>(3, i).copy_from(&w);
    }
    j
}
