//! Test helpers: camera poses, blob centroids, and the exact image of a circle.

use nalgebra::{Matrix3, Point3, Rotation3, Translation3, Vector3};
use shared_types::config::CameraConfig;
use shared_types::robot::Pose;
use shared_types::samples::{IMAGE_HEIGHT, IMAGE_WIDTH};

/// `B_T_C` of a camera at `eye` looking at `target`, image y pointing down base Z.
pub fn looking_at(eye: [f64; 3], target: [f64; 3]) -> Pose {
    let (eye, target) = (Vector3::from(eye), Vector3::from(target));
    let z = (target - eye).normalize();
    let x = z.cross(&Vector3::z()).normalize();
    let y = z.cross(&x);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Pose::from_parts(Translation3::from(eye), r)
}

/// A connected set of pixels.
#[derive(Debug, Clone)]
pub struct Blob {
    /// Pixels.
    pub area: usize,
    /// Mean (u, v) [px].
    pub centroid: [f64; 2],
}

impl Blob {
    /// Distance of the centroid from `p` [px].
    pub fn distance(&self, p: [f64; 2]) -> f64 {
        ((self.centroid[0] - p[0]).powi(2) + (self.centroid[1] - p[1]).powi(2)).sqrt()
    }
}

/// 4-connected blobs of the pixels for which `pick` holds (flood fill), 20 px or larger.
pub fn blobs(px: &[u8], pick: impl Fn(u8) -> bool) -> Vec<Blob> {
    let mut seen = vec![false; px.len()];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    for start in 0..px.len() {
        if seen[start] || !pick(px[start]) {
            continue;
        }
        let (mut n, mut su, mut sv) = (0usize, 0.0, 0.0);
        seen[start] = true;
        stack.push(start);
        while let Some(i) = stack.pop() {
            let (u, v) = (i % IMAGE_WIDTH, i / IMAGE_WIDTH);
            n += 1;
            su += u as f64;
            sv += v as f64;
            let mut visit = |j: usize| {
                if !seen[j] && pick(px[j]) {
                    seen[j] = true;
                    stack.push(j);
                }
            };
            if u > 0 {
                visit(i - 1)
            }
            if u + 1 < IMAGE_WIDTH {
                visit(i + 1)
            }
            if v > 0 {
                visit(i - IMAGE_WIDTH)
            }
            if v + 1 < IMAGE_HEIGHT {
                visit(i + IMAGE_WIDTH)
            }
        }
        if n >= 20 {
            out.push(Blob {
                area: n,
                centroid: [su / n as f64, sv / n as f64],
            });
        }
    }
    out
}

/// Centre of the image ellipse of a circle of `radius` around `centre` (frame B) in a plane
/// perpendicular to base Y: the centre of the conic `H^-T diag(1, 1, -r^2) H^-1`, where H maps
/// plane coordinates (a, b, 1) along base X and Z to the image. This is not the projection of
/// the circle's centre under an oblique view (the ellipse-centre bias).
pub fn conic_centre(k: &CameraConfig, c_t_b: &Pose, centre: &Point3<f64>, radius: f64) -> [f64; 2] {
    let kmat = Matrix3::new(k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0);
    let r = c_t_b.rotation.matrix();
    let c = c_t_b * centre;
    let h = kmat * Matrix3::from_columns(&[r * Vector3::x(), r * Vector3::z(), c.coords]);
    let hi = h
        .try_inverse()
        .expect("the plane does not pass through the camera");
    let c0 = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -radius * radius));
    let conic = hi.transpose() * c0 * hi;
    let a = nalgebra::Matrix2::new(conic[(0, 0)], conic[(0, 1)], conic[(1, 0)], conic[(1, 1)]);
    let b = nalgebra::Vector2::new(-conic[(0, 2)], -conic[(1, 2)]);
    let x = a.try_inverse().expect("an ellipse") * b;
    [x.x, x.y]
}
