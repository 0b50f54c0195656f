//! The whole world stepped offline: an arm commanded onto a screw after its insertion touches
//! it (the hole becomes Tightened), off-axis it collides, and on the bare flank it collides.
//! Every world/truth it fills passes the wire contract's validation.

use crate::common::*;
use bytemuck::Zeroable;
use cell_world_sim::contact::{ContactKind, ContactWith};
use cell_world_sim::robot::JointCommand;
use cell_world_sim::{WorldEvents, WorldSim};
use nalgebra::Vector3;
use shared_types::robot::{JointVector, Lwr4};
use shared_types::samples::{contact, HoleState, RobotState, WorldTruth};
use shared_types::scenario::Scenario;
use shared_types::validate::Validate;

const TICK_NS: u64 = 1_000_000;

struct Driver {
    world: WorldSim,
    now_ns: u64,
    sequence: u64,
    q: JointVector,
    events: Vec<WorldEvents>,
}

impl Driver {
    fn new(s: &Scenario) -> Driver {
        Driver {
            world: WorldSim::new(s, &cell(), 40_000_000).unwrap(),
            now_ns: 1_000_000_000,
            sequence: 0,
            q: JointVector::from(s.robot.start_q),
            events: Vec::new(),
        }
    }

    fn send(&mut self, q: JointVector, q_dot: JointVector, q_ddot: JointVector) {
        self.now_ns += TICK_NS;
        let c = JointCommand {
            sequence: self.sequence,
            publish_time_ns: self.now_ns,
            source_time_ns: self.now_ns,
            q,
            q_dot,
            q_ddot,
        };
        self.sequence += 1;
        let e = self.world.tick(self.now_ns, Some(&c));
        assert_eq!(
            e.robot.violation, None,
            "the test's own commands stay within the limits"
        );
        self.events.push(e);
    }

    fn hold_until(&mut self, t_s: f64) {
        while self.world.elapsed_s() < t_s {
            self.send(self.q, JointVector::zeros(), JointVector::zeros());
        }
    }

    /// A minimum-jerk joint move to `goal` over `duration_s`.
    fn move_to(&mut self, goal: JointVector, duration_s: f64) {
        let (from, d) = (self.q, goal - self.q);
        let ticks = (duration_s * 1e3).round() as u64;
        for k in 1..=ticks {
            let tau = k as f64 / ticks as f64;
            let s = tau.powi(3) * (10.0 - 15.0 * tau + 6.0 * tau * tau);
            let ds = 30.0 * tau * tau * (1.0 - tau).powi(2) / duration_s;
            let dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / (duration_s * duration_s);
            self.send(from + d * s, d * ds, d * dds);
        }
        self.q = goal;
    }

    fn contacts(&self) -> Vec<(ContactKind, ContactWith)> {
        self.events
            .iter()
            .filter_map(|e| e.contact.map(|c| (c.kind, c.with)))
            .collect()
    }

    fn truth(&self) -> WorldTruth {
        let mut t = WorldTruth::zeroed();
        self.world.fill_truth(&mut t);
        t.validate().expect("world/truth passes validation");
        t
    }
}

fn three_screws() -> Scenario {
    scenarios()
        .into_iter()
        .find(|(n, _)| n == "three_screws.toml")
        .unwrap()
        .1
}

/// Joint positions that put the tool tip at `tip` facing the flank.
fn joints_for_tip(tip: Vector3<f64>, seed: &JointVector) -> JointVector {
    let (q, err) = ik(&Lwr4::from_config(&cell()).flange_for_tool_tip(&tip), seed);
    assert!(err < 1e-9);
    q
}

