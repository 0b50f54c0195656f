//! The robot stand-in: a position-controlled LWR IV behind FRI (DESIGN section 5, "Robot").
//!
//! Each 1 kHz tick takes the newest valid robot/command `(q, q_dot, q_ddot)` and moves the
//! measured joint state towards the commanded `q` as far as the joint position, velocity and
//! acceleration limits of [`JointLimits::lwr4`] physically allow. A command the robot can follow
//! within its limits is followed exactly (the measured `q` of the next tick equals the commanded
//! one); anything else is clamped, flagged ([`robot_status::LIMIT_VIOLATION`]) and counted.
//!
//! **Watchdog** (DESIGN section 2.4, like FRI and libfranka): when the newest command is older
//! than the robot/command staleness budget, the arm brakes by itself to standstill and raises
//! [`robot_status::LINK_LOST`] and [`robot_status::SELF_STOPPED`]. Braking is *acceleration
//! limited* (not jerk limited) and time-synchronised: every joint decelerates in proportion, so
//! all stop together after `max_i |q_dot_i| / a_max_i` and the arm stays on its joint-space path.
//! It follows commands again only when one starts near the measured state (see
//! [`RobotSimParams::resume_tolerance`]); a command that would jump is flagged and the arm holds.

use shared_types::robot::{JointLimits, JointVector, JOINTS};
use shared_types::samples::{robot_status, RobotCommand, RobotState};

/// One joint command as the robot side sees it (from robot/command).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointCommand {
    /// Sequence number of the command sample.
    pub sequence: u64,
    /// When it was published [ns, CLOCK_MONOTONIC]; the watchdog judges its age on this.
    pub publish_time_ns: u64,
    /// The deadline of the controller tick it was computed for [ns]: how much motion it
    /// covers since the last one applied comes from this (a command sample can carry several ticks of motion when
    /// the controller's publishing thread sent only the newest of them).
    pub source_time_ns: u64,
    /// Commanded positions [rad].
    pub q: JointVector,
    /// Commanded velocities [rad/s].
    pub q_dot: JointVector,
    /// Commanded accelerations [rad/s^2].
    pub q_ddot: JointVector,
}

impl From<&RobotCommand> for JointCommand {
    fn from(c: &RobotCommand) -> Self {
        JointCommand {
            sequence: c.header.sequence,
            publish_time_ns: c.header.publish_time_ns,
            source_time_ns: c.header.source_time_ns,
            q: JointVector::from(c.q),
            q_dot: JointVector::from(c.q_dot),
            q_ddot: JointVector::from(c.q_ddot),
        }
    }
}

/// Which limit a command broke.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LimitKind {
    /// The commanded position lies outside the joint range.
    Position,
    /// The commanded velocity, or the velocity needed to reach the commanded position in one
    /// tick, exceeds the velocity limit.
    Velocity,
    /// The commanded acceleration exceeds the acceleration limit.
    Acceleration,
    /// After a link loss (or at start) the command starts too far from the measured state.
    Jump,
}

/// A command that broke a limit: which joint, what it asked and what the limit is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitViolation {
    /// Joint index, 0-based.
    pub joint: usize,
    /// The limit broken.
    pub kind: LimitKind,
    /// The offending value [rad, rad/s or rad/s^2].
    pub value: f64,
    /// The limit it broke (the bound nearest to the value) [same unit].
    pub limit: f64,
}

/// Settings of the stand-in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotSimParams {
    /// The arm's limits.
    pub limits: JointLimits,
    /// Tick period [s] (FRI: 1 ms).
    pub period_s: f64,
    /// Watchdog: a command older than this is stale [ns] (robot/command's staleness budget).
    pub watchdog_ns: u64,
}

impl RobotSimParams {
    /// The LWR IV at 1 kHz with the given watchdog budget [ns].
    pub fn lwr4(watchdog_ns: u64) -> Self {
        RobotSimParams {
            limits: JointLimits::lwr4(),
            period_s: 1e-3,
            watchdog_ns,
        }
    }

