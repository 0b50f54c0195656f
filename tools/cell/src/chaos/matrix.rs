//! The fault matrix of `cell chaos`: target x kind x mode, which cells can be
//! reached, what each must show, and the draw that covers every cell before repeating one.
//! Pure logic: the expected outcome comes from the stream table's criticality and the
//! controller's contract (docs/src/concepts/safety-contract.md), never from a list of cases.

use rand::Rng;
use serde::{Deserialize, Serialize};
use shared_types::samples::Mode;
use shared_types::streams::{self, StreamSpec};

/// A process of the cell a fault is aimed at.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum Target {
    /// cell-camera.
    Camera,
    /// cell-kinect.
    Kinect,
    /// cell-screw-vision.
    ScrewVision,
    /// cell-supervisor.
    Supervisor,
    /// cell-world-sim, the simulated robot.
    WorldSim,
}

impl Target {
    /// Every target, in the matrix's order.
    pub const ALL: [Target; 5] = [
        Target::Camera,
        Target::Kinect,
        Target::ScrewVision,
        Target::Supervisor,
        Target::WorldSim,
    ];

    /// Its `[[launcher.process]]` name.
    pub fn process(self) -> &'static str {
        match self {
            Target::Camera => "camera",
            Target::Kinect => "kinect",
            Target::ScrewVision => "screw_vision",
            Target::Supervisor => "supervisor",
            Target::WorldSim => "world_sim",
        }
    }

    /// The controller input its data reaches: its own stream, or for the camera the table
    /// screw vision computes from its frames (stamped with their capture time).
    pub fn stream(self) -> &'static StreamSpec {
        match self {
            Target::Camera | Target::ScrewVision => streams::VISION_SCREWS.spec,
            Target::Kinect => streams::KINECT_SKELETON.spec,
            Target::Supervisor => streams::SUPERVISOR_MODE.spec,
            Target::WorldSim => streams::ROBOT_STATE.spec,
        }
    }
}

/// What goes wrong.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum Kind {
    /// SIGKILL; the launcher restarts it.
    Kill,
    /// SIGSTOP, SIGCONT once seen.
    Freeze,
    /// CPU starvation: stopped but for a short slice per cycle.
    Starve,
    /// A second publisher on the target's stream repeating one of its samples as it was.
    FrozenPublisher,
    /// A second publisher sending a bad sample: NaN, out of range, or marked replayed, in
    /// turn.
    BadSample,
    /// A stuck sensor: alive and publishing, but the same data with the same capture time.
    Stuck,
}

impl Kind {
    /// Every kind, in the matrix's order.
    pub const ALL: [Kind; 6] = [
        Kind::Kill,
        Kind::Freeze,
        Kind::Starve,
        Kind::FrozenPublisher,
        Kind::BadSample,
        Kind::Stuck,
    ];

    /// Whether the fault starves the target's stream (as opposed to feeding it bad samples),
    /// so that it matters only where the stream is critical.
    pub fn starves_the_stream(self) -> bool {
        matches!(self, Kind::Kill | Kind::Freeze | Kind::Starve | Kind::Stuck)
    }
}

/// What a fault must show.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Expect {
    /// A latched fault halt within the bound.
    Halt,
    /// No fault halt; the cell goes on by itself once the fault is undone.
    NoHalt,
}

/// Why a cell of the matrix is never drawn, or `None` when it is reachable.
pub fn unreachable(target: Target, kind: Kind) -> Option<&'static str> {
    match (target, kind) {
        (Target::WorldSim, Kind::Kill | Kind::Freeze | Kind::Starve) => Some(
            "world_sim is the robot and owns the simulated clock: its death ends the run (the robot side's watchdog is tests/fault_robot_side.rs)",
        ),
        (Target::Camera, Kind::FrozenPublisher | Kind::BadSample) => Some(
            "camera/image is read by screw vision only, which rejects and logs such frames; no controller input carries them",
        ),
        (Target::ScrewVision | Target::Supervisor, Kind::Stuck) => Some(
            "not a sensor: it computes from inputs, and a stuck camera behind screw vision is the camera's cell",
        ),
        (Target::WorldSim, Kind::Stuck) => {
            Some("a robot state that stands still is the frozen publisher of world_sim")
        }
        _ => None,
    }
}

