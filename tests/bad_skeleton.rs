//! Bad skeleton input, at the level of the arm: the real kinect sim source feeds a
//! simulated three_screws cell (a) a skeleton whose every second frame is invalid (not
//! tracked), and (b) a hand that jumps back and forth between its true point and one 0.3 m
//! away, from the middle of the first HA episode on. Neither may make the arm oscillate or
//! HA chase the jumps. The test prints the arm's motion in each run beside the clean run's
//! (`cargo test --test bad_skeleton -- --nocapture` shows it).

use cell_integration::{
    run_scenario_file, shared_run, shipped_config, shipped_scenario, Isolation,
};
use serde_json::Value;
use std::path::PathBuf;
use std::time::Duration;

const LONG: Duration = Duration::from_secs(600);
/// How far the teleporting hand jumps [m]: beyond the tracker's jump gate (2.5 m/s for a
/// 33 ms frame plus 0.1 m of noise, 0.18 m with the shipped config), and still inside the
/// hand workspace and the Kinect's view from the grid.
const TELEPORT_M: f64 = 0.3;

/// three_screws.toml with `glitch` appended as its `[kinect_glitch]` and a timeout of
/// `timeout_s`, written into the test's directory.
fn glitched(iso: &Isolation, glitch: &str, timeout_s: f64) -> PathBuf {
    let text = std::fs::read_to_string(shipped_scenario("three_screws")).unwrap();
    let mut scenario: toml::Table = toml::from_str(&text).unwrap();
    scenario["scenario"]["timeout_s"] = toml::Value::Float(timeout_s.ceil());
    let mut text = toml::to_string(&scenario).unwrap();
    text.push_str(&format!("\n[kinect_glitch]\n{glitch}\n"));
    let path = iso.dir.path().join("glitched.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn run(iso: &Isolation, scenario: &std::path::Path) -> Value {
    let run = run_scenario_file(
        iso,
        scenario,
        &shipped_config(),
        &["--no-tap"],
        LONG,
        |_| {},
    );
    assert!(run.fault_halts().is_empty(), "{}\n{}", run.summary, run.log);
    run.summary
}

fn report(what: &str, s: &Value) {
    println!(
        "{what:>9}: {}/{} screws, {} hand losses, HA episodes {}, arm in HA: {}",
        s["screws_touched"], s["screws_total"], s["hand_losses"], s["ha_episode_s"], s["ha_motion"]
    );
}

fn transitions(s: &Value) -> Vec<(f64, String, String)> {
    s["transitions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            let text = |k: &str| t[k].as_str().unwrap().to_string();
            (t["t"].as_f64().unwrap(), text("to"), text("reason"))
        })
        .collect()
}

fn motion(s: &Value, key: &str) -> f64 {
    s["ha_motion"][key].as_f64().unwrap()
}

/// The clean run both glitched runs compare with (the shared three_screws run).
fn clean() -> Value {
    let shared = shared_run(
        &shipped_scenario("three_screws"),
        &shipped_config(),
        &["--no-tap"],
    );
    assert!(
        shared.run.fault_halts().is_empty(),
        "{}",
        shared.run.summary
    );
    report("clean", &shared.run.summary);
    shared.run.summary
}

/// Long enough for a glitched run: the clean run's length and 5 s.
fn timeout_s(clean: &Value) -> f64 {
    clean["duration_s"].as_f64().unwrap() + 5.0
}

/// (a) Valid and invalid frames in turn, from the first: the hold bridges every gap.
#[test]
fn a_flickering_skeleton_neither_shakes_the_arm_nor_ends_ha() {
    let clean = clean();
    let iso = Isolation::new("bad_flicker");
    let flicker = run(
        &iso,
        &glitched(&iso, "pattern = \"flicker\"", timeout_s(&clean)),
    );
    report("flicker", &flicker);
    assert_eq!(flicker["screws_touched"], 3, "{flicker}");
    assert!(
        flicker["offsets_within_2mm"].as_bool().unwrap(),
        "{flicker}"
    );
    assert!(
        flicker["hand_losses"].as_u64() <= clean["hand_losses"].as_u64(),
        "the flicker ended HA: {flicker}"
    );
    assert!(
        motion(&flicker, "reversals") <= motion(&clean, "reversals"),
        "the flicker made the arm turn back: {flicker}"
    );
    assert_eq!(
        flicker["ha_episode_s"]["episodes"], clean["ha_episode_s"]["episodes"],
        "stop-and-go: {flicker}"
    );
}

/// (b) From the middle of the first HA episode, the hand jumps every second frame.
#[test]
fn a_teleporting_hand_is_not_chased() {
    let clean = clean();
    let steps = transitions(&clean);
    let first = steps
        .iter()
        .position(|(_, to, why)| to == "HA" && why == "HandSeen")
        .expect("the clean run follows a hand");
    let (start, end) = (steps[first].0, steps[first + 1].0);
    let from_s = (start + end) / 2.0;
    let iso = Isolation::new("bad_teleport");
    let glitch = format!("pattern = \"teleport\"\nfrom_s = {from_s:.2}\nteleport_m = {TELEPORT_M}");
    let teleport = run(&iso, &glitched(&iso, &glitch, timeout_s(&clean)));
    report("teleport", &teleport);
    let jumped = transitions(&teleport);
    // The confirmed track holds its point, rejects every jump, and ends as the clean run's.
    assert_eq!(jumped[first], steps[first], "{teleport}");
    assert_eq!(jumped[first + 1].2, steps[first + 1].2, "{teleport}");
    assert_eq!(motion(&teleport, "reversals"), 0.0, "{teleport}");
    assert!(
        motion(&teleport, "target_off_hand_max_m") < TELEPORT_M / 2.0,
        "HA chased the jumps: {teleport}"
    );
    // A new track that contradicts itself is never confirmed: no HA towards a hand again.
    assert!(
        jumped
            .iter()
            .skip(first + 1)
            .all(|(_, to, why)| !(to == "HA" && why == "HandSeen")),
        "HA followed a teleporting hand: {teleport}"
    );
}
