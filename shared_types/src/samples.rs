//! The fixed-layout payloads of every stream (DESIGN section 1).
//!
//! Each payload is `#[repr(C)]`, bytemuck [`Pod`](bytemuck::Pod) (so it has no hidden padding)
//! and iceoryx2 `ZeroCopySend`. Its `#[type_name]` ends in a layout version: a process built
//! against another layout gets `IncompatibleTypes` instead of misreading bytes. Bump the version
//! whenever a field changes.
//!
//! All times are CLOCK_MONOTONIC nanoseconds, all lengths metres, all angles radians.

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

/// Number of LWR IV joints.
pub const JOINTS: usize = 7;
/// Camera image width [px].
pub const IMAGE_WIDTH: usize = 1024;
/// Camera image height [px].
pub const IMAGE_HEIGHT: usize = 768;

/// The image point lies in the image (its border included) [px].
pub fn in_image(p: &nalgebra::Vector2<f64>) -> bool {
    p.x >= 0.0 && p.y >= 0.0 && p.x <= IMAGE_WIDTH as f64 && p.y <= IMAGE_HEIGHT as f64
}

/// Bytes of one mono8 camera frame.
pub const IMAGE_BYTES: usize = IMAGE_WIDTH * IMAGE_HEIGHT;
/// Joints of a Kinect (OpenNI/NiTE) skeleton.
pub const SKELETON_JOINTS: usize = 15;
/// Capacity of the hole tables (vision and truth).
pub const MAX_HOLES: usize = 32;

/// The header every sample starts with.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Pod, Zeroable, ZeroCopySend)]
#[type_name("robotcell.SampleHeader.v2")]
pub struct SampleHeader {
    /// Per-publisher sequence number, starting at 0 and moving forward by one per sample.
    pub sequence: u64,
    /// When the data was captured or computed [ns, CLOCK_MONOTONIC].
    pub source_time_ns: u64,
    /// When the sample was handed to iceoryx2 [ns, CLOCK_MONOTONIC].
    pub publish_time_ns: u64,
    /// [`header_flags`] bits: where the data came from.
    pub flags: u32,
    /// Zero.
    pub reserved: u32,
}

/// Bits of [`SampleHeader::flags`].
pub mod header_flags {
    /// Published by `cell replay`, or computed from a sample that was: recorded data, not
    /// the cell's own. The controller refuses it on every critical stream unless its config
    /// says the cell was started for replay (`controller.accept_replayed_input`).
    pub const REPLAYED: u32 = 1 << 0;
    /// Every bit defined so far.
    pub const ALL: u32 = REPLAYED;
}

/// A payload that travels on a stream: it starts with a [`SampleHeader`] and can check itself.
/// Validation (finiteness, ranges, enums) comes from [`crate::validate::Validate`].
pub trait Payload: Pod + ZeroCopySend + crate::validate::Validate + core::fmt::Debug {
    /// The common header.
    fn header(&self) -> &SampleHeader;
    /// The common header, for the publisher to stamp.
    fn header_mut(&mut self) -> &mut SampleHeader;
}

