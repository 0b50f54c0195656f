//! The controller of a cell: the safety contract (DESIGN section 2) around [`Controller`].
//!
//! Each tick takes the newest sample of each input with its freshness, never waiting:
//! - the supervisor's mode picks the task (HA, SA, CT, or the paper's halting, eq. 8);
//! - a stale or dead critical input, a silent supervisor, an invalid sample, a robot that
//!   lost its link, a command past a limit, an OTG error or SIGTERM latch a *fault halt*: a
//!   jerk-limited stop that starts from the measured state;
//! - the latch clears only on an operator's re-arm, and only while every input is healthy.
//!   The controller starts latched (`AwaitingRearm`): a process that starts never starts
//!   motion by itself.
//!
//! No clock, no I/O, no allocation: times come in with [`CellInputs`].

use crate::controller::{Controller, StepError, StepInput, StepOutput, StepStatus, TaskCommand};
use crate::otg::JointState;
use crate::params::ControllerParams;
use nalgebra::Vector3;
use shared_types::samples::{
    command_flags, robot_status, ControllerStatus, HaltReason, Mode, RearmRequest, RobotCommand,
    RobotState, ScrewTable, SupervisorMode,
};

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
    /// Invalid samples rejected so far on the critical inputs (cumulative).
    pub rejected_samples: u64,
    /// Re-arm requests received so far (cumulative).
    pub rearm_requests: u64,
    /// The newest re-arm request, judged against its age budget.
    pub rearm: Input<&'a RearmRequest>,
    /// SIGTERM or SIGINT arrived.
    pub terminate: bool,
    /// Real time: this tick woke later than the robot/state budget after the previous one.
    pub overrun: bool,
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

/// Why a re-arm request was refused (each is counted in [`CellController::refused_rearms`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RearmRefusal {
    /// An input was unhealthy in the tick it arrived.
    InputUnhealthy,
    /// The arm had not come to rest yet.
    Moving,
    /// The request was older than its budget (a replayed or delayed one).
    Old,
    /// It names another halt reason than the one latched.
    OtherLatch,
}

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
    rejected_seen: u64,
    tightened_mask: u64,
    target_hole: i32,
    /// A step has produced a command (before that, only the measured state exists).
    commanded: bool,
    /// Re-arm requests refused: an input unhealthy, the arm still moving, the request old or
    /// naming another latch.
    pub refused_rearms: u64,
    /// Why the last re-arm was refused.
    pub last_refusal: Option<RearmRefusal>,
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
            rejected_seen: 0,
            tightened_mask: 0,
            target_hole: -1,
            commanded: false,
            refused_rearms: 0,
            last_refusal: None,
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
        let rejected = input.rejected_samples > self.rejected_seen;
        self.rejected_seen = input.rejected_samples;
        if rejected {
            return Some(HaltReason::InvalidInput);
        }
        let Some(state) = input.state.fresh() else {
            return Some(HaltReason::RobotStateStale);
        };
        // The robot side stopped on its own: only a fault once it has applied our commands.
        if state.status & robot_status::LINK_LOST != 0 && state.last_command_sequence != u64::MAX {
            return Some(HaltReason::RobotLinkLost);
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
        let refusal = match input.rearm {
            Input::Fresh(r) if r.clears != latch as u32 => Some(RearmRefusal::OtherLatch),
            Input::Fresh(_) if !healthy => Some(RearmRefusal::InputUnhealthy),
            Input::Fresh(_) if !self.at_standstill(measured) => Some(RearmRefusal::Moving),
            Input::Fresh(_) => None,
            Input::Stale(_) | Input::Missing => Some(RearmRefusal::Old),
        };
        if refusal.is_none() {
            self.latch = None;
            self.controller.resync(&JointState {
                q_dot: Default::default(),
                q_ddot: Default::default(),
                ..*measured
            });
        } else {
            self.refused_rearms += 1;
            self.last_refusal = refusal;
        }
    }

    /// The stop has ended (nothing commanded moves) and the measured joints are still.
    fn at_standstill(&self, measured: &JointState) -> bool {
        let v_max = &self.controller.params().robot.limits.v_max;
        let still = |v: f64, i: usize| v.abs() <= STILL_FRACTION * v_max[i];
        (0..7).all(|i| still(self.out.command.q_dot[i], i) && still(measured.q_dot[i], i))
    }

    /// The task of the supervisor's mode, or the halt when latched or without a target.
    fn task(&mut self, input: &CellInputs) -> TaskCommand {
        let mode = input.mode.fresh();
        self.target_hole = mode.map_or(-1, |m| m.target_hole);
        if self.latch.is_some() {
            return TaskCommand::Halt;
        }
        let Some(mode) = mode else {
            return TaskCommand::Halt;
        };
        match Mode::from_wire(mode.mode) {
            Some(Mode::HandApproach) => TaskCommand::HandApproach {
                b_x_h: Vector3::from(mode.hand_point),
            },
            Some(Mode::ScrewApproach) => screw_position(input.screws.fresh(), mode.target_hole)
                .map_or(TaskCommand::Halt, |b_x_s| TaskCommand::ScrewApproach {
                    b_x_s,
                }),
            Some(Mode::CollaborativeTightening) => TaskCommand::Tighten,
            _ => TaskCommand::Halt,
        }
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
            StepStatus::TighteningDone
                if task == TaskCommand::Tighten && (0..64).contains(&self.target_hole) =>
            {
                self.tightened_mask |= 1u64 << self.target_hole;
            }
            _ => {}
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
    }
}