    /// How far a resuming command may start from the measured state, per joint:
    /// `(position [rad], velocity [rad/s])`. A command counts as near when the arm can reach it
    /// within one tick without breaking a limit: at most `v_max dt` away in position and
    /// `a_max dt` in velocity.
    pub fn resume_tolerance(&self, joint: usize) -> (f64, f64) {
        let l = &self.limits;
        (
            l.v_max[joint] * self.period_s,
            l.a_max[joint] * self.period_s,
        )
    }

    /// Slack on the velocity a command implies, `(q_cmd - q) / dt`, before it counts as a
    /// violation: one tick of full acceleration, the gap between a tick's mean velocity and the
    /// instantaneous velocity at its end [rad/s].
    pub fn implied_velocity_slack(&self, joint: usize) -> f64 {
        self.limits.a_max[joint] * self.period_s
    }
}

/// Whose authority the arm moves under.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Authority {
    /// No command accepted yet: holding the start pose.
    AwaitingFirstCommand,
    /// Following the commands.
    Following,
    /// Commands went stale: braking or standing still by itself.
    LinkLost,
    /// A resuming command started too far from the measured state: holding.
    RejectedJump,
}

/// What happened in one tick, for the process to log (nothing here formats or logs).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RobotEvents {
    /// A new command broke a limit (the first offending joint).
    pub violation: Option<LimitViolation>,
    /// The watchdog fired this tick.
    pub link_lost: bool,
    /// Commands were accepted again this tick (after a link loss, a rejected jump or at start).
    pub resumed: bool,
    /// The arm reached standstill on its own this tick.
    pub stopped: bool,
}

/// Relative tolerance of the limit checks: floating-point rounding of a value on its limit.
const ROUNDING: f64 = 1e-9;

/// The simulated arm: measured state, watchdog and limit enforcement.
#[derive(Debug, Clone)]
pub struct RobotSim {
    params: RobotSimParams,
    q: JointVector,
    q_dot: JointVector,
    authority: Authority,
    violation_latched: bool,
    fault_events: u32,
    last_sequence: Option<u64>,
    applied_sequence: Option<u64>,
    /// The source time of the last command applied.
    applied_source_ns: Option<u64>,
    /// The position of the last command applied and followed (None after a clamped command,
    /// a stop or a resume): a command's implied velocity is judged from it.
    applied_q: Option<JointVector>,
    /// Ticks the current command has already been applied (it is extrapolated when repeated).
    repeats: u32,
}

impl RobotSim {
    /// The arm at rest at `start_q` [rad] (the scenario's `robot.start_q`).
    pub fn new(params: RobotSimParams, start_q: &JointVector) -> Self {
        RobotSim {
            params,
            q: *start_q,
            q_dot: JointVector::zeros(),
            authority: Authority::AwaitingFirstCommand,
            violation_latched: false,
            fault_events: 0,
            last_sequence: None,
            applied_sequence: None,
            applied_source_ns: None,
            applied_q: None,
            repeats: 0,
        }
    }

    /// Measured positions [rad].
    pub fn q(&self) -> &JointVector {
        &self.q
    }

    /// Measured velocities [rad/s].
    pub fn q_dot(&self) -> &JointVector {
        &self.q_dot
    }

    /// Under whose authority the arm moves.
    pub fn authority(&self) -> Authority {
        self.authority
    }

    /// Limit-violation fault events since start.
    pub fn fault_events(&self) -> u32 {
        self.fault_events
    }

    /// [`robot_status`] bits of the current state.
    pub fn status(&self) -> u32 {
        let mut bits = 0;
        if self.violation_latched {
            bits |= robot_status::LIMIT_VIOLATION;
        }
        match self.authority {
            Authority::Following => {}
            Authority::AwaitingFirstCommand | Authority::RejectedJump => {
                bits |= robot_status::SELF_STOPPED
            }
            Authority::LinkLost => bits |= robot_status::LINK_LOST | robot_status::SELF_STOPPED,
        }
        bits
    }

    /// Writes the measured state into a robot/state sample (everything but the header).
    pub fn fill_state(&self, s: &mut RobotState) {
        s.q = self.q.into();
        s.q_dot = self.q_dot.into();
        s.status = self.status();
        s.fault_events = self.fault_events;
        s.last_command_sequence = self.applied_sequence.unwrap_or(u64::MAX);
    }

