//! Issue 6: touch calibration. With the coarse shipped config, calibration_error.toml's camera
//! mount is 5 mm and 2 degrees off. `cell calibrate` teaches E,sa_T_E* (eq. 26) on one screw;
//! with the config it writes, `cell run` must touch 3 of 3 screws within 2 mm, with no collision.

use cell_integration::{bin, run_scenario, shipped_config, workspace, Isolation, Proc};
use std::time::Duration;

#[test]
fn the_taught_approach_seats_the_tool_on_every_screw() {
    let iso = Isolation::new("calib");
    let calibrated = iso.dir.path().join("calibrated.toml");
    let scenario = workspace().join("deploy/scenarios/calibration_error.toml");
    let mut args = vec![
        "calibrate".to_string(),
        "--scenario".into(),
        scenario.display().to_string(),
        "--out".into(),
        calibrated.display().to_string(),
    ];
    args.extend(iso.cell_args(&shipped_config()));
    let mut teach = Proc::start(&bin("cell"), &args);
    let status = teach.wait_exit(Duration::from_secs(300));
    teach.rest();
    let log = teach.seen.join("\n");
    assert!(
        status.success(),
        "cell calibrate exited with {status}\n{log}"
    );
    let text = std::fs::read_to_string(&calibrated).unwrap();
    assert!(text.contains("approach"), "{text}");

    let run = run_scenario(
        &iso,
        "calibration_error",
        &calibrated,
        Duration::from_secs(600),
    );
    let log = &run.log;
    run.assert_all_touched(3, 2.0);
    assert!(
        run.status.success(),
        "cell run exited with {}\n{log}",
        run.status
    );
}
