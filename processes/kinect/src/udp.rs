//! The UDP skeleton bridge: one JSON datagram per skeleton from an external tracker (an
//! OpenNI/NiTE or Azure Kinect wrapper), strictly parsed into a [`KinectSkeleton`].
//!
//! Format (frame K, metres; see processes/kinect/README.md):
//!
//! ```json
//! {"t_ns": 123456789, "user_id": 1, "tracked": true,
//!  "joints": {"head": [0.0, -0.4, 2.1], "right_hand": [0.1, 0.2, 1.4], ...},
//!  "confidence": {"head": 1.0, "right_hand": 0.9, ...}}
//! ```
//!
//! Unknown keys and joint names, wrong types, non-finite numbers (JSON has no NaN; a
//! `1e999` overflows) and out-of-range values are rejected; a tracked skeleton must carry all
//! 15 joints. `t_ns` (optional) is the capture instant on this host's CLOCK_MONOTONIC; without
//! it the receive instant is used.

use serde::Deserialize;
use shared_types::samples::{KinectSkeleton, SKELETON_JOINTS};
use shared_types::validate::{SampleError, Validate};

/// Largest datagram accepted [bytes]; a full skeleton with confidences is about 1 KB.
pub const MAX_DATAGRAM: usize = 4096;
/// Oldest capture instant accepted, relative to the receive instant [ns].
pub const MAX_AGE_NS: u64 = 1_000_000_000;
/// Tolerance for a capture instant slightly in the future (clock read order) [ns].
const FUTURE_TOLERANCE_NS: u64 = 1_000_000;

/// Joint names of the format, in [`shared_types::samples::SkeletonJoint`] order.
pub const JOINT_NAMES: [&str; SKELETON_JOINTS] = [
    "head",
    "neck",
    "torso",
    "left_shoulder",
    "left_elbow",
    "left_hand",
    "right_shoulder",
    "right_elbow",
    "right_hand",
    "left_hip",
    "left_knee",
    "left_foot",
    "right_hip",
    "right_knee",
    "right_foot",
];

macro_rules! per_joint {
    ($name:ident, $t:ty, $doc:literal) => {
        #[doc = $doc]
        #[derive(Debug, Default, Deserialize)]
        #[serde(deny_unknown_fields)]
        #[allow(missing_docs)]
        pub struct $name {
            pub head: Option<$t>,
            pub neck: Option<$t>,
            pub torso: Option<$t>,
            pub left_shoulder: Option<$t>,
            pub left_elbow: Option<$t>,
            pub left_hand: Option<$t>,
            pub right_shoulder: Option<$t>,
            pub right_elbow: Option<$t>,
            pub right_hand: Option<$t>,
            pub left_hip: Option<$t>,
            pub left_knee: Option<$t>,
            pub left_foot: Option<$t>,
            pub right_hip: Option<$t>,
            pub right_knee: Option<$t>,
            pub right_foot: Option<$t>,
        }
        impl $name {
            fn in_order(&self) -> [Option<$t>; SKELETON_JOINTS] {
                [
                    self.head,
                    self.neck,
                    self.torso,
                    self.left_shoulder,
                    self.left_elbow,
                    self.left_hand,
                    self.right_shoulder,
                    self.right_elbow,
                    self.right_hand,
                    self.left_hip,
                    self.left_knee,
                    self.left_foot,
                    self.right_hip,
                    self.right_knee,
                    self.right_foot,
                ]
            }
        }
    };
}
per_joint!(Joints, [f64; 3], "Joint positions by name, frame K [m].");
per_joint!(Confidences, f32, "Joint confidences by name, in [0, 1].");

/// One datagram as sent.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Datagram {
    /// Capture instant, this host's CLOCK_MONOTONIC [ns].
    #[serde(default)]
    pub t_ns: Option<u64>,
    /// The tracker's user id.
    pub user_id: u32,
    /// Whether a user is tracked.
    pub tracked: bool,
    /// Joint positions.
    #[serde(default)]
    pub joints: Joints,
    /// Joint confidences (1 where omitted).
    #[serde(default)]
    pub confidence: Confidences,
}

/// Why a datagram was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DatagramError {
    /// Larger than [`MAX_DATAGRAM`].
    #[error("datagram of {len} bytes, at most {MAX_DATAGRAM} accepted")]
    TooLarge {
        /// Its length.
        len: usize,
    },
    /// Not JSON of the format (syntax, unknown key or joint, wrong type, overflow).
    #[error("not a skeleton datagram: {0}")]
    Format(String),
    /// A tracked skeleton lacks a joint.
    #[error("tracked skeleton without joint {0:?}")]
    MissingJoint(&'static str),
    /// The capture instant is implausible.
    #[error("t_ns {t_ns} is {what} (received at {now_ns})")]
    Time {
        /// The stamp.
        t_ns: u64,
        /// The receive instant.
        now_ns: u64,
        /// "in the future" or "older than 1 s".
        what: &'static str,
    },
    /// The skeleton failed the payload's validation (range, confidence, finiteness).
    #[error("invalid skeleton: {0}")]
    Invalid(SampleError),
}

/// A checked skeleton, ready to publish.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParsedSkeleton {
    /// Capture instant [ns].
    pub capture_ns: u64,
    /// The payload (its header is the publisher's to stamp).
    pub skeleton: KinectSkeleton,
}

