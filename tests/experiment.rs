//! Issue 6: the paper's experiment end to end. `cell run` on three_screws.toml starts the
//! real processes (world_sim, controller, supervisor, screw vision, camera and kinect sim
//! sources), arms the controller once, and must touch 3 of 3 screws with no collision and
//! every axis offset at or under 2 mm. Issue 17: the run leaves nothing in /dev/shm.

use cell_integration::{run_scenario, shipped_config, Isolation};
use std::time::Duration;

#[test]
fn three_screws_are_touched_without_collision() {
    let iso = Isolation::new("three");
    assert_eq!(iso.shm_files(), Vec::<String>::new(), "a fresh prefix");
    let run = run_scenario(
        &iso,
        "three_screws",
        &shipped_config(),
        Duration::from_secs(600),
    );
    let (summary, log) = (&run.summary, &run.log);
    assert_eq!(summary["screws_total"], 3, "{summary}");
    run.assert_all_touched(3, 2.0);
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
    assert!(
        run.status.success(),
        "cell run exited with {}\n{log}",
        run.status
    );
    // A one-shot run removes its own shared memory when it ends.
    assert_eq!(iso.shm_files(), Vec::<String>::new(), "left in /dev/shm");
}
