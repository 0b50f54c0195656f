//! Hole detection (paper, IV-B: "Sobel filter, erosion and blob centroids").
//!
//! 1. The frame is halved with a Gaussian pyramid step (`pyrDown`), which also cuts the sensor
//!    noise to about a quarter.
//! 2. A pixel belongs to a hole when it is darker than [`DARK_RATIO`] of the local flank
//!    brightness (a box mean a few hole diameters wide): a ratio, so a gain or a gradient of the
//!    lighting changes nothing.
//! 3. Erosion removes specks and thin dark texture; connected components with stats give blobs.
//! 4. Each blob's centroid goes through q and the calibration onto the flank plane; a blob is a
//!    hole when its area and extent match the hole's projected footprint at that point within
//!    `size_tolerance`, and it fills its bounding box like an ellipse does.
//! 5. The centroid is refined at full resolution: the centroid of the Sobel gradient magnitude
//!    on the hole's rim (sub-pixel, and blind to what lies inside the hole or far outside).
//!
//! Every Mat is allocated once; a steady stream of frames allocates no image buffer.

use crate::error::VisionError;
use crate::geometry::{CameraModel, Footprint, View};
use nalgebra::{Vector2, Vector3};
use opencv::core::{self, Mat, Point, Rect, Scalar, Size, ToInputArray, CV_16S, CV_32S, CV_8U};
use opencv::imgproc;
use opencv::prelude::*;
use shared_types::samples::{CameraImage, IMAGE_HEIGHT, IMAGE_WIDTH};

/// A hole pixel reflects at most this fraction of the light of the flank around it.
pub const DARK_RATIO: f64 = 0.75;
/// The local brightness window spans this many expected hole diameters.
const BACKGROUND_WINDOW_DIAMETERS: f64 = 3.0;
/// An ellipse fills pi/4 of its bounding box; accept down to this (noisy, pixelised edges).
const MIN_FILL: f64 = 0.5;
/// The rim annulus used for refinement, in expected radii.
const RIM_INNER: f64 = 0.5;
const RIM_OUTER: f64 = 1.6;
/// Gradient magnitudes below this fraction of the rim's strongest are ignored in refinement.
const RIM_FLOOR: f64 = 0.1;
/// The 5x5 Sobel smooths as it differentiates: the rim's gradient spans several pixels, so its
/// centroid does not lock onto the pixel grid as a 3x3 one does (0.3 px against 0.05 px).
const SOBEL_KSIZE: i32 = 5;
/// Angular sectors of the rim in refinement (an even number).
const RIM_SECTORS: usize = 32;
/// Largest refinement window side [px] (holes nearer than ~5 cm are not looked for).
const MAX_ROI: i32 = 256;
/// Blobs smaller than this many half-resolution pixels carry no usable centroid.
const MIN_BLOB_AREA: i32 = 4;
/// Most candidate blobs judged per frame (texture cannot make the step unbounded).
pub const MAX_DETECTIONS: usize = 64;

/// One hole seen in one image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// Refined centroid, full resolution [px].
    pub image_point: Vector2<f64>,
    /// Its ray's intersection with the flank, frame B [m].
    pub base_position: Vector3<f64>,
    /// The hole's expected footprint at that point.
    pub footprint: Footprint,
}

/// The detector's buffers, reused frame after frame.
pub struct Detector {
    hole_diameter_m: f64,
    size_tolerance: f64,
    small: Mat,
    background: Mat,
    threshold: Mat,
    mask: Mat,
    eroded: Mat,
    labels: Mat,
    stats: Mat,
    centroids: Mat,
    kernel: Mat,
    grad_x: Mat,
    grad_y: Mat,
    /// This frame's detections.
    pub detections: Vec<Detection>,
}

/// The full-resolution window [`Detector`] refines a hole at `point` with footprint `fp` in:
/// the rim annulus and a pixel of margin. `None` when it leaves the image or exceeds the
/// largest window; a hole there is never detected.
fn refine_window(point: Vector2<f64>, fp: &Footprint) -> Option<Rect> {
    let semi = fp.extent / 2.0;
    let reach = RIM_OUTER * semi.x.max(semi.y);
    let half = reach.ceil() as i32 + 1;
    let (x0, y0) = (point.x.round() as i32 - half, point.y.round() as i32 - half);
    let side = 2 * half + 1;
    let inside = x0 >= 1
        && y0 >= 1
        && x0 + side < IMAGE_WIDTH as i32 - 1
        && y0 + side < IMAGE_HEIGHT as i32 - 1;
    (inside && side <= MAX_ROI).then(|| Rect::new(x0, y0, side, side))
}

