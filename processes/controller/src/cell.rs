//! The controller of a cell: the safety contract (DESIGN section 2) around [`Controller`].
//!
//! Each tick takes the newest sample of each input with its freshness, never waiting:
//! - the supervisor's mode picks the task (HA, SA, CT, or the paper's halting, eq. 8);
//! - a stale or dead critical input, a silent supervisor, an invalid sample, a second or a
//!   restarted publisher, a replayed sample, a robot that lost its link or reports a fault, a
//!   measurement the commands cannot explain, a command past a limit, an OTG error or SIGTERM
//!   latch a *fault halt*: a jerk-limited stop that never steps back;
//! - an SA target off the flank, out of reach or not an untightened screw, and CT without
//!   the controller's own converged SA on that hole, are refused: the paper's halting (eq. 8),
//!   counted in controller/status; after a halt in CT the controller only retreats;
//! - the latch clears only on an operator's re-arm, and only while every input is healthy.
//!   The controller starts latched (`AwaitingRearm`): a process that starts never starts
//!   motion by itself.
//!
//! No clock, no I/O, no allocation: times come in with [`CellInputs`].

use crate::controller::{Controller, StepError, StepInput, StepOutput, StepStatus, TaskCommand};
use crate::otg::JointState;
use crate::params::ControllerParams;
use crate::target::holds_untightened_screw;
use nalgebra::Vector3;
use shared_types::samples::{
    command_flags, header_flags, robot_status, ControllerStatus, HaltReason, HoleState, Mode,
    RearmRequest, Refusal, RobotCommand, RobotState, ScrewTable, SupervisorMode,
};
use shared_types::streams::{self, StreamSpec};

/// A sample with its freshness, as the reader judged it against the stream's budget.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Input<T> {
    /// Nothing valid received yet.
    Missing,
    /// Within its budget.
    Fresh(T),
    /// Past its budget (the newest valid sample, however old).
    Stale(T),
}

impl<T: Copy> Input<T> {
    /// The sample if fresh.
    pub fn fresh(&self) -> Option<T> {
        match self {
            Input::Fresh(v) => Some(*v),
            _ => None,
        }
    }

    /// The newest sample, fresh or not.
    pub fn any(&self) -> Option<T> {
        match self {
            Input::Fresh(v) | Input::Stale(v) => Some(*v),
            Input::Missing => None,
        }
    }
}

/// Everything one tick reads.
#[derive(Debug, Clone, Copy)]
pub struct CellInputs<'a> {
    /// The measured robot state.
    pub state: Input<&'a RobotState>,
    /// The supervisor's mode.
    pub mode: Input<&'a SupervisorMode>,
    /// The hole table (critical in SA).
    pub screws: Input<&'a ScrewTable>,
    /// Whether the skeleton stream is fresh (critical in HA).
    pub skeleton_fresh: bool,
    /// What the critical inputs' readers counted so far.
    pub critical: CriticalCounts,
    /// Re-arm requests received so far (cumulative).
    pub rearm_requests: u64,
    /// The newest re-arm request, judged against its age budget.
    pub rearm: Input<&'a RearmRequest>,
    /// SIGTERM or SIGINT arrived.
    pub terminate: bool,
    /// Real time: this tick woke later than the robot/state budget after the previous one.
    pub overrun: bool,
}

/// What the readers of the critical inputs (robot/state, supervisor/mode, vision/screws,
/// kinect/skeleton) counted so far, cumulative: the controller latches on any increase.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CriticalCounts {
    /// Samples rejected (invalid, out of order) plus changes of publisher: a stream of the
    /// cell has one publisher, so a second one is a fault.
    pub rejected: u64,
    /// New publishers after the old one went quiet on robot/state or supervisor/mode: a
    /// restart is never adopted in silence.
    pub restarts: u64,
    /// The same on vision/screws and kinect/skeleton: latched only while the mode asked for
    /// needs the stream (a screw vision restarted in HA is adopted, counted, and the cell
    /// goes on: a stream the mode does not need never halts it).
    pub screws_restarts: u64,
    /// See `screws_restarts`.
    pub skeleton_restarts: u64,
    /// Samples flagged replayed.
    pub replayed: u64,
}

/// Where the controller's own SA stands (CT may start only from its converged end).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct ScrewApproachRun {
    hole: i32,
    converged: bool,
}

/// Where CT stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum TighteningRun {
    Idle,
    Running(i32),
    /// A halt or re-arm came in CT on this hole: only the retreat is left.
    Interrupted(i32),
}

/// How a tick ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TickOutcome {
    /// No robot state yet: nothing to command.
    NoState,
    /// A command was produced.
    Commanded {
        /// The arm is at rest under a latched halt (a terminating process may exit).
        halted_at_rest: bool,
    },
}

/// Ticks of command-to-measurement lag of a tracking position-controlled robot.
const LAG_TICKS: f64 = 3.0;

/// Joint speed, as a fraction of its limit, under which a joint counts as standing still.
const STILL_FRACTION: f64 = 1e-4;

/// Tolerance on limit checks of the OTG's own output (rounding, not slack).
const LIMIT_TOLERANCE: f64 = 1e-9;

