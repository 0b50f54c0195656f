//! The MCAP side of the tap: raw channels with layout schemas, the derived Foxglove channels,
//! periodic chunk flushes and the closing metadata. Pure of ports and clocks: the tap hands in
//! every sample and the time.

use crate::foxglove::{self, FoxgloveTopic, LogLevel};
use crate::jpeg::JpegEncoder;
use crate::layout::{self, Layout};
use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};
use serde_json::Value;
use shared_types::robot::{link_frames, JointVector, Pose};
use shared_types::samples::*;
use shared_types::streams::StreamSpec;
use std::collections::BTreeMap;
use std::io::{Seek, Write};

/// Message encoding of the raw channels: the payload's exact `#[repr(C)]` bytes.
pub const RAW_ENCODING: &str = "robotcell.raw";
/// Schema encoding of the raw channels: the [`Layout`] as JSON.
pub const LAYOUT_SCHEMA_ENCODING: &str = "robotcell.layout+json";
/// Name of the metadata record with the per-stream counts, written at the end.
pub const COUNTS_METADATA: &str = "robotcell.tap.counts";
/// Name of the metadata record that says how times are stamped, written at the start.
pub const RECORDING_METADATA: &str = "robotcell.recording";

/// Why writing the recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The MCAP writer failed (usually the disk: full, gone, unwritable).
    #[error("the MCAP writer failed")]
    Mcap(#[from] mcap::McapError),
    /// The writer thread stopped (on an error it reports when joined).
    #[error("the recording's writer thread stopped")]
    WriterGone,
    /// A stream was recorded without its channel being added first.
    #[error("{0}: no raw channel was added for this stream")]
    UnknownStream(&'static str),
    /// The stream's payload does not match the layout table.
    #[error("{stream}: payload {type_name} ({size} bytes) does not match layout {layout}")]
    LayoutMismatch {
        /// The stream.
        stream: &'static str,
        /// The stream's type name.
        type_name: &'static str,
        /// The stream's payload size.
        size: usize,
        /// The layout's type name.
        layout: &'static str,
    },
}

/// A payload the tap knows how to record: its layout and what Foxglove gets from it.
pub trait Recordable: Payload {
    /// The field layout written into the raw channel's schema.
    const LAYOUT: &'static Layout;
    /// Derives Foxglove messages from one sample (default: none).
    fn derive(&self, _deriver: &mut Deriver, _stamp_ns: u64) {}
}

/// How the tap derives Foxglove channels.
#[derive(Debug, Clone)]
pub struct FoxgloveSettings {
    /// Write the Foxglove channels at all.
    pub enabled: bool,
    /// Tool mount `E_T_tool` (cell.toml `calibration.tool_in_flange`).
    pub e_t_tool: Pose,
    /// Camera mount `E_T_C` (cell.toml `calibration.camera_in_flange`).
    pub e_t_c: Pose,
    /// Kinect placement `B_T_K` (cell.toml `calibration.kinect_in_base`).
    pub b_t_k: Pose,
    /// Rate of FrameTransforms and JointStates, taken from robot/state [Hz].
    pub transforms_hz: f64,
    /// Quality of the JPEG camera channel, which holds every frame (cell.toml
    /// `recorder.jpeg_quality`).
    pub jpeg_quality: u8,
    /// Also write every camera frame raw (`cell tap --raw-images`); always so without the
    /// Foxglove channels, which hold the JPEG frames.
    pub raw_images: bool,
    /// Rate of `robotcell.Controller` messages, taken from controller/status [Hz].
    pub controller_hz: f64,
}

/// Turns raw samples into Foxglove messages, at the configured rates.
#[derive(Debug)]
pub struct Deriver {
    settings: FoxgloveSettings,
    last_transforms: Option<u64>,
    last_controller: Option<u64>,
    last_transition: Option<u64>,
    last_halt: Option<(u32, u32)>,
    jpeg: JpegEncoder,
    image_errors: u64,
    pending: Vec<(FoxgloveTopic, Value)>,
}

fn due(last: &mut Option<u64>, now: u64, hz: f64) -> bool {
    if hz <= 0.0 {
        return false;
    }
    let period = (1e9 / hz) as u64;
    match *last {
        Some(t) if now < t.saturating_add(period) && now >= t => false,
        _ => {
            *last = Some(now);
            true
        }
    }
}

impl Deriver {
    /// A deriver with these settings.
    pub fn new(settings: FoxgloveSettings) -> Deriver {
        let jpeg = JpegEncoder::new(settings.jpeg_quality);
        Deriver {
            settings,
            last_transforms: None,
            last_controller: None,
            last_transition: None,
            last_halt: None,
            jpeg,
            image_errors: 0,
            pending: Vec::new(),
        }
    }

    fn push(&mut self, topic: FoxgloveTopic, msg: Value) {
        if self.settings.enabled {
            self.pending.push((topic, msg));
        }
    }

    fn robot_state(&mut self, s: &RobotState, stamp: u64) {
        if !self.settings.enabled
            || !due(
                &mut self.last_transforms,
                stamp,
                self.settings.transforms_hz,
            )
        {
            return;
        }
        let links = link_frames(&JointVector::from(s.q));
        let set = &self.settings;
        let tf = foxglove::frame_transforms(stamp, &links, &set.e_t_tool, &set.e_t_c, &set.b_t_k);
        self.push(FoxgloveTopic::Transforms, tf);
        self.push(FoxgloveTopic::Joints, foxglove::joint_states(stamp, s));
    }

    /// Every frame, as JPEG: the camera's recording when the raw frames are not kept.
    fn camera(&mut self, image: &CameraImage) {
        if !self.settings.enabled {
            return;
        }
        match self.jpeg.encode(image) {
            Ok(bytes) => {
                let msg = foxglove::camera_frame(image, bytes);
                self.push(FoxgloveTopic::Camera, msg);
            }
            Err(_) => self.image_errors += 1,
        }
    }

    /// Whether the raw camera frames are recorded: asked for, or no JPEG channel.
    pub fn raw_images(&self) -> bool {
        self.settings.raw_images || !self.settings.enabled
    }

    fn mode(&mut self, m: &SupervisorMode, stamp: u64) {
        if self.last_transition != Some(m.transition_count) {
            self.last_transition = Some(m.transition_count);
            let msg = foxglove::mode_message(m);
            self.push(
                FoxgloveTopic::Log,
                foxglove::log(stamp, LogLevel::Info, "supervisor", &msg),
            );
        }
    }

    fn status(&mut self, s: &ControllerStatus, stamp: u64) {
        // Every latch change is plotted, whatever the rate.
        let halt = (s.halt_latched, s.halt_reason);
        if self.settings.enabled
            && (self.last_halt != Some(halt)
                || due(
                    &mut self.last_controller,
                    stamp,
                    self.settings.controller_hz,
                ))
        {
            self.push(FoxgloveTopic::Controller, foxglove::controller(stamp, s));
        }
        if self.last_halt != Some(halt) {
            let first = self.last_halt.is_none();
            self.last_halt = Some(halt);
            if !(first && s.halt_latched == 0) {
                let (level, msg) = foxglove::halt_message(s);
                self.push(
                    FoxgloveTopic::Log,
                    foxglove::log(stamp, level, "controller", &msg),
                );
            }
        }
    }

    /// JPEG encodings that failed (a frame whose size fields lie); lost unless the raw
    /// frames are kept.
    pub fn image_errors(&self) -> u64 {
        self.image_errors
    }
}

impl Recordable for RobotState {
    const LAYOUT: &'static Layout = &layout::ROBOT_STATE;
    fn derive(&self, d: &mut Deriver, stamp: u64) {
        d.robot_state(self, stamp)
    }
}
impl Recordable for RobotCommand {
    const LAYOUT: &'static Layout = &layout::ROBOT_COMMAND;
}
impl Recordable for CameraImage {
    const LAYOUT: &'static Layout = &layout::CAMERA_IMAGE;
    fn derive(&self, d: &mut Deriver, _stamp: u64) {
        d.camera(self)
    }
}
impl Recordable for KinectSkeleton {
    const LAYOUT: &'static Layout = &layout::KINECT_SKELETON;
    fn derive(&self, d: &mut Deriver, stamp: u64) {
        d.push(
            FoxgloveTopic::Skeleton,
            foxglove::skeleton_scene(stamp, self),
        )
    }
}
impl Recordable for ScrewTable {
    const LAYOUT: &'static Layout = &layout::SCREW_TABLE;
    fn derive(&self, d: &mut Deriver, stamp: u64) {
        d.push(FoxgloveTopic::Screws, foxglove::screws_scene(stamp, self))
    }
}
impl Recordable for SupervisorMode {
    const LAYOUT: &'static Layout = &layout::SUPERVISOR_MODE;
    fn derive(&self, d: &mut Deriver, stamp: u64) {
        d.mode(self, stamp)
    }
}
impl Recordable for ControllerStatus {
    const LAYOUT: &'static Layout = &layout::CONTROLLER_STATUS;
    fn derive(&self, d: &mut Deriver, stamp: u64) {
        d.status(self, stamp)
    }
}
impl Recordable for RearmRequest {
    const LAYOUT: &'static Layout = &layout::REARM_REQUEST;
}
impl Recordable for WorldTruth {
    const LAYOUT: &'static Layout = &layout::WORLD_TRUTH;
}

/// What a reader saw of one stream, written into the file at the end.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamCounts {
    /// Valid samples taken (and written).
    pub received: u64,
    /// Sequence numbers never seen (overwritten before the tap read them).
    pub skipped: u64,
    /// Samples that failed validation.
    pub invalid: u64,
    /// Samples whose sequence went backwards.
    pub out_of_order: u64,
    /// Publisher restarts seen.
    pub publisher_changes: u64,
}