#[test]
fn touching_an_inserted_screw_tightens_it_off_axis_and_flank_contacts_collide() {
    let s = three_screws();
    let hole = s.operator.insertions[0].hole as usize;
    let tip = Vector3::from(s.flank.screw_tip(hole));
    let towards_robot = Vector3::from(s.flank.normal_towards_robot());
    let mut d = Driver::new(&s);
    let start = d.q;
    let pre = joints_for_tip(tip + towards_robot * 0.01, &start);
    let on = joints_for_tip(tip - towards_robot * 0.0005, &pre);

    // Before the insertion the hole is empty and nothing is in contact.
    d.hold_until(s.operator.insertion_time(0) - 0.01);
    assert_eq!(d.world.hole_state(hole), HoleState::Empty);
    d.hold_until(s.operator.insertion_time(0) + 0.01);
    assert_eq!(d.world.hole_state(hole), HoleState::Inserted);
    assert!(d.events.iter().any(|e| e.inserted == Some(hole)));
    let during = d.truth();
    assert_eq!(
        during.hand_present, 1,
        "the hand is at the hole while the screw goes in"
    );
    assert_eq!(during.holes[hole].state, HoleState::Inserted as u32);

    d.move_to(pre, 3.0);
    assert!(d.contacts().is_empty(), "{:?}", d.contacts());
    d.move_to(on, 1.0);
    assert_eq!(
        d.contacts(),
        vec![(ContactKind::Touched, ContactWith::Screw(hole))]
    );
    assert_eq!(d.world.hole_state(hole), HoleState::Tightened);
    let t = d.truth();
    assert_eq!((t.contact, t.contact_hole), (contact::TOUCHED, hole as i32));
    // The joint-space move from 10 mm out strays micrometres from the straight line.
    assert!(t.contact_axis_offset < 1e-4, "{}", t.contact_axis_offset);
    assert!(
        (Vector3::from(t.tool_axis) + Vector3::y()).norm() < 1e-6,
        "{:?} {:?}",
        t.tool_axis,
        d.world.robot().q() - on
    );
    d.move_to(pre, 1.0);
    assert_eq!((d.world.touches(), d.world.collisions()), (1, 0));

    // 6 mm off the screw axis: beyond R_t - r_s = 5 mm, so the rim lands on the screw.
    let off = joints_for_tip(tip - towards_robot * 0.0005 + Vector3::x() * 0.006, &pre);
    d.move_to(off, 1.0);
    assert_eq!(
        d.contacts().last(),
        Some(&(ContactKind::Collision, ContactWith::Screw(hole)))
    );
    assert_eq!(d.truth().contact, contact::COLLISION);
    d.move_to(pre, 1.0);

    // Onto an empty hole: the face meets the flank.
    let empty = (0..s.flank.hole_count())
        .find(|&id| d.world.hole_state(id) == HoleState::Empty)
        .unwrap();
    let surface = Vector3::from(s.flank.hole_position(empty));
    let above = joints_for_tip(surface + towards_robot * 0.03, &pre);
    let into = joints_for_tip(surface - towards_robot * 0.001, &above);
    d.move_to(above, 2.0);
    let before = d.world.collisions();
    d.move_to(into, 1.0);
    assert_eq!(
        d.contacts().last(),
        Some(&(ContactKind::Collision, ContactWith::Flank))
    );
    assert_eq!(
        d.world.collisions(),
        before + 1,
        "one event per contact, not per tick"
    );
    let t = d.truth();
    assert_eq!((t.contact, t.contact_hole), (contact::COLLISION, -1));
    assert!((t.contact_position[1] - s.flank.distance_m).abs() < 1e-9);

    let mut state = RobotState::zeroed();
    d.world.fill_state(&mut state);
    state.validate().unwrap();
    assert_eq!(state.status, 0);
    assert_eq!(state.last_command_sequence, d.sequence - 1);
}

#[test]
fn the_hand_visits_each_scripted_hole_and_every_screw_goes_in() {
    let with_in_place = scenarios()
        .iter()
        .filter(|(_, s)| !s.operator.in_place.is_empty())
        .count();
    assert!(
        with_in_place > 0,
        "no shipped scenario has a screw in place"
    );
    for (name, s) in scenarios() {
        let mut world = WorldSim::new(&s, &cell(), 40_000_000).unwrap();
        let end = s.operator.insertions.last().unwrap().at_s
            + 2.0 * s.operator.move_s
            + s.operator.dwell_s
            + 0.5;
        let mut now = 0;
        let mut present_ticks = 0u64;
        while world.elapsed_s() < end {
            now += TICK_NS;
            world.tick(now, None);
            present_ticks += world.hand().present as u64;
        }
        let scripted = s.operator.insertions.iter().map(|i| i.hole);
        for hole in scripted.chain(s.operator.in_place.iter().copied()) {
            assert_eq!(
                world.hole_state(hole as usize),
                HoleState::Inserted,
                "{name}: hole {hole}"
            );
        }
        let inserted = (0..s.flank.hole_count())
            .filter(|&h| world.hole_state(h) != HoleState::Empty)
            .count();
        assert_eq!(
            inserted,
            s.operator.screw_count(),
            "{name}: only scripted holes and those in place fill"
        );
        // Present at least for every dwell, and back at rest at the end.
        let dwell_ticks = (s.operator.dwell_s * 1e3) as u64 * s.operator.insertions.len() as u64;
        assert!(
            present_ticks >= dwell_ticks,
            "{name}: {present_ticks} < {dwell_ticks}"
        );
        assert!(!world.hand().present);
        assert!((world.hand().position - Vector3::from(s.operator.hand_rest)).norm() < 1e-12);
    }
}

#[test]
fn unplayable_scenarios_are_refused_with_the_key_named() {
    let mut s = three_screws();
    s.robot.start_q[3] = 2.2;
    let e = WorldSim::new(&s, &cell(), 40_000_000).unwrap_err();
    assert!(e.to_string().starts_with("robot.start_q[3] = 2.2"), "{e}");
    let mut s = three_screws();
    let hole = Vector3::from(s.flank.hole_position(2));
    s.operator.hand_rest = (hole - Vector3::from(s.flank.normal_towards_robot()) * 0.05).into();
    let e = WorldSim::new(&s, &cell(), 40_000_000).unwrap_err();
    assert!(e.to_string().contains("operator.hand_rest"), "{e}");
    let mut s = three_screws();
    s.flank.screw_diameter_m = 0.014;
    let e = WorldSim::new(&s, &cell(), 40_000_000).unwrap_err();
    assert!(e.to_string().contains("flank.screw_diameter_m"), "{e}");
}
