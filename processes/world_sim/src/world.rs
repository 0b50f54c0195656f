//! The whole simulated cell in one step call: the arm, the operator, the flank with its screws,
//! and the contacts between them. Time comes in with the input; nothing here reads a clock.

use crate::contact::{
    worst_contact, Contact, ContactKind, ContactParams, ContactWith, FlankPlane, Screw, ToolPose,
};
use crate::operator::{HandState, Operator, OperatorBuildError};
use crate::robot::{JointCommand, RobotEvents, RobotSim, RobotSimParams};
use nalgebra::Vector3;
use shared_types::config::CellConfig;
use shared_types::robot::{JointVector, Lwr4, JOINTS};
use shared_types::samples::{contact, HoleState, RobotState, TruthHole, WorldTruth};
use shared_types::scenario::Scenario;

/// Why a scenario cannot be simulated with a cell config.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorldBuildError {
    /// The operator's script does not fit the flank.
    #[error(transparent)]
    Operator(#[from] OperatorBuildError),
    /// `robot.start_q` lies outside the LWR IV's joint range.
    #[error("robot.start_q[{joint}] = {value} rad is outside the joint range [{min}, {max}] rad")]
    StartOutsideLimits {
        /// Joint index, 0-based.
        joint: usize,
        /// The start position [rad].
        value: f64,
        /// Lower limit [rad].
        min: f64,
        /// Upper limit [rad].
        max: f64,
    },
    /// The tool tip does not lie in front of the flange along the tool axis.
    #[error("calibration.tool_in_flange: the tool tip is {length} m along its own axis from the flange; it must be in front (> 0)")]
    ToolBehindFlange {
        /// Signed length [m].
        length: f64,
    },
    /// The screw is as wide as the tool or wider, so it can never be touched.
    #[error("flank.screw_diameter_m = {screw} m must be narrower than the {tool} m tool")]
    ScrewWiderThanTool {
        /// Screw diameter [m].
        screw: f64,
        /// Tool diameter [m].
        tool: f64,
    },
}

/// What happened in one step, for the process to log.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WorldEvents {
    /// The arm's events.
    pub robot: RobotEvents,
    /// A screw went into this hole.
    pub inserted: Option<usize>,
    /// A new contact began.
    pub contact: Option<Contact>,
}

impl WorldEvents {
    fn merge(&mut self, other: WorldEvents) {
        let r = &mut self.robot;
        r.violation = r.violation.or(other.robot.violation);
        r.link_lost |= other.robot.link_lost;
        r.resumed |= other.robot.resumed;
        r.stopped |= other.robot.stopped;
        self.inserted = self.inserted.or(other.inserted);
        self.contact = self.contact.or(other.contact);
    }
}

/// The simulated cell.
#[derive(Debug, Clone)]
pub struct WorldSim {
    robot: RobotSim,
    lwr: Lwr4,
    tool_length_m: f64,
    operator: Operator,
    scenario: Scenario,
    holes: Vec<HoleState>,
    plane: FlankPlane,
    contact_params: ContactParams,
    period_ns: u64,
    ticks: u64,
    hand: HandState,
    tool: ToolPose,
    touching: Option<(ContactKind, ContactWith)>,
    last_contact: Option<Contact>,
    touches: u32,
    collisions: u32,
}

