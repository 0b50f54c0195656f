//! The real `cell-camera --source opencv` reads an image sequence and an MJPG video
//! written from rendered frames and publishes every frame on camera/image, 1024x768, stamped
//! at capture and carrying the q of the robot/state the test publishes; frames of another size
//! are rejected unless --resize; a missing file or device exits non-zero with a clear message.

use bytemuck::Zeroable;
use cell_camera::scene::{flank_facing_flange, reference_scenario, truth_from_scenario};
use cell_camera::{RenderSetup, SimRenderer};
use cell_integration::{bin, event, workspace, Isolation, Proc};
use cell_runtime::clock::monotonic_ns;
use cell_runtime::node::{CellNode, IpcSettings};
use opencv::core::{Mat, Size, Vector};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc, videoio};
use shared_types::config::PoseConfig;
use shared_types::samples::{RobotState, IMAGE_BYTES, IMAGE_HEIGHT, IMAGE_WIDTH};
use shared_types::streams;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// One received frame: sequence, capture stamp, q at capture, pixels.
type Received = (u64, u64, [f64; 7], Vec<u8>);

const LONG: Duration = Duration::from_secs(60);
const FRAMES: usize = 5;
const Q: [f64; 7] = [0.1, 0.4, -0.2, -1.3, 0.1, 0.9, 0.3];

/// Five rendered frames, the camera sliding along the flank.
fn rendered_frames() -> Vec<Vec<u8>> {
    let s = reference_scenario();
    let tool = PoseConfig {
        translation: [0.0, 0.0, 0.12],
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    };
    let mut r = SimRenderer::new(RenderSetup::from_scenario(&s, &tool)).unwrap();
    let truth = truth_from_scenario(&s, &[1, 4]).unwrap();
    (0..FRAMES)
        .map(|i| {
            let flange = flank_facing_flange([0.01 * i as f64, -0.35, 0.5]);
            r.prepare_at_flange(&truth, &flange, i as u64).unwrap();
            let mut px = vec![0u8; IMAGE_BYTES];
            r.draw((&mut px[..]).try_into().unwrap());
            px
        })
        .collect()
}

fn mat(px: &[u8]) -> Mat {
    Mat::new_rows_cols_with_data(IMAGE_HEIGHT as i32, IMAGE_WIDTH as i32, px)
        .unwrap()
        .try_clone()
        .unwrap()
}

fn write_pngs(dir: &Path, frames: &[Vec<u8>], size: Option<Size>) -> PathBuf {
    for (i, px) in frames.iter().enumerate() {
        let mut m = mat(px);
        if let Some(size) = size {
            let mut small = Mat::default();
            imgproc::resize(&m, &mut small, size, 0.0, 0.0, imgproc::INTER_AREA).unwrap();
            m = small;
        }
        assert!(imgcodecs::imwrite(
            dir.join(format!("frames_{i:04}.png")).to_str().unwrap(),
            &m,
            &Vector::new()
        )
        .unwrap());
    }
    dir.join("frames_%04d.png")
}

fn write_avi(path: &Path, frames: &[Vec<u8>]) {
    let fourcc = videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
    let size = Size::new(IMAGE_WIDTH as i32, IMAGE_HEIGHT as i32);
    let mut w =
        videoio::VideoWriter::new(path.to_str().unwrap(), fourcc, 30.0, size, true).unwrap();
    assert!(w.is_opened().unwrap(), "OpenCV can write MJPG");
    for px in frames {
        let mut bgr = Mat::default();
        imgproc::cvt_color_def(&mat(px), &mut bgr, imgproc::COLOR_GRAY2BGR).unwrap();
        w.write(&bgr).unwrap();
    }
    w.release().unwrap();
}

/// A config whose robot/state budget survives a stalled test thread on a loaded machine.
fn lenient_config(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(workspace().join("deploy/config/cell.toml")).unwrap();
    let marker = "[streams.\"robot/state\"]\nstaleness_budget_ms = 40.0";
    assert!(
        text.contains(marker),
        "cell.toml's robot/state budget moved"
    );
    let path = dir.join("cell.toml");
    std::fs::write(
        &path,
        text.replace(
            marker,
            "[streams.\"robot/state\"]\nstaleness_budget_ms = 5000.0",
        ),
    )
    .unwrap();
    path
}

