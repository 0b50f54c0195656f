//! Frozen inputs: a robot state that keeps arriving with fresh publish times but a source
//! time that no longer moves (a driver republishing its last measurement) is stale, and the
//! controller latches `RobotStateStale` within the budget, through the real ports.

use cell_controller::cell::CellController;
use cell_controller::rt_loop::{run_tick, InputPorts, LoopStats, TickContext, TickOutputs};
use cell_controller::ControllerParams;
use cell_runtime::clock::monotonic_ns;
use cell_runtime::node::CellNode;
use shared_types::samples::{HaltReason, Mode};
use shared_types::streams;

use crate::isolation;

#[test]
fn a_republished_state_whose_source_time_stands_still_goes_stale() {
    let iso = isolation::Isolated::new("fz");
    let ipc = iso.ipc.clone();
    let node = CellNode::create("controller", &ipc).unwrap();
    let peers = CellNode::create("peers", &ipc).unwrap();
    let mut state_out = peers.publisher(&streams::ROBOT_STATE).unwrap();
    let mut mode_out = peers.publisher(&streams::SUPERVISOR_MODE).unwrap();
    let mut rearm_out = peers.publisher(&streams::OPERATOR_REARM).unwrap();
    let budget_ns = 40_000_000;
    let mut ports = InputPorts {
        state: node.latest(&streams::ROBOT_STATE, Some(budget_ns)).unwrap(),
        mode: node
            .latest(&streams::SUPERVISOR_MODE, Some(1_000_000_000))
            .unwrap(),
        screws: node.latest(&streams::VISION_SCREWS, None).unwrap(),
        skeleton: node.latest(&streams::KINECT_SKELETON, None).unwrap(),
        rearm: node.latest(&streams::OPERATOR_REARM, None).unwrap(),
    };
    let mut cell = CellController::new(ControllerParams::default());
    let (stats, mut out) = (LoopStats::default(), TickOutputs::default());
    let (q0, _, _) = cell_controller::bench::bench_scene();
    let frozen_at = monotonic_ns();
    let mut tick = |cell: &mut CellController, ports: &mut InputPorts| {
        let now = monotonic_ns();
        // Every sample is new on the wire (sequence, publish time), its measurement is not.
        state_out
            .publish(frozen_at, |s| {
                *s = bytemuck::Zeroable::zeroed();
                s.q = q0.into();
                s.last_command_sequence = u64::MAX;
            })
            .unwrap();
        mode_out
            .publish(now, |m| {
                *m = bytemuck::Zeroable::zeroed();
                m.mode = Mode::Halt as u32;
                m.target_hole = -1;
            })
            .unwrap();
        let context = TickContext {
            now_ns: now,
            deadline_ns: now,
            terminate: false,
            overrun: false,
        };
        run_tick(ports, cell, &stats, context, &mut out);
        now
    };
    tick(&mut cell, &mut ports);
    rearm_out
        .publish(monotonic_ns(), |r| {
            r.fill(shared_types::samples::HaltReason::AwaitingRearm)
        })
        .unwrap();
    tick(&mut cell, &mut ports);
    assert_eq!(cell.latch(), None, "armed while the measurement is young");
    let latched_at = loop {
        let now = tick(&mut cell, &mut ports);
        if cell.latch().is_some() {
            break now;
        }
        assert!(now - frozen_at < 2_000_000_000, "never went stale");
        std::thread::sleep(std::time::Duration::from_millis(1));
    };
    assert_eq!(cell.latch(), Some(HaltReason::RobotStateStale));
    let age = latched_at - frozen_at;
    assert!(age > budget_ns, "latched before the budget: {age} ns");
    eprintln!(
        "frozen state latched {:.1} ms after its source time",
        age as f64 / 1e6
    );
}

/// The controller's ports and a `peers` node that plays the cell, armed in HA at the bench
/// pose: the fixture of the tests below.
struct Armed {
    _iso: isolation::Isolated,
    peers: CellNode,
    state_out: cell_runtime::ports::Publisher<shared_types::samples::RobotState>,
    mode_out: cell_runtime::ports::Publisher<shared_types::samples::SupervisorMode>,
    skeleton_out: cell_runtime::ports::Publisher<shared_types::samples::KinectSkeleton>,
    ports: InputPorts,
    cell: CellController,
    out: TickOutputs,
    _node: CellNode,
}

impl Armed {
    fn new(tag: &str) -> Armed {
        let iso = isolation::Isolated::new(tag);
        let node = CellNode::create("controller", &iso.ipc).unwrap();
        let peers = CellNode::create("peers", &iso.ipc).unwrap();
        let second = 1_000_000_000;
        let ports = InputPorts {
            state: node.latest(&streams::ROBOT_STATE, Some(second)).unwrap(),
            mode: node
                .latest(&streams::SUPERVISOR_MODE, Some(second))
                .unwrap(),
            screws: node.latest(&streams::VISION_SCREWS, None).unwrap(),
            // A data-age budget apart from the staleness budget, as the table gives one.
            skeleton: node
                .latest(&streams::KINECT_SKELETON, Some(second))
                .unwrap()
                .judging_data_age(Some(second + second / 4)),
            rearm: node.latest(&streams::OPERATOR_REARM, None).unwrap(),
        };
        let mut armed = Armed {
            state_out: peers.publisher(&streams::ROBOT_STATE).unwrap(),
            mode_out: peers.publisher(&streams::SUPERVISOR_MODE).unwrap(),
            skeleton_out: peers.publisher(&streams::KINECT_SKELETON).unwrap(),
            peers,
            ports,
            cell: CellController::new(ControllerParams::default()),
            out: TickOutputs::default(),
            _node: node,
            _iso: iso,
        };
        armed.tick();
        let mut rearm = armed.peers.publisher(&streams::OPERATOR_REARM).unwrap();
        rearm
            .publish(monotonic_ns(), |r| r.fill(HaltReason::AwaitingRearm))
            .unwrap();
        armed.tick();
        assert_eq!(armed.cell.latch(), None, "armed");
        armed
    }

