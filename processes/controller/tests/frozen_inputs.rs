//! Issue 18, path 1: a robot state that keeps arriving with fresh publish times but a source
//! time that no longer moves (a driver republishing its last measurement) is stale, and the
//! controller latches `RobotStateStale` within the budget, through the real ports.

use cell_controller::cell::CellController;
use cell_controller::rt_loop::{run_tick, InputPorts, LoopStats, TickContext, TickOutputs};
use cell_controller::ControllerParams;
use cell_runtime::clock::monotonic_ns;
use cell_runtime::node::CellNode;
use shared_types::samples::{HaltReason, Mode};
use shared_types::streams;

mod isolation;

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