/// A `#[repr(u32)]` enum carried on the wire, with `ALL` (every value, in declaration order)
/// and `from_wire` written once: each variant names its wire value.
macro_rules! wire_enum {
    (
        $(#[$meta:meta])*
        pub enum $name:ident {
            $( $(#[$variant_meta:meta])* $variant:ident = $value:literal, )+
        }
    ) => {
        $(#[$meta])*
        #[repr(u32)]
        pub enum $name {
            $( $(#[$variant_meta])* $variant = $value, )+
        }

        impl $name {
            /// Every value, in declaration order.
            pub const ALL: [$name; [$(stringify!($variant)),+].len()] = [$($name::$variant),+];

            /// Decodes a wire value.
            pub fn from_wire(value: u32) -> Option<$name> {
                $name::ALL.into_iter().find(|v| *v as u32 == value)
            }
        }
    };
}

macro_rules! impl_payload {
    ($t:ty) => {
        impl Payload for $t {
            fn header(&self) -> &SampleHeader {
                &self.header
            }
            fn header_mut(&mut self) -> &mut SampleHeader {
                &mut self.header
            }
        }
    };
}

/// Bits of [`RobotState::status`].
pub mod robot_status {
    /// The robot side saw no fresh command within its watchdog budget and stopped by itself.
    pub const LINK_LOST: u32 = 1 << 0;
    /// A command broke a joint, velocity or acceleration limit; the robot side clamped it.
    pub const LIMIT_VIOLATION: u32 = 1 << 1;
    /// The robot side is stopping or standing still on its own.
    pub const SELF_STOPPED: u32 = 1 << 2;
    /// Every bit defined so far.
    pub const ALL: u32 = LINK_LOST | LIMIT_VIOLATION | SELF_STOPPED;
}

/// robot/state: the measured joint state, published by world_sim or a robot driver at 1 kHz.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("robotcell.RobotState.v2")]
pub struct RobotState {
    /// Common header; source time is the measurement instant.
    pub header: SampleHeader,
    /// Measured joint positions [rad].
    pub q: [f64; JOINTS],
    /// Measured joint velocities [rad/s].
    pub q_dot: [f64; JOINTS],
    /// [`robot_status`] bits.
    pub status: u32,
    /// Number of limit-violation fault events since start.
    pub fault_events: u32,
    /// Sequence of the last command applied, or `u64::MAX` before the first.
    pub last_command_sequence: u64,
}
impl_payload!(RobotState);

wire_enum! {
    /// Modes of the paper (Fig. 2), carried by commands, modes and status.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
    pub enum Mode {
        /// Halting, eq. 8: q_dot = 0, waiting for perception.
        Halt = 0,
        /// Hand approaching (HA), eqs. 9-15.
        HandApproach = 1,
        /// Screw approaching (SA), eqs. 16-23.
        ScrewApproach = 2,
        /// Collaborative tightening (CT), eqs. 24-27.
        CollaborativeTightening = 3,
    }
}

impl Mode {
    /// The paper's abbreviation.
    pub fn short_name(self) -> &'static str {
        match self {
            Mode::Halt => "Halt",
            Mode::HandApproach => "HA",
            Mode::ScrewApproach => "SA",
            Mode::CollaborativeTightening => "CT",
        }
    }
}

/// Bits of [`RobotCommand::flags`].
pub mod command_flags {
    /// The controller is fault-halted (latched); the command is its jerk-limited stop.
    pub const FAULT_HALT: u32 = 1 << 0;
    /// Every bit defined so far.
    pub const ALL: u32 = FAULT_HALT;
}

/// robot/command: the joint command, published by the controller at 1 kHz.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("robotcell.RobotCommand.v2")]
pub struct RobotCommand {
    /// Common header; source time is the tick that computed the command.
    pub header: SampleHeader,
    /// Commanded joint positions [rad].
    pub q: [f64; JOINTS],
    /// Commanded joint velocities [rad/s].
    pub q_dot: [f64; JOINTS],
    /// Commanded joint accelerations [rad/s^2].
    pub q_ddot: [f64; JOINTS],
    /// The [`Mode`] the controller ran, as its wire value.
    pub mode: u32,
    /// [`command_flags`] bits.
    pub flags: u32,
}
impl_payload!(RobotCommand);

/// Pixel encodings of [`CameraImage::encoding`].
pub mod encoding {
    /// 8-bit grey, one byte per pixel.
    pub const MONO8: u32 = 1;
}

/// camera/image: one 1024x768 mono8 frame with the joint state at capture.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("robotcell.CameraImage.v2")]
pub struct CameraImage {
    /// Common header; source time is the capture instant.
    pub header: SampleHeader,
    /// Joint positions at capture [rad], for projecting image points into frame B.
    pub q_at_capture: [f64; JOINTS],
    /// Width [px]; must equal [`IMAGE_WIDTH`].
    pub width: u32,
    /// Height [px]; must equal [`IMAGE_HEIGHT`].
    pub height: u32,
    /// Pixel encoding ([`encoding`]).
    pub encoding: u32,
    /// Bytes per row; must equal the width for mono8.
    pub stride: u32,
    /// Row-major pixels.
    pub pixels: [u8; IMAGE_BYTES],
}
impl_payload!(CameraImage);

/// Joints of [`KinectSkeleton::joints`], in the OpenNI/NiTE order.
#[repr(usize)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[allow(missing_docs)]
pub enum SkeletonJoint {
    Head = 0,
    Neck,
    Torso,
    LeftShoulder,
    LeftElbow,
    LeftHand,
    RightShoulder,
    RightElbow,
    RightHand,
    LeftHip,
    LeftKnee,
    LeftFoot,
    RightHip,
    RightKnee,
    RightFoot,
}

/// kinect/skeleton: one tracked user, in the Kinect frame K.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("robotcell.KinectSkeleton.v2")]
pub struct KinectSkeleton {
    /// Common header; source time is the Kinect capture instant.
    pub header: SampleHeader,
    /// Joint positions in frame K [m], indexed by [`SkeletonJoint`].
    pub joints: [[f64; 3]; SKELETON_JOINTS],
    /// Per-joint confidence in [0, 1].
    pub confidence: [f32; SKELETON_JOINTS],
    /// 1 while a user is tracked, else 0 (then the joints mean nothing).
    pub tracked: u32,
    /// The tracker's user id; a change means a new (possibly wrong) track.
    pub user_id: u32,
    /// Explicit padding, always 0.
    pub reserved: u32,
}
impl_payload!(KinectSkeleton);

wire_enum! {
    /// States of a hole, in [`Hole::state`] and [`TruthHole::state`].
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum HoleState {
        /// No screw yet.
        Empty = 0,
        /// A screw was inserted and not yet tightened.
        Inserted = 1,
        /// The screw was touched or tightened; never a target again.
        Tightened = 2,
        /// The tool hides the hole in the image.
        Occluded = 3,
    }
}

/// One row of the vision hole table.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("robotcell.Hole.v1")]
pub struct Hole {
    /// Stable id, kept while the camera moves.
    pub id: u32,
    /// [`HoleState`] wire value.
    pub state: u32,
    /// Hole centre in frame B [m].
    pub base_position: [f64; 3],
    /// Centroid in the image [px].
    pub image_point: [f64; 2],
    /// Normalised correlation of the hole patch with the previous image, in [-1, 1].
    pub correlation: f64,
}

/// vision/screws: the hole table, one per processed image.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("robotcell.ScrewTable.v2")]
pub struct ScrewTable {
    /// Common header; source time is the capture instant of the image.
    pub header: SampleHeader,
    /// Sequence of the camera/image sample this table was computed from.
    pub image_sequence: u64,
    /// Joint positions at capture [rad].
    pub q_at_capture: [f64; JOINTS],
    /// Number of valid rows in `holes`.
    pub hole_count: u32,
    /// Index into `holes` of the newest untightened screw, or -1.
    pub target: i32,
    /// Rows; only the first `hole_count` mean anything.
    pub holes: [Hole; MAX_HOLES],
}
impl_payload!(ScrewTable);

wire_enum! {
    /// Why the supervisor is in its mode, in [`SupervisorMode::reason`].
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    #[allow(missing_docs)]
    pub enum TransitionReason {
        Startup = 0,
        HandSeen = 1,
        HandLost = 2,
        ScrewSeen = 3,
        ScrewLost = 4,
        ScrewReached = 5,
        TighteningDone = 6,
        ControllerHalted = 7,
        /// HA towards a place the operator worked at that the camera has not looked at since.
        LookOver = 8,
        /// A look-over ended: the camera saw the place, or gave up on it.
        LookedOver = 9,
    }
}

/// supervisor/mode: the mode the controller must run, at 100 Hz and on every change. (v3: the
/// reasons `LookOver` and `LookedOver`, which a v2 reader would reject as unknown.)
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("robotcell.SupervisorMode.v3")]
pub struct SupervisorMode {
    /// Common header.
    pub header: SampleHeader,
    /// [`Mode`] wire value.
    pub mode: u32,
    /// [`TransitionReason`] of the last change.
    pub reason: u32,
    /// Number of transitions so far; moves on every change.
    pub transition_count: u64,
    /// When the current mode began [ns].
    pub mode_since_ns: u64,
    /// HA target: the validated hand point in frame B [m].
    pub hand_point: [f64; 3],
    /// SA/CT target: the hole id, or -1.
    pub target_hole: i32,
    /// Explicit padding, always 0.
    pub reserved: u32,
}
impl_payload!(SupervisorMode);

wire_enum! {
    /// Why the controller latched a fault halt, in [`ControllerStatus::halt_reason`].
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    #[allow(missing_docs)]
    pub enum HaltReason {
        None = 0,
        RobotStateStale = 1,
        SupervisorSilent = 2,
        VisionStale = 3,
        KinectStale = 4,
        InvalidInput = 5,
        LimitViolation = 6,
        OtgError = 7,
        Terminated = 8,
        RobotLinkLost = 9,
        /// Started (or restarted) and waiting for an operator's re-arm: a process that starts
        /// never starts motion by itself.
        AwaitingRearm = 10,
        /// Real time only: the controller itself woke later than the robot/state budget (a
        /// machine pause), so its inputs and its last command are that old. Not a fault of the
        /// robot link, and never seen on simulated time, where nobody can be late.
        Overrun = 11,
        /// The measured state is further from the last command than a robot that follows it can
        /// be (its velocity limit times the state budget and its lag): stuck, or not ours.
        TrackingError = 12,
        /// The robot side reported a fault of its own: it clamped a command that broke a limit,
        /// or it stopped by itself (robot/state `status`, [`robot_status`]).
        RobotFault = 13,
        /// A critical input carried [`header_flags::REPLAYED`]: recorded data in a cell that was
        /// not started for replay.
        ReplayedInput = 14,
        /// A robot/state, supervisor/mode, vision/screws or kinect/skeleton publisher restarted
        /// (a new one after the old went quiet): a new source is never adopted without a re-arm.
        PublisherRestarted = 15,
    }
}

/// Buckets of the wake-up latency histogram: bucket i counts latencies in [2^i, 2^(i+1)) us,
/// bucket 0 also counts everything under 1 us, the last also everything above.
pub const LATENCY_BUCKETS: usize = 16;

/// controller/status: what the controller runs and how its loop keeps time, at 1 kHz.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("robotcell.ControllerStatus.v3")]
pub struct ControllerStatus {
    /// Common header.
    pub header: SampleHeader,
    /// [`Mode`] the controller ran this tick.
    pub mode: u32,
    /// [`HaltReason`] of the latched fault halt, or 0.
    pub halt_reason: u32,
    /// 1 while a fault halt is latched.
    pub halt_latched: u32,
    /// Hole id being approached or tightened, or -1.
    pub target_hole: i32,
    /// Task error e = s - s* of the running task.
    pub task_error: [f64; 6],
    /// Commanded joint velocities [rad/s].
    pub q_dot: [f64; JOINTS],
    /// CT progress in [0, 1].
    pub ct_progress: f64,
    /// Bit i set: hole id i was tightened (CT completed).
    pub tightened_mask: u64,
    /// Loop ticks since start.
    pub ticks: u64,
    /// Ticks whose wake-up came a whole period late or whose compute overran the period.
    pub overruns: u64,
    /// Wake-up latency histogram (see [`LATENCY_BUCKETS`]).
    pub wakeup_histogram: [u32; LATENCY_BUCKETS],
    /// Compute time of this tick [ns].
    pub compute_ns: u64,
    /// Worst compute time so far [ns].
    pub compute_ns_max: u64,
    /// Worst wake-up latency so far [ns].
    pub wakeup_ns_max: u64,
    /// Re-arm requests refused so far.
    pub refused_rearms: u64,
    /// Replayed samples refused on critical inputs so far.
    pub refused_replayed: u64,
    /// SA or CT targets refused so far (off the flank, out of reach, not an untightened
    /// screw, CT without a converged SA).
    pub refused_targets: u64,
    /// [`Refusal`] of the last refusal, or 0.
    pub last_refusal: u32,
    /// The robot/state `status` bits of the newest measurement ([`robot_status`]).
    pub robot_status: u32,
    /// What the control thread's real-time set-up achieved at start.
    pub rt: RtReport,
}
impl_payload!(ControllerStatus);

impl ControllerStatus {
    /// The latched fault halt's reason, or `None` while no halt is latched.
    pub fn latched(&self) -> Option<HaltReason> {
        HaltReason::from_wire(self.halt_reason).filter(|_| self.halt_latched == 1)
    }
}

/// What a change of the controller's halt latch means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LatchEvent {
    /// A fault halt latched (the reason's wire value; [`HaltReason::from_wire`] names it).
    FaultHalt(u32),
    /// The start-up latch: the controller waits for its first arming. Not a fault.
    AwaitingRearm,
    /// The controller is stopping at the end of a run. Not a fault.
    Stopping,
    /// The latch cleared; `after_fault` when it cleared a fault halt (a re-arm), not the
    /// start-up latch.
    Armed {
        /// The latch it cleared was a fault halt.
        after_fault: bool,
    },
}

/// Follows the halt latch over controller/status samples, for every reader that reports
/// fault halts and re-arms (the launcher's summary, `cell eval recording`, `cell plot`).
#[derive(Debug, Clone, Copy, Default)]
pub struct LatchWatch {
    latched: Option<u32>,
}

impl LatchWatch {
    /// Takes the next status; returns what its latch change means, if it changed.
    pub fn update(&mut self, s: &ControllerStatus) -> Option<LatchEvent> {
        let latched = (s.halt_latched == 1).then_some(s.halt_reason);
        if latched == self.latched {
            return None;
        }
        let before = std::mem::replace(&mut self.latched, latched);
        let fault =
            |r: u32| r != HaltReason::AwaitingRearm as u32 && r != HaltReason::Terminated as u32;
        Some(match latched {
            Some(r) if r == HaltReason::Terminated as u32 => LatchEvent::Stopping,
            Some(r) if r == HaltReason::AwaitingRearm as u32 => LatchEvent::AwaitingRearm,
            Some(r) => LatchEvent::FaultHalt(r),
            None => LatchEvent::Armed {
                after_fault: before.is_some_and(fault),
            },
        })
    }
}

/// The name of a halt reason's wire value (`?` for one this build does not know).
pub fn halt_reason_name(wire: u32) -> String {
    HaltReason::from_wire(wire).map_or("?".into(), |r| format!("{r:?}"))
}

wire_enum! {
    /// Why the controller refused something it was given (controller/status `last_refusal`).
    /// A refusal never moves the arm: a refused re-arm keeps the latch, a refused target halts.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
    pub enum Refusal {
        /// Nothing refused yet.
        None = 0,
        /// A re-arm while an input was unhealthy.
        RearmInputUnhealthy = 1,
        /// A re-arm before the arm came to rest.
        RearmMoving = 2,
        /// A re-arm older than its age budget (delayed or recorded).
        RearmOld = 3,
        /// A re-arm naming another halt reason than the latched one.
        RearmOtherLatch = 4,
        /// A sample flagged [`header_flags::REPLAYED`] on a critical input.
        ReplayedSample = 5,
        /// An SA target off the flank plane by more than the calibration tolerance.
        TargetOffFlank = 6,
        /// An SA target outside the arm's reachable workspace.
        TargetOutOfReach = 7,
        /// An SA target whose row does not hold an untightened screw.
        TargetNotAScrew = 8,
        /// CT asked for without the controller's own converged SA on that hole.
        TighteningWithoutApproach = 9,
    }
}

/// What a real-time thread's set-up achieved, as the controller reports it in every
/// controller/status: its scheduling, its locked memory and its CPUs, and in the words of
/// [`RtRefusal::remedy`] what to change where a step was refused.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Pod, Zeroable, ZeroCopySend)]
#[type_name("robotcell.RtReport.v1")]
pub struct RtReport {
    /// The scheduling policy the thread runs under, as the kernel numbers it
    /// (`SCHED_OTHER` 0, `SCHED_FIFO` 1, `SCHED_RR` 2).
    pub policy: u32,
    /// Its real-time priority (0 under `SCHED_OTHER`).
    pub priority: i32,
    /// [`RtRefusal`] of the refused `SCHED_FIFO` request, or 0.
    pub fifo_refusal: u32,
    /// 1 when all of the process's memory is locked (mlockall).
    pub memory_locked: u32,
    /// [`RtRefusal`] of the refused mlockall, or 0.
    pub memory_refusal: u32,
    /// Explicit padding, always 0.
    pub reserved: u32,
    /// The CPUs the thread may run on: bit i is CPU i (the first 64).
    pub cpus: u64,
}

impl RtReport {
    /// The kernel's number of `SCHED_FIFO`.
    pub const SCHED_FIFO: u32 = 1;

    /// The policy's name, as `chrt` prints it.
    pub fn policy_name(&self) -> String {
        match self.policy {
            0 => "SCHED_OTHER".into(),
            1 => "SCHED_FIFO".into(),
            2 => "SCHED_RR".into(),
            3 => "SCHED_BATCH".into(),
            5 => "SCHED_IDLE".into(),
            6 => "SCHED_DEADLINE".into(),
            other => format!("policy #{other}"),
        }
    }

    /// The CPU mask as a list, `0-1` or `1,3`.
    pub fn cpu_list(&self) -> String {
        let cpus: Vec<u32> = (0..64).filter(|i| self.cpus & (1 << i) != 0).collect();
        let mut parts: Vec<String> = Vec::new();
        let mut i = 0;
        while i < cpus.len() {
            let mut j = i;
            while j + 1 < cpus.len() && cpus[j + 1] == cpus[j] + 1 {
                j += 1;
            }
            parts.push(match j - i {
                0 => cpus[i].to_string(),
                _ => format!("{}-{}", cpus[i], cpus[j]),
            });
            i = j + 1;
        }
        parts.join(",")
    }
}

wire_enum! {
    /// Why the kernel refused a real-time set-up step, diagnosed from the process's limits,
    /// capabilities and cgroup ([`RtReport`]).
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
    pub enum RtRefusal {
        /// Nothing refused.
        None = 0,
        /// `RLIMIT_RTPRIO` is below the priority and the process lacks `CAP_SYS_NICE`.
        RtprioLimit = 1,
        /// The kernel has RT group scheduling and the process's cgroup has no real-time budget
        /// (`cpu.rt_runtime_us` is 0).
        NoGroupBudget = 2,
        /// Real-time throttling leaves no runtime at all (`kernel.sched_rt_runtime_us` is 0).
        NoSystemBudget = 3,
        /// The priority is outside the policy's range.
        PriorityOutOfRange = 4,
        /// `RLIMIT_MEMLOCK` is finite and the process lacks `CAP_IPC_LOCK`.
        MemlockLimit = 5,
        /// The process's memory does not fit its cgroup's memory limit.
        MemoryCgroupLimit = 6,
        /// mlockall refused with EPERM although `RLIMIT_MEMLOCK` is not 0: a seccomp filter blocks
        /// it, as systemd-nspawn's does for a container without `CAP_IPC_LOCK`.
        MemlockBlocked = 7,
        /// Refused for a reason none of the above explains (the log names the errno).
        Other = 8,
    }
}

impl RtRefusal {
    /// What was refused and the setting that fixes it, in an integrator's words.
    pub fn remedy(self) -> &'static str {
        match self {
            RtRefusal::None => "",
            RtRefusal::RtprioLimit => {
                "raise LimitRTPRIO= (ulimit -r) to rt_priority; in a container, which clamps \
                 it, grant AmbientCapabilities=CAP_SYS_NICE"
            }
            RtRefusal::NoGroupBudget => {
                "give the cgroup and each parent a cpu.rt_runtime_us budget, parents first, or \
                 run it outside the cpu controller"
            }
            RtRefusal::NoSystemBudget => {
                "set kernel.sched_rt_runtime_us to 950000 (sysctl), the kernel default"
            }
            RtRefusal::PriorityOutOfRange => "set rt_priority in cell.toml between 1 and 98",
            RtRefusal::MemlockLimit => {
                "set LimitMEMLOCK=infinity (ulimit -l unlimited); in a container, which clamps \
                 it, grant AmbientCapabilities=CAP_IPC_LOCK"
            }
            RtRefusal::MemoryCgroupLimit => {
                "raise MemoryMax= (or the container's memory limit) above the process's size"
            }
            RtRefusal::MemlockBlocked => {
                "seccomp blocks mlockall: give the container CAP_IPC_LOCK (nspawn --capability, \
                 docker --cap-add), the unit AmbientCapabilities=CAP_IPC_LOCK"
            }
            RtRefusal::Other => "not diagnosed here: the errno says why",
        }
    }
}

/// operator/rearm: an operator's request to clear the controller's fault latch (`cell rearm`).
/// The controller honours it only while it is fresh, names the latch it clears, every input
/// is healthy and the arm stands still.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("robotcell.RearmRequest.v3")]
pub struct RearmRequest {
    /// Common header; every new sample is a new request.
    pub header: SampleHeader,
    /// Process id of the requester, for the log.
    pub requester_pid: u32,
    /// The [`HaltReason`] the operator saw and clears: a request for another latch (an old
    /// one, a recorded one) is refused.
    pub clears: u32,
}
impl_payload!(RearmRequest);

impl RearmRequest {
    /// Fills a request from this process to clear `latch`.
    pub fn fill(&mut self, latch: HaltReason) {
        self.requester_pid = std::process::id();
        self.clears = latch as u32;
    }
}

/// Contact kinds of [`WorldTruth::contact`].
pub mod contact {
    /// No contact.
    pub const NONE: u32 = 0;
    /// The tool's end face reached a screw tip with the axes within tolerance.
    pub const TOUCHED: u32 = 1;
    /// Any other contact of the tool with the flank or a screw.
    pub const COLLISION: u32 = 2;
}

/// One hole of the simulated flank, in [`WorldTruth::holes`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("robotcell.TruthHole.v1")]
pub struct TruthHole {
    /// Hole centre on the flank surface, frame B [m].
    pub position: [f64; 3],
    /// [`HoleState`] wire value.
    pub state: u32,
    /// Hole id.
    pub id: u32,
}

/// world/truth: simulation ground truth, for the sim sources, tests and the recorder only.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("robotcell.WorldTruth.v2")]
pub struct WorldTruth {
    /// Common header.
    pub header: SampleHeader,
    /// The operator's hand point, frame B [m].
    pub hand: [f64; 3],
    /// Tool tip (centre of the end face), frame B [m].
    pub tool_tip: [f64; 3],
    /// Tool axis (unit, pointing out of the tool), frame B.
    pub tool_axis: [f64; 3],
    /// Where the last contact happened, frame B [m].
    pub contact_position: [f64; 3],
    /// Distance between tool and screw axes at the contact [m].
    pub contact_axis_offset: f64,
    /// 1 while the hand is on the flank side the Kinect sees.
    pub hand_present: u32,
    /// Number of valid rows in `holes`.
    pub hole_count: u32,
    /// [`contact`] kind of the last contact.
    pub contact: u32,
    /// Hole id of the last contact, or -1.
    pub contact_hole: i32,
    /// Rows; only the first `hole_count` mean anything.
    pub holes: [TruthHole; MAX_HOLES],
}
impl_payload!(WorldTruth);

impl WorldTruth {
    /// The tool tip's offset from `hole`'s centre in the flank plane, along base x and z [m]
    /// (the flank's normal is base y in every scenario): the touch's lateral offset.
    pub fn tip_offset_in_flank(&self, hole: &TruthHole) -> [f64; 2] {
        [
            self.tool_tip[0] - hole.position[0],
            self.tool_tip[2] - hole.position[2],
        ]
    }
}

/// What happened to a hole between two world/truth samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum HoleEvent {
    /// A screw went in.
    Inserted {
        /// Hole id.
        hole: u32,
    },
    /// The tool touched the screw: its first contact.
    Touched {
        /// Hole id.
        hole: u32,
        /// Tool/screw axis distance at the contact [m] (NaN if the contact was another's).
        axis_offset_m: f64,
        /// [`WorldTruth::tip_offset_in_flank`] at the contact [m].
        offset_xz_m: [f64; 2],
    },
}

/// Follows the holes' states over world/truth samples, for every reader that counts touches
/// (the launcher's summary, `cell eval recording`, `cell plot`).
#[derive(Debug, Clone)]
pub struct HoleWatch {
    states: [u32; MAX_HOLES],
    shown: usize,
}

impl Default for HoleWatch {
    fn default() -> Self {
        HoleWatch {
            states: [HoleState::Empty as u32; MAX_HOLES],
            shown: 0,
        }
    }
}

impl HoleWatch {
    /// Takes a sample; calls `on` for each hole whose screw went in or was touched since the
    /// last one.
    pub fn update(&mut self, w: &WorldTruth, mut on: impl FnMut(HoleEvent)) {
        self.shown = (w.hole_count as usize).min(MAX_HOLES);
        for hole in &w.holes[..self.shown] {
            let i = hole.id as usize % MAX_HOLES;
            let (tightened, inserted) = (HoleState::Tightened as u32, HoleState::Inserted as u32);
            if hole.state == tightened && self.states[i] != tightened {
                on(HoleEvent::Touched {
                    hole: hole.id,
                    axis_offset_m: if w.contact_hole == hole.id as i32 {
                        w.contact_axis_offset
                    } else {
                        f64::NAN
                    },
                    offset_xz_m: w.tip_offset_in_flank(hole),
                });
            } else if hole.state == inserted && self.states[i] != inserted {
                on(HoleEvent::Inserted { hole: hole.id });
            }
            self.states[i] = hole.state;
        }
    }

    /// Screws in their holes and never touched, as the newest sample shows.
    pub fn untouched(&self) -> usize {
        let inserted = HoleState::Inserted as u32;
        self.states[..self.shown]
            .iter()
            .filter(|&&s| s == inserted)
            .count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{align_of, size_of};

    /// Sizes are part of the wire contract: a change here must bump the type name's version.
    #[test]
    fn sizes_are_fixed() {
        assert_eq!(size_of::<SampleHeader>(), 32);
        assert_eq!(size_of::<RobotState>(), 160);
        assert_eq!(size_of::<RobotCommand>(), 208);
        assert_eq!(size_of::<CameraImage>(), 104 + IMAGE_BYTES);
        assert_eq!(size_of::<KinectSkeleton>(), 464);
        assert_eq!(size_of::<Hole>(), 56);
        assert_eq!(size_of::<ScrewTable>(), 104 + MAX_HOLES * 56);
        assert_eq!(size_of::<SupervisorMode>(), 88);
        assert_eq!(size_of::<ControllerStatus>(), 336);
        assert_eq!(size_of::<RtReport>(), 32);
        assert_eq!(size_of::<TruthHole>(), 32);
        assert_eq!(size_of::<WorldTruth>(), 152 + MAX_HOLES * 32);
        assert_eq!(size_of::<RearmRequest>(), 40);
    }

    #[test]
    fn header_comes_first_and_alignment_is_eight() {
        fn check<T: Payload>() {
            // Boxed: a camera frame does not fit a debug-build test thread's stack.
            let v: Box<T> = bytemuck::zeroed_box();
            let base = &*v as *const T as usize;
            assert_eq!(v.header() as *const SampleHeader as usize, base);
            assert_eq!(align_of::<T>(), 8);
        }
        check::<RobotState>();
        check::<RobotCommand>();
        check::<CameraImage>();
        check::<KinectSkeleton>();
        check::<ScrewTable>();
        check::<SupervisorMode>();
        check::<ControllerStatus>();
        check::<WorldTruth>();
    }

    #[test]
    fn field_offsets_are_fixed() {
        assert_eq!(core::mem::offset_of!(RobotState, q), 32);
        assert_eq!(core::mem::offset_of!(RobotState, status), 144);
        assert_eq!(core::mem::offset_of!(CameraImage, pixels), 104);
        assert_eq!(core::mem::offset_of!(KinectSkeleton, confidence), 392);
        assert_eq!(core::mem::offset_of!(ScrewTable, holes), 104);
        assert_eq!(
            core::mem::offset_of!(ControllerStatus, wakeup_histogram),
            184
        );
        assert_eq!(core::mem::offset_of!(SampleHeader, flags), 24);
        assert_eq!(core::mem::offset_of!(ControllerStatus, rt), 304);
    }

    #[test]
    fn every_wire_enum_decodes_what_it_encodes_and_nothing_else() {
        fn check<T: Copy + PartialEq + core::fmt::Debug>(
            all: &[T],
            wire: fn(T) -> u32,
            from: fn(u32) -> Option<T>,
        ) {
            for &v in all {
                assert_eq!(from(wire(v)), Some(v));
            }
            let past = all.iter().map(|&v| wire(v)).max().unwrap() + 1;
            assert_eq!(from(past), None);
        }
        check(&Mode::ALL, |v| v as u32, Mode::from_wire);
        check(&HoleState::ALL, |v| v as u32, HoleState::from_wire);
        check(
            &TransitionReason::ALL,
            |v| v as u32,
            TransitionReason::from_wire,
        );
        check(&HaltReason::ALL, |v| v as u32, HaltReason::from_wire);
        check(&Refusal::ALL, |v| v as u32, Refusal::from_wire);
        check(&RtRefusal::ALL, |v| v as u32, RtRefusal::from_wire);
        assert_eq!(HaltReason::ALL.len(), 16);
    }

    #[test]
    fn rt_report_names_its_policy_and_cpus() {
        let mut r = RtReport {
            policy: RtReport::SCHED_FIFO,
            cpus: 0b1011_0111,
            ..RtReport::default()
        };
        assert_eq!(r.policy_name(), "SCHED_FIFO");
        assert_eq!(r.cpu_list(), "0-2,4-5,7");
        r.cpus = 1 << 63 | 1 << 1;
        assert_eq!(r.cpu_list(), "1,63");
        r.cpus = 0;
        assert_eq!(r.cpu_list(), "");
        for refusal in RtRefusal::ALL {
            assert_eq!(RtRefusal::from_wire(refusal as u32), Some(refusal));
            assert_eq!(refusal.remedy().is_empty(), refusal == RtRefusal::None);
            // A remedy fits a journal line and `cell top`'s panel
            // (docs/src/deploying/realtime-host.md).
            assert!(
                refusal.remedy().len() <= 140,
                "{refusal:?}: {}",
                refusal.remedy()
            );
        }
        assert_eq!(RtRefusal::from_wire(RtRefusal::ALL.len() as u32), None);
    }

    #[test]
    fn bytes_round_trip() {
        let mut s = RobotState::zeroed();
        s.header = SampleHeader {
            sequence: 7,
            source_time_ns: 11,
            publish_time_ns: 13,
            flags: header_flags::REPLAYED,
            reserved: 0,
        };
        s.q = [0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7];
        s.status = robot_status::LINK_LOST;
        s.last_command_sequence = u64::MAX;
        let bytes = bytemuck::bytes_of(&s).to_vec();
        let back: RobotState = bytemuck::pod_read_unaligned(&bytes);
        assert_eq!(back, s);

        let mut t = ScrewTable::zeroed();
        t.hole_count = 2;
        t.holes[1].base_position = [0.1, 0.6, 0.4];
        t.target = 1;
        let back: ScrewTable = bytemuck::pod_read_unaligned(bytemuck::bytes_of(&t));
        assert_eq!(back, t);
    }

    #[test]
    fn type_names_carry_a_layout_version() {
        fn name<T: ZeroCopySend>() -> &'static str {
            // SAFETY: type_name only returns the static string of the derive.
            unsafe { <T as ZeroCopySend>::type_name() }
        }
        for n in [
            name::<RobotState>(),
            name::<RobotCommand>(),
            name::<CameraImage>(),
            name::<KinectSkeleton>(),
            name::<ScrewTable>(),
            name::<SupervisorMode>(),
            name::<ControllerStatus>(),
            name::<WorldTruth>(),
        ] {
            let (_, version) = n.rsplit_once(".v").expect("versioned name");
            assert!(n.starts_with("robotcell."), "{n}");
            assert!(version.parse::<u32>().is_ok(), "{n}");
        }
    }

    #[test]
    fn enums_decode_their_wire_values_and_reject_others() {
        for m in Mode::ALL {
            assert_eq!(Mode::from_wire(m as u32), Some(m));
        }
        assert_eq!(Mode::from_wire(4), None);
        assert_eq!(HoleState::from_wire(3), Some(HoleState::Occluded));
        assert_eq!(HoleState::from_wire(4), None);
        assert_eq!(HaltReason::from_wire(10), Some(HaltReason::AwaitingRearm));
        assert_eq!(HaltReason::from_wire(11), Some(HaltReason::Overrun));
        assert_eq!(HaltReason::from_wire(12), Some(HaltReason::TrackingError));
        assert_eq!(
            HaltReason::from_wire(15),
            Some(HaltReason::PublisherRestarted)
        );
        assert_eq!(HaltReason::from_wire(16), None);
        for r in Refusal::ALL {
            assert_eq!(Refusal::from_wire(r as u32), Some(r));
        }
        assert_eq!(Refusal::from_wire(Refusal::ALL.len() as u32), None);
        assert_eq!(
            TransitionReason::from_wire(9),
            Some(TransitionReason::LookedOver)
        );
        assert_eq!(TransitionReason::from_wire(10), None);
    }
}