    /// One tick at `now_ns`, given the newest valid command (however old), if any.
    pub fn tick(&mut self, now_ns: u64, command: Option<&JointCommand>) -> RobotEvents {
        let mut events = RobotEvents::default();
        let fresh =
            command.filter(|c| now_ns.saturating_sub(c.publish_time_ns) <= self.params.watchdog_ns);
        let Some(c) = fresh else {
            if self.authority == Authority::Following {
                self.authority = Authority::LinkLost;
                events.link_lost = true;
            }
            events.stopped = self.brake();
            return events;
        };
        let new = self.last_sequence != Some(c.sequence);
        self.last_sequence = Some(c.sequence);
        if self.authority != Authority::Following {
            if !new {
                // The same command again: no new evidence that the controller is back.
                events.stopped = self.brake();
                return events;
            }
            if let Some(jump) = self.jump(c) {
                self.authority = Authority::RejectedJump;
                self.flag(jump, &mut events);
                events.stopped = self.brake();
                return events;
            }
            self.authority = Authority::Following;
            events.resumed = true;
            // A resumed link starts afresh: its first command is judged from where the arm is.
            (self.applied_q, self.applied_source_ns) = (None, None);
        }
        let mut clamped = false;
        if new {
            self.repeats = 0;
            match self.violation(c) {
                Some(v) => {
                    self.flag(v, &mut events);
                    clamped = true;
                }
                None => self.violation_latched = false,
            }
        } else {
            self.repeats = self.repeats.saturating_add(1);
        }
        self.follow(c);
        self.applied_sequence = Some(c.sequence);
        self.applied_source_ns = Some(c.source_time_ns);
        // A command the arm could not follow is no reference for the next one: judge that
        // from where the arm is.
        self.applied_q = (!clamped)
            .then_some(c.q)
            .or(self.applied_q.filter(|_| !new));
        events
    }

    fn flag(&mut self, v: LimitViolation, events: &mut RobotEvents) {
        if !self.violation_latched {
            events.violation = Some(v);
        }
        self.violation_latched = true;
        self.fault_events = self.fault_events.saturating_add(1);
    }

    /// The first joint whose command starts too far from the measured state: the position gap
    /// [rad] or, if only the velocity is off, the velocity gap [rad/s], against its tolerance.
    fn jump(&self, c: &JointCommand) -> Option<LimitViolation> {
        (0..JOINTS).find_map(|i| {
            let (dq, dv) = self.params.resume_tolerance(i);
            let eq = (c.q[i] - self.q[i]).abs();
            let ev = (c.q_dot[i] - self.q_dot[i]).abs();
            let (value, limit) = match (eq > dq, ev > dv) {
                (true, _) => (eq, dq),
                (false, true) => (ev, dv),
                (false, false) => return None,
            };
            Some(LimitViolation {
                joint: i,
                kind: LimitKind::Jump,
                value,
                limit,
            })
        })
    }

    /// The first limit the command breaks, position first.
    pub fn violation(&self, c: &JointCommand) -> Option<LimitViolation> {
        let l = &self.params.limits;
        // On real time the two 1 kHz loops are asynchronous: a command may come two controller
        // periods after the last one applied, and then covers two periods of motion. Its
        // source time (the controller's tick) says how many: the sample sequence does not, as
        // the controller publishes only the newest of the ticks its publishing thread missed.
        // At most the watchdog's worth: an older gap is a lost link.
        let period_ns = self.params.period_s * 1e9;
        let most = (self.params.watchdog_ns as f64 / period_ns).max(1.0);
        let periods = match self.applied_source_ns {
            Some(applied) if c.source_time_ns > applied => ((c.source_time_ns - applied) as f64
                / period_ns)
                .round()
                .clamp(1.0, most),
            _ => 1.0,
        };
        let dt = self.params.period_s * periods;
        // From the last command, not from the measured state: catch-up ticks and the bridging
        // of a late command move the measured state in ways the controller never asked for,
        // and a command is judged by what it asks.
        let from = self.applied_q.unwrap_or(self.q);
        (0..JOINTS).find_map(|i| {
            let implied = (c.q[i] - from[i]) / dt;
            let v_slack = self.params.implied_velocity_slack(i);
            let checks = [
                (LimitKind::Position, c.q[i], l.q_min[i], l.q_max[i]),
                (LimitKind::Velocity, c.q_dot[i], -l.v_max[i], l.v_max[i]),
                (
                    LimitKind::Velocity,
                    implied,
                    -l.v_max[i] - v_slack,
                    l.v_max[i] + v_slack,
                ),
                (
                    LimitKind::Acceleration,
                    c.q_ddot[i],
                    -l.a_max[i],
                    l.a_max[i],
                ),
            ];
            checks.into_iter().find_map(|(kind, value, min, max)| {
                let limit = if value < min { min } else { max };
                // Rounding, not slack: the controller's OTG lands exactly on a limit.
                let tol = ROUNDING * limit.abs();
                (value < min - tol || value > max + tol).then_some(LimitViolation {
                    joint: i,
                    kind,
                    value,
                    limit,
                })
            })
        })
    }

