//! `cell chaos --only`: one fault of an earlier campaign again, in seconds of wall time.
//!
//! The campaign draws each fault among the cells of the mode the cell is in when it is due,
//! so which fault comes N-th depends on the modes the cell went through, and those on
//! restarts that cost wall time while simulated time runs on: the seed alone does not name
//! the N-th fault. The campaign's chaos.json does. A run of the scenario starts from a fresh
//! cell, so only the faults of fault N's own run shaped the cell it met: the rerun injects
//! those again at their recorded times in a fresh run, then fault N, each with its recorded
//! target, kind, variant and mode.
//!
//! Given the mode each fault was drawn in, the draws follow from the seed alone (one draw of
//! the generator per fault, among the cells of that mode drawn least so far), so the rerun
//! first draws faults 1 to N again and checks they are the recorded ones
//! ([`PastCampaign::draw_again`]): the file is then this seed's campaign, and fault N is the
//! fault this seed drew. The cell's timeline is not replayed as exactly: a restart's start-up
//! costs wall time while simulated time runs on, so a run with restarts drifts; the rerun
//! says when a fault lands later than recorded or never meets its mode.

use super::inject::Variant;
use super::matrix::{Cell, Kind, Matrix, Target};
use super::report::Outcome;
use anyhow::{bail, Context, Result};
use rand::Rng;
use serde::Deserialize;
use shared_types::samples::Mode;
use std::path::Path;

/// Which fault `--only` names.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Only {
    /// Its number in the campaign, from 1 (as the progress line counts).
    Number(usize),
    /// The fault of run `run` nearest `t_s` seconds into it.
    At {
        /// Run of the scenario, from 1.
        run: usize,
        /// Time in the run [s].
        t_s: f64,
    },
}

/// Parses `--only`: `530`, or `19@27.052` (run 19, 27.052 s into it).
pub fn parse_only(text: &str) -> Result<Only, String> {
    let bad = |e: &dyn std::fmt::Display| {
        format!("{text:?}: give a fault's number (530) or a run and a time in it (19@27.052): {e}")
    };
    match text.split_once('@') {
        None => match text.parse::<usize>() {
            Ok(0) => Err(bad(&"faults are numbered from 1")),
            Ok(n) => Ok(Only::Number(n)),
            Err(e) => Err(bad(&e)),
        },
        Some((run, t)) => {
            let run = run.parse::<usize>().map_err(|e| bad(&e))?;
            let t_s = t.parse::<f64>().map_err(|e| bad(&e))?;
            if run == 0 || !t_s.is_finite() || t_s < 0.0 {
                return Err(bad(&"runs count from 1, times from 0 s"));
            }
            Ok(Only::At { run, t_s })
        }
    }
}

/// A record of an earlier campaign, as much of it as a rerun needs.
#[derive(Debug, Clone, Deserialize)]
pub struct PastRecord {
    pub target: Target,
    pub kind: Kind,
    #[serde(default)]
    pub variant: Option<Variant>,
    pub mode: String,
    pub run: usize,
    pub t_fault_s: f64,
    pub outcome: Outcome,
    #[serde(default)]
    pub detect_ms: Option<f64>,
}

/// An earlier campaign's chaos.json.
#[derive(Debug, Clone, Deserialize)]
pub struct PastCampaign {
    pub scenario: String,
    pub seed: u64,
    pub clock: String,
    pub records: Vec<PastRecord>,
}

/// A fault to inject again.
#[derive(Debug, Clone)]
pub struct Planned {
    /// Its number in the campaign, from 1.
    pub number: usize,
    pub cell: Cell,
    pub variant: Option<Variant>,
    pub t_fault_s: f64,
    pub past: PastRecord,
}

impl Planned {
    /// `Kill Kinect in HA, run 19 at 27.052 s`.
    pub fn describe(&self) -> String {
        format!(
            "{:?} {:?} in {}, run {} at {:.3} s",
            self.cell.kind, self.cell.target, self.past.mode, self.past.run, self.t_fault_s
        )
    }
}

