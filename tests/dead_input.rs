//! The supervisor starts no mode on a dead input: with the Kinect killed, no look-over (an
//! HA to the controller) starts until the restarted Kinect is fresh, and no fault halt
//! follows. On simulated time, with no fault before it, the fault lands on the same cell every
//! time: noisy_kinect_fast tightens its first screw until 22.24 s and then looks over the
//! place where the operator put the second one in meanwhile (docs/src/concepts/modes.md).
//! Before this gate the look-over started 450 ms after the kill, before the launcher had
//! restarted the Kinect, and the controller latched KinectStale at once.

use cell_integration::{bin, shipped_config, workspace, Isolation, Proc};
use std::path::Path;
use std::time::Duration;

/// A campaign file of one fault, `kind` on `target` in `mode` at `t_s` of the first run of
/// `scenario` (name as in its [scenario] table). With one target and one kind the matrix has a
/// single cell per mode, so seed 1 draws exactly this fault again (`cell chaos --only` checks).
fn one_fault_campaign(dir: &Path, scenario: &str, target: &str, kind: &str, mode: &str, t_s: f64) {
    std::fs::create_dir_all(dir).unwrap();
    let record = serde_json::json!({
        "target": target, "kind": kind, "mode": mode, "run": 1, "t_fault_s": t_s,
        "outcome": "halted_in_bound", "detect_ms": null,
    });
    let campaign = serde_json::json!({
        "scenario": scenario, "seed": 1, "clock": "sim", "faults": 1, "records": [record],
    });
    std::fs::write(dir.join("chaos.json"), campaign.to_string()).unwrap();
}

/// Reruns that fault (`cell chaos --only 1`); returns the rerun's record and the launcher's
/// lines.
fn rerun(
    iso: &Isolation,
    scenario: &str,
    target: &str,
    kind: &str,
) -> (serde_json::Value, Vec<String>) {
    let out = iso.dir.path().join("chaos");
    let file = workspace().join(format!("deploy/scenarios/{scenario}.toml"));
    let mut args: Vec<String> = ["chaos", "--only", "1", "--faults", "1", "--seed", "1"]
        .map(String::from)
        .to_vec();
    args.extend(["--targets", target, "--kinds", kind].map(String::from));
    args.extend(["--scenario".into(), file.display().to_string()]);
    args.extend(["--out".into(), out.display().to_string()]);
    args.extend(iso.cell_args(&shipped_config()));
    let mut chaos = Proc::start(&bin("cell"), &args);
    let status = chaos.wait_exit(Duration::from_secs(300));
    chaos.rest();
    let log = chaos.seen.join("\n");
    let text = std::fs::read_to_string(out.join("only-1/chaos.json"))
        .unwrap_or_else(|e| panic!("no rerun report ({e}):\n{log}"));
    let report: serde_json::Value = serde_json::from_str(&text).unwrap();
    let records = report["records"].as_array().unwrap();
    assert_eq!(records.len(), 1, "{report}");
    assert_eq!(records[0]["campaign_fault"], 1, "{report}");
    assert_eq!(
        report["unexpected_latches"].as_array().map(Vec::len),
        Some(0),
        "{report}\n{log}"
    );
    assert!(status.success(), "cell chaos exited with {status}:\n{log}");
    assert!(iso.shm_files().is_empty(), "{:?}", iso.shm_files());
    (records[0].clone(), chaos.seen.clone())
}

/// The first line at or after `from` that contains `what`.
fn find(lines: &[String], from: usize, what: &str) -> Option<usize> {
    (from..lines.len()).find(|&i| lines[i].contains(what))
}

#[test]
fn a_kinect_killed_before_a_look_over_holds_it_back_until_the_kinect_is_fresh() {
    let iso = Isolation::new("dead_kinect");
    // 0.45 s before CT ends: the Kinect is still dead when the look-over is due (the launcher
    // restarts it 500 ms after the kill, on the cell's clock).
    let dir = iso.dir.path().join("chaos");
    one_fault_campaign(&dir, "noisy_kinect_fast", "kinect", "kill", "CT", 21.8);
    let (record, lines) = rerun(&iso, "noisy_kinect_fast", "kinect", "kill");
    let log = lines.join("\n");
    assert_eq!(record["outcome"], "no_halt", "{record}\n{log}");
    assert_eq!(record["halt_reason"], "none", "{record}");
    assert!(record.get("dead_start_ms").is_none(), "{record}");
    assert_eq!(record["recovered"], true, "{record}");
    let killed = find(&lines, 0, "kinect exited (signal 9)").expect("the kill");
    let restarted = find(&lines, killed, "started kinect").expect("the restart");
    // The look-over still comes, once the restarted Kinect publishes: it was held, not lost.
    let looked = find(&lines, killed, "-> HA (LookOver)").expect("no look-over after the kill");
    assert!(
        looked > restarted,
        "a look-over started on the dead Kinect:\n{log}"
    );
    assert!(
        find(&lines, killed, "FAULT HALT").is_none(),
        "a fault halt followed the kill:\n{log}"
    );
}

#[test]
fn only_needs_the_campaign_file_and_names_what_is_wrong() {
    let iso = Isolation::new("only_bad");
    let out = iso.dir.path().join("none");
    let scenario = workspace().join("deploy/scenarios/three_screws.toml");
    let base = |only: &str| {
        let mut a: Vec<String> = ["chaos", "--faults", "10", "--only", only]
            .map(String::from)
            .to_vec();
        a.extend(["--scenario".into(), scenario.display().to_string()]);
        a.extend(["--out".into(), out.display().to_string()]);
        a.extend(iso.cell_args(&shipped_config()));
        a
    };
    for (only, says) in [
        ("530", "chaos.json"),
        ("0", "numbered from 1"),
        ("19@", "19@27.052"),
    ] {
        let o = std::process::Command::new(bin("cell"))
            .args(base(only))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains(says),
            "--only {only}: {err}"
        );
        assert!(
            !(err.contains(" (pid ") || String::from_utf8_lossy(&o.stdout).contains(" (pid ")),
            "--only {only} started a cell"
        );
    }
    // A file of another seed is refused: its draws are not this seed's.
    one_fault_campaign(&out, "three_screws", "kinect", "kill", "HA", 26.5);
    let mut args = base("1");
    args.extend(["--seed".into(), "2".into()]);
    let o = std::process::Command::new(bin("cell"))
        .args(&args)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("seed 1"), "{err}");
}