impl WorldSim {
    /// The cell of `scenario`, with the true tool of `config` (`calibration.tool_in_flange`)
    /// and the robot/command watchdog budget `watchdog_ns`.
    pub fn new(
        scenario: &Scenario,
        config: &CellConfig,
        watchdog_ns: u64,
    ) -> Result<Self, WorldBuildError> {
        let params = RobotSimParams::lwr4(watchdog_ns);
        let start = JointVector::from(scenario.robot.start_q);
        check_start(&start, &params)?;
        let e_t_tool = config.calibration.tool_in_flange.to_pose();
        let axis = e_t_tool.rotation * Vector3::z();
        let tool_length_m = e_t_tool.translation.vector.dot(&axis);
        if tool_length_m <= 0.0 {
            return Err(WorldBuildError::ToolBehindFlange {
                length: tool_length_m,
            });
        }
        let f = &scenario.flank;
        let contact_params = ContactParams::new(f.screw_diameter_m);
        if contact_params.axis_tolerance_m() <= 0.0 {
            return Err(WorldBuildError::ScrewWiderThanTool {
                screw: f.screw_diameter_m,
                tool: crate::contact::TOOL_DIAMETER_M,
            });
        }
        let operator = Operator::new(&scenario.operator, f)?;
        let lwr = Lwr4 {
            limits: params.limits,
            e_t_tool,
            e_t_c: scenario.truth.camera_in_flange.to_pose(),
        };
        let mut world = WorldSim {
            robot: RobotSim::new(params, &start),
            lwr,
            tool_length_m,
            hand: operator.hand(0.0),
            operator,
            scenario: scenario.clone(),
            holes: vec![HoleState::Empty; f.hole_count()],
            plane: FlankPlane {
                point: Vector3::new(0.0, f.distance_m, 0.0),
                normal: Vector3::from(f.normal_towards_robot()),
            },
            contact_params,
            period_ns: (params.period_s * 1e9).round() as u64,
            ticks: 0,
            tool: ToolPose {
                tip: Vector3::zeros(),
                axis: Vector3::z(),
                length_m: tool_length_m,
            },
            touching: None,
            last_contact: None,
            touches: 0,
            collisions: 0,
        };
        for &hole in &scenario.operator.in_place {
            world.holes[hole as usize] = HoleState::Inserted;
        }
        world.tool = world.tool_pose();
        Ok(world)
    }

    /// Runs `periods` ticks (1, or more after the loop overran) ending at `now_ns`.
    ///
    /// The newest command was computed for a tick near `now_ns`: the robot takes it at the
    /// first catch-up tick not earlier than its source time, and holds before that. (Applied
    /// at the first catch-up tick and then extrapolated, it put the arm periods ahead of the
    /// commands that followed, which then looked like a reversal past the velocity limit.)
    pub fn advance(
        &mut self,
        now_ns: u64,
        command: Option<&JointCommand>,
        periods: u64,
    ) -> WorldEvents {
        let mut events = WorldEvents::default();
        let half = self.period_ns / 2;
        for k in (0..periods.max(1)).rev() {
            let t = now_ns.saturating_sub(k * self.period_ns);
            let early = k > 0 && command.is_some_and(|c| c.source_time_ns > t + half);
            let e = self.step(t, command, !early);
            events.merge(e);
        }
        events
    }

    /// One 1 kHz tick at `now_ns`, given the newest valid command (however old).
    pub fn tick(&mut self, now_ns: u64, command: Option<&JointCommand>) -> WorldEvents {
        self.step(now_ns, command, true)
    }

    /// A tick; the robot holds where it is when not `robot_due` (a catch-up tick before the
    /// command's time).
    fn step(
        &mut self,
        now_ns: u64,
        command: Option<&JointCommand>,
        robot_due: bool,
    ) -> WorldEvents {
        let t0 = self.elapsed_s();
        self.ticks += 1;
        let t1 = self.elapsed_s();
        let robot = match robot_due {
            true => self.robot.tick(now_ns, command),
            false => Default::default(),
        };
        let mut events = WorldEvents {
            robot,
            ..Default::default()
        };
        self.hand = self.operator.hand(t1);
        for (_, hole) in self.operator.insertions_between(t0, t1) {
            let h = hole as usize;
            if self.holes[h] == HoleState::Empty {
                self.holes[h] = HoleState::Inserted;
                events.inserted = Some(h);
            }
        }
        self.tool = self.tool_pose();
        events.contact = self.update_contact();
        events
    }

    fn tool_pose(&self) -> ToolPose {
        let b_t_tool = self.lwr.tool_pose(self.robot.q());
        ToolPose {
            tip: b_t_tool.translation.vector,
            axis: b_t_tool.rotation * Vector3::z(),
            length_m: self.tool_length_m,
        }
    }