    /// Moves towards the command within the limits: exact when feasible, else the fastest
    /// motion that can still brake onto the commanded position (per joint). A command that is
    /// still fresh but not new (the controller missed a tick) is extrapolated at its commanded
    /// velocity, as an FRI interpolator bridges a lost packet; the watchdog ends that.
    fn follow(&mut self, c: &JointCommand) {
        let l = self.params.limits;
        let dt = self.params.period_s;
        let ahead = self.repeats as f64 * dt;
        for i in 0..JOINTS {
            let target = (c.q[i] + c.q_dot[i] * ahead).clamp(l.q_min[i], l.q_max[i]);
            let v_cmd = c.q_dot[i].clamp(-l.v_max[i], l.v_max[i]);
            // Error beyond what the commanded velocity covers this tick.
            let r = target - (self.q[i] + v_cmd * dt);
            let correction = (2.0 * l.a_max[i] * r.abs()).sqrt().min(r.abs() / dt);
            // Never faster than the arm can still brake to a stop before its range ends.
            let v_up = (2.0 * l.a_max[i] * (l.q_max[i] - self.q[i]).max(0.0)).sqrt();
            let v_down = (2.0 * l.a_max[i] * (self.q[i] - l.q_min[i]).max(0.0)).sqrt();
            let v_ref = (v_cmd + r.signum() * correction).clamp(-v_down, v_up);
            let a = ((v_ref - self.q_dot[i]) / dt).clamp(-l.a_max[i], l.a_max[i]);
            let v = (self.q_dot[i] + a * dt).clamp(-l.v_max[i], l.v_max[i]);
            self.advance(i, v);
        }
    }

    /// One tick of the synchronised, acceleration-limited stop; true when it reached
    /// standstill this tick.
    fn brake(&mut self) -> bool {
        if self.q_dot.iter().all(|v| *v == 0.0) {
            return false;
        }
        let l = self.params.limits;
        let dt = self.params.period_s;
        let stop_time = (0..JOINTS)
            .map(|i| self.q_dot[i].abs() / l.a_max[i])
            .fold(0.0, f64::max);
        let keep = if stop_time <= dt {
            0.0
        } else {
            1.0 - dt / stop_time
        };
        for i in 0..JOINTS {
            let v = self.q_dot[i] * keep;
            self.advance(i, v);
        }
        keep == 0.0
    }

