//! cell-supervisor: picks the control mode from sensed data (the state machine of Fig. 2).
//!
//! [`Supervisor::tick`] takes the newest fresh samples (kinect/skeleton, vision/screws,
//! controller/status) and returns the `supervisor/mode` to publish. No ports, no clock.
#![warn(missing_docs)]

pub mod hand;
pub mod live;
pub mod look_over;
pub mod modes;

use hand::HandTracker;
use live::{LiveInput, StreamView};
use look_over::LookOver;
use modes::{Cues, ModeMachine, ModeState};
use shared_types::config::CellConfig;
use shared_types::samples::{
    header_flags, ControllerStatus, KinectSkeleton, SampleHeader, ScrewTable,
};
use shared_types::streams;

/// The newest fresh samples of one tick (`None`: missing or stale).
#[derive(Debug, Clone, Copy, Default)]
pub struct SupervisorInput<'a> {
    /// Now [ns].
    pub now_ns: u64,
    /// A skeleton sample not seen before, if one arrived.
    pub new_skeleton: Option<&'a KinectSkeleton>,
    /// Whether the skeleton stream is fresh.
    pub skeleton_fresh: bool,
    /// The newest hole table, however old.
    pub screws: Option<&'a ScrewTable>,
    /// Whether the hole table stream is within its budget.
    pub screws_fresh: bool,
    /// The newest controller status.
    pub status: Option<&'a ControllerStatus>,
    /// Publisher restarts the skeleton reader has counted so far.
    pub skeleton_restarts: u64,
    /// Publisher restarts the hole table reader has counted so far.
    pub screws_restarts: u64,
}

/// The supervisor: hand validation plus Fig. 2.
#[derive(Debug, Clone)]
pub struct Supervisor {
    hand: HandTracker,
    /// Places the operator worked at that the camera has not seen since.
    pub look_over: LookOver,
    modes: ModeMachine,
    /// Skeleton samples that gave no hand, by cause, for the log.
    pub rejected_hands: u64,
    /// The cell was started for replay (`controller.accept_replayed_input`).
    accept_replayed: bool,
    /// The newest skeleton's header (each arrives once, as `new_skeleton`).
    newest_skeleton: Option<SampleHeader>,
    skeleton_live: LiveInput,
    screws_live: LiveInput,
}

impl Supervisor {
    /// A supervisor for the cell described by `config`, halted at `now_ns`.
    pub fn new(config: &CellConfig, now_ns: u64) -> Self {
        let b_t_k = config.calibration.kinect_in_base.to_pose();
        let skeleton = streams::KINECT_SKELETON.spec;
        let hold = hand::hold_ns(config.staleness_budget_ns(skeleton), skeleton.period_ns());
        Supervisor {
            hand: HandTracker::new(config.supervisor, b_t_k, config.flank.distance_m, hold),
            look_over: LookOver::new(config),
            modes: ModeMachine::new(config.supervisor.sa_done_error, now_ns),
            rejected_hands: 0,
            accept_replayed: config.controller.accept_replayed_input,
            newest_skeleton: None,
            skeleton_live: LiveInput::new(config, skeleton),
            screws_live: LiveInput::new(config, streams::VISION_SCREWS.spec),
        }
    }

    /// Whether a skeleton sample may enter the hand tracker. A replayed one may only in a cell
    /// started for replay: elsewhere the controller halts on it, and no state of the
    /// supervisor keeps it, so a re-arm after the replay ends starts from live data only.
    pub fn takes(&self, skeleton: &KinectSkeleton) -> bool {
        self.accept_replayed || skeleton.header.flags & header_flags::REPLAYED == 0
    }

