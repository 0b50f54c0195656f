//! The black box: the tap keeps the last seconds of every stream in memory, raw
//! camera frames included, and at every fault halt writes them out with the seconds after it.
//!
//! - A [`Ring`] per window holds each stream's newest samples in slots allocated once. Its
//!   capacity is the stream table's rate times the longer of the two windows, plus a tenth.
//! - A fault halt (the controller's latch going from clear or awaiting re-arm to a fault
//!   reason, [`LatchWatch`]) opens a dump. The ring is handed to the dump as its "before" part,
//!   and a fresh ring (zeroed lazily by the allocator) goes on filling. When the "after"
//!   window has passed, that ring is handed over too, and a writer thread writes
//!   `<dir>/<UTC time>-<reason>.mcap` (a `.part` renamed when complete).
//! - Another fault halt while a dump is open goes into the same file. If its own after
//!   window runs past the file's end, a second file follows. It starts where the first ends,
//!   so together they hold every sample, and each names its own halt.
//! - Memory: one ring fills while one is held by an open dump. The writer takes one job at a
//!   time and one more waits; a third blocks the tap until the writer is done. So at most six
//!   rings exist, and the tap reports the size of one at start-up.

use crate::channels::{add_stream_by_spec, record_bytes};
use crate::recorder::{write_options, FoxgloveSettings, RecordError, Recorder, StreamCounts};
use shared_types::samples::{halt_reason_name, ControllerStatus, LatchEvent, LatchWatch, Payload};
use shared_types::streams::{self, StreamSpec};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime};

/// How the black box runs.
#[derive(Debug, Clone)]
pub struct BlackBoxSettings {
    /// Where the files go.
    pub dir: PathBuf,
    /// Kept before a halt [ns] (cell.toml `recorder.blackbox_before_s`).
    pub before_ns: u64,
    /// Kept after a halt [ns] (cell.toml `recorder.blackbox_after_s`).
    pub after_ns: u64,
    /// The Foxglove channels of each file (the raw camera frames are always kept).
    pub foxglove: FoxgloveSettings,
    /// Names the clock in each file's metadata.
    pub clock_name: &'static str,
}

/// One stream's newest samples, in slots of whole 8-byte words so each is aligned for its
/// payload.
struct StreamRing {
    spec: &'static StreamSpec,
    slot_words: usize,
    words: Vec<u64>,
    times: Vec<u64>,
    head: usize,
    len: usize,
}

impl StreamRing {
    fn new(spec: &'static StreamSpec, capacity: usize) -> StreamRing {
        let slot_words = spec.payload_bytes.div_ceil(8);
        StreamRing {
            spec,
            slot_words,
            // vec![0; n] asks the allocator for zeroed memory: pages are only mapped as the
            // ring fills, so a fresh ring costs nothing at the halt.
            words: vec![0; capacity * slot_words],
            times: vec![0; capacity],
            head: 0,
            len: 0,
        }
    }

    fn capacity(&self) -> usize {
        self.times.len()
    }

    fn push(&mut self, bytes: &[u8], publish_ns: u64) {
        let slot = &mut self.words[self.head * self.slot_words..][..self.slot_words];
        bytemuck::cast_slice_mut::<u64, u8>(slot)[..bytes.len()].copy_from_slice(bytes);
        self.times[self.head] = publish_ns;
        self.head = (self.head + 1) % self.capacity();
        self.len = (self.len + 1).min(self.capacity());
    }

    /// Oldest first: (publish time, payload bytes).
    fn samples(&self) -> impl Iterator<Item = (u64, &[u8])> + '_ {
        let cap = self.capacity();
        (0..self.len).map(move |k| {
            let i = (self.head + cap - self.len + k) % cap;
            let slot = &self.words[i * self.slot_words..][..self.slot_words];
            let bytes = &bytemuck::cast_slice::<u64, u8>(slot)[..self.spec.payload_bytes];
            (self.times[i], bytes)
        })
    }
}

/// The newest samples of every stream the tap takes.
pub struct Ring {
    streams: Vec<StreamRing>,
}

