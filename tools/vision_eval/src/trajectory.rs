//! Camera trajectories for the labelled dataset: a pose facing the flank found by damped
//! least-squares inverse kinematics on the LWR IV model, then a smooth joint-space motion around
//! it (a sum of sines per joint), like an arm sweeping its camera over the flank.

use core::f64::consts::FRAC_PI_2;
use nalgebra::{Matrix6, Rotation3, Translation3, Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared_types::robot::{JointVector, Lwr4, Pose, ReferencePoint};

/// IK iterations; the damped Gauss-Newton step converges in a few tens from a nearby seed.
const IK_ITERATIONS: usize = 500;
/// Largest joint change of one IK iteration [rad].
const MAX_STEP: f64 = 0.2;
/// IK damping (NOTES section 2: damped solve on J J^T + lambda^2 I).
const IK_DAMPING: f64 = 0.05;
/// A working posture of the arm facing a flank at -Y (the first IK seed).
pub const SEED_Q: [f64; 7] = [-FRAC_PI_2, -0.2, 0.0, 1.9, 0.0, -0.6, 0.0];

/// Joint positions putting the flange at `target` (`B_T_E`): IK from a grid of seeds around
/// postures that face -Y (the elbow and wrist bent either way), the first that converges.
pub fn reach(robot: &Lwr4, target: &Pose) -> Option<[f64; 7]> {
    let side = if target.translation.vector.y < 0.0 {
        -1.0
    } else {
        1.0
    };
    let mut seeds = vec![SEED_Q];
    for d1 in [0.0, 0.3, -0.3] {
        for q2 in [-0.2, 0.2, -0.6, 0.6] {
            for q4 in [1.9, -1.9, 1.4, -1.4] {
                for q6 in [-0.6, 0.6, -1.2, 1.2] {
                    seeds.push([side * FRAC_PI_2 + d1, q2, 0.0, q4, 0.0, q6, 0.0]);
                }
            }
        }
    }
    seeds
        .iter()
        .find_map(|seed| inverse_kinematics(robot, target, seed))
}

/// `B_R_E` with the tool perpendicular to a flank at negative y (paper eq. 3): E's z along
/// base -Y, E's x up along base Z (as `cell_controller::hand_approach::flank_facing_rotation`).
pub fn flank_facing_rotation(flank_y: f64) -> Rotation3<f64> {
    let z = Vector3::new(0.0, flank_y.signum(), 0.0);
    let x = Vector3::z();
    let y = z.cross(&x);
    Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]))
}

/// Joint positions putting the flange at `target` (`B_T_E`), or `None` when IK does not reach
/// it within 0.1 mm and 0.01 degrees.
pub fn inverse_kinematics(robot: &Lwr4, target: &Pose, seed: &[f64; 7]) -> Option<[f64; 7]> {
    let mut q = JointVector::from(*seed);
    for _ in 0..IK_ITERATIONS {
        let pose = robot.flange_pose(&q);
        let e_p = target.translation.vector - pose.translation.vector;
        let error = target.rotation * pose.rotation.inverse();
        let e_r = error.scaled_axis();
        let e = Vector6::new(e_p.x, e_p.y, e_p.z, e_r.x, e_r.y, e_r.z);
        // The angle, not |e_r|: nalgebra's scaled axis of a half turn is zero.
        if e_p.norm() < 1e-4 && error.angle() < 1.7e-4 {
            let q: [f64; 7] = q.into();
            return q
                .iter()
                .all(|v| v.abs() < core::f64::consts::PI)
                .then_some(q);
        }
        let j = robot.jacobian(&q, ReferencePoint::Flange);
        let jjt = j * j.transpose() + Matrix6::identity() * IK_DAMPING * IK_DAMPING;
        let step = j.transpose() * jjt.cholesky()?.solve(&e);
        q += step * (MAX_STEP / step.amax()).min(1.0);
        let limits = &robot.limits;
        for i in 0..7 {
            q[i] = q[i].clamp(limits.q_min[i] + 1e-3, limits.q_max[i] - 1e-3);
        }
    }
    None
}

