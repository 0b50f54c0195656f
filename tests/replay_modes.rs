//! Replaying a recorded run's perception (camera/image and kinect/skeleton) into a
//! cell without its camera and Kinect drives the real screw vision, supervisor and controller
//! through the same sequence of SA and CT transitions, screw by screw, as the recorded run.
//! The recorded run is the shared three_screws run (`cell_integration::shared_run`). Both
//! cells run on simulated time; the replayed one is paced to the wall (`--pace
//! realtime`), as the replay is.
//!
//! The recording it replays holds the camera as JPEG only (`cell run`'s default).
//!
//! Replayed samples are refused unless asked for: that cell was started for replay
//! (`controller.accept_replayed_input`). The same replay into a cell that was not latches
//! `ReplayedInput` and never leaves Halt.

use cell_integration::{bin, recorded_three_screws, workspace, Isolation, Proc};
use std::path::Path;
use std::time::Duration;

fn run_args(iso: &Isolation, config: &Path, out: &Path, extra: &[&str]) -> Vec<String> {
    let mut args = vec!["run".to_string(), "--scenario".into()];
    args.push(
        workspace()
            .join("deploy/scenarios/three_screws.toml")
            .display()
            .to_string(),
    );
    args.extend(["--out".to_string(), out.display().to_string()]);
    args.extend(extra.iter().map(|s| s.to_string()));
    args.extend(iso.cell_args(config));
    args
}

/// The transitions into SA and CT, with the screw each went for (flicker between Halt and HA
/// depends on sub-frame timing and is left out).
fn sa_ct(summary: &serde_json::Value) -> Vec<String> {
    summary["transitions"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|t| matches!(t["to"].as_str(), Some("SA") | Some("CT")))
        .map(|t| t["to"].as_str().unwrap().to_string())
        .collect()
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// The shipped config without the camera and the Kinect, whose streams the replay provides;
/// started for replay (its controller takes replayed samples) when `for_replay`.
fn config_without_sensors(dir: &Path, for_replay: bool) -> std::path::PathBuf {
    let text = std::fs::read_to_string(workspace().join("deploy/config/cell.toml")).unwrap();
    let mut kept = Vec::new();
    for block in text.split("[[launcher.process]]") {
        if block.contains("binary = \"cell-camera\"") || block.contains("binary = \"cell-kinect\"")
        {
            continue;
        }
        kept.push(block);
    }
    let mut text = kept.join("[[launcher.process]]");
    if for_replay {
        text = text.replacen(
            "[controller]\n",
            "[controller]\naccept_replayed_input = true\n",
            1,
        );
        assert!(text.contains("accept_replayed_input = true"));
    }
    let path = dir.join("no_sensors.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn replay_args(iso: &Isolation, mcap: &Path, config: &Path) -> Vec<String> {
    let mut args = vec!["replay".to_string(), mcap.display().to_string()];
    args.extend(["--streams".into(), "camera/image,kinect/skeleton".into()]);
    args.extend(iso.cell_args(config));
    args
}

/// The recorded run (the shared three_screws run, recorder on): its summary and recording.
fn recorded() -> (serde_json::Value, std::path::PathBuf) {
    let shared = recorded_three_screws();
    assert!(shared.run.status.success(), "the recorded run failed");
    (shared.run.summary, shared.out.join("cell.mcap"))
}

/// `--duration` for a replayed cell: an upper bound only, the test stops the cell once the
/// replay is done (or the cell has refused it).
fn replayed_duration(original: &serde_json::Value) -> String {
    format!("{:.1}", original["duration_s"].as_f64().unwrap() + 30.0)
}

#[test]
#[ignore = "long tier: a full-length real-time run; the fast tier replays into a cell in the refusal test below and with the recorded spacing in recorder.rs"]
fn replayed_perception_reproduces_the_mode_sequence_in_real_time() {
    let (original, mcap) = recorded();
    // The replay works from what `cell run` keeps by default, JPEG frames only.
    let bytes = std::fs::read(&mcap).unwrap();
    let channels = mcap::Summary::read(&bytes).unwrap().unwrap().channels;
    let camera: Vec<(&str, &str)> = channels
        .values()
        .filter(|c| c.topic.contains("camera"))
        .map(|c| {
            let format = c.metadata.get("format").map_or("raw", String::as_str);
            (c.topic.as_str(), format)
        })
        .collect();
    assert_eq!(camera, [("/foxglove/camera", "jpeg")], "camera channels");
    drop(bytes);

    let replayed = Isolation::new("rep");
    let b = replayed.dir.path().join("b");
    let reduced = config_without_sensors(replayed.dir.path(), true);
    let d = replayed_duration(&original);
    let mut second = Proc::start(
        &bin("cell"),
        // The replay is paced by the wall, so the replayed cell's simulated time is too.
        &run_args(
            &replayed,
            &reduced,
            &b,
            &["--no-tap", "--duration", &d, "--pace", "realtime"],
        ),
    );
    second.wait_for(Duration::from_secs(60), "arming", |l| {
        l.contains("controller armed").then_some(())
    });
    let mut replay = Proc::start(&bin("cell"), &replay_args(&replayed, &mcap, &reduced));
    assert!(
        replay.wait_exit(Duration::from_secs(600)).success(),
        "cell replay failed"
    );
    second.signal(libc::SIGTERM);
    second.wait_exit(Duration::from_secs(120));
    let again = summary(&b);
    assert!(!sa_ct(&original).is_empty(), "{original}");
    assert_eq!(
        sa_ct(&again),
        sa_ct(&original),
        "recorded:\n{original}\nreplayed:\n{again}"
    );
}

/// Path 6: a cell that was not started for replay refuses the same recording.
#[test]
fn a_cell_not_started_for_replay_refuses_a_replay_in_real_time() {
    let (original, mcap) = recorded();
    let live = Isolation::new("live");
    let c = live.dir.path().join("c");
    let not_for_replay = config_without_sensors(live.dir.path(), false);
    let d = replayed_duration(&original);
    let mut third = Proc::start(
        &bin("cell"),
        &run_args(
            &live,
            &not_for_replay,
            &c,
            &["--no-tap", "--duration", &d, "--pace", "realtime"],
        ),
    );
    third.wait_for(Duration::from_secs(60), "arming", |l| {
        l.contains("controller armed").then_some(())
    });
    let _replay = Proc::start(&bin("cell"), &replay_args(&live, &mcap, &not_for_replay));
    third.wait_for(Duration::from_secs(120), "the ReplayedInput latch", |l| {
        l.contains("FAULT HALT: ReplayedInput").then_some(())
    });
    third.signal(libc::SIGTERM);
    third.wait_exit(Duration::from_secs(120));
    let refused = summary(&c);
    assert!(
        sa_ct(&refused).is_empty(),
        "moved on replayed data: {refused}"
    );
    let halts: Vec<&str> = refused["fault_halts"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|h| h["reason"].as_str())
        .collect();
    assert_eq!(halts.first(), Some(&"ReplayedInput"), "{refused}");
}