impl Ring {
    /// A ring that holds `seconds` of each stream at its table rate, plus a tenth.
    pub fn new(specs: &[&'static StreamSpec], seconds: f64) -> Ring {
        let streams = specs
            .iter()
            .map(|spec| {
                let capacity = (spec.rate_hz * seconds * 1.1).ceil() as usize + 2;
                StreamRing::new(spec, capacity)
            })
            .collect();
        Ring { streams }
    }

    fn fresh(&self) -> Ring {
        let streams = self
            .streams
            .iter()
            .map(|s| StreamRing::new(s.spec, s.capacity()))
            .collect();
        Ring { streams }
    }

    /// Bytes the slots take, per stream.
    pub fn bytes_by_stream(&self) -> Vec<(&'static str, usize)> {
        self.streams
            .iter()
            .map(|s| (s.spec.name, s.words.len() * 8 + s.times.len() * 8))
            .collect()
    }

    fn push(&mut self, spec: &'static StreamSpec, bytes: &[u8], publish_ns: u64) {
        if let Some(s) = self.streams.iter_mut().find(|s| s.spec.name == spec.name) {
            s.push(bytes, publish_ns);
        }
    }
}

/// A fault halt: when (controller/status publish time) and why.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Halt {
    /// Publish time of the first latched status [ns, cell clock].
    pub t_ns: u64,
    /// The halt reason's wire value.
    pub reason: u32,
    /// Wall time when the tap saw it [ns since the Unix epoch], for the file name.
    pub wall_ns: u64,
}

struct OpenDump {
    halts: Vec<Halt>,
    start_ns: u64,
    end_ns: u64,
    before: Ring,
}

struct Job {
    halts: Vec<Halt>,
    start_ns: u64,
    end_ns: u64,
    parts: [Ring; 2],
}