/// True when a hole at `point` with footprint `fp`, or anywhere within `margin` px of it, lies
/// where the detector can find it (its refinement window wholly in the image). Elsewhere, not
/// being detected says nothing about a hole.
pub fn detectable(point: Vector2<f64>, fp: &Footprint, margin: f64) -> bool {
    let mut grown = *fp;
    grown.extent += Vector2::repeat(2.0 * margin / RIM_OUTER);
    refine_window(point, &grown).is_some()
}

impl std::fmt::Debug for Detector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Detector")
            .field("hole_diameter_m", &self.hole_diameter_m)
            .field("detections", &self.detections.len())
            .finish()
    }
}

impl Detector {
    /// A detector for holes of `hole_diameter_m`, sizes within `size_tolerance`.
    pub fn new(hole_diameter_m: f64, size_tolerance: f64) -> Result<Detector, VisionError> {
        let half = Size::new(IMAGE_WIDTH as i32 / 2, IMAGE_HEIGHT as i32 / 2);
        let zeros = |ty| Mat::new_size_with_default(half, ty, Scalar::all(0.0));
        let roi = Size::new(MAX_ROI, MAX_ROI);
        Ok(Detector {
            hole_diameter_m,
            size_tolerance,
            small: zeros(CV_8U)?,
            background: zeros(CV_8U)?,
            threshold: zeros(CV_8U)?,
            mask: zeros(CV_8U)?,
            eroded: zeros(CV_8U)?,
            labels: zeros(CV_32S)?,
            stats: Mat::default(),
            centroids: Mat::default(),
            kernel: imgproc::get_structuring_element(
                imgproc::MORPH_RECT,
                Size::new(3, 3),
                Point::new(-1, -1),
            )?,
            grad_x: Mat::new_size_with_default(roi, CV_16S, Scalar::all(0.0))?,
            grad_y: Mat::new_size_with_default(roi, CV_16S, Scalar::all(0.0))?,
            detections: Vec::with_capacity(MAX_DETECTIONS),
        })
    }

    /// The half-resolution frame of the last [`Detector::detect`] call (for patch sampling).
    pub fn small(&self) -> &Mat {
        &self.small
    }

    /// Finds the holes in a camera image through `model`'s view at its capture; fills
    /// `self.detections` and returns the view.
    pub fn detect_image(
        &mut self,
        image: &CameraImage,
        model: &CameraModel,
    ) -> Result<View, VisionError> {
        let view = model.view(&image.q_at_capture);
        let frame = Mat::new_rows_cols_with_data::<u8>(
            IMAGE_HEIGHT as i32,
            IMAGE_WIDTH as i32,
            &image.pixels,
        )?;
        self.detect(&frame, &image.pixels, &view)?;
        Ok(view)
    }

    /// Finds the holes in `frame` (1024x768 mono8) seen from `view`; fills `self.detections`.
    pub fn detect(
        &mut self,
        frame: &(impl MatTraitConst + ToInputArray),
        pixels: &[u8],
        view: &View,
    ) -> Result<(), VisionError> {
        self.detections.clear();
        imgproc::pyr_down(
            frame,
            &mut self.small,
            Size::new(0, 0),
            core::BORDER_REFLECT_101,
        )?;
        let Some(nominal) = self.nominal_diameter(view) else {
            return Ok(()); // the camera does not see the flank plane
        };
        let window = odd_window(BACKGROUND_WINDOW_DIAMETERS * nominal / 2.0);
        imgproc::box_filter(
            &self.small,
            &mut self.background,
            -1,
            Size::new(window, window),
            Point::new(-1, -1),
            true,
            core::BORDER_REPLICATE,
        )?;
        self.background
            .convert_to(&mut self.threshold, CV_8U, DARK_RATIO, 0.0)?;
        core::compare(&self.small, &self.threshold, &mut self.mask, core::CMP_LT)?;
        imgproc::erode(
            &self.mask,
            &mut self.eroded,
            &self.kernel,
            Point::new(-1, -1),
            1,
            core::BORDER_CONSTANT,
            Scalar::all(0.0),
        )?;
        // BBDT: a block-based labelling that, with stats, runs at about twice the speed of
        // the default on these sparse masks (measured: 0.4 against 0.8-1.1 ms on one core).
        let n = imgproc::connected_components_with_stats_with_algorithm(
            &self.eroded,
            &mut self.labels,
            &mut self.stats,
            &mut self.centroids,
            8,
            CV_32S,
            imgproc::CCL_BBDT,
        )?;
        for label in 1..n {
            if self.detections.len() == MAX_DETECTIONS {
                break;
            }
            if let Some(d) = self.judge_blob(label, frame, pixels, view)? {
                self.detections.push(d);
            }
        }
        Ok(())
    }

