//! The real `cell-world-sim`: commanded from this test over robot/command, it follows; left
//! without commands it stops by itself (q_dot -> 0, LINK_LOST); a command that breaks a
//! velocity limit shows up as LIMIT_VIOLATION and a fault event in robot/state.
//!
//! Timing is never asserted against a wall-clock ceiling: the deadlines below only keep a
//! broken build from hanging the suite.

use cell_integration::{bin, workspace, Isolation, Proc};
use cell_runtime::clock::monotonic_ns;
use cell_runtime::node::{CellNode, IpcSettings};
use cell_runtime::ports::{Latest, Publisher};
use shared_types::robot::JointLimits;
use shared_types::samples::{robot_status, Mode, RobotCommand, RobotState};
use shared_types::streams;
use std::time::{Duration, Instant};

/// Only a guard against hanging; no test asserts how fast anything happens.
const HANG_GUARD: Duration = Duration::from_secs(60);
/// The robot/command budget of the shipped cell.toml (the world_sim watchdog) [ns].
const WATCHDOG_NS: u64 = 40_000_000;

struct Cell {
    sim: Proc,
    _node: CellNode,
    commands: Publisher<RobotCommand>,
    state: Latest<RobotState>,
    _iso: Isolation,
}

fn start(test: &str) -> Cell {
    let iso = Isolation::new(test);
    let mut args = vec![
        "--scenario".to_string(),
        workspace()
            .join("deploy/scenarios/three_screws.toml")
            .display()
            .to_string(),
    ];
    args.extend(iso.cell_args(&workspace().join("deploy/config/cell.toml")));
    let sim = Proc::start(&bin("cell-world-sim"), &args);
    let settings = IpcSettings::new(&iso.root, &iso.prefix).unwrap();
    let node = CellNode::create("test_controller", &settings).unwrap();
    let commands = node.publisher(&streams::ROBOT_COMMAND).unwrap();
    let state = node.latest(&streams::ROBOT_STATE, None).unwrap();
    Cell {
        sim,
        _node: node,
        commands,
        state,
        _iso: iso,
    }
}

