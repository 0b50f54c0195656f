//! The hole table in frame B (paper, IV-B: "a history of holes is kept"): detections matched
//! frame to frame by nearest neighbour in B, stable ids, insertion by NCC, occlusion by the tool,
//! tightened holes from the controller.
//!
//! - **Matching.** A detection joins the nearest unclaimed hole within one hole diameter (in B).
//!   A scenario grid has a pitch of at least two diameters (`shared_types::scenario`), so a
//!   detection within one diameter of a hole is more than one diameter from every other hole.
//! - **Drift.** A coarse E_T_C puts every hole off in B by a bias that changes as the camera
//!   turns ([`crate::drift`]). Each hole keeps a map position; each image fits the affine map
//!   from the map to its measured empty holes, and every hole it does not measure (out of
//!   view, occluded, holding a screw) is placed where this view would measure it. So a hole
//!   back in view is looked for where it now appears, and the screw SA servoes onto is where
//!   the current image would put it, not where an earlier view did.
//! - **New holes** start tentative and get an id once seen in two consecutive frames, so a speck
//!   of noise never becomes a hole. A detection nearer than 1.5 diameters to a known hole never
//!   starts one (a screw's shaft can split or shift a hole's blob).
//! - **Out of view** a hole keeps its last position, state and image point.
//! - **Insertion** (see [`InsertionRule`]): the hole patch's NCC with the previous image drops
//!   below the threshold *and* the hole got brighter, in two consecutive images (so a single
//!   noisy frame or a lighting change never inserts a screw; detection comes one frame late).
//!   A hole that reappears (from occlusion or from outside the image) is compared with its
//!   last empty look, but only where the detector could have found it: near the image border
//!   an empty hole goes undetected too.
//! - **A screw already in place** when its hole is first judged has no empty look of its own
//!   to compare with. It is compared with its peers instead: the other empty holes judged in
//!   the same image (or, when it is alone, in the last image that had any). A hole clearly
//!   brighter than they are, in two consecutive images, holds a screw. With no peer ever seen
//!   the first look is taken as empty (a miss, never a false insertion).
//! - **Position.** An empty hole's position follows its detections; once a screw is in, the
//!   screw spoils the blob, so the position is frozen and the image point is predicted from it.

use crate::detect::Detection;
use crate::drift::{FitRule, ViewDrift};
use crate::geometry::{Footprint, ToolHull, View};
use crate::patch::{GreyImage, Patch, Spot, PATCH_DIAMETERS};
use nalgebra::{Vector2, Vector3};
use shared_types::samples::{HoleState, MAX_HOLES};

/// Tentative plus confirmed tracks held at most.
const MAX_TRACKS: usize = 2 * MAX_HOLES;
/// No new hole starts within this many hole diameters of a known one.
const NEW_HOLE_EXCLUSION: f64 = 1.5;

/// What a hole holds, whatever the camera sees of it now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Content {
    /// No screw.
    Empty,
    /// A screw went in at the image with this sequence number.
    Inserted {
        /// `image_sequence` of the image that confirmed the insertion.
        since: u64,
    },
    /// The controller tightened it (never a target again).
    Tightened,
}

/// The parts vision looks for (`[vision]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Parts {
    /// Hole diameter [m].
    pub hole_diameter_m: f64,
    /// Screw diameter [m].
    pub screw_diameter_m: f64,
    /// Tip height over the flank [m].
    pub screw_protrusion_m: f64,
}

/// When a patch change counts as a new screw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InsertionRule {
    /// NCC below this is a change (`[vision] ncc_threshold`).
    pub ncc_threshold: f64,
    /// The hole's relative brightness must rise by at least this fraction of its darkness
    /// (`1 - level`): a quarter of the area fraction a screw's tip covers head-on,
    /// `(d_screw/d_hole)^2 / 4` (seen obliquely, the shaft covers more of the hole but may be
    /// darker than the tip).
    pub min_brightening: f64,
}

impl InsertionRule {
    fn brightened(&self, reference: f64, now: f64) -> bool {
        self.rose(1.0, reference, now)
    }

    /// `now` is brighter than `reference` by `times` the rise.
    fn rose(&self, times: f64, reference: f64, now: f64) -> bool {
        now - reference >= times * self.min_brightening * (1.0 - reference).max(0.1)
    }

    /// Four times the rise, the whole area fraction a screw's tip covers head-on: for looks
    /// from different viewpoints, with no NCC between them, whose levels differ even for an
    /// unchanged hole (the tool beside it, a prediction off under a coarse calibration).
    fn much_brighter(&self, reference: f64, now: f64) -> bool {
        self.rose(4.0, reference, now)
    }

