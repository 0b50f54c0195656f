//! Issue 8: a fault-injection campaign of 20 faults on the running simulated cell. Every fault
//! must be detected within its budget, the arm must stand still with no collision and no limit
//! violation, and the cell must recover after a re-arm; chaos.json and chaos.png are written.
//! Issue 18: the kinds are taken in turn, so the 20 include the faults brought from outside:
//! a frozen robot state republished by a second publisher latches `InvalidInput`, a replayed
//! skeleton `ReplayedInput`, and a replayed re-arm of a latched cell is refused.

use cell_integration::{bin, retry_once_after_overrun, workspace, Attempt, Isolation, Proc};
use std::time::Duration;

/// The campaign runs the cell on real time (faults are timed on the wall).
#[test]
fn twenty_faults_halt_in_budget_and_recover() {
    retry_once_after_overrun("chaos", |k| campaign(&format!("chaos{k}")));
}

fn campaign(name: &str) -> Attempt<()> {
    let iso = Isolation::new(name);
    let out = iso.dir.path().join("chaos");
    let mut args = vec![
        "chaos".to_string(),
        "--faults".into(),
        "20".into(),
        "--seed".into(),
        "3".into(),
    ];
    args.extend(["--out".to_string(), out.display().to_string()]);
    args.extend([
        "--scenario".to_string(),
        workspace()
            .join("deploy/scenarios/three_screws.toml")
            .display()
            .to_string(),
    ]);
    args.extend(iso.cell_args(&workspace().join("deploy/config/cell.toml")));
    let mut chaos = Proc::start(&bin("cell"), &args);
    let status = chaos.wait_exit(Duration::from_secs(1200));
    chaos.rest();
    let log = chaos.seen.join("\n");
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("chaos.json"))
            .unwrap_or_else(|e| panic!("no chaos.json ({e}):\n{log}")),
    )
    .unwrap();
    let overruns: Vec<_> = report["records"]
        .as_array()
        .into_iter()
        .flatten()
        .filter(|r| r["halt_reason"] == "Overrun")
        .map(|r| r.to_string())
        .collect();
    if !overruns.is_empty() {
        return Attempt::MetOverrun(overruns.join("; "));
    }
    assert_eq!(report["faults"], 20, "{report}");
    assert_eq!(report["halted_in_budget"], 20, "{report}");
    assert_eq!(report["recovered"], 20, "{report}");
    assert_eq!(report["collisions"], 0, "{report}");
    assert_eq!(report["limit_violations"], 0, "{report}");
    assert_eq!(
        report["unexpected_latches"].as_array().map(Vec::len),
        Some(0),
        "{report}"
    );
    let records = report["records"].as_array().unwrap();
    let of_kind = |kind: &str| -> Vec<&serde_json::Value> {
        records.iter().filter(|r| r["kind"] == kind).collect()
    };
    for (kind, reason) in [
        ("frozen_robot_state", "InvalidInput"),
        ("replayed_skeleton", "ReplayedInput"),
    ] {
        assert!(!of_kind(kind).is_empty(), "no {kind} injected: {report}");
        for r in of_kind(kind) {
            assert_eq!(r["halt_reason"], reason, "{r}");
        }
    }
    assert!(!of_kind("replayed_rearm").is_empty(), "{report}");
    for r in of_kind("replayed_rearm") {
        assert_eq!(r["replayed_rearm_refused"], true, "{r}");
    }
    assert!(out.join("chaos.png").is_file());
    assert!(status.success(), "{log}");
    Attempt::Done(())
}