/// The cell's controller.
#[derive(Debug)]
pub struct CellController {
    controller: Controller,
    out: StepOutput,
    latch: Option<HaltReason>,
    measured: Option<JointState>,
    rearms_seen: u64,
    seen: CriticalCounts,
    /// The robot's fault-event count when it first applied our commands.
    robot_faults_seen: Option<u32>,
    tightened_mask: u64,
    /// Bit i set: hole id i was seen holding an inserted screw (the tool may hide it later).
    inserted_mask: u64,
    target_hole: i32,
    /// A step has produced a command (before that, only the measured state exists).
    commanded: bool,
    sa: Option<ScrewApproachRun>,
    ct: TighteningRun,
    /// The sample behind the last refused target (one count per refused sample).
    last_refused_sample: Option<(Refusal, u64)>,
    robot_status: u32,
    /// Re-arm requests refused: an input unhealthy, the arm still moving, the request old,
    /// replayed or naming another latch.
    pub refused_rearms: u64,
    /// Replayed samples refused on critical inputs.
    pub refused_replayed: u64,
    /// SA and CT targets refused (counted per sample that asked for them).
    pub refused_targets: u64,
    /// Why the last refusal was made.
    pub last_refusal: Refusal,
}

impl CellController {
    /// A controller latched in `AwaitingRearm`, waiting for its first robot state.
    pub fn new(params: ControllerParams) -> Self {
        let q = nalgebra::SVector::<f64, 7>::zeros();
        CellController {
            controller: Controller::new(params, &q),
            out: StepOutput::default(),
            latch: Some(HaltReason::AwaitingRearm),
            measured: None,
            rearms_seen: 0,
            seen: CriticalCounts::default(),
            robot_faults_seen: None,
            tightened_mask: 0,
            inserted_mask: 0,
            target_hole: -1,
            commanded: false,
            sa: None,
            ct: TighteningRun::Idle,
            last_refused_sample: None,
            robot_status: 0,
            refused_rearms: 0,
            refused_replayed: 0,
            refused_targets: 0,
            last_refusal: Refusal::None,
        }
    }

    /// The latched fault, if any.
    pub fn latch(&self) -> Option<HaltReason> {
        self.latch
    }

    /// One tick: writes the command and the status payloads (not their headers).
    pub fn tick(
        &mut self,
        input: &CellInputs,
        command: &mut RobotCommand,
        status: &mut ControllerStatus,
    ) -> TickOutcome {
        let first = self.measured.is_none();
        if let Some(state) = input.state.any() {
            self.measured = Some(measured_state(state));
        }
        let Some(measured) = self.measured else {
            return TickOutcome::NoState;
        };
        if first {
            self.controller.resync(&measured);
        }
        // A stale measurement is history: a stop never steps back to it.
        let measured_fresh = input.state.fresh().is_some();
        let fault = self.fault(input);
        if let Some(reason) = fault {
            self.trip(reason, &measured, measured_fresh);
        }
        self.consider_rearm(input, fault.is_none(), &measured);
        let task = self.task(input);
        let step = self.controller.step(
            &StepInput {
                q: measured.q,
                command: task,
            },
            &mut self.out,
        );
        self.commanded = true;
        self.after_step(step, task, &measured, measured_fresh);
        let at_rest = self.latch.is_some() && step == StepStatus::Standstill;
        self.write(task, command, status);
        TickOutcome::Commanded {
            halted_at_rest: at_rest,
        }
    }

    /// The first fault this tick shows, if any.
    fn fault(&mut self, input: &CellInputs) -> Option<HaltReason> {
        if input.terminate {
            return Some(HaltReason::Terminated);
        }
        // Our own lateness first: every input looks stale after it, but none of them is.
        if input.overrun {
            return Some(HaltReason::Overrun);
        }
        let (now, seen) = (input.critical, self.seen);
        self.seen = now;
        if now.replayed > seen.replayed && !self.controller.params().accept_replayed_input {
            self.refused_replayed += now.replayed - seen.replayed;
            self.last_refusal = Refusal::ReplayedSample;
            return Some(HaltReason::ReplayedInput);
        }
        if now.rejected > seen.rejected {
            return Some(HaltReason::InvalidInput);
        }
        let asked = input.mode.any().and_then(|m| Mode::from_wire(m.mode));
        let restarted = |n: u64, s: u64, spec: &StreamSpec| n > s && spec.halts_in(asked);
        if now.restarts > seen.restarts
            || restarted(
                now.screws_restarts,
                seen.screws_restarts,
                streams::VISION_SCREWS.spec,
            )
            || restarted(
                now.skeleton_restarts,
                seen.skeleton_restarts,
                streams::KINECT_SKELETON.spec,
            )
        {
            return Some(HaltReason::PublisherRestarted);
        }
        let Some(state) = input.state.fresh() else {
            return Some(HaltReason::RobotStateStale);
        };
        self.robot_status = state.status;
        if let Some(reason) = self.robot_fault(state) {
            return Some(reason);
        }
        if self.commanded && !self.tracking(state) {
            return Some(HaltReason::TrackingError);
        }
        let Some(mode) = input.mode.fresh() else {
            return Some(HaltReason::SupervisorSilent);
        };
        match Mode::from_wire(mode.mode) {
            Some(Mode::ScrewApproach) if input.screws.fresh().is_none() => {
                Some(HaltReason::VisionStale)
            }
            Some(Mode::HandApproach) if !input.skeleton_fresh => Some(HaltReason::KinectStale),
            _ => None,
        }
    }

    /// A fault the robot side reports, once it has applied our commands (before that it
    /// stands still on its own, waiting for the first one): a lost link, a clamped command
    /// (a flag, or a fault event counted between two of our reads), or a stop of its own.
    fn robot_fault(&mut self, state: &RobotState) -> Option<HaltReason> {
        if state.last_command_sequence == u64::MAX {
            return None;
        }
        let events_before = *self.robot_faults_seen.get_or_insert(state.fault_events);
        self.robot_faults_seen = Some(state.fault_events);
        if state.status & robot_status::LINK_LOST != 0 {
            return Some(HaltReason::RobotLinkLost);
        }
        let flagged = state.status & (robot_status::LIMIT_VIOLATION | robot_status::SELF_STOPPED);
        (flagged != 0 || state.fault_events != events_before).then_some(HaltReason::RobotFault)
    }