    /// Twice the rise, half the tip's area fraction: against other holes of the same image,
    /// whose levels differ from this hole's by viewing angle and blur but not by lighting or
    /// calibration (a different viewpoint is what [`Self::much_brighter`] allows for).
    fn brighter_than_peers(&self, peers: f64, now: f64) -> bool {
        self.rose(2.0, peers, now)
    }
}

/// What a suspected change is measured against.
// Inline in its track like the `Option<Patch>` it replaced: boxing it would allocate per frame.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
enum Baseline {
    /// The patch of the image before the change.
    Previous(Patch),
    /// The hole's last empty look, from another viewpoint.
    LastEmpty,
    /// The level of the empty holes around it (a hole judged for the first time).
    Peers,
}

/// A change seen once, waiting for the next image to confirm it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Suspect {
    /// What the change is measured against.
    baseline: Baseline,
    /// The level before the change (or of the peers).
    level: f64,
}

/// One hole of the table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Track {
    /// Stable id, or `None` while tentative.
    pub id: Option<u32>,
    /// Centre in B as the current image sees it [m].
    pub base_position: Vector3<f64>,
    /// Centre in the table's map frame ([`crate::drift`]) [m].
    map_position: Vector3<f64>,
    /// Last image point [px].
    pub image_point: Vector2<f64>,
    /// Projected hole diameter at the last look [px].
    pub diameter_px: f64,
    /// What it holds.
    pub content: Content,
    /// The tool covers it in the current image.
    pub occluded: bool,
    /// NCC of its patch with the previous image (1 when not judged).
    pub correlation: f64,
    /// Brightness of its screw region over the flank's at the last judged look.
    pub level: f64,
    /// Its patch in the previous image, if judged there.
    previous: Option<Patch>,
    /// Its relative brightness at its last empty look.
    empty_level: Option<f64>,
    /// Back in view and not yet compared with its last empty look where it could have been
    /// detected.
    returning: bool,
    /// A fresh look in this image (the first where it could have been detected, ever or since
    /// it came back): waits for the comparisons at the end of the image.
    fresh_look: bool,
    /// Judged in this image.
    judged: bool,
    suspect: Option<Suspect>,
    hits: u32,
    matched: bool,
    /// Its detection is one of this image's drift-fit pairs.
    fitted: bool,
}

impl Track {
    fn new(d: &Detection, drift: &ViewDrift) -> Track {
        Track {
            id: None,
            base_position: d.base_position,
            map_position: drift.invert(&d.base_position).unwrap_or(d.base_position),
            image_point: d.image_point,
            diameter_px: d.footprint.diameter,
            content: Content::Empty,
            occluded: false,
            correlation: 1.0,
            level: 0.0,
            previous: None,
            empty_level: None,
            returning: false,
            fresh_look: false,
            judged: false,
            suspect: None,
            hits: 1,
            matched: true,
            fitted: false,
        }
    }

    /// True when a detection of this image joined it.
    pub fn detected(&self) -> bool {
        self.matched
    }

    /// Its detection in this image measures the drift: an empty hole that the tool does not
    /// cover, that does not look as if a screw were going in, and that has been judged empty
    /// since it came (back) into view (a screw put in while the camera looked away shows first
    /// near the border, where it is not judged yet). Each of these spoils the blob's centroid by
    /// a millimetre or more. Such a hole still follows its own detection, which its patch
    /// comparisons need, but never places the others.
    fn measured(&self) -> bool {
        self.matched
            && self.content == Content::Empty
            && self.suspect.is_none()
            && !self.occluded
            && !self.returning
    }

    /// The state published for it.
    pub fn state(&self) -> HoleState {
        match (self.content, self.occluded) {
            (Content::Tightened, _) => HoleState::Tightened,
            (_, true) => HoleState::Occluded,
            (Content::Inserted { .. }, false) => HoleState::Inserted,
            (Content::Empty, false) => HoleState::Empty,
        }
    }
}

/// What the tracker needs from one image besides the detections.
#[derive(Debug, Clone, Copy)]
pub struct FrameContext<'a> {
    /// The image's camera model.
    pub view: &'a View,
    /// Half-resolution frame.
    pub half: GreyImage<'a>,
    /// The tool's silhouette.
    pub tool: &'a ToolHull,
    /// Sequence of the image.
    pub image_sequence: u64,
    /// Bit i: hole id i was tightened.
    pub tightened_mask: u64,
}

