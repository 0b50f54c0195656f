//! The black box: `cell run` keeps one beside the continuous recording. A camera
//! killed in SA fault-halts the controller (VisionStale), and the tap writes one file into
//! DIR/blackbox holding `blackbox_before_s` before the halt and `blackbox_after_s` after it:
//! raw camera frames, robot/state at 1 kHz with no gap, and the halt in controller/status.
//! On simulated time, with the windows shortened in the config to keep the test short.

use cell_integration::{shipped_config, signal_camera_in_sa, Isolation};
use cell_recorder::blackbox::BLACKBOX_METADATA;
use cell_recorder::read::{decode, for_each_raw};
use cell_recorder::recorder::RAW_ENCODING;
use shared_types::samples::{ControllerStatus, HaltReason, RobotState};
use shared_types::streams;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

const BEFORE_S: f64 = 3.0;
const AFTER_S: f64 = 2.0;

/// The shipped config with short black-box windows.
fn config_with_short_windows(iso: &Isolation) -> PathBuf {
    let text = std::fs::read_to_string(shipped_config()).unwrap();
    let mut config: toml::Value = toml::from_str(&text).unwrap();
    let recorder = config["recorder"].as_table_mut().unwrap();
    recorder.insert("blackbox_before_s".into(), BEFORE_S.into());
    recorder.insert("blackbox_after_s".into(), AFTER_S.into());
    let path = iso.dir.path().join("cell.toml");
    std::fs::write(&path, toml::to_string(&config).unwrap()).unwrap();
    path
}

#[test]
fn a_camera_killed_in_sa_leaves_one_black_box_file_around_the_halt() {
    let iso = Isolation::new("blackbox");
    let config = config_with_short_windows(&iso);
    let (mut cell, halt) = signal_camera_in_sa(&iso, &config, libc::SIGKILL);
    assert_eq!(halt, "VisionStale", "{}", cell.seen.join("\n"));
    // The tap's own lines go to the terminal, not through the launcher: watch the directory.
    let dir = iso.dir.path().join("out/blackbox");
    let finished = |d: &Path| {
        std::fs::read_dir(d)
            .into_iter()
            .flatten()
            .flatten()
            .any(|e| e.path().extension().is_some_and(|x| x == "mcap"))
    };
    let deadline = Instant::now() + Duration::from_secs(300);
    while !finished(&dir) {
        assert!(
            Instant::now() < deadline,
            "no black-box file in {}",
            dir.display()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    cell.signal(libc::SIGTERM);
    cell.wait_exit(Duration::from_secs(120));
    cell.rest();

    let files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let file = &files[0];
    let name = file.file_name().unwrap().to_str().unwrap();
    assert!(name.ends_with("-VisionStale.mcap"), "{name}");

    // The raw camera frames are in it, and the metadata names the halt.
    let bytes = std::fs::read(file).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(summary
        .channels
        .values()
        .any(|c| c.topic == streams::CAMERA_IMAGE.spec.name && c.message_encoding == RAW_ENCODING));
    let index = summary
        .metadata_indexes
        .iter()
        .find(|i| i.name == BLACKBOX_METADATA)
        .unwrap();
    let meta = mcap::read::metadata(&bytes, index).unwrap().metadata;
    assert!(meta["halts"].starts_with("VisionStale@"), "{meta:?}");
    drop(bytes);

    let names = [
        streams::ROBOT_STATE.spec.name,
        streams::CONTROLLER_STATUS.spec.name,
        streams::CAMERA_IMAGE.spec.name,
    ];
    let mut states: Vec<(u64, u64)> = Vec::new();
    let mut frames = Vec::new();
    let mut halted_ns = None;
    let read = for_each_raw::<anyhow::Error>(file, &|t| names.contains(&t), |raw| {
        match raw.spec.name {
            n if n == names[0] => {
                let s: RobotState = decode(&raw);
                states.push((s.header.sequence, raw.log_time));
            }
            n if n == names[1] => {
                let s: ControllerStatus = decode(&raw);
                if halted_ns.is_none() && s.latched() == Some(HaltReason::VisionStale) {
                    halted_ns = Some(raw.log_time);
                }
            }
            _ => frames.push(raw.log_time),
        }
        Ok(())
    })
    .unwrap();
    let halted_ns = halted_ns.expect("the halt is in controller/status");
    let (first, last) = (states[0].1, states.last().unwrap().1);
    let before = (halted_ns - first) as f64 * 1e-9;
    let after = (last - halted_ns) as f64 * 1e-9;
    println!(
        "{name}: {} robot/state samples from {before:.3} s before the halt to {after:.3} s after, {} camera frames; {:?}",
        states.len(),
        frames.len(),
        read.messages
    );
    // The windows, to within a tick of robot/state.
    assert!((before - BEFORE_S).abs() <= 0.002, "{before} s before");
    assert!(
        (AFTER_S - 0.002..=AFTER_S + 0.05).contains(&after),
        "{after} s after"
    );
    // robot/state at 1 kHz with no gap.
    for w in states.windows(2) {
        assert_eq!(w[1].0, w[0].0 + 1, "robot/state gap at {:?}", w);
    }
    // Raw frames up to the kill (the camera is dead after it, and the launcher restarts it).
    let frames_before = frames.iter().filter(|t| **t <= halted_ns).count() as f64;
    let rate = streams::CAMERA_IMAGE.spec.rate_hz;
    let budget_s = 0.2;
    assert!(
        frames_before >= (BEFORE_S - budget_s) * rate * 0.9,
        "{frames_before} frames before the halt"
    );
}
