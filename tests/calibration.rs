//! Touch calibration, for a cell whose camera calibration is too coarse for screw vision to
//! place the tool. With the coarse shipped config, calibration_error.toml's camera mount is
//! 5 mm and 2 degrees off. `cell calibrate --camera-mount` fits the mount to the holes it sees,
//! then teaches E,sa_T_E* (eq. 26) on three screws; with the config it writes, `cell run` must
//! touch 3 of 3 screws within 0.5 mm, with no collision. Where the tool lands on the shipped
//! cell is pinned too: the shipped approach is what teaching on three_screws (whose true
//! calibration is the shipped one) gives today, so a change to vision or to SA that moves where
//! SA ends fails here instead of moving every touch aside.

use cell_integration::{bin, run_scenario_with, shipped_config, workspace, Isolation, Proc};
use shared_types::config::CellConfig;
use std::path::Path;
use std::time::Duration;

/// `cell calibrate --scenario SCENARIO --out OUT [EXTRA]` under `iso` with the shipped
/// config; its output lines.
fn teach(iso: &Isolation, scenario: &Path, out: &Path, extra: &[&str]) -> Vec<String> {
    let mut args = vec![
        "calibrate".to_string(),
        "--scenario".into(),
        scenario.display().to_string(),
        "--out".into(),
        out.display().to_string(),
    ];
    args.extend(extra.iter().map(|a| a.to_string()));
    args.extend(iso.cell_args(&shipped_config()));
    let mut teach = Proc::start(&bin("cell"), &args);
    let status = teach.wait_exit(Duration::from_secs(300));
    teach.rest();
    let log = teach.seen.join("\n");
    assert!(
        status.success(),
        "cell calibrate exited with {status}\n{log}"
    );
    teach.seen.clone()
}

fn approach(path: &Path) -> [f64; 3] {
    let config: CellConfig = toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    config.tightening.approach
}

/// How far apart two approaches put the tool across the screw (x_E, y_E) [m].
fn lateral(a: [f64; 3], b: [f64; 3]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

#[test]
fn the_shipped_approach_is_what_teaching_gives_today() {
    let iso = Isolation::new("calib_shipped");
    let fresh = iso.dir.path().join("fresh.toml");
    let lines = teach(
        &iso,
        &workspace().join("deploy/scenarios/three_screws.toml"),
        &fresh,
        &[],
    );
    let taught = lines
        .iter()
        .filter(|l| l.contains("taught on hole"))
        .count();
    assert_eq!(
        taught,
        3,
        "one line per screw taught:\n{}",
        lines.join("\n")
    );
    let (shipped, fresh) = (approach(&shipped_config()), approach(&fresh));
    // A tenth of a millimetre: the scatter of where SA ends from one screw to the next is
    // about 0.2 mm, and the mean of three is what ships.
    assert!(
        lateral(shipped, fresh) < 1e-4 && (shipped[2] - fresh[2]).abs() < 1e-4,
        "re-teach: the shipped approach {shipped:?} is not today's {fresh:?}"
    );
}

#[test]
fn the_fitted_mount_and_taught_approach_seat_the_tool_on_every_screw() {
    let iso = Isolation::new("calib");
    let calibrated = iso.dir.path().join("calibrated.toml");
    let scenario = workspace().join("deploy/scenarios/calibration_error.toml");
    let lines = teach(&iso, &scenario, &calibrated, &["--camera-mount"]);
    let text = std::fs::read_to_string(&calibrated).unwrap();
    assert!(text.contains("the mean over holes"), "{text}");
    assert!(
        lines.iter().any(|l| l.starts_with("E_T_C fitted to")),
        "{}",
        lines.join("\n")
    );
    // The fitted mount is the scenario's true one, not the config's coarse one.
    let fitted: CellConfig = toml::from_str(&text).unwrap();
    let truth: shared_types::scenario::Scenario =
        toml::from_str(&std::fs::read_to_string(&scenario).unwrap()).unwrap();
    let off = fitted.calibration.camera_in_flange.to_pose().inverse()
        * truth.truth.camera_in_flange.to_pose();
    println!(
        "fitted E_T_C is {:.3} mm and {:.4} deg from the truth",
        off.translation.vector.norm() * 1e3,
        off.rotation.angle().to_degrees()
    );
    assert!(
        off.translation.vector.norm() < 1e-3 && off.rotation.angle().to_degrees() < 0.1,
        "fitted E_T_C is {off:?} from the truth"
    );

    let run = run_scenario_with(
        &iso,
        "calibration_error",
        &calibrated,
        &["--no-tap"],
        Duration::from_secs(600),
        |_| {},
    );
    let log = &run.log;
    run.assert_all_touched(3, 0.5);
    assert!(
        run.status.success(),
        "cell run exited with {}\n{log}",
        run.status
    );
}