    /// One tick; returns the mode state and whether it changed.
    pub fn tick(&mut self, input: &SupervisorInput) -> (&ModeState, bool) {
        if let Some(k) = input.new_skeleton {
            self.newest_skeleton = Some(k.header);
        }
        let skeleton = StreamView {
            newest: self.newest_skeleton,
            restarts: input.skeleton_restarts,
        };
        let skeleton_live = self.skeleton_live.update(&skeleton, input.now_ns);
        let screws_view = StreamView {
            newest: input.screws.map(|t| t.header),
            restarts: input.screws_restarts,
        };
        let screws_live = self.screws_live.update(&screws_view, input.now_ns);
        if !input.skeleton_fresh {
            self.hand.forget();
        } else if let Some(k) = input.new_skeleton.filter(|k| self.takes(k)) {
            if self.hand.update(k).is_err() {
                self.rejected_hands += 1;
            }
        }
        let hand = self.hand.hand(input.now_ns);
        self.look_over.track_hand(hand, input.now_ns);
        let screws = input.screws.filter(|_| input.screws_fresh);
        if let Some(t) = screws {
            self.look_over.see(t);
        }
        let cues = Cues {
            hand,
            look_at: self.look_over.next(self.modes.looking(), input.now_ns),
            screws,
            status: input.status,
            screws_fresh: input.screws_fresh,
            skeleton_fresh: input.skeleton_fresh,
            screws_live,
            skeleton_live,
            now_ns: input.now_ns,
        };
        let changed = self.modes.step(&cues);
        (self.modes.state(), changed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;
    use shared_types::samples::{HoleState, Mode, SampleHeader, TransitionReason};

    fn cell(accept_replayed: bool) -> CellConfig {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/config/cell.toml");
        let mut c: CellConfig = toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        c.controller.accept_replayed_input = accept_replayed;
        c
    }

    /// A tracked hand 4 cm behind the flank at the grid centre, in the Kinect frame.
    fn skeleton(c: &CellConfig, t_ns: u64, flags: u32) -> KinectSkeleton {
        let mut k: KinectSkeleton = bytemuck::Zeroable::zeroed();
        let b = Point3::new(0.4, c.flank.distance_m - 0.04, 0.7);
        let in_k = c
            .calibration
            .kinect_in_base
            .to_pose()
            .inverse_transform_point(&b);
        k.joints[c.supervisor.hand_joint] = [in_k.x, in_k.y, in_k.z];
        k.confidence = [1.0; shared_types::samples::SKELETON_JOINTS];
        (k.tracked, k.user_id) = (1, 1);
        (k.header.source_time_ns, k.header.publish_time_ns) = (t_ns, t_ns);
        k.header.flags = flags;
        k
    }

    /// Mode after a second of the same hand, every sample flagged `flags`.
    fn mode_after_a_second(c: &CellConfig, flags: u32) -> Mode {
        let mut s = Supervisor::new(c, 0);
        for i in 1..=30u64 {
            let t = i * 33_333_333;
            let k = skeleton(c, t, flags);
            let input = SupervisorInput {
                now_ns: t,
                new_skeleton: Some(&k),
                skeleton_fresh: true,
                screws_fresh: true,
                ..Default::default()
            };
            s.tick(&input);
        }
        s.modes.state().mode
    }

    const FRAME_NS: u64 = 33_333_333;
    const TICK_NS: u64 = 10_000_000;
    const MS: u64 = 1_000_000;

    /// What the Kinect does in a phase of a script.
    #[derive(Clone, Copy)]
    enum Kinect {
        /// The hand of [`skeleton`], tracked.
        Hand,
        /// Alive, nobody tracked.
        NoUser,
        /// Killed: nothing arrives.
        Dead,
    }

    /// What screw vision does in a phase: its rows, and the capture time of what it
    /// publishes (`Some`: stuck on that frame).
    #[derive(Clone, Copy)]
    enum Vision {
        Holes(&'static [(u32, HoleState)], Option<u64>),
        Dead,
    }

    /// One supervisor in a scripted cell: every 10 ms tick it gets what its readers would
    /// hold, and the controller's staleness rule is checked against the mode it asks for.
    struct Bench {
        c: CellConfig,
        s: Supervisor,
        skeleton: Option<KinectSkeleton>,
        table: Option<ScrewTable>,
        status: ControllerStatus,
        now: u64,
        sequence: u64,
        /// Publisher restarts, as the readers count them: a phase alive after a dead one.
        restarts: [u64; 2],
        was_dead: [bool; 2],
        /// Each tick's time and mode.
        modes: Vec<(u64, Mode, TransitionReason)>,
        /// Ticks at which the controller would latch on the mode asked for.
        latches: Vec<(u64, &'static str)>,
    }

    impl Bench {
        fn new(c: CellConfig) -> Bench {
            let mut status: ControllerStatus = bytemuck::Zeroable::zeroed();
            (status.mode, status.target_hole) = (Mode::Halt as u32, -1);
            Bench {
                s: Supervisor::new(&c, 0),
                c,
                skeleton: None,
                table: None,
                status,
                now: 0,
                sequence: 0,
                restarts: [0; 2],
                was_dead: [false; 2],
                modes: Vec::new(),
                latches: Vec::new(),
            }
        }

        fn table(&mut self, t: u64, rows: &[(u32, HoleState)], captured: u64) -> ScrewTable {
            let mut table: ScrewTable = bytemuck::Zeroable::zeroed();
            self.sequence += 1;
            table.header.sequence = self.sequence;
            (table.header.source_time_ns, table.header.publish_time_ns) = (captured, t);
            // The camera looks up, away from the flank: no place is in its view.
            (table.image_sequence, table.q_at_capture) = (self.sequence, [0.0; 7]);
            table.hole_count = rows.len() as u32;
            table.target = -1;
            for (i, (id, state)) in rows.iter().enumerate() {
                let h = &mut table.holes[i];
                (h.id, h.state) = (*id, *state as u32);
                let x = 0.4 + 0.1 * f64::from(*id);
                h.base_position = [x, self.c.flank.distance_m, 0.7];
                if *state == HoleState::Inserted {
                    table.target = i as i32;
                }
            }
            table
        }

        /// Whether a sample stamped `header` is within `spec`'s budgets at `now`, as the
        /// controller judges it (transport and data age).
        fn fresh_for_controller(
            &self,
            header: Option<&SampleHeader>,
            spec: &streams::StreamSpec,
        ) -> bool {
            let (budget, age) = (
                self.c.staleness_budget_ns(spec).unwrap(),
                self.c.data_age_budget_ns(spec).unwrap(),
            );
            header.is_some_and(|h| {
                self.now.saturating_sub(h.publish_time_ns) <= budget
                    && self.now.saturating_sub(h.source_time_ns) <= age
            })
        }

        /// Runs the cell until `to`: the Kinect and vision publish at 30 Hz as told, the
        /// supervisor ticks at 100 Hz.
        fn run(&mut self, to: u64, kinect: Kinect, vision: Vision) {
            let dead = [
                matches!(kinect, Kinect::Dead),
                matches!(vision, Vision::Dead),
            ];
            for (i, dead) in dead.into_iter().enumerate() {
                self.restarts[i] += u64::from(self.was_dead[i] && !dead);
                self.was_dead[i] = dead;
            }
            while self.now + TICK_NS <= to {
                let before = self.now;
                self.now += TICK_NS;
                let now = self.now;
                // The newest frame of a 30 Hz stream (phase `offset`) published in this tick.
                let frame = |offset: u64| {
                    (before.saturating_sub(offset) / FRAME_NS..)
                        .map(|k| k * FRAME_NS + offset)
                        .take_while(|t| *t <= now)
                        .filter(|t| *t > before)
                        .last()
                };
                let (kinect_frame, vision_frame) = (frame(0), frame(5 * MS));
                let mut new_skeleton = false;
                if let Some(t) = kinect_frame.filter(|_| !matches!(kinect, Kinect::Dead)) {
                    let mut k = skeleton(&self.c, t, 0);
                    if matches!(kinect, Kinect::NoUser) {
                        (k.tracked, k.user_id) = (0, 0);
                    }
                    self.skeleton = Some(k);
                    new_skeleton = true;
                }
                if let (Some(t), Vision::Holes(rows, stuck)) = (vision_frame, vision) {
                    let table = self.table(t, rows, stuck.unwrap_or(t));
                    self.table = Some(table);
                }
                let skeleton_spec = streams::KINECT_SKELETON.spec;
                let screws_spec = streams::VISION_SCREWS.spec;
                // The supervisor's readers judge the publish time against the budget.
                let within = |h: Option<SampleHeader>, spec| {
                    h.is_some_and(|h| {
                        self.now - h.publish_time_ns <= self.c.staleness_budget_ns(spec).unwrap()
                    })
                };
                let input = SupervisorInput {
                    now_ns: self.now,
                    new_skeleton: self.skeleton.as_ref().filter(|_| new_skeleton),
                    skeleton_fresh: within(self.skeleton.map(|k| k.header), skeleton_spec),
                    screws: self.table.as_ref(),
                    screws_fresh: within(self.table.map(|t| t.header), screws_spec),
                    status: Some(&self.status),
                    skeleton_restarts: self.restarts[0],
                    screws_restarts: self.restarts[1],
                };
                let (state, _) = self.s.tick(&input);
                let (mode, reason) = (state.mode, state.reason);
                self.modes.push((self.now, mode, reason));
                // The controller acts on the mode in its next tick.
                self.now += MS;
                let skeleton_ok = self
                    .fresh_for_controller(self.skeleton.as_ref().map(|k| &k.header), skeleton_spec);
                let screws_ok =
                    self.fresh_for_controller(self.table.as_ref().map(|t| &t.header), screws_spec);
                self.now -= MS;
                match mode {
                    Mode::HandApproach if !skeleton_ok => {
                        self.latches.push((self.now, "KinectStale"))
                    }
                    Mode::ScrewApproach if !screws_ok => {
                        self.latches.push((self.now, "VisionStale"))
                    }
                    _ => {}
                }
            }
        }

        /// The modes asked for in (`from`, `to`].
        fn modes_in(
            &self,
            from: u64,
            to: u64,
        ) -> impl Iterator<Item = &(u64, Mode, TransitionReason)> {
            self.modes
                .iter()
                .filter(move |(t, ..)| *t > from && *t <= to)
        }

        fn first(&self, from: u64, mode: Mode) -> Option<u64> {
            self.modes_in(from, u64::MAX)
                .find(|(_, m, _)| *m == mode)
                .map(|(t, ..)| *t)
        }
    }

    /// The Kinect is killed in HA after the hand worked at a hole: the supervisor leaves HA
    /// on `HandLost` before the controller's budget runs out, and must start neither a
    /// look-over nor HA until the Kinect is back and fresh, so no fault halt follows.
    #[test]
    fn a_kinect_killed_in_ha_starts_no_look_over_until_the_kinect_is_fresh_again() {
        let mut b = Bench::new(cell(false));
        let holes: &[(u32, HoleState)] = &[(0, HoleState::Empty)];
        let kill = 2_000 * MS;
        b.run(kill, Kinect::Hand, Vision::Holes(holes, None));
        assert_eq!(b.modes.last().unwrap().1, Mode::HandApproach);
        let last_frame = b.skeleton.unwrap().header.publish_time_ns;
        let back = 3_500 * MS;
        b.run(back, Kinect::Dead, Vision::Holes(holes, None));
        let budget =
            b.c.staleness_budget_ns(streams::KINECT_SKELETON.spec)
                .unwrap();
        let stop = b
            .modes_in(kill, back)
            .find(|(_, m, _)| *m != Mode::HandApproach);
        let &(stopped, mode, reason) = stop.expect("HA never ended");
        assert_eq!((mode, reason), (Mode::Halt, TransitionReason::HandLost));
        assert!(
            stopped <= last_frame + budget,
            "stopped {} ms after the last frame",
            (stopped - last_frame) / MS
        );
        let restarted: Vec<_> = b
            .modes_in(stopped, back)
            .filter(|(_, m, _)| *m == Mode::HandApproach)
            .collect();
        assert!(
            restarted.is_empty(),
            "HA started on a dead Kinect: {:?}",
            restarted.first()
        );
        // Back, with nobody in view: the look-over it held back starts now, on fresh data.
        b.run(
            back + 1_500 * MS,
            Kinect::NoUser,
            Vision::Holes(holes, None),
        );
        let first_frame = (back / FRAME_NS + 1) * FRAME_NS;
        let looking = b
            .first(back, Mode::HandApproach)
            .expect("the look-over never started");
        assert_eq!(
            b.modes.iter().find(|(t, ..)| *t == looking).unwrap().2,
            TransitionReason::LookOver
        );
        assert!(looking >= first_frame + FRAME_NS, "{} ms", looking / MS);
        assert_eq!(b.latches, [], "the controller would latch");
    }

    /// Rows of a screw being tightened (3) while the operator has put in another (5).
    const TWO_SCREWS: &[(u32, HoleState)] = &[(3, HoleState::Occluded), (5, HoleState::Inserted)];

    /// SA on 3, then CT on 3 while vision reports screw 5; vision breaks in CT (`broken`),
    /// and CT ends `ct_ends_after` the last good table: returns the bench and that table's time.
    fn tightening_when_vision_breaks(broken: Vision, ct_ends_after: u64) -> (Bench, u64) {
        let mut b = Bench::new(cell(false));
        let one: &[(u32, HoleState)] = &[(3, HoleState::Inserted)];
        b.run(300 * MS, Kinect::NoUser, Vision::Holes(one, None));
        assert_eq!(
            (b.modes.last().unwrap().1, b.s.modes.state().target_hole),
            (Mode::ScrewApproach, 3)
        );
        (b.status.mode, b.status.target_hole) = (Mode::ScrewApproach as u32, 3);
        b.run(400 * MS, Kinect::NoUser, Vision::Holes(one, None));
        assert_eq!(b.modes.last().unwrap().1, Mode::CollaborativeTightening);
        b.status.mode = Mode::CollaborativeTightening as u32;
        b.run(1_000 * MS, Kinect::NoUser, Vision::Holes(TWO_SCREWS, None));
        let last_good = b.table.unwrap().header.publish_time_ns;
        let ends = last_good + ct_ends_after;
        b.run(ends, Kinect::NoUser, broken);
        assert_eq!(b.modes.last().unwrap().1, Mode::CollaborativeTightening);
        b.status.tightened_mask = 1 << 3;
        (b.status.mode, b.status.target_hole) = (Mode::Halt as u32, -1);
        b.run(2_000 * MS, Kinect::NoUser, broken);
        (b, last_good)
    }

    /// Then vision comes back: SA on 5 starts, on fresh data only.
    fn vision_back_starts_sa_on_fresh_data(mut b: Bench) {
        let back = b.now;
        b.run(
            back + 1_000 * MS,
            Kinect::NoUser,
            Vision::Holes(TWO_SCREWS, None),
        );
        let sa = b
            .first(back, Mode::ScrewApproach)
            .expect("SA never started");
        assert_eq!(b.s.modes.state().target_hole, 5);
        let first_table = ((back - 5 * MS) / FRAME_NS + 1) * FRAME_NS + 5 * MS;
        assert!(sa >= first_table + FRAME_NS, "{} ms", sa / MS);
        assert_eq!(b.latches, [], "the controller would latch");
    }

    /// Screw vision dies in CT and CT ends while its last table is still within the budget
    /// but its publisher has gone quiet: SA on the other screw must wait for a fresh table.
    #[test]
    fn sa_never_starts_from_the_table_of_a_screw_vision_gone_quiet() {
        no_sa_until_vision_is_back(Vision::Dead, 170 * MS, "a table");
    }

    /// CT ends `after` the vision fault; SA must not start before vision is back, then must.
    fn no_sa_until_vision_is_back(vision: Vision, after: u64, what: &str) {
        let (b, last) = tightening_when_vision_breaks(vision, after);
        let sa: Vec<_> = b
            .modes_in(last, b.now)
            .filter(|(_, m, _)| *m == Mode::ScrewApproach)
            .collect();
        assert!(
            sa.is_empty(),
            "SA from {what} {} ms old",
            sa.first().map_or(0, |(t, ..)| (t - last) / MS)
        );
        assert_eq!(b.latches, [], "the controller would latch");
        vision_back_starts_sa_on_fresh_data(b);
    }

    /// A stuck camera: screw vision publishes on time, from a frame older than the
    /// data-age budget. SA must not start from it.
    #[test]
    fn sa_never_starts_from_a_stuck_camera_s_table() {
        // Stuck on the last frame captured before 1 s.
        let stuck = Vision::Holes(TWO_SCREWS, Some(29 * FRAME_NS + 5 * MS));
        no_sa_until_vision_is_back(stuck, 250 * MS, "a frame");
    }

    #[test]
    fn a_replayed_hand_moves_only_a_cell_started_for_replay() {
        assert_eq!(mode_after_a_second(&cell(false), 0), Mode::HandApproach);
        let replayed = header_flags::REPLAYED;
        assert_eq!(mode_after_a_second(&cell(false), replayed), Mode::Halt);
        assert_eq!(
            mode_after_a_second(&cell(true), replayed),
            Mode::HandApproach
        );
    }
}
