//! Hole patches and their normalised cross-correlation (paper, IV-B: "an inserted screw shows
//! up as a drop in the normalised correlation of a hole patch between two consecutive images").
//!
//! A patch is [`PATCH_SIDE`]^2 samples spanning [`PATCH_DIAMETERS`] projected hole diameters
//! plus the distance from the hole's image point to where a screw's tip would appear (the tip
//! stands out of the flank, so off the optical axis it shows beside the hole). The patches of
//! two images thus cover the same piece of flank whatever the camera's distance. The NCC is
//! taken over the screw's region (the hole, the shaft's path to the tip, the tip and their
//! rim), where a screw changes the picture, not over the flank texture around it. NCC is
//! blind to gain and offset, so lighting changes do not move it; the region's brightness over
//! the flank's says whether a change made it brighter, as a screw does.

use nalgebra::Vector2;

/// Samples per patch side.
pub const PATCH_SIDE: usize = 32;
/// Patch side in projected hole diameters: the hole, its rim and a ring of flank.
pub const PATCH_DIAMETERS: f64 = 2.5;

/// A grey image borrowed for sampling.
#[derive(Debug, Clone, Copy)]
pub struct GreyImage<'a> {
    /// Row-major pixels.
    pub pixels: &'a [u8],
    /// Width [px].
    pub width: usize,
    /// Height [px].
    pub height: usize,
    /// Bytes per row.
    pub stride: usize,
}

impl GreyImage<'_> {
    fn bilinear(&self, x: f64, y: f64) -> f32 {
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let p = |xx: usize, yy: usize| self.pixels[yy * self.stride + xx] as f32;
        let top = p(x0, y0) * (1.0 - fx) + p(x0 + 1, y0) * fx;
        let bottom = p(x0, y0 + 1) * (1.0 - fx) + p(x0 + 1, y0 + 1) * fx;
        top * (1.0 - fy) + bottom * fy
    }
}

/// Where a hole and the tip of a screw in it would appear in one image [full px].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spot {
    /// Image point of the hole centre.
    pub hole: Vector2<f64>,
    /// Image point of the tip of a screw in it.
    pub tip: Vector2<f64>,
    /// Projected hole diameter.
    pub hole_diameter: f64,
    /// Projected screw diameter.
    pub screw_diameter: f64,
}

impl Spot {
    /// The patch's centre and side [full px]: centred between hole and tip, spanning
    /// [`PATCH_DIAMETERS`] hole diameters plus their distance.
    pub fn patch_square(&self) -> (Vector2<f64>, f64) {
        let centre = (self.hole + self.tip) / 2.0;
        let side = PATCH_DIAMETERS * self.hole_diameter + (self.tip - self.hole).norm();
        (centre, side)
    }

    /// True when the patch lies wholly inside a `width` x `height` frame [full px].
    pub fn fits(&self, width: usize, height: usize) -> bool {
        let (c, side) = self.patch_square();
        let h = side / 2.0 + 2.0;
        c.x - h >= 0.0 && c.y - h >= 0.0 && c.x + h < width as f64 && c.y + h < height as f64
    }
}

/// The screw's region in a patch, in sample coordinates: the segment from the hole centre to
/// the tip's image point, widened by the hole radius (hole, shaft and tip all lie in it).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Capsule {
    a: (f64, f64),
    b: (f64, f64),
    r: f64,
}

