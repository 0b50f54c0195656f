//! `summary.json` of a `cell run`: what the experiment achieved.

use super::observe::{ControllerSummary, FaultHalt, Observer, Transition};
use anyhow::{Context, Result};
use serde::Serialize;
use std::path::Path;

/// The largest axis offset at which a touch counts as a success [mm] (the paper's tolerance
/// is 5 mm; we hold ourselves to 2 mm).
pub const OFFSET_GOAL_MM: f64 = 2.0;

/// The run's outcome.
#[derive(Debug, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Screws the script inserts.
    pub screws_total: usize,
    /// Screws touched.
    pub screws_touched: usize,
    /// Collisions.
    pub collisions: u64,
    /// Axis offsets at each touch [mm].
    pub final_offsets_mm: Vec<f64>,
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
}

impl Summary {
    /// The summary of what `observer` saw.
    pub fn new(
        scenario: &str,
        screws_total: usize,
        observer: &Observer,
        duration_s: f64,
    ) -> Summary {
        Summary {
            scenario: scenario.to_string(),
            screws_total,
            screws_touched: observer.touches.len(),
            collisions: observer.collisions,
            final_offsets_mm: observer.touches.iter().map(|t| t.offset_mm).collect(),
            offsets_within_2mm: observer
                .touches
                .iter()
                .all(|t| t.offset_mm <= OFFSET_GOAL_MM),
            duration_s,
            transitions: observer.transitions.clone(),
            fault_halts: observer.fault_halts.clone(),
            controller: observer.controller_summary(),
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
