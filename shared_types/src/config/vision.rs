//! `[vision]`: what screw vision knows of the parts it looks at.

use super::*;

/// `[vision]`: what screw vision knows of the hole, screw and tool it looks at (paper, IV-B).
/// Sizes are the parts' nominal dimensions, never fitted to a scenario; the detector derives
/// its blob-size limits from them, the intrinsics and the flank distance.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct VisionConfig {
    /// Diameter of a hole in the flank [m].
    pub hole_diameter_m: f64,
    /// Diameter of a screw (head and shaft) [m] (4 mm in the paper).
    pub screw_diameter_m: f64,
    /// How far an inserted screw's tip stands out of the flank towards the robot [m].
    pub screw_protrusion_m: f64,
    /// Diameter of the tool body, flange to tip [m] (14 mm in the paper); it occludes holes.
    pub tool_diameter_m: f64,
    /// A hole patch whose normalised cross-correlation with the previous image falls below
    /// this may hold a new screw, in (-1, 1).
    pub ncc_threshold: f64,
    /// Relative error allowed on a blob's projected diameter (calibration, tilt, blur), in
    /// (0, 1).
    pub size_tolerance: f64,
}

impl CheckConfig for VisionConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        check_number(
            &join(key, "hole_diameter_m"),
            self.hole_diameter_m,
            0.001,
            0.1,
        )?;
        check_number(
            &join(key, "screw_diameter_m"),
            self.screw_diameter_m,
            0.0005,
            self.hole_diameter_m,
        )?;
        check_number(
            &join(key, "screw_protrusion_m"),
            self.screw_protrusion_m,
            0.0,
            0.2,
        )?;
        check_number(
            &join(key, "tool_diameter_m"),
            self.tool_diameter_m,
            0.001,
            0.2,
        )?;
        check_number(&join(key, "ncc_threshold"), self.ncc_threshold, -0.99, 0.99)?;
        check_number(&join(key, "size_tolerance"), self.size_tolerance, 0.01, 0.9)
    }
}
