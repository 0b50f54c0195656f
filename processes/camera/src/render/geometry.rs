//! Pinhole geometry of the renderer: projection, image spans of features, the tool cylinder.
//!
//! Frames (DESIGN section 3): C is the camera (z along the optical axis, x to the right, y
//! down the image), B the robot base. A pixel (u, v) has its centre at integer coordinates,
//! as in OpenCV: the point `C_X = (X, Y, Z)` projects to `u = fx X/Z + cx`, `v = fy Y/Z + cy`.

use nalgebra::{Point3, Vector3};
use shared_types::config::CameraConfig;
use shared_types::samples::{IMAGE_HEIGHT, IMAGE_WIDTH};

/// Points closer to the camera plane than this are not projected [m].
pub const NEAR_M: f64 = 1e-3;
/// Pixels added around every feature's span, for its anti-aliased edge [px].
const SPAN_MARGIN_PX: f64 = 2.0;

/// A rectangle of pixels, rows `v0..v1` and columns `u0..u1` (ends excluded).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Span {
    /// First row.
    pub v0: usize,
    /// One past the last row.
    pub v1: usize,
    /// First column.
    pub u0: usize,
    /// One past the last column.
    pub u1: usize,
}

impl Span {
    /// The whole image.
    pub const FULL: Span = Span {
        v0: 0,
        v1: IMAGE_HEIGHT,
        u0: 0,
        u1: IMAGE_WIDTH,
    };

    /// True when row `v` crosses the span.
    pub fn has_row(&self, v: usize) -> bool {
        v >= self.v0 && v < self.v1
    }
}

/// Projects `p` (frame C) to pixel coordinates, or `None` behind [`NEAR_M`].
pub fn project(k: &CameraConfig, p: &Point3<f64>) -> Option<[f64; 2]> {
    (p.z > NEAR_M).then(|| [k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy])
}

/// The pixels that can show a convex body whose hull has the corners `points` (frame C):
/// the bounding box of their projections plus a margin, clipped to the image. `None` when it
/// lies outside the image; the whole image when a corner lies behind the camera plane.
pub fn span_of(k: &CameraConfig, points: impl IntoIterator<Item = Point3<f64>>) -> Option<Span> {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    let mut any_in_front = false;
    let mut any_behind = false;
    for p in points {
        match project(k, &p) {
            Some(px) => {
                any_in_front = true;
                for i in 0..2 {
                    lo[i] = lo[i].min(px[i]);
                    hi[i] = hi[i].max(px[i]);
                }
            }
            None => any_behind = true,
        }
    }
    if any_behind {
        return any_in_front.then_some(Span::FULL);
    }
    let clip = |x: f64, n: usize| (x.max(0.0) as usize).min(n);
    let span = Span {
        u0: clip((lo[0] - SPAN_MARGIN_PX).floor(), IMAGE_WIDTH),
        u1: clip((hi[0] + SPAN_MARGIN_PX).ceil() + 1.0, IMAGE_WIDTH),
        v0: clip((lo[1] - SPAN_MARGIN_PX).floor(), IMAGE_HEIGHT),
        v1: clip((hi[1] + SPAN_MARGIN_PX).ceil() + 1.0, IMAGE_HEIGHT),
    };
    (span.u0 < span.u1 && span.v0 < span.v1).then_some(span)
}

/// Corners of polygons circumscribing circles of `radius` around `centre` in the plane
/// spanned by the orthonormal `e1`, `e2`: their hull contains the disc.
pub fn circle_hull(
    centre: Point3<f64>,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
    radius: f64,
) -> impl Iterator<Item = Point3<f64>> {
    const SIDES: usize = HULL_SIDES;
    let r = radius / (core::f64::consts::PI / SIDES as f64).cos();
    (0..SIDES).map(move |i| {
        let a = i as f64 * core::f64::consts::TAU / SIDES as f64;
        centre + (e1 * a.cos() + e2 * a.sin()) * r
    })
}

