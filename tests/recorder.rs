//! The recorder end to end: a synthetic run published through cell_runtime, tapped
//! in-process into MCAP, read back with the `mcap` crate (CRCs on); Foxglove messages checked
//! against the official JSON Schemas; chunk flushes while running; truncated and corrupt files
//! (plotted up to the cut, or refused with the file's name, never a panic);
//! and a replay into a fresh cell with the recorded payloads and spacing.

use bytemuck::Zeroable;
use cell_integration::{workspace, Isolation};
use cell_recorder::foxglove::FoxgloveTopic;
use cell_recorder::read::{for_each_raw, RecordingReadError};
use cell_recorder::recorder::{COUNTS_METADATA, LAYOUT_SCHEMA_ENCODING, RAW_ENCODING};
use cell_recorder::tap::{record, select_streams, TapOptions, TapSummary};
use cell_runtime::clock::monotonic_ns;
use cell_runtime::node::{CellNode, IpcSettings};
use cell_runtime::ports::Publisher;
use shared_types::config::CellConfig;
use shared_types::samples::*;
use shared_types::streams::{self, STREAMS};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::Duration;

const HEADER: usize = core::mem::size_of::<SampleHeader>();

fn config() -> CellConfig {
    cell_runtime::config::load(&workspace().join("deploy/config/cell.toml")).unwrap()
}

fn options(out: &Path) -> TapOptions {
    let cal = config().calibration;
    TapOptions {
        out: Some(out.to_path_buf()),
        blackbox: None,
        streams: select_streams(None).unwrap(),
        duration: None,
        zstd_level: Some(1),
        foxglove: cell_recorder::recorder::FoxgloveSettings {
            enabled: true,
            e_t_tool: cal.tool_in_flange.to_pose(),
            e_t_c: cal.camera_in_flange.to_pose(),
            b_t_k: cal.kinect_in_base.to_pose(),
            transforms_hz: 50.0,
            jpeg_quality: 75,
            raw_images: true,
            controller_hz: 100.0,
        },
        poll_period: Duration::from_millis(5),
        progress: None,
    }
}

/// A tap running in a thread of the test; stopped and joined by `finish` (or on drop).
struct Tap {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<TapSummary>>,
}

impl Tap {
    fn start(ipc: &IpcSettings, options: TapOptions) -> Tap {
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = mpsc::channel();
        let (ipc, flag) = (ipc.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let stopped = move || flag.load(Ordering::Relaxed);
            let mut clock = cell_runtime::clock::Clock::realtime();
            record(&ipc, &options, &mut clock, &stopped, || {
                ready_tx.send(()).unwrap()
            })
            .expect("tap failed")
        });
        ready_rx
            .recv_timeout(Duration::from_secs(60))
            .expect("tap never became ready");
        Tap {
            stop,
            thread: Some(thread),
        }
    }

    fn finish(mut self) -> TapSummary {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .take()
            .unwrap()
            .join()
            .expect("tap thread panicked")
    }
}