    /// Latches `reason` (the first one stays) and restarts the OTG where the stop must start.
    fn trip(&mut self, reason: HaltReason, measured: &JointState, measured_fresh: bool) {
        if self.latch.is_none() {
            self.latch = Some(reason);
            let start = self.stop_start(measured, measured_fresh);
            self.controller.resync(&start);
        }
    }

    /// Where the stop starts (DESIGN section 2.3):
    /// - a stale or missing measurement is history: from the last command, which the robot
    ///   either followed or stopped from by itself; never a step back to the old sample;
    /// - a fresh measurement only the robot's few ticks of lag behind the last command: from
    ///   the command (a stop that started a tick behind would ask for an impossible
    ///   deceleration);
    /// - a robot that has fallen behind or stuck: from where it is (NOTES section 6,
    ///   moveit2#2229).
    fn stop_start(&self, measured: &JointState, measured_fresh: bool) -> JointState {
        let last = self.out.command;
        if !self.commanded {
            return *measured;
        }
        if !measured_fresh {
            return last;
        }
        let lag = LAG_TICKS * self.controller.params().period;
        if self.within_travel(&measured.q.into(), lag) {
            last
        } else {
            *measured
        }
    }

    /// Whether the measured state is where a robot that follows our commands can be: behind
    /// the last command by at most its velocity limit times the state budget plus its lag.
    fn tracking(&self, state: &RobotState) -> bool {
        let p = self.controller.params();
        self.within_travel(&state.q, p.state_budget + LAG_TICKS * p.period)
    }

    /// Whether every joint of `q` is within `seconds` of full-speed travel of the last command.
    fn within_travel(&self, q: &[f64; 7], seconds: f64) -> bool {
        let (last, v_max) = (
            &self.out.command.q,
            &self.controller.params().robot.limits.v_max,
        );
        (0..7).all(|i| (last[i] - q[i]).abs() <= v_max[i] * seconds)
    }

    /// Clears the latch on a new re-arm request that is fresh and names this latch, if this
    /// tick showed no fault and the arm stands still; otherwise counts the refusal and why.
    fn consider_rearm(&mut self, input: &CellInputs, healthy: bool, measured: &JointState) {
        if input.rearm_requests <= self.rearms_seen {
            return;
        }
        self.rearms_seen = input.rearm_requests;
        let Some(latch) = self.latch.filter(|&l| l != HaltReason::Terminated) else {
            return;
        };
        let replayed = |r: &RearmRequest| r.header.flags & header_flags::REPLAYED != 0;
        let refusal = match input.rearm {
            Input::Fresh(r) if replayed(r) => Some(Refusal::ReplayedSample),
            Input::Fresh(r) if r.clears != latch as u32 => Some(Refusal::RearmOtherLatch),
            Input::Fresh(_) if !healthy => Some(Refusal::RearmInputUnhealthy),
            Input::Fresh(_) if !self.at_standstill(measured) => Some(Refusal::RearmMoving),
            Input::Fresh(_) => None,
            Input::Stale(_) | Input::Missing => Some(Refusal::RearmOld),
        };
        match refusal {
            None => {
                self.latch = None;
                self.controller.resync(&JointState {
                    q_dot: Default::default(),
                    q_ddot: Default::default(),
                    ..*measured
                });
            }
            Some(r) => {
                self.refused_rearms += 1;
                self.last_refusal = r;
            }
        }
    }

    /// The stop has ended (nothing commanded moves) and the measured joints are still.
    fn at_standstill(&self, measured: &JointState) -> bool {
        let v_max = &self.controller.params().robot.limits.v_max;
        let still = |v: f64, i: usize| v.abs() <= STILL_FRACTION * v_max[i];
        (0..7).all(|i| still(self.out.command.q_dot[i], i) && still(measured.q_dot[i], i))
    }

    /// The task of the supervisor's mode, or the halt when latched, without a target, or
    /// with a target refused.
    fn task(&mut self, input: &CellInputs) -> TaskCommand {
        if let Some(t) = input.screws.fresh() {
            for row in rows(t) {
                if row.state == HoleState::Inserted as u32 && row.id < 64 {
                    self.inserted_mask |= 1u64 << row.id;
                }
            }
        }
        let mode = input.mode.fresh();
        self.target_hole = mode.map_or(-1, |m| m.target_hole);
        let wanted = match (self.latch, mode) {
            (None, Some(m)) => Mode::from_wire(m.mode),
            _ => None,
        };
        let task = match (wanted, mode) {
            (Some(Mode::HandApproach), Some(m)) => TaskCommand::HandApproach {
                b_x_h: Vector3::from(m.hand_point),
            },
            (Some(Mode::ScrewApproach), Some(m)) => {
                self.screw_approach(input.screws.fresh(), m.target_hole)
            }
            (Some(Mode::CollaborativeTightening), Some(m)) => self.tightening(m),
            _ => TaskCommand::Halt,
        };
        self.note_task(task);
        task
    }

