//! The wire: a sample's bytes exactly as they are in shared memory, header included, and an
//! attachment naming the bridge protocol, the payload's layout-versioned type name and its
//! size. Nothing is serialised twice; a peer built from another contract is refused.

use shared_types::samples::SampleHeader;
use shared_types::streams::StreamSpec;

/// The bridge protocol this build speaks; the first word of every attachment.
pub const PROTOCOL: &str = "robotcell-bridge/1";

/// The attachment a sample of `spec` travels with: `PROTOCOL TYPE_NAME BYTES`.
pub fn attachment(spec: &StreamSpec) -> String {
    format!("{PROTOCOL} {} {}", (spec.type_name)(), spec.payload_bytes)
}

/// Why a received sample was refused before it reached shared memory.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    /// No attachment: not sent by a robotcell bridge.
    #[error("no attachment (not sent by a robotcell bridge)")]
    NoAttachment,
    /// The attachment is not this protocol's.
    #[error("attachment {0:?} is not {PROTOCOL}'s")]
    Protocol(String),
    /// Another payload type or layout version.
    #[error(
        "type {got:?} where this build has {want:?} (a peer built from another layout version?)"
    )]
    Type {
        /// What the peer named.
        got: String,
        /// What this build has.
        want: &'static str,
    },
    /// The bytes do not have the payload's size.
    #[error("{got} bytes where the attachment or the payload says {want}")]
    Size {
        /// Bytes received (or announced).
        got: usize,
        /// The payload's size.
        want: usize,
    },
    /// The header's times cannot belong to a live sample.
    #[error("header: {0}")]
    Header(&'static str),
}

impl Refusal {
    /// A short name for counters.
    pub fn kind(&self) -> &'static str {
        match self {
            Refusal::NoAttachment => "no_attachment",
            Refusal::Protocol(_) => "protocol",
            Refusal::Type { .. } => "type",
            Refusal::Size { .. } => "size",
            Refusal::Header(_) => "header",
        }
    }
}

/// Checks what arrived for `spec` and returns the header it carries. The payload's own
/// fields (finiteness, ranges) are validated when it is published, like any sample.
pub fn check(
    spec: &StreamSpec,
    attachment: Option<&[u8]>,
    bytes: &[u8],
) -> Result<SampleHeader, Refusal> {
    let attachment = attachment.ok_or(Refusal::NoAttachment)?;
    let text = std::str::from_utf8(attachment)
        .map_err(|_| Refusal::Protocol(String::from_utf8_lossy(attachment).into_owned()))?;
    let mut words = text.split(' ');
    if words.next() != Some(PROTOCOL) {
        return Err(Refusal::Protocol(text.chars().take(64).collect()));
    }
    let (type_name, size) = (words.next(), words.next());
    let want = (spec.type_name)();
    if type_name != Some(want) {
        let got = type_name.unwrap_or_default().chars().take(64).collect();
        return Err(Refusal::Type { got, want });
    }
    let announced = size.and_then(|s| s.parse::<usize>().ok());
    if announced != Some(spec.payload_bytes) || words.next().is_some() {
        let got = announced.unwrap_or(0);
        return Err(Refusal::Size {
            got,
            want: spec.payload_bytes,
        });
    }
    if bytes.len() != spec.payload_bytes {
        return Err(Refusal::Size {
            got: bytes.len(),
            want: spec.payload_bytes,
        });
    }
    let header: SampleHeader =
        bytemuck::pod_read_unaligned(&bytes[..std::mem::size_of::<SampleHeader>()]);
    if header.source_time_ns == 0 || header.publish_time_ns == 0 {
        return Err(Refusal::Header("a zero time: never stamped by a publisher"));
    }
    if header.source_time_ns > header.publish_time_ns {
        return Err(Refusal::Header("source time after publish time"));
    }
    Ok(header)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use shared_types::samples::KinectSkeleton;
    use shared_types::streams::{KINECT_SKELETON, ROBOT_STATE};

    fn skeleton_bytes(source: u64, publish: u64) -> Vec<u8> {
        let mut k: KinectSkeleton = bytemuck::Zeroable::zeroed();
        k.header.sequence = 7;
        k.header.source_time_ns = source;
        k.header.publish_time_ns = publish;
        bytemuck::bytes_of(&k).to_vec()
    }

    #[test]
    fn a_sample_of_this_build_passes_with_its_header() {
        let spec = KINECT_SKELETON.spec;
        let a = attachment(spec);
        let h = check(spec, Some(a.as_bytes()), &skeleton_bytes(10, 20)).unwrap();
        assert_eq!(
            (h.sequence, h.source_time_ns, h.publish_time_ns),
            (7, 10, 20)
        );
    }

    #[test]
    fn another_layout_version_type_or_size_is_refused_by_name() {
        let spec = KINECT_SKELETON.spec;
        let bytes = skeleton_bytes(10, 20);
        let old = format!(
            "{PROTOCOL} robotcell.KinectSkeleton.v1 {}",
            spec.payload_bytes
        );
        let e = check(spec, Some(old.as_bytes()), &bytes).unwrap_err();
        assert!(e.to_string().contains("KinectSkeleton.v1"), "{e}");
        assert_eq!(e.kind(), "type");
        let other = attachment(ROBOT_STATE.spec);
        assert_eq!(
            check(spec, Some(other.as_bytes()), &bytes)
                .unwrap_err()
                .kind(),
            "type"
        );
        let a = attachment(spec);
        let short = check(spec, Some(a.as_bytes()), &bytes[1..]).unwrap_err();
        assert_eq!(
            short,
            Refusal::Size {
                got: bytes.len() - 1,
                want: bytes.len()
            }
        );
        assert_eq!(
            check(spec, None, &bytes).unwrap_err(),
            Refusal::NoAttachment
        );
        let foreign = check(spec, Some(b"hello"), &bytes).unwrap_err();
        assert_eq!(foreign.kind(), "protocol");
        let unstamped = check(spec, Some(a.as_bytes()), &skeleton_bytes(0, 0)).unwrap_err();
        assert_eq!(unstamped.kind(), "header");
        let backwards = check(spec, Some(a.as_bytes()), &skeleton_bytes(30, 20)).unwrap_err();
        assert_eq!(backwards.kind(), "header");
    }

    proptest! {
        /// Garbage never panics: it is refused, or it is a header-consistent sample of the
        /// right size that publishing then validates field by field.
        #[test]
        fn garbage_is_refused_or_well_formed(
            att in proptest::option::of(proptest::collection::vec(any::<u8>(), 0..80)),
            bytes in proptest::collection::vec(any::<u8>(), 0..600),
            real_attachment in any::<bool>(),
        ) {
            let spec = KINECT_SKELETON.spec;
            let a = attachment(spec);
            let att = if real_attachment { Some(a.as_bytes().to_vec()) } else { att };
            if let Ok(h) = check(spec, att.as_deref(), &bytes) {
                prop_assert_eq!(bytes.len(), spec.payload_bytes);
                prop_assert!(h.source_time_ns <= h.publish_time_ns);
            }
        }
    }
}
