//! `summary.json` of a `cell run`: what the experiment achieved.

use super::motion::HaMotion;
use super::observe::{
    ControllerSummary, ControllerWall, FaultHalt, Observer, RunLog, Touch, Transition,
};
use anyhow::{Context, Result};
use cell_runtime::sim_clock::ParticipantInfo;
use serde::Serialize;
use shared_types::config::ClockKind;
use std::path::Path;

/// The largest axis offset at which a touch counts as a success [mm] (the paper's tolerance
/// is 5 mm; we hold ourselves to 2 mm).
pub const OFFSET_GOAL_MM: f64 = 2.0;

/// How long a run took, on its clock and on the wall.
#[derive(Debug, Clone)]
pub struct RunTimes {
    /// The cell's clock.
    pub clock: ClockKind,
    /// Run time on the cell's clock [s].
    pub duration_s: f64,
    /// Run time on the wall [s].
    pub wall_duration_s: f64,
    /// The simulated clock's participants (empty on real time).
    pub participants: Vec<ParticipantInfo>,
}

/// One participant of the simulated clock, in wall-clock terms.
#[derive(Debug, Clone, Serialize)]
pub struct ParticipantWall {
    /// Its name.
    pub name: String,
    /// Instants it was released at.
    pub releases: u64,
    /// Wall time it spent on its work while the clock waited for it [s].
    pub busy_s: f64,
    /// Times it was dropped for stalling.
    pub drops: u32,
}

/// What depends on the machine rather than on the experiment: on simulated time, the only
/// part of two runs' summaries that may differ.
#[derive(Debug, Clone, Serialize)]
pub struct Wall {
    /// Run time on the wall [s].
    pub duration_s: f64,
    /// Cell time over wall time.
    pub realtime_factor: f64,
    /// The controller loop's compute and wake-up figures.
    pub controller: ControllerWall,
    /// Per participant of the simulated clock.
    pub participants: Vec<ParticipantWall>,
}

/// How the cell followed the hand: its HA episodes (a noisy hand makes them many and short).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HandEpisodes {
    /// HA episodes (an episode still open at the end counts to the end).
    pub episodes: usize,
    /// Median length [s] (NaN with none).
    pub p50_s: f64,
    /// Shortest [s] (NaN with none).
    pub min_s: f64,
}

impl HandEpisodes {
    /// The HA episodes of `transitions`, a run that ended at `end_s`.
    pub fn of(transitions: &[Transition], end_s: f64) -> HandEpisodes {
        let mut lengths: Vec<f64> = Vec::new();
        let mut since = None;
        for t in transitions {
            if follows_hand(t) {
                since.get_or_insert(t.t);
            } else {
                lengths.extend(since.take().map(|s| t.t - s));
            }
        }
        lengths.extend(since.map(|s| end_s - s));
        lengths.sort_unstable_by(f64::total_cmp);
        let at = |i: usize| lengths.get(i).copied().unwrap_or(f64::NAN);
        HandEpisodes {
            episodes: lengths.len(),
            p50_s: at(lengths.len().saturating_sub(1) / 2),
            min_s: at(0),
        }
    }
}

/// The transition starts HA towards the hand (not a look-over).
fn follows_hand(t: &Transition) -> bool {
    t.to == "HA" && t.reason != "LookOver"
}

/// HA towards the hand ended because the hand was lost: to Halt (`HandLost`) or to a
/// look-over of where it was (`LookOver`).
pub fn hand_losses(transitions: &[Transition]) -> usize {
    transitions
        .iter()
        .filter(|t| t.from == "HA" && matches!(t.reason.as_str(), "HandLost" | "LookOver"))
        .count()
}

/// How the cell followed the hand and whether it left screws behind, the same
/// for `summary.json` and `cell eval recording`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HandCounts {
    /// Screws in their holes at the end and never touched.
    pub screws_missed: usize,
    /// HA towards the hand ended by `HandLost`, to Halt or to a look-over.
    pub hand_losses: usize,
    /// The HA episodes' lengths.
    pub ha_episode_s: HandEpisodes,
    /// How the arm moved while HA followed the hand.
    pub ha_motion: HaMotion,
}

impl HandCounts {
    /// The counts of `log`, a run that ended at `end_s` [s since its start].
    pub fn of(log: &RunLog, end_s: f64) -> HandCounts {
        HandCounts {
            screws_missed: log.untouched_screws(),
            hand_losses: hand_losses(&log.transitions),
            ha_episode_s: HandEpisodes::of(&log.transitions, end_s),
            ha_motion: log.motion.motion(),
        }
    }
}

