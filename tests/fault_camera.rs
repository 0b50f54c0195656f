//! A dead camera: `kill -9` of cell-camera while the arm is in SA. The controller fault-halts
//! within the image staleness budget plus one tick (measured from the last hole table, on the
//! controller's own clock), brings the arm to standstill within the jerk-limited stop time with
//! no collision, and once the launcher has restarted the camera and `cell rearm` is given, the
//! run completes.

use cell_integration::{bin, retry_once_after_machine_stall, workspace, Attempt, Isolation, Proc};
use cell_runtime::clock::monotonic_ns;
use cell_runtime::node::{CellNode, IpcSettings};
use shared_types::config::CellConfig;
use shared_types::samples::{HaltReason, Mode};
use shared_types::streams;
use std::process::Command;
use std::time::{Duration, Instant};

/// Scheduling slack of a shared 2-core VM on top of the contract's "budget + one tick"
/// (NOTES section 6 measured stalls of several ms); the figure seen is printed.
const VM_SLACK_NS: u64 = 20_000_000;

fn started(line: &str, name: &str) -> Option<i32> {
    line.split(&format!("started {name} (pid "))
        .nth(1)?
        .trim_end_matches(')')
        .parse()
        .ok()
}

/// On real time: the budgets are the deployed ones.
#[test]
#[ignore = "long tier: a full real-time run; a camera killed in SA is covered on simulated time by blackbox.rs and top.rs"]
fn killing_the_camera_in_sa_halts_the_arm_and_a_rearm_resumes_the_run_in_real_time() {
    retry_once_after_machine_stall("fault_camera", |k| camera_kill(&format!("camkill{k}")));
}