impl Drop for Tap {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// What the test published: per stream, (sequence, payload bytes after the header).
type Sent = BTreeMap<&'static str, Vec<(u64, Vec<u8>)>>;

fn send<T: Payload>(p: &mut Publisher<T>, sent: &mut Sent, value: &T) {
    let bytes = bytemuck::bytes_of(value);
    let seq = p
        .publish(monotonic_ns(), |s| {
            bytemuck::bytes_of_mut(s).copy_from_slice(bytes)
        })
        .unwrap();
    sent.entry(p.spec().name)
        .or_default()
        .push((seq, bytes[HEADER..].to_vec()));
}

fn robot_state(i: usize) -> RobotState {
    let mut s = RobotState::zeroed();
    let x = i as f64 * 1e-3;
    s.q = [x.sin() * 0.5, 0.5, -0.4, 1.0, 0.2, -0.7, 0.9];
    s.q_dot = [x.cos() * 0.1; 7];
    s.last_command_sequence = u64::MAX;
    s
}

fn command(i: usize) -> RobotCommand {
    let mut c = RobotCommand::zeroed();
    c.q = robot_state(i).q;
    c.mode = Mode::HandApproach as u32;
    c
}

fn status(i: usize) -> ControllerStatus {
    let mut s = ControllerStatus::zeroed();
    let (mode, hole) = match i * 4 / 300 {
        0 => (Mode::Halt, -1),
        1 => (Mode::HandApproach, -1),
        2 => (Mode::ScrewApproach, 1),
        _ => (Mode::CollaborativeTightening, 1),
    };
    s.mode = mode as u32;
    s.target_hole = hole;
    s.task_error = [0.1 * (i as f64 * 0.01).cos(); 6];
    s.q_dot = [0.01 * i as f64 / 300.0; 7];
    s.halt_latched = u32::from(i == 290);
    s.halt_reason = if i == 290 {
        HaltReason::VisionStale as u32
    } else {
        0
    };
    s.ticks = i as u64;
    s
}

fn frame(i: usize) -> Box<CameraImage> {
    let mut f: Box<CameraImage> = bytemuck::zeroed_box();
    f.width = IMAGE_WIDTH as u32;
    f.height = IMAGE_HEIGHT as u32;
    f.encoding = encoding::MONO8;
    f.stride = IMAGE_WIDTH as u32;
    f.q_at_capture = [0.01 * i as f64, 0.5, -0.25, -1.2, 0.0, 0.8, 1e-9 * i as f64];
    // Smooth, so that JPEG keeps it close; moving with i, so frames differ.
    for (k, p) in f.pixels.iter_mut().enumerate() {
        let (x, y) = (k % IMAGE_WIDTH, k / IMAGE_WIDTH);
        *p = (40 + (x / 8 + y / 6 + 3 * i) % 160) as u8;
    }
    f
}

fn skeleton(i: usize) -> KinectSkeleton {
    let mut s = KinectSkeleton::zeroed();
    s.tracked = 1;
    s.user_id = 1;
    for (j, p) in s.joints.iter_mut().enumerate() {
        *p = [0.1 * j as f64, 0.2 + i as f64 * 1e-3, 1.5];
    }
    s.confidence = [0.9; SKELETON_JOINTS];
    s
}

fn screws(i: usize) -> ScrewTable {
    let mut t = ScrewTable::zeroed();
    t.image_sequence = i as u64;
    t.hole_count = 3;
    t.target = 1;
    for (k, h) in t.holes[..3].iter_mut().enumerate() {
        h.id = k as u32;
        h.state = HoleState::Inserted as u32;
        h.base_position = [0.1 * k as f64, -0.6, 0.4];
        h.image_point = [500.0, 400.0];
    }
    t
}

fn mode(i: usize) -> SupervisorMode {
    let mut m = SupervisorMode::zeroed();
    m.mode = if i < 10 {
        Mode::Halt
    } else {
        Mode::HandApproach
    } as u32;
    m.reason = if i < 10 {
        TransitionReason::Startup
    } else {
        TransitionReason::HandSeen
    } as u32;
    m.transition_count = u64::from(i >= 10);
    m.target_hole = -1;
    m
}

fn truth(_: usize) -> WorldTruth {
    let mut t = WorldTruth::zeroed();
    t.tool_axis = [0.0, -1.0, 0.0];
    t.contact_hole = -1;
    t
}

/// Publishes a few hundred samples on every stream, at roughly 1 kHz.
fn publish_run(ipc: &IpcSettings) -> Sent {
    let node = CellNode::create("synthetic", ipc).unwrap();
    let mut sent = Sent::new();
    let (mut st, mut cmd, mut cs) = (
        node.publisher(&streams::ROBOT_STATE).unwrap(),
        node.publisher(&streams::ROBOT_COMMAND).unwrap(),
        node.publisher(&streams::CONTROLLER_STATUS).unwrap(),
    );
    let mut cam = node.publisher(&streams::CAMERA_IMAGE).unwrap();
    let mut kin = node.publisher(&streams::KINECT_SKELETON).unwrap();
    let mut scr = node.publisher(&streams::VISION_SCREWS).unwrap();
    let mut md = node.publisher(&streams::SUPERVISOR_MODE).unwrap();
    let mut rearm = node.publisher(&streams::OPERATOR_REARM).unwrap();
    let mut tr = node.publisher(&streams::WORLD_TRUTH).unwrap();
    for i in 0..300 {
        send(&mut st, &mut sent, &robot_state(i));
        send(&mut cmd, &mut sent, &command(i));
        send(&mut cs, &mut sent, &status(i));
        if i % 30 == 0 {
            send(&mut cam, &mut sent, &*frame(i));
        }
        if i % 10 == 0 {
            send(&mut kin, &mut sent, &skeleton(i));
            send(&mut scr, &mut sent, &screws(i));
            send(&mut md, &mut sent, &mode(i / 10));
            send(&mut tr, &mut sent, &truth(i));
        }
        if i % 150 == 0 {
            let mut r = RearmRequest::zeroed();
            r.fill(shared_types::samples::HaltReason::AwaitingRearm);
            r.requester_pid = 42;
            send(&mut rearm, &mut sent, &r);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    sent
}

fn record_synthetic(iso: &Isolation, out: &Path) -> (Sent, TapSummary) {
    record_synthetic_with(iso, out, true)
}

fn record_synthetic_with(iso: &Isolation, out: &Path, raw_images: bool) -> (Sent, TapSummary) {
    let ipc = IpcSettings::new(&iso.root, &iso.prefix).unwrap();
    let mut options = options(out);
    options.foxglove.raw_images = raw_images;
    let tap = Tap::start(&ipc, options);
    let sent = publish_run(&ipc);
    // Let the tap take the last samples before it stops.
    std::thread::sleep(Duration::from_millis(100));
    (sent, tap.finish())
}

fn schema_validators() -> BTreeMap<&'static str, jsonschema::Validator> {
    FoxgloveTopic::ALL
        .iter()
        .map(|t| {
            let schema: serde_json::Value = serde_json::from_str(t.schema()).unwrap();
            (t.topic(), jsonschema::validator_for(&schema).unwrap())
        })
        .collect()
}

#[test]
fn a_synthetic_run_round_trips_through_mcap() {
    let iso = Isolation::new("rec_roundtrip");
    let out = iso.dir.path().join("run.mcap");
    let (sent, tap) = record_synthetic(&iso, &out);
    let bytes = std::fs::read(&out).unwrap();

    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a finished file has a summary");
    // Every stream of the table has a raw channel whose schema decodes it.
    for spec in STREAMS {
        let ch = summary
            .channels
            .values()
            .find(|c| c.topic == spec.name)
            .unwrap_or_else(|| panic!("{}", spec.name));
        assert_eq!(ch.message_encoding, RAW_ENCODING);
        let schema = ch.schema.as_ref().unwrap();
        assert_eq!(schema.name, (spec.type_name)());
        assert_eq!(schema.encoding, LAYOUT_SCHEMA_ENCODING);
        let layout: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
        assert_eq!(layout["size"], spec.payload_bytes);
        assert_eq!(layout["fields"][0]["name"], "header");
    }
    // Foxglove schema names are exact.
    let names: BTreeMap<&str, &str> = summary
        .channels
        .values()
        .filter(|c| c.message_encoding == "json")
        .map(|c| (c.topic.as_str(), c.schema.as_ref().unwrap().name.as_str()))
        .collect();
    for t in FoxgloveTopic::ALL {
        assert_eq!(
            names.get(t.topic()),
            Some(&t.schema_name()),
            "{}",
            t.topic()
        );
    }

    // Read every message back with CRC validation on.
    let validators = schema_validators();
    let mut got: BTreeMap<String, Vec<(u64, Vec<u8>)>> = BTreeMap::new();
    let mut foxglove: BTreeMap<String, usize> = BTreeMap::new();
    let stream = mcap::MessageStream::new_with_options(
        &bytes,
        mcap::read::Options::ValidateChunkCrcs.into(),
    )
    .unwrap();
    for m in stream {
        let m = m.unwrap();
        if m.channel.message_encoding == RAW_ENCODING {
            let h: SampleHeader = bytemuck::pod_read_unaligned(&m.data[..HEADER]);
            assert_eq!(m.log_time, h.publish_time_ns);
            assert_eq!(m.publish_time, h.source_time_ns);
            got.entry(m.channel.topic.clone())
                .or_default()
                .push((h.sequence, m.data[HEADER..].to_vec()));
        } else {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            let validator = &validators[m.channel.topic.as_str()];
            let errors: Vec<String> = validator.iter_errors(&v).map(|e| e.to_string()).collect();
            assert!(errors.is_empty(), "{}: {errors:?}", m.channel.topic);
            *foxglove.entry(m.channel.topic.clone()).or_default() += 1;
        }
    }
    for t in FoxgloveTopic::ALL {
        assert!(
            foxglove.get(t.topic()).copied().unwrap_or(0) > 0,
            "no {} messages",
            t.topic()
        );
    }

    // Counts: written = published - dropped, as the metadata says.
    let meta_index = summary
        .metadata_indexes
        .iter()
        .find(|i| i.name == COUNTS_METADATA)
        .unwrap();
    let counts = mcap::read::metadata(&bytes, meta_index).unwrap().metadata;
    for (name, c) in &tap.counts {
        let published = sent[name].len() as u64;
        let written = got.get(*name).map_or(0, Vec::len) as u64;
        let dropped: u64 = counts[&format!("{name}/dropped")].parse().unwrap();
        assert_eq!(
            counts[&format!("{name}/received")],
            written.to_string(),
            "{name}"
        );
        assert_eq!(c.received, written, "{name}");
        assert_eq!(
            written,
            published - dropped,
            "{name}: {published} published, {dropped} dropped"
        );
        // Every written sample is byte-for-byte the one published under that sequence.
        let by_seq: BTreeMap<u64, &Vec<u8>> = sent[name].iter().map(|(s, b)| (*s, b)).collect();
        for (seq, body) in &got[*name] {
            assert_eq!(&by_seq[seq], &body, "{name} sequence {seq}");
        }
    }
}

/// By default the camera frames are recorded only as JPEG, and the reader gives them
/// back as camera/image: every frame taken, header and joints exact, pixels within JPEG's error.
#[test]
fn a_jpeg_only_recording_gives_back_every_camera_frame() {
    let iso = Isolation::new("rec_jpeg");
    let out = iso.dir.path().join("jpeg.mcap");
    let (sent, tap) = record_synthetic_with(&iso, &out, false);
    let bytes = std::fs::read(&out).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let topics: Vec<&str> = summary
        .channels
        .values()
        .map(|c| c.topic.as_str())
        .collect();
    assert!(
        !topics.contains(&"camera/image"),
        "raw frames recorded: {topics:?}"
    );
    let camera = summary
        .channels
        .values()
        .find(|c| c.topic == FoxgloveTopic::Camera.topic())
        .unwrap();
    assert_eq!(camera.metadata["format"], "jpeg");
    assert_eq!(camera.metadata["jpeg_quality"], "75");
    assert_eq!(camera.metadata["raw_frames"], "none");

    let camera_counts = tap
        .counts
        .iter()
        .find(|(n, _)| *n == "camera/image")
        .unwrap()
        .1;
    let by_seq: BTreeMap<u64, &Vec<u8>> =
        sent["camera/image"].iter().map(|(s, b)| (*s, b)).collect();
    let mut frames = 0u64;
    let fields = core::mem::offset_of!(CameraImage, pixels) - HEADER;
    let read = for_each_raw::<RecordingReadError>(&out, &|t| t == "camera/image", |raw| {
        let mut f: Box<CameraImage> = bytemuck::zeroed_box();
        bytemuck::bytes_of_mut(f.as_mut()).copy_from_slice(raw.data);
        assert_eq!(raw.log_time, f.header.publish_time_ns);
        assert_eq!(raw.publish_time, f.header.source_time_ns);
        let published = by_seq[&f.header.sequence];
        // Joints and size fields exact; pixels close.
        assert_eq!(&raw.data[HEADER..HEADER + fields], &published[..fields]);
        let error: u64 = f
            .pixels
            .iter()
            .zip(&published[fields..])
            .map(|(a, b)| u64::from(a.abs_diff(*b)))
            .sum();
        let mean = error as f64 / IMAGE_BYTES as f64;
        assert!(mean < 2.0, "frame {}: mean error {mean}", f.header.sequence);
        frames += 1;
        Ok(())
    })
    .unwrap();
    assert!(frames >= 8, "{frames} frames");
    assert_eq!(frames, camera_counts.received);
    assert_eq!(read.messages["camera/image"], frames);
    // Ten 786 KB frames in well under a tenth of their raw size, with everything else.
    assert!(bytes.len() < 10 * IMAGE_BYTES / 10, "{} bytes", bytes.len());
}

#[test]
fn plot_draws_figure_3_from_the_recording() {
    let iso = Isolation::new("rec_plot");
    let out = iso.dir.path().join("run.mcap");
    record_synthetic(&iso, &out);
    let png = iso.dir.path().join("fig3.png");
    let fig = cell_recorder::plot_figure3(&out, &png).unwrap();
    let labels: Vec<String> = fig
        .bands
        .iter()
        .map(cell_recorder::plot::Figure3::label)
        .collect();
    assert_eq!(labels, ["HA", "SA hole 1", "CT hole 1"]);
    // The synthetic status latches VisionStale on one sample; the next one clears it.
    let marks: Vec<_> = fig.marks.iter().map(|m| m.kind.clone()).collect();
    use cell_recorder::marks::MarkKind;
    assert_eq!(
        marks,
        [MarkKind::FaultHalt("VisionStale".into()), MarkKind::Rearm]
    );
    assert!(fig.t.len() > 200, "{}", fig.t.len());
    let data = std::fs::read(&png).unwrap();
    assert_eq!(&data[1..4], b"PNG");
    assert!(data.len() > 10_000, "{} bytes", data.len());
}

#[test]
fn the_tap_finishes_chunks_while_running() {
    let iso = Isolation::new("rec_flush");
    let ipc = IpcSettings::new(&iso.root, &iso.prefix).unwrap();
    let out = iso.dir.path().join("live.mcap");
    let tap = Tap::start(&ipc, options(&out));
    let node = CellNode::create("flush_pub", &ipc).unwrap();
    let mut st = node.publisher(&streams::ROBOT_STATE).unwrap();
    let start = monotonic_ns();
    let mut i = 0;
    while monotonic_ns() < start + 2_500_000_000 {
        st.publish(monotonic_ns(), |s| *s = robot_state(i)).unwrap();
        i += 1;
        std::thread::sleep(Duration::from_millis(1));
    }
    // What a SIGKILL would leave: the file as it is now, with no summary.
    let copied_at = monotonic_ns();
    let partial = std::fs::read(&out).unwrap();
    drop(tap);
    let stream =
        mcap::MessageStream::new_with_options(&partial, mcap::read::Options::IgnoreEndMagic.into())
            .unwrap();
    let newest = stream
        .map_while(Result::ok)
        .filter(|m| m.channel.topic == "robot/state")
        .map(|m| m.log_time)
        .max()
        .expect("finished chunks hold robot/state samples");
    // Chunks are finished every second: at most about that much is missing (generous slack).
    assert!(
        copied_at - newest < 2_000_000_000,
        "newest flushed sample is {} ms old",
        (copied_at - newest) / 1_000_000
    );
}

fn corrupt_cases(good: &[u8]) -> Vec<(String, Vec<u8>)> {
    let mut cases = Vec::new();
    for cut in [
        0,
        5,
        8,
        40,
        good.len() / 3,
        good.len() / 2,
        good.len() - 30,
        good.len() - 1,
    ] {
        cases.push((format!("truncated at {cut}"), good[..cut].to_vec()));
    }
    let step = (good.len() / 97).max(1);
    for at in (0..good.len())
        .step_by(step)
        // The end magic, the footer's CRC, and its length (which then runs past the end: a
        // corrupt length in a closed file is not a truncation).
        .chain([good.len() - 1, good.len() - 12, good.len() - 36])
    {
        let mut bad = good.to_vec();
        bad[at] ^= 0x5a;
        cases.push((format!("byte {at} flipped"), bad));
    }
    cases
}

#[test]
fn truncated_or_corrupt_recordings_get_clear_errors() {
    let iso = Isolation::new("rec_corrupt");
    let good_path = iso.dir.path().join("good.mcap");
    record_synthetic(&iso, &good_path);
    let good = std::fs::read(&good_path).unwrap();
    let bad_path: PathBuf = iso.dir.path().join("bad.mcap");
    let png = iso.dir.path().join("bad.png");
    let ipc = IpcSettings::new(&iso.root, &format!("{}r", iso.prefix)).unwrap();
    let mut plotted_truncated = 0;
    for (case, bytes) in corrupt_cases(&good) {
        std::fs::write(&bad_path, &bytes).unwrap();
        let plot = std::panic::catch_unwind(|| cell_recorder::plot_figure3(&bad_path, &png));
        let plot = plot.unwrap_or_else(|_| panic!("{case}: plot panicked"));
        match plot {
            // A truncated file is plotted up to its last complete chunk, and says so.
            Ok(fig) if case.starts_with("truncated") => {
                let t = fig.truncated.expect(&case);
                assert!(t.offset <= bytes.len() as u64, "{case}: {t}");
                assert!(t.to_string().contains("ends mid-record"), "{case}: {t}");
                plotted_truncated += 1;
            }
            Ok(_) => panic!("{case}: a corrupt file was plotted"),
            Err(e) => {
                let err = e.to_string();
                assert!(err.contains("bad.mcap"), "{case}: {err}");
            }
        }
        let names = vec!["kinect/skeleton".to_string()];
        let replay = std::panic::catch_unwind(|| {
            cell_recorder::replay::replay(&ipc, &bad_path, &names, 50.0, &|| false)
        });
        let err = replay
            .unwrap_or_else(|_| panic!("{case}: replay panicked"))
            .expect_err(&case)
            .to_string();
        assert!(err.contains("bad.mcap"), "{case}: {err}");
    }
    // The cuts at a half and near the end leave whole chunks of controller/status.
    assert!(
        plotted_truncated >= 2,
        "{plotted_truncated} truncated files plotted"
    );
    let missing =
        cell_recorder::plot_figure3(&iso.dir.path().join("nothing.mcap"), &png).unwrap_err();
    assert!(missing.to_string().contains("nothing.mcap"), "{missing}");
}

#[test]
fn replay_republishes_recorded_payloads_with_their_spacing_in_real_time() {
    let iso = Isolation::new("rec_replay");
    let ipc = IpcSettings::new(&iso.root, &iso.prefix).unwrap();
    let out = iso.dir.path().join("kinect.mcap");
    let mut opts = options(&out);
    opts.streams = vec!["kinect/skeleton"];
    let tap = Tap::start(&ipc, opts);
    let node = CellNode::create("kinect_pub", &ipc).unwrap();
    let mut kin = node.publisher(&streams::KINECT_SKELETON).unwrap();
    let mut sent = Sent::new();
    for i in 0..40 {
        send(&mut kin, &mut sent, &skeleton(i));
        // A 300 ms gap in the middle, 20 ms elsewhere.
        std::thread::sleep(Duration::from_millis(if i == 19 { 300 } else { 20 }));
    }
    std::thread::sleep(Duration::from_millis(100));
    tap.finish();
    let mut recorded = Vec::new();
    cell_recorder::read::for_each_raw::<cell_recorder::read::RecordingReadError>(
        &out,
        &|_| true,
        |r| {
            recorded.push(r.log_time);
            Ok(())
        },
    )
    .unwrap();

    // Replay into a fresh cell, with a reader subscribed first.
    let fresh = Isolation::new("rec_replay2");
    let ipc2 = IpcSettings::new(&fresh.root, &fresh.prefix).unwrap();
    let reader_node = CellNode::create("replay_reader", &ipc2).unwrap();
    let mut reader = reader_node.every(&streams::KINECT_SKELETON).unwrap();
    let (path, ipc_r) = (out.clone(), ipc2.clone());
    let replayer = std::thread::spawn(move || {
        cell_recorder::replay::replay(
            &ipc_r,
            &path,
            &["kinect/skeleton".to_string()],
            1.0,
            &|| false,
        )
    });
    let mut got: Vec<(u64, Vec<u8>)> = Vec::new();
    let deadline = monotonic_ns() + 60_000_000_000;
    while got.len() < recorded.len() && monotonic_ns() < deadline {
        reader.drain(monotonic_ns(), |s| {
            got.push((
                s.header.publish_time_ns,
                bytemuck::bytes_of(s)[HEADER..].to_vec(),
            ));
        });
        std::thread::sleep(Duration::from_millis(2));
    }
    let published = replayer.join().unwrap().unwrap();
    assert_eq!(published["kinect/skeleton"], recorded.len() as u64);
    assert_eq!(
        got.len(),
        recorded.len(),
        "dropped: {:?}",
        reader.counters()
    );
    let bodies: Vec<&Vec<u8>> = sent["kinect/skeleton"].iter().map(|(_, b)| b).collect();
    for (k, (_, body)) in got.iter().enumerate() {
        assert_eq!(body, bodies[k], "sample {k}");
    }
    // Spacing: never earlier than recorded; the long gap survives; generous upper bounds.
    let rec_span = recorded.last().unwrap() - recorded[0];
    let rep_span = got.last().unwrap().0 - got[0].0;
    assert!(
        rep_span + 5_000_000 >= rec_span,
        "replayed {rep_span} ns, recorded {rec_span} ns"
    );
    assert!(
        rep_span < rec_span + 2_000_000_000,
        "replayed {rep_span} ns, recorded {rec_span} ns"
    );
    let gaps = |t: &[u64]| t.windows(2).map(|w| w[1] - w[0]).collect::<Vec<_>>();
    let rec_gaps = gaps(&recorded);
    let rep_gaps = gaps(&got.iter().map(|g| g.0).collect::<Vec<_>>());
    let longest = rec_gaps
        .iter()
        .enumerate()
        .max_by_key(|(_, g)| **g)
        .unwrap()
        .0;
    assert!(
        rep_gaps[longest] + 5_000_000 >= rec_gaps[longest],
        "{rep_gaps:?} vs {rec_gaps:?}"
    );
}