    /// The hole diameter [full px] where the optical axis (else an image corner) meets the flank.
    fn nominal_diameter(&self, view: &View) -> Option<f64> {
        let (w, h) = (IMAGE_WIDTH as f64, IMAGE_HEIGHT as f64);
        [(w / 2.0, h / 2.0), (0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
            .iter()
            .filter_map(|&(u, v)| view.pixel_to_flank(u, v))
            .filter_map(|b| view.footprint(&b, self.hole_diameter_m))
            .map(|f| f.diameter)
            .next()
    }

    fn judge_blob(
        &mut self,
        label: i32,
        frame: &(impl MatTraitConst + ToInputArray),
        pixels: &[u8],
        view: &View,
    ) -> Result<Option<Detection>, VisionError> {
        let stat = |c: i32| -> Result<i32, VisionError> { Ok(*self.stats.at_2d::<i32>(label, c)?) };
        let (left, top) = (stat(imgproc::CC_STAT_LEFT)?, stat(imgproc::CC_STAT_TOP)?);
        let (width, height) = (
            stat(imgproc::CC_STAT_WIDTH)?,
            stat(imgproc::CC_STAT_HEIGHT)?,
        );
        let area = stat(imgproc::CC_STAT_AREA)?;
        let (sw, sh) = (self.small.cols(), self.small.rows());
        if area < MIN_BLOB_AREA || left == 0 || top == 0 || left + width >= sw || top + height >= sh
        {
            return Ok(None); // too small to measure, or cut by the image border
        }
        let cx = *self.centroids.at_2d::<f64>(label, 0)?;
        let cy = *self.centroids.at_2d::<f64>(label, 1)?;
        // pyrDown puts half-resolution pixel i on full-resolution pixel 2i.
        let coarse = Vector2::new(2.0 * cx, 2.0 * cy);
        let Some(b_x) = view.pixel_to_flank(coarse.x, coarse.y) else {
            return Ok(None);
        };
        let Some(fp) = view.footprint(&b_x, self.hole_diameter_m) else {
            return Ok(None);
        };
        if !self.size_matches(area, width, height, &fp) {
            return Ok(None);
        }
        let Some(image_point) = self.refine(frame, pixels, coarse, &fp)? else {
            return Ok(None);
        };
        let Some(base_position) = view.pixel_to_flank(image_point.x, image_point.y) else {
            return Ok(None);
        };
        Ok(Some(Detection {
            image_point,
            base_position,
            footprint: fp,
        }))
    }

    /// Area and extent of an eroded blob [half px] against the footprint [full px].
    fn size_matches(&self, area: i32, width: i32, height: i32, fp: &Footprint) -> bool {
        let (lo, hi) = (1.0 - self.size_tolerance, 1.0 + self.size_tolerance);
        // Half resolution, less the one pixel the 3x3 erosion takes off the rim.
        let radius = fp.diameter / 4.0 - 1.0;
        if radius < 1.0 {
            return false;
        }
        let expected = std::f64::consts::PI * radius * radius;
        let ratio = area as f64 / expected;
        let fill = area as f64 / (width * height) as f64;
        let extent_ok = (width as f64) <= hi * (fp.extent.x / 2.0) + 2.0
            && (height as f64) <= hi * (fp.extent.y / 2.0) + 2.0;
        ratio >= lo * lo && ratio <= hi * hi && fill >= MIN_FILL && extent_ok
    }

    /// Sub-pixel centre: centroid of the Sobel gradient magnitude on the rim annulus, at full
    /// resolution. `None` when the window leaves the image or the blob is not darker than its
    /// surroundings.
    fn refine(
        &mut self,
        frame: &(impl MatTraitConst + ToInputArray),
        pixels: &[u8],
        coarse: Vector2<f64>,
        fp: &Footprint,
    ) -> Result<Option<Vector2<f64>>, VisionError> {
        let Some(rect) = refine_window(coarse, fp) else {
            return Ok(None);
        };
        let semi = fp.extent / 2.0;
        let side = rect.width;
        let src = frame.roi(rect)?;
        let out = Rect::new(0, 0, side, side);
        let mut gx = self.grad_x.roi_mut(out)?;
        imgproc::sobel(
            &src,
            &mut gx,
            CV_16S,
            1,
            0,
            SOBEL_KSIZE,
            1.0,
            0.0,
            core::BORDER_DEFAULT,
        )?;
        let mut gy = self.grad_y.roi_mut(out)?;
        imgproc::sobel(
            &src,
            &mut gy,
            CV_16S,
            0,
            1,
            SOBEL_KSIZE,
            1.0,
            0.0,
            core::BORDER_DEFAULT,
        )?;
        drop((gx, gy));
        if !is_darker_inside(pixels, coarse, semi) {
            return Ok(None);
        }
        self.rim_centroid(rect, coarse, semi)
    }

    /// The rim's centre: the gradient-weighted rim point of each of [`RIM_SECTORS`] angular
    /// sectors, then the mean of the midpoints of opposite sectors (a projected circle is
    /// centrally symmetric). Weighting within a sector only, so a flank brighter on one side
    /// (texture, a lighting gradient) does not pull the centre; twice, from the coarse centre.
    fn rim_centroid(
        &self,
        rect: Rect,
        coarse: Vector2<f64>,
        semi: Vector2<f64>,
    ) -> Result<Option<Vector2<f64>>, VisionError> {
        let peak = self.rim_peak(rect, coarse, semi)?;
        let floor = RIM_FLOOR * peak as f64;
        let mut centre = coarse;
        for _ in 0..2 {
            let mut sectors = [(0.0f64, 0.0f64, 0.0f64); RIM_SECTORS];
            for r in 0..rect.height {
                let (gx, gy) = (self.grad_x.at_row::<i16>(r)?, self.grad_y.at_row::<i16>(r)?);
                let y = (rect.y + r) as f64;
                for c in 0..rect.width as usize {
                    let x = (rect.x + c as i32) as f64;
                    let m = (gx[c].unsigned_abs() as f64) + (gy[c].unsigned_abs() as f64);
                    let (dx, dy) = ((x - centre.x) / semi.x, (y - centre.y) / semi.y);
                    let d2 = dx * dx + dy * dy;
                    if m > floor && (RIM_INNER * RIM_INNER..=RIM_OUTER * RIM_OUTER).contains(&d2) {
                        let k = sector(dx, dy);
                        let w = m - floor;
                        sectors[k].0 += w;
                        sectors[k].1 += w * x;
                        sectors[k].2 += w * y;
                    }
                }
            }
            let (mut sum, mut n) = (Vector2::zeros(), 0);
            for k in 0..RIM_SECTORS / 2 {
                let (a, b) = (sectors[k], sectors[k + RIM_SECTORS / 2]);
                if a.0 > 0.0 && b.0 > 0.0 {
                    sum += Vector2::new(a.1 / a.0 + b.1 / b.0, a.2 / a.0 + b.2 / b.0) / 2.0;
                    n += 1;
                }
            }
            if n < RIM_SECTORS / 4 {
                return Ok(None); // no closed rim: not a hole
            }
            centre = sum / n as f64;
        }
        Ok(Some(centre))
    }

    /// The strongest gradient magnitude on the rim annulus.
    fn rim_peak(
        &self,
        rect: Rect,
        coarse: Vector2<f64>,
        semi: Vector2<f64>,
    ) -> Result<i32, VisionError> {
        let mut peak = 0i32;
        for r in 0..rect.height {
            let (gx, gy) = (self.grad_x.at_row::<i16>(r)?, self.grad_y.at_row::<i16>(r)?);
            let y = (rect.y + r) as f64;
            for c in 0..rect.width as usize {
                let x = (rect.x + c as i32) as f64;
                let (dx, dy) = ((x - coarse.x) / semi.x, (y - coarse.y) / semi.y);
                if (RIM_INNER * RIM_INNER..=RIM_OUTER * RIM_OUTER).contains(&(dx * dx + dy * dy)) {
                    peak = peak.max(gx[c].unsigned_abs() as i32 + gy[c].unsigned_abs() as i32);
                }
            }
        }
        Ok(peak)
    }
}

/// The rim sector of direction (dx, dy), from the "diamond angle" (a monotonic stand-in for
/// atan2 in [0, 4) without trigonometry): opposite directions land `RIM_SECTORS / 2` apart.
fn sector(dx: f64, dy: f64) -> usize {
    let s = dx.abs() + dy.abs();
    if s == 0.0 {
        return 0;
    }
    let a = match (dx >= 0.0, dy >= 0.0) {
        (true, true) => dy / s,
        (false, true) => 1.0 - dx / s,
        (false, false) => 2.0 - dy / s,
        (true, false) => 3.0 + dx / s,
    };
    ((a / 4.0 * RIM_SECTORS as f64) as usize).min(RIM_SECTORS - 1)
}

/// True when the hole's inner disc is darker than [`DARK_RATIO`] of the ring just outside it.
fn is_darker_inside(pixels: &[u8], c: Vector2<f64>, semi: Vector2<f64>) -> bool {
    let (mut inner, mut n_inner, mut outer, mut n_outer) = (0u64, 0u64, 0u64, 0u64);
    let reach = (RIM_OUTER * semi.x.max(semi.y)).ceil() as i64;
    let (cx, cy) = (c.x.round() as i64, c.y.round() as i64);
    for y in (cy - reach)..=(cy + reach) {
        for x in (cx - reach)..=(cx + reach) {
            let (dx, dy) = ((x as f64 - c.x) / semi.x, (y as f64 - c.y) / semi.y);
            let d2 = dx * dx + dy * dy;
            let v = pixels[y as usize * IMAGE_WIDTH + x as usize] as u64;
            if d2 <= 0.36 {
                inner += v;
                n_inner += 1;
            } else if (1.69..=RIM_OUTER * RIM_OUTER).contains(&d2) {
                outer += v;
                n_outer += 1;
            }
        }
    }
    n_inner > 0
        && n_outer > 0
        && (inner as f64 / n_inner as f64) < DARK_RATIO * (outer as f64 / n_outer as f64)
}

/// An odd box side [half px] for a window of `size` half pixels, within [9, 151].
fn odd_window(size: f64) -> i32 {
    let s = (size.round() as i32).clamp(9, 151);
    s | 1
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{bytes, disc, textured_flank, view_facing_flank};

    const DEPTH: f64 = 0.25;
    /// Projected diameter of an 8 mm hole at DEPTH on the optical axis [px].
    const D_PX: f64 = 880.0 * 0.008 / DEPTH;

    fn detect(frame: &Mat) -> Vec<Detection> {
        let view = view_facing_flank(DEPTH, 0.0, 0.5);
        let mut d = Detector::new(0.008, 0.4).unwrap();
        d.detect(frame, bytes(frame), &view).unwrap();
        d.detections.clone()
    }

    fn nearest(found: &[Detection], x: f64, y: f64) -> Option<(f64, Detection)> {
        found
            .iter()
            .map(|d| ((d.image_point - Vector2::new(x, y)).norm(), *d))
            .min_by(|a, b| a.0.total_cmp(&b.0))
    }

    const HOLES: [(f64, f64); 4] = [
        (300.3, 250.7),
        (640.55, 410.2),
        (512.9, 384.15),
        (800.1, 600.6),
    ];

    #[test]
    fn centroids_are_sub_pixel_on_a_textured_flank() {
        let mut frame = textured_flank(150.0, 3.0, 7);
        for &(x, y) in &HOLES {
            disc(&mut frame, x, y, D_PX / 2.0, 20.0);
        }
        let found = detect(&frame);
        assert_eq!(found.len(), HOLES.len(), "{found:?}");
        let view = view_facing_flank(DEPTH, 0.0, 0.5);
        for &(x, y) in &HOLES {
            let (err, d) = nearest(&found, x, y).unwrap();
            // A tenth of a pixel is 0.03 mm on the flank at this depth.
            assert!(
                err < 0.15,
                "({x}, {y}): {err} px off, at {:?}",
                d.image_point
            );
            let b_x = view.pixel_to_flank(x, y).unwrap();
            assert!((d.base_position - b_x).norm() < 1e-4);
            assert!((d.footprint.diameter - D_PX).abs() < 0.02 * D_PX);
        }
    }

    #[test]
    fn dark_blobs_of_other_sizes_are_not_holes() {
        let mut frame = textured_flank(150.0, 3.0, 8);
        disc(&mut frame, 300.0, 300.0, D_PX / 2.0, 20.0);
        disc(&mut frame, 600.0, 300.0, D_PX / 5.0, 20.0); // a 3 mm speck
        disc(&mut frame, 600.0, 550.0, D_PX * 1.2, 20.0); // a 19 mm hole
        let found = detect(&frame);
        assert_eq!(found.len(), 1, "{found:?}");
        assert!(nearest(&found, 300.0, 300.0).unwrap().0 < 0.3);
    }

    #[test]
    fn a_dim_uneven_light_and_noise_do_not_hide_holes() {
        let mut frame = textured_flank(150.0, 0.0, 9);
        for &(x, y) in &HOLES {
            disc(&mut frame, x, y, D_PX / 2.0, 20.0);
        }
        // Light falling from 0.5 to 0.15 of nominal across the image, then 6 levels of noise.
        let mut lit = Mat::default();
        let mut ramp =
            Mat::new_rows_cols_with_default(768, 1024, core::CV_32F, Scalar::all(0.0)).unwrap();
        for v in 0..768 {
            for u in 0..1024 {
                *ramp.at_2d_mut::<f32>(v, u).unwrap() = 0.5 - 0.35 * u as f32 / 1023.0;
            }
        }
        let mut f32_frame = Mat::default();
        frame
            .convert_to(&mut f32_frame, core::CV_32F, 1.0, 0.0)
            .unwrap();
        core::multiply(&f32_frame, &ramp, &mut lit, 1.0, -1).unwrap();
        let mut noise =
            Mat::new_rows_cols_with_default(768, 1024, core::CV_32F, Scalar::all(0.0)).unwrap();
        core::randn(&mut noise, &Scalar::all(0.0), &Scalar::all(6.0)).unwrap();
        let mut noisy = Mat::default();
        core::add(&lit, &noise, &mut noisy, &core::no_array(), -1).unwrap();
        let mut out = Mat::default();
        noisy.convert_to(&mut out, CV_8U, 1.0, 0.0).unwrap();
        let found = detect(&out);
        for &(x, y) in &HOLES {
            let (err, _) = nearest(&found, x, y).expect("detected");
            assert!(err < 0.5, "({x}, {y}): {err} px");
        }
        assert_eq!(found.len(), HOLES.len());
    }

    #[test]
    fn a_flank_out_of_sight_yields_nothing() {
        let frame = textured_flank(150.0, 3.0, 10);
        let view = view_facing_flank(-0.2, 0.0, 0.5); // the flank behind the camera
        let mut d = Detector::new(0.008, 0.4).unwrap();
        d.detect(&frame, bytes(&frame), &view).unwrap();
        assert!(d.detections.is_empty());
    }
}

#[cfg(test)]
mod sector_tests {
    use super::*;

    #[test]
    fn opposite_directions_fall_in_opposite_sectors() {
        for i in 0..360 {
            let a = (i as f64 + 0.3).to_radians();
            let (k, opposite) = (sector(a.cos(), a.sin()), sector(-a.cos(), -a.sin()));
            assert_eq!((k + RIM_SECTORS / 2) % RIM_SECTORS, opposite, "{i} deg");
        }
    }
}
