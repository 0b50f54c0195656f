//! Precomputed tables of the renderer: the flank texture and the unit sensor-noise table.
//!
//! Both are built once, from the scenario seed, so every frame only looks values up.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// Side of the square, periodic flank texture [texels] (a power of two, for wrapping by mask).
pub const TEXTURE_SIZE: usize = 1024;
/// Edge of one texel on the flank [m]: 0.25 mm, finer than a pixel's footprint beyond 0.22 m
/// at the 880 px focal length of the cell camera. The texture repeats every 0.256 m.
pub const TEXEL_M: f64 = 0.25e-3;
/// Mean grey level of the bare flank (brushed metal) before lighting.
pub const FLANK_MEAN: f32 = 150.0;
/// Entries of the unit-noise table; a frame reads 768 rows of 1024 from random offsets.
pub const NOISE_LEN: usize = 1 << 18;
/// Noise table units per standard deviation: the table holds round(32 g), g ~ N(0, 1),
/// clamped to +-127 (about 4 sigma).
pub const NOISE_UNITS_PER_SIGMA: f32 = 32.0;

/// One octave of periodic value noise: random lattice values every `step` texels, with
/// smoothstep interpolation; `step_x` differs from `step_z` for anisotropic (brushed) streaks.
struct Octave {
    step_x: usize,
    step_z: usize,
    amplitude: f32,
}

/// Brushed metal: long streaks along base X, a fine grain, and broad low-contrast blotches.
const OCTAVES: [Octave; 4] = [
    Octave {
        step_x: 256,
        step_z: 2,
        amplitude: 7.0,
    },
    Octave {
        step_x: 64,
        step_z: 1,
        amplitude: 4.0,
    },
    Octave {
        step_x: 256,
        step_z: 256,
        amplitude: 9.0,
    },
    Octave {
        step_x: 2,
        step_z: 2,
        amplitude: 3.0,
    },
];

fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

/// Builds the `TEXTURE_SIZE`^2 texture, row-major with rows along the flank's Z coordinate.
pub fn flank_texture(seed: u64) -> Vec<u8> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7E47_0F1A_4E00_0001);
    let n = TEXTURE_SIZE;
    let mut acc = vec![FLANK_MEAN; n * n];
    for o in &OCTAVES {
        let (lx, lz) = (n / o.step_x, n / o.step_z);
        let lattice: Vec<f32> = (0..lx * lz)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        for iz in 0..n {
            let (cz, fz) = (
                iz / o.step_z,
                smooth((iz % o.step_z) as f32 / o.step_z as f32),
            );
            let (z0, z1) = (cz % lz, (cz + 1) % lz);
            for ix in 0..n {
                let (cx, fx) = (
                    ix / o.step_x,
                    smooth((ix % o.step_x) as f32 / o.step_x as f32),
                );
                let (x0, x1) = (cx % lx, (cx + 1) % lx);
                let top = lattice[z0 * lx + x0] * (1.0 - fx) + lattice[z0 * lx + x1] * fx;
                let bottom = lattice[z1 * lx + x0] * (1.0 - fx) + lattice[z1 * lx + x1] * fx;
                acc[iz * n + ix] += o.amplitude * (top * (1.0 - fz) + bottom * fz);
            }
        }
    }
    acc.iter()
        .map(|v| v.round().clamp(0.0, 255.0) as u8)
        .collect()
}

/// Builds the unit-noise table (`NOISE_LEN` values plus one row of overlap).
pub fn noise_table(seed: u64) -> Vec<i8> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5E45_0A01_5E00_0002);
    (0..NOISE_LEN + shared_types::samples::IMAGE_WIDTH)
        .map(|_| {
            let g: f32 = StandardNormal.sample(&mut rng);
            (g * NOISE_UNITS_PER_SIGMA).round().clamp(-127.0, 127.0) as i8
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_texture_is_low_contrast_and_seeded() {
        let a = flank_texture(1);
        assert_eq!(a.len(), TEXTURE_SIZE * TEXTURE_SIZE);
        let mean = a.iter().map(|&v| v as f64).sum::<f64>() / a.len() as f64;
        assert!((mean - FLANK_MEAN as f64).abs() < 8.0, "mean {mean}");
        let (lo, hi) = (a.iter().min().unwrap(), a.iter().max().unwrap());
        let bound: f32 = OCTAVES.iter().map(|o| o.amplitude).sum();
        assert!(
            (*lo as f32) >= FLANK_MEAN - bound - 1.0 && (*hi as f32) <= FLANK_MEAN + bound + 1.0
        );
        assert_eq!(a, flank_texture(1));
        assert_ne!(a, flank_texture(2));
    }

    #[test]
    fn the_noise_table_has_unit_sigma_in_its_units() {
        let t = noise_table(3);
        let n = t.len() as f64;
        let mean = t.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = t.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
        let sigma = var.sqrt() / NOISE_UNITS_PER_SIGMA as f64;
        // Standard error of a sample sigma is sigma / sqrt(2n); allow 5 of them, plus the
        // rounding and the 4-sigma clamp (both well under 1 %).
        let tol = 5.0 / (2.0 * n).sqrt() + 0.01;
        assert!((sigma - 1.0).abs() < tol, "sigma {sigma}");
        assert!(
            mean.abs() / (NOISE_UNITS_PER_SIGMA as f64) < 5.0 / n.sqrt(),
            "mean {mean}"
        );
    }
}