/// The hole table and its matching state.
#[derive(Debug, Clone)]
pub struct Tracker {
    parts: Parts,
    rule: InsertionRule,
    tracks: Vec<Track>,
    next_id: u32,
    pairs: Vec<(f64, usize, usize)>,
    claimed: Vec<bool>,
    /// The map-to-view drift of the last image.
    drift: ViewDrift,
    /// This image's (map, measured) positions of matched empty holes.
    fit_pairs: Vec<(Vector3<f64>, Vector3<f64>)>,
    /// Scratch for the drift fit's medians.
    fit_scratch: [Vec<f64>; 3],
    /// Scratch for the peers' levels.
    peer_levels: Vec<f64>,
    /// The empty holes' level in the last image that judged any.
    peer_level: Option<f64>,
    patch: Patch,
}

impl Tracker {
    /// An empty table for `parts`.
    pub fn new(parts: Parts, rule: InsertionRule) -> Tracker {
        Tracker {
            parts,
            rule,
            tracks: Vec::with_capacity(MAX_TRACKS),
            next_id: 0,
            pairs: Vec::with_capacity(MAX_TRACKS * crate::detect::MAX_DETECTIONS),
            claimed: Vec::with_capacity(crate::detect::MAX_DETECTIONS),
            drift: ViewDrift::default(),
            fit_pairs: Vec::with_capacity(MAX_TRACKS),
            fit_scratch: std::array::from_fn(|_| Vec::with_capacity(MAX_TRACKS)),
            peer_levels: Vec::with_capacity(MAX_TRACKS),
            peer_level: None,
            patch: Patch::default(),
        }
    }

    /// The holes with an id (in no particular order).
    pub fn holes(&self) -> impl Iterator<Item = &Track> {
        self.tracks.iter().filter(|t| t.id.is_some())
    }

    /// Folds one image's detections into the table.
    pub fn update(&mut self, detections: &[Detection], ctx: &FrameContext<'_>) {
        let previous = self.drift;
        self.associate(detections);
        self.follow_drift(&previous);
        self.tracks.retain(|t| t.id.is_some() || t.matched);
        self.start_new(detections);
        for i in 0..self.tracks.len() {
            self.refresh(i, ctx);
        }
        self.judge_fresh_looks();
        // A hole whose detection entered this image's fit turned out to be covered by the tool,
        // back in view, or changing (a screw going in): fit again without it, so its spoiled centroid does
        // not set the drift that places every hole not measured (and whose slopes stay while
        // the next images measure too few holes to fit their own).
        if self.tracks.iter().any(|t| t.fitted && !t.measured()) {
            for t in self.tracks.iter_mut() {
                t.fitted &= t.measured();
            }
            self.follow_drift(&previous);
        }
        for t in self.tracks.iter_mut() {
            if let Some(id) = t.id {
                if id < 64 && ctx.tightened_mask & (1 << id) != 0 {
                    t.content = Content::Tightened;
                }
            }
        }
    }

    /// Greedy nearest-neighbour assignment within the gate.
    fn associate(&mut self, detections: &[Detection]) {
        let gate = self.parts.hole_diameter_m;
        self.pairs.clear();
        for (ti, t) in self.tracks.iter().enumerate() {
            for (di, d) in detections.iter().enumerate() {
                let dist = (t.base_position - d.base_position).norm();
                if dist < gate {
                    self.pairs.push((dist, ti, di));
                }
            }
        }
        self.pairs.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        self.claimed.clear();
        self.claimed.resize(detections.len(), false);
        for t in self.tracks.iter_mut() {
            t.matched = false;
            t.fitted = false;
        }
        self.fit_pairs.clear();
        for &(_, ti, di) in &self.pairs {
            let t = &mut self.tracks[ti];
            if t.matched || self.claimed[di] {
                continue;
            }
            t.matched = true;
            self.claimed[di] = true;
            let d = &detections[di];
            if t.content == Content::Empty {
                t.base_position = d.base_position;
            }
            t.fitted = t.measured();
            t.hits += 1;
            if t.id.is_none() && self.next_id < MAX_HOLES as u32 {
                t.id = Some(self.next_id);
                self.next_id += 1;
            }
        }
    }