impl StreamCounts {
    /// Samples lost: skipped plus invalid.
    pub fn dropped(&self) -> u64 {
        self.skipped + self.invalid
    }
}

/// MCAP writing options: zstd at `level` in the calling thread (no extra threads to compete
/// with the controller), or no compression for `None`.
pub fn write_options(zstd_level: Option<u32>) -> WriteOptions {
    let options = WriteOptions::new().profile("robotcell");
    match zstd_level {
        Some(level) => options
            .compression(Some(Compression::Zstd))
            .compression_level(level)
            .compression_threads(0),
        None => options.compression(None),
    }
}

/// Writes one recording.
pub struct Recorder<W: Write + Seek> {
    writer: Writer<W>,
    /// Raw channel ids by stream; `None` for a stream taken only into a derived channel (the
    /// camera without `--raw-images`).
    raw: BTreeMap<&'static str, Option<u16>>,
    foxglove: BTreeMap<FoxgloveTopic, u16>,
    deriver: Deriver,
    flush_period_ns: u64,
    last_flush_ns: u64,
    fox_sequence: u32,
}

impl<W: Write + Seek> Recorder<W> {
    /// Starts a recording on `w`, with the Foxglove channels if enabled, finishing a chunk at
    /// least every `flush_period_ns` (so a SIGKILL loses at most that much). `start` says how
    /// the times are stamped and is written as metadata.
    pub fn new(
        w: W,
        options: WriteOptions,
        foxglove: FoxgloveSettings,
        flush_period_ns: u64,
        start: BTreeMap<String, String>,
    ) -> Result<Self, RecordError> {
        let mut writer = options.create(w)?;
        writer.write_metadata(&Metadata {
            name: RECORDING_METADATA.into(),
            metadata: start,
        })?;
        let mut ids = BTreeMap::new();
        if foxglove.enabled {
            for topic in FoxgloveTopic::ALL {
                let schema = writer.add_schema(
                    topic.schema_name(),
                    "jsonschema",
                    topic.schema().as_bytes(),
                )?;
                let meta = match topic {
                    FoxgloveTopic::Camera => foxglove::camera_channel_metadata(
                        foxglove.jpeg_quality,
                        foxglove.raw_images,
                    ),
                    _ => BTreeMap::new(),
                };
                ids.insert(
                    topic,
                    writer.add_channel(schema, topic.topic(), "json", &meta)?,
                );
            }
        }
        Ok(Recorder {
            writer,
            raw: BTreeMap::new(),
            foxglove: ids,
            deriver: Deriver::new(foxglove),
            flush_period_ns,
            last_flush_ns: 0,
            fox_sequence: 0,
        })
    }

