//! `[recorder]`: how `cell tap` records.

use super::*;

/// The JPEG qualities the recorder takes: below 30 the 8x8 blocks blur an 8 mm hole's rim
/// by several pixels.
pub const JPEG_QUALITY: std::ops::RangeInclusive<u8> = 30..=100;

/// `[recorder]`: how `cell tap` records: the camera frames' JPEG quality and the black box.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderConfig {
    /// Quality of the JPEG camera frames (OpenCV `IMWRITE_JPEG_QUALITY`, 1..100); the raw
    /// frames are kept only with `cell tap --raw-images`.
    pub jpeg_quality: u8,
    /// Seconds of every stream the black box keeps before a fault halt (`cell tap
    /// --blackbox`).
    pub blackbox_before_s: f64,
    /// Seconds after the halt it waits for before writing the file.
    pub blackbox_after_s: f64,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        RecorderConfig {
            jpeg_quality: 75,
            blackbox_before_s: 10.0,
            blackbox_after_s: 5.0,
        }
    }
}

impl CheckConfig for RecorderConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        check_number(
            &join(key, "jpeg_quality"),
            self.jpeg_quality.into(),
            (*JPEG_QUALITY.start()).into(),
            (*JPEG_QUALITY.end()).into(),
        )?;
        // Above a minute the ring (every raw frame) takes gigabytes.
        check_number(
            &join(key, "blackbox_before_s"),
            self.blackbox_before_s,
            0.5,
            60.0,
        )?;
        check_number(
            &join(key, "blackbox_after_s"),
            self.blackbox_after_s,
            0.5,
            60.0,
        )
    }
}