fn measured_state(s: &RobotState) -> JointState {
    JointState {
        q: s.q.into(),
        q_dot: s.q_dot.into(),
        q_ddot: Default::default(),
    }
}

fn screw_position(screws: Option<&ScrewTable>, hole: i32) -> Option<Vector3<f64>> {
    let t = screws?;
    let row = t.holes[..t.hole_count as usize]
        .iter()
        .find(|h| h.id as i32 == hole)?;
    Some(Vector3::from(row.base_position))
}

fn mode_of(task: TaskCommand) -> Mode {
    match task {
        TaskCommand::Halt => Mode::Halt,
        TaskCommand::HandApproach { .. } => Mode::HandApproach,
        TaskCommand::ScrewApproach { .. } => Mode::ScrewApproach,
        TaskCommand::Tighten => Mode::CollaborativeTightening,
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

    struct World {
        state: RobotState,
        mode: SupervisorMode,
        screws: ScrewTable,
        rejected: u64,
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
            rejected: 0,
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
            rejected_samples: w.rejected,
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
                w.rejected += 1;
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
        assert_eq!(c.last_refusal, Some(RearmRefusal::Moving));
        run(&mut c, &mut w, 3000);
        // At rest now. A request that names another latch (an old or a recorded one): refused.
        w.rearm.fill(HaltReason::AwaitingRearm);
        w.rearms += 1;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!(
            (st.halt_latched, c.last_refusal),
            (1, Some(RearmRefusal::OtherLatch))
        );
        // One past its age budget: refused.
        w.rearm.fill(HaltReason::KinectStale);
        w.rearms += 1;
        let old = CellInputs {
            rearm: Input::Stale(&w.rearm),
            ..inputs(&w)
        };
        let (_, st) = tick(&mut c, &old);
        assert_eq!(
            (st.halt_latched, c.last_refusal),
            (1, Some(RearmRefusal::Old))
        );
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
    fn sa_without_its_hole_in_the_table_halts_without_a_fault() {
        let (mut c, mut w) = armed();
        w.mode.mode = Mode::ScrewApproach as u32;
        w.mode.target_hole = 4;
        let (_, st) = tick(&mut c, &inputs(&w));
        assert_eq!((st.mode, st.halt_latched), (Mode::Halt as u32, 0));
    }
}