    /// Integrates joint `i` at velocity `v` for one tick; the joint stops hard at its range.
    fn advance(&mut self, i: usize, v: f64) {
        let l = &self.params.limits;
        let q = self.q[i] + v * self.params.period_s;
        if q < l.q_min[i] || q > l.q_max[i] {
            self.q[i] = q.clamp(l.q_min[i], l.q_max[i]);
            self.q_dot[i] = 0.0;
        } else {
            self.q[i] = q;
            self.q_dot[i] = v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BUDGET_NS: u64 = 40_000_000;
    const TICK_NS: u64 = 1_000_000;

    fn start() -> JointVector {
        JointVector::from([0.1, 0.5, -0.2, -1.2, 0.3, 0.8, -0.4])
    }

    fn command(seq: u64, now_ns: u64, q: JointVector, q_dot: JointVector) -> JointCommand {
        JointCommand {
            sequence: seq,
            publish_time_ns: now_ns,
            source_time_ns: now_ns,
            q,
            q_dot,
            q_ddot: JointVector::zeros(),
        }
    }

    /// A constant-velocity ramp from `q0`: the robot must follow it exactly.
    fn ramp(robot: &mut RobotSim, q0: JointVector, v: JointVector, ticks: u64) -> u64 {
        let dt = 1e-3;
        for k in 1..=ticks {
            let c = command(k, k * TICK_NS, q0 + v * (k as f64 * dt), v);
            let ev = robot.tick(k * TICK_NS, Some(&c));
            assert_eq!(ev.violation, None, "tick {k}");
            assert!((robot.q() - c.q).amax() < 1e-12, "tick {k}");
        }
        ticks
    }

    #[test]
    fn a_feasible_command_stream_is_followed_exactly() {
        let l = JointLimits::lwr4();
        let mut robot = RobotSim::new(RobotSimParams::lwr4(BUDGET_NS), &start());
        // Every joint accelerates at 90 % of its limit to half its velocity limit, then
        // cruises; each tick is followed exactly.
        let (_, q, v) = accelerate(&mut robot, 0.5, 600);
        assert!((robot.q() - q).amax() < 1e-12);
        assert!((robot.q_dot() - v).amax() < 1e-12);
        assert_eq!(robot.status(), 0);
        assert!(
            (v - l.v_max * 0.5).amax() < 1e-12,
            "reached the cruise velocity"
        );
        assert_eq!(robot.fault_events(), 0);
    }

    #[test]
    fn a_missed_command_is_bridged_at_the_commanded_velocity() {
        let mut robot = RobotSim::new(RobotSimParams::lwr4(BUDGET_NS), &start());
        let v = JointVector::repeat(0.002);
        let ticks = ramp(&mut robot, start(), v, 10);
        let last = command(ticks, ticks * TICK_NS, *robot.q(), v);
        for extra in 1..=5u64 {
            let ev = robot.tick((ticks + extra) * TICK_NS, Some(&last));
            assert_eq!(ev, RobotEvents::default());
            let expected = last.q + v * (extra as f64 * 1e-3);
            assert!((robot.q() - expected).amax() < 1e-12);
        }
    }

    /// Accelerates every joint at 90 % of its limit to `fraction` of its velocity limit;
    /// returns the last tick, position and velocity.
    fn accelerate(
        robot: &mut RobotSim,
        fraction: f64,
        ticks: u64,
    ) -> (u64, JointVector, JointVector) {
        let l = JointLimits::lwr4();
        let dt = 1e-3;
        let (mut q, mut v) = (start(), JointVector::zeros());
        for k in 1..=ticks {
            let a = JointVector::from_fn(|i, _| {
                let step = 0.9 * l.a_max[i] * dt;
                (fraction * l.v_max[i] - v[i]).clamp(-step, step) / dt
            });
            v += a * dt;
            q += v * dt;
            let mut c = command(k, k * TICK_NS, q, v);
            c.q_ddot = a;
            let ev = robot.tick(k * TICK_NS, Some(&c));
            assert_eq!(ev.violation, None, "tick {k}");
            assert!((robot.q() - q).amax() < 1e-12, "tick {k}: followed exactly");
            assert!((robot.q_dot() - v).amax() < 1e-12, "tick {k}");
            assert_eq!(robot.status(), 0, "tick {k}");
        }
        (ticks, q, v)
    }

    #[test]
    fn a_command_carrying_two_ticks_of_motion_is_judged_over_both() {
        let mut robot = RobotSim::new(RobotSimParams::lwr4(BUDGET_NS), &start());
        let (k, q, v) = accelerate(&mut robot, 0.6, 600);
        // The next sample (sequence + 1) is the controller's tick after next: two periods of
        // motion at 60 % of v_max, within the limit over the two periods its source time says.
        let mut c = command(k + 1, (k + 2) * TICK_NS, q + v * 2e-3, v);
        let ev = robot.tick((k + 2) * TICK_NS, Some(&c));
        assert_eq!(ev.violation, None, "two ticks of motion over two periods");
        // Two more ticks of motion claimed as one period's worth: 120 % of v_max.
        c.sequence += 1;
        c.source_time_ns += TICK_NS;
        c.q += v * 2e-3;
        let ev = robot.tick((k + 3) * TICK_NS, Some(&c));
        assert_eq!(ev.violation.map(|x| x.kind), Some(LimitKind::Velocity));
    }

    #[test]
    fn a_command_after_a_bridged_gap_is_judged_from_the_last_command() {
        let mut robot = RobotSim::new(RobotSimParams::lwr4(BUDGET_NS), &start());
        let (k, q, v) = accelerate(&mut robot, 0.5, 600);
        // The controller is late: four ticks bridge its last command at its velocity, so the
        // arm runs four periods ahead of it.
        let last = command(k, k * TICK_NS, q, v);
        for extra in 1..=4 {
            robot.tick((k + extra) * TICK_NS, Some(&last));
        }
        // Its next command is one period on from the last: no violation, although the arm
        // measured is now ahead of it.
        let next = command(k + 1, (k + 1) * TICK_NS, q + v * 1e-3, v);
        let ev = robot.tick((k + 5) * TICK_NS, Some(&next));
        assert_eq!(ev.violation, None);
    }

    #[test]
    fn a_velocity_breach_is_clamped_flagged_and_counted() {
        let l = JointLimits::lwr4();
        let mut robot = RobotSim::new(RobotSimParams::lwr4(BUDGET_NS), &start());
        robot.tick(
            TICK_NS,
            Some(&command(0, TICK_NS, start(), JointVector::zeros())),
        );
        // Joint 2 asked to move at twice its limit.
        let mut v = JointVector::zeros();
        v[2] = 2.0 * l.v_max[2];
        let mut first = None;
        for k in 2..600u64 {
            let q = start() + v * ((k - 1) as f64 * 1e-3);
            let ev = robot.tick(k * TICK_NS, Some(&command(k, k * TICK_NS, q, v)));
            first = first.or(ev.violation);
            assert!(robot.q_dot()[2].abs() <= l.v_max[2] + 1e-12);
            assert!(robot.status() & robot_status::LIMIT_VIOLATION != 0);
        }
        let v0 = first.expect("flagged");
        assert_eq!((v0.joint, v0.kind), (2, LimitKind::Velocity));
        assert_eq!(v0.limit, l.v_max[2]);
        assert_eq!(robot.fault_events(), 598, "one event per offending command");
        // The arm reached the velocity limit (it did move, at most as fast as allowed).
        assert!(
            (robot.q_dot()[2] - l.v_max[2]).abs() < 1e-9,
            "{}",
            robot.q_dot()[2]
        );
        // A good command clears the bit but not the count.
        let q = *robot.q();
        robot.tick(
            700 * TICK_NS,
            Some(&command(700, 700 * TICK_NS, q, *robot.q_dot())),
        );
        assert_eq!(robot.status() & robot_status::LIMIT_VIOLATION, 0);
        assert_eq!(robot.fault_events(), 598);
    }

    #[test]
    fn position_and_acceleration_breaches_are_clamped() {
        let l = JointLimits::lwr4();
        let mut q0 = start();
        q0[1] = l.q_max[1] - 1e-4;
        let mut robot = RobotSim::new(RobotSimParams::lwr4(BUDGET_NS), &q0);
        robot.tick(
            TICK_NS,
            Some(&command(0, TICK_NS, q0, JointVector::zeros())),
        );
        let mut beyond = q0;
        beyond[1] = l.q_max[1] + 1e-3;
        let ev = robot.tick(
            2 * TICK_NS,
            Some(&command(1, 2 * TICK_NS, beyond, JointVector::zeros())),
        );
        let v = ev.violation.unwrap();
        assert_eq!(
            (v.joint, v.kind, v.limit),
            (1, LimitKind::Position, l.q_max[1])
        );
        for k in 3..200u64 {
            robot.tick(
                k * TICK_NS,
                Some(&command(k, k * TICK_NS, beyond, JointVector::zeros())),
            );
            assert!(robot.q()[1] <= l.q_max[1]);
        }
        let mut c = command(300, 300 * TICK_NS, *robot.q(), JointVector::zeros());
        c.q_ddot[4] = -1.5 * l.a_max[4];
        let mut fresh = RobotSim::new(RobotSimParams::lwr4(BUDGET_NS), robot.q());
        fresh.tick(
            299 * TICK_NS,
            Some(&command(
                299,
                299 * TICK_NS,
                *robot.q(),
                JointVector::zeros(),
            )),
        );
        let v = fresh.tick(300 * TICK_NS, Some(&c)).violation.unwrap();
        assert_eq!(
            (v.joint, v.kind, v.limit),
            (4, LimitKind::Acceleration, -l.a_max[4])
        );
    }

    #[test]
    fn the_watchdog_stops_the_arm_within_v_over_a() {
        let params = RobotSimParams::lwr4(BUDGET_NS);
        let l = params.limits;
        let mut robot = RobotSim::new(params, &start());
        let v = JointVector::from([0.6, -0.5, 0.4, 0.3, -0.8, 0.7, 0.9]);
        // Accelerate within limits to v, then cruise (a feasible stream).
        let dt = 1e-3;
        let (mut q, mut vel) = (start(), JointVector::zeros());
        let mut k = 0u64;
        while (vel - v).amax() > 1e-12 {
            k += 1;
            vel = JointVector::from_fn(|i, _| {
                let step = l.a_max[i] * 0.5 * dt;
                vel[i] + (v[i] - vel[i]).clamp(-step, step)
            });
            q += vel * dt;
            assert_eq!(
                robot
                    .tick(k * TICK_NS, Some(&command(k, k * TICK_NS, q, vel)))
                    .violation,
                None
            );
        }
        let last = command(k, k * TICK_NS, q, vel);
        let cruise = *robot.q_dot();
        assert!((cruise - v).amax() < 1e-9);
        // The controller dies: the newest command stays what it was.
        let stop_bound = (0..JOINTS)
            .map(|i| v[i].abs() / l.a_max[i])
            .fold(0.0, f64::max);
        let mut lost_at = None;
        let mut stopped_at = None;
        for t in (k + 1)..(k + 2000) {
            let ev = robot.tick(t * TICK_NS, Some(&last));
            if ev.link_lost {
                lost_at = Some(t);
            }
            if ev.stopped {
                stopped_at = Some(t);
            }
            if lost_at.is_some() {
                assert!(robot.status() & robot_status::LINK_LOST != 0);
                assert!(robot.status() & robot_status::SELF_STOPPED != 0);
            }
        }
        let lost = lost_at.expect("watchdog fired");
        assert_eq!(
            lost - k,
            BUDGET_NS / TICK_NS + 1,
            "fires on the first tick past the budget"
        );
        let stopped = stopped_at.expect("standstill reached");
        let braking_s = (stopped - lost) as f64 * dt;
        assert!(
            braking_s <= stop_bound + 2.0 * dt,
            "{braking_s} > {stop_bound}"
        );
        assert!(robot.q_dot().iter().all(|v| *v == 0.0));
        // It held still since, and braking respected the acceleration limit (checked below).
        let _ = cruise;
    }

    #[test]
    fn braking_respects_the_acceleration_limit() {
        let params = RobotSimParams::lwr4(BUDGET_NS);
        let l = params.limits;
        let mut robot = RobotSim::new(params, &start());
        robot.q_dot = JointVector::from([1.0, -1.5, 0.4, 2.0, -0.3, 0.2, 3.0]);
        robot.authority = Authority::Following;
        let mut prev = robot.q_dot;
        for t in 1..2000u64 {
            robot.tick(t * TICK_NS, None);
            let a = (robot.q_dot - prev) / 1e-3;
            for i in 0..JOINTS {
                assert!(
                    a[i].abs() <= l.a_max[i] * (1.0 + 1e-9),
                    "joint {i}: {}",
                    a[i]
                );
                // Synchronised: no joint reverses.
                assert!(robot.q_dot[i] * prev[i] >= 0.0);
            }
            prev = robot.q_dot;
        }
        assert_eq!(robot.q_dot, JointVector::zeros());
    }

    #[test]
    fn it_resumes_only_from_near_the_measured_state() {
        let mut robot = RobotSim::new(RobotSimParams::lwr4(BUDGET_NS), &start());
        let v = JointVector::repeat(0.001);
        ramp(&mut robot, start(), v, 10);
        // Link lost: no command for longer than the budget.
        let now = 100 * TICK_NS;
        robot.tick(now, None);
        assert_eq!(robot.authority(), Authority::LinkLost);
        for t in 101..200 {
            robot.tick(t * TICK_NS, None);
        }
        let held = *robot.q();
        // A command 0.1 rad away is a jump: flagged, held.
        let far = held + JointVector::repeat(0.1);
        let ev = robot.tick(
            200 * TICK_NS,
            Some(&command(50, 200 * TICK_NS, far, JointVector::zeros())),
        );
        assert_eq!(ev.violation.map(|v| v.kind), Some(LimitKind::Jump));
        assert_eq!(robot.authority(), Authority::RejectedJump);
        assert_eq!(robot.fault_events(), 1);
        for t in 201..260 {
            let c = command(t, t * TICK_NS, far, JointVector::zeros());
            robot.tick(t * TICK_NS, Some(&c));
            assert_eq!(*robot.q(), held, "holds while the commands jump");
        }
        assert!(robot.status() & robot_status::SELF_STOPPED != 0);
        assert_eq!(
            robot.fill_last_sequence(),
            10,
            "the last applied command stays reported"
        );
        // A command at the measured state resumes.
        let ev = robot.tick(
            300 * TICK_NS,
            Some(&command(300, 300 * TICK_NS, held, JointVector::zeros())),
        );
        assert!(ev.resumed);
        assert_eq!(
            robot.status() & (robot_status::LINK_LOST | robot_status::SELF_STOPPED),
            0
        );
        assert_eq!(robot.fill_last_sequence(), 300);
    }

    #[test]
    fn before_the_first_command_it_holds_the_start_pose() {
        let mut robot = RobotSim::new(RobotSimParams::lwr4(BUDGET_NS), &start());
        for t in 1..100 {
            robot.tick(t * TICK_NS, None);
        }
        assert_eq!(*robot.q(), start());
        assert_eq!(robot.status(), robot_status::SELF_STOPPED);
        assert_eq!(robot.fill_last_sequence(), u64::MAX);
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]

        /// Whatever it is commanded (jumps, overspeed, out of range, gaps), the measured
        /// state never leaves the position range, the velocity limits or the acceleration
        /// limits (braking included).
        #[test]
        fn the_measured_state_always_respects_the_limits(
            steps in proptest::collection::vec(
                (proptest::array::uniform7(-3.0..3.0f64), proptest::array::uniform7(-5.0..5.0f64), 0u8..4),
                1..40,
            )
        ) {
            let params = RobotSimParams::lwr4(BUDGET_NS);
            let l = params.limits;
            let mut robot = RobotSim::new(params, &start());
            robot.authority = Authority::Following;
            let (mut now, mut seq) = (0u64, 0u64);
            let mut prev = *robot.q_dot();
            for (q, v, hold) in steps {
                seq += 1;
                let c = command(seq, now, JointVector::from(q), JointVector::from(v));
                // Each command is applied for a while, sometimes past the watchdog budget.
                for _ in 0..(u64::from(hold) * 20 + 1) {
                    now += TICK_NS;
                    robot.tick(now, Some(&c));
                    let a = (robot.q_dot() - prev) / params.period_s;
                    for i in 0..JOINTS {
                        proptest::prop_assert!(robot.q()[i] >= l.q_min[i] && robot.q()[i] <= l.q_max[i]);
                        proptest::prop_assert!(robot.q_dot()[i].abs() <= l.v_max[i] * (1.0 + 1e-12));
                        // A hard stop at the position range is the one exception.
                        let at_range = robot.q()[i] == l.q_min[i] || robot.q()[i] == l.q_max[i];
                        proptest::prop_assert!(at_range || a[i].abs() <= l.a_max[i] * (1.0 + 1e-9),
                            "joint {} a = {}", i, a[i]);
                    }
                    prev = *robot.q_dot();
                }
            }
        }
    }

    impl RobotSim {
        fn fill_last_sequence(&self) -> u64 {
            let mut s = bytemuck_zeroed_state();
            self.fill_state(&mut s);
            s.last_command_sequence
        }
    }

    fn bytemuck_zeroed_state() -> RobotState {
        RobotState {
            header: Default::default(),
            q: [0.0; 7],
            q_dot: [0.0; 7],
            status: 0,
            fault_events: 0,
            last_command_sequence: 0,
        }
    }
}
