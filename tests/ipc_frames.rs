//! Camera frames over IPC: 1024x768 frames between two real processes at 30 Hz, with 0 lost
//! and 0 corrupt; the publisher SIGKILLed and its death seen within 100 ms; the publisher
//! restarted with no manual cleanup, and frames flowing again.

use cell_integration::{bin, event, workspace, Isolation, Proc};
use cell_runtime::clock::monotonic_ns;
use std::time::Duration;

const LONG: Duration = Duration::from_secs(60);

fn received(v: &serde_json::Value) -> u64 {
    v["received"].as_u64().unwrap()
}

#[test]
fn frames_survive_a_killed_and_restarted_publisher() {
    let iso = Isolation::new("frames");
    let config = workspace().join("deploy/config/cell.toml");
    let cell = bin("cell");
    let args = |probe: &[&str]| -> Vec<String> {
        let mut a: Vec<String> = probe.iter().map(|s| s.to_string()).collect();
        a.extend(iso.cell_args(&config));
        a
    };
    let mut watch = Proc::start(&cell, &args(&["probe", "watch", "--sweep-ms", "10"]));
    watch.wait_for(LONG, "watch ready", |l| event(l, "ready"));

    let mut publisher = Proc::start(&cell, &args(&["probe", "publish", "--rate", "30"]));
    let before = watch.wait_for(LONG, "30 frames", |l| {
        event(l, "progress").filter(|v| received(v) >= 30)
    });
    assert_eq!(before["corrupt"], 0, "{before}");
    assert_eq!(before["lost"], 0, "{before}");

    let killed_ns = monotonic_ns();
    publisher.signal(libc::SIGKILL);
    publisher.wait_exit(LONG);
    let dead = watch.wait_for(LONG, "publisher death", |l| event(l, "publisher_dead"));
    let detect_ms = (dead["t_ns"].as_u64().unwrap() - killed_ns) as f64 / 1e6;
    assert!(detect_ms <= 100.0, "death seen after {detect_ms:.1} ms");
    assert_eq!(dead["pid"], publisher.pid(), "{dead}");

    let _restarted = Proc::start(&cell, &args(&["probe", "publish", "--rate", "30"]));
    watch.wait_for(LONG, "frames resuming", |l| event(l, "resumed"));
    let total_before = received(&before);
    watch.wait_for(LONG, "30 more frames", |l| {
        event(l, "progress").filter(|v| received(v) >= total_before + 30)
    });

    watch.signal(libc::SIGTERM);
    let status = watch.wait_exit(LONG);
    watch.rest();
    let summary = watch
        .seen
        .iter()
        .find_map(|l| event(l, "summary"))
        .expect("a summary");
    assert_eq!(summary["corrupt"], 0, "{summary}");
    assert_eq!(summary["lost"], 0, "{summary}");
    assert_eq!(summary["invalid"], 0, "{summary}");
    assert_eq!(summary["publisher_restarts"], 1, "{summary}");
    assert_eq!(
        summary["publisher_changes"], 0,
        "a restart is not a second publisher: {summary}"
    );
    assert!(status.success(), "watch exited with {status}");
}
