//! The stream table: the one place that names every stream (DESIGN section 1).
//!
//! Ports, staleness budgets, the recorder's channel list, `cell check` and the book's stream
//! table (docs/src/reference/streams.md) all come from [`STREAMS`]; nobody writes a service
//! name by hand. A typed handle such as [`ROBOT_STATE`] carries the payload type along with
//! its spec, so a process writes `node.subscribe(&streams::ROBOT_STATE)` and cannot get the
//! type wrong.
//!
//! The budgets here are defaults; `deploy/config/cell.toml` may tune them per stream name.

use crate::samples::*;
use core::marker::PhantomData;
use iceoryx2::prelude::ZeroCopySend;

/// How the controller treats a stream that goes stale.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Criticality {
    /// Past its budget, the controller fault-halts whatever the mode.
    Critical,
    /// Past its budget, the controller fault-halts only while running one of these modes.
    WhileIn(&'static [Mode]),
    /// Nobody halts on it; it is recorded and observed.
    Informational,
}

/// One row of the stream table.
#[derive(Debug, Clone, Copy)]
pub struct StreamSpec {
    /// The iceoryx2 service name, e.g. `robot/state`.
    pub name: &'static str,
    /// The Rust payload type, e.g. `RobotState`.
    pub payload: &'static str,
    /// Returns the layout-versioned iceoryx2 type name of the payload.
    pub type_name: fn() -> &'static str,
    /// Payload size [bytes].
    pub payload_bytes: usize,
    /// Nominal publish rate [Hz].
    pub rate_hz: f64,
    /// Default staleness budget [ms]; `None` where no reader halts on age.
    pub staleness_budget_ms: Option<f64>,
    /// What a stale stream means to the controller.
    pub criticality: Criticality,
    /// The process that publishes it.
    pub publisher: &'static str,
    /// The cell processes that read it (tools such as the tap come on top).
    pub readers: &'static [&'static str],
    /// Samples a reader may fall behind by before the oldest is overwritten.
    pub buffer: usize,
    /// Whether the header's `source_time_ns` is a sensor's capture time (the robot's
    /// measurement, a camera or Kinect frame, or the frame a table was computed from), so
    /// the age of the data behind a sample can be told apart from the sample's own age.
    pub carries_sensor_time: bool,
    /// Default data-age budget [ms]: how old the data behind the newest sample (now minus its
    /// `source_time_ns`) may be before the stream counts as stale, beside the staleness
    /// budget on its publish time. `None` where the source time is the publish time, or no
    /// reader halts. A stuck sensor behind a live publisher trips it.
    pub data_age_budget_ms: Option<f64>,
    /// Whether each sample also fires the paired event service, for readers that sleep until
    /// data arrives. 1 kHz streams do not: their readers run on their own clocks, and the
    /// controller must not make a syscall per sample.
    pub wakes_readers: bool,
}

/// Subscriber slots kept free on every stream for tools: the tap, `cell run`'s observer, and
/// two more for `cell chaos`, `cell rearm` or a test probe.
pub const TOOL_SUBSCRIBERS: usize = 4;

impl StreamSpec {
    /// Most subscribers the service admits: the readers plus [`TOOL_SUBSCRIBERS`].
    pub fn max_subscribers(&self) -> usize {
        self.readers.len() + TOOL_SUBSCRIBERS
    }
    /// Nominal period [ns].
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }
    /// The default staleness budget [ns], if any.
    pub fn staleness_budget_ns(&self) -> Option<u64> {
        self.staleness_budget_ms.map(|ms| (ms * 1e6).round() as u64)
    }
    /// The default data-age budget [ns], if any.
    pub fn data_age_budget_ns(&self) -> Option<u64> {
        self.data_age_budget_ms.map(|ms| (ms * 1e6).round() as u64)
    }
    /// Whether the controller halts when this stream fails while the supervisor asks for
    /// `mode` (`None`: no mode known, as before the first supervisor/mode sample).
    pub fn halts_in(&self, mode: Option<Mode>) -> bool {
        match self.criticality {
            Criticality::Critical => true,
            Criticality::WhileIn(modes) => mode.is_some_and(|m| modes.contains(&m)),
            Criticality::Informational => false,
        }
    }
}

