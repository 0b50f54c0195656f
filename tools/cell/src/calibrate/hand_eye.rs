//! Hand-eye calibration of the camera mount `E_T_C` from the flank's own holes.
//!
//! Under a coarse `E_T_C` the hole table drifts as the arm moves (screw_vision's `drift`),
//! and where SA ends against the screw then changes from screw to screw, so no constant
//! E,sa_T_E* (eq. 26) seats the tool on every screw. The holes are a calibration target at
//! surveyed positions: each image gives, per hole it detects, the hole's pixel and, through the
//! arm's forward kinematics at capture, `B_T_E`. The mount is the `E_T_C` whose pinhole
//! projection of the surveyed hole centres through `B_T_E E_T_C` best matches the detected
//! pixels over every image: a 6-parameter least-squares problem (Gauss-Newton from the
//! configured mount, one pass of outlier rejection). One image of four holes fixes the camera's
//! whole pose already (a planar PnP); many images from the run average the pixel noise.

use nalgebra::{Rotation3, Translation3, Vector2, Vector3, Vector6};
use shared_types::config::CameraConfig;
use shared_types::robot::Pose;

/// One hole seen in one image: the flange pose at capture, the detected centre [px], and the
/// surveyed hole centre in B [m].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sighting {
    /// `B_T_E` at the image's capture.
    pub b_t_e: Pose,
    /// Where the detector put the hole's centre [px].
    pub pixel: Vector2<f64>,
    /// The hole's surveyed centre, frame B [m].
    pub b_x: Vector3<f64>,
}

/// The fitted mount and how well it fits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandEye {
    /// `E_T_C`.
    pub e_t_c: Pose,
    /// Root-mean-square reprojection error of the sightings kept [px].
    pub rms_px: f64,
    /// Sightings kept, and rejected as outliers.
    pub kept: usize,
    /// Sightings rejected as outliers.
    pub rejected: usize,
}

/// Why no mount was fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HandEyeError {
    /// Too few sightings to fit six parameters robustly.
    #[error("{0} hole sightings; the camera mount needs at least {MIN_SIGHTINGS}")]
    TooFew(usize),
    /// The normal equations are singular: every sighting sees the same few points the same way.
    #[error("the sightings do not determine the camera mount (singular normal equations)")]
    Degenerate,
}

/// Fewest sightings accepted (ten images of four holes at the least).
pub const MIN_SIGHTINGS: usize = 40;
/// Gauss-Newton iterations at most, and the step [m or rad] under which it has converged.
const ITERATIONS: usize = 50;
const CONVERGED: f64 = 1e-10;
/// A sighting whose residual exceeds this many RMS after the first fit is an outlier (a hole
/// partly hidden by the tool, a wrong match), but never below `OUTLIER_FLOOR_PX`.
const OUTLIER_RMS: f64 = 3.0;
const OUTLIER_FLOOR_PX: f64 = 0.5;
/// Central-difference step of the numerical Jacobian [m or rad].
const STEP: f64 = 1e-7;

/// The mount perturbed by `d` = (translation, rotation vector), in the mount's own frame.
fn perturbed(e_t_c: &Pose, d: &Vector6<f64>) -> Pose {
    let delta = Pose::from_parts(
        Translation3::new(d[0], d[1], d[2]),
        Rotation3::new(Vector3::new(d[3], d[4], d[5])),
    );
    e_t_c * delta
}

/// Reprojection residual of one sighting [px] (a point behind the camera counts as far off).
fn residual(camera: &CameraConfig, e_t_c: &Pose, s: &Sighting) -> Vector2<f64> {
    let c_x = (s.b_t_e * e_t_c)
        .inverse_transform_point(&s.b_x.into())
        .coords;
    camera
        .project(&c_x)
        .map_or(Vector2::repeat(1e6), |p| p - s.pixel)
}

/// Gauss-Newton on the sightings, from `start`.
fn fit(camera: &CameraConfig, start: &Pose, sightings: &[&Sighting]) -> Result<Pose, HandEyeError> {
    let mut e_t_c = *start;
    for _ in 0..ITERATIONS {
        let mut jtj = nalgebra::Matrix6::<f64>::zeros();
        let mut jtr = Vector6::<f64>::zeros();
        for s in sightings {
            let r = residual(camera, &e_t_c, s);
            let mut j = nalgebra::Matrix2x6::<f64>::zeros();
            for k in 0..6 {
                let d = Vector6::from_fn(|i, _| if i == k { STEP } else { 0.0 });
                let plus = residual(camera, &perturbed(&e_t_c, &d), s);
                let minus = residual(camera, &perturbed(&e_t_c, &-d), s);
                j.set_column(k, &((plus - minus) / (2.0 * STEP)));
            }
            jtj += j.transpose() * j;
            jtr += j.transpose() * r;
        }
        let step = jtj.cholesky().ok_or(HandEyeError::Degenerate)?.solve(&-jtr);
        e_t_c = perturbed(&e_t_c, &step);
        if step.norm() < CONVERGED {
            break;
        }
    }
    Ok(e_t_c)
}

fn rms(camera: &CameraConfig, e_t_c: &Pose, sightings: &[&Sighting]) -> f64 {
    let sum: f64 = sightings
        .iter()
        .map(|s| residual(camera, e_t_c, s).norm_squared())
        .sum();
    (sum / sightings.len() as f64).sqrt()
}

