//! What a person reads while a cell runs: one log format, in text or in JSON lines from every
//! process, and one name per screw in the log, `summary.json` and Fig. 3's labels. Both read
//! the shared, recorded three_screws run, which logs JSON lines.

use cell_integration::recorded_three_screws;
use serde_json::Value;
use std::collections::BTreeSet;

/// The run's log lines (the launcher's, the tap's and every process's), each parsed.
fn json_lines(log: &str) -> Vec<Value> {
    log.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            serde_json::from_str::<Value>(l)
                .unwrap_or_else(|e| panic!("not a JSON line ({e}): {l:?}"))
        })
        .collect()
}

#[test]
fn every_process_logs_json_lines_for_a_whole_simulated_run() {
    let shared = recorded_three_screws();
    assert!(shared.run.status.success(), "{}", shared.run.log);
    let lines = json_lines(&shared.run.log);
    // The machine events on stdout are JSON too; the log lines name their process and clock.
    let logged: Vec<&Value> = lines
        .iter()
        .filter(|v| v.get("process").is_some())
        .collect();
    let processes: BTreeSet<&str> = logged
        .iter()
        .map(|v| v["process"].as_str().unwrap())
        .collect();
    for p in [
        "cell",
        "tap",
        "world_sim",
        "controller",
        "supervisor",
        "screw_vision",
        "kinect",
        "camera",
    ] {
        assert!(
            processes.contains(p),
            "no JSON line from {p}: {processes:?}"
        );
    }
    for v in &logged {
        for field in ["clock", "t_s", "level", "message"] {
            assert!(v.get(field).is_some(), "no {field} in {v}");
        }
        assert!(
            ["sim", "mono"].contains(&v["clock"].as_str().unwrap()),
            "{v}"
        );
    }
    // Once on the simulated clock, the launcher's lines are on sim time only.
    let armed = logged
        .iter()
        .find(|v| v["process"] == "cell" && v["message"] == "controller armed")
        .expect("the launcher's arm line");
    assert_eq!(armed["clock"], "sim", "{armed}");
    assert!(
        !shared.run.log.contains('\u{1b}'),
        "escape codes in a log that is not a terminal"
    );
}

/// The launcher's messages, in order.
fn cell_messages(lines: &[Value]) -> Vec<String> {
    lines
        .iter()
        .filter(|v| v["process"] == "cell")
        .filter_map(|v| v["message"].as_str().map(str::to_string))
        .collect()
}

#[test]
fn one_screw_has_one_name_from_insertion_to_tightening_done() {
    let shared = recorded_three_screws();
    let lines = json_lines(&shared.run.log);
    let cell = cell_messages(&lines);
    // The first screw put in, by the name the launcher gives it.
    let inserted = cell
        .iter()
        .find(|m| m.starts_with("screw inserted in hole "))
        .unwrap_or_else(|| panic!("no named insertion in {cell:#?}"));
    let id: u32 = inserted["screw inserted in hole ".len()..]
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    let name = format!("hole {id}");
    let true_hole: u32 = inserted
        .split("(true hole ")
        .nth(1)
        .map_or(id, |r| r.trim_end_matches(')').parse().unwrap());
    // From insertion to TighteningDone, the log follows it by that name only.
    let after: Vec<&String> = cell
        .iter()
        .skip_while(|m| *m != inserted)
        .take_while(|m| !m.contains("(TighteningDone)"))
        .collect();
    for wanted in [
        format!("(ScrewSeen): {name},"),
        format!("(ScrewReached): {name},"),
        format!("screw in {name} touched"),
    ] {
        assert!(
            after.iter().any(|m| m.contains(&wanted)),
            "no {wanted:?} in {after:#?}"
        );
    }
    let done = cell
        .iter()
        .find(|m| m.contains("(TighteningDone)"))
        .unwrap();
    assert!(done.contains(&format!("left {name},")), "{done}");
    for m in &after {
        assert!(!m.contains("screw -1") && !m.contains("hole -1"), "{m}");
        for other in m.match_indices("hole ").map(|(i, _)| &m[i..]) {
            let said = other["hole ".len()..]
                .split([' ', ',', ')'])
                .next()
                .unwrap();
            assert!(
                said == id.to_string() || m.contains(&format!("true hole {said}")),
                "another name in {m:?} (following {name})"
            );
        }
    }
    // The supervisor's own lines use vision's hole too, with the id as a field.
    let supervisor_sa = lines
        .iter()
        .find(|v| v["process"] == "supervisor" && v["vision_hole"] == id)
        .expect("the supervisor names the hole");
    assert!(
        supervisor_sa["message"].as_str().unwrap().ends_with(&name),
        "{supervisor_sa}"
    );
    // summary.json: the same name, with both ids named for what they are.
    let screw = &shared.run.summary["screws"][0];
    assert_eq!(screw["name"], name.as_str(), "{screw}");
    assert_eq!(screw["vision_hole"], id);
    assert_eq!(screw["true_hole"], true_hole);
    // Fig. 3's band labels and its offsets panel.
    let png = tempfile::tempdir().unwrap();
    let fig = cell_recorder::plot::plot_figure3(
        &shared.out.join("cell.mcap"),
        &png.path().join("fig3.png"),
    )
    .unwrap();
    let labels: Vec<String> = fig
        .bands
        .iter()
        .map(cell_recorder::plot::Figure3::label)
        .collect();
    for wanted in [format!("SA {name}"), format!("CT {name}")] {
        assert!(labels.contains(&wanted), "no {wanted:?} in {labels:?}");
    }
    assert_eq!(fig.offsets_mm[0].0, name, "{:?}", fig.offsets_mm);
}
