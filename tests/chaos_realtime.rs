//! The fault campaign on real time: a short campaign keeps the wall-clock evidence (`cell
//! chaos --realtime`), alone in its test binary so that no simulated campaign loads the
//! machine beside it.

use cell_integration::{
    bin, is_running, retry_once_after_machine_stall, started_pid, workspace, Attempt, Isolation,
    Proc,
};
use std::time::Duration;

/// On real time: a short campaign, the wall-clock evidence. A machine pause that halts the
/// cell is recorded as one; the campaign then runs once more.
#[test]
#[ignore = "long tier: the real-time campaign"]
fn a_short_campaign_on_real_time_halts_in_budget_and_recovers() {
    retry_once_after_machine_stall("chaos", |k| realtime(&format!("chaos_rt{k}")));
}

fn realtime(name: &str) -> Attempt<()> {
    let iso = Isolation::new(name);
    let out = iso.dir.path().join("chaos");
    let mut args: Vec<String> = [
        "chaos",
        "--faults",
        "12",
        "--seed",
        "5",
        "--realtime",
        "--out",
    ]
    .map(String::from)
    .to_vec();
    args.push(out.display().to_string());
    let scenario = workspace().join("deploy/scenarios/three_screws.toml");
    args.extend(["--scenario".to_string(), scenario.display().to_string()]);
    args.extend(iso.cell_args(&workspace().join("deploy/config/cell.toml")));
    let mut chaos = Proc::start(&bin("cell"), &args);
    let status = chaos.wait_exit(Duration::from_secs(900));
    chaos.rest();
    let log = chaos.seen.join("\n");
    let r: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("chaos.json"))
            .unwrap_or_else(|e| panic!("no chaos.json ({e}):\n{log}")),
    )
    .unwrap();
    if r["machine_pauses"] != 0 {
        return Attempt::MetOverrun(format!("{} machine pauses", r["machine_pauses"]));
    }
    assert_eq!(r["clock"], "realtime");
    assert_eq!(r["passed"], 12, "{r}");
    assert_eq!(r["collisions"], 0);
    assert!(status.success(), "{log}");
    for (name, pid) in chaos.seen.iter().filter_map(|l| started_pid(l)) {
        assert!(!is_running(pid), "{name} (pid {pid}) still runs");
    }
    Attempt::Done(())
}
