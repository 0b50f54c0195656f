//! How the hole table's frame drifts from one image to the next under a coarse calibration.
//!
//! Vision puts a hole in B by intersecting its pixel's ray with the flank plane through the
//! coarse E_T_C. An error in E_T_C moves every such point, by an amount that changes as the arm
//! turns (several mm over a sweep of the arm) and varies smoothly over the flank: the map from
//! the true flank to the estimated one is a plane homography, close to affine over a camera's
//! field of view. So the table keeps each hole at a fixed *map* position, and each image fits
//! the affine map ([`ViewDrift`]) from the map to what that image measures. A hole out of view,
//! or holding a screw (whose blob no longer gives its centre), is then placed where this view
//! would measure it. The fit is made afresh each image from the map, so its noise does not
//! accumulate.

use nalgebra::{Matrix3, Vector3};

/// `p = m + offset + slope_x * m.x + slope_z * m.z`: the view's estimate `p` of the hole at map
/// position `m` (the flank is a plane of constant y in B, so x and z span it).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ViewDrift {
    offset: Vector3<f64>,
    slope_x: Vector3<f64>,
    slope_z: Vector3<f64>,
}

/// What [`ViewDrift::fit`] needs to know about the parts and the table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitRule {
    /// A pair off the median shift by more than this is a wrong match and left out [m].
    pub inlier_radius: f64,
    /// The slopes are fitted only when the pairs spread at least this far (standard deviation)
    /// along both flank axes [m]; otherwise the previous slopes are kept.
    pub min_spread: f64,
}

impl ViewDrift {
    /// The view's estimate of the hole at map position `m`.
    pub fn apply(&self, m: &Vector3<f64>) -> Vector3<f64> {
        m + self.offset + self.slope_x * m.x + self.slope_z * m.z
    }

    /// The map position a view estimate `p` stands for (`None` only for a degenerate drift,
    /// which a fit never yields: its slopes are a few percent).
    pub fn invert(&self, p: &Vector3<f64>) -> Option<Vector3<f64>> {
        let mut a = Matrix3::identity();
        a.set_column(0, &(Vector3::x() + self.slope_x));
        a.set_column(2, &(Vector3::z() + self.slope_z));
        a.lu().solve(&(p - self.offset))
    }

    /// The drift that maps the `(map, measured)` pairs of one image best: the median shift,
    /// then a least-squares affine fit on the pairs near it. `None` without pairs (nothing says
    /// how the view moved). `scratch` holds the shifts (its capacity is reused).
    pub fn fit(
        pairs: &[(Vector3<f64>, Vector3<f64>)],
        previous: &ViewDrift,
        rule: &FitRule,
        scratch: &mut [Vec<f64>; 3],
    ) -> Option<ViewDrift> {
        // With the previous slopes, a pair's shift is the offset alone.
        let shift = |(m, d): &(Vector3<f64>, Vector3<f64>)| {
            d - m - previous.slope_x * m.x - previous.slope_z * m.z
        };
        for (k, axis) in scratch.iter_mut().enumerate() {
            axis.clear();
            axis.extend(pairs.iter().map(|p| shift(p)[k]));
        }
        let mut median_shift = Vector3::zeros();
        for (k, axis) in scratch.iter_mut().enumerate() {
            median_shift[k] = median(axis)?;
        }
        let inlier = |p: &&(Vector3<f64>, Vector3<f64>)| {
            (shift(p) - median_shift).norm() <= rule.inlier_radius
        };
        let translated = ViewDrift {
            offset: median_shift,
            ..*previous
        };
        // Centred sums over the inliers.
        let (mut n, mut cx, mut cz) = (0.0, 0.0, 0.0);
        for (m, _) in pairs.iter().filter(inlier) {
            n += 1.0;
            cx += m.x;
            cz += m.z;
        }
        if n < 3.0 {
            return Some(translated);
        }
        let (cx, cz) = (cx / n, cz / n);
        let mut normal = Matrix3::zeros();
        let mut rhs = [Vector3::zeros(); 3];
        for (m, d) in pairs.iter().filter(inlier) {
            let row = Vector3::new(1.0, m.x - cx, m.z - cz);
            normal += row * row.transpose();
            let r = d - m;
            for (k, rhs_k) in rhs.iter_mut().enumerate() {
                *rhs_k += row * r[k];
            }
        }
        let spread2 = rule.min_spread * rule.min_spread * n;
        let (sxx, szz, sxz) = (normal[(1, 1)], normal[(2, 2)], normal[(1, 2)]);
        // The smaller eigenvalue of the 2x2 scatter of (x, z).
        let half_trace = (sxx + szz) / 2.0;
        let smallest = half_trace - (((sxx - szz) / 2.0).powi(2) + sxz * sxz).sqrt();
        if smallest < spread2 {
            return Some(translated); // the pairs lie along a line: slopes unknown
        }
        let lu = normal.lu();
        let mut fitted = ViewDrift::default();
        for (k, rhs_k) in rhs.iter().enumerate() {
            let [a, bx, bz] = lu.solve(rhs_k)?.into();
            fitted.offset[k] = a - bx * cx - bz * cz;
            fitted.slope_x[k] = bx;
            fitted.slope_z[k] = bz;
        }
        Some(fitted)
    }
}