impl PastCampaign {
    /// Reads `path`.
    pub fn load(path: &Path) -> Result<PastCampaign> {
        let text = std::fs::read_to_string(path).with_context(|| {
            format!(
                "--only reruns a fault of the campaign whose chaos.json is in --out: reading {}",
                path.display()
            )
        })?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
    }

    /// The number (from 1) of the fault `only` names.
    pub fn number_of(&self, only: Only) -> Result<usize> {
        match only {
            Only::Number(n) if n <= self.records.len() => Ok(n),
            Only::Number(n) => bail!(
                "the campaign holds {} faults; there is no fault {n}",
                self.records.len()
            ),
            Only::At { run, t_s } => {
                let nearest = self
                    .records
                    .iter()
                    .enumerate()
                    .filter(|(_, r)| r.run == run)
                    .min_by(|a, b| {
                        let d = |r: &PastRecord| (r.t_fault_s - t_s).abs();
                        d(a.1).total_cmp(&d(b.1))
                    });
                match nearest {
                    // Half a second: a time read off a log line, not another fault.
                    Some((i, r)) if (r.t_fault_s - t_s).abs() <= 0.5 => Ok(i + 1),
                    Some((_, r)) => bail!(
                        "run {run} has no fault within 0.5 s of {t_s} s (the nearest is at {:.3} s)",
                        r.t_fault_s
                    ),
                    None => bail!("the campaign has no run {run}"),
                }
            }
        }
    }

    /// Draws faults 1 to `number` again from `matrix` (the campaign's, of its --targets and
    /// --kinds) and `rng` (seeded with its seed), each in its recorded mode, and checks that
    /// every draw, and every bad sample's variant, is the recorded one.
    pub fn draw_again(&self, matrix: &mut Matrix, rng: &mut impl Rng, number: usize) -> Result<()> {
        let mut bad_samples = 0;
        for (i, r) in self.records.iter().take(number).enumerate() {
            let mode = mode_named(&r.mode).with_context(|| format!("fault {}", i + 1))?;
            let recorded = Cell {
                target: r.target,
                kind: r.kind,
                mode,
            };
            let drawn = matrix.draw(mode, rng);
            let variant = (r.kind == Kind::BadSample).then(|| {
                bad_samples += 1;
                Variant::nth(bad_samples - 1)
            });
            if drawn != Some(recorded) || variant != r.variant {
                bail!(
                    "fault {}: this seed, --targets and --kinds draw {drawn:?} (variant {variant:?}) where the campaign recorded {recorded:?} (variant {:?}): not their campaign",
                    i + 1,
                    r.variant
                );
            }
            matrix.drawn(recorded);
        }
        Ok(())
    }

    /// Fault `number` and, before it, the faults of its run, in order.
    pub fn plan(&self, number: usize) -> Result<Vec<Planned>> {
        let index = number
            .checked_sub(1)
            .filter(|i| *i < self.records.len())
            .with_context(|| format!("no fault {number}"))?;
        let run = self.records[index].run;
        self.records[..=index]
            .iter()
            .enumerate()
            .filter(|(_, r)| r.run == run)
            .map(|(i, r)| {
                let mode = mode_named(&r.mode).with_context(|| format!("fault {}", i + 1))?;
                Ok(Planned {
                    number: i + 1,
                    cell: Cell {
                        target: r.target,
                        kind: r.kind,
                        mode,
                    },
                    variant: r.variant,
                    t_fault_s: r.t_fault_s,
                    past: r.clone(),
                })
            })
            .collect()
    }
}

