//! Reading a recording back: one streaming pass over the file with every CRC checked (chunks
//! before any of their messages are handed out, the data and summary sections at the end),
//! raw channels checked against the stream table, and errors that name the file and the fault.

use crate::foxglove::{parse_camera_frame, CameraFrameError, FoxgloveTopic};
use crate::recorder::{COUNTS_METADATA, RAW_ENCODING};
use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use shared_types::samples::CameraImage;
use shared_types::streams::{self, StreamSpec};
use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::{Path, PathBuf};

/// Largest record accepted [bytes]: far above a camera frame, far below a corrupt length.
const RECORD_LIMIT: usize = 64 << 20;

/// What is wrong with a recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordingReadError {
    /// The file could not be read.
    #[error("{path}: cannot read")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The bytes are not a valid, complete MCAP file.
    #[error("{path}: not a valid MCAP file ({hint}; found after reading {offset} bytes)")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// Bytes read when the fault showed.
        offset: u64,
        /// What it probably means.
        hint: &'static str,
        /// The reader's diagnosis.
        source: mcap::McapError,
    },
    /// A raw channel's schema or encoding does not match the stream table of this build.
    #[error("{path}: channel {topic}: {problem}")]
    Channel {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// What does not match.
        problem: String,
    },
    /// A raw message has the wrong size for its payload.
    #[error("{path}: {topic} message {index}: {len} bytes, the payload has {expected}")]
    MessageSize {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: &'static str,
        /// Index of the message on its channel.
        index: u64,
        /// Its size.
        len: usize,
        /// The payload's size.
        expected: usize,
    },
    /// A camera message of the JPEG channel does not give back a frame.
    #[error("{path}: {topic} message {index}: {source}")]
    Frame {
        /// The file.
        path: PathBuf,
        /// The channel's topic.
        topic: &'static str,
        /// Index of the message on its channel.
        index: u64,
        /// What is wrong with it.
        source: CameraFrameError,
    },
    /// A message refers to a channel the file never declared.
    #[error("{path}: a message refers to undeclared channel {channel}")]
    UnknownChannel {
        /// The file.
        path: PathBuf,
        /// The channel id.
        channel: u16,
    },
    /// A stream asked for has no raw channel in the file.
    #[error("{path}: no raw {topic} messages (the file has raw messages of: {present})")]
    Missing {
        /// The file.
        path: PathBuf,
        /// The stream.
        topic: &'static str,
        /// The raw channels present.
        present: String,
    },
}

/// One raw message of a recorded stream (camera/image frames may come decoded from the JPEG
/// channel, see [`for_each_raw`]).
#[derive(Debug)]
pub struct RawSample<'a> {
    /// The stream.
    pub spec: &'static StreamSpec,
    /// Log time: the sample's publish time [ns, CLOCK_MONOTONIC].
    pub log_time: u64,
    /// The sample's source time [ns].
    pub publish_time: u64,
    /// The payload bytes, exactly `spec.payload_bytes` long.
    pub data: &'a [u8],
}

/// What a full pass found.
#[derive(Debug, Default, Clone)]
pub struct RecordingSummary {
    /// Raw messages per stream.
    pub messages: BTreeMap<&'static str, u64>,
    /// Every metadata record, by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Where the file ends early, when read with [`for_each_raw_readable`].
    pub truncated: Option<Truncation>,
}

/// A file that ends before its end (a tap killed mid-write): what was read before that.
#[derive(Debug, Clone)]
pub struct Truncation {
    /// Bytes read when the end showed.
    pub offset: u64,
    /// The reader's words.
    pub reason: String,
}

impl std::fmt::Display for Truncation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the file ends mid-record after {} bytes ({}): only the complete chunks before it were read",
            self.offset, self.reason
        )
    }
}