/// A typed handle on a row of the table: the spec plus the payload type.
#[derive(Debug)]
pub struct Stream<T> {
    /// The row.
    pub spec: &'static StreamSpec,
    _payload: PhantomData<fn() -> T>,
}

impl<T> Clone for Stream<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for Stream<T> {}

impl<T> Stream<T> {
    const fn new(spec: &'static StreamSpec) -> Self {
        Stream {
            spec,
            _payload: PhantomData,
        }
    }
}

fn type_name_of<T: ZeroCopySend>() -> &'static str {
    // SAFETY: the derive's type_name only returns its static string.
    unsafe { <T as ZeroCopySend>::type_name() }
}

macro_rules! spec {
    (@sensor) => { false };
    (@sensor $age:expr) => { true };
    (@age) => { None };
    (@age $age:expr) => { $age };
    ($name:literal, $t:ty, rate $rate:expr, budget $budget:expr, $crit:expr,
     by $publisher:literal, to [$($reader:literal),*], buffer $buffer:expr
     $(, sensor_time data_age $age:expr)?) => {
        StreamSpec {
            name: $name,
            payload: stringify!($t),
            type_name: type_name_of::<$t>,
            payload_bytes: core::mem::size_of::<$t>(),
            rate_hz: $rate,
            staleness_budget_ms: $budget,
            criticality: $crit,
            publisher: $publisher,
            readers: &[$($reader),*],
            buffer: $buffer,
            carries_sensor_time: spec!(@sensor $($age)?),
            data_age_budget_ms: spec!(@age $($age)?),
            wakes_readers: $rate <= 100.0,
        }
    };
}

// Budgets: DESIGN section 1 and NOTES section 6, set from gaps measured on a loaded 2-core VM
// (the whole simulated cell plus the tap; docs/src/design-notes.md, "how the budgets were
// chosen"): robot/state's worst gap was 12.5 ms (SCHED_FIFO publisher), supervisor/mode's
// 54.5 ms, vision/screws' 85 ms and kinect/skeleton's 71 ms (SCHED_OTHER publishers). Each
// default is about twice the worst gap or more; a PREEMPT_RT cell PC may tune them down in
// cell.toml.
// Data-age budgets (now minus the sensor's capture time) are about twice the worst
// data age a reader met just before the next sample arrived, in a real-time run of the cell
// with the tap (the same design note): robot/state 10.9 ms, kinect/skeleton 117.3 ms (the
// Kinect's own 50 ms latency included), vision/screws 91.5 ms (exposure, read-out and
// processing included); never below the staleness budget.
const DATA_AGE_ROBOT_STATE_MS: Option<f64> = Some(40.0);
const DATA_AGE_SKELETON_MS: Option<f64> = Some(240.0);
const DATA_AGE_SCREWS_MS: Option<f64> = Some(200.0);
// Buffers cover at least 100 ms of samples, so a reader that drains at 10 Hz drops nothing.
const ROBOT_STATE_SPEC: StreamSpec = spec!("robot/state", RobotState, rate 1000.0,
    budget Some(40.0), Criticality::Critical,
    by "world_sim", to ["controller", "camera", "screw_vision"], buffer 128, sensor_time data_age DATA_AGE_ROBOT_STATE_MS);
const ROBOT_COMMAND_SPEC: StreamSpec = spec!("robot/command", RobotCommand, rate 1000.0,
    budget Some(60.0), Criticality::Informational,
    by "controller", to ["world_sim"], buffer 128);
const CAMERA_IMAGE_SPEC: StreamSpec = spec!("camera/image", CameraImage, rate 30.0,
    budget None, Criticality::Informational,
    by "camera", to ["screw_vision"], buffer 4, sensor_time data_age None);
const KINECT_SKELETON_SPEC: StreamSpec = spec!("kinect/skeleton", KinectSkeleton, rate 30.0,
    budget Some(200.0), Criticality::WhileIn(&[Mode::HandApproach]),
    by "kinect", to ["supervisor", "controller"], buffer 8, sensor_time data_age DATA_AGE_SKELETON_MS);
