//! Faults on the robot's side, the other direction from a dead sensor: a killed controller
//! leaves the robot side's own watchdog to stop the arm (LINK_LOST, standstill); a killed
//! world_sim makes the controller fault-halt (its robot state goes stale). The test plays the
//! supervisor and the Kinect, so the real `cell-controller` and `cell-world-sim` move the arm
//! in HA before the kill.

use cell_integration::{bin, retry_once_after_machine_stall, workspace, Attempt, Isolation, Proc};
use cell_runtime::clock::monotonic_ns;
use cell_runtime::node::{CellNode, IpcSettings};
use shared_types::config::CellConfig;
use shared_types::samples::{command_flags, robot_status, HaltReason, Mode};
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
fn a_killed_controller_leaves_the_robot_to_stop_itself_in_real_time() {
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
fn a_killed_world_sim_makes_the_controller_halt_in_real_time() {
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

/// The largest per-joint step between consecutive commands, over the controller periods
/// their sequence numbers say passed, as a fraction of the velocity limit.
fn worst_step(commands: &[shared_types::samples::RobotCommand], period_s: f64) -> f64 {
    let limits = shared_types::robot::JointLimits::lwr4();
    commands
        .windows(2)
        .flat_map(|w| {
            let periods = (w[1].header.sequence - w[0].header.sequence).max(1) as f64;
            (0..7).map(move |i| {
                (w[1].q[i] - w[0].q[i]).abs() / (limits.v_max[i] * period_s * periods)
            })
        })
        .fold(0.0, f64::max)
}

/// A frozen robot state: world_sim frozen for 80 ms while the arm moves in HA. The controller
/// latches `RobotStateStale`, and no halt command steps back to the old measurement: each
/// step between commands stays within the velocity limit. (world_sim itself, resumed 80 ms
/// behind the commands it was sent, clamps them and counts that: a robot frozen in place is
/// where no command of a moving arm can be. The count is printed, not asserted.)
#[test]
fn a_frozen_robot_state_at_speed_halts_without_a_step_back_in_real_time() {
    let (reason, worst, violations) = retry_once_after_machine_stall("frozen robot state", |k| {
        let rig = rig(&format!("simstop{k}"));
        let mut status = rig.node.every(&streams::CONTROLLER_STATUS).unwrap();
        let mut commands = rig.node.every(&streams::ROBOT_COMMAND).unwrap();
        let mut state = rig.node.latest(&streams::ROBOT_STATE, None).unwrap();
        let (mut stopped_ns, mut halt, mut after) = (0, None, Vec::new());
        let mut faults_before = None;
        drive(&rig, 60.0, || {
            let now = monotonic_ns();
            state.poll(now);
            let fast = state
                .sample()
                .is_some_and(|s| s.q_dot.iter().any(|v| v.abs() > 0.05));
            if stopped_ns == 0 && fast {
                faults_before = state.sample().map(|s| s.fault_events);
                rig.world.signal(libc::SIGSTOP);
                stopped_ns = monotonic_ns();
                std::thread::sleep(Duration::from_millis(80));
                rig.world.signal(libc::SIGCONT);
            }
            commands.drain(now, |c| {
                if stopped_ns > 0 && after.len() < 2000 {
                    after.push(*c);
                }
            });
            status.drain(now, |s| {
                if stopped_ns > 0 && halt.is_none() && s.halt_latched == 1 {
                    halt = Some(s.halt_reason);
                }
            });
            // A second after the halt, world_sim has judged every halt command.
            halt.is_none() || after.len() < 1000
        });
        state.poll(monotonic_ns());
        let violations = state
            .sample()
            .zip(faults_before)
            .map(|(s, b)| s.fault_events - b);
        let reason = HaltReason::from_wire(halt.expect("the controller never halted"));
        if reason == Some(HaltReason::Overrun) {
            return Attempt::MetOverrun(format!("{reason:?}"));
        }
        let period = 1.0 / rig.config.controller.rate_hz;
        Attempt::Done((reason, worst_step(&after, period), violations))
    });
    println!("halt {reason:?}, worst step {worst:.3} of v_max per tick, {violations:?} violations");
    assert_eq!(reason, Some(HaltReason::RobotStateStale));
    assert!(
        worst <= 1.0 + 1e-6,
        "a halt command stepped {worst} x v_max"
    );
}

/// A pose facing the flank (the controller crate's bench pose), where HA moves at once.
const FACING_THE_FLANK: [f64; 7] = [1.0885, 0.6841, 0.9259, -1.8691, 0.3399, -0.9470, -0.7553];

/// How a frozen-driver try ended: the latch, how long after the freeze, and how far (in
/// seconds of full-speed travel, the worst joint) the last command was from the frozen
/// position when it latched.
type FrozenOutcome = (Option<HaltReason>, u64, f64);

/// Plays the robot driver (following every command), the supervisor (HA) and the Kinect
/// against the real controller; once the arm moves, freezes the source time
/// (`frozen_source`) or the position, and waits for the latch.
fn frozen_driver(case: &str, frozen_source: bool) -> Attempt<FrozenOutcome> {
    let iso = Isolation::new(case);
    let config_path = workspace().join("deploy/config/cell.toml");
    let _controller = Proc::start(&bin("cell-controller"), &iso.cell_args(&config_path));
    let ipc = IpcSettings::new(&iso.root, &iso.prefix).unwrap();
    let node = CellNode::create("test-driver", &ipc).unwrap();
    let mut robot = node.publisher(&streams::ROBOT_STATE).unwrap();
    let mut commands = node.latest(&streams::ROBOT_COMMAND, None).unwrap();
    let mut status = node.latest(&streams::CONTROLLER_STATUS, None).unwrap();
    let mut mode = node.publisher(&streams::SUPERVISOR_MODE).unwrap();
    let mut skeleton = node.publisher(&streams::KINECT_SKELETON).unwrap();
    let mut rearm = node.publisher(&streams::OPERATOR_REARM).unwrap();
    let v_max = shared_types::robot::JointLimits::lwr4().v_max;
    let (mut q, mut q_dot) = (FACING_THE_FLANK, [0.0; 7]);
    let (mut frozen_at, mut source_ns) = (None::<u64>, 0);
    let mut last_moving = None;
    let start = Instant::now();
    let mut k = 0u64;
    while start.elapsed() < Duration::from_secs(60) {
        let now = monotonic_ns();
        commands.poll(now);
        let command = commands.sample().copied();
        if let (Some(c), None) = (command, frozen_at) {
            (q, q_dot) = (c.q, c.q_dot);
        }
        // The last command before the halt (a halt command starts from the measurement).
        if let Some(c) = command.filter(|c| c.flags & command_flags::FAULT_HALT == 0) {
            last_moving = Some(c);
        }
        if frozen_at.is_none() && q_dot.iter().any(|v| v.abs() > 0.05) {
            frozen_at = Some(now);
        }
        if frozen_at.is_none() || !frozen_source {
            source_ns = now;
        }
        robot
            .publish(source_ns, |s| {
                *s = bytemuck::Zeroable::zeroed();
                s.q = q;
                s.q_dot = if frozen_at.is_some() { [0.0; 7] } else { q_dot };
                s.last_command_sequence = command.map_or(u64::MAX, |c| c.header.sequence);
            })
            .unwrap();
        if k.is_multiple_of(10) {
            mode.publish(now, |m| {
                *m = bytemuck::Zeroable::zeroed();
                m.mode = Mode::HandApproach as u32;
                m.hand_point = [0.25, -0.6, 0.45];
                m.target_hole = -1;
            })
            .unwrap();
        }
        if k.is_multiple_of(30) {
            skeleton
                .publish(now, |s| *s = bytemuck::Zeroable::zeroed())
                .unwrap();
        }
        if k % 500 == 100 && frozen_at.is_none() {
            rearm
                .publish(now, |r| r.fill(HaltReason::AwaitingRearm))
                .unwrap();
        }
        status.poll(now);
        if let (Some(t), Some(st)) = (frozen_at, status.sample()) {
            if st.halt_latched == 1 && st.header.source_time_ns > t {
                let reason = HaltReason::from_wire(st.halt_reason);
                if reason == Some(HaltReason::Overrun) {
                    return Attempt::MetOverrun(case.into());
                }
                let off = last_moving.map_or(0.0, |c: shared_types::samples::RobotCommand| {
                    (0..7)
                        .map(|i| (c.q[i] - q[i]).abs() / v_max[i])
                        .fold(0.0, f64::max)
                });
                return Attempt::Done((reason, st.header.source_time_ns - t, off));
            }
        }
        k += 1;
        std::thread::sleep(Duration::from_millis(1));
    }
    panic!("{case}: the controller never halted on the frozen state (frozen: {frozen_at:?})");
}

/// A driver that republishes a frozen state: the test is the robot driver. It follows the
/// commands, then keeps publishing with a moving sequence and publish time but (a) a source
/// time that stands still, or (b) a fresh source time and a position that stands still while
/// the commands move on. The controller latches `RobotStateStale` for (a) within the budget,
/// `TrackingError` for (b) once the commands are further than the robot can lag.
#[test]
fn a_driver_that_republishes_a_frozen_state_is_halted_in_real_time() {
    let config: CellConfig =
        cell_runtime::config::load(&workspace().join("deploy/config/cell.toml")).unwrap();
    let budget = config
        .staleness_budget_ns(streams::ROBOT_STATE.spec)
        .unwrap();
    let tick_s = 1.0 / config.controller.rate_hz;
    let (reason, after_ns, _) = retry_once_after_machine_stall("frozen source time", |k| {
        frozen_driver(&format!("frozensrc{k}"), true)
    });
    println!(
        "source time frozen: {reason:?} after {:.1} ms",
        after_ns as f64 / 1e6
    );
    assert_eq!(reason, Some(HaltReason::RobotStateStale));
    assert!(after_ns <= budget + 2_000_000 + VM_SLACK_NS, "halted late");
    let (reason, after_ns, off_s) = retry_once_after_machine_stall("frozen position", |k| {
        frozen_driver(&format!("frozenpos{k}"), false)
    });
    println!(
        "position frozen: {reason:?} after {:.1} ms, the command {:.1} ms of full-speed travel away",
        after_ns as f64 / 1e6,
        off_s * 1e3
    );
    assert_eq!(reason, Some(HaltReason::TrackingError));
    // The bound: the state budget plus 3 ticks of lag, plus what one reading of ours can be
    // behind (a tick, and the VM's slack).
    let bound_s = budget as f64 / 1e9 + 4.0 * tick_s + VM_SLACK_NS as f64 / 1e9;
    assert!(
        off_s <= bound_s,
        "latched only {off_s} s of travel away (bound {bound_s})"
    );
}
