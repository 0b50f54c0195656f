//! Issue 8, the other direction: a killed controller leaves the robot side's own watchdog to
//! stop the arm (LINK_LOST, standstill); a killed world_sim makes the controller fault-halt
//! (its robot state goes stale). The test plays the supervisor and the Kinect, so the real
//! `cell-controller` and `cell-world-sim` move the arm in HA before the kill.

use cell_integration::{bin, workspace, Isolation, Proc};
use cell_runtime::clock::monotonic_ns;
use cell_runtime::node::{CellNode, IpcSettings};
use shared_types::config::CellConfig;
use shared_types::samples::{robot_status, HaltReason, Mode};
use shared_types::streams;
use std::time::{Duration, Instant};

const VM_SLACK_NS: u64 = 20_000_000;

struct Rig {
    iso: Isolation,
    config: CellConfig,
    world: Proc,
    controller: Proc,
    node: CellNode,
}

fn rig(test: &str) -> Rig {
    let iso = Isolation::new(test);
    let config_path = workspace().join("deploy/config/cell.toml");
    let config: CellConfig = cell_runtime::config::load(&config_path).unwrap();
    let scenario = workspace().join("deploy/scenarios/three_screws.toml");
    let mut world_args = iso.cell_args(&config_path);
    world_args.extend(["--scenario".into(), scenario.display().to_string()]);
    let world = Proc::start(&bin("cell-world-sim"), &world_args);
    let controller = Proc::start(&bin("cell-controller"), &iso.cell_args(&config_path));
    let ipc = IpcSettings::new(&iso.root, &iso.prefix).unwrap();
    let node = CellNode::create("test-rig", &ipc).unwrap();
    Rig {
        iso,
        config,
        world,
        controller,
        node,
    }
}

/// Plays supervisor and Kinect for `seconds`, asking for HA towards a hand beside the start
/// pose, re-arming once; calls `each` on every 10 ms step.
fn drive(rig: &Rig, seconds: f64, mut each: impl FnMut() -> bool) {
    let mut mode = rig.node.publisher(&streams::SUPERVISOR_MODE).unwrap();
    let mut skeleton = rig.node.publisher(&streams::KINECT_SKELETON).unwrap();
    let mut rearm = rig.node.publisher(&streams::OPERATOR_REARM).unwrap();
    let scenario: shared_types::scenario::Scenario =
        cell_runtime::config::load(&workspace().join("deploy/scenarios/three_screws.toml"))
            .unwrap();
    let first = scenario.operator.insertions[0].hole as usize;
    let hand = scenario.flank.hole_position(first);
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    let mut k = 0;
    while Instant::now() < end {
        let now = monotonic_ns();
        mode.publish(now, |m| {
            *m = bytemuck::Zeroable::zeroed();
            m.mode = Mode::HandApproach as u32;
            m.hand_point = hand;
            m.target_hole = -1;
        })
        .unwrap();
        if k % 3 == 0 {
            skeleton
                .publish(now, |s| *s = bytemuck::Zeroable::zeroed())
                .unwrap();
        }
        if k % 50 == 10 {
            rearm
                .publish(now, |r| {
                    r.fill(shared_types::samples::HaltReason::AwaitingRearm)
                })
                .unwrap();
        }
        if !each() {
            return;
        }
        k += 1;
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn moving(state: &shared_types::samples::RobotState) -> bool {
    state.q_dot.iter().any(|v| v.abs() > 1e-3)
}

#[test]
fn a_killed_controller_leaves_the_robot_to_stop_itself() {
    let mut rig = rig("ctlkill");
    let mut state = rig.node.latest(&streams::ROBOT_STATE, None).unwrap();
    let mut killed_ns = None;
    let mut lost_ns = None;
    let mut still_ns = None;
    let node_budget = rig
        .config
        .staleness_budget_ns(streams::ROBOT_COMMAND.spec)
        .unwrap();
    let mut peak_speed = [0.0f64; 7];
    drive(&rig, 60.0, || {
        state.poll(monotonic_ns());
        let Some(s) = state.sample() else { return true };
        match killed_ns {
            None if moving(s) => {
                peak_speed = s.q_dot;
                rig.controller.signal(libc::SIGKILL);
                killed_ns = Some(monotonic_ns());
            }
            None => {}
            Some(_) => {
                if lost_ns.is_none() && s.status & robot_status::LINK_LOST != 0 {
                    lost_ns = Some(s.header.source_time_ns);
                }
                if lost_ns.is_some() && !moving(s) && still_ns.is_none() {
                    still_ns = Some(s.header.source_time_ns);
                }
            }
        }
        still_ns.is_none()
    });
    let killed = killed_ns.expect("the arm never moved in HA");
    let lost = lost_ns.expect("world_sim never flagged the lost link");
    let still = still_ns.expect("world_sim never stopped the arm");
    let limits = shared_types::robot::JointLimits::lwr4();
    let brake_ns = (0..7)
        .map(|i| peak_speed[i].abs() / limits.a_max[i])
        .fold(0.0, f64::max)
        * 1e9;
    println!(
        "link lost {:.1} ms after the kill, standstill {:.1} ms later",
        (lost - killed) as f64 / 1e6,
        (still - lost) as f64 / 1e6
    );
    assert!(
        lost - killed <= node_budget + 2_000_000 + VM_SLACK_NS,
        "link loss seen late"
    );
    assert!(
        (still - lost) as f64 <= brake_ns + 50e6,
        "braking took too long"
    );
    rig.world.signal(libc::SIGTERM);
    assert!(rig.world.wait_exit(Duration::from_secs(30)).success());
    drop(rig.iso);
}

#[test]
fn a_killed_world_sim_makes_the_controller_halt() {
    let mut rig = rig("simkill");
    let mut status = rig.node.every(&streams::CONTROLLER_STATUS).unwrap();
    let mut state = rig.node.latest(&streams::ROBOT_STATE, None).unwrap();
    let mut last_state_ns = 0;
    let mut killed_ns = 0;
    let mut halt = None;
    drive(&rig, 60.0, || {
        let now = monotonic_ns();
        state.poll(now);
        if let Some(s) = state.sample() {
            last_state_ns = s.header.publish_time_ns;
            if killed_ns == 0 && moving(s) {
                rig.world.signal(libc::SIGKILL);
                killed_ns = monotonic_ns();
            }
        }
        status.drain(now, |s| {
            let after_kill = killed_ns > 0 && s.header.source_time_ns > killed_ns;
            if after_kill && halt.is_none() && s.halt_latched == 1 {
                halt = Some((s.header.source_time_ns, s.halt_reason));
            }
        });
        halt.is_none()
    });
    let (halt_ns, reason) = halt.expect("the controller never halted");
    assert_eq!(
        HaltReason::from_wire(reason),
        Some(HaltReason::RobotStateStale)
    );
    let budget = rig
        .config
        .staleness_budget_ns(streams::ROBOT_STATE.spec)
        .unwrap();
    let tick = (1e9 / rig.config.controller.rate_hz) as u64;
    println!(
        "halted {:.1} ms after the last robot state",
        (halt_ns - last_state_ns) as f64 / 1e6
    );
    assert!(halt_ns - last_state_ns <= budget + tick + VM_SLACK_NS);
    rig.controller.signal(libc::SIGTERM);
    assert!(rig.controller.wait_exit(Duration::from_secs(30)).success());
}
