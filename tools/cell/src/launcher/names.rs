//! One name per screw for the person reading a run: vision's hole ("hole 2"), the name a real
//! cell has, where no world truth exists. The first mention adds where the hole is on the
//! flank; on a simulated cell it also gives the true hole, where its id differs. The true
//! hole is matched to vision's by position: the nearest vision hole within half the smallest
//! distance between two true holes, so two holes never share a match.

use cell_runtime::log::{hole_name, point_m};
use shared_types::samples::{ScrewTable, WorldTruth, MAX_HOLES};
use std::collections::{BTreeMap, BTreeSet};

/// Who is who among the holes, as far as the run has shown it.
#[derive(Debug, Default, Clone)]
pub struct ScrewNames {
    /// True holes and their centres, frame B [m].
    truth: Vec<(u32, [f64; 3])>,
    /// Vision's hole centres, frame B [m], by vision id.
    vision: BTreeMap<u32, [f64; 3]>,
    /// The vision hole each true hole is, once matched.
    vision_of_true: BTreeMap<u32, u32>,
    /// Vision holes already named in full.
    introduced: BTreeSet<u32>,
}

fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

impl ScrewNames {
    /// Takes the true holes of a world/truth sample.
    pub fn on_truth(&mut self, w: &WorldTruth) {
        let n = (w.hole_count as usize).min(MAX_HOLES);
        self.truth = w.holes[..n].iter().map(|h| (h.id, h.position)).collect();
    }

    /// Takes vision's holes, and matches them to the true ones where the truth is known.
    pub fn on_table(&mut self, t: &ScrewTable) {
        let n = (t.hole_count as usize).min(MAX_HOLES);
        let radius = self.match_radius();
        for hole in &t.holes[..n] {
            self.vision.insert(hole.id, hole.base_position);
            let nearest = self
                .truth
                .iter()
                .map(|(id, p)| (*id, distance(p, &hole.base_position)))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((true_hole, _)) = nearest.filter(|(_, d)| *d < radius) {
                self.vision_of_true.insert(true_hole, hole.id);
            }
        }
    }

    /// Half the smallest distance between two true holes (unbounded with one hole).
    fn match_radius(&self) -> f64 {
        let mut smallest = f64::INFINITY;
        for (i, (_, a)) in self.truth.iter().enumerate() {
            for (_, b) in &self.truth[i + 1..] {
                smallest = smallest.min(distance(a, b));
            }
        }
        smallest / 2.0
    }

    /// The vision hole `true_hole` is, if vision has seen it.
    pub fn vision_hole(&self, true_hole: u32) -> Option<u32> {
        self.vision_of_true.get(&true_hole).copied()
    }

    /// The true hole vision's `vision_hole` is, if known.
    pub fn true_hole(&self, vision_hole: u32) -> Option<u32> {
        self.vision_of_true
            .iter()
            .find(|(_, v)| **v == vision_hole)
            .map(|(t, _)| *t)
    }

    /// `hole 2`; the first time, `hole 2 at (x, y, z) m` and `(true hole 4)` where it differs.
    pub fn of_vision(&mut self, vision_hole: u32) -> String {
        let name = hole_name(vision_hole);
        if !self.introduced.insert(vision_hole) {
            return name;
        }
        let mut full = match self.vision.get(&vision_hole) {
            Some(p) => format!("{name} at {}", point_m(*p)),
            None => name,
        };
        if let Some(t) = self.true_hole(vision_hole).filter(|t| *t != vision_hole) {
            full += &format!(" (true hole {t})");
        }
        full
    }

    /// The name of the true hole `true_hole`: its vision hole's, or `true hole 4 (not seen by
    /// vision yet)`.
    pub fn of_true(&mut self, true_hole: u32) -> String {
        match self.vision_hole(true_hole) {
            Some(v) => self.of_vision(v),
            None => format!("true hole {true_hole} (not seen by vision yet)"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;

    fn truth(holes: &[(u32, [f64; 3])]) -> WorldTruth {
        let mut w = WorldTruth::zeroed();
        w.hole_count = holes.len() as u32;
        for (row, (id, p)) in w.holes.iter_mut().zip(holes) {
            row.id = *id;
            row.position = *p;
        }
        w
    }

    fn table(holes: &[(u32, [f64; 3])]) -> ScrewTable {
        let mut t = ScrewTable::zeroed();
        t.hole_count = holes.len() as u32;
        for (row, (id, p)) in t.holes.iter_mut().zip(holes) {
            row.id = *id;
            row.base_position = *p;
        }
        t
    }

    #[test]
    fn a_screw_is_named_by_vision_with_its_place_and_true_hole_once() {
        let mut names = ScrewNames::default();
        names.on_truth(&truth(&[(0, [0.35, -0.6, 0.72]), (4, [0.45, -0.6, 0.70])]));
        // Vision found them in another order, a few millimetres off.
        names.on_table(&table(&[
            (2, [0.452, -0.6, 0.703]),
            (5, [0.351, -0.6, 0.726]),
        ]));
        assert_eq!(names.vision_hole(4), Some(2));
        assert_eq!(names.true_hole(5), Some(0));
        assert_eq!(
            names.of_true(4),
            "hole 2 at (0.452, -0.600, 0.703) m (true hole 4)"
        );
        assert_eq!(names.of_vision(2), "hole 2");
        assert_eq!(names.of_true(4), "hole 2");
    }

    #[test]
    fn a_hole_vision_has_not_seen_or_that_lies_between_two_true_holes_stays_unmatched() {
        let mut names = ScrewNames::default();
        names.on_truth(&truth(&[(0, [0.30, -0.6, 0.7]), (1, [0.40, -0.6, 0.7])]));
        assert_eq!(names.of_true(1), "true hole 1 (not seen by vision yet)");
        // 7 cm from both: no match (the radius is half the 10 cm spacing).
        names.on_table(&table(&[(3, [0.35, -0.6, 0.75])]));
        assert_eq!(names.vision_hole(0), None);
        assert_eq!(names.vision_hole(1), None);
        // The same ids need no true hole in brackets.
        names.on_table(&table(&[(1, [0.401, -0.6, 0.7])]));
        assert_eq!(names.of_vision(1), "hole 1 at (0.401, -0.600, 0.700) m");
    }
}
