//! The paper's experiment end to end. `cell run` on three_screws.toml starts the
//! real processes (world_sim, controller, supervisor, screw vision, camera and kinect sim
//! sources), arms the controller once, and must touch 3 of 3 screws with no collision and
//! every touch within 0.5 mm of its hole's centre. Beside it: the run leaves nothing in
//! /dev/shm; the cell serves screws already in place, which the camera never saw go in
//! (screws_in_place.toml); screws put in while the arm tightens another are found by the
//! supervisor's look-over (noisy_kinect_fast.toml); and every topic and message path that the
//! shipped Foxglove layout names exists in the experiment's recording.

use cell_integration::{
    bin, recorded_three_screws, run_scenario, run_scenario_with, shipped_config, shipped_scenario,
    Isolation,
};
use shared_types::scenario::Scenario;
use std::time::Duration;

#[test]
fn three_screws_are_touched_without_collision() {
    let shared = recorded_three_screws();
    let run = &shared.run;
    let (summary, log) = (&run.summary, &run.log);
    assert_eq!(summary["screws_total"], 3, "{summary}");
    // Where the tool lands: on the exactly calibrated cell, within half a millimetre (the
    // paper's 5 mm).
    run.assert_all_touched(3, 0.5);
    // The offsets as vectors agree with the magnitudes.
    let vectors = summary["offset_vectors_mm"].as_array().unwrap();
    for (v, m) in vectors
        .iter()
        .zip(summary["final_offsets_mm"].as_array().unwrap())
    {
        let (dx, dz) = (v[0].as_f64().unwrap(), v[1].as_f64().unwrap());
        assert!(
            (dx.hypot(dz) - m.as_f64().unwrap()).abs() < 0.05,
            "{v} vs {m}"
        );
    }
    assert!(
        summary["offset_max_mm"].as_f64().unwrap() <= 0.5,
        "{summary}"
    );
    assert_eq!(
        summary["fault_halts"].as_array().unwrap().len(),
        0,
        "{summary}"
    );
    let modes: Vec<&str> = summary["transitions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["to"].as_str().unwrap())
        .collect();
    for mode in ["HA", "SA", "CT"] {
        assert!(modes.contains(&mode), "no {mode} in {modes:?}");
    }
    // The hand-loss count agrees with the transitions it comes from (HA left on HandLost or
    // LookOver).
    let losses = summary["transitions"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|t| t["from"] == "HA" && (t["reason"] == "HandLost" || t["reason"] == "LookOver"))
        .count();
    assert_eq!(summary["hand_losses"], losses, "{summary}");
    assert_eq!(summary["screws_missed"], 0, "{summary}");
    assert!(summary["ha_episode_s"]["episodes"].as_u64().unwrap() >= 1);
    assert!(
        run.status.success(),
        "cell run exited with {}\n{log}",
        run.status
    );
    // A one-shot run removes its own shared memory when it ends.
    assert_eq!(shared.shm_left, Vec::<String>::new(), "left in /dev/shm");
    layout_names_only_what_the_recording_holds(&shared.out.join("cell.mcap"));
}

/// Every string of the layout that starts with `/` is a topic, or a topic and a message path
/// (`/topic.field[i]`); every key of a `topics` object is a topic.
fn layout_references(v: &serde_json::Value, out: &mut Vec<String>) {
    match v {
        serde_json::Value::String(s) if s.starts_with('/') => out.push(s.clone()),
        serde_json::Value::Array(items) => items.iter().for_each(|i| layout_references(i, out)),
        serde_json::Value::Object(map) => {
            for (key, value) in map {
                if key == "topics" {
                    out.extend(
                        value
                            .as_object()
                            .into_iter()
                            .flat_map(|t| t.keys().cloned()),
                    );
                }
                layout_references(value, out);
            }
        }
        _ => {}
    }
}

/// Follows `field[i].sub` into a message, if every step exists.
fn follow<'a>(message: &'a serde_json::Value, path: &str) -> Option<&'a serde_json::Value> {
    path.split('.').try_fold(message, |v, step| {
        let (name, index) = match step.split_once('[') {
            Some((name, rest)) => (
                name,
                Some(rest.trim_end_matches(']').parse::<usize>().ok()?),
            ),
            None => (step, None),
        };
        let field = v.get(name)?;
        match index {
            Some(i) => field.get(i),
            None => Some(field),
        }
    })
}

#[test]
fn the_layout_check_follows_fields_and_indices_and_misses_what_is_not_there() {
    let message = serde_json::json!({"q_dot": [0.1, 0.2], "mode": "HA", "pose": {"x": 1.0}});
    assert_eq!(follow(&message, "q_dot[1]"), Some(&serde_json::json!(0.2)));
    assert_eq!(follow(&message, "pose.x"), Some(&serde_json::json!(1.0)));
    assert_eq!(follow(&message, "q_dot[2]"), None);
    assert_eq!(follow(&message, "halt_reason"), None);
    let mut refs = Vec::new();
    layout_references(
        &serde_json::json!({"A!1": {"topics": {"/t": {}}, "paths": [{"value": "/u.mode"}]}}),
        &mut refs,
    );
    refs.sort();
    assert_eq!(refs, ["/t", "/u.mode"]);
}