impl Capsule {
    /// Distance from the segment, in hole radii.
    fn reach(&self, x: f64, y: f64) -> f64 {
        let (ex, ey) = (self.b.0 - self.a.0, self.b.1 - self.a.1);
        let len2 = ex * ex + ey * ey;
        let t = if len2 > 0.0 {
            (((x - self.a.0) * ex + (y - self.a.1) * ey) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (x - self.a.0 - t * ex).hypot(y - self.a.1 - t * ey) / self.r
    }
}

/// Samples within this many hole radii of the screw's segment are correlated: the hole, the
/// shaft, the tip and the rim around them, without the flank texture further out.
pub const NCC_REACH: f64 = 1.3;

/// One hole patch (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Patch {
    /// Samples, row-major.
    pub samples: [f32; PATCH_SIDE * PATCH_SIDE],
    /// Distance of each sample from the screw's segment [hole radii].
    reach: [f32; PATCH_SIDE * PATCH_SIDE],
    /// Hole centre [samples].
    hole: (f64, f64),
    /// Hole radius [samples].
    hole_radius: f64,
    /// [`Patch::hole_level`], computed when sampled.
    level: f64,
}

impl Default for Patch {
    fn default() -> Self {
        Patch {
            samples: [0.0; PATCH_SIDE * PATCH_SIDE],
            reach: [0.0; PATCH_SIDE * PATCH_SIDE],
            hole: (0.0, 0.0),
            hole_radius: 1.0,
            level: 1.0,
        }
    }
}

/// Why a patch could not be sampled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PatchMiss {
    /// Part of the patch lies outside the image.
    OutOfImage,
}

impl Patch {
    /// Samples the patch of `spot` from `half`, the pyrDown image of the frame: its Gaussian
    /// cuts the sensor noise to about a quarter, and a hole spans at least a few of its pixels
    /// wherever it is detected. The patch is centred between hole and tip.
    pub fn sample(&mut self, half: &GreyImage<'_>, spot: &Spot) -> Result<(), PatchMiss> {
        let (centre_full, side_full) = spot.patch_square();
        let step_full = side_full / PATCH_SIDE as f64;
        let mid = (PATCH_SIDE as f64 - 1.0) / 2.0;
        let to_samples = |p: Vector2<f64>| {
            let o = (p - centre_full) / step_full;
            (o.x + mid, o.y + mid)
        };
        let capsule = Capsule {
            a: to_samples(spot.hole),
            b: to_samples(spot.tip),
            r: spot.hole_diameter / 2.0 / step_full,
        };
        self.hole = capsule.a;
        self.hole_radius = capsule.r;
        let step = step_full / 2.0;
        let origin = centre_full / 2.0 - Vector2::repeat(step * mid);
        let last = origin + Vector2::repeat(step * (PATCH_SIDE as f64 - 1.0));
        if origin.x < 0.0
            || origin.y < 0.0
            || last.x >= (half.width - 1) as f64
            || last.y >= (half.height - 1) as f64
        {
            return Err(PatchMiss::OutOfImage);
        }
        for r in 0..PATCH_SIDE {
            let y = origin.y + r as f64 * step;
            for col in 0..PATCH_SIDE {
                let x = origin.x + col as f64 * step;
                let i = r * PATCH_SIDE + col;
                self.samples[i] = half.bilinear(x, y);
                self.reach[i] = capsule.reach(col as f64, r as f64) as f32;
            }
        }
        self.level = self.measure_level();
        Ok(())
    }

    /// Normalised cross-correlation with `other` over the screw's region (samples within
    /// [`NCC_REACH`] hole radii of it in both), in [-1, 1]; 1 for a flat pair (nothing to
    /// compare, nothing changed), 0 when only one of them is flat.
    pub fn ncc(&self, other: &Patch) -> f64 {
        let limit = NCC_REACH as f32;
        let pairs = || {
            self.samples
                .iter()
                .zip(&other.samples)
                .zip(self.reach.iter().zip(&other.reach))
                .filter(move |(_, (ra, rb))| **ra <= limit && **rb <= limit)
                .map(|((a, b), _)| (*a as f64, *b as f64))
        };
        let (mut n, mut sa, mut sb) = (0.0f64, 0.0f64, 0.0f64);
        for (a, b) in pairs() {
            n += 1.0;
            sa += a;
            sb += b;
        }
        if n < 2.0 {
            return 1.0;
        }
        let (ma, mb) = (sa / n, sb / n);
        let (mut sab, mut saa, mut sbb) = (0.0f64, 0.0f64, 0.0f64);
        for (a, b) in pairs() {
            let (da, db) = (a - ma, b - mb);
            sab += da * db;
            saa += da * da;
            sbb += db * db;
        }
        const FLAT: f64 = 1e-6;
        match (saa / n < FLAT, sbb / n < FLAT) {
            (true, true) => 1.0,
            (true, false) | (false, true) => 0.0,
            _ => (sab / (saa * sbb).sqrt()).clamp(-1.0, 1.0),
        }
    }

