//! Where the tool lands on cells nobody tuned for. `cell eval accuracy` generates
//! cells (grid, order, timing, noise, light, calibration errors, flank distance), fits the
//! camera mount and teaches the approach where the mount is off, and runs each on simulated
//! time. On the first cells of seed 1 every screw must be touched without collision and every
//! touch must land within 0.5 mm of the screw's axis: one cell in the fast tier, four (one
//! with its camera mount off) in the long one. The full 20-cell bench is `cell eval accuracy`
//! (docs/src/calibration.md; its results: docs/src/design-notes.md, "where the tool lands").

use cell_integration::{bin, shipped_config, Proc};
use std::time::Duration;

#[test]
fn a_generated_cell_lands_every_screw_within_half_a_millimetre() {
    generated_cells_land_within_half_a_millimetre(1);
}

#[test]
#[ignore = "long tier: the same bench on four cells, one of them with its camera mount off"]
fn four_generated_cells_land_every_screw_within_half_a_millimetre() {
    let cells = generated_cells_land_within_half_a_millimetre(4);
    assert!(
        cells.iter().any(|c| c["camera_off"] == true),
        "no cell exercised the camera-mount calibration"
    );
}

/// Runs the bench on the first `n` cells of seed 1 and checks every touch; returns the cells.
fn generated_cells_land_within_half_a_millimetre(n: usize) -> Vec<serde_json::Value> {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("accuracy");
    let args: Vec<String> = [
        "eval",
        "accuracy",
        "--cells",
        &n.to_string(),
        "--seed",
        "1",
        "--json",
        "--config",
        &shipped_config().display().to_string(),
        "--out",
        &out.display().to_string(),
    ]
    .map(String::from)
    .to_vec();
    let mut bench = Proc::start(&bin("cell"), &args);
    let status = bench.wait_exit(Duration::from_secs(1200));
    bench.rest();
    let text = bench.seen.join("\n");
    assert!(
        status.success(),
        "cell eval accuracy exited with {status}\n{text}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&bench.stdout.join("\n")).unwrap_or_else(|e| panic!("{e}: {text}"));
    for cell in report["cells"].as_array().unwrap() {
        println!(
            "cell {} ({}x{}, camera off {}): {}/{} touched, offsets {} mm",
            cell["index"],
            cell["grid"][0],
            cell["grid"][1],
            cell["camera_off"],
            cell["screws_touched"],
            cell["screws_total"],
            cell["offset_vectors_mm"]
        );
    }
    let all = &report["all"];
    println!("all: {all}");
    let cells = report["cells"].as_array().unwrap();
    assert_eq!(cells.len(), n);
    assert!(cells.iter().all(|c| c["error"].is_null()), "{text}");
    assert_eq!(all["screws_touched"], all["screws_total"], "{all}");
    assert_eq!(all["collisions"], 0, "{all}");
    let max = all["max_mm"].as_f64().unwrap();
    assert!(
        max <= 0.5,
        "the worst touch is {max:.3} mm off the screw axis: {all}"
    );
    assert!(out.join("accuracy.png").is_file());
    cells.clone()
}
