//! Joint-limit cost of eq. 28 (Liegeois, ref. [17]) and its gradient.

use shared_types::robot::{JointLimits, JointVector};

/// `H(q) = 1/2 sum(((q_i - q_i,mid) / (q_i,max - q_i,min))^2)`, eq. 28.
pub fn joint_limit_cost(q: &JointVector, limits: &JointLimits) -> f64 {
    let normalised = (q - limits.midpoint()).component_div(&limits.range());
    0.5 * normalised.norm_squared()
}

/// `grad H_i = (q_i - q_i,mid) / (q_i,max - q_i,min)^2`, the gradient of eq. 28 [1/rad].
pub fn joint_limit_gradient(q: &JointVector, limits: &JointLimits) -> JointVector {
    let range = limits.range();
    (q - limits.midpoint()).component_div(&range.component_mul(&range))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gradient_is_the_derivative_of_the_cost() {
        let limits = JointLimits::lwr4();
        let q = JointVector::from([0.3, 0.5, -0.4, 1.0, 0.2, -0.7, 0.9]);
        let grad = joint_limit_gradient(&q, &limits);
        let h = 1e-6;
        for i in 0..7 {
            let mut dq = JointVector::zeros();
            dq[i] = h;
            let fd = (joint_limit_cost(&(q + dq), &limits) - joint_limit_cost(&(q - dq), &limits))
                / (2.0 * h);
            // H is quadratic: central differences are exact up to rounding (eps H / h ~ 1e-11).
            assert!(
                (fd - grad[i]).abs() < 1e-9,
                "joint {i}: {fd} vs {}",
                grad[i]
            );
        }
        assert_eq!(joint_limit_cost(&limits.midpoint(), &limits), 0.0);
    }
}