    /// SA onto `hole` if its row passes every check of [`crate::target`]; else the halt.
    fn screw_approach(&mut self, screws: Option<&ScrewTable>, hole: i32) -> TaskCommand {
        let Some(table) = screws else {
            return TaskCommand::Halt;
        };
        let Some(row) = rows(table).iter().find(|h| h.id as i32 == hole) else {
            // Not in the table (yet): perception, not a refusal.
            return TaskCommand::Halt;
        };
        let run = self
            .sa
            .filter(|r| r.hole == hole)
            .unwrap_or(ScrewApproachRun {
                hole,
                converged: false,
            });
        let b_x_s = Vector3::from(row.base_position);
        let seen_inserted = hole < 64 && self.inserted_mask & (1u64 << hole) != 0;
        let verdict = match holds_untightened_screw(row, self.tightened_mask, seen_inserted) {
            true => self.controller.params().target.check(&b_x_s),
            false => Err(Refusal::TargetNotAScrew),
        };
        if let Err(refusal) = verdict {
            self.refuse_target(refusal, table.header.sequence);
            return TaskCommand::Halt;
        }
        self.sa = Some(run);
        TaskCommand::ScrewApproach { b_x_s }
    }

    /// CT on the mode's hole: continues a running one, only retreats from an interrupted
    /// one, and starts only right after the controller's own converged SA on that hole.
    fn tightening(&mut self, mode: &SupervisorMode) -> TaskCommand {
        let hole = mode.target_hole;
        match self.ct {
            TighteningRun::Running(h) if h == hole => TaskCommand::Tighten,
            TighteningRun::Interrupted(h) if h == hole => TaskCommand::Retreat,
            _ if self.sa.is_some_and(|r| r.hole == hole && r.converged) => {
                self.ct = TighteningRun::Running(hole);
                TaskCommand::Tighten
            }
            _ => {
                self.refuse_target(Refusal::TighteningWithoutApproach, mode.header.sequence);
                TaskCommand::Halt
            }
        }
    }

    /// Counts a refused target once per sample that asked for it.
    fn refuse_target(&mut self, refusal: Refusal, sample: u64) {
        if self.last_refused_sample != Some((refusal, sample)) {
            self.refused_targets += 1;
            self.last_refused_sample = Some((refusal, sample));
        }
        self.last_refusal = refusal;
    }

    /// Keeps the SA and CT runs in step with the task chosen: HA or a latch ends the SA run
    /// (the paper's halting keeps it: the arm stays where SA converged, and CT starts from
    /// it); anything but CT interrupts a running CT; HA and SA forget an interrupted one (a
    /// new SA re-anchors CT).
    fn note_task(&mut self, task: TaskCommand) {
        let keeps_sa = match task {
            TaskCommand::ScrewApproach { .. } | TaskCommand::Tighten | TaskCommand::Retreat => true,
            TaskCommand::Halt => self.latch.is_none(),
            TaskCommand::HandApproach { .. } => false,
        };
        if !keeps_sa {
            self.sa = None;
        }
        self.ct = match (task, self.ct) {
            (TaskCommand::Tighten | TaskCommand::Retreat, ct) => ct,
            (TaskCommand::Halt, TighteningRun::Running(h)) => TighteningRun::Interrupted(h),
            (TaskCommand::Halt, ct) => ct,
            _ => TighteningRun::Idle,
        };
    }

    fn after_step(
        &mut self,
        step: StepStatus,
        task: TaskCommand,
        measured: &JointState,
        measured_fresh: bool,
    ) {
        match step {
            // A hand or screw that the task cannot use is bad perception, not a fault: the
            // output already is a halting tick.
            StepStatus::Fault(StepError::HandOutOfBounds | StepError::ScrewTooNear) => {}
            StepStatus::Fault(StepError::InvalidInput) => {
                self.trip(HaltReason::InvalidInput, measured, measured_fresh)
            }
            StepStatus::Fault(_) => self.trip(HaltReason::OtgError, measured, measured_fresh),
            StepStatus::TighteningDone if (0..64).contains(&self.target_hole) => {
                self.tightened_mask |= 1u64 << self.target_hole;
            }
            _ => {}
        }
        // The supervisor's handover criterion, met by this controller's own SA (a tick that
        // ran the task: a stop reports no error).
        let ran = matches!(step, StepStatus::Moving | StepStatus::Converged);
        let sa_done = ran && self.out.error_norm < self.controller.params().sa_done;
        if let (TaskCommand::ScrewApproach { .. }, Some(run), true) =
            (task, self.sa.as_mut(), sa_done && self.latch.is_none())
        {
            run.converged = true;
        }
        if !within_limits(&self.out.command, &self.controller.params().robot.limits) {
            self.trip(HaltReason::LimitViolation, measured, measured_fresh);
        }
    }

    fn write(&self, task: TaskCommand, command: &mut RobotCommand, status: &mut ControllerStatus) {
        let c = &self.out.command;
        let mode = mode_of(task);
        command.q = c.q.into();
        command.q_dot = c.q_dot.into();
        command.q_ddot = c.q_ddot.into();
        command.mode = mode as u32;
        command.flags = if self.latch.is_some() {
            command_flags::FAULT_HALT
        } else {
            0
        };
        status.mode = mode as u32;
        status.halt_reason = self.latch.unwrap_or(HaltReason::None) as u32;
        status.halt_latched = u32::from(self.latch.is_some());
        status.target_hole = if mode == Mode::Halt {
            -1
        } else {
            self.target_hole.clamp(-1, 31)
        };
        status.task_error = self.out.task_error.into();
        status.q_dot = c.q_dot.into();
        status.ct_progress = self.out.progress.clamp(0.0, 1.0);
        status.tightened_mask = self.tightened_mask;
        status.refused_rearms = self.refused_rearms;
        status.refused_replayed = self.refused_replayed;
        status.refused_targets = self.refused_targets;
        status.last_refusal = self.last_refusal as u32;
        status.robot_status = self.robot_status;
    }
}

fn measured_state(s: &RobotState) -> JointState {
    JointState {
        q: s.q.into(),
        q_dot: s.q_dot.into(),
        q_ddot: Default::default(),
    }
}