/// The mount that best explains `sightings`, starting from the configured `start`.
pub fn solve(
    camera: &CameraConfig,
    start: &Pose,
    sightings: &[Sighting],
) -> Result<HandEye, HandEyeError> {
    if sightings.len() < MIN_SIGHTINGS {
        return Err(HandEyeError::TooFew(sightings.len()));
    }
    let all: Vec<&Sighting> = sightings.iter().collect();
    let first = fit(camera, start, &all)?;
    let gate = (OUTLIER_RMS * rms(camera, &first, &all)).max(OUTLIER_FLOOR_PX);
    let kept: Vec<&Sighting> = all
        .iter()
        .copied()
        .filter(|s| residual(camera, &first, s).norm() <= gate)
        .collect();
    if kept.len() < MIN_SIGHTINGS {
        return Err(HandEyeError::TooFew(kept.len()));
    }
    let e_t_c = fit(camera, &first, &kept)?;
    Ok(HandEye {
        e_t_c,
        rms_px: rms(camera, &e_t_c, &kept),
        kept: kept.len(),
        rejected: sightings.len() - kept.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    const CAMERA: CameraConfig = CameraConfig {
        fx: 880.0,
        fy: 880.0,
        cx: 512.0,
        cy: 384.0,
    };

    fn mount() -> Pose {
        Pose::from_parts(
            Translation3::new(0.0, 0.065, 0.03),
            Rotation3::from_axis_angle(&Vector3::x_axis(), 0.4636),
        )
    }

    /// Sightings of a 2 x 3 grid from flange poses along a sweep, through `truth`, with
    /// Gaussian-like pixel noise of about `noise_px`.
    fn sightings(truth: &Pose, noise_px: f64, seed: u64) -> Vec<Sighting> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let facing = shared_types::robot::flank_facing_rotation();
        let mut out = Vec::new();
        for k in 0..12 {
            let depth = -0.30 - 0.01 * (k % 4) as f64;
            let shift = Vector3::new(0.35 + 0.01 * k as f64, depth, 0.62 + 0.004 * k as f64);
            let b_t_e = Pose::from_parts(Translation3::from(shift), facing);
            for row in 0..2 {
                for col in 0..3 {
                    let b_x =
                        Vector3::new(0.35 + 0.05 * col as f64, -0.58, 0.7 - 0.05 * row as f64);
                    let c_x = (b_t_e * truth).inverse_transform_point(&b_x.into()).coords;
                    let Some(p) = CAMERA.project(&c_x) else {
                        continue;
                    };
                    let noise = Vector2::from_fn(|_, _| {
                        (0..4).map(|_| rng.random_range(-1.0..1.0)).sum::<f64>() * noise_px / 1.15
                    });
                    if (0.0..1024.0).contains(&p.x) && (0.0..768.0).contains(&p.y) {
                        out.push(Sighting {
                            b_t_e,
                            pixel: p + noise,
                            b_x,
                        });
                    }
                }
            }
        }
        out
    }

    fn off_by(a: &Pose, b: &Pose) -> (f64, f64) {
        let d = a.inverse() * b;
        (d.translation.vector.norm(), d.rotation.angle().to_degrees())
    }

    /// How far apart the two mounts put the flank point seen at the image centre from a pose
    /// none of the sightings had [m]: what an error in the mount does to a hole's position.
    fn centre_point_apart(a: &Pose, b: &Pose) -> f64 {
        let facing = shared_types::robot::flank_facing_rotation();
        let b_t_e = Pose::from_parts(Translation3::new(0.41, -0.40, 0.66), facing);
        let on_flank = |e_t_c: &Pose| {
            let b_t_c = b_t_e * e_t_c;
            let ray = b_t_c.rotation * Vector3::z();
            let origin = b_t_c.translation.vector;
            origin + ray * ((-0.58 - origin.y) / ray.y)
        };
        (on_flank(a) - on_flank(b)).norm()
    }

    #[test]
    fn a_coarse_mount_is_recovered_from_noisy_hole_sightings() {
        let config = mount();
        let truth = config
            * Pose::from_parts(
                Translation3::new(0.003, -0.004, 0.0),
                Rotation3::from_axis_angle(&Vector3::y_axis(), 2f64.to_radians()),
            );
        let seen = sightings(&truth, 0.2, 1);
        assert!(seen.len() >= MIN_SIGHTINGS, "{}", seen.len());
        let fit = solve(&CAMERA, &config, &seen).unwrap();
        let (before_m, before_deg) = off_by(&config, &truth);
        let (m, deg) = off_by(&fit.e_t_c, &truth);
        assert!(before_m > 0.004 && before_deg > 1.9);
        assert!(m < 5e-4 && deg < 0.1, "{m} m, {deg} deg off after the fit");
        let apart = centre_point_apart(&fit.e_t_c, &truth);
        assert!(
            apart < 5e-5,
            "a hole {apart} m off through the fitted mount"
        );
        assert!(centre_point_apart(&config, &truth) > 3e-3);
        assert!(fit.rms_px < 0.5, "{}", fit.rms_px);
    }

    #[test]
    fn a_wrong_match_is_rejected_and_too_few_sightings_are_an_error() {
        let truth = mount();
        let mut seen = sightings(&truth, 0.1, 2);
        seen[5].b_x += Vector3::new(0.05, 0.0, 0.0);
        let fit = solve(&CAMERA, &truth, &seen).unwrap();
        assert_eq!(fit.rejected, 1);
        assert!(centre_point_apart(&fit.e_t_c, &truth) < 5e-5);
        let few = &seen[..MIN_SIGHTINGS - 1];
        assert_eq!(
            solve(&CAMERA, &truth, few).unwrap_err(),
            HandEyeError::TooFew(MIN_SIGHTINGS - 1)
        );
    }
}