    /// Fits this image's drift from `previous` to the holes it measured, and places every
    /// hole it did not measure accordingly.
    fn follow_drift(&mut self, previous: &ViewDrift) {
        let rule = FitRule {
            // A detection is matched within a diameter; a wrong match is off by more than a
            // radius from the others' common shift.
            inlier_radius: self.parts.hole_diameter_m / 2.0,
            min_spread: self.parts.hole_diameter_m,
        };
        self.fit_pairs.clear();
        for t in self.tracks.iter().filter(|t| t.fitted) {
            self.fit_pairs.push((t.map_position, t.base_position));
        }
        self.drift = ViewDrift::fit(&self.fit_pairs, previous, &rule, &mut self.fit_scratch)
            .unwrap_or(*previous);
        for t in self.tracks.iter_mut() {
            if !(t.matched && t.content == Content::Empty) {
                t.base_position = self.drift.apply(&t.map_position);
            }
        }
    }

    fn start_new(&mut self, detections: &[Detection]) {
        let exclusion = NEW_HOLE_EXCLUSION * self.parts.hole_diameter_m;
        for (di, d) in detections.iter().enumerate() {
            if self.claimed[di] || self.tracks.len() == MAX_TRACKS {
                continue;
            }
            let near_known = self
                .tracks
                .iter()
                .any(|t| (t.base_position - d.base_position).norm() < exclusion);
            if !near_known {
                self.tracks.push(Track::new(d, &self.drift));
            }
        }
    }

    /// Fresh looks against the hole's last empty look and against its peers: the lower
    /// median level of the empty holes of this image that were judged empty before and are
    /// no fresh look themselves, or, with none, the last image's. Before any such image (the
    /// first images of a run, where every hole is fresh) it is the lower median of every
    /// empty hole judged, when there are two or more: a screw only brightens a hole, so the
    /// screws are the minority it skips.
    fn judge_fresh_looks(&mut self) {
        let empty = |t: &&Track| t.judged && t.content == Content::Empty;
        self.peer_levels.clear();
        self.peer_levels.extend(
            self.tracks
                .iter()
                .filter(empty)
                .filter(|t| t.empty_level.is_some() && !t.fresh_look)
                .map(|t| t.level),
        );
        if self.peer_levels.is_empty() && self.peer_level.is_none() {
            self.peer_levels
                .extend(self.tracks.iter().filter(empty).map(|t| t.level));
            if self.peer_levels.len() < 2 {
                self.peer_levels.clear();
            }
        }
        if !self.peer_levels.is_empty() {
            self.peer_levels.sort_unstable_by(f64::total_cmp);
            self.peer_level = Some(self.peer_levels[(self.peer_levels.len() - 1) / 2]);
        }
        let rule = &self.rule;
        for t in self.tracks.iter_mut().filter(|t| t.fresh_look) {
            t.fresh_look = false;
            let own = t
                .empty_level
                .filter(|&e| rule.much_brighter(e, t.level))
                .map(|e| (Baseline::LastEmpty, e));
            let peers = self
                .peer_level
                .filter(|&p| rule.brighter_than_peers(p, t.level))
                .map(|p| (Baseline::Peers, p));
            match own.or(peers) {
                Some((baseline, level)) => t.suspect = Some(Suspect { baseline, level }),
                None => t.empty_level = Some(t.level),
            }
        }
    }

    /// Image point, occlusion, correlation and insertion of track `i` in this image.
    fn refresh(&mut self, i: usize, ctx: &FrameContext<'_>) {
        let t = &mut self.tracks[i];
        t.judged = false;
        let Some((spot, footprint)) = locate(&t.base_position, &self.parts, ctx.view) else {
            forget_look(t); // out of view: keep the last state
            return;
        };
        t.image_point = spot.hole;
        t.diameter_px = spot.hole_diameter;
        // Occluded when the tool touches any part of the patch.
        let reach = PATCH_DIAMETERS * spot.hole_diameter * core::f64::consts::FRAC_1_SQRT_2
            + (spot.tip - spot.hole).norm();
        t.occluded = ctx.tool.signed_distance(&spot.hole) < reach;
        if t.occluded || t.id.is_none() || self.patch.sample(&ctx.half, &spot).is_err() {
            forget_look(t);
            return;
        }
        // Within the matching gate (a hole diameter) of where it is predicted, as the
        // prediction itself may be off by that much.
        let detectable = crate::detect::detectable(spot.hole, &footprint, spot.hole_diameter);
        judge(t, &self.patch, &self.rule, ctx.image_sequence, detectable);
    }
}

/// Where the hole at `B_X` and a screw tip in it appear, if the hole is in the image.
pub fn spot_of(b_x: &Vector3<f64>, parts: &Parts, view: &View) -> Option<Spot> {
    locate(b_x, parts, view).map(|(spot, _)| spot)
}