/// Where the tool met the screws, the same for `summary.json` and
/// `cell eval recording`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TouchOffsets {
    /// Each touch's tool tip minus hole centre in the flank plane, base x and z, in touch
    /// order [mm].
    pub offset_vectors_mm: Vec<[f64; 2]>,
    /// Their mean [mm] (NaN without a touch).
    pub offset_mean_mm: [f64; 2],
    /// The largest magnitude [mm] (0 without a touch).
    pub offset_max_mm: f64,
}

impl TouchOffsets {
    /// The offsets of `touches`.
    pub fn of(touches: &[Touch]) -> TouchOffsets {
        let vectors: Vec<[f64; 2]> = touches.iter().map(|t| t.offset_xz_mm).collect();
        let n = vectors.len() as f64;
        let mean = [0, 1].map(|i| vectors.iter().map(|v| v[i]).sum::<f64>() / n);
        let max = vectors.iter().map(|v| v[0].hypot(v[1])).fold(0.0, f64::max);
        TouchOffsets {
            offset_vectors_mm: vectors,
            offset_mean_mm: mean,
            offset_max_mm: max,
        }
    }
}

/// A touched screw in `summary.json`: the name the log gives it, and its ids.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScrewTouched {
    /// `hole 2` (vision's hole), or `true hole 4` where vision never matched it.
    pub name: String,
    /// Vision's hole id.
    pub vision_hole: Option<u32>,
    /// The world's hole id.
    pub true_hole: u32,
    /// When it was touched [s since the start].
    pub touched_at_s: f64,
    /// Tool/screw axis offset at the touch [mm].
    pub offset_mm: f64,
}

impl ScrewTouched {
    fn of(t: &Touch) -> ScrewTouched {
        ScrewTouched {
            name: t.vision_hole.map_or_else(
                || format!("true hole {}", t.true_hole),
                cell_runtime::log::hole_name,
            ),
            vision_hole: t.vision_hole,
            true_hole: t.true_hole,
            touched_at_s: t.t,
            offset_mm: t.offset_mm,
        }
    }
}

/// The run's outcome.
#[derive(Debug, Serialize)]
pub struct Summary {
    /// `sim` or `realtime`: the clock every time below is on.
    pub clock: &'static str,
    /// Scenario name.
    pub scenario: String,
    /// Screws the cell must serve: in place at the start or inserted by the script.
    pub screws_total: usize,
    /// Screws touched.
    pub screws_touched: usize,
    /// How the cell followed the hand, and the screws it missed.
    #[serde(flatten)]
    pub hand: HandCounts,
    /// Collisions.
    pub collisions: u64,
    /// Each screw touched, in order, by its one name.
    pub screws: Vec<ScrewTouched>,
    /// The world's holes touched, in order.
    pub touched_true_holes: Vec<u32>,
    /// When each was touched [s since the start], in touch order.
    pub touched_at_s: Vec<f64>,
    /// Axis offsets at each touch [mm].
    pub final_offsets_mm: Vec<f64>,
    /// The same offsets as vectors in the flank plane.
    #[serde(flatten)]
    pub offsets: TouchOffsets,
    /// Every offset at or under [`OFFSET_GOAL_MM`].
    pub offsets_within_2mm: bool,
    /// Run time [s].
    pub duration_s: f64,
    /// Mode transitions.
    pub transitions: Vec<Transition>,
    /// Latched fault halts.
    pub fault_halts: Vec<FaultHalt>,
    /// Controller loop statistics.
    pub controller: ControllerSummary,
    /// Wall-clock figures, reported apart.
    pub wall: Wall,
}

