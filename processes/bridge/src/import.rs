//! What an imported sample becomes. It keeps its sequence and flags; its source time moves
//! onto this host's clock by the measured offset; its publish time becomes the import's
//! (the publisher stamps it), so a consumer's staleness measures the whole path.
//!
//! A sample is held back (counted, never published) while the offset to its peer is unknown:
//! its source time could not be read on this host's clock. Into a stream that can halt the
//! controller it is also held back while the offset is less sure than the configured bound,
//! because the consumer's data-age check would be off by as much.

use crate::offset::Estimate;
use shared_types::samples::SampleHeader;
use shared_types::streams::{Criticality, StreamSpec};

/// Why an imported sample was held back.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Held {
    /// No probe to the exporting peer came back recently.
    #[error("the clock offset to the exporting peer is unknown (no recent probe answer)")]
    NoOffset,
    /// The offset is known less well than the bound.
    #[error("the clock offset is known to {uncertainty_ns} ns, above the bound of {bound_ns} ns for a stream that can halt the controller")]
    Uncertain {
        /// Half the best recent round trip [ns].
        uncertainty_ns: u64,
        /// `[bridge] max_clock_uncertainty_ms` [ns].
        bound_ns: u64,
    },
}

impl Held {
    /// A short name for counters.
    pub fn kind(&self) -> &'static str {
        match self {
            Held::NoOffset => "no_offset",
            Held::Uncertain { .. } => "uncertain_offset",
        }
    }
}

/// Whether `spec` bears on a halt: the controller halts on it in some mode, or its source
/// time is a sensor's, which the data age of what is computed from it inherits (camera/image
/// feeds vision/screws).
pub fn bears_on_halts(spec: &StreamSpec) -> bool {
    !matches!(spec.criticality, Criticality::Informational) || spec.carries_sensor_time
}

/// The source time an imported sample gets on this host's clock, or why it is held back.
pub fn local_source_time(
    spec: &StreamSpec,
    header: &SampleHeader,
    estimate: Option<Estimate>,
    bound_ns: u64,
) -> Result<u64, Held> {
    let e = estimate.ok_or(Held::NoOffset)?;
    if bears_on_halts(spec) && e.uncertainty_ns > bound_ns {
        return Err(Held::Uncertain {
            uncertainty_ns: e.uncertainty_ns,
            bound_ns,
        });
    }
    Ok(e.to_local(header.source_time_ns))
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::streams::{CAMERA_IMAGE, CONTROLLER_STATUS, KINECT_SKELETON};

    fn estimate(offset_ns: i64, uncertainty_ns: u64) -> Estimate {
        Estimate {
            offset_ns,
            uncertainty_ns,
            round_trip_ns: 2 * uncertainty_ns,
            at_ns: 1,
        }
    }

    #[test]
    fn the_source_time_moves_onto_the_local_clock() {
        let h = SampleHeader {
            source_time_ns: 9_000,
            publish_time_ns: 9_500,
            ..Default::default()
        };
        let t = local_source_time(KINECT_SKELETON.spec, &h, Some(estimate(4_000, 10)), 100);
        assert_eq!(t, Ok(5_000));
    }

    #[test]
    fn an_unknown_or_unsure_offset_holds_back_what_can_halt() {
        let h = SampleHeader {
            source_time_ns: 9_000,
            ..Default::default()
        };
        let skeleton = KINECT_SKELETON.spec;
        assert_eq!(
            local_source_time(skeleton, &h, None, 100),
            Err(Held::NoOffset)
        );
        let unsure = local_source_time(skeleton, &h, Some(estimate(0, 101)), 100);
        assert_eq!(
            unsure,
            Err(Held::Uncertain {
                uncertainty_ns: 101,
                bound_ns: 100
            })
        );
        // camera/image's capture time becomes vision/screws' data age.
        assert!(bears_on_halts(CAMERA_IMAGE.spec));
        // controller/status halts nothing: an unsure offset still lets it in.
        let status = CONTROLLER_STATUS.spec;
        assert!(!bears_on_halts(status));
        assert_eq!(
            local_source_time(status, &h, Some(estimate(0, 101)), 100),
            Ok(9_000)
        );
        assert_eq!(
            local_source_time(status, &h, None, 100),
            Err(Held::NoOffset)
        );
    }
}
