//! Streams across hosts, the Kinect on its own PC. Host A runs only the kinect (sim source)
//! and its bridge; host B runs the rest of the cell and its bridge; each is a `cell run` of a
//! config split by `cell_runtime::hosts::host_config`, on its own iceoryx2 root and prefix.
//! kinect/skeleton crosses from A to B, and world/truth (which the simulated Kinect observes)
//! from B to A, over Zenoh on 127.0.0.1. The bridges refuse simulated time, so this runs on
//! real time, and re-runs once when a halt coincides with a measured machine stall.

use cell_integration::hosts::{shipped_processes_but, write_config, write_config_for, BridgePair};
use cell_integration::{
    fault_halt_reason, first_fault_halt, retry_once_after_machine_stall, start_scenario,
    started_pid, Attempt, Isolation, Proc,
};
use cell_runtime::hosts::BRIDGE_PROCESS;
use cell_runtime::node::{CellNode, IpcSettings};
use shared_types::config::{BridgeDirection, BridgeRoute, CellConfig};
use shared_types::samples::{HaltReason, Mode};
use shared_types::streams;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Scheduling slack of a shared 2-core VM on top of "budget + one tick" (as in fault_camera).
const VM_SLACK_NS: u64 = 20_000_000;

/// The Kinect PC (A) and the cell PC (B), their split configs and their launchers.
/// The launchers come first: fields drop in order, and each isolation's clean-up comes after
/// its children are reaped.
struct RemoteKinect {
    cell_a: Proc,
    cell_b: Proc,
    /// Kept for its clean-up.
    _a: Isolation,
    b: Isolation,
    b_config: PathBuf,
}

fn start(test: &str) -> RemoteKinect {
    let (a, b) = (
        Isolation::new(&format!("{test}_a")),
        Isolation::new(&format!("{test}_b")),
    );
    let pair = BridgePair::new(vec![
        BridgeRoute::new("kinect/skeleton", BridgeDirection::Export),
        BridgeRoute::new("world/truth", BridgeDirection::Import),
    ])
    .unwrap();
    let a_config = write_config(a.dir.path(), "kinect_pc", &["kinect"], &pair.a);
    let cell_pc = shipped_processes_but(&["kinect"]);
    let b_config = write_config_for(b.dir.path(), "cell_pc", &cell_pc, &pair.b);
    // A runs until told to stop: its launcher sees none of the cell's screws.
    let realtime = ["--clock", "realtime", "--no-tap"];
    let no_arm = ["--clock", "realtime", "--no-tap", "--no-arm"];
    let cell_a = start_scenario(&a, "three_screws", &a_config, &no_arm);
    let cell_b = start_scenario(&b, "three_screws", &b_config, &realtime);
    RemoteKinect {
        cell_a,
        cell_b,
        _a: a,
        b,
        b_config,
    }
}

impl RemoteKinect {
    /// Stops both launchers (the Kinect PC's may have ended by itself: it sees the touches
    /// on the world/truth it imports) and reads the cell PC's summary.
    fn finish(mut self) -> (serde_json::Value, String) {
        for cell in [&mut self.cell_b, &mut self.cell_a] {
            // Only a child not yet reaped is signalled: its pid is still ours.
            if cell.try_exit().is_none() {
                cell.signal(libc::SIGTERM);
            }
            cell.wait_exit(Duration::from_secs(30));
            cell.rest();
        }
        let log = format!(
            "host B:\n{}\nhost A:\n{}",
            self.cell_b.seen.join("\n"),
            self.cell_a.seen.join("\n")
        );
        let summary = std::fs::read_to_string(self.b.dir.path().join("out/summary.json"))
            .map(|t| serde_json::from_str(&t).unwrap())
            .unwrap_or(serde_json::Value::Null);
        (summary, log)
    }
}

#[test]
#[ignore = "long tier: two full real-time runs across two hosts; bridge.rs covers the bridge"]
fn a_cell_with_its_kinect_on_another_host_touches_every_screw_and_halts_when_the_link_dies_in_real_time(
) {
    retry_once_after_machine_stall("remote kinect, 3 of 3", |k| {
        three_of_three(&format!("rk{k}"))
    });
    retry_once_after_machine_stall("remote kinect, bridge kill in HA", |k| {
        bridge_kill_in_ha(&format!("rkk{k}"))
    });
}

fn three_of_three(test: &str) -> Attempt<()> {
    let started = Instant::now();
    let mut cells = start(test);
    let deadline = Instant::now() + Duration::from_secs(300);
    while cells.cell_b.try_exit().is_none() && Instant::now() < deadline {
        let _ = cells.cell_b.next_line(Duration::from_millis(200));
    }
    let (summary, log) = cells.finish();
    if let Some(halted) = first_fault_halt(&summary, started, &log) {
        return halted;
    }
    assert_eq!(summary["collisions"], 0, "{summary}\n{log}");
    assert_eq!(summary["screws_touched"], 3, "{summary}\n{log}");
    assert_eq!(
        summary["fault_halts"].as_array().map(Vec::len),
        Some(0),
        "{summary}\n{log}"
    );
    println!("3 of 3 with the skeleton from host A: {summary}");
    Attempt::Done(())
}

