//! The camera model of one image: pixels to rays to the flank plane and back, the footprint of a
//! hole in the image and the silhouette of the tool (paper, section IV-B: "the centroids are
//! projected into the base frame using q and the known flank distance").
//!
//! Everything here uses the cell config's *coarse* calibration (E_T_C, E_T_tool, intrinsics) and
//! flank distance: that is all a real cell knows. Frames follow DESIGN section 3: `b_t_c` maps
//! points of C into B; C has z along the optical axis, x to the right and y down in the image.

use nalgebra::{Point3, Vector2, Vector3};
use shared_types::config::{CameraConfig, CellConfig};
use shared_types::robot::{JointVector, Lwr4, Pose};

/// Points on a projected circle; 16 keep the polygon area within 2.6 % of the ellipse's.
const CIRCLE_POINTS: usize = 16;

/// Pinhole intrinsics [px]: the config's `[camera]`, which also projects.
pub type Intrinsics = CameraConfig;

/// What the cell knows of its camera, tool and flank: the robot model with the calibrated mounts,
/// the intrinsics and the flank plane `y = flank_y` in B.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraModel {
    /// LWR IV with E_T_C and E_T_tool.
    pub robot: Lwr4,
    /// Pinhole intrinsics.
    pub intrinsics: Intrinsics,
    /// Signed flank position along base Y [m].
    pub flank_y: f64,
    /// Tool body diameter [m].
    pub tool_diameter_m: f64,
}

impl CameraModel {
    /// The model the cell config describes (coarse calibration).
    pub fn from_config(config: &CellConfig) -> CameraModel {
        CameraModel {
            robot: Lwr4::from_config(config),
            intrinsics: config.camera,
            flank_y: config.flank.distance_m,
            tool_diameter_m: config.vision.tool_diameter_m,
        }
    }

    /// The view of the image captured at `q` [rad] (forward kinematics, `B_T_C = B_T_E E_T_C`).
    pub fn view(&self, q: &[f64; 7]) -> View {
        let q = JointVector::from(*q);
        let b_t_e = self.robot.flange_pose(&q);
        let b_t_c = b_t_e * self.robot.e_t_c;
        View {
            b_t_c,
            c_t_b: b_t_c.inverse(),
            c_t_tool: b_t_c.inverse() * b_t_e * self.robot.e_t_tool,
            c_t_e: b_t_c.inverse() * b_t_e,
            intrinsics: self.intrinsics,
            flank_y: self.flank_y,
            tool_radius: self.tool_diameter_m / 2.0,
        }
    }
}

/// The projection of a hole-sized circle on the flank [full-resolution px].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Footprint {
    /// Area of the projected circle [px^2].
    pub area: f64,
    /// Widest extent along the image x and y axes [px].
    pub extent: Vector2<f64>,
    /// Diameter of the circle of the same area [px].
    pub diameter: f64,
}

/// The camera pose and intrinsics of one image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// Camera pose `B_T_C`.
    pub b_t_c: Pose,
    /// Its inverse `C_T_B`.
    pub c_t_b: Pose,
    /// The tool tip frame in C, `C_T_tool`.
    pub c_t_tool: Pose,
    /// The flange in C, `C_T_E`.
    pub c_t_e: Pose,
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Flank plane `y = flank_y` in B [m].
    pub flank_y: f64,
    /// Tool radius [m].
    pub tool_radius: f64,
}

impl View {
    /// Intersects the ray through pixel `(u, v)` with the flank plane: `B_X` [m], or `None` when
    /// the plane is behind the camera or parallel to the ray.
    pub fn pixel_to_flank(&self, u: f64, v: f64) -> Option<Vector3<f64>> {
        let k = &self.intrinsics;
        let ray_c = Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
        let dir = self.b_t_c.rotation * ray_c;
        let origin = self.b_t_c.translation.vector;
        if dir.y.abs() < 1e-12 {
            return None;
        }
        // ray_c has z = 1, so s is also the depth C_Z of the intersection.
        let s = (self.flank_y - origin.y) / dir.y;
        (s > CameraConfig::NEAR_PLANE_M).then(|| origin + dir * s)
    }