impl Cell {
    /// Polls robot/state until `done` holds for a sample; returns that sample.
    fn wait_state(&mut self, what: &str, mut done: impl FnMut(&RobotState) -> bool) -> RobotState {
        let deadline = Instant::now() + HANG_GUARD;
        loop {
            self.state.poll(monotonic_ns());
            if let Some(s) = self.state.sample().filter(|s| done(s)) {
                return *s;
            }
            assert!(Instant::now() < deadline, "no robot/state with {what}");
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    fn send(&mut self, q: [f64; 7], q_dot: [f64; 7], q_ddot: [f64; 7]) -> u64 {
        self.commands
            .publish(monotonic_ns(), |c| {
                c.q = q;
                c.q_dot = q_dot;
                c.q_ddot = q_ddot;
                c.mode = Mode::HandApproach as u32;
                c.flags = 0;
            })
            .unwrap()
    }

    fn stop(mut self) {
        self.sim.signal(libc::SIGTERM);
        let status = self.sim.wait_exit(HANG_GUARD);
        assert!(status.success(), "cell-world-sim exited with {status}");
    }
}

/// Joint 0 accelerates at `a` to `v` and cruises, as a function of the time since `t0`.
fn ramp(q0: &[f64; 7], a: f64, v: f64, t: f64) -> ([f64; 7], [f64; 7], [f64; 7]) {
    let t_acc = v / a;
    let (p, vel, acc) = if t < t_acc {
        (0.5 * a * t * t, a * t, a)
    } else {
        (0.5 * a * t_acc * t_acc + v * (t - t_acc), v, 0.0)
    };
    let mut q = *q0;
    q[0] += p;
    let (mut qd, mut qdd) = ([0.0; 7], [0.0; 7]);
    qd[0] = vel;
    qdd[0] = acc;
    (q, qd, qdd)
}

#[test]
fn without_commands_the_arm_stops_by_itself_and_reports_link_lost() {
    let mut cell = start("ws_watchdog");
    let first = cell.wait_state("a first sample", |_| true);
    assert_eq!(
        first.last_command_sequence,
        u64::MAX,
        "no command applied yet"
    );
    assert_ne!(
        first.status & robot_status::SELF_STOPPED,
        0,
        "holding before the first command"
    );
    let q0 = first.q;

    // Command a smooth motion of joint 0 (well within its limits) for about a second; the
    // command follows the test's own clock, so a late tick here stays consistent.
    let t0 = monotonic_ns();
    let mut moving = None;
    let mut last_sent = (0, 0);
    while monotonic_ns() - t0 < 1_000_000_000 {
        let now = monotonic_ns();
        let (q, qd, qdd) = ramp(&q0, 1.0, 0.2, (now - t0) as f64 * 1e-9);
        last_sent = (cell.send(q, qd, qdd), monotonic_ns());
        cell.state.poll(monotonic_ns());
        if let Some(s) = cell.state.sample() {
            if s.status == 0 && s.q_dot[0] > 0.1 {
                moving = Some(*s);
            }
        }
        std::thread::sleep(Duration::from_micros(900));
    }
    let moving = moving.expect("the arm followed the commands (status 0, joint 0 moving)");
    assert!(moving.last_command_sequence <= last_sent.0);

    // Stop commanding: the robot side must brake to standstill on its own.
    let stopped = cell.wait_state("standstill with LINK_LOST", |s| {
        s.status & robot_status::LINK_LOST != 0 && s.q_dot.iter().all(|v| *v == 0.0)
    });
    assert_ne!(stopped.status & robot_status::SELF_STOPPED, 0);
    assert!(
        stopped.header.source_time_ns > last_sent.1 + WATCHDOG_NS,
        "the watchdog fired before the budget ran out"
    );
    // Standstill holds.
    let later = cell.wait_state("a later sample", |s| {
        s.header.sequence > stopped.header.sequence + 50
    });
    assert_eq!(later.q, stopped.q);
    assert!(stopped.q[0] > q0[0], "it moved before it stopped");
    cell.stop();
}

#[test]
fn a_command_over_the_velocity_limit_is_flagged_and_counted() {
    let v_max = JointLimits::lwr4().v_max;
    let mut cell = start("ws_limit");
    let q0 = cell.wait_state("a first sample", |_| true).q;
    // Commands at the measured state: accepted.
    let seq = cell.send(q0, [0.0; 7], [0.0; 7]);
    cell.wait_state("the first command applied", |s| {
        s.last_command_sequence == seq
    });

    // Joint 1 asked to run at twice its velocity limit, its position moving accordingly.
    let t0 = monotonic_ns();
    let mut worst_speed: f64 = 0.0;
    let mut flagged = None;
    while flagged.is_none() {
        let t = (monotonic_ns() - t0) as f64 * 1e-9;
        assert!(t < HANG_GUARD.as_secs_f64(), "no LIMIT_VIOLATION seen");
        let mut q = q0;
        q[1] += 2.0 * v_max[1] * t.min(0.05);
        let mut qd = [0.0; 7];
        qd[1] = 2.0 * v_max[1];
        cell.send(q, qd, [0.0; 7]);
        cell.state.poll(monotonic_ns());
        if let Some(s) = cell.state.sample() {
            worst_speed = worst_speed.max(s.q_dot[1].abs());
            if s.status & robot_status::LIMIT_VIOLATION != 0 && s.fault_events > 0 {
                flagged = Some(*s);
            }
        }
        std::thread::sleep(Duration::from_micros(900));
    }
    assert!(
        worst_speed <= v_max[1] * (1.0 + 1e-9),
        "measured {worst_speed} > {}",
        v_max[1]
    );
    let s = flagged.unwrap();
    assert!(s.q_dot.iter().zip(v_max.iter()).all(|(v, m)| v.abs() <= *m));
    cell.stop();
}