const VISION_SCREWS_SPEC: StreamSpec = spec!("vision/screws", ScrewTable, rate 30.0,
    budget Some(200.0), Criticality::WhileIn(&[Mode::ScrewApproach]),
    by "screw_vision", to ["supervisor", "controller"], buffer 8, sensor_time data_age DATA_AGE_SCREWS_MS);
const SUPERVISOR_MODE_SPEC: StreamSpec = spec!("supervisor/mode", SupervisorMode, rate 100.0,
    budget Some(120.0), Criticality::Critical,
    by "supervisor", to ["controller"], buffer 16);
const CONTROLLER_STATUS_SPEC: StreamSpec = spec!("controller/status", ControllerStatus,
    rate 1000.0, budget None, Criticality::Informational,
    by "controller", to ["supervisor", "screw_vision"], buffer 128);
// A re-arm is honoured only while it is fresh: two nominal periods, like every budget.
const OPERATOR_REARM_SPEC: StreamSpec = spec!("operator/rearm", RearmRequest, rate 1.0,
    budget Some(2000.0), Criticality::Informational,
    by "cell rearm", to ["controller"], buffer 4);
const WORLD_TRUTH_SPEC: StreamSpec = spec!("world/truth", WorldTruth, rate 100.0,
    budget None, Criticality::Informational,
    by "world_sim", to ["camera", "kinect"], buffer 16);

/// robot/state: measured q and q_dot at 1 kHz.
pub const ROBOT_STATE: Stream<RobotState> = Stream::new(&ROBOT_STATE_SPEC);
/// robot/command: the controller's joint command at 1 kHz.
pub const ROBOT_COMMAND: Stream<RobotCommand> = Stream::new(&ROBOT_COMMAND_SPEC);
/// camera/image: 1024x768 mono8 frames with q at capture.
pub const CAMERA_IMAGE: Stream<CameraImage> = Stream::new(&CAMERA_IMAGE_SPEC);
/// kinect/skeleton: the tracked user in frame K.
pub const KINECT_SKELETON: Stream<KinectSkeleton> = Stream::new(&KINECT_SKELETON_SPEC);
/// vision/screws: the hole table.
pub const VISION_SCREWS: Stream<ScrewTable> = Stream::new(&VISION_SCREWS_SPEC);
/// supervisor/mode: the mode to run, heartbeat and on change.
pub const SUPERVISOR_MODE: Stream<SupervisorMode> = Stream::new(&SUPERVISOR_MODE_SPEC);
/// controller/status: running mode, task error, halt latch and loop statistics.
pub const CONTROLLER_STATUS: Stream<ControllerStatus> = Stream::new(&CONTROLLER_STATUS_SPEC);
/// operator/rearm: requests to clear the controller's fault latch.
pub const OPERATOR_REARM: Stream<RearmRequest> = Stream::new(&OPERATOR_REARM_SPEC);
/// world/truth: simulation ground truth.
pub const WORLD_TRUTH: Stream<WorldTruth> = Stream::new(&WORLD_TRUTH_SPEC);

/// Every stream of the cell, in the order of DESIGN section 1.
pub const STREAMS: [&StreamSpec; 9] = [
    ROBOT_STATE.spec,
    ROBOT_COMMAND.spec,
    CAMERA_IMAGE.spec,
    KINECT_SKELETON.spec,
    VISION_SCREWS.spec,
    SUPERVISOR_MODE.spec,
    CONTROLLER_STATUS.spec,
    OPERATOR_REARM.spec,
    WORLD_TRUTH.spec,
];

/// Looks a stream up by its service name.
pub fn find(name: &str) -> Option<&'static StreamSpec> {
    STREAMS.iter().copied().find(|s| s.name == name)
}

fn criticality_cell(c: Criticality) -> String {
    match c {
        Criticality::Critical => "critical".to_string(),
        Criticality::WhileIn(modes) => {
            let names: Vec<&str> = modes.iter().map(|m| m.short_name()).collect();
            format!("while in {}", names.join(", "))
        }
        Criticality::Informational => "-".to_string(),
    }
}