impl Summary {
    /// The summary of what `observer` saw.
    pub fn new(
        scenario: &str,
        screws_total: usize,
        observer: &Observer,
        times: RunTimes,
    ) -> Summary {
        let participants = times
            .participants
            .iter()
            .map(|p| ParticipantWall {
                name: p.name.clone(),
                releases: p.releases,
                busy_s: p.busy_wall_ns as f64 / 1e9,
                drops: p.drops,
            })
            .collect();
        let duration_s = times.duration_s;
        Summary {
            clock: times.clock.name(),
            scenario: scenario.to_string(),
            screws_total,
            screws_touched: observer.touches.len(),
            hand: HandCounts::of(observer, duration_s),
            collisions: observer.collisions,
            screws: observer.touches.iter().map(ScrewTouched::of).collect(),
            touched_true_holes: observer.touches.iter().map(|t| t.true_hole).collect(),
            touched_at_s: observer.touches.iter().map(|t| t.t).collect(),
            final_offsets_mm: observer.touches.iter().map(|t| t.offset_mm).collect(),
            offsets: TouchOffsets::of(&observer.touches),
            offsets_within_2mm: observer
                .touches
                .iter()
                .all(|t| t.offset_mm <= OFFSET_GOAL_MM),
            duration_s,
            transitions: observer.transitions.clone(),
            fault_halts: observer.fault_halts.clone(),
            controller: observer.controller_summary(),
            wall: Wall {
                duration_s: times.wall_duration_s,
                realtime_factor: duration_s / times.wall_duration_s.max(1e-9),
                controller: observer.controller_wall(),
                participants,
            },
        }
    }

    /// Every screw touched, none collided.
    pub fn success(&self) -> bool {
        self.screws_total > 0 && self.screws_touched >= self.screws_total && self.collisions == 0
    }

    /// Writes `dir/summary.json`.
    pub fn write(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let path = dir.join("summary.json");
        let json = serde_json::to_string_pretty(self)?;
        std::fs::write(&path, json + "\n").with_context(|| format!("writing {}", path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tr(t: f64, from: &'static str, to: &'static str, reason: &str) -> Transition {
        Transition {
            t,
            from,
            to,
            reason: reason.into(),
            vision_hole: None,
        }
    }

    #[test]
    fn hand_episodes_and_losses_are_counted_from_the_transitions() {
        let transitions = [
            tr(1.0, "Halt", "HA", "HandSeen"),
            tr(1.5, "HA", "Halt", "HandLost"),
            tr(2.0, "Halt", "HA", "HandSeen"),
            tr(4.0, "HA", "SA", "ScrewSeen"),
            tr(9.0, "CT", "Halt", "TighteningDone"),
            tr(10.0, "Halt", "HA", "HandSeen"),
            tr(11.0, "HA", "HA", "LookOver"),
            tr(12.0, "HA", "HA", "HandSeen"),
            tr(13.0, "HA", "Halt", "HandLost"),
            tr(14.0, "Halt", "HA", "LookOver"),
            tr(15.0, "HA", "Halt", "LookedOver"),
            tr(16.0, "Halt", "HA", "HandSeen"),
        ];
        assert_eq!(hand_losses(&transitions), 3);
        let e = HandEpisodes::of(&transitions, 19.0);
        // 0.5, 2, 1 and 1 s, and 3 s still open at the end; the look-overs are not episodes.
        assert_eq!((e.episodes, e.p50_s, e.min_s), (5, 1.0, 0.5));
        let none = HandEpisodes::of(&[], 5.0);
        assert_eq!(none.episodes, 0);
        assert!(none.p50_s.is_nan() && none.min_s.is_nan());
    }

    #[test]
    fn touch_offsets_have_a_mean_vector_and_a_largest_magnitude() {
        let touch = |dx: f64, dz: f64| Touch {
            t: 0.0,
            true_hole: 0,
            vision_hole: None,
            offset_mm: dx.hypot(dz),
            offset_xz_mm: [dx, dz],
        };
        let o = TouchOffsets::of(&[touch(-0.9, 0.0), touch(0.3, 0.4), touch(0.0, -0.1)]);
        assert_eq!(
            o.offset_vectors_mm,
            vec![[-0.9, 0.0], [0.3, 0.4], [0.0, -0.1]]
        );
        assert!(
            (o.offset_mean_mm[0] + 0.2).abs() < 1e-12 && (o.offset_mean_mm[1] - 0.1).abs() < 1e-12
        );
        assert!((o.offset_max_mm - 0.9).abs() < 1e-12);
        let none = TouchOffsets::of(&[]);
        assert!(none.offset_mean_mm[0].is_nan() && none.offset_max_mm == 0.0);
    }

    #[test]
    fn no_episodes_have_no_lengths() {
        let none = HandEpisodes::of(&[], 5.0);
        assert_eq!(none.episodes, 0);
        assert!(none.p50_s.is_nan() && none.min_s.is_nan());
    }
}