/// The flange pose, tool facing the flank, whose camera's optical axis (E_T_C of `robot`)
/// meets the flank at (x, z) from `standoff` m in front of it (measured along the normal).
pub fn flange_facing(robot: &Lwr4, flank_y: f64, x: f64, z: f64, standoff: f64) -> Pose {
    let r = flank_facing_rotation(flank_y);
    let axis = r * robot.e_t_c.rotation * Vector3::z();
    let aim = Vector3::new(x, flank_y, z);
    let camera = aim - axis * (standoff / axis.y.abs().max(1e-3));
    let offset = r * robot.e_t_c.translation.vector;
    Pose::from_parts(Translation3::from(camera - offset), r)
}

/// A smooth joint-space motion around `centre`: per joint, two sines of random phase.
#[derive(Debug, Clone, PartialEq)]
pub struct SineSweep {
    centre: [f64; 7],
    waves: [[(f64, f64, f64); 2]; 7],
    glance: Option<Glance>,
}

/// The base joint turns away by `angle` and back, smoothly, between `from_s` and `to_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Glance {
    /// Largest turn [rad].
    pub angle: f64,
    /// Start [s].
    pub from_s: f64,
    /// End [s].
    pub to_s: f64,
}

impl SineSweep {
    /// Amplitudes [rad] per joint, periods drawn in `period_s` [s], phases from `seed`.
    pub fn new(centre: [f64; 7], amplitude: [f64; 7], period_s: (f64, f64), seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut waves = [[(0.0, 0.0, 0.0); 2]; 7];
        for (w, &a) in waves.iter_mut().zip(&amplitude) {
            for (k, wave) in w.iter_mut().enumerate() {
                let period = rng.random_range(period_s.0..period_s.1);
                let phase = rng.random_range(0.0..core::f64::consts::TAU);
                *wave = (a / (k as f64 + 1.0), core::f64::consts::TAU / period, phase);
            }
        }
        SineSweep {
            centre,
            waves,
            glance: None,
        }
    }

    /// The same sweep with a glance away and back added.
    pub fn with_glance(self, glance: Glance) -> Self {
        SineSweep {
            glance: Some(glance),
            ..self
        }
    }

    /// Joint positions at `t` [s].
    pub fn at(&self, t: f64) -> [f64; 7] {
        let mut q = self.centre;
        for (qi, w) in q.iter_mut().zip(&self.waves) {
            *qi += w
                .iter()
                .map(|(a, om, ph)| a * (om * t + ph).sin())
                .sum::<f64>();
        }
        if let Some(g) = self.glance.filter(|g| (g.from_s..g.to_s).contains(&t)) {
            let phase = (t - g.from_s) / (g.to_s - g.from_s);
            q[0] += g.angle * (1.0 - (core::f64::consts::TAU * phase).cos()) / 2.0;
        }
        q
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ik_reaches_a_flank_facing_pose() {
        let robot = Lwr4::default();
        let target = flange_facing(&robot, -0.6, 0.0, 0.7, 0.22);
        let q = reach(&robot, &target).expect("reachable");
        let pose = robot.flange_pose(&JointVector::from(q));
        assert!((pose.translation.vector - target.translation.vector).norm() < 2e-4);
        assert!((pose.rotation.inverse() * target.rotation).angle() < 1e-3);
        // The camera stands 0.22 m off the flank, its optical axis through (x, z) = (0, 0.7).
        let cam = robot.camera_pose(&JointVector::from(q));
        let (c, axis) = (cam.translation.vector, cam.rotation * Vector3::z());
        assert!((c.y - (-0.38)).abs() < 1e-3, "{cam:?}");
        let hit = c + axis * ((-0.6 - c.y) / axis.y);
        assert!((hit - Vector3::new(0.0, -0.6, 0.7)).norm() < 1e-3, "{hit}");
    }

    #[test]
    fn the_sweep_is_smooth_and_centred() {
        let s = SineSweep::new([0.0; 7], [0.1; 7], (2.0, 5.0), 1);
        let (a, b) = (s.at(1.0), s.at(1.0 + 1.0 / 30.0));
        for i in 0..7 {
            assert!((a[i] - b[i]).abs() < 0.15 * core::f64::consts::TAU / 2.0 / 30.0 * 1.5);
            assert!(a[i].abs() <= 0.15 + 1e-12);
        }
    }
}