/// The table as Markdown, as `cell check` prints it and the book's stream table
/// (docs/src/reference/streams.md) embeds it.
pub fn markdown_table() -> String {
    let mut out = String::from(
        "| stream | payload | bytes | publisher | rate (Hz) | read by | staleness budget (ms) | data-age budget (ms) | halts the controller |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    for s in STREAMS {
        let ms = |b: Option<f64>| b.map_or("-".to_string(), |b| format!("{b}"));
        out.push_str(&format!(
            "| {} | `{}` | {} | {} | {} | {} | {} | {} | {} |\n",
            s.name,
            (s.type_name)(),
            s.payload_bytes,
            s.publisher,
            s.rate_hz,
            s.readers.join(", "),
            ms(s.staleness_budget_ms),
            ms(s.data_age_budget_ms),
            criticality_cell(s.criticality),
        ));
    }
    out
}

/// Calls `$m!(HANDLE)` for every typed stream handle of this module, in table order: the one
/// list that type-erased tools (the tap, replay, the bridge) instantiate their typed ports from.
/// A test keeps it equal to [`STREAMS`].
#[macro_export]
macro_rules! for_each_stream {
    ($m:ident) => {
        $m!(ROBOT_STATE);
        $m!(ROBOT_COMMAND);
        $m!(CAMERA_IMAGE);
        $m!(KINECT_SKELETON);
        $m!(VISION_SCREWS);
        $m!(SUPERVISOR_MODE);
        $m!(CONTROLLER_STATUS);
        $m!(OPERATOR_REARM);
        $m!(WORLD_TRUTH);
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_valid_service_names() {
        for (i, a) in STREAMS.iter().enumerate() {
            assert!(
                a.name.contains('/') && !a.name.starts_with('/'),
                "{}",
                a.name
            );
            assert!(a
                .name
                .bytes()
                .all(|b| b.is_ascii_lowercase() || b == b'/' || b == b'_'));
            for b in &STREAMS[i + 1..] {
                assert_ne!(a.name, b.name);
            }
        }
    }

    #[test]
    fn typed_handles_carry_their_payload_type() {
        assert_eq!((ROBOT_STATE.spec.type_name)(), type_name_of::<RobotState>());
        assert_eq!(
            CAMERA_IMAGE.spec.payload_bytes,
            core::mem::size_of::<CameraImage>()
        );
        assert_eq!(find("vision/screws").map(|s| s.payload), Some("ScrewTable"));
        assert!(find("robot/nothing").is_none());
    }

    #[test]
    fn budgets_cover_at_least_two_nominal_periods() {
        for s in STREAMS {
            if let Some(budget) = s.staleness_budget_ns() {
                assert!(budget >= 2 * s.period_ns(), "{}", s.name);
            }
            assert!(
                s.buffer as f64 >= (s.rate_hz * 0.1).clamp(1.0, 3.0),
                "{}",
                s.name
            );
        }
    }

    #[test]
    fn data_age_budgets_belong_to_sensor_streams_and_cover_their_staleness_budget() {
        for s in STREAMS {
            if let Some(age) = s.data_age_budget_ms {
                assert!(s.carries_sensor_time, "{}", s.name);
                assert!(
                    age >= s.staleness_budget_ms.unwrap_or(f64::INFINITY),
                    "{}",
                    s.name
                );
            }
            if s.carries_sensor_time && s.criticality != Criticality::Informational {
                assert!(s.data_age_budget_ms.is_some(), "{}", s.name);
            }
        }
    }

    #[test]
    fn critical_streams_have_budgets() {
        for s in STREAMS {
            if s.criticality != Criticality::Informational {
                assert!(s.staleness_budget_ms.is_some(), "{}", s.name);
            }
        }
    }

    #[test]
    fn the_markdown_table_has_a_row_per_stream() {
        let table = markdown_table();
        assert_eq!(table.lines().count(), 2 + STREAMS.len());
        assert!(table.contains("| robot/state | `robotcell.RobotState.v2` | 160 |"));
        assert!(table.contains("while in HA"));
    }
}
