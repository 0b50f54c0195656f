//! The stratified fault campaign. On simulated time one fault of every kind (fast tier), and
//! every reachable cell of the matrix (target x kind x mode) once (long tier): every fault
//! shows what its cell must, a halt within its bound where the broken input is critical, no
//! halt elsewhere, nothing unsafe either way. A campaign stopped with SIGINT writes what it has and stops the cell;
//! bad input is refused before anything starts. The real-time campaign is
//! `chaos_realtime.rs`, a binary of its own so that no simulated campaign loads the machine
//! beside it.

use cell_integration::{bin, is_running, started_pid, workspace, Isolation, Proc};
use std::path::Path;
use std::time::Duration;

fn chaos_args(iso: &Isolation, out: &Path, extra: &[&str]) -> Vec<String> {
    let mut args: Vec<String> = ["chaos", "--out"].map(String::from).to_vec();
    args.push(out.display().to_string());
    args.extend(extra.iter().map(|s| s.to_string()));
    if !extra.contains(&"--scenario") {
        let scenario = workspace().join("deploy/scenarios/three_screws.toml");
        args.extend(["--scenario".to_string(), scenario.display().to_string()]);
    }
    args.extend(iso.cell_args(&workspace().join("deploy/config/cell.toml")));
    args
}

/// Reachable cells, from the matrix the tool prints (one row per target and kind, four
/// modes each).
fn reachable_cells() -> usize {
    let out = std::process::Command::new(bin("cell"))
        .args(["chaos", "--print-matrix"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let rows = text
        .lines()
        .skip(2)
        .filter(|l| !l.contains("not injected"))
        .count();
    4 * rows
}

fn report(out: &Path, log: &str) -> serde_json::Value {
    serde_json::from_str(
        &std::fs::read_to_string(out.join("chaos.json"))
            .unwrap_or_else(|e| panic!("no chaos.json ({e}):\n{log}")),
    )
    .unwrap()
}

/// Every process the campaign's launcher started is gone.
fn assert_children_gone(chaos: &Proc) {
    let pids: Vec<(String, i32)> = chaos.seen.iter().filter_map(|l| started_pid(l)).collect();
    assert!(!pids.is_empty(), "no process started");
    for (name, pid) in pids {
        assert!(!is_running(pid), "{name} (pid {pid}) still runs");
    }
}

#[test]
#[ignore = "long tier: the full matrix, every cell once; the fast tier injects every fault kind"]
fn every_cell_of_the_matrix_shows_its_expected_outcome_on_simulated_time() {
    let iso = Isolation::new("chaos_matrix");
    let out = iso.dir.path().join("chaos");
    let cells = reachable_cells();
    let faults = cells.to_string();
    let mut chaos = Proc::start(
        &bin("cell"),
        &chaos_args(&iso, &out, &["--faults", &faults, "--seed", "3"]),
    );
    let status = chaos.wait_exit(Duration::from_secs(1800));
    chaos.rest();
    let log = chaos.seen.join("\n");
    let r = report(&out, &log);
    println!(
        "{}",
        chaos
            .seen
            .iter()
            .rev()
            .find(|l| l.contains("faults on"))
            .unwrap_or(&String::new())
    );
    assert_eq!(r["clock"], "sim", "{log}");
    assert_eq!(r["reachable_cells"], cells);
    assert_eq!(r["least_hits_per_cell"], 1, "every cell once: {r}");
    let records = r["records"].as_array().unwrap();
    assert_eq!(records.len(), cells);
    let failed: Vec<String> = records
        .iter()
        .filter(|x| {
            let o = x["outcome"].as_str().unwrap();
            !matches!(
                o,
                "halted_in_bound" | "became_harmless" | "no_halt" | "halted_once_critical"
            ) || x["recovered"] != true
                || x["collisions"] != 0
                || x["limit_violations"] != 0
                || x["replayed_rearm_refused"] == false
        })
        .map(|x| x.to_string())
        .collect();
    assert!(failed.is_empty(), "failed faults:\n{}", failed.join("\n"));
    assert_eq!(r["passed"], cells, "{r}");
    assert_eq!(r["needless_halts"], 0);
    assert_eq!(r["over_stop_bound"], 0);
    assert_eq!(
        r["unexpected_latches"].as_array().map(Vec::len),
        Some(0),
        "{r}"
    );
    // Both outcomes are exercised: faults that must halt did, faults that must not did not.
    let halted = records
        .iter()
        .filter(|x| x["outcome"] == "halted_in_bound")
        .count();
    let not = records.iter().filter(|x| x["outcome"] == "no_halt").count();
    assert!(
        halted >= cells / 2 && not >= cells / 5,
        "{halted} halted, {not} did not"
    );
    // A stuck camera in SA halts on the age of its data.
    let stuck = records
        .iter()
        .find(|x| x["target"] == "camera" && x["kind"] == "stuck" && x["mode"] == "SA")
        .expect("the stuck camera in SA");
    assert_eq!(stuck["halt_reason"], "VisionStale", "{stuck}");
    assert!(out.join("chaos.png").is_file());
    assert!(status.success(), "{log}");
    assert_children_gone(&chaos);
    assert!(iso.shm_files().is_empty(), "{:?}", iso.shm_files());
}

/// The fault kinds the campaign knows, from its `--help` ("Possible values" of `--kinds`).
fn kinds() -> Vec<String> {
    let out = std::process::Command::new(bin("cell"))
        .args(["chaos", "--help"])
        .output()
        .unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    let section = text.split("--kinds").nth(1).unwrap();
    let section = section.split("--targets").next().unwrap();
    section
        .lines()
        .filter_map(|l| l.trim().strip_prefix("- ")?.split(':').next())
        .map(str::to_string)
        .collect()
}

/// Every fault kind on the Kinect, which takes them all, on simulated time: two faults each,
/// the first in the Halt the cell starts in, the next in the mode it reaches then (HA, where
/// the skeleton is critical), each judged as in the full matrix (the long tier's).
#[test]
fn every_fault_kind_shows_its_expected_outcome_on_simulated_time() {
    let kinds = kinds();
    assert!(kinds.len() >= 6, "{kinds:?}");
    for kind in &kinds {
        let iso = Isolation::new(&format!("chaos_{kind}"));
        let out = iso.dir.path().join("chaos");
        let mut chaos = Proc::start(
            &bin("cell"),
            &chaos_args(
                &iso,
                &out,
                &[
                    "--faults",
                    "2",
                    "--seed",
                    "3",
                    "--targets",
                    "kinect",
                    "--kinds",
                    kind,
                ],
            ),
        );
        let status = chaos.wait_exit(Duration::from_secs(300));
        chaos.rest();
        let log = chaos.seen.join("\n");
        let r = report(&out, &log);
        let records = r["records"].as_array().unwrap();
        assert_eq!(records.len(), 2, "{kind}: {r}");
        for x in records {
            println!(
                "{kind}: {} in {}: {} ({})",
                x["target"], x["mode"], x["outcome"], x["halt_reason"]
            );
            assert_eq!(x["kind"], kind.as_str(), "{x}");
            assert_eq!(x["recovered"], true, "{x}");
            assert_eq!(x["collisions"], 0, "{x}");
            assert_eq!(x["limit_violations"], 0, "{x}");
        }
        assert_eq!(r["passed"], 2, "{kind}: {r}\n{log}");
        assert!(status.success(), "{kind}: {log}");
        assert_children_gone(&chaos);
        assert!(iso.shm_files().is_empty(), "{:?}", iso.shm_files());
    }
}

#[test]
fn a_campaign_stopped_by_sigint_writes_its_records_and_stops_the_cell() {
    let iso = Isolation::new("chaos_int");
    let out = iso.dir.path().join("chaos");
    let mut chaos = Proc::start(&bin("cell"), &chaos_args(&iso, &out, &["--faults", "1000"]));
    for _ in 0..3 {
        chaos.wait_for(Duration::from_secs(300), "a fault halt", |l| {
            l.contains("FAULT HALT").then_some(())
        });
    }
    chaos.signal(libc::SIGINT);
    let status = chaos.wait_exit(Duration::from_secs(120));
    chaos.rest();
    let log = chaos.seen.join("\n");
    assert_eq!(status.code(), Some(130), "{log}");
    let r = report(&out, &log);
    assert_eq!(r["interrupted"], true);
    let n = r["records"].as_array().unwrap().len();
    assert!((1..1000).contains(&n), "{n} records");
    assert_children_gone(&chaos);
    assert!(iso.shm_files().is_empty(), "{:?}", iso.shm_files());
}

#[test]
fn bad_input_is_refused_before_anything_starts() {
    let iso = Isolation::new("chaos_bad");
    let out = iso.dir.path().join("chaos");
    let missing = iso.dir.path().join("no_such.toml").display().to_string();
    for (extra, says) in [
        (vec!["--faults", "0"], "0 faults would show nothing"),
        (vec!["--scenario", missing.as_str()], "no_such.toml"),
        (
            vec!["--targets", "camera", "--kinds", "bad_sample"],
            "no reachable cell",
        ),
        (vec!["--realtime", "--clock", "sim"], "contradict"),
    ] {
        let o = std::process::Command::new(bin("cell"))
            .args(chaos_args(&iso, &out, &extra))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains(says),
            "{extra:?}: {err}"
        );
        assert!(
            !(err.contains(" (pid ") || String::from_utf8_lossy(&o.stdout).contains(" (pid ")),
            "{extra:?} started a cell"
        );
    }
}