/// [`spot_of`] with the hole's projected footprint, which it is computed from.
fn locate(b_x: &Vector3<f64>, parts: &Parts, view: &View) -> Option<(Spot, Footprint)> {
    let hole = view.project(b_x).filter(in_image)?;
    let tip_b = b_x + view.flank_normal() * parts.screw_protrusion_m;
    let tip = view.project(&tip_b)?;
    let footprint = view.footprint(b_x, parts.hole_diameter_m)?;
    let hole_diameter = footprint.diameter;
    let spot = Spot {
        hole,
        tip,
        hole_diameter,
        screw_diameter: hole_diameter * parts.screw_diameter_m / parts.hole_diameter_m,
    };
    Some((spot, footprint))
}

/// The hole was not judged in this image: the next judgement starts afresh, as a hole back in
/// view (whose detections place no other hole until then).
fn forget_look(t: &mut Track) {
    t.returning = true;
    t.previous = None;
    t.suspect = None;
    t.correlation = 1.0;
}

/// NCC with the previous image, and the two-image insertion rule.
fn judge(t: &mut Track, now: &Patch, rule: &InsertionRule, sequence: u64, detectable: bool) {
    let level = now.hole_level();
    t.level = level;
    t.judged = true;
    t.correlation = t.previous.as_ref().map_or(1.0, |p| p.ncc(now));
    t.returning |= t.previous.is_none();
    if t.content == Content::Empty {
        t.suspect = match t.suspect.take() {
            Some(s) => {
                if s.confirmed_by(now, level, detectable, rule) {
                    t.content = Content::Inserted { since: sequence };
                }
                None
            }
            None => changed_since_previous(t, level, rule),
        };
        // Only a look where an empty hole would have been detected is a reference: near the
        // border a screw may already be in a hole that came into view. A fresh look waits for
        // the comparisons at the end of the image ([`Tracker::judge_fresh_looks`]).
        if t.content == Content::Empty && t.suspect.is_none() && detectable {
            if t.returning || t.empty_level.is_none() {
                t.fresh_look = true;
            } else {
                t.empty_level = Some(level);
            }
        }
    }
    t.returning &= !detectable;
    t.previous = Some(*now);
}

/// A first sign of a screw between two images: the NCC with the previous image dropped and
/// the region got brighter.
fn changed_since_previous(t: &Track, level: f64, rule: &InsertionRule) -> Option<Suspect> {
    let prev = t.previous.as_ref()?;
    let prev_level = prev.hole_level();
    (t.correlation < rule.ncc_threshold && rule.brightened(prev_level, level)).then_some(Suspect {
        baseline: Baseline::Previous(*prev),
        level: prev_level,
    })
}

impl Suspect {
    /// The next image still shows the change.
    fn confirmed_by(
        &self,
        now: &Patch,
        level: f64,
        detectable: bool,
        rule: &InsertionRule,
    ) -> bool {
        match &self.baseline {
            Baseline::Previous(r) => {
                r.ncc(now) < rule.ncc_threshold && rule.brightened(self.level, level)
            }
            Baseline::LastEmpty => detectable && rule.much_brighter(self.level, level),
            Baseline::Peers => detectable && rule.brighter_than_peers(self.level, level),
        }
    }
}