/// The outcome `kind` on `target` must have while the cell runs `mode`: a fault that starves
/// a stream halts exactly where the stream is critical (the stream table); a bad or second
/// publisher on a controller input halts in every mode (the contract).
pub fn expected(target: Target, kind: Kind, mode: Mode) -> Expect {
    let stream = target.stream();
    match kind.starves_the_stream() && !stream.halts_in(Some(mode)) {
        true => Expect::NoHalt,
        false => Expect::Halt,
    }
}

/// The modes in which a fault of `kind` on `target` must halt.
pub fn halting_modes(target: Target, kind: Kind) -> impl Iterator<Item = Mode> {
    Mode::ALL
        .into_iter()
        .filter(move |m| expected(target, kind, *m) == Expect::Halt)
}

/// The matrix as the book lists it (docs/src/safety/fault-campaign.md): each target and
/// kind, the modes where it must halt, or why it is not injected (`cell chaos --print-matrix`).
pub fn markdown() -> String {
    let mut out =
        String::from("| target | fault | must halt in | must not halt in |\n|---|---|---|---|\n");
    for target in Target::ALL {
        for kind in Kind::ALL {
            let name = |m: Mode| m.short_name();
            let (must, must_not) = match unreachable(target, kind) {
                Some(why) => (format!("not injected: {why}"), String::new()),
                None => {
                    let halting: Vec<&str> = halting_modes(target, kind).map(name).collect();
                    let other: Vec<&str> = Mode::ALL
                        .into_iter()
                        .filter(|m| expected(target, kind, *m) == Expect::NoHalt)
                        .map(name)
                        .collect();
                    let or_none = |v: Vec<&str>| match v.is_empty() {
                        true => "-".to_string(),
                        false => v.join(", "),
                    };
                    (or_none(halting), or_none(other))
                }
            };
            let value = |v: &dyn std::fmt::Debug| format!("{v:?}");
            out.push_str(&format!(
                "| {} | {} | {must} | {must_not} |\n",
                target.process(),
                value(&kind)
            ));
        }
    }
    out
}

/// One reachable cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Cell {
    /// The process.
    pub target: Target,
    /// The fault.
    pub kind: Kind,
    /// The mode it is injected in.
    pub mode: Mode,
}

/// The reachable cells of the chosen targets and kinds, with how often each was drawn.
#[derive(Debug, Clone)]
pub struct Matrix {
    cells: Vec<(Cell, usize)>,
}

impl Matrix {
    /// Every reachable cell of `targets` x `kinds` x the four modes.
    pub fn new(targets: &[Target], kinds: &[Kind]) -> Matrix {
        let mut cells = Vec::new();
        for &target in targets {
            for &kind in kinds {
                if unreachable(target, kind).is_some() {
                    continue;
                }
                for mode in Mode::ALL {
                    cells.push((Cell { target, kind, mode }, 0));
                }
            }
        }
        Matrix { cells }
    }

    /// How many cells are reachable.
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    /// Whether no cell is reachable.
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    /// The fewest draws of any cell.
    pub fn least(&self) -> usize {
        self.cells.iter().map(|c| c.1).min().unwrap_or(0)
    }

    /// A cell of `mode` among those drawn least of all cells, at random; `None` when every
    /// cell of `mode` was drawn more often than some other cell (its mode must come first).
    pub fn draw(&self, mode: Mode, rng: &mut impl Rng) -> Option<Cell> {
        let least = self.least();
        let open: Vec<Cell> = self
            .cells
            .iter()
            .filter(|(c, n)| c.mode == mode && *n == least)
            .map(|(c, _)| *c)
            .collect();
        (!open.is_empty()).then(|| open[rng.random_range(0..open.len())])
    }