/// Parses and checks one datagram received at `now_ns`.
pub fn parse_datagram(bytes: &[u8], now_ns: u64) -> Result<ParsedSkeleton, DatagramError> {
    if bytes.len() > MAX_DATAGRAM {
        return Err(DatagramError::TooLarge { len: bytes.len() });
    }
    let d: Datagram =
        serde_json::from_slice(bytes).map_err(|e| DatagramError::Format(e.to_string()))?;
    let capture_ns = match d.t_ns {
        None => now_ns,
        Some(t) if t > now_ns + FUTURE_TOLERANCE_NS => {
            return Err(DatagramError::Time {
                t_ns: t,
                now_ns,
                what: "in the future",
            })
        }
        Some(t) if t + MAX_AGE_NS < now_ns => {
            return Err(DatagramError::Time {
                t_ns: t,
                now_ns,
                what: "older than 1 s",
            })
        }
        Some(t) => t.min(now_ns),
    };
    let mut skeleton: KinectSkeleton = bytemuck::Zeroable::zeroed();
    skeleton.user_id = d.user_id;
    skeleton.tracked = d.tracked as u32;
    let confidences = d.confidence.in_order();
    for (i, joint) in d.joints.in_order().into_iter().enumerate() {
        match joint {
            Some(p) => skeleton.joints[i] = p,
            None if d.tracked => return Err(DatagramError::MissingJoint(JOINT_NAMES[i])),
            None => {}
        }
        skeleton.confidence[i] = match (d.tracked, confidences[i]) {
            (_, Some(c)) => c,
            (true, None) => 1.0,
            (false, None) => 0.0,
        };
    }
    check_finite(&skeleton)?;
    skeleton.validate().map_err(DatagramError::Invalid)?;
    Ok(ParsedSkeleton {
        capture_ns,
        skeleton,
    })
}

/// Validation checks joints only while tracked; an untracked datagram's numbers must still be
/// finite (a NaN never travels).
fn check_finite(s: &KinectSkeleton) -> Result<(), DatagramError> {
    for (index, j) in s.joints.iter().enumerate() {
        if j.iter().any(|v| !v.is_finite()) {
            return Err(DatagramError::Invalid(SampleError::NotFinite {
                field: "joints",
                index,
            }));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A full tracked datagram, with `edit` applied to its JSON value.
    pub fn datagram(edit: impl FnOnce(&mut serde_json::Value)) -> Vec<u8> {
        let mut joints = serde_json::Map::new();
        for (i, n) in JOINT_NAMES.iter().enumerate() {
            joints.insert(
                n.to_string(),
                serde_json::json!([0.01 * i as f64, -0.3, 2.0]),
            );
        }
        let mut v = serde_json::json!({"t_ns": 1_000_000_000u64, "user_id": 3, "tracked": true,
            "joints": joints, "confidence": {"right_hand": 0.75}});
        edit(&mut v);
        serde_json::to_vec(&v).unwrap()
    }

    const NOW: u64 = 1_010_000_000;

    #[test]
    fn a_full_datagram_parses_in_joint_order() {
        let p = parse_datagram(&datagram(|_| {}), NOW).unwrap();
        assert_eq!(p.capture_ns, 1_000_000_000);
        assert_eq!(p.skeleton.tracked, 1);
        assert_eq!(p.skeleton.user_id, 3);
        assert_eq!(p.skeleton.joints[8], [0.08, -0.3, 2.0]);
        assert_eq!(p.skeleton.confidence[8], 0.75);
        assert_eq!(p.skeleton.confidence[0], 1.0);
        let untracked = br#"{"user_id": 0, "tracked": false}"#;
        let p = parse_datagram(untracked, NOW).unwrap();
        assert_eq!((p.skeleton.tracked, p.capture_ns), (0, NOW));
    }

    #[test]
    fn malformed_datagrams_are_rejected_with_the_reason() {
        let format = |b: &[u8]| matches!(parse_datagram(b, NOW), Err(DatagramError::Format(_)));
        assert!(format(b"garbage"));
        assert!(format(b"\xff\xfe"));
        assert!(format(&datagram(
            |v| v["joints"]["left_thumb"] = serde_json::json!([0, 0, 1])
        )));
        assert!(format(
            &datagram(|v| v["colour"] = serde_json::json!("red"))
        ));
        assert!(format(&datagram(
            |v| v["user_id"] = serde_json::json!("one")
        )));
        assert!(format(&datagram(
            |v| v["joints"]["head"] = serde_json::json!([0, 1])
        )));
        assert!(format(
            br#"{"user_id": 1, "tracked": true, "joints": {"head": [NaN, 0, 1]}}"#
        ));
        assert!(format(
            br#"{"user_id": 1, "tracked": false, "joints": {"head": [1e999, 0, 1]}}"#
        ));
        let mut big = datagram(|_| {});
        big.resize(MAX_DATAGRAM + 1, b' ');
        assert_eq!(
            parse_datagram(&big, NOW),
            Err(DatagramError::TooLarge {
                len: MAX_DATAGRAM + 1
            })
        );
        let missing = datagram(|v| {
            v["joints"].as_object_mut().unwrap().remove("torso");
        });
        assert_eq!(
            parse_datagram(&missing, NOW),
            Err(DatagramError::MissingJoint("torso"))
        );
        let far = datagram(|v| v["joints"]["head"] = serde_json::json!([0, 0, 50.0]));
        assert!(matches!(
            parse_datagram(&far, NOW),
            Err(DatagramError::Invalid(SampleError::OutOfRange { .. }))
        ));
        let sure = datagram(|v| v["confidence"]["head"] = serde_json::json!(1.5));
        assert!(matches!(
            parse_datagram(&sure, NOW),
            Err(DatagramError::Invalid(_))
        ));
        let future = datagram(|v| v["t_ns"] = serde_json::json!(NOW + 10_000_000));
        assert!(matches!(
            parse_datagram(&future, NOW),
            Err(DatagramError::Time { .. })
        ));
        let old = datagram(|v| v["t_ns"] = serde_json::json!(1u64));
        assert!(matches!(
            parse_datagram(&old, NOW),
            Err(DatagramError::Time { .. })
        ));
    }
}