fn bridge_kill_in_ha(test: &str) -> Attempt<()> {
    let mut cells = start(test);
    let config: CellConfig = cell_runtime::config::load(&cells.b_config).unwrap();
    let bridge_a = cells
        .cell_a
        .wait_for(Duration::from_secs(60), "A's bridge", |l| {
            started_pid(l)
                .filter(|(n, _)| n == BRIDGE_PROCESS)
                .map(|(_, p)| p)
        });
    let ipc = IpcSettings::new(&cells.b.root, &cells.b.prefix).unwrap();
    let node = CellNode::create("remote-kinect-test", &ipc).unwrap();
    let mut status = node.every(&streams::CONTROLLER_STATUS).unwrap();
    let mut skeletons = node.every(&streams::KINECT_SKELETON).unwrap();
    let in_ha = cells.cell_b.wait_for(Duration::from_secs(120), "HA", |l| {
        if l.contains("FAULT HALT") {
            return Some(Err(l.to_string()));
        }
        l.contains("-> HA").then_some(Ok(()))
    });
    if let Err(line) = in_ha {
        return Attempt::Halted {
            reason: fault_halt_reason(&line).unwrap_or_default(),
            at: Instant::now(),
            seen: format!("a fault halt before HA: {line}"),
        };
    }
    // Some way into the hand's approach, while skeletons come from A.
    std::thread::sleep(Duration::from_millis(300));
    let mut last_skeleton_ns = 0;
    skeletons.drain(cell_runtime::clock::monotonic_ns(), |s| {
        last_skeleton_ns = s.header.publish_time_ns
    });
    assert!(last_skeleton_ns > 0, "no skeleton on host B in HA");
    // The statuses so far (from before the start-up re-arm, too) are not this halt; the
    // newest must show the arm in HA.
    let mut mode_at_kill = None;
    status.drain(cell_runtime::clock::monotonic_ns(), |s| {
        mode_at_kill = Mode::from_wire(s.mode)
    });
    assert_eq!(
        mode_at_kill,
        Some(Mode::HandApproach),
        "not in HA at the kill"
    );
    // SAFETY: A's bridge is a child of a launcher this test started.
    unsafe { libc::kill(bridge_a, libc::SIGKILL) };
    let killed_ns = cell_runtime::clock::monotonic_ns();
    let deadline = Instant::now() + Duration::from_secs(10);
    // The arm stops either way: the controller latches KinectStale, or the supervisor saw the
    // hand go first and switched to Halt (eq. 8), which the controller follows.
    let mut halt: Option<(u64, u32, Option<Mode>)> = None;
    while halt.is_none() {
        assert!(
            Instant::now() < deadline,
            "the controller on host B stayed in HA after A's bridge died"
        );
        let now = cell_runtime::clock::monotonic_ns();
        skeletons.drain(now, |s| {
            last_skeleton_ns = last_skeleton_ns.max(s.header.publish_time_ns)
        });
        status.drain(now, |s| {
            let mode = Mode::from_wire(s.mode);
            if halt.is_none() && (s.halt_latched == 1 || mode != Some(Mode::HandApproach)) {
                let reason = if s.halt_latched == 1 {
                    s.halt_reason
                } else {
                    0
                };
                halt = Some((s.header.source_time_ns, reason, mode));
            }
        });
        std::thread::sleep(Duration::from_millis(1));
    }
    let (halt_ns, reason, mode) = halt.unwrap();
    let (summary, log) = cells.finish();
    if reason == HaltReason::Overrun as u32 {
        return Attempt::MetOverrun(format!("halt reason Overrun\n{log}"));
    }
    let how = match reason {
        0 if mode == Some(Mode::Halt) => "the supervisor's Halt (eq. 8) reached it".to_string(),
        0 => panic!(
            "left HA for {mode:?} before the skeleton went stale: not this test's case\n{log}"
        ),
        r if r == HaltReason::KinectStale as u32 => "latched KinectStale".to_string(),
        r => panic!("halt reason {r}, not the skeleton's\n{log}"),
    };
    let budget = config
        .staleness_budget_ns(streams::KINECT_SKELETON.spec)
        .unwrap();
    let tick = (1e9 / config.controller.rate_hz) as u64;
    let detect = halt_ns.saturating_sub(last_skeleton_ns);
    println!(
        "{how} {:.1} ms after host B's last skeleton (budget {} ms), {:.1} ms after the kill",
        detect as f64 / 1e6,
        budget / 1_000_000,
        halt_ns.saturating_sub(killed_ns) as f64 / 1e6
    );
    assert!(
        detect <= budget + tick + VM_SLACK_NS,
        "halted {detect} ns after the last skeleton\n{log}"
    );
    assert_eq!(summary["collisions"], 0, "{summary}\n{log}");
    Attempt::Done(())
}