    fn screws(&self) -> impl Iterator<Item = Screw> + '_ {
        let f = &self.scenario.flank;
        self.holes
            .iter()
            .enumerate()
            .filter(|(_, s)| **s != HoleState::Empty)
            .map(move |(id, _)| Screw {
                hole: id,
                base: Vector3::from(f.hole_position(id)),
                tip: Vector3::from(f.screw_tip(id)),
            })
    }

    /// Finds this tick's contact; a new one (other kind or other body) is an event.
    fn update_contact(&mut self) -> Option<Contact> {
        let now = worst_contact(&self.tool, &self.plane, self.screws(), &self.contact_params);
        let key = now.map(|c| (c.kind, c.with));
        let is_new = key.is_some() && key != self.touching;
        self.touching = key;
        let c = now.filter(|_| is_new)?;
        self.last_contact = Some(c);
        match (c.kind, c.with) {
            (ContactKind::Touched, ContactWith::Screw(id)) => {
                self.touches += 1;
                self.holes[id] = HoleState::Tightened;
            }
            _ => self.collisions += 1,
        }
        Some(c)
    }

    /// Seconds since the first tick (simulated time: ticks times the period).
    pub fn elapsed_s(&self) -> f64 {
        self.ticks as f64 * self.period_ns as f64 * 1e-9
    }

    /// The arm.
    pub fn robot(&self) -> &RobotSim {
        &self.robot
    }

    /// The state of hole `id`.
    pub fn hole_state(&self, id: usize) -> HoleState {
        self.holes[id]
    }

    /// Good touches so far.
    pub fn touches(&self) -> u32 {
        self.touches
    }

    /// Collisions so far.
    pub fn collisions(&self) -> u32 {
        self.collisions
    }

    /// The hand now.
    pub fn hand(&self) -> &HandState {
        &self.hand
    }

    /// The true tool now.
    pub fn tool(&self) -> &ToolPose {
        &self.tool
    }

    /// Writes robot/state (everything but the header).
    pub fn fill_state(&self, s: &mut RobotState) {
        self.robot.fill_state(s);
    }

    /// Writes world/truth (everything but the header); the last contact stays latched.
    pub fn fill_truth(&self, t: &mut WorldTruth) {
        t.hand = self.hand.position.into();
        t.hand_present = self.hand.present as u32;
        t.tool_tip = self.tool.tip.into();
        t.tool_axis = self.tool.axis.into();
        let (kind, hole, position, offset) = match self.last_contact {
            None => (contact::NONE, -1, [0.0; 3], 0.0),
            Some(c) => (
                match c.kind {
                    ContactKind::Touched => contact::TOUCHED,
                    ContactKind::Collision => contact::COLLISION,
                },
                match c.with {
                    ContactWith::Screw(id) => id as i32,
                    ContactWith::Flank => -1,
                },
                c.position.into(),
                c.axis_offset_m,
            ),
        };
        (
            t.contact,
            t.contact_hole,
            t.contact_position,
            t.contact_axis_offset,
        ) = (kind, hole, position, offset);
        t.hole_count = self.holes.len() as u32;
        for (id, row) in t.holes.iter_mut().enumerate() {
            *row = match self.holes.get(id) {
                Some(state) => TruthHole {
                    position: self.scenario.flank.hole_position(id),
                    state: *state as u32,
                    id: id as u32,
                },
                None => TruthHole {
                    position: [0.0; 3],
                    state: 0,
                    id: 0,
                },
            };
        }
    }
}

fn check_start(q: &JointVector, params: &RobotSimParams) -> Result<(), WorldBuildError> {
    let l = &params.limits;
    match (0..JOINTS).find(|&i| q[i] < l.q_min[i] || q[i] > l.q_max[i]) {
        Some(joint) => Err(WorldBuildError::StartOutsideLimits {
            joint,
            value: q[joint],
            min: l.q_min[joint],
            max: l.q_max[joint],
        }),
        None => Ok(()),
    }
}
