//! Protection against replayed data: a recording can never re-arm a cell, and streams that
//! move the arm are not replayed into an armed cell unless asked for explicitly.

use cell_integration::{bin, shipped_config, start_scenario, Isolation};
use std::process::Command;
use std::time::Duration;

fn replay(iso: &Isolation, streams: &str, extra: &[&str]) -> (bool, String) {
    let mut args = vec![
        "replay".to_string(),
        iso.dir.path().join("none.mcap").display().to_string(),
        "--streams".into(),
        streams.into(),
    ];
    args.extend(iso.cell_args(&shipped_config()));
    args.extend(extra.iter().map(|s| s.to_string()));
    let out = Command::new(bin("cell")).args(&args).output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn a_recording_can_never_re_arm_a_cell() {
    let iso = Isolation::new("norearm");
    let (ok, stderr) = replay(&iso, "camera/image,operator/rearm", &[]);
    assert!(!ok, "replaying operator/rearm was accepted");
    assert!(
        stderr.contains("refusing to replay operator/rearm"),
        "{stderr}"
    );
}

#[test]
fn the_robot_streams_are_not_replayed_into_an_armed_cell() {
    let iso = Isolation::new("armedreplay");
    let mut cell = start_scenario(&iso, "three_screws", &shipped_config(), &["--no-tap"]);
    cell.wait_for(Duration::from_secs(120), "arming", |l| {
        l.contains("controller armed").then_some(())
    });
    for stream in ["robot/state", "robot/command", "supervisor/mode"] {
        let (ok, stderr) = replay(&iso, stream, &[]);
        assert!(!ok, "{stream} replayed into an armed cell");
        assert!(
            stderr.contains("controller is armed") && stderr.contains(stream),
            "{stderr}"
        );
    }
    // Asked for explicitly, it gets past that check (and fails on the missing file instead).
    let (ok, stderr) = replay(&iso, "robot/state", &["--into-armed-cell"]);
    assert!(!ok && !stderr.contains("controller is armed"), "{stderr}");
}