fn camera_kill(name: &str) -> Attempt<()> {
    let iso = Isolation::new(name);
    let config_path = workspace().join("deploy/config/cell.toml");
    let config: CellConfig = cell_runtime::config::load(&config_path).unwrap();
    let out = iso.dir.path().join("out");
    let mut args = vec!["run".to_string(), "--scenario".into()];
    args.push(
        workspace()
            .join("deploy/scenarios/three_screws.toml")
            .display()
            .to_string(),
    );
    args.extend(["--out".to_string(), out.display().to_string()]);
    args.extend(iso.cell_args(&config_path));
    args.extend(["--clock".to_string(), "realtime".to_string()]);
    let mut cell = Proc::start(&bin("cell"), &args);
    let camera = cell.wait_for(Duration::from_secs(60), "camera start", |l| {
        started(l, "camera")
    });

    let ipc = IpcSettings::new(&iso.root, &iso.prefix).unwrap();
    let node = CellNode::create("fault-test", &ipc).unwrap();
    let mut status = node.every(&streams::CONTROLLER_STATUS).unwrap();
    let mut screws = node.every(&streams::VISION_SCREWS).unwrap();
    let mut state = node.latest(&streams::ROBOT_STATE, None).unwrap();
    let before_sa = cell.wait_for(Duration::from_secs(300), "SA", |l| {
        if l.contains("FAULT HALT: Overrun") {
            return Some(Err(l.to_string()));
        }
        l.contains("-> SA").then_some(Ok(()))
    });
    if let Err(line) = before_sa {
        return Attempt::MetOverrun(line);
    }
    std::thread::sleep(Duration::from_millis(300));
    // SAFETY: the camera is a child of our child, started for this test.
    unsafe { libc::kill(camera, libc::SIGKILL) };
    let killed_ns = monotonic_ns();

    let mut last_table_ns = 0;
    let mut halt: Option<(u64, [f64; 7])> = None;
    let deadline = Instant::now() + Duration::from_secs(30);
    while halt.is_none() {
        assert!(
            Instant::now() < deadline,
            "no fault halt after the camera was killed"
        );
        let now = monotonic_ns();
        screws.drain(now, |t| {
            last_table_ns = last_table_ns.max(t.header.publish_time_ns)
        });
        let mut overrun = false;
        status.drain(now, |s| {
            overrun |= halt.is_none()
                && s.halt_latched == 1
                && s.halt_reason == HaltReason::Overrun as u32;
            if halt.is_none()
                && s.halt_latched == 1
                && s.halt_reason == HaltReason::VisionStale as u32
            {
                halt = Some((s.header.source_time_ns, s.q_dot));
            }
        });
        if overrun {
            return Attempt::MetOverrun("before the camera's fault was detected".into());
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let (halt_ns, q_dot_at_halt) = halt.unwrap();
    let budget = config
        .staleness_budget_ns(streams::VISION_SCREWS.spec)
        .unwrap();
    let tick = (1e9 / config.controller.rate_hz) as u64;
    let detect = halt_ns - last_table_ns.max(1);
    println!(
        "halt {:.1} ms after the last hole table (budget {} ms), {:.1} ms after the kill",
        detect as f64 / 1e6,
        budget / 1_000_000,
        (halt_ns - killed_ns) as f64 / 1e6
    );
    assert!(
        last_table_ns > 0 && detect <= budget + tick + VM_SLACK_NS,
        "detected {detect} ns after the last table"
    );

    // Standstill within the jerk-limited stop time of the velocity at the halt.
    let limits = shared_types::robot::JointLimits::lwr4();
    let stop_s = (0..7)
        .map(|i| q_dot_at_halt[i].abs() / limits.a_max[i] + limits.a_max[i] / limits.j_max[i])
        .fold(0.0, f64::max);
    let stop_by = halt_ns + ((stop_s + 0.1) * 1e9) as u64 + VM_SLACK_NS;
    let mut still_ns = None;
    while still_ns.is_none() && monotonic_ns() < stop_by + 2_000_000_000 {
        state.poll(monotonic_ns());
        if let Some(s) = state.sample() {
            if s.q_dot.iter().all(|v| v.abs() < 1e-4) {
                still_ns = Some(s.header.source_time_ns);
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let still_ns = still_ns.expect("the arm never came to standstill");
    assert!(
        still_ns <= stop_by,
        "standstill {:.0} ms after the halt; bound {:.0} ms",
        (still_ns - halt_ns) as f64 / 1e6,
        (stop_by - halt_ns) as f64 / 1e6
    );

    // The launcher restarts the camera; the operator re-arms; the run completes.
    // The launcher reports this halt and restarts the camera in either order (the restart
    // came first once, when the halt fell near the end of the budget): take both lines before
    // the re-arm, so that the report of this halt is never read as a later one.
    let halt_line = "FAULT HALT: VisionStale";
    let mut reported = cell.seen.iter().any(|l| l.contains(halt_line));
    let mut restarted = false;
    cell.wait_for(
        Duration::from_secs(60),
        "camera restart and halt report",
        |l| {
            restarted |= started(l, "camera").is_some_and(|p| p != camera);
            reported |= l.contains(halt_line);
            (restarted && reported).then_some(())
        },
    );
    assert!(rearm(&iso, &config_path), "cell rearm was refused for 30 s");
    // A later fault halt (a VM stall starving the robot side, say) latches too: the operator
    // re-arms it as well. It is reported, and it must not be the camera's again.
    let mut later_halts = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(600);
    let exit = loop {
        if let Some(status) = cell.try_exit() {
            break status;
        }
        assert!(Instant::now() < deadline, "the run did not end in 600 s");
        let Some(line) = cell.next_line(Duration::from_millis(100)) else {
            continue;
        };
        if line.contains("FAULT HALT: Overrun") {
            // A machine pause: the rest of the run is not the one this test is about.
            return Attempt::MetOverrun(line);
        }
        if line.contains("FAULT HALT") {
            assert!(!line.contains("VisionStale"), "vision stale again: {line}");
            eprintln!("fault_camera: a later fault halt, re-armed: {line}");
            later_halts.push(line);
            assert!(rearm(&iso, &config_path), "cell rearm was refused for 30 s");
        }
    };
    cell.rest();
    let log = cell.seen.join("\n");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["collisions"], 0, "{summary}\n{log}");
    assert_eq!(summary["screws_touched"], 3, "{summary}\n{log}");
    assert!(exit.success(), "{log}");
    let _ = Mode::Halt;
    if !later_halts.is_empty() {
        eprintln!(
            "fault_camera: {} later fault halt(s): {later_halts:?}",
            later_halts.len()
        );
    }
    Attempt::Done(())
}

/// `cell rearm`, retried every 0.5 s for 30 s while the controller refuses it (inputs not yet
/// healthy); true once accepted.
fn rearm(iso: &Isolation, config_path: &std::path::Path) -> bool {
    for _ in 0..60 {
        let rearm = Command::new(bin("cell"))
            .arg("rearm")
            .args(iso.cell_args(config_path))
            .output()
            .unwrap();
        if rearm.status.success() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    false
}