/// Corners of a [`circle_hull`].
pub const HULL_SIDES: usize = 16;

/// The outline of a convex body in the image: the convex hull of its corners' projections,
/// so that a row is searched only where the body can be (the tool covers a thin band of its
/// bounding box). Conservative: it contains the body's silhouette.
#[derive(Debug, Clone, Copy)]
pub struct Outline {
    corners: [[f64; 2]; 2 * HULL_SIDES],
    n: usize,
}

impl Outline {
    /// The hull of the projections of `points` (at most `2 * HULL_SIDES`), or `None` when one
    /// lies behind the camera plane (the caller then searches the whole span).
    pub fn of(k: &CameraConfig, points: impl IntoIterator<Item = Point3<f64>>) -> Option<Outline> {
        let mut px = [[0.0; 2]; 2 * HULL_SIDES];
        let mut n = 0;
        for p in points.into_iter().take(px.len()) {
            px[n] = project(k, &p)?;
            n += 1;
        }
        // Andrew's monotone chain.
        let pts = &mut px[..n];
        pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
        let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
            (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
        };
        let mut hull = [[0.0; 2]; 2 * HULL_SIDES + 1];
        let mut h = 0;
        for pass in 0..2 {
            let start = h;
            for i in 0..n {
                let p = if pass == 0 { pts[i] } else { pts[n - 1 - i] };
                while h >= start + 2 && cross(hull[h - 2], hull[h - 1], p) <= 0.0 {
                    h -= 1;
                }
                hull[h] = p;
                h += 1;
            }
            h -= 1;
        }
        let mut corners = [[0.0; 2]; 2 * HULL_SIDES];
        let n = h.min(corners.len());
        corners[..n].copy_from_slice(&hull[..n]);
        Some(Outline { corners, n })
    }

    /// The columns `[u0, u1)` where row `v` may meet the body (a margin included).
    pub fn columns(&self, v: usize) -> Option<(usize, usize)> {
        let y = v as f64;
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for i in 0..self.n {
            let (p, q) = (self.corners[i], self.corners[(i + 1) % self.n]);
            if y < p[1].min(q[1]) || y > p[1].max(q[1]) {
                continue;
            }
            let xs = match q[1] - p[1] {
                dy if dy.abs() < 1e-12 => [p[0], q[0]],
                dy => [p[0] + (y - p[1]) * (q[0] - p[0]) / dy; 2],
            };
            for x in xs {
                (lo, hi) = (lo.min(x), hi.max(x));
            }
        }
        if lo > hi {
            return None;
        }
        let clip = |x: f64| (x.max(0.0) as usize).min(IMAGE_WIDTH);
        Some((
            clip((lo - SPAN_MARGIN_PX).floor()),
            clip((hi + SPAN_MARGIN_PX).ceil() + 1.0),
        ))
    }
}

/// Two unit vectors perpendicular to the unit `axis` and to each other.
pub fn perpendiculars(axis: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if axis.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = axis.cross(&helper).normalize();
    (e1, axis.cross(&e1))
}