    /// The peers publish (state at the last command, HA, a skeleton), then one tick runs.
    fn tick(&mut self) {
        self.tick_with_skeleton_captured_at(monotonic_ns());
    }

    /// As [`Armed::tick`], with the skeleton's capture (source) time given.
    fn tick_with_skeleton_captured_at(&mut self, capture_ns: u64) {
        let now = monotonic_ns();
        let (q0, _, _) = cell_controller::bench::bench_scene();
        let q = match self.out.time_ns {
            0 => q0.into(),
            _ => self.out.command.q,
        };
        self.state_out
            .publish(now, |s| {
                *s = bytemuck::Zeroable::zeroed();
                s.q = q;
                s.last_command_sequence = u64::MAX;
            })
            .unwrap();
        self.mode_out.publish(now, ha).unwrap();
        self.skeleton_out
            .publish(capture_ns, |s| *s = bytemuck::Zeroable::zeroed())
            .unwrap();
        self.run();
    }

    fn run(&mut self) {
        let now = monotonic_ns();
        let context = TickContext {
            now_ns: now,
            deadline_ns: now,
            terminate: false,
            overrun: false,
        };
        run_tick(
            &mut self.ports,
            &mut self.cell,
            &LoopStats::default(),
            context,
            &mut self.out,
        );
    }
}

fn ha(m: &mut shared_types::samples::SupervisorMode) {
    *m = bytemuck::Zeroable::zeroed();
    m.mode = Mode::HandApproach as u32;
    m.hand_point = [0.2, -0.9, 0.35];
    m.target_hole = -1;
}

/// Path 3: a second supervisor/mode publisher's sample (a valid HA towards another hand)
/// latches in the tick it arrives in, so that tick runs the halt, never its task.
#[test]
fn a_second_publishers_sample_never_drives_the_tick_it_arrives_in() {
    let mut a = Armed::new("sp");
    for _ in 0..20 {
        a.tick();
    }
    let mut rogue = a.peers.publisher(&streams::SUPERVISOR_MODE).unwrap();
    rogue
        .publish(monotonic_ns(), |m| {
            ha(m);
            m.hand_point = [-0.3, -0.9, 0.6];
        })
        .unwrap();
    a.run();
    assert_eq!(a.cell.latch(), Some(HaltReason::InvalidInput));
    assert_eq!(a.out.status.mode, Mode::Halt as u32, "the tick halted");
}

/// Path 4: a skeleton publisher that restarts (the old one gone quiet for more than three
/// periods, a new one appears) latches `PublisherRestarted`, with the real ports.
#[test]
fn a_restarted_skeleton_publisher_latches() {
    let mut a = Armed::new("rs");
    a.tick();
    let quiet = 4 * streams::KINECT_SKELETON.spec.period_ns();
    let restarted = a.peers.publisher(&streams::KINECT_SKELETON).unwrap();
    let old = std::mem::replace(&mut a.skeleton_out, restarted);
    drop(old);
    std::thread::sleep(std::time::Duration::from_nanos(quiet));
    a.tick();
    assert_eq!(a.cell.latch(), Some(HaltReason::PublisherRestarted));
}

/// The stuck Kinect: in HA the skeleton keeps arriving, fresh on the wire, but its
/// capture time stands still (a driver republishing its last frame). Once that data is older
/// than the skeleton budget the controller latches KinectStale, as it would for a dead Kinect.
#[test]
fn a_stuck_skeleton_in_ha_latches_once_its_data_is_older_than_the_budget() {
    let mut a = Armed::new("sk");
    a.tick();
    let budget_ns = a.ports.skeleton.data_age_budget_ns().unwrap();
    assert!(budget_ns > a.ports.skeleton.budget_ns().unwrap());
    let stuck_at = monotonic_ns();
    let latched_at = loop {
        a.tick_with_skeleton_captured_at(stuck_at);
        let now = monotonic_ns();
        if let Some(reason) = a.cell.latch() {
            assert_eq!(reason, HaltReason::KinectStale);
            break now;
        }
        // A machine pause (NOTES section 8) is far below this slack.
        assert!(now - stuck_at < budget_ns + 500_000_000, "no halt");
        std::thread::sleep(std::time::Duration::from_millis(5));
    };
    let age_ms = (latched_at - stuck_at) as f64 * 1e-6;
    println!(
        "stuck skeleton latched KinectStale at a data age of {age_ms:.1} ms (data-age budget {} ms)",
        budget_ns / 1_000_000
    );
    assert!(
        latched_at - stuck_at > budget_ns,
        "latched before the budget: {age_ms} ms"
    );
}

/// Path 6: a robot state flagged replayed latches `ReplayedInput` and is counted, with the
/// real ports.
#[test]
fn a_replayed_robot_state_latches_and_is_counted() {
    let mut a = Armed::new("rp");
    a.tick();
    a.state_out.mark_replayed();
    a.tick();
    assert_eq!(a.cell.latch(), Some(HaltReason::ReplayedInput));
    assert_eq!(a.out.status.refused_replayed, 1);
}