/// What one dump wrote, or why it failed.
#[derive(Debug)]
pub struct DumpReport {
    /// The file (written) or the one it meant to write.
    pub path: PathBuf,
    /// The halts it holds.
    pub halts: Vec<Halt>,
    /// Samples per stream in the file.
    pub samples: Vec<(&'static str, u64)>,
    /// The window it covers [ns, cell clock].
    pub window_ns: (u64, u64),
    /// Why it failed, if it did.
    pub error: Option<String>,
}

/// The tap's black box.
pub struct BlackBox {
    settings: BlackBoxSettings,
    ring: Ring,
    latch: LatchWatch,
    open: Option<OpenDump>,
    /// Halts seen while a dump was open whose after window runs past its end.
    pending: Vec<Halt>,
    jobs: Option<mpsc::SyncSender<Job>>,
    reports: mpsc::Receiver<DumpReport>,
    writer: Option<JoinHandle<()>>,
}

impl BlackBox {
    /// A black box over `specs`, its files going to `settings.dir` (created here).
    pub fn start(
        specs: &[&'static StreamSpec],
        settings: BlackBoxSettings,
    ) -> std::io::Result<BlackBox> {
        std::fs::create_dir_all(&settings.dir)?;
        let seconds = settings.before_ns.max(settings.after_ns) as f64 * 1e-9;
        let ring = Ring::new(specs, seconds);
        let (jobs, job_rx) = mpsc::sync_channel::<Job>(1);
        let (report_tx, reports) = mpsc::channel();
        let writer_settings = settings.clone();
        let writer = std::thread::Builder::new()
            .name("blackbox-writer".into())
            .spawn(move || {
                for job in job_rx {
                    let report = write_dump(&writer_settings, job);
                    if report_tx.send(report).is_err() {
                        break;
                    }
                }
            })?;
        Ok(BlackBox {
            settings,
            ring,
            latch: LatchWatch::default(),
            open: None,
            pending: Vec::new(),
            jobs: Some(jobs),
            reports,
            writer: Some(writer),
        })
    }

    /// Bytes one ring takes [bytes], per stream.
    pub fn ring_bytes(&self) -> Vec<(&'static str, usize)> {
        self.ring.bytes_by_stream()
    }

    /// Takes one sample; a controller/status that latches a fault opens a dump.
    pub fn push<T: Payload>(&mut self, spec: &'static StreamSpec, sample: &T) {
        let publish_ns = sample.header().publish_time_ns;
        self.ring.push(spec, bytemuck::bytes_of(sample), publish_ns);
        if spec.name != streams::CONTROLLER_STATUS.spec.name {
            return;
        }
        let Ok(status) = bytemuck::try_from_bytes::<ControllerStatus>(bytemuck::bytes_of(sample))
        else {
            return;
        };
        if let Some(LatchEvent::FaultHalt(reason)) = self.latch.update(status) {
            self.on_halt(Halt {
                t_ns: publish_ns,
                reason,
                wall_ns: wall_ns(),
            });
        }
    }

    fn on_halt(&mut self, halt: Halt) {
        let after = self.settings.after_ns;
        match self.open.as_mut() {
            Some(open) => {
                open.halts.push(halt);
                if halt.t_ns + after > open.end_ns {
                    self.pending.push(halt);
                }
            }
            None => self.open_dump(
                vec![halt],
                halt.t_ns.saturating_sub(self.settings.before_ns),
                halt.t_ns + after,
            ),
        }
    }

    fn open_dump(&mut self, halts: Vec<Halt>, start_ns: u64, end_ns: u64) {
        let fresh = self.ring.fresh();
        let before = std::mem::replace(&mut self.ring, fresh);
        self.open = Some(OpenDump {
            halts,
            start_ns,
            end_ns,
            before,
        });
    }

    /// Closes the open dump once its window has passed (or at once with `force`, when the tap
    /// stops), and hands it to the writer. Returns the reports of dumps written since the
    /// last call.
    pub fn tick(&mut self, now_ns: u64, force: bool) -> Vec<DumpReport> {
        if let Some(open) = self.open.take_if(|o| force || now_ns >= o.end_ns) {
            let fresh = self.ring.fresh();
            let after = std::mem::replace(&mut self.ring, fresh);
            // Up to now, not the planned end: what came in since is in this ring, and the
            // next file starts with an empty one.
            let job = Job {
                halts: open.halts,
                start_ns: open.start_ns,
                end_ns: now_ns.max(open.start_ns),
                parts: [open.before, after],
            };
            if let Some(jobs) = &self.jobs {
                // Blocks only while the writer still has a job waiting (see the module doc).
                let _ = jobs.send(job);
            }
            // A halt whose after window ran past this file: a second file from here on
            // (when the tap stops, the first file already lists it and holds all there is).
            let pending = std::mem::take(&mut self.pending);
            if let (Some(end), false) = (pending.last().map(|h| h.t_ns), force) {
                self.open_dump(pending, now_ns, end + self.settings.after_ns);
            }
        }
        self.reports.try_iter().collect()
    }

    /// Writes what is open now and waits for the writer; returns every report not yet
    /// returned.
    pub fn finish(mut self, now_ns: u64) -> Vec<DumpReport> {
        let mut reports = self.tick(now_ns, true);
        drop(self.jobs.take());
        if let Some(w) = self.writer.take() {
            let _ = w.join();
        }
        reports.extend(self.reports.try_iter());
        reports
    }
}

fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// `2026-12-18T00-15-00.123Z-VisionStale.mcap`: UTC to the millisecond (dashes for colons, so
/// every file system and file picker takes it) and the first halt's reason.
pub fn file_name(halt: &Halt) -> String {
    let wall = SystemTime::UNIX_EPOCH + Duration::from_nanos(halt.wall_ns);
    let stamp = humantime::format_rfc3339_millis(wall)
        .to_string()
        .replace(':', "-");
    format!("{stamp}-{}.mcap", halt_reason_name(halt.reason))
}

fn write_dump(settings: &BlackBoxSettings, job: Job) -> DumpReport {
    let first = job.halts[0];
    let mut path = settings.dir.join(file_name(&first));
    let mut n = 1;
    while path.exists() {
        n += 1;
        path = settings
            .dir
            .join(file_name(&first).replace(".mcap", &format!("-{n}.mcap")));
    }
    let mut report = DumpReport {
        path: path.clone(),
        halts: job.halts.clone(),
        samples: Vec::new(),
        window_ns: (job.start_ns, job.end_ns),
        error: None,
    };
    match write_file(settings, &job, &path) {
        Ok(samples) => report.samples = samples,
        Err(e) => report.error = Some(format!("{e:#}")),
    }
    report
}

fn write_file(
    settings: &BlackBoxSettings,
    job: &Job,
    path: &Path,
) -> anyhow::Result<Vec<(&'static str, u64)>> {
    use anyhow::Context;
    let part = path.with_extension("mcap.part");
    let file = File::create(&part).with_context(|| format!("cannot create {}", part.display()))?;
    let mut foxglove = settings.foxglove.clone();
    foxglove.raw_images = true;
    let mut recorder = Recorder::new(
        BufWriter::with_capacity(1 << 20, file),
        write_options(Some(1)),
        foxglove,
        u64::MAX,
        BTreeMap::from([("clock".to_string(), settings.clock_name.to_string())]),
    )?;
    recorder.write_metadata(BLACKBOX_METADATA, metadata(settings, job))?;
    let specs: Vec<&'static StreamSpec> = job.parts[0].streams.iter().map(|s| s.spec).collect();
    for spec in &specs {
        add_stream_by_spec(&mut recorder, spec)?;
    }
    // Every sample of the window, in publish-time order across streams.
    let mut all: Vec<(u64, &'static StreamSpec, &[u8])> = job
        .parts
        .iter()
        .flat_map(|ring| ring.streams.iter())
        .flat_map(|s| s.samples().map(move |(t, b)| (t, s.spec, b)))
        .filter(|(t, _, _)| (job.start_ns..=job.end_ns).contains(t))
        .collect();
    all.sort_by_key(|(t, _, _)| *t);
    let mut counts: BTreeMap<&'static str, u64> = BTreeMap::new();
    for (_, spec, bytes) in &all {
        record_bytes(&mut recorder, spec, bytes)?;
        *counts.entry(spec.name).or_default() += 1;
    }
    let per_stream: Vec<(&'static str, StreamCounts)> = specs
        .iter()
        .map(|s| {
            let received = counts.get(s.name).copied().unwrap_or(0);
            (
                s.name,
                StreamCounts {
                    received,
                    ..Default::default()
                },
            )
        })
        .collect();
    recorder
        .finish(&per_stream)
        .map_err(|e: RecordError| anyhow::anyhow!(e))?;
    std::fs::rename(&part, path).with_context(|| format!("cannot rename {}", part.display()))?;
    Ok(specs
        .iter()
        .map(|s| (s.name, counts.get(s.name).copied().unwrap_or(0)))
        .collect())
}

/// Name of the metadata record that says what a black-box file holds.
pub const BLACKBOX_METADATA: &str = "robotcell.blackbox";

fn metadata(settings: &BlackBoxSettings, job: &Job) -> BTreeMap<String, String> {
    let halts: Vec<String> = job
        .halts
        .iter()
        .map(|h| format!("{}@{}", halt_reason_name(h.reason), h.t_ns))
        .collect();
    BTreeMap::from([
        ("clock".to_string(), settings.clock_name.to_string()),
        ("halts".to_string(), halts.join(",")),
        ("window_start_ns".to_string(), job.start_ns.to_string()),
        ("window_end_ns".to_string(), job.end_ns.to_string()),
        (
            "before_s".to_string(),
            (settings.before_ns as f64 * 1e-9).to_string(),
        ),
        (
            "after_s".to_string(),
            (settings.after_ns as f64 * 1e-9).to_string(),
        ),
        (
            "log_time".to_string(),
            "sample header publish_time_ns".to_string(),
        ),
        (
            "publish_time".to_string(),
            "sample header source_time_ns".to_string(),
        ),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::read::{decode, for_each_raw, RecordingReadError};
    use bytemuck::Zeroable;
    use shared_types::robot::Pose;
    use shared_types::samples::{HaltReason, RobotState};

    const MS: u64 = 1_000_000;

    fn settings(dir: &Path) -> BlackBoxSettings {
        BlackBoxSettings {
            dir: dir.to_path_buf(),
            before_ns: 1000 * MS,
            after_ns: 500 * MS,
            foxglove: FoxgloveSettings {
                enabled: false,
                e_t_tool: Pose::identity(),
                e_t_c: Pose::identity(),
                b_t_k: Pose::identity(),
                transforms_hz: 50.0,
                jpeg_quality: 75,
                raw_images: true,
                controller_hz: 100.0,
            },
            clock_name: "test",
        }
    }

    /// robot/state sequences and the halts of each file, in the order of their samples (the
    /// names may share a millisecond here).
    fn read_files(dir: &Path) -> Vec<(Vec<u64>, String)> {
        let files: Vec<PathBuf> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        let mut read = files
            .iter()
            .map(|f| {
                let mut seqs = Vec::new();
                let summary =
                    for_each_raw::<RecordingReadError>(f, &|t| t == "robot/state", |raw| {
                        seqs.push(decode::<RobotState>(&raw).header.sequence);
                        Ok(())
                    })
                    .unwrap();
                (seqs, summary.metadata[BLACKBOX_METADATA]["halts"].clone())
            })
            .collect::<Vec<_>>();
        read.sort_by_key(|(seqs, _)| seqs.first().copied());
        read
    }

    #[test]
    fn halts_in_a_row_give_files_that_hold_every_sample_between_them() {
        let dir = tempfile::tempdir().unwrap();
        let specs = [streams::ROBOT_STATE.spec, streams::CONTROLLER_STATUS.spec];
        let mut b = BlackBox::start(&specs, settings(dir.path())).unwrap();
        let mut state = RobotState::zeroed();
        let mut status = ControllerStatus::zeroed();
        let latch = |s: &mut ControllerStatus, r: HaltReason| {
            s.halt_latched = 1;
            s.halt_reason = r as u32;
        };
        latch(&mut status, HaltReason::AwaitingRearm);
        for ms in 0..4000u64 {
            let t = ms * MS;
            // A halt at 2 s, another reason at 2.3 s (its window runs past the first file's),
            // re-armed at 3 s.
            match ms {
                2000 => latch(&mut status, HaltReason::VisionStale),
                2300 => latch(&mut status, HaltReason::KinectStale),
                3000 => status = ControllerStatus::zeroed(),
                _ => {}
            }
            state.header.sequence = ms;
            state.header.publish_time_ns = t;
            status.header.sequence = ms;
            status.header.publish_time_ns = t;
            b.push(specs[0], &state);
            b.push(specs[1], &status);
            assert!(b.tick(t, false).iter().all(|r| r.error.is_none()));
        }
        let reports = b.finish(4000 * MS);
        assert!(reports.iter().all(|r| r.error.is_none()), "{reports:?}");
        let files = read_files(dir.path());
        assert_eq!(files.len(), 2, "{files:?}");
        let (first, second) = (&files[0], &files[1]);
        // 1 s before the first halt to 0.5 s after, both halts listed.
        assert_eq!(first.0.first(), Some(&1000));
        assert_eq!(first.0.last(), Some(&2500));
        assert_eq!(
            first.1,
            format!("VisionStale@{},KinectStale@{}", 2000 * MS, 2300 * MS)
        );
        // The second starts where the first ends and runs 0.5 s past the second halt.
        assert_eq!(second.0.first(), Some(&2501));
        assert_eq!(second.0.last(), Some(&2800));
        assert!(second.1.starts_with("KinectStale@"), "{}", second.1);
        for (seqs, _) in &files {
            assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1), "a gap");
        }
    }

    #[test]
    fn the_ring_keeps_the_newest_samples_in_order() {
        let mut ring = StreamRing::new(streams::ROBOT_STATE.spec, 3);
        let mut s = RobotState::zeroed();
        for seq in 0..5u64 {
            s.header.sequence = seq;
            ring.push(bytemuck::bytes_of(&s), seq * 10);
        }
        let kept: Vec<(u64, u64)> = ring
            .samples()
            .map(|(t, bytes)| {
                (
                    t,
                    bytemuck::pod_read_unaligned::<RobotState>(bytes)
                        .header
                        .sequence,
                )
            })
            .collect();
        assert_eq!(kept, [(20, 2), (30, 3), (40, 4)]);
    }

    #[test]
    fn the_file_name_says_when_and_why() {
        let halt = Halt {
            t_ns: 0,
            reason: HaltReason::VisionStale as u32,
            wall_ns: 1_766_016_900_123_000_000,
        };
        assert_eq!(
            file_name(&halt),
            "2025-12-18T00-15-00.123Z-VisionStale.mcap"
        );
    }
}