    /// Unit normal of the flank towards the robot (screws protrude along it), frame B.
    pub fn flank_normal(&self) -> Vector3<f64> {
        Vector3::new(0.0, -self.flank_y.signum(), 0.0)
    }

    /// Projects `C_X` [m] to the image [px]; `None` behind the near plane.
    pub fn project_camera_point(&self, c_x: &Vector3<f64>) -> Option<Vector2<f64>> {
        self.intrinsics.project(c_x)
    }

    /// Projects `B_X` [m] to the image [px]; `None` behind the near plane.
    pub fn project(&self, b_x: &Vector3<f64>) -> Option<Vector2<f64>> {
        let c_x = self.c_t_b.transform_point(&Point3::from(*b_x)).coords;
        self.project_camera_point(&c_x)
    }

    /// Depth `C_Z` of `B_X` [m].
    pub fn depth(&self, b_x: &Vector3<f64>) -> f64 {
        self.c_t_b.transform_point(&Point3::from(*b_x)).z
    }

    /// The footprint of a circle of `diameter` [m] lying on the flank, centred at `B_X`.
    pub fn footprint(&self, b_centre: &Vector3<f64>, diameter: f64) -> Option<Footprint> {
        let r = diameter / 2.0;
        let mut pts = [Vector2::zeros(); CIRCLE_POINTS];
        for (i, p) in pts.iter_mut().enumerate() {
            let a = i as f64 * core::f64::consts::TAU / CIRCLE_POINTS as f64;
            let b_x = b_centre + Vector3::new(r * a.cos(), 0.0, r * a.sin());
            *p = self.project(&b_x)?;
        }
        let area = polygon_area(&pts);
        let (mut lo, mut hi) = (pts[0], pts[0]);
        for p in &pts[1..] {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        // The inscribed 16-gon is a little smaller than the ellipse it samples.
        let area = area * ellipse_over_polygon();
        Some(Footprint {
            area,
            extent: hi - lo,
            diameter: (4.0 * area / core::f64::consts::PI).sqrt(),
        })
    }

    /// The tool's silhouette: the convex hull of its end circles (a cylinder of the tool radius
    /// from the flange to the tip along the tool axis), clipped to the near plane. Writes the
    /// hull into `hull` and returns its length (0 when the tool is wholly behind the camera).
    pub fn tool_silhouette(&self, hull: &mut ToolHull) -> usize {
        hull.len = 0;
        let tip = self.c_t_tool.translation.vector;
        let base = self.c_t_e.translation.vector;
        let axis_x = self.c_t_tool.rotation * Vector3::x();
        let axis_y = self.c_t_tool.rotation * Vector3::y();
        let (Some(a), Some(b)) = clip_segment(base, tip) else {
            return 0;
        };
        let mut points = [Vector2::zeros(); 2 * CIRCLE_POINTS];
        let mut n = 0;
        for centre in [a, b] {
            for i in 0..CIRCLE_POINTS {
                let t = i as f64 * core::f64::consts::TAU / CIRCLE_POINTS as f64;
                let c_x = centre + (axis_x * t.cos() + axis_y * t.sin()) * self.tool_radius;
                if let Some(p) = self.project_camera_point(&c_x) {
                    points[n] = p;
                    n += 1;
                }
            }
        }
        hull.len = convex_hull(&mut points[..n], &mut hull.points);
        hull.len
    }
}

/// Clips segment `a`-`b` (in C) to the half-space in front of the near plane.
fn clip_segment(a: Vector3<f64>, b: Vector3<f64>) -> (Option<Vector3<f64>>, Option<Vector3<f64>>) {
    let near = CameraConfig::NEAR_PLANE_M * 2.0;
    match (a.z >= near, b.z >= near) {
        (true, true) => (Some(a), Some(b)),
        (false, false) => (None, None),
        (a_in, _) => {
            let t = (near - a.z) / (b.z - a.z);
            let cut = a + (b - a) * t;
            if a_in {
                (Some(a), Some(cut))
            } else {
                (Some(cut), Some(b))
            }
        }
    }
}

fn ellipse_over_polygon() -> f64 {
    let n = CIRCLE_POINTS as f64;
    core::f64::consts::PI / (n / 2.0 * (core::f64::consts::TAU / n).sin())
}

/// Area of a simple polygon (shoelace) [px^2].
fn polygon_area(pts: &[Vector2<f64>]) -> f64 {
    let mut twice = 0.0;
    for i in 0..pts.len() {
        let (p, q) = (pts[i], pts[(i + 1) % pts.len()]);
        twice += p.x * q.y - q.x * p.y;
    }
    twice.abs() / 2.0
}

/// The tool silhouette, a convex polygon in the image [px], counter-clockwise in image axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolHull {
    /// Vertices; the first `len` are valid.
    pub points: [Vector2<f64>; 2 * CIRCLE_POINTS],
    /// Number of vertices.
    pub len: usize,
}