/// The median of `values` (reordered), `None` when empty.
fn median(values: &mut [f64]) -> Option<f64> {
    let n = values.len();
    if n == 0 {
        return None;
    }
    values.sort_unstable_by(f64::total_cmp);
    Some(if n % 2 == 1 {
        values[n / 2]
    } else {
        (values[n / 2 - 1] + values[n / 2]) / 2.0
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const RULE: FitRule = FitRule {
        inlier_radius: 0.004,
        min_spread: 0.008,
    };

    fn grid() -> Vec<Vector3<f64>> {
        let mut holes = Vec::new();
        for row in 0..2 {
            for col in 0..4 {
                holes.push(Vector3::new(
                    0.35 + 0.045 * col as f64,
                    -0.6,
                    0.66 + 0.045 * row as f64,
                ));
            }
        }
        holes
    }

    fn some_drift() -> ViewDrift {
        ViewDrift {
            offset: Vector3::new(0.012, 0.0, -0.009),
            slope_x: Vector3::new(0.02, 0.0, -0.03),
            slope_z: Vector3::new(0.015, 0.0, 0.01),
        }
    }

    #[test]
    fn an_affine_drift_is_recovered_and_inverted() {
        let truth = some_drift();
        let pairs: Vec<_> = grid().iter().map(|m| (*m, truth.apply(m))).collect();
        let mut scratch = Default::default();
        let fitted = ViewDrift::fit(&pairs, &ViewDrift::default(), &RULE, &mut scratch).unwrap();
        let far = Vector3::new(0.60, -0.6, 0.80); // outside the grid: extrapolated
        assert!((fitted.apply(&far) - truth.apply(&far)).norm() < 1e-9);
        assert!((fitted.invert(&truth.apply(&far)).unwrap() - far).norm() < 1e-9);
    }

    #[test]
    fn a_wrong_pair_is_left_out() {
        let truth = some_drift();
        let mut pairs: Vec<_> = grid().iter().map(|m| (*m, truth.apply(m))).collect();
        pairs[3].1.x += 0.007; // a blob split by a screw shaft, say
        let mut scratch = Default::default();
        let fitted = ViewDrift::fit(&pairs, &truth, &RULE, &mut scratch).unwrap();
        let m = grid()[3];
        assert!((fitted.apply(&m) - truth.apply(&m)).norm() < 1e-9);
    }

    #[test]
    fn pairs_along_a_line_move_the_offset_and_keep_the_slopes() {
        let previous = some_drift();
        let row: Vec<_> = grid()[..4].to_vec();
        let moved = ViewDrift {
            offset: previous.offset + Vector3::new(0.002, 0.0, 0.001),
            ..previous
        };
        let pairs: Vec<_> = row.iter().map(|m| (*m, moved.apply(m))).collect();
        let mut scratch = Default::default();
        let fitted = ViewDrift::fit(&pairs, &previous, &RULE, &mut scratch).unwrap();
        assert!((fitted.offset - moved.offset).norm() < 1e-12);
        assert_eq!(fitted.slope_z, previous.slope_z);
        assert!(ViewDrift::fit(&[], &previous, &RULE, &mut scratch).is_none());
    }

    #[test]
    fn the_median_of_an_even_count_is_the_mean_of_the_middle_two() {
        assert_eq!(median(&mut []), None);
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), Some(2.5));
    }
}