/// The tool body as the camera sees it: a solid cylinder, frame C, in f32 for the pixel loop.
#[derive(Debug, Clone, Copy, Default)]
pub struct ToolCylinder {
    /// Centre of the end face (the tool tip) [m].
    pub tip: [f32; 3],
    /// Unit axis, pointing out of the tool (from the flange to the tip).
    pub axis: [f32; 3],
    /// Length from the tip back to the flange [m].
    pub length: f32,
    /// Radius [m].
    pub radius: f32,
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Where a pixel ray meets the tool: its depth and how squarely it faces the ray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolHit {
    /// Depth Z of the hit in frame C [m] (the ray is `s d` with `d.z = 1`, so s is Z).
    pub depth: f32,
    /// |cos| of the angle between the surface normal and the ray, in [0, 1].
    pub facing: f32,
}

impl ToolCylinder {
    /// The nearest hit of the ray `s d` (s > 0, `d = (x_n, y_n, 1)`) with the side or the caps.
    pub fn hit(&self, d: [f32; 3]) -> Option<ToolHit> {
        let (a, p0, r) = (self.axis, self.tip, self.radius);
        let d_len = dot(d, d).sqrt();
        let da = dot(d, a);
        let pa = dot(p0, a);
        let m = [d[0] - da * a[0], d[1] - da * a[1], d[2] - da * a[2]];
        let k = [pa * a[0] - p0[0], pa * a[1] - p0[1], pa * a[2] - p0[2]];
        let (qa, qb, qc) = (dot(m, m), dot(m, k), dot(k, k) - r * r);
        let mut best: Option<ToolHit> = None;
        let disc = qb * qb - qa * qc;
        if qa > 1e-12 && disc >= 0.0 {
            let s = (-qb - disc.sqrt()) / qa;
            let h = s * da - pa;
            if s > 0.0 && h <= 0.0 && h >= -self.length {
                let n = [
                    (s * m[0] + k[0]) / r,
                    (s * m[1] + k[1]) / r,
                    (s * m[2] + k[2]) / r,
                ];
                best = Some(ToolHit {
                    depth: s,
                    facing: (dot(n, d) / d_len).abs().min(1.0),
                });
            }
        }
        if da.abs() > 1e-9 {
            for h in [0.0, -self.length] {
                let s = (pa + h) / da;
                let radial = [
                    s * d[0] - p0[0] - h * a[0],
                    s * d[1] - p0[1] - h * a[1],
                    s * d[2] - p0[2] - h * a[2],
                ];
                let closer = best.is_none_or(|b| s < b.depth);
                if s > 0.0 && closer && dot(radial, radial) <= r * r {
                    best = Some(ToolHit {
                        depth: s,
                        facing: (da / d_len).abs().min(1.0),
                    });
                }
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> CameraConfig {
        CameraConfig {
            fx: 800.0,
            fy: 800.0,
            cx: 512.0,
            cy: 384.0,
        }
    }

    #[test]
    fn spans_contain_the_projected_disc() {
        let k = camera();
        let c = Point3::new(0.01, -0.02, 0.3);
        let (e1, e2) = (Vector3::x(), Vector3::y());
        let span = span_of(&k, circle_hull(c, e1, e2, 0.004)).unwrap();
        for i in 0..360 {
            let a = (i as f64).to_radians();
            let p = c + (e1 * a.cos() + e2 * a.sin()) * 0.004;
            let [u, v] = project(&k, &p).unwrap();
            assert!(
                u >= span.u0 as f64
                    && u < span.u1 as f64
                    && v >= span.v0 as f64
                    && v < span.v1 as f64
            );
        }
        assert!(
            span_of(&k, [Point3::new(5.0, 0.0, 0.3)]).is_none(),
            "outside the image"
        );
        assert_eq!(
            span_of(&k, [Point3::new(0.0, 0.0, -0.3), c]),
            Some(Span::FULL)
        );
    }

    #[test]
    fn a_ray_along_the_axis_hits_the_end_face() {
        let tool = ToolCylinder {
            tip: [0.0, 0.0, 0.2],
            axis: [0.0, 0.0, -1.0],
            length: 0.1,
            radius: 0.007,
        };
        let hit = tool.hit([0.0, 0.0, 1.0]).unwrap();
        assert!((hit.depth - 0.2).abs() < 1e-6 && (hit.facing - 1.0).abs() < 1e-6);
        assert!(tool.hit([0.1, 0.0, 1.0]).is_none());
        // A tool lying across the view: the side is hit at its near surface.
        let across = ToolCylinder {
            tip: [0.05, 0.0, 0.2],
            axis: [1.0, 0.0, 0.0],
            length: 0.1,
            radius: 0.01,
        };
        let hit = across.hit([0.0, 0.0, 1.0]).unwrap();
        assert!((hit.depth - 0.19).abs() < 1e-5, "{hit:?}");
        assert!((hit.facing - 1.0).abs() < 1e-4);
    }
}
