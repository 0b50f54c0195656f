//! Damped least-squares inverse `J# = J^T (J J^T + lambda^2 I)^-1` with variable damping
//! (NOTES.md section 3), standing in for the pseudo-inverse `J^+` of eq. 6.
//!
//! The damping is `lambda^2 = lambda_max^2 (1 - (sigma_min/eps)^2)` when `sigma_min < eps`, and
//! 0 otherwise. `sigma_min` costs a 6x6 symmetric eigen-decomposition, so it is computed only
//! when a cheap bound cannot rule damping out: from the Cholesky factor `L` of `A = J J^T`,
//! `sigma_min^2 = lambda_min(A) >= 1 / trace(A^-1) = 1 / ||L^-1||_F^2`.

use nalgebra::{Cholesky, Matrix6, SMatrix, Vector6, U6};
use shared_types::robot::JointVector;

/// A 6x7 task Jacobian `J = ds/dq` (eq. 5).
pub type TaskJacobian = SMatrix<f64, 6, 7>;

/// Variable-damping parameters. LIRMM used `lambda_max = 0.1`, `epsilon = 0.1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DampingParams {
    /// Damping at an exact singularity, `lambda_max` (units of the singular values of J).
    pub lambda_max: f64,
    /// Singular value `eps` below which damping starts.
    pub epsilon: f64,
    /// `mu^2` of the null-space projector `I - J^T (J J^T + mu^2 I)^-1 J` used while the task is
    /// damped. A damped `I - J# J` leaks `lambda^2 (J J^T + lambda^2 I)^-1 J grad H` into the
    /// task, a steady-state error of order `(l2/l1) lambda^2 / sigma^2`; with a tiny `mu^2` the
    /// leak vanishes except along directions J cannot move anyway, and the projector stays
    /// bounded (its singular values are `mu^2 / (sigma^2 + mu^2)`).
    pub projector_mu2: f64,
}

impl Default for DampingParams {
    fn default() -> Self {
        Self {
            lambda_max: 0.1,
            epsilon: 0.1,
            projector_mu2: 1e-8,
        }
    }
}

impl DampingParams {
    /// No damping: `J#` is the Moore-Penrose pseudo-inverse `J^T (J J^T)^-1` of a full-rank J.
    pub fn none() -> Self {
        Self {
            lambda_max: 0.0,
            epsilon: 0.0,
            projector_mu2: 0.0,
        }
    }

    /// `lambda^2` for a given smallest singular value.
    pub fn damping(&self, sigma_min: f64) -> f64 {
        if sigma_min >= self.epsilon {
            return 0.0;
        }
        let ratio = sigma_min / self.epsilon;
        self.lambda_max * self.lambda_max * (1.0 - ratio * ratio)
    }
}

/// J J^T + lambda^2 I is not positive definite: J lost rank and no damping was configured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the task Jacobian is singular and damping is off")]
pub struct SingularTask;

/// The factorised damped inverse of one task Jacobian.
#[derive(Debug, Clone, Copy)]
pub struct DampedInverse {
    jacobian: TaskJacobian,
    factor: Cholesky<f64, U6>,
    projector: Option<Cholesky<f64, U6>>,
    damping: f64,
    sigma_min: Option<f64>,
}

impl DampedInverse {
    /// Factorises `J J^T + lambda^2 I`, with lambda from the variable-damping law.
    pub fn new(jacobian: &TaskJacobian, params: &DampingParams) -> Result<Self, SingularTask> {
        let gram = jacobian * jacobian.transpose();
        if let Some(factor) = Cholesky::new(gram) {
            if sigma_min_lower_bound(&factor) >= params.epsilon {
                let jacobian = *jacobian;
                return Ok(Self {
                    jacobian,
                    factor,
                    projector: None,
                    damping: 0.0,
                    sigma_min: None,
                });
            }
        }
        let sigma_min = gram.symmetric_eigenvalues().min().max(0.0).sqrt();
        let damping = params.damping(sigma_min);
        let factor = Cholesky::new(gram + Matrix6::identity() * damping).ok_or(SingularTask)?;
        let projector = match damping > 0.0 {
            true => Cholesky::new(gram + Matrix6::identity() * params.projector_mu2),
            false => None,
        };
        let sigma_min = Some(sigma_min);
        Ok(Self {
            jacobian: *jacobian,
            factor,
            projector,
            damping,
            sigma_min,
        })
    }

    /// The null-space term `(I - J^+ J) g`: exact when undamped, with `mu^2` while damped.
    pub fn project_null(&self, g: &JointVector) -> JointVector {
        let jg = self.jacobian * g;
        let solved = match &self.projector {
            Some(p) => p.solve(&jg),
            None => self.factor.solve(&jg),
        };
        g - self.jacobian.transpose() * solved
    }

    /// `J# y = J^T (J J^T + lambda^2 I)^-1 y`.
    pub fn apply(&self, y: &Vector6<f64>) -> JointVector {
        self.jacobian.transpose() * self.factor.solve(y)
    }

    /// The Jacobian this inverse was built from.
    pub fn jacobian(&self) -> &TaskJacobian {
        &self.jacobian
    }

    /// `lambda^2` in use (0 away from singularities).
    pub fn damping(&self) -> f64 {
        self.damping
    }

    /// `sigma_min` of J, when it had to be computed (None: the bound showed it is >= eps).
    pub fn sigma_min(&self) -> Option<f64> {
        self.sigma_min
    }
}

/// `1 / ||L^-1||_F` <= sigma_min, from the Cholesky factor of J J^T.
fn sigma_min_lower_bound(factor: &Cholesky<f64, U6>) -> f64 {
    match factor.l().solve_lower_triangular(&Matrix6::identity()) {
        Some(l_inv) => 1.0 / l_inv.norm(),
        None => 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn jacobian() -> impl Strategy<Value = TaskJacobian> {
        proptest::collection::vec(-1.0..1.0f64, 42)
            .prop_map(|v| TaskJacobian::from_column_slice(&v))
    }

    proptest! {
        #[test]
        fn undamped_inverse_is_a_right_inverse(j in jacobian()) {
            let sigma = j.svd(false, false).singular_values.min();
            prop_assume!(sigma > 1e-2);
            let inv = DampedInverse::new(&j, &DampingParams::none()).unwrap();
            for k in 0..6 {
                let y = Vector6::from_fn(|i, _| if i == k { 1.0 } else { 0.0 });
                // cond(J J^T) <= (7 / 1e-4): rounding stays far below 1e-9.
                prop_assert!((j * inv.apply(&y) - y).norm() < 1e-9);
            }
        }

        #[test]
        fn bound_never_exceeds_sigma_min(j in jacobian()) {
            let sigma = j.svd(false, false).singular_values.min();
            if let Some(f) = Cholesky::new(j * j.transpose()) {
                prop_assert!(sigma_min_lower_bound(&f) <= sigma * (1.0 + 1e-9));
            }
        }

        #[test]
        fn damping_follows_the_variable_law(j in jacobian(), scale in 1e-4..1.0f64) {
            let mut j = j;
            j.row_mut(5).scale_mut(scale * 1e-2);
            let params = DampingParams::default();
            let inv = DampedInverse::new(&j, &params).unwrap();
            let sigma = j.svd(false, false).singular_values.min();
            let expected = params.damping(sigma);
            prop_assert!((inv.damping() - expected).abs() < 1e-12, "{} vs {}", inv.damping(), expected);
        }
    }
}