    /// Adds the raw channel of `spec`, whose payload is `T`. Returns its channel id, or
    /// `None` for camera/image when only its JPEG channel keeps it.
    pub fn add_stream<T: Recordable>(
        &mut self,
        spec: &'static StreamSpec,
    ) -> Result<Option<u16>, RecordError> {
        let layout = T::LAYOUT;
        let type_name = (spec.type_name)();
        if type_name != layout.type_name || spec.payload_bytes != layout.size {
            return Err(RecordError::LayoutMismatch {
                stream: spec.name,
                type_name,
                size: spec.payload_bytes,
                layout: layout.type_name,
            });
        }
        if spec.name == shared_types::streams::CAMERA_IMAGE.spec.name && !self.deriver.raw_images()
        {
            self.raw.insert(spec.name, None);
            return Ok(None);
        }
        let schema =
            self.writer
                .add_schema(type_name, LAYOUT_SCHEMA_ENCODING, &layout.schema_data())?;
        let mut meta = BTreeMap::new();
        meta.insert("rate_hz".to_string(), spec.rate_hz.to_string());
        meta.insert("publisher".to_string(), spec.publisher.to_string());
        meta.insert("payload".to_string(), spec.payload.to_string());
        let id = self
            .writer
            .add_channel(schema, spec.name, RAW_ENCODING, &meta)?;
        self.raw.insert(spec.name, Some(id));
        Ok(Some(id))
    }

