//! The whole RT tick, real iceoryx2 readers included (read every input, run the cell
//! controller, hand the outputs over through the triple buffer), makes no allocation: 10,000
//! ticks under `assert_no_alloc`. Inputs are published between ticks by other nodes of this
//! process, and the outputs are published outside the checked section, as the publishing
//! thread of `cell-controller` does (iceoryx2 0.10 allocates on every loan).

use assert_no_alloc::{assert_no_alloc, reset_violation_count, violation_count};
use cell_controller::cell::{CellController, TickOutcome};
use cell_controller::rt_loop::{
    run_tick, InputPorts, LoopStats, OutputPorts, TickContext, TickOutputs,
};
use cell_controller::ControllerParams;
use cell_runtime::clock::monotonic_ns;
use cell_runtime::node::CellNode;
use shared_types::samples::Mode;
use shared_types::streams;

use crate::isolation;

#[test]
fn ten_thousand_rt_ticks_do_not_allocate() {
    let iso = isolation::Isolated::new("na");
    let ipc = iso.ipc.clone();
    let node = CellNode::create("controller", &ipc).unwrap();
    let peers = CellNode::create("peers", &ipc).unwrap();
    let mut state_out = peers.publisher(&streams::ROBOT_STATE).unwrap();
    let mut mode_out = peers.publisher(&streams::SUPERVISOR_MODE).unwrap();
    let mut rearm_out = peers.publisher(&streams::OPERATOR_REARM).unwrap();
    let mut skeleton_out = peers.publisher(&streams::KINECT_SKELETON).unwrap();
    let mut commands = peers.every(&streams::ROBOT_COMMAND).unwrap();
    let second = Some(1_000_000_000);
    let mut ports = InputPorts {
        state: node.latest(&streams::ROBOT_STATE, second).unwrap(),
        mode: node.latest(&streams::SUPERVISOR_MODE, second).unwrap(),
        screws: node.latest(&streams::VISION_SCREWS, second).unwrap(),
        skeleton: node.latest(&streams::KINECT_SKELETON, second).unwrap(),
        rearm: node.latest(&streams::OPERATOR_REARM, None).unwrap(),
    };
    let mut outputs = OutputPorts {
        command: node.publisher(&streams::ROBOT_COMMAND).unwrap(),
        status: node.publisher(&streams::CONTROLLER_STATUS).unwrap(),
    };
    let (mut handoff, mut handed) = triple_buffer::triple_buffer(&TickOutputs::default());
    let mut cell = CellController::new(ControllerParams::default());
    let mut stats = LoopStats::default();
    let mut out = TickOutputs::default();
    let (q0, _, _) = cell_controller::bench::bench_scene();
    let mut q: [f64; 7] = q0.into();
    let mut publish_inputs = |q: [f64; 7], k: usize| {
        let t = monotonic_ns();
        state_out
            .publish(t, |s| {
                *s = bytemuck::Zeroable::zeroed();
                s.q = q;
                s.last_command_sequence = u64::MAX;
            })
            .unwrap();
        mode_out
            .publish(t, |m| {
                *m = bytemuck::Zeroable::zeroed();
                m.mode = [Mode::HandApproach, Mode::Halt][(k / 2500) % 2] as u32;
                m.hand_point = [0.2, -0.9, 0.35];
                m.target_hole = -1;
            })
            .unwrap();
        if k.is_multiple_of(30) {
            skeleton_out
                .publish(t, |s| *s = bytemuck::Zeroable::zeroed())
                .unwrap();
        }
    };
    publish_inputs(q, 0);
    rearm_out
        .publish(monotonic_ns(), |r| {
            r.fill(shared_types::samples::HaltReason::AwaitingRearm)
        })
        .unwrap();

    reset_violation_count();
    assert_no_alloc(|| drop(std::hint::black_box(Vec::<u8>::with_capacity(8))));
    assert!(
        violation_count() > 0,
        "assert_no_alloc is not active in this build"
    );
    reset_violation_count();
    let mut received = 0;
    for k in 0..10_000 {
        let now = monotonic_ns();
        let outcome = assert_no_alloc(|| {
            let tick = TickContext {
                now_ns: now,
                deadline_ns: now,
                terminate: false,
                overrun: false,
            };
            let outcome = run_tick(&mut ports, &mut cell, &stats, tick, &mut out);
            handoff.write(out);
            outcome
        });
        assert!(matches!(outcome, TickOutcome::Commanded { .. }));
        stats.computed(monotonic_ns() - now, 1_000_000);
        assert!(handed.update());
        outputs.publish(handed.output_buffer()).unwrap();
        commands.drain(monotonic_ns(), |c| {
            q = c.q;
            received += 1;
        });
        publish_inputs(q, k);
    }
    assert_eq!(violation_count(), 0, "allocations inside the RT tick");
    assert_eq!(received, 10_000, "every tick published a command");
    assert_eq!(cell.latch(), None, "the loop ran armed");
}

/// On simulated time the loop waits on the clock's barrier instead of a timer: 1000 of those
/// waits (report, spin, futex, release) make no allocation either.
#[test]
fn waiting_on_the_simulated_clock_does_not_allocate() {
    use cell_runtime::sim_clock::{Rank, SimClock, SimWake};
    let iso = isolation::Isolated::new("nasim");
    let ipc = iso.ipc.clone();
    let clock = SimClock::create(&ipc, 1, false).unwrap();
    let mut me = clock.join("controller", Rank::Controller, &[]).unwrap();
    let owner = std::thread::spawn(move || {
        let mut owner = clock.own(10_000_000_000);
        assert_eq!(owner.wait_for_start(10_000_000_000), 0);
        let mut departures = Vec::new();
        for _ in 0..=1000 {
            owner.run_instant(&mut departures);
            owner.advance_to(clock.now_ns() + 1_000_000);
        }
        departures.len()
    });
    reset_violation_count();
    let mut next = clock.now_ns() + 1_000_000;
    for _ in 0..1000 {
        let wake = assert_no_alloc(|| me.wait_until(next, false));
        assert_eq!(wake, SimWake::Released(next));
        next += 1_000_000;
    }
    assert_eq!(violation_count(), 0, "allocations in the clock wait");
    drop(me);
    assert_eq!(owner.join().unwrap(), 0);
}