fn mode_named(name: &str) -> Result<Mode> {
    Mode::ALL
        .into_iter()
        .find(|m| m.short_name() == name)
        .with_context(|| format!("no mode {name:?}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn campaign() -> PastCampaign {
        let record = |target: &str, kind: &str, mode: &str, run: usize, t: f64, variant: &str| {
            format!(
                r#"{{"target":"{target}","kind":"{kind}","mode":"{mode}","run":{run},"t_fault_s":{t},"outcome":"halted_in_bound","detect_ms":1.0,"bound_ms":234.3{variant}}}"#
            )
        };
        let records = [
            record("camera", "kill", "SA", 18, 40.0, ""),
            record(
                "kinect",
                "bad_sample",
                "Halt",
                19,
                3.5,
                r#","variant":"replayed""#,
            ),
            record("supervisor", "freeze", "CT", 19, 12.25, ""),
            record("kinect", "kill", "HA", 19, 27.052, ""),
            record("camera", "stuck", "SA", 19, 31.0, ""),
        ];
        let json = format!(
            r#"{{"scenario":"three_screws","seed":20261222,"clock":"sim","faults":5,"records":[{}]}}"#,
            records.join(",")
        );
        serde_json::from_str(&json).unwrap()
    }

    /// A campaign of `faults` drawn with `seed` as the modes came.
    fn drawn_campaign(seed: u64, faults: usize) -> PastCampaign {
        let mut matrix = Matrix::new(&Target::ALL, &Kind::ALL);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let modes = [
            Mode::Halt,
            Mode::HandApproach,
            Mode::ScrewApproach,
            Mode::CollaborativeTightening,
            Mode::ScrewApproach,
        ];
        let mut records = Vec::new();
        let mut bad_samples = 0;
        for i in 0.. {
            if records.len() == faults {
                break;
            }
            let mode = modes[i % modes.len()];
            let Some(cell) = matrix.draw(mode, &mut rng) else {
                continue;
            };
            matrix.drawn(cell);
            let variant = (cell.kind == Kind::BadSample).then(|| {
                bad_samples += 1;
                Variant::nth(bad_samples - 1)
            });
            records.push(PastRecord {
                target: cell.target,
                kind: cell.kind,
                variant,
                mode: mode.short_name().into(),
                run: 1 + records.len() / 10,
                t_fault_s: records.len() as f64,
                outcome: Outcome::HaltedInBound,
                detect_ms: None,
            });
        }
        PastCampaign {
            scenario: "three_screws".into(),
            seed,
            clock: "sim".into(),
            records,
        }
    }

    #[test]
    fn the_seed_draws_the_recorded_faults_again_and_no_other_seed_does() {
        let c = drawn_campaign(20261222, 120);
        let again = |seed: u64, targets: &[Target], n: usize| {
            let mut matrix = Matrix::new(targets, &Kind::ALL);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            c.draw_again(&mut matrix, &mut rng, n)
        };
        again(20261222, &Target::ALL, 120).unwrap();
        let other = again(3, &Target::ALL, 120).unwrap_err().to_string();
        assert!(other.contains("not their campaign"), "{other}");
        assert!(
            again(20261222, &[Target::Camera], 120).is_err(),
            "other targets"
        );
    }

    #[test]
    fn only_takes_a_number_or_a_run_and_a_time() {
        assert_eq!(parse_only("530"), Ok(Only::Number(530)));
        assert_eq!(
            parse_only("19@27.052"),
            Ok(Only::At {
                run: 19,
                t_s: 27.052
            })
        );
        for bad in ["0", "x", "19@", "0@1.0", "19@-1", "19@nan"] {
            assert!(parse_only(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_fault_is_rerun_after_the_faults_of_its_own_run_before_it() {
        let c = campaign();
        let n = c.number_of(Only::Number(4)).unwrap();
        assert_eq!(
            c.number_of(Only::At {
                run: 19,
                t_s: 27.05
            })
            .unwrap(),
            n
        );
        let plan = c.plan(n).unwrap();
        let numbers: Vec<usize> = plan.iter().map(|p| p.number).collect();
        assert_eq!(
            numbers,
            [2, 3, 4],
            "run 18 and what came after are left out"
        );
        let last = plan.last().unwrap();
        assert_eq!(
            (last.cell.target, last.cell.kind, last.cell.mode),
            (Target::Kinect, Kind::Kill, Mode::HandApproach)
        );
        assert_eq!(last.describe(), "Kill Kinect in HA, run 19 at 27.052 s");
        assert_eq!(
            plan[0].variant,
            Some(Variant::Replayed),
            "the recorded variant"
        );
        assert!(c.number_of(Only::Number(6)).is_err());
        assert!(c.number_of(Only::At { run: 19, t_s: 20.0 }).is_err());
        assert!(c.number_of(Only::At { run: 7, t_s: 1.0 }).is_err());
    }
}