    /// Counts a draw of `cell`.
    pub fn drawn(&mut self, cell: Cell) {
        if let Some(c) = self.cells.iter_mut().find(|(c, _)| *c == cell) {
            c.1 += 1;
        }
    }

    /// The modes that still have a cell drawn least often.
    pub fn wanted_modes(&self) -> Vec<Mode> {
        let least = self.least();
        Mode::ALL
            .into_iter()
            .filter(|m| self.cells.iter().any(|(c, n)| c.mode == *m && *n == least))
            .collect()
    }

    /// Every reachable cell.
    pub fn cells(&self) -> impl Iterator<Item = Cell> + '_ {
        self.cells.iter().map(|(c, _)| *c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn expectations_follow_the_stream_table() {
        use Mode::*;
        // A camera or screw vision that dies matters in SA only; the Kinect in HA only.
        for t in [Target::Camera, Target::ScrewVision] {
            let halting: Vec<Mode> = halting_modes(t, Kind::Kill).collect();
            assert_eq!(halting, [ScrewApproach], "{t:?}");
        }
        let halting: Vec<Mode> = halting_modes(Target::Kinect, Kind::Stuck).collect();
        assert_eq!(halting, [HandApproach]);
        // The supervisor and the robot state are needed in every mode.
        assert_eq!(halting_modes(Target::Supervisor, Kind::Freeze).count(), 4);
        // A bad or second publisher on a controller input halts whatever the mode.
        for t in [Target::Kinect, Target::ScrewVision, Target::WorldSim] {
            assert_eq!(halting_modes(t, Kind::BadSample).count(), 4, "{t:?}");
            assert_eq!(halting_modes(t, Kind::FrozenPublisher).count(), 4, "{t:?}");
        }
        assert_eq!(
            expected(Target::Camera, Kind::Kill, HandApproach),
            Expect::NoHalt
        );
        assert_eq!(
            expected(Target::Kinect, Kind::Kill, CollaborativeTightening),
            Expect::NoHalt
        );
    }

    #[test]
    fn the_matrix_holds_every_reachable_cell_in_every_mode() {
        let m = Matrix::new(&Target::ALL, &Kind::ALL);
        let reachable = Target::ALL
            .iter()
            .flat_map(|t| Kind::ALL.iter().map(move |k| (*t, *k)))
            .filter(|(t, k)| unreachable(*t, *k).is_none())
            .count();
        assert_eq!(m.len(), 4 * reachable);
        assert_eq!(
            reachable, 22,
            "3 starving kinds x 4 processes, 2 x 4 publishers, 2 stuck"
        );
    }

    #[test]
    fn every_cell_is_drawn_before_any_is_drawn_again() {
        let mut m = Matrix::new(&Target::ALL, &Kind::ALL);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut seen = Vec::new();
        // Modes come as the cell goes, HA rarely.
        let modes = [
            Mode::Halt,
            Mode::ScrewApproach,
            Mode::CollaborativeTightening,
            Mode::ScrewApproach,
            Mode::CollaborativeTightening,
            Mode::HandApproach,
        ];
        for i in 0..10_000 {
            let mode = modes[i % modes.len()];
            if let Some(cell) = m.draw(mode, &mut rng) {
                seen.push(cell);
                m.drawn(cell);
            }
            if seen.len() == 2 * m.len() {
                break;
            }
        }
        assert!(seen.len() == 2 * m.len(), "only {} draws", seen.len());
        // The first pass is the whole matrix once: the frequent modes waited for HA.
        let first: Vec<Cell> = seen[..m.len()].to_vec();
        for cell in m.cells() {
            assert_eq!(first.iter().filter(|c| **c == cell).count(), 1, "{cell:?}");
        }
    }
}