fn layout_names_only_what_the_recording_holds(mcap_path: &std::path::Path) {
    let layout_path = cell_integration::workspace().join("deploy/foxglove/robotcell-layout.json");
    let layout: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&layout_path).unwrap()).unwrap();
    let mut references = Vec::new();
    layout_references(&layout["configById"], &mut references);
    assert!(references.len() >= 15, "{references:?}");
    // The first JSON message of every channel (raw channels: their topic only).
    let bytes = std::fs::read(mcap_path).unwrap();
    let mut first: std::collections::BTreeMap<String, Option<serde_json::Value>> =
        Default::default();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if first.get(&m.channel.topic).is_some_and(Option::is_some) {
            continue;
        }
        let value = (m.channel.message_encoding == "json")
            .then(|| serde_json::from_slice(&m.data).unwrap());
        first.insert(m.channel.topic.clone(), value);
    }
    for reference in &references {
        let (topic, path) = match reference.split_once('.') {
            Some((topic, path)) => (topic, Some(path)),
            None => (reference.as_str(), None),
        };
        let message = first
            .get(topic)
            .unwrap_or_else(|| panic!("{reference}: no channel {topic} in the recording"));
        if let Some(path) = path {
            let message = message
                .as_ref()
                .unwrap_or_else(|| panic!("{topic} is not JSON"));
            assert!(
                follow(message, path).is_some(),
                "{reference}: {topic} has no {path}: {message}"
            );
        }
    }
    println!(
        "the Foxglove layout's {} references are all in the recording",
        references.len()
    );
}

/// Screws already in place: hole 6 holds a screw before the start, and hole 4 gets one while
/// the arm works at the far end of the grid; both are served, with the rest of the script.
#[test]
fn screws_the_camera_did_not_see_go_in_are_served() {
    let iso = Isolation::new("inplace");
    let run = run_scenario_with(
        &iso,
        "screws_in_place",
        &shipped_config(),
        &["--no-tap"],
        Duration::from_secs(600),
        |_| {},
    );
    let summary = &run.summary;
    assert_eq!(summary["screws_total"], 4, "{summary}");
    run.assert_all_touched(4, 2.0);
    let touched: Vec<u64> = summary["touched_true_holes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|h| h.as_u64().unwrap())
        .collect();
    for hole in [6, 4] {
        assert!(touched.contains(&hole), "hole {hole} not served: {summary}");
    }
    // The screw in place is found at the first images, before any hand shows up.
    assert_eq!(touched[0], 6, "{summary}");
    assert!(run.status.success(), "cell run exited with {}", run.status);
}

/// With a noisy skeleton, each next screw goes in less than 3 s after the previous
/// one was touched, more than two pitches away, while the arm tightens; the hand has left when
/// CT ends, so the look-over brings the camera to it. (With `look_over_s = 0` no transition
/// is a look-over, and the second screw waits in Halt until the hand comes back.)
#[test]
fn a_screw_put_in_while_the_arm_tightens_another_is_found_by_the_look_over() {
    let name = "noisy_kinect_fast";
    let path = shipped_scenario(name);
    let scenario: Scenario = toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let iso = Isolation::new("fast");
    let run = run_scenario(&iso, name, &shipped_config(), Duration::from_secs(600));
    let summary = &run.summary;
    run.assert_all_touched(3, 2.0);
    let touched_at: Vec<f64> = summary["touched_at_s"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_f64().unwrap())
        .collect();
    let o = &scenario.operator;
    let f = &scenario.flank;
    for i in 1..o.insertions.len() {
        // The scenario does what it says: fast, and far from the previous screw.
        let gap = o.insertion_time(i) - touched_at[i - 1];
        assert!(
            gap > 0.0 && gap < 3.0,
            "insertion {i} {gap:.2} s after the touch: {summary}"
        );
        let [a, b] = [i - 1, i].map(|j| f.hole_position(o.insertions[j].hole as usize));
        let apart = ((a[0] - b[0]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
        assert!(apart > 2.0 * f.pitch_m, "holes {apart:.3} m apart");
    }
    let looked_over = summary["transitions"]
        .as_array()
        .unwrap()
        .windows(2)
        .filter(|w| w[0]["reason"] == "LookOver" && w[1]["to"] == "SA")
        .count();
    assert!(looked_over >= 1, "no screw found by a look-over: {summary}");
    assert!(run.status.success(), "cell run exited with {}", run.status);
    // `cell eval recording` gives the same counts from the run's recording.
    let mcap = iso.dir.path().join("out/cell.mcap");
    let eval = std::process::Command::new(bin("cell"))
        .args(["eval", "recording", "--json", "--config"])
        .arg(shipped_config())
        .arg(&mcap)
        .output()
        .unwrap();
    let line = String::from_utf8_lossy(&eval.stdout);
    let recorded: serde_json::Value = serde_json::from_str(line.trim())
        .unwrap_or_else(|e| panic!("{e}: {line}{}", String::from_utf8_lossy(&eval.stderr)));
    for key in ["hand_losses", "ha_episode_s", "screws_missed"] {
        assert_eq!(recorded[key], summary[key], "{key}: {line}");
    }
}