/// Publishes robot/state with q = [`Q`] every 5 ms until dropped.
struct RobotStand {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl RobotStand {
    fn start(settings: IpcSettings) -> RobotStand {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = std::thread::spawn(move || {
            let node = CellNode::create("robot_stand", &settings).unwrap();
            let mut out = node.publisher(&streams::ROBOT_STATE).unwrap();
            while !flag.load(Ordering::Relaxed) {
                out.publish(monotonic_ns(), |s| {
                    *s = RobotState::zeroed();
                    s.q = Q;
                    s.last_command_sequence = u64::MAX;
                })
                .unwrap();
                std::thread::sleep(Duration::from_millis(5));
            }
        });
        RobotStand {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for RobotStand {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.thread.take().map(|t| t.join());
    }
}

/// Runs `cell-camera --source opencv` on `input` until it reaches the end of the file, and
/// returns every published frame (header source time, q, pixels) and its summary.
fn publish_file(name: &str, input: &Path, extra: &[&str]) -> (Vec<Received>, serde_json::Value) {
    let iso = Isolation::new(name);
    let settings = IpcSettings::new(&iso.root, &iso.prefix).unwrap();
    let config = lenient_config(iso.dir.path());
    let node = CellNode::create("test", &settings).unwrap();
    let mut images = node.every(&streams::CAMERA_IMAGE).unwrap();
    let _robot = RobotStand::start(settings);
    std::thread::sleep(Duration::from_millis(100));
    let mut args: Vec<String> = [
        "--source",
        "opencv",
        "--rate",
        "10",
        "--file",
        input.to_str().unwrap(),
    ]
    .map(String::from)
    .into();
    args.extend(extra.iter().map(|s| s.to_string()));
    args.extend(iso.cell_args(&config));
    let started = monotonic_ns();
    let mut camera = Proc::start(&bin("cell-camera"), &args);
    let mut got = Vec::new();
    let mut take = |images: &mut cell_runtime::ports::Every<_>| {
        images.drain(monotonic_ns(), |im: &shared_types::samples::CameraImage| {
            assert_eq!((im.width, im.height, im.stride), (1024, 768, 1024));
            got.push((
                im.header.sequence,
                im.header.source_time_ns,
                im.q_at_capture,
                im.pixels.to_vec(),
            ));
        });
    };
    let deadline = Instant::now() + LONG;
    while cell_integration::is_running(camera.pid()) && Instant::now() < deadline {
        take(&mut images);
        std::thread::sleep(Duration::from_millis(5));
    }
    let status = camera.wait_exit(LONG);
    take(&mut images);
    assert!(status.success(), "cell-camera exited with {status}");
    camera.rest();
    let summary = camera
        .seen
        .iter()
        .find_map(|l| event(l, "summary"))
        .expect("a summary");
    let ended = monotonic_ns();
    for (_, t, _, _) in &got {
        assert!(
            *t > started && *t < ended,
            "capture stamp {t} outside the run"
        );
    }
    (got, summary)
}

fn check_frames(got: &[Received], summary: &serde_json::Value) {
    assert_eq!(got.len(), FRAMES, "{summary}");
    assert_eq!(summary["published"], FRAMES, "{summary}");
    for (i, (seq, _, q, _)) in got.iter().enumerate() {
        assert_eq!(*seq, i as u64);
        assert_eq!(*q, Q, "q at capture comes from robot/state");
    }
    assert!(
        got.windows(2).all(|w| w[1].1 > w[0].1),
        "capture stamps move forward"
    );
}

fn mean_abs_diff(a: &[u8], b: &[u8]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(&x, &y)| (x as f64 - y as f64).abs())
        .sum::<f64>()
        / a.len() as f64
}

#[test]
fn an_image_sequence_and_a_video_are_published_frame_by_frame() {
    let dir = tempfile::tempdir().unwrap();
    let frames = rendered_frames();
    let pattern = write_pngs(dir.path(), &frames, None);
    let (got, summary) = publish_file("cvpng", &pattern, &[]);
    check_frames(&got, &summary);
    for (g, f) in got.iter().zip(&frames) {
        assert!(g.3 == *f, "PNG frames arrive byte for byte");
    }

    let avi = dir.path().join("frames.avi");
    write_avi(&avi, &frames);
    let (got, summary) = publish_file("cvavi", &avi, &[]);
    check_frames(&got, &summary);
    for (g, f) in got.iter().zip(&frames) {
        let d = mean_abs_diff(&g.3, f);
        assert!(d < 3.0, "MJPG frame differs by {d} grey levels on average");
    }
}

#[test]
fn frames_of_another_size_are_rejected_unless_resized() {
    let dir = tempfile::tempdir().unwrap();
    let pattern = write_pngs(dir.path(), &rendered_frames(), Some(Size::new(640, 480)));
    let message = failing_run(&["--source", "opencv", "--file", pattern.to_str().unwrap()]);
    assert!(
        message.contains("640x480") && message.contains("--resize"),
        "{message}"
    );
    let (got, summary) = publish_file("cvresize", &pattern, &["--resize"]);
    check_frames(&got, &summary);
}

#[test]
fn a_missing_file_or_device_exits_with_a_clear_message() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nothing.avi");
    let message = failing_run(&["--source", "opencv", "--file", missing.to_str().unwrap()]);
    assert!(
        message.contains("nothing.avi") && message.contains("no such file"),
        "{message}"
    );
    let garbage = dir.path().join("garbage.avi");
    std::fs::write(&garbage, b"not a video").unwrap();
    let message = failing_run(&["--source", "opencv", "--file", garbage.to_str().unwrap()]);
    assert!(message.contains("garbage.avi: cannot open"), "{message}");
    let message = failing_run(&["--source", "opencv", "--device", "97"]);
    assert!(message.contains("/dev/video97"), "{message}");
}

/// Runs cell-camera, expecting a non-zero exit; returns its stderr. Kills it after a minute.
fn failing_run(args: &[&str]) -> String {
    let iso = Isolation::new("cvfail");
    let mut child = Command::new(bin("cell-camera"))
        .args(args)
        .args(iso.cell_args(&workspace().join("deploy/config/cell.toml")))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + LONG;
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("cell-camera {args:?} did not exit");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    assert!(!status.success(), "cell-camera {args:?} should fail: {err}");
    err
}
