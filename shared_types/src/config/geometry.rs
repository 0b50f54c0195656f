//! `[camera]`, `[calibration]` and `[flank]`: the cell's geometry as calibrated.

use super::*;

/// `[camera]`: the pinhole intrinsics the perception processes assume (coarse, like E_T_C).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Focal length along x [px].
    pub fx: f64,
    /// Focal length along y [px].
    pub fy: f64,
    /// Principal point x [px].
    pub cx: f64,
    /// Principal point y [px].
    pub cy: f64,
}

impl CameraConfig {
    /// Nearest depth in C at which a point counts as visible [m].
    pub const NEAR_PLANE_M: f64 = 0.005;

    /// Projects `C_X` [m] to the image [px] (pinhole); `None` behind the near plane.
    pub fn project(&self, c_x: &nalgebra::Vector3<f64>) -> Option<nalgebra::Vector2<f64>> {
        (c_x.z >= Self::NEAR_PLANE_M).then(|| {
            nalgebra::Vector2::new(
                self.fx * c_x.x / c_x.z + self.cx,
                self.fy * c_x.y / c_x.z + self.cy,
            )
        })
    }
}

impl CheckConfig for CameraConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        use crate::samples::{IMAGE_HEIGHT, IMAGE_WIDTH};
        check_number(&join(key, "fx"), self.fx, 1.0, 1e5)?;
        check_number(&join(key, "fy"), self.fy, 1.0, 1e5)?;
        check_number(&join(key, "cx"), self.cx, 0.0, IMAGE_WIDTH as f64)?;
        check_number(&join(key, "cy"), self.cy, 0.0, IMAGE_HEIGHT as f64)
    }
}

/// `[calibration]`: the cell's (coarse) extrinsics.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationConfig {
    /// E_T_C: the camera frame C in the flange frame E.
    pub camera_in_flange: PoseConfig,
    /// E_T_tool: the tool tip frame (z along the tool axis) in the flange frame E.
    pub tool_in_flange: PoseConfig,
    /// B_T_K: the Kinect frame K in the robot base frame B.
    pub kinect_in_base: PoseConfig,
}

impl CheckConfig for CalibrationConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        self.camera_in_flange
            .check(&join(key, "camera_in_flange"))?;
        self.tool_in_flange.check(&join(key, "tool_in_flange"))?;
        self.kinect_in_base.check(&join(key, "kinect_in_base"))
    }
}

/// `[flank]`: the known flank plane, perpendicular to base Y (paper, section III).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct FlankConfig {
    /// Signed position of the flank surface along base Y [m]; the tool faces it along -sign.
    pub distance_m: f64,
}

impl CheckConfig for FlankConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        check_number(&join(key, "distance_m"), self.distance_m, -2.0, 2.0)?;
        if self.distance_m.abs() < 0.1 {
            return Err(ConfigError::new(
                join(key, "distance_m"),
                "the flank cannot pass through the robot base",
            ));
        }
        Ok(())
    }
}
