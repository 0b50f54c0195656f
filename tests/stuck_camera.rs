//! The stuck sensor, one of the fault campaign's kinds (`cell chaos`): in SA the camera stays
//! alive and keeps publishing, but every frame is one it captured before (`cell-camera
//! --stuck-on-sigusr1`, SIGUSR1). Screw vision keeps publishing fresh tables of that old image,
//! so only the age of the data behind them (their source time, the image's capture time) shows
//! the fault. On simulated time the controller fault-halts with VisionStale once that data is
//! older than the vision/screws data-age budget of the stream table, within one tick, and the
//! arm comes to rest with no collision.

use cell_integration::{shipped_config, signal_camera_in_sa, Isolation};
use cell_recorder::read::{decode, for_each_raw};
use shared_types::config::CellConfig;
use shared_types::samples::{ControllerStatus, HaltReason, ScrewTable};
use shared_types::streams;
use std::path::PathBuf;
use std::time::Duration;

/// The shipped config with the camera's fault-injection switch on.
fn config_with_stuck_switch(iso: &Isolation) -> PathBuf {
    let text = std::fs::read_to_string(shipped_config()).unwrap();
    let mut config: toml::Value = toml::from_str(&text).unwrap();
    let processes = config["launcher"]["process"].as_array_mut().unwrap();
    let camera = processes
        .iter_mut()
        .find(|p| p["name"].as_str() == Some("camera"))
        .unwrap();
    camera["args"]
        .as_array_mut()
        .unwrap()
        .push("--stuck-on-sigusr1".into());
    let path = iso.dir.path().join("cell.toml");
    std::fs::write(&path, toml::to_string(&config).unwrap()).unwrap();
    path
}

#[test]
fn a_stuck_camera_in_sa_halts_the_arm_once_its_data_is_older_than_the_budget() {
    let iso = Isolation::new("stuck_cam");
    let config_path = config_with_stuck_switch(&iso);
    let config: CellConfig = cell_runtime::config::load(&config_path).unwrap();
    let (mut cell, halt) = signal_camera_in_sa(&iso, &config_path, libc::SIGUSR1);
    assert_eq!(halt, "VisionStale", "{}", cell.seen.join("\n"));
    // Let the stop bound pass, then end the run so the tap closes the recording.
    std::thread::sleep(Duration::from_secs(3));
    cell.signal(libc::SIGTERM);
    // It exits 1: the screws were not all touched.
    cell.wait_exit(Duration::from_secs(120));
    cell.rest();

    let mcap = iso.dir.path().join("out/cell.mcap");
    let (screws, status_name) = (
        streams::VISION_SCREWS.spec.name,
        streams::CONTROLLER_STATUS.spec.name,
    );
    // The capture time of the newest image behind a table, and how many tables repeated it.
    let (mut newest_capture, mut repeats) = (0u64, 0u32);
    let mut halted_at = None;
    let mut q_dot_at_halt = [0.0; 7];
    for_each_raw::<anyhow::Error>(&mcap, &|t| t == screws || t == status_name, |raw| {
        if raw.spec.name == screws {
            let t: ScrewTable = decode(&raw);
            match t.header.source_time_ns {
                s if s > newest_capture => (newest_capture, repeats) = (s, 0),
                _ if halted_at.is_none() => repeats += 1,
                _ => {}
            }
        } else {
            let s: ControllerStatus = decode(&raw);
            if halted_at.is_none() && s.latched() == Some(HaltReason::VisionStale) {
                halted_at = Some(s.header.source_time_ns);
                q_dot_at_halt = s.q_dot;
            }
        }
        Ok(())
    })
    .unwrap();
    let halted_at = halted_at.expect("controller/status shows the VisionStale latch");
    let budget = config
        .data_age_budget_ns(streams::VISION_SCREWS.spec)
        .unwrap();
    let tick = (1e9 / config.controller.rate_hz) as u64;
    let data_age = halted_at - newest_capture;
    println!(
        "halt {:.1} ms after the stuck image's capture (data-age budget {} ms); vision republished it {repeats} times before the halt; q_dot at halt {q_dot_at_halt:?}",
        data_age as f64 / 1e6,
        budget / 1_000_000
    );
    // Vision's tables stayed fresh on transport: only their data age can have tripped.
    let frame = streams::CAMERA_IMAGE.spec.period_ns();
    assert!(
        u64::from(repeats) * frame >= budget - 2 * frame,
        "only {repeats} tables of the stuck image before the halt"
    );
    assert!(
        data_age > budget && data_age <= budget + tick,
        "halted {data_age} ns after the capture, budget {budget} ns"
    );
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(iso.dir.path().join("out/summary.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(summary["collisions"], 0, "{summary}");
}