/// Whether the file ends with MCAP's magic; the read position is back at the start after.
fn ends_with_magic(file: &mut std::fs::File) -> std::io::Result<bool> {
    use std::io::{Seek, SeekFrom};
    let len = file.metadata()?.len();
    let magic = mcap::MAGIC;
    // The start magic alone is not a finished file.
    if len < 2 * magic.len() as u64 {
        return Ok(false);
    }
    file.seek(SeekFrom::End(-(magic.len() as i64)))?;
    let mut tail = vec![0; magic.len()];
    file.read_exact(&mut tail)?;
    file.seek(SeekFrom::Start(0))?;
    Ok(tail == magic)
}

fn is_truncation(e: &mcap::McapError) -> bool {
    matches!(
        e,
        mcap::McapError::UnexpectedEof | mcap::McapError::UnexpectedEoc
    )
}

impl RecordingSummary {
    /// The tap's counts (`robotcell.tap.counts`), if the file has them.
    pub fn counts(&self) -> Option<&BTreeMap<String, String>> {
        self.metadata.get(COUNTS_METADATA)
    }
}

fn hint(e: &mcap::McapError) -> &'static str {
    use mcap::McapError::*;
    match e {
        UnexpectedEof | UnexpectedEoc => {
            "truncated: the file ends mid-record, e.g. the tap was killed"
        }
        BadMagic => "not an MCAP file, or truncated before its end magic",
        BadChunkCrc { .. } | BadDataCrc { .. } | BadSummaryCrc { .. } => {
            "corrupt: a CRC does not match"
        }
        _ => "corrupt or truncated",
    }
}