    /// Writes one sample: its raw bytes (log time = publish time, publish time = source
    /// time, both CLOCK_MONOTONIC) and whatever Foxglove messages it yields.
    pub fn record<T: Recordable>(
        &mut self,
        spec: &'static StreamSpec,
        sample: &T,
    ) -> Result<(), RecordError> {
        let raw = *self
            .raw
            .get(spec.name)
            .ok_or(RecordError::UnknownStream(spec.name))?;
        let h = sample.header();
        if let Some(id) = raw {
            let header = MessageHeader {
                channel_id: id,
                sequence: h.sequence as u32,
                log_time: h.publish_time_ns,
                publish_time: h.source_time_ns,
            };
            self.writer
                .write_to_known_channel(&header, bytemuck::bytes_of(sample))?;
        }
        sample.derive(&mut self.deriver, h.publish_time_ns);
        self.write_derived(h.publish_time_ns)
    }

    fn write_derived(&mut self, log_time: u64) -> Result<(), RecordError> {
        for (topic, msg) in std::mem::take(&mut self.deriver.pending) {
            let Some(&channel_id) = self.foxglove.get(&topic) else {
                continue;
            };
            let bytes = serde_json::to_vec(&msg).expect("JSON values always serialise");
            let header = MessageHeader {
                channel_id,
                sequence: self.fox_sequence,
                log_time,
                publish_time: log_time,
            };
            self.fox_sequence = self.fox_sequence.wrapping_add(1);
            self.writer.write_to_known_channel(&header, &bytes)?;
        }
        Ok(())
    }

    /// Finishes the open chunk and flushes the file if the flush period has passed since the
    /// last flush. Returns whether it flushed.
    pub fn flush_if_due(&mut self, now_ns: u64) -> Result<bool, RecordError> {
        if now_ns.saturating_sub(self.last_flush_ns) < self.flush_period_ns {
            return Ok(false);
        }
        self.writer.flush()?;
        self.last_flush_ns = now_ns;
        Ok(true)
    }

    /// Writes one metadata record.
    pub fn write_metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), RecordError> {
        let name = name.to_string();
        self.writer.write_metadata(&Metadata { name, metadata })?;
        Ok(())
    }

    /// The Foxglove deriver (for its counters).
    pub fn deriver(&self) -> &Deriver {
        &self.deriver
    }

    /// Writes the per-stream counts as metadata, then the summary, and returns the writer.
    pub fn finish(mut self, counts: &[(&'static str, StreamCounts)]) -> Result<W, RecordError> {
        let mut meta = BTreeMap::new();
        for (name, c) in counts {
            for (key, value) in [
                ("received", c.received),
                ("dropped", c.dropped()),
                ("skipped", c.skipped),
                ("invalid", c.invalid),
                ("out_of_order", c.out_of_order),
                ("publisher_changes", c.publisher_changes),
            ] {
                meta.insert(format!("{name}/{key}"), value.to_string());
            }
        }
        meta.insert(
            "foxglove/image_errors".into(),
            self.deriver.image_errors.to_string(),
        );
        self.writer.write_metadata(&Metadata {
            name: COUNTS_METADATA.into(),
            metadata: meta,
        })?;
        self.writer.finish()?;
        Ok(self.writer.into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derived_rates_decimate_by_log_time() {
        let mut last = None;
        let hits = (0..1000u64)
            .filter(|ms| due(&mut last, ms * 1_000_000, 50.0))
            .count();
        assert_eq!(hits, 50);
        // A clock that jumps back (a publisher restart) does not stall the channel.
        assert!(due(&mut last, 0, 50.0));
        assert!(!due(&mut None, 0, 0.0));
    }
}
