//! `cell check`: the shipped config passes; copies with an unknown key, a wrong type, a NaN or
//! a non-orthonormal rotation fail with a message that names the key.

use cell_integration::{bin, workspace};
use std::process::Command;

fn check(text: &str) -> (bool, String) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cell.toml");
    std::fs::write(&path, text).unwrap();
    let out = Command::new(bin("cell"))
        .args(["check", "--quiet"])
        .arg(&path)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The shipped config with the rotation of the line starting `line_start` made non-orthonormal.
fn skew(line_start: &str) -> String {
    let text = shipped();
    let lines: Vec<String> = text
        .lines()
        .map(|l| {
            if l.starts_with(line_start) {
                l.replacen("[[1.0, 0.0, 0.0]", "[[1.0, 0.2, 0.0]", 1)
            } else {
                l.to_string()
            }
        })
        .collect();
    lines.join("\n")
}

fn shipped() -> String {
    std::fs::read_to_string(workspace().join("deploy/config/cell.toml")).unwrap()
}

#[test]
fn the_shipped_config_passes_and_prints_the_table() {
    let out = Command::new(bin("cell"))
        .arg("check")
        .arg(workspace().join("deploy/config/cell.toml"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("| robot/state |"), "{stdout}");
}

#[test]
fn broken_copies_fail_naming_the_key() {
    let cases = [
        (
            "unknown key",
            shipped().replace("[flank]\n", "[flank]\nflank_colour = \"red\"\n"),
            "flank_colour",
        ),
        (
            "wrong type",
            shipped().replace("rate_hz = 1000.0", "rate_hz = \"fast\""),
            "controller.rate_hz",
        ),
        (
            "nan",
            shipped().replace("fx = 880.0", "fx = nan"),
            "camera.fx",
        ),
        (
            "skewed rotation",
            skew("tool_in_flange = {"),
            "calibration.tool_in_flange.rotation",
        ),
        (
            "unknown stream",
            shipped().replace("[streams.\"robot/state\"]", "[streams.\"robot/stat\"]"),
            "robot/stat",
        ),
        (
            "simulated time without a simulated robot",
            format!(
                "{}\n[sim]\nclock = \"sim\"\n",
                shipped().replace("takes_scenario = true", "takes_scenario = false")
            ),
            "sim.clock",
        ),
        (
            "a camera latency longer than a frame",
            format!("{}\n[sim]\ncamera_latency_ms = 50.0\n", shipped()),
            "sim.camera_latency_ms",
        ),
    ];
    for (what, text, key) in cases {
        assert_ne!(text, shipped(), "{what}: the edit did not apply");
        let (ok, stderr) = check(&text);
        assert!(!ok, "{what}: accepted");
        assert!(
            stderr.contains(key),
            "{what}: message does not name {key}: {stderr}"
        );
    }
}