    /// The hole's mean brightness over the flank's: the samples within one hole radius of its
    /// centre against those beyond 1.6 hole radii of the screw's region. About 0.15 for an
    /// empty hole; whatever fills it (the tip head-on, the shaft seen obliquely) raises it; a
    /// lighting gain cancels.
    pub fn hole_level(&self) -> f64 {
        self.level
    }

    fn measure_level(&self) -> f64 {
        let (mut hole, mut nh) = (0.0f64, 0u32);
        let mut flank = [0.0f32; PATCH_SIDE * PATCH_SIDE];
        let mut nf = 0;
        for (i, (&v, &reach)) in self.samples.iter().zip(&self.reach).enumerate() {
            let (x, y) = ((i % PATCH_SIDE) as f64, (i / PATCH_SIDE) as f64);
            if (x - self.hole.0).hypot(y - self.hole.1) <= self.hole_radius {
                hole += v as f64;
                nh += 1;
            } else if reach >= 1.6 {
                flank[nf] = v;
                nf += 1;
            }
        }
        // The median: the tool or a neighbouring hole at the patch's edge does not move it.
        let flank = match nf {
            0 => 0.0,
            _ => *flank[..nf].select_nth_unstable_by(nf / 2, f32::total_cmp).1 as f64,
        };
        if nh == 0 || flank <= 0.5 {
            return 1.0; // nothing to tell
        }
        (hole / nh as f64) / flank
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spot(at: f64, d: f64) -> Spot {
        let c = Vector2::new(at, at);
        Spot {
            hole: c,
            tip: c,
            hole_diameter: d,
            screw_diameter: d / 2.0,
        }
    }

    fn disc_image(w: usize, h: usize, c: (f64, f64), r: f64, inside: u8, outside: u8) -> Vec<u8> {
        let mut px = vec![outside; w * h];
        for y in 0..h {
            for x in 0..w {
                if (x as f64 - c.0).hypot(y as f64 - c.1) <= r {
                    px[y * w + x] = inside;
                }
            }
        }
        px
    }

    #[test]
    fn ncc_ignores_gain_and_offset_and_drops_when_the_pattern_changes() {
        let px = disc_image(200, 200, (100.0, 100.0), 12.0, 40, 200);
        let img = GreyImage {
            pixels: &px,
            width: 200,
            height: 200,
            stride: 200,
        };
        let mut a = Patch::default();
        a.sample(&img, &spot(200.0, 48.0)).unwrap();
        let dim: Vec<u8> = px.iter().map(|&v| (v as f64 * 0.3 + 5.0) as u8).collect();
        let dimg = GreyImage {
            pixels: &dim,
            ..img
        };
        let mut b = Patch::default();
        b.sample(&dimg, &spot(200.0, 48.0)).unwrap();
        assert!(a.ncc(&b) > 0.99, "{}", a.ncc(&b));
        assert!((a.hole_level() - 0.2).abs() < 0.03, "{}", a.hole_level());
        // A bright tip in the middle of the hole.
        let mut tip = px.clone();
        for y in 94..106 {
            for x in 94..106 {
                tip[y * 200 + x] = 230;
            }
        }
        let timg = GreyImage {
            pixels: &tip,
            ..img
        };
        let mut c = Patch::default();
        c.sample(&timg, &spot(200.0, 48.0)).unwrap();
        assert!(a.ncc(&c) < 0.8, "{}", a.ncc(&c));
        assert!(c.hole_level() > a.hole_level() + 0.3);
    }

    #[test]
    fn a_patch_leaving_the_image_is_refused() {
        let px = vec![0u8; 100 * 100];
        let img = GreyImage {
            pixels: &px,
            width: 100,
            height: 100,
            stride: 100,
        };
        let mut p = Patch::default();
        assert_eq!(
            p.sample(&img, &spot(20.0, 40.0)),
            Err(PatchMiss::OutOfImage)
        );
    }
}