/// Where a channel's messages go.
#[derive(Clone, Copy)]
enum Source {
    /// A raw channel of this stream.
    Raw(&'static StreamSpec),
    /// The JPEG camera channel of a file without raw frames: decoded into camera/image.
    JpegCamera(&'static StreamSpec),
    /// Not read.
    Skip,
}

/// Whether a JSON channel is the JPEG camera channel that stands for camera/image: its
/// metadata says so and that the raw frames are not in the file (else those are read).
fn is_jpeg_camera(c: &mcap::records::Channel, schema: &str) -> bool {
    let meta = |k: &str| c.metadata.get(k).map(String::as_str);
    c.topic == FoxgloveTopic::Camera.topic()
        && schema == FoxgloveTopic::Camera.schema_name()
        && c.message_encoding == "json"
        && meta("stream") == Some(streams::CAMERA_IMAGE.spec.name)
        && meta("format") == Some("jpeg")
        && meta("raw_frames") == Some("none")
}

struct Channels {
    by_id: HashMap<u16, Source>,
    /// The frame a JPEG camera message is decoded into.
    frame: Box<CameraImage>,
    schemas: HashMap<u16, String>,
    counts: HashMap<&'static str, u64>,
}

impl Channels {
    fn channel(
        &mut self,
        path: &Path,
        c: &mcap::records::Channel,
    ) -> Result<(), RecordingReadError> {
        let schema = self
            .schemas
            .get(&c.schema_id)
            .map(String::as_str)
            .unwrap_or("(none)");
        if is_jpeg_camera(c, schema) {
            let source = Source::JpegCamera(streams::CAMERA_IMAGE.spec);
            self.by_id.insert(c.id, source);
            return Ok(());
        }
        let spec = match streams::find(&c.topic) {
            Some(spec) if c.message_encoding == RAW_ENCODING => spec,
            _ => {
                self.by_id.insert(c.id, Source::Skip);
                return Ok(());
            }
        };
        let expected = (spec.type_name)();
        if schema != expected {
            return Err(RecordingReadError::Channel {
                path: path.into(),
                topic: c.topic.clone(),
                problem: format!("schema {schema}, this build reads {expected}"),
            });
        }
        self.by_id.insert(c.id, Source::Raw(spec));
        Ok(())
    }
}

/// Reads the whole recording at `path`, checking everything, and calls `on_raw` for each raw
/// message of the streams `wanted` accepts, in file order. Returns the summary.
/// In a file whose camera frames are JPEG only, camera/image comes from the JPEG channel,
/// each frame decoded (only when wanted) and rebuilt with its recorded header and joints.
/// `on_raw` may stop the pass early with its own error.
pub fn for_each_raw<E: From<RecordingReadError>>(
    path: &Path,
    wanted: &dyn Fn(&str) -> bool,
    on_raw: impl FnMut(RawSample<'_>) -> Result<(), E>,
) -> Result<RecordingSummary, E> {
    read_raw(path, wanted, on_raw, false)
}

/// As [`for_each_raw`], but a file that ends early (a SIGKILLed tap) is read up to its last
/// complete chunk and [`RecordingSummary::truncated`] says where it ends; a corrupt one is
/// still an error. For the readers that analyse what there is (`cell plot`, `cell eval
/// recording`).
pub fn for_each_raw_readable<E: From<RecordingReadError>>(
    path: &Path,
    wanted: &dyn Fn(&str) -> bool,
    on_raw: impl FnMut(RawSample<'_>) -> Result<(), E>,
) -> Result<RecordingSummary, E> {
    read_raw(path, wanted, on_raw, true)
}

fn read_raw<E: From<RecordingReadError>>(
    path: &Path,
    wanted: &dyn Fn(&str) -> bool,
    mut on_raw: impl FnMut(RawSample<'_>) -> Result<(), E>,
    readable_part: bool,
) -> Result<RecordingSummary, E> {
    let io = |source| {
        E::from(RecordingReadError::Io {
            path: path.into(),
            source,
        })
    };
    let mut file = std::fs::File::open(path).map_err(io)?;
    // A file that ends with the closing magic was finished: running out of bytes inside it
    // means a corrupt length, not a killed tap.
    let closed = ends_with_magic(&mut file).map_err(io)?;
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_prevalidate_chunk_crcs(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true)
            .with_record_length_limit(RECORD_LIMIT),
    );
    let mut channels = Channels {
        by_id: HashMap::new(),
        frame: bytemuck::zeroed_box(),
        schemas: HashMap::new(),
        counts: HashMap::new(),
    };
    let mut summary = RecordingSummary::default();
    let mut offset = 0u64;
    while let Some(event) = reader.next_event() {
        let mcap_err = |source| {
            E::from(RecordingReadError::Mcap {
                path: path.into(),
                offset,
                hint: if closed && is_truncation(&source) {
                    "corrupt: a record runs past the end of a file that was closed (it ends with MCAP's end magic)"
                } else {
                    hint(&source)
                },
                source,
            })
        };
        let event = match event {
            Err(e) if readable_part && !closed && is_truncation(&e) => {
                summary.truncated = Some(Truncation {
                    offset,
                    reason: e.to_string(),
                });
                break;
            }
            other => other,
        };
        match event.map_err(mcap_err)? {
            LinearReadEvent::ReadRequest(n) => {
                let got = file.read(reader.insert(n)).map_err(io)?;
                offset += got as u64;
                reader.notify_read(got);
            }
            LinearReadEvent::Record { opcode, data } => {
                let record = mcap::parse_record(opcode, data).map_err(mcap_err)?;
                handle(
                    path,
                    record,
                    &mut channels,
                    &mut summary,
                    wanted,
                    &mut on_raw,
                )?;
            }
        }
    }
    summary.messages = channels.counts.into_iter().collect();
    Ok(summary)
}

fn handle<E: From<RecordingReadError>>(
    path: &Path,
    record: Record<'_>,
    channels: &mut Channels,
    summary: &mut RecordingSummary,
    wanted: &dyn Fn(&str) -> bool,
    on_raw: &mut impl FnMut(RawSample<'_>) -> Result<(), E>,
) -> Result<(), E> {
    match record {
        Record::Schema { header, .. } => {
            channels.schemas.insert(header.id, header.name);
        }
        Record::Channel(c) => channels.channel(path, &c)?,
        Record::Metadata(m) => {
            summary.metadata.insert(m.name, m.metadata);
        }
        Record::Message { header, data } => {
            let (spec, jpeg) = match channels.by_id.get(&header.channel_id) {
                Some(Source::Raw(spec)) => (*spec, false),
                Some(Source::JpegCamera(spec)) => (*spec, true),
                Some(Source::Skip) => return Ok(()),
                None => {
                    let e = RecordingReadError::UnknownChannel {
                        path: path.into(),
                        channel: header.channel_id,
                    };
                    return Err(e.into());
                }
            };
            let index = channels.counts.entry(spec.name).or_insert(0);
            if jpeg {
                *index += 1;
                if !wanted(spec.name) {
                    return Ok(());
                }
                let frame = channels.frame.as_mut();
                if let Err(source) = parse_camera_frame(&data, frame) {
                    let e = RecordingReadError::Frame {
                        path: path.into(),
                        topic: FoxgloveTopic::Camera.topic(),
                        index: *index - 1,
                        source,
                    };
                    return Err(e.into());
                }
                return on_raw(RawSample {
                    spec,
                    log_time: header.log_time,
                    publish_time: frame.header.source_time_ns,
                    data: bytemuck::bytes_of(frame),
                });
            }
            if data.len() != spec.payload_bytes {
                return Err(RecordingReadError::MessageSize {
                    path: path.into(),
                    topic: spec.name,
                    index: *index,
                    len: data.len(),
                    expected: spec.payload_bytes,
                }
                .into());
            }
            *index += 1;
            if wanted(spec.name) {
                on_raw(RawSample {
                    spec,
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    data: &data,
                })?;
            }
        }
        _ => {}
    }
    Ok(())
}

/// Checks that `summary` has a raw channel with messages for each of `names`.
pub fn require_streams(
    path: &Path,
    summary: &RecordingSummary,
    names: &[&'static str],
) -> Result<(), RecordingReadError> {
    for &topic in names {
        if summary.messages.get(topic).copied().unwrap_or(0) == 0 {
            let present: Vec<&str> = summary.messages.keys().copied().collect();
            return Err(RecordingReadError::Missing {
                path: path.into(),
                topic,
                present: present.join(", "),
            });
        }
    }
    Ok(())
}

/// Decodes a raw payload; the reader checked the size already.
pub fn decode<T: bytemuck::Pod>(sample: &RawSample<'_>) -> T {
    bytemuck::pod_read_unaligned(sample.data)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::foxglove::camera_channel_metadata;
    use mcap::records::MessageHeader;

    #[test]
    fn a_camera_message_that_holds_no_frame_gets_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.mcap");
        let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
        let mut w = mcap::Writer::new(file).unwrap();
        let camera = FoxgloveTopic::Camera;
        let schema = w
            .add_schema(camera.schema_name(), "jsonschema", b"{}")
            .unwrap();
        let meta = camera_channel_metadata(75, false);
        let ch = w
            .add_channel(schema, camera.topic(), "json", &meta)
            .unwrap();
        let header = MessageHeader {
            channel_id: ch,
            sequence: 0,
            log_time: 1,
            publish_time: 1,
        };
        let message = br#"{"data": "AAAA", "format": "jpeg"}"#;
        w.write_to_known_channel(&header, message).unwrap();
        w.finish().unwrap();
        drop(w);
        let err = for_each_raw::<RecordingReadError>(&path, &|_| true, |_| Ok(()))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("/foxglove/camera message 0")
                && err.contains("not a robotcell camera frame"),
            "{err}"
        );
        // Not asked for: counted as camera/image, never decoded.
        let summary = for_each_raw::<RecordingReadError>(&path, &|_| false, |_| Ok(())).unwrap();
        assert_eq!(summary.messages["camera/image"], 1);
    }
}
