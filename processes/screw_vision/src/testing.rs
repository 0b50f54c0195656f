//! Test helpers: the shipped cell config, camera views facing the flank, and synthetic frames
//! (dark anti-aliased discs on a textured flank) drawn with OpenCV.

use crate::geometry::{Intrinsics, View};
use nalgebra::{Matrix3, Rotation3, Translation3};
use opencv::core::{self, Mat, Scalar, CV_8U};
use opencv::imgproc;
use opencv::prelude::*;
use shared_types::config::CellConfig;
use shared_types::robot::Pose;
use shared_types::samples::{IMAGE_HEIGHT, IMAGE_WIDTH};

/// `deploy/config/cell.toml`.
pub fn cell_config() -> CellConfig {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/config/cell.toml");
    toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A camera `depth` m in front of the flank y = -0.6, its optical axis through flank (x, z),
/// image x along base +X and image y along base -Z.
pub fn view_facing_flank(depth: f64, x: f64, z: f64) -> View {
    let r = Rotation3::from_matrix_unchecked(Matrix3::new(
        1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, -1.0, 0.0,
    ));
    let b_t_c = Pose::from_parts(Translation3::new(x, -0.6 + depth, z), r);
    View {
        b_t_c,
        c_t_b: b_t_c.inverse(),
        // The tool far behind the camera: out of view.
        c_t_tool: Pose::from_parts(Translation3::new(0.0, 0.0, -1.0), Rotation3::identity()),
        c_t_e: Pose::from_parts(Translation3::new(0.0, 0.0, -1.1), Rotation3::identity()),
        intrinsics: Intrinsics {
            fx: 880.0,
            fy: 880.0,
            cx: 512.0,
            cy: 384.0,
        },
        flank_y: -0.6,
        tool_radius: 0.007,
    }
}

/// A 1024x768 flank of grey `flank` with a smooth random texture and noise of `sigma`.
pub fn textured_flank(flank: f64, sigma: f64, seed: u64) -> Mat {
    core::set_rng_seed(seed as i32).unwrap();
    let size = core::Size::new(IMAGE_WIDTH as i32, IMAGE_HEIGHT as i32);
    let mut texture = Mat::new_size_with_default(size, core::CV_32F, Scalar::all(0.0)).unwrap();
    core::randn(&mut texture, &Scalar::all(0.0), &Scalar::all(1.0)).unwrap();
    let mut smooth = Mat::default();
    imgproc::gaussian_blur_def(&texture, &mut smooth, core::Size::new(0, 0), 6.0).unwrap();
    let mut grain = Mat::new_size_with_default(size, core::CV_32F, Scalar::all(0.0)).unwrap();
    core::randn(&mut grain, &Scalar::all(0.0), &Scalar::all(sigma)).unwrap();
    let mut sum = Mat::default();
    // The blurred unit noise has a std of about 0.05; scale it to +-10 % of the flank.
    core::add_weighted(&smooth, flank * 2.0, &grain, 1.0, flank, &mut sum, -1).unwrap();
    let mut out = Mat::default();
    sum.convert_to(&mut out, CV_8U, 1.0, 0.0).unwrap();
    out
}

/// Draws a disc of `grey` centred at sub-pixel `(x, y)` with radius `r` [px], anti-aliased by
/// 8x8 supersampling of each pixel (pixel centres at integer coordinates, as OpenCV's).
pub fn disc(img: &mut Mat, x: f64, y: f64, r: f64, grey: f64) {
    const SUB: usize = 8;
    let (u0, u1) = ((x - r - 1.0).floor() as i32, (x + r + 1.0).ceil() as i32);
    let (v0, v1) = ((y - r - 1.0).floor() as i32, (y + r + 1.0).ceil() as i32);
    for v in v0..=v1 {
        for u in u0..=u1 {
            let mut inside = 0;
            for i in 0..SUB {
                for j in 0..SUB {
                    let px = u as f64 - 0.5 + (i as f64 + 0.5) / SUB as f64;
                    let py = v as f64 - 0.5 + (j as f64 + 0.5) / SUB as f64;
                    if (px - x).hypot(py - y) <= r {
                        inside += 1;
                    }
                }
            }
            let cover = inside as f64 / (SUB * SUB) as f64;
            let p = img.at_2d_mut::<u8>(v, u).unwrap();
            *p = (*p as f64 * (1.0 - cover) + grey * cover).round() as u8;
        }
    }
}

/// The bytes of a continuous 8-bit Mat.
pub fn bytes(img: &Mat) -> &[u8] {
    img.data_bytes().unwrap()
}