pub use shared_types::samples::in_image;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::View;
    use crate::testing::view_facing_flank;
    use shared_types::samples::{IMAGE_HEIGHT, IMAGE_WIDTH};

    const HOLE: f64 = 0.008;

    fn tracker() -> Tracker {
        let parts = Parts {
            hole_diameter_m: HOLE,
            screw_diameter_m: 0.004,
            screw_protrusion_m: 0.02,
        };
        let rule = InsertionRule {
            ncc_threshold: 0.6,
            min_brightening: 0.0625,
        };
        Tracker::new(parts, rule)
    }

    /// Detections of the true holes `truth` as a miscalibrated camera sees them: each off by
    /// `bias` in B.
    fn seen(view: &View, truth: &[Vector3<f64>], bias: Vector3<f64>) -> Vec<Detection> {
        truth
            .iter()
            .map(|b| {
                let b_x = b + bias;
                Detection {
                    image_point: view.project(&b_x).unwrap(),
                    base_position: b_x,
                    footprint: view.footprint(&b_x, HOLE).unwrap(),
                }
            })
            .collect()
    }

    fn step(tracker: &mut Tracker, view: &View, detections: &[Detection], sequence: u64) {
        // A flat grey frame: every patch correlates perfectly, nothing is ever inserted.
        let pixels = vec![128u8; IMAGE_WIDTH / 2 * IMAGE_HEIGHT / 2];
        step_on(tracker, view, &pixels, detections, sequence);
    }

    fn position_of(tracker: &Tracker, id: u32) -> Vector3<f64> {
        tracker
            .holes()
            .find(|t| t.id == Some(id))
            .unwrap()
            .base_position
    }

    #[test]
    fn a_hole_out_of_sight_moves_with_the_drift_of_the_holes_seen() {
        let view = view_facing_flank(0.25, 0.0, 0.7);
        let truth: Vec<Vector3<f64>> = (0..4)
            .map(|i| Vector3::new(-0.045 + 0.03 * i as f64, -0.6, 0.7))
            .collect();
        let mut t = tracker();
        let first = Vector3::new(0.012, 0.0, -0.009);
        for k in 0..3 {
            step(&mut t, &view, &seen(&view, &truth, first), k);
        }
        let id_of_first = t
            .holes()
            .find(|h| (h.base_position - (truth[0] + first)).norm() < 1e-9)
            .and_then(|h| h.id)
            .unwrap();
        // The camera turns: the bias drifts by 6 mm (3/4 of the gate) while hole 0 is unseen.
        let mut bias = first;
        for k in 3..15 {
            bias += Vector3::new(0.0005, 0.0, 0.0);
            step(&mut t, &view, &seen(&view, &truth[1..], bias), k);
        }
        let drifted = position_of(&t, id_of_first);
        assert!(
            (drifted - (truth[0] + bias)).norm() < 1e-9,
            "hole 0 at {drifted}, seen now at {}",
            truth[0] + bias
        );
        // Back in view 6 mm further, it is still the same hole: no new id, no second row.
        step(&mut t, &view, &seen(&view, &truth, bias), 15);
        assert_eq!(t.holes().count(), 4);
        assert!(t.holes().all(|h| h.detected()));
    }

    #[test]
    fn one_wrong_detection_does_not_drag_the_table() {
        let view = view_facing_flank(0.25, 0.0, 0.7);
        let truth: Vec<Vector3<f64>> = (0..5)
            .map(|i| Vector3::new(-0.06 + 0.03 * i as f64, -0.6, 0.7))
            .collect();
        let mut t = tracker();
        for k in 0..3 {
            step(&mut t, &view, &seen(&view, &truth, Vector3::zeros()), k);
        }
        // Holes 0-3 seen where they were, hole 4 seen 7 mm off (a screw shaft splitting its
        // blob, say): the median shift is zero, so the rest of the table stays put.
        let mut detections = seen(&view, &truth[..4], Vector3::zeros());
        detections.extend(seen(&view, &truth[4..], Vector3::new(0.007, 0.0, 0.0)));
        let before: Vec<Vector3<f64>> = (0..5).map(|id| position_of(&t, id)).collect();
        step(&mut t, &view, &detections[..4], 3);
        step(&mut t, &view, &detections, 4);
        for (id, b) in before.iter().enumerate().take(4) {
            assert!((position_of(&t, id as u32) - b).norm() < 1e-9);
        }
    }

    /// The half-resolution frame of a textured flank with the holes of `holes` (position,
    /// level of the hole against the flank) drawn where `view` sees them.
    fn frame_with(view: &View, holes: &[(Vector3<f64>, f64)]) -> Vec<u8> {
        use crate::testing::{bytes, disc, textured_flank};
        let flank = 180.0;
        let mut img = textured_flank(flank, 2.0, 7);
        for (b_x, level) in holes {
            let p = view.project(b_x).filter(in_image);
            if let (Some(p), Some(fp)) = (p, view.footprint(b_x, HOLE)) {
                disc(&mut img, p.x, p.y, fp.diameter / 2.0, flank * level);
            }
        }
        let mut half = opencv::core::Mat::default();
        opencv::imgproc::pyr_down_def(&img, &mut half).unwrap();
        bytes(&half).to_vec()
    }

    fn step_on(
        tracker: &mut Tracker,
        view: &View,
        pixels: &[u8],
        detections: &[Detection],
        k: u64,
    ) {
        step_under(tracker, view, pixels, detections, k, &ToolHull::default());
    }

    fn step_under(
        tracker: &mut Tracker,
        view: &View,
        pixels: &[u8],
        detections: &[Detection],
        k: u64,
        tool: &ToolHull,
    ) {
        let ctx = FrameContext {
            view,
            half: GreyImage {
                pixels,
                width: IMAGE_WIDTH / 2,
                height: IMAGE_HEIGHT / 2,
                stride: IMAGE_WIDTH / 2,
            },
            tool,
            image_sequence: k,
            tightened_mask: 0,
        };
        tracker.update(detections, &ctx);
    }

    #[test]
    fn a_hole_the_tool_covers_does_not_move_the_others() {
        let view = view_facing_flank(0.25, 0.0, 0.7);
        let truth: Vec<Vector3<f64>> = (0..6)
            .map(|i| {
                Vector3::new(
                    -0.04 + 0.04 * (i % 3) as f64,
                    -0.6,
                    0.68 + 0.04 * (i / 3) as f64,
                )
            })
            .collect();
        let mut t = tracker();
        let pixels = vec![128u8; IMAGE_WIDTH / 2 * IMAGE_HEIGHT / 2];
        for k in 0..3 {
            step(&mut t, &view, &seen(&view, &truth, Vector3::zeros()), k);
        }
        let before: Vec<Vector3<f64>> = (0..6).map(|id| position_of(&t, id)).collect();
        // The tool's edge crosses hole 4: its blob's centroid moves 1.5 mm.
        let covered = view.project(&truth[4]).unwrap();
        let mut tool = ToolHull::default();
        for (i, (dx, dy)) in [(-6.0, -6.0), (6.0, -6.0), (6.0, 6.0), (-6.0, 6.0)]
            .iter()
            .enumerate()
        {
            tool.points[i] = covered + Vector2::new(*dx, *dy);
        }
        tool.len = 4;
        let mut detections = seen(&view, &truth, Vector3::zeros());
        detections[4] = seen(&view, &truth[4..5], Vector3::new(0.0015, 0.0, 0.0))[0];
        for k in 3..6 {
            step_under(&mut t, &view, &pixels, &detections, k, &tool);
            for (id, b) in before.iter().enumerate().filter(|(id, _)| *id != 4) {
                let now = position_of(&t, id as u32);
                assert!(
                    (now - b).norm() < 1e-9,
                    "hole {id} moved {} m",
                    (now - b).norm()
                );
            }
        }
    }

    /// (true position, content) of every hole of the table whose position is within a radius
    /// of one of `truth`.
    fn contents(tracker: &Tracker, truth: &[Vector3<f64>]) -> Vec<Option<Content>> {
        truth
            .iter()
            .map(|b| {
                tracker
                    .holes()
                    .find(|t| (t.base_position - b).norm() < HOLE / 2.0)
                    .map(|t| t.content)
            })
            .collect()
    }

    const EMPTY_LEVEL: f64 = 0.15;
    /// What a screw's tip and shaft make of a hole's level: the rendered frames measure 0.35
    /// to 0.55; this one is too dim for a hole's own last empty look (four times the rise),
    /// but not for its peers (twice).
    const SCREWED_LEVEL: f64 = 0.33;

    /// The holes of `truth` that `view` sees in its image.
    fn in_view(view: &View, truth: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
        truth
            .iter()
            .filter(|b| view.project(b).is_some_and(|p| in_image(&p)))
            .copied()
            .collect()
    }

    fn row(n: usize, pitch: f64) -> Vec<Vector3<f64>> {
        (0..n)
            .map(|i| Vector3::new((i as f64 - (n - 1) as f64 / 2.0) * pitch, -0.6, 0.7))
            .collect()
    }

    /// The contents of `truth`'s holes after four images of `drawn` from a still camera.
    fn contents_after_still_frames(
        view: &View,
        truth: &[Vector3<f64>],
        drawn: &[(Vector3<f64>, f64)],
    ) -> Vec<Option<Content>> {
        let pixels = frame_with(view, drawn);
        let mut t = tracker();
        for k in 0..4 {
            step_on(
                &mut t,
                view,
                &pixels,
                &seen(view, truth, Vector3::zeros()),
                k,
            );
        }
        contents(&t, truth)
    }

    #[test]
    fn a_screw_in_place_before_the_first_look_is_inserted_and_its_peers_stay_empty() {
        let view = view_facing_flank(0.25, 0.0, 0.7);
        let truth = row(4, 0.04);
        let drawn: Vec<_> = truth
            .iter()
            .enumerate()
            .map(|(i, b)| (*b, if i == 2 { SCREWED_LEVEL } else { EMPTY_LEVEL }))
            .collect();
        let c = contents_after_still_frames(&view, &truth, &drawn);
        assert!(matches!(c[2], Some(Content::Inserted { .. })), "{c:?}");
        for i in [0, 1, 3] {
            assert_eq!(c[i], Some(Content::Empty), "hole {i}: {c:?}");
        }
    }

    #[test]
    fn a_lone_hole_with_no_peer_is_never_called_inserted_at_first_sight() {
        let view = view_facing_flank(0.25, 0.0, 0.7);
        let truth = row(1, 0.04);
        let c = contents_after_still_frames(&view, &truth, &[(truth[0], SCREWED_LEVEL)]);
        assert_eq!(c, vec![Some(Content::Empty)]);
    }

    #[test]
    fn a_screw_put_in_while_its_hole_was_out_of_the_image_is_inserted_when_it_returns() {
        let truth = row(6, 0.05);
        let empty: Vec<_> = truth.iter().map(|b| (*b, EMPTY_LEVEL)).collect();
        let mut screwed = empty.clone();
        screwed[0].1 = SCREWED_LEVEL;
        let (home, away) = (
            view_facing_flank(0.25, 0.0, 0.7),
            view_facing_flank(0.25, 0.2, 0.7),
        );
        assert!(away.project(&truth[0]).is_none_or(|p| !in_image(&p)));
        let in_view = |view: &View| in_view(view, &truth);
        let mut t = tracker();
        let mut k = 0;
        let mut run = |t: &mut Tracker, view: &View, holes: &[(Vector3<f64>, f64)], n: usize| {
            let pixels = frame_with(view, holes);
            for _ in 0..n {
                step_on(
                    t,
                    view,
                    &pixels,
                    &seen(view, &in_view(view), Vector3::zeros()),
                    k,
                );
                k += 1;
            }
        };
        run(&mut t, &home, &empty, 3);
        run(&mut t, &away, &empty, 2);
        // The screw goes in while the camera looks away.
        run(&mut t, &away, &screwed, 2);
        run(&mut t, &home, &screwed, 3);
        let c = contents(&t, &truth);
        assert!(matches!(c[0], Some(Content::Inserted { .. })), "{c:?}");
        assert!(c[1..].iter().all(|c| *c == Some(Content::Empty)), "{c:?}");
    }

    /// Two rows; the camera looks away from hole 0 (upper row) and back, to where hole 0 sits
    /// by the image's edge. There its blob is off by 1.5 mm (a screw went in meanwhile) and only
    /// the lower row is seen besides: the upper row's other holes must stay where they were.
    #[test]
    fn a_hole_back_in_view_does_not_move_the_others() {
        let mut truth = row(6, 0.05);
        truth.extend(
            row(6, 0.05)
                .iter()
                .map(|b| b + Vector3::new(0.0, 0.0, -0.04)),
        );
        let (home, away) = (
            view_facing_flank(0.25, 0.0, 0.68),
            view_facing_flank(0.25, 0.2, 0.68),
        );
        assert!(away.project(&truth[0]).is_none_or(|p| !in_image(&p)));
        let in_view = |view: &View| in_view(view, &truth);
        let pixels = vec![128u8; IMAGE_WIDTH / 2 * IMAGE_HEIGHT / 2];
        let mut t = tracker();
        for k in 0..3 {
            step_on(
                &mut t,
                &home,
                &pixels,
                &seen(&home, &in_view(&home), Vector3::zeros()),
                k,
            );
        }
        let id_of = |t: &Tracker, b: &Vector3<f64>| {
            t.holes()
                .find(|h| (h.base_position - b).norm() < 1e-9)
                .and_then(|h| h.id)
                .unwrap()
        };
        let upper: Vec<u32> = truth[..6].iter().map(|b| id_of(&t, b)).collect();
        let before: Vec<Vector3<f64>> = upper.iter().map(|&id| position_of(&t, id)).collect();
        for k in 3..5 {
            step_on(
                &mut t,
                &away,
                &pixels,
                &seen(&away, &in_view(&away), Vector3::zeros()),
                k,
            );
        }
        // Back, with hole 0 a few pixels inside the image's left edge: seen, not yet judged.
        let edge = view_facing_flank(0.25, truth[0].x + 0.141, 0.68);
        let u = edge.project(&truth[0]).unwrap().x;
        assert!((5.0..30.0).contains(&u), "hole 0 at u = {u}");
        let mut back = seen(&edge, &in_view(&edge)[..], Vector3::zeros());
        back.retain(|d| d.base_position.z < 0.69);
        back.push(seen(&edge, &truth[..1], Vector3::new(0.0015, 0.0, 0.0))[0]);
        for k in 5..8 {
            step_on(&mut t, &edge, &pixels, &back, k);
        }
        for (id, b) in upper.iter().zip(&before).skip(1) {
            let now = position_of(&t, *id);
            assert!(
                (now - b).norm() < 1e-9,
                "hole {id} moved {} m",
                (now - b).norm()
            );
        }
    }
}