impl Default for ToolHull {
    fn default() -> Self {
        ToolHull {
            points: [Vector2::zeros(); 2 * CIRCLE_POINTS],
            len: 0,
        }
    }
}

impl ToolHull {
    /// Signed distance from `p` to the hull [px]: negative inside, `f64::INFINITY` when empty.
    pub fn signed_distance(&self, p: &Vector2<f64>) -> f64 {
        let pts = &self.points[..self.len];
        match pts.len() {
            0 => f64::INFINITY,
            1 => (p - pts[0]).norm(),
            _ => {
                let mut inside = pts.len() >= 3;
                let mut best = f64::INFINITY;
                for i in 0..pts.len() {
                    let (a, b) = (pts[i], pts[(i + 1) % pts.len()]);
                    let e = b - a;
                    let t = ((p - a).dot(&e) / e.norm_squared().max(1e-12)).clamp(0.0, 1.0);
                    best = best.min((p - (a + e * t)).norm());
                    if e.x * (p.y - a.y) - e.y * (p.x - a.x) < 0.0 {
                        inside = false;
                    }
                }
                if inside {
                    -best
                } else {
                    best
                }
            }
        }
    }
}

/// Andrew's monotone chain; writes the hull (counter-clockwise for x right, y up; the sign test
/// in [`ToolHull::signed_distance`] matches it) and returns its length.
fn convex_hull(pts: &mut [Vector2<f64>], out: &mut [Vector2<f64>; 2 * CIRCLE_POINTS]) -> usize {
    if pts.len() < 3 {
        out[..pts.len()].copy_from_slice(pts);
        return pts.len();
    }
    pts.sort_unstable_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    let cross = |o: Vector2<f64>, a: Vector2<f64>, b: Vector2<f64>| {
        (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
    };
    let mut k = 0usize;
    let mut hull = [Vector2::zeros(); 4 * CIRCLE_POINTS + 2];
    for &p in pts.iter() {
        while k >= 2 && cross(hull[k - 2], hull[k - 1], p) <= 0.0 {
            k -= 1;
        }
        hull[k] = p;
        k += 1;
    }
    let lower = k + 1;
    for &p in pts.iter().rev().skip(1) {
        while k >= lower && cross(hull[k - 2], hull[k - 1], p) <= 0.0 {
            k -= 1;
        }
        hull[k] = p;
        k += 1;
    }
    let n = (k - 1).min(out.len());
    out[..n].copy_from_slice(&hull[..n]);
    n
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{cell_config, view_facing_flank};

    #[test]
    fn a_ray_through_a_projected_point_lands_on_it() {
        let v = view_facing_flank(0.3, 0.0, 0.5);
        let b_x = Vector3::new(0.04, -0.6, 0.47);
        let p = v.project(&b_x).unwrap();
        let back = v.pixel_to_flank(p.x, p.y).unwrap();
        assert!((back - b_x).norm() < 1e-12, "{back}");
        assert!((v.depth(&b_x) - 0.3).abs() < 1e-12);
    }

    #[test]
    fn pixels_meet_the_flank_where_forward_kinematics_says() {
        let config = cell_config();
        let model = CameraModel::from_config(&config);
        let q = [-1.4, -0.5, 0.2, 1.7, 0.1, -0.9, 0.3];
        let view = model.view(&q);
        // Independently: B_T_C from the robot model's FK with the config's E_T_C.
        let b_t_c = model.robot.camera_pose(&JointVector::from(q));
        let k = &config.camera;
        for (u, v) in [(512.0, 384.0), (10.5, 700.25), (1000.0, 20.0)] {
            let Some(b_x) = view.pixel_to_flank(u, v) else {
                continue;
            };
            assert!((b_x.y - config.flank.distance_m).abs() < 1e-12);
            let c_x = b_t_c.inverse_transform_point(&Point3::from(b_x));
            assert!(c_x.z > 0.0);
            let (pu, pv) = (k.fx * c_x.x / c_x.z + k.cx, k.fy * c_x.y / c_x.z + k.cy);
            assert!(
                (pu - u).abs() < 1e-9 && (pv - v).abs() < 1e-9,
                "({u}, {v}) -> ({pu}, {pv})"
            );
        }
    }

    #[test]
    fn a_facing_hole_projects_to_f_d_over_z() {
        let v = view_facing_flank(0.25, 0.0, 0.5);
        let f = v.footprint(&Vector3::new(0.0, -0.6, 0.5), 0.008).unwrap();
        let expected = 880.0 * 0.008 / 0.25;
        assert!((f.diameter - expected).abs() < 0.01 * expected, "{f:?}");
        assert!((f.extent.x - expected).abs() < 0.02 * expected, "{f:?}");
    }

    #[test]
    fn the_flank_behind_the_camera_is_not_hit() {
        let v = view_facing_flank(-0.1, 0.0, 0.5);
        assert!(v.pixel_to_flank(512.0, 384.0).is_none());
    }

    #[test]
    fn the_tool_silhouette_covers_the_projected_tool_axis() {
        // A camera 6.5 cm beside the tool, tilted 0.42 rad towards it: the tool shows.
        let mut config = cell_config();
        let c = 0.42f64.cos();
        let s = 0.42f64.sin();
        config.calibration.camera_in_flange.rotation = [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]];
        let model = CameraModel::from_config(&config);
        let view = model.view(&[-1.4, -0.5, 0.2, 1.7, 0.1, -0.9, 0.3]);
        let mut hull = ToolHull::default();
        assert!(view.tool_silhouette(&mut hull) >= 3);
        for t in [0.3, 0.6, 0.95] {
            let on_axis =
                view.c_t_e.translation.vector * (1.0 - t) + view.c_t_tool.translation.vector * t;
            let p = view.project_camera_point(&on_axis).unwrap();
            assert!(hull.signed_distance(&p) < 0.0, "{p}");
        }
        let far = Vector2::new(-500.0, 2000.0);
        assert!(hull.signed_distance(&far) > 0.0);
    }

    #[test]
    fn hull_distance_is_negative_inside() {
        let mut pts = [
            Vector2::new(0.0, 0.0),
            Vector2::new(10.0, 0.0),
            Vector2::new(10.0, 10.0),
            Vector2::new(0.0, 10.0),
            Vector2::new(5.0, 5.0),
        ];
        let mut hull = ToolHull::default();
        hull.len = convex_hull(&mut pts, &mut hull.points);
        assert_eq!(hull.len, 4);
        assert!((hull.signed_distance(&Vector2::new(5.0, 4.0)) + 4.0).abs() < 1e-12);
        assert!((hull.signed_distance(&Vector2::new(13.0, 5.0)) - 3.0).abs() < 1e-12);
    }
}