/// The rows of a table (validation caps `hole_count` at the table's size).
fn rows(table: &ScrewTable) -> &[shared_types::samples::Hole] {
    &table.holes[..(table.hole_count as usize).min(table.holes.len())]
}

fn mode_of(task: TaskCommand) -> Mode {
    match task {
        TaskCommand::Halt => Mode::Halt,
        TaskCommand::HandApproach { .. } => Mode::HandApproach,
        TaskCommand::ScrewApproach { .. } => Mode::ScrewApproach,
        TaskCommand::Tighten | TaskCommand::Retreat => Mode::CollaborativeTightening,
    }
}

/// The command keeps every joint within its position, velocity and acceleration limits.
pub fn within_limits(c: &JointState, l: &shared_types::robot::JointLimits) -> bool {
    (0..7).all(|i| {
        let tol = LIMIT_TOLERANCE;
        c.q[i] >= l.q_min[i] - tol
            && c.q[i] <= l.q_max[i] + tol
            && c.q_dot[i].abs() <= l.v_max[i] * (1.0 + tol)
            && c.q_ddot[i].abs() <= l.a_max[i] * (1.0 + tol)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;
    use shared_types::samples::Hole;

    struct World {
        state: RobotState,
        mode: SupervisorMode,
        screws: ScrewTable,
        critical: CriticalCounts,
        rearms: u64,
        rearm: RearmRequest,
    }

    fn world() -> World {
        let (q, _, _) = crate::bench::bench_scene();
        let mut state = RobotState::zeroed();
        state.q = q.into();
        state.last_command_sequence = u64::MAX;
        let mut mode = SupervisorMode::zeroed();
        mode.mode = Mode::HandApproach as u32;
        mode.hand_point = [0.2, -0.9, 0.35];
        mode.target_hole = -1;
        World {
            state,
            mode,
            screws: ScrewTable::zeroed(),
            critical: CriticalCounts::default(),
            rearms: 0,
            rearm: {
                let mut r = RearmRequest::zeroed();
                r.fill(HaltReason::AwaitingRearm);
                r
            },
        }
    }

    fn inputs(w: &World) -> CellInputs<'_> {
        CellInputs {
            state: Input::Fresh(&w.state),
            mode: Input::Fresh(&w.mode),
            screws: Input::Fresh(&w.screws),
            skeleton_fresh: true,
            critical: w.critical,
            rearm_requests: w.rearms,
            rearm: Input::Fresh(&w.rearm),
            terminate: false,
            overrun: false,
        }
    }

    fn tick(c: &mut CellController, i: &CellInputs) -> (RobotCommand, ControllerStatus) {
        let (mut cmd, mut st) = (RobotCommand::zeroed(), ControllerStatus::zeroed());
        assert_ne!(c.tick(i, &mut cmd, &mut st), TickOutcome::NoState);
        (cmd, st)
    }

    /// Runs `ticks` ticks of a perfect robot that follows every command.
    fn run(c: &mut CellController, w: &mut World, ticks: usize) {
        for _ in 0..ticks {
            let (cmd, _) = tick(c, &inputs(w));
            follow(w, &cmd);
        }
    }

    /// Feeds the command back as the measured state (a perfect position-controlled robot).
    fn follow(w: &mut World, cmd: &RobotCommand) {
        w.state.q = cmd.q;
        w.state.q_dot = cmd.q_dot;
    }

    fn armed() -> (CellController, World) {
        let mut c = CellController::new(ControllerParams::default());
        let mut w = world();
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(
            st.halt_reason,
            HaltReason::AwaitingRearm as u32,
            "starts latched"
        );
        w.rearms = 1;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(st.halt_latched, 0, "re-armed");
        (c, w)
    }

    #[test]
    fn nothing_is_commanded_before_the_first_robot_state() {
        let mut c = CellController::new(ControllerParams::default());
        let w = world();
        let i = CellInputs {
            state: Input::Missing,
            ..inputs(&w)
        };
        let (mut cmd, mut st) = (RobotCommand::zeroed(), ControllerStatus::zeroed());
        assert_eq!(c.tick(&i, &mut cmd, &mut st), TickOutcome::NoState);
    }

    #[test]
    fn a_rearm_is_refused_while_an_input_is_unhealthy() {
        let mut c = CellController::new(ControllerParams::default());
        let mut w = world();
        w.rearms = 1;
        let stale_mode = CellInputs {
            mode: Input::Stale(&w.mode),
            ..inputs(&w)
        };
        let (_, st) = tick(&mut c, &stale_mode);
        assert_eq!(st.halt_latched, 1);
        assert_eq!(c.refused_rearms, 1);
        // The same request is not honoured later: a new one is needed.
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(st.halt_latched, 1);
    }

    #[test]
    fn an_armed_controller_follows_the_hand_and_halts_on_a_stale_robot_state() {
        let (mut c, mut w) = armed();
        for _ in 0..200 {
            let (cmd, st) = tick(&mut c, &inputs(&w));
            assert_eq!(st.mode, Mode::HandApproach as u32);
            follow(&mut w, &cmd);
        }
        let speed_before: f64 = w.state.q_dot.iter().map(|v| v.abs()).sum();
        assert!(speed_before > 0.0, "moving in HA");
        let stale = CellInputs {
            state: Input::Stale(&w.state),
            ..inputs(&w)
        };
        let (cmd, st) = tick(&mut c, &stale);
        assert_eq!(st.halt_reason, HaltReason::RobotStateStale as u32);
        assert_eq!(cmd.flags, command_flags::FAULT_HALT);
        // The stop starts from the measured velocity, not from zero and not from a jump.
        for (v, m) in cmd.q_dot.iter().zip(w.state.q_dot) {
            assert!(
                (v - m).abs() < 0.05,
                "stop starts at the measured velocity: {v} vs {m}"
            );
        }
        let mut at_rest = false;
        for _ in 0..3000 {
            let (mut cmd, mut st) = (RobotCommand::zeroed(), ControllerStatus::zeroed());
            let i = CellInputs {
                state: Input::Fresh(&w.state),
                ..inputs(&w)
            };
            if let TickOutcome::Commanded {
                halted_at_rest: true,
            } = c.tick(&i, &mut cmd, &mut st)
            {
                at_rest = true;
                break;
            }
            follow(&mut w, &cmd);
        }
        assert!(at_rest, "the jerk-limited stop reaches standstill");
        assert_eq!(
            c.latch(),
            Some(HaltReason::RobotStateStale),
            "and stays latched"
        );
    }

    #[test]
    fn every_fault_source_latches_its_reason() {
        type MakeFault = fn(&mut World) -> HaltReason;
        let cases: [(&str, MakeFault); 4] = [
            ("invalid sample", |w| {
                w.critical.rejected += 1;
                HaltReason::InvalidInput
            }),
            ("link lost", |w| {
                w.state.status = robot_status::LINK_LOST;
                w.state.last_command_sequence = 10;
                HaltReason::RobotLinkLost
            }),
            ("vision stale in SA", |w| {
                w.mode.mode = Mode::ScrewApproach as u32;
                HaltReason::VisionStale
            }),
            ("kinect stale in HA", |_| HaltReason::KinectStale),
        ];
        for (what, make) in cases {
            let (mut c, mut w) = armed();
            let expected = make(&mut w);
            let mut i = inputs(&w);
            if expected == HaltReason::VisionStale {
                i.screws = Input::Stale(&w.screws);
            }
            if expected == HaltReason::KinectStale {
                i.skeleton_fresh = false;
            }
            let (_, st) = tick(&mut c, &i);
            assert_eq!(
                HaltReason::from_wire(st.halt_reason),
                Some(expected),
                "{what}"
            );
        }
    }

    /// Moves in HA at speed, then holds the measured state `stale_ticks` behind the commands
    /// and judges it stale (the controller itself late too, with `overrun`); returns the last
    /// command before the halt, the halt's first command and its status.
    fn halt_behind(
        stale_ticks: usize,
        overrun: bool,
    ) -> (RobotCommand, RobotCommand, ControllerStatus) {
        let (mut c, mut w) = armed();
        let mut history = Vec::new();
        let mut last = RobotCommand::zeroed();
        for _ in 0..600 {
            let (cmd, _) = tick(&mut c, &inputs(&w));
            history.push(cmd);
            follow(&mut w, &cmd);
            last = cmd;
        }
        let old = history[history.len() - 1 - stale_ticks];
        follow(&mut w, &old);
        let late = CellInputs {
            state: Input::Stale(&w.state),
            overrun,
            ..inputs(&w)
        };
        let (cmd, st) = tick(&mut c, &late);
        (last, cmd, st)
    }

    /// Every joint's first halt step stays within one tick of its velocity limit.
    fn assert_no_jump(last: &RobotCommand, first: &RobotCommand) {
        let p = ControllerParams::default();
        for i in 0..7 {
            let step = (first.q[i] - last.q[i]).abs();
            assert!(
                step <= p.robot.limits.v_max[i] * p.period * (1.0 + 1e-6),
                "joint {i}: the halt's first command steps {step} rad from the last command"
            );
        }
    }

    #[test]
    fn a_stop_from_a_stale_state_starts_at_the_last_command_not_the_old_measurement() {
        let (last, first, st) = halt_behind(40, false);
        assert_eq!(st.halt_reason, HaltReason::RobotStateStale as u32);
        let moved: f64 = last.q_dot.iter().map(|v| v.abs()).sum();
        assert!(moved > 0.05, "the arm was moving ({moved} rad/s in all)");
        assert_no_jump(&last, &first);
    }

    #[test]
    fn an_overrun_latches_its_own_reason_and_stops_without_a_jump() {
        // The controller itself woke 40 ms late: every input looks old, the state too.
        let (last, first, st) = halt_behind(40, true);
        assert_eq!(
            st.halt_reason,
            HaltReason::Overrun as u32,
            "not RobotStateStale"
        );
        assert_no_jump(&last, &first);
    }

    #[test]
    fn a_measurement_far_from_the_commands_latches_a_tracking_error() {
        let (mut c, mut w) = armed();
        run(&mut c, &mut w, 100);
        // A robot that lags by a few ticks is tracking; one 0.2 rad off is not (the bound
        // is v_max times the 40 ms budget plus the lag: 0.083 rad on joint 0).
        w.state.q[0] += 0.01;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(st.halt_latched, 0, "a small lag is no fault");
        w.state.q[0] += 0.19;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(st.halt_reason, HaltReason::TrackingError as u32);
    }

    #[test]
    fn a_rearm_is_honoured_only_fresh_naming_the_latch_and_at_standstill() {
        let (mut c, mut w) = armed();
        run(&mut c, &mut w, 300);
        let lost_kinect = CellInputs {
            skeleton_fresh: false,
            ..inputs(&w)
        };
        let (cmd, st) = tick(&mut c, &lost_kinect);
        assert_eq!(st.halt_reason, HaltReason::KinectStale as u32);
        follow(&mut w, &cmd);
        // Braking, inputs healthy again, the right latch named: refused, the arm still moves.
        w.rearm.fill(HaltReason::KinectStale);
        w.rearms += 1;
        let (cmd, st) = tick(&mut c, &inputs(&w));
        follow(&mut w, &cmd);
        assert_eq!(st.halt_latched, 1);
        assert_eq!(c.last_refusal, Refusal::RearmMoving);
        run(&mut c, &mut w, 3000);
        // At rest now. A request that names another latch (an old or a recorded one): refused.
        w.rearm.fill(HaltReason::AwaitingRearm);
        w.rearms += 1;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(
            (st.halt_latched, c.last_refusal),
            (1, Refusal::RearmOtherLatch)
        );
        // One past its age budget: refused.
        w.rearm.fill(HaltReason::KinectStale);
        w.rearms += 1;
        let old = CellInputs {
            rearm: Input::Stale(&w.rearm),
            ..inputs(&w)
        };
        let (_, st) = tick(&mut c, &old);
        assert_eq!((st.halt_latched, c.last_refusal), (1, Refusal::RearmOld));
        assert_eq!(c.refused_rearms, 3);
        // Fresh, naming the latch, at rest, inputs healthy: honoured.
        w.rearms += 1;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(st.halt_latched, 0);
    }

    #[test]
    fn sigterm_latches_for_good() {
        let (mut c, mut w) = armed();
        let i = CellInputs {
            terminate: true,
            ..inputs(&w)
        };
        let (_, st) = tick(&mut c, &i);
        assert_eq!(st.halt_reason, HaltReason::Terminated as u32);
        w.rearms += 1;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(st.halt_latched, 1, "no re-arm after SIGTERM");
    }

    #[test]
    fn every_robot_side_fault_latches_once_the_robot_follows_us() {
        type MakeFault = fn(&mut RobotState);
        let cases: [(&str, MakeFault); 3] = [
            ("limit violation flagged", |s| {
                s.status = robot_status::LIMIT_VIOLATION
            }),
            ("stopped by itself", |s| {
                s.status = robot_status::SELF_STOPPED
            }),
            ("a fault event between two reads", |s| s.fault_events += 1),
        ];
        for (what, make) in cases {
            let (mut c, mut w) = armed();
            run(&mut c, &mut w, 50);
            w.state.last_command_sequence = 50;
            run(&mut c, &mut w, 1);
            assert_eq!(c.latch(), None, "{what}: healthy before");
            make(&mut w.state);
            let (_, st) = tick(&mut c, &inputs(&w));
            assert_eq!(
                st.halt_reason,
                HaltReason::RobotFault as u32,
                "{what}: latched"
            );
            assert_eq!(st.robot_status, w.state.status, "{what}: status shown");
        }
        // Before it applied a command, the robot stands still on its own: no fault.
        let mut c = CellController::new(ControllerParams::default());
        let mut w = world();
        w.state.status = robot_status::SELF_STOPPED;
        w.rearms = 1;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(
            st.halt_latched, 0,
            "re-armed while waiting for our commands"
        );
    }

    #[test]
    fn a_restarted_or_second_publisher_on_any_critical_stream_latches() {
        let (mut c, mut w) = armed();
        run(&mut c, &mut w, 10);
        w.critical.restarts += 1;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(st.halt_reason, HaltReason::PublisherRestarted as u32);
        // Re-armed at rest, the restarted source is adopted; a second publisher latches again.
        run(&mut c, &mut w, 3000);
        w.rearm.fill(HaltReason::PublisherRestarted);
        w.rearms += 1;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(st.halt_latched, 0, "re-armed");
        w.critical.rejected += 1;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(st.halt_reason, HaltReason::InvalidInput as u32);
    }

    #[test]
    fn a_restart_of_a_stream_the_mode_does_not_need_is_adopted_and_latches_where_it_does() {
        // HA: screw vision restarted is adopted, the skeleton restarted latches.
        let (mut c, mut w) = armed();
        run(&mut c, &mut w, 10);
        w.critical.screws_restarts += 1;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(st.halt_latched, 0, "a vision restart in HA latched");
        w.critical.skeleton_restarts += 1;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(st.halt_reason, HaltReason::PublisherRestarted as u32);
        // SA: the other way round.
        let (mut c, mut w) = armed();
        w.mode.mode = Mode::ScrewApproach as u32;
        run(&mut c, &mut w, 10);
        w.critical.skeleton_restarts += 1;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_ne!(st.halt_reason, HaltReason::PublisherRestarted as u32);
        w.critical.screws_restarts += 1;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(st.halt_reason, HaltReason::PublisherRestarted as u32);
    }

    #[test]
    fn replayed_input_latches_and_is_counted_unless_the_cell_was_started_for_replay() {
        let (mut c, mut w) = armed();
        run(&mut c, &mut w, 10);
        w.critical.replayed += 3;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(st.halt_reason, HaltReason::ReplayedInput as u32);
        assert_eq!(st.refused_replayed, 3);
        assert_eq!(st.last_refusal, Refusal::ReplayedSample as u32);
        // A replayed re-arm is refused too, however fresh and well-named.
        run(&mut c, &mut w, 3000);
        w.rearm.fill(HaltReason::ReplayedInput);
        w.rearm.header.flags = header_flags::REPLAYED;
        w.rearms += 1;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(
            (st.halt_latched, st.refused_rearms),
            (1, 1),
            "replayed re-arm"
        );
        // Started for replay: replayed samples drive the cell.
        let mut c = CellController::new(ControllerParams {
            accept_replayed_input: true,
            ..ControllerParams::default()
        });
        let mut w = world();
        w.rearms = 1;
        w.critical.replayed = 5;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!((st.halt_latched, st.refused_replayed), (0, 0));
    }

    /// A cell in SA on hole 2: the screw on the flank where the camera looks at the bench
    /// pose, 4 cm to the side.
    fn in_sa() -> (CellController, World) {
        let (mut c, mut w) = armed();
        let p = ControllerParams::default();
        let camera = p.robot.camera_pose(&nalgebra::SVector::from(w.state.q));
        let axis = camera.rotation * Vector3::z();
        let origin = camera.translation.vector;
        let t = (p.target.flank_y - origin.y) / axis.y;
        let b_x_s = origin + axis * t + Vector3::new(0.04, 0.0, 0.0);
        w.screws.hole_count = 1;
        w.screws.holes[0].id = 2;
        w.screws.holes[0].state = HoleState::Inserted as u32;
        w.screws.holes[0].base_position = b_x_s.into();
        w.mode.mode = Mode::ScrewApproach as u32;
        w.mode.target_hole = 2;
        let (cmd, st) = tick(&mut c, &inputs(&w));
        follow(&mut w, &cmd);
        assert_eq!(st.mode, Mode::ScrewApproach as u32, "SA runs");
        (c, w)
    }

    #[test]
    fn an_sa_target_off_the_flank_out_of_reach_or_not_a_screw_halts_and_is_counted() {
        type Spoil = fn(&mut Hole);
        let cases: [(Spoil, Refusal); 4] = [
            (|h| h.base_position[1] += 0.05, Refusal::TargetOffFlank),
            (|h| h.base_position[2] += 2.0, Refusal::TargetOutOfReach),
            (
                |h| h.state = HoleState::Empty as u32,
                Refusal::TargetNotAScrew,
            ),
            (
                |h| h.state = HoleState::Tightened as u32,
                Refusal::TargetNotAScrew,
            ),
        ];
        for (spoil, refusal) in cases {
            let (mut c, mut w) = in_sa();
            run(&mut c, &mut w, 100);
            spoil(&mut w.screws.holes[0]);
            w.screws.header.sequence += 1;
            let (_, st) = tick(&mut c, &inputs(&w));
            assert_eq!(
                (st.mode, st.halt_latched),
                (Mode::Halt as u32, 0),
                "{refusal:?}: halting, no fault"
            );
            assert_eq!(st.last_refusal, refusal as u32);
            // One count per sample, not per tick.
            let (_, st) = tick(&mut c, &inputs(&w));
            assert_eq!(st.refused_targets, 1, "{refusal:?}");
        }
        // Hidden by the tool after it was seen inserted: still the target.
        let (mut c, mut w) = in_sa();
        w.screws.holes[0].state = HoleState::Occluded as u32;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(st.mode, Mode::ScrewApproach as u32);
    }

    /// Runs SA until it converges and the supervisor says CT.
    fn converged_then_ct(c: &mut CellController, w: &mut World) {
        for _ in 0..20_000 {
            let (cmd, st) = tick(c, &inputs(w));
            follow(w, &cmd);
            let e: f64 = st.task_error.iter().map(|v| v * v).sum::<f64>().sqrt();
            if st.mode == Mode::ScrewApproach as u32 && e < 1e-3 {
                w.mode.mode = Mode::CollaborativeTightening as u32;
                return;
            }
        }
        panic!("SA did not converge");
    }

    #[test]
    fn ct_starts_only_after_the_controllers_own_converged_sa_and_only_retreats_after_a_halt() {
        // CT asked for straight away: refused, halting.
        let (mut c, mut w) = armed();
        w.mode.mode = Mode::CollaborativeTightening as u32;
        w.mode.target_hole = 2;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(st.mode, Mode::Halt as u32);
        assert_eq!(st.last_refusal, Refusal::TighteningWithoutApproach as u32);
        // After a converged SA on that hole: CT runs.
        let (mut c, mut w) = in_sa();
        converged_then_ct(&mut c, &mut w);
        let p = ControllerParams::default();
        let flank_distance = |w: &World| {
            let flange = p.robot.flange_pose(&nalgebra::SVector::from(w.state.q));
            (flange.translation.vector.y - p.target.flank_y).abs()
        };
        run(&mut c, &mut w, 200);
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(st.mode, Mode::CollaborativeTightening as u32);
        assert!(st.ct_progress > 0.0, "approaching the screw");
        // A fault mid-approach, then a re-arm at rest, the supervisor still in CT.
        let (cmd, _) = tick(
            &mut c,
            &CellInputs {
                skeleton_fresh: true,
                terminate: false,
                critical: CriticalCounts {
                    rejected: 1,
                    ..w.critical
                },
                ..inputs(&w)
            },
        );
        w.critical.rejected = 1;
        follow(&mut w, &cmd);
        run(&mut c, &mut w, 3000);
        let halted_at = flank_distance(&w);
        w.rearm.fill(HaltReason::InvalidInput);
        w.rearms += 1;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(st.halt_latched, 0, "re-armed");
        // Only the retreat: the flange never comes nearer the flank than where it halted.
        let mut nearest = halted_at;
        for _ in 0..6000 {
            let (cmd, st) = tick(&mut c, &inputs(&w));
            assert_eq!(st.mode, Mode::CollaborativeTightening as u32);
            follow(&mut w, &cmd);
            nearest = nearest.min(flank_distance(&w));
        }
        assert!(
            nearest >= halted_at - 1e-6,
            "approached again: {nearest} < {halted_at}"
        );
        assert!(flank_distance(&w) > halted_at + 0.01, "retreated");
        assert_eq!(c.tightened_mask, 0, "an abandoned screw is not tightened");
    }

    #[test]
    fn sa_without_its_hole_in_the_table_halts_without_a_fault() {
        let (mut c, mut w) = armed();
        w.mode.mode = Mode::ScrewApproach as u32;
        w.mode.target_hole = 4;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!((st.mode, st.halt_latched), (Mode::Halt as u32, 0));
    }
}
