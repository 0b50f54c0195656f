//! Looking over where the operator worked: the paper assumes the camera watches the
//! hand's hole, which fails when the operator inserts a screw while the arm is busy elsewhere
//! (SA, CT) or while it lags a noisy hand. Such a screw would never be seen.
//!
//! - The hand leaves a *place* where it stayed (within [`LookOver::radius_m`] of a running
//!   mean) for `look_over_stay_s`, remembered when it leaves or is lost. A place is where the
//!   operator worked, not where the hand passed or a wrong track flickered.
//! - A place is *looked over* once vision has published `look_over_images` hole tables of
//!   images captured after the hand left, each from a camera pose (forward kinematics of the
//!   table's `q_at_capture`) that sees the place about where HA puts the hand, and each
//!   with a hole within twice the radius that the tool does not occlude. That is what vision
//!   needs to judge a hole it sees afresh (two detections, then a confirmed suspect).
//! - With no screw to serve and no hand, the supervisor sends the arm towards the newest place
//!   not in view that lies near a hole vision has reported (the holes the operator worked
//!   near; a wrong track on a head or a bystander lies near none), as HA to a point
//!   ([`TransitionReason::LookOver`]). A place is given up after
//!   `look_over_s` of looking; `look_over_s = 0` turns the look-over off.
//!
//! The radius is half the flank distance, at the HA depth, from where HA puts the hand in the
//! image (`controller.hand_in_camera`) to the nearest image border: a stay of that radius then
//! lies in the image when HA has arrived, with the same room again for the hole. "About where
//! HA puts the hand" is within half that room of its pixel: the viewpoint vision judges the
//! operator's hole from in HA, and where a look-over ends.
//!
//! [`TransitionReason::LookOver`]: shared_types::samples::TransitionReason::LookOver

use nalgebra::{Point3, Vector2, Vector3};
use shared_types::config::{CameraConfig, CellConfig};
use shared_types::robot::{JointVector, Lwr4, Pose};
use shared_types::samples::{Hole, HoleState, ScrewTable, IMAGE_HEIGHT, IMAGE_WIDTH};

/// Places remembered at once; the oldest gives way. Four is more screws than an operator puts
/// in while the arm serves one.
pub const PLACES: usize = 4;

/// A stay of the hand: points within the radius of their running mean.
#[derive(Debug, Clone, Copy)]
struct Stay {
    mean: Vector3<f64>,
    samples: u32,
    since_ns: u64,
    /// When the hand was last in it [ns].
    last_ns: u64,
    /// It was remembered as a place when the hand was lost, and the hand has not come back.
    left: bool,
}

impl Stay {
    fn at(h: Vector3<f64>, now_ns: u64) -> Stay {
        Stay {
            mean: h,
            samples: 1,
            since_ns: now_ns,
            last_ns: now_ns,
            left: false,
        }
    }
}

/// A place the operator worked at and the camera has not yet looked over.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Place {
    /// The stay's mean on the flank, frame B [m].
    pub point: Vector3<f64>,
    /// When the hand left it [ns].
    pub left_ns: u64,
    /// Tables since then whose image had it in view.
    pub looks: u32,
    /// Vision has reported a hole near it (within twice the radius) at some time.
    pub near_hole: bool,
    /// When the arm started looking for it, if it is the look-over's target.
    looking_since_ns: Option<u64>,
}

/// The places, and the current hand track's stays.
#[derive(Debug, Clone)]
pub struct LookOver {
    robot: Lwr4,
    camera: CameraConfig,
    /// Stay radius [m] (module doc).
    pub radius_m: f64,
    /// Where HA puts the hand in the image [px].
    ha_pixel: Vector2<f64>,
    /// Half the room from there to the nearest image border [px].
    near_px: f64,
    images: u32,
    give_up_ns: u64,
    /// Shortest stay that leaves a place [ns].
    stay_ns: u64,
    stay: Option<Stay>,
    places: [Option<Place>; PLACES],
    /// The camera pose of the newest table, and its image sequence.
    view: Option<(Pose, u64)>,
    /// Places dropped unseen after `look_over_s`.
    pub given_up: u64,
}

impl LookOver {
    /// The look-over of the cell described by `config`.
    pub fn new(config: &CellConfig) -> Self {
        let camera = config.camera;
        let c_x_h = Vector3::from(config.controller.hand_in_camera);
        let ha_pixel = camera.project(&c_x_h).unwrap_or_default();
        let (w, h) = (IMAGE_WIDTH as f64, IMAGE_HEIGHT as f64);
        let p = ha_pixel;
        let room_px = p.x.min(w - p.x).min(p.y).min(h - p.y).max(0.0);
        let s = config.supervisor;
        LookOver {
            robot: Lwr4::from_config(config),
            camera,
            radius_m: c_x_h.z * room_px / camera.fx.max(camera.fy) / 2.0,
            ha_pixel,
            near_px: room_px / 2.0,
            images: s.look_over_images,
            give_up_ns: (s.look_over_s * 1e9) as u64,
            stay_ns: (s.look_over_stay_s * 1e9) as u64,
            stay: None,
            places: [None; PLACES],
            view: None,
            given_up: 0,
        }
    }

    /// The places not yet looked over.
    pub fn places(&self) -> impl Iterator<Item = &Place> {
        self.places.iter().flatten()
    }

    /// Follows the validated hand (`None`: no hand this tick). A stay that lasted
    /// `look_over_stay_s` leaves a place when the hand leaves it or is lost; a stay survives a
    /// loss shorter than that, as a noisy Kinect's tracks break and come back.
    pub fn track_hand(&mut self, hand: Option<Vector3<f64>>, now_ns: u64) {
        let current = self
            .stay
            .filter(|s| now_ns.saturating_sub(s.last_ns) <= self.stay_ns);
        let Some(mut stay) = current else {
            self.stay = hand.map(|h| Stay::at(h, now_ns));
            return;
        };
        let lasted = now_ns.saturating_sub(stay.since_ns) >= self.stay_ns;
        match hand {
            Some(h) if (h - stay.mean).norm() <= self.radius_m => {
                stay.samples += 1;
                stay.mean += (h - stay.mean) / f64::from(stay.samples);
                (stay.last_ns, stay.left) = (now_ns, false);
                self.stay = Some(stay);
            }
            Some(h) => {
                if lasted && !stay.left {
                    self.remember(stay.mean, now_ns);
                }
                self.stay = Some(Stay::at(h, now_ns));
            }
            None => {
                if lasted && !stay.left {
                    self.remember(stay.mean, now_ns);
                    stay.left = true;
                }
                self.stay = Some(stay);
            }
        }
    }

    /// Remembers a place: it replaces one within the radius, else a free slot, else the oldest.
    fn remember(&mut self, point: Vector3<f64>, now_ns: u64) {
        let place = Place {
            point,
            left_ns: now_ns,
            looks: 0,
            near_hole: false,
            looking_since_ns: None,
        };
        let near = |p: &Option<Place>| p.is_some_and(|p| (p.point - point).norm() <= self.radius_m);
        let slot = match self.places.iter().position(near) {
            Some(i) => i,
            None => match self.places.iter().position(Option::is_none) {
                Some(i) => i,
                None => (0..PLACES)
                    .min_by_key(|&i| self.places[i].map_or(0, |p| p.left_ns))
                    .unwrap_or(0),
            },
        };
        self.places[slot] = Some(place);
    }

    /// Takes a hole table: each place its image had in view gets a look, and a place with
    /// `look_over_images` looks is done.
    pub fn see(&mut self, table: &ScrewTable) {
        if self
            .view
            .is_some_and(|(_, seq)| seq == table.image_sequence)
        {
            return;
        }
        let b_t_c = self
            .robot
            .camera_pose(&JointVector::from(table.q_at_capture));
        self.view = Some((b_t_c, table.image_sequence));
        let captured = table.header.source_time_ns;
        let rows = &table.holes[..(table.hole_count as usize).min(table.holes.len())];
        let r = self.radius_m;
        let near =
            |p: &Vector3<f64>, h: &Hole| (Vector3::from(h.base_position) - p).norm() <= 2.0 * r;
        // Vision sees a hole there that the tool does not hide.
        let judged = |p: &Vector3<f64>| {
            rows.iter()
                .any(|h| HoleState::from_wire(h.state) != Some(HoleState::Occluded) && near(p, h))
        };
        for i in 0..PLACES {
            let Some(mut p) = self.places[i] else {
                continue;
            };
            p.near_hole |= rows.iter().any(|h| near(&p.point, h));
            let seen = self.seen_as_ha_sees(&b_t_c, &p.point) && judged(&p.point);
            p.looks += u32::from(captured > p.left_ns && seen);
            self.places[i] = (p.looks < self.images).then_some(p);
        }
    }

    /// The point to look over now, if any: the target of the running look-over (`looking`)
    /// until it is looked over or given up, else the newest place out of the newest view.
    pub fn next(&mut self, looking: bool, now_ns: u64) -> Option<Vector3<f64>> {
        if self.give_up_ns == 0 {
            return None;
        }
        if !looking {
            self.places
                .iter_mut()
                .flatten()
                .for_each(|p| p.looking_since_ns = None);
        }
        if let Some(i) = self
            .places
            .iter()
            .position(|p| p.is_some_and(|p| p.looking_since_ns.is_some()))
        {
            let p = self.places[i]?;
            if now_ns.saturating_sub(p.looking_since_ns?) <= self.give_up_ns {
                return Some(p.point);
            }
            self.places[i] = None;
            self.given_up += 1;
            return None;
        }
        let out_of_view = |p: &Place| {
            self.view
                .is_none_or(|(v, _)| !self.seen_as_ha_sees(&v, &p.point))
        };
        let i = (0..PLACES)
            .filter(|&i| self.places[i].is_some_and(|p| p.near_hole && out_of_view(&p)))
            .max_by_key(|&i| self.places[i].map_or(0, |p| p.left_ns))?;
        let p = self.places[i].as_mut()?;
        p.looking_since_ns = Some(now_ns);
        Some(p.point)
    }
}

impl LookOver {
    /// The camera at `b_t_c` sees the flank point `b_x` about where HA puts the hand: within
    /// half the room to the border of that pixel, so the place's stay lies in the image.
    pub fn seen_as_ha_sees(&self, b_t_c: &Pose, b_x: &Vector3<f64>) -> bool {
        let c_x = b_t_c.inverse_transform_point(&Point3::from(*b_x)).coords;
        self.camera
            .project(&c_x)
            .is_some_and(|p| (p - self.ha_pixel).norm() <= self.near_px)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;

    fn config() -> CellConfig {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/config/cell.toml");
        toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
    }

    /// The tool 0.15 m in front of a grid centre (noisy_kinect's start pose).
    const FACING: [f64; 7] = [
        0.432563, -0.824673, 1.170939, -1.468328, 0.222806, 0.426079, 0.543267,
    ];

    /// Where the camera's ray through HA's hand pixel at `q` meets the flank.
    fn seen_at(c: &CellConfig, l: &LookOver, q: [f64; 7]) -> Vector3<f64> {
        let b_t_c = l.robot.camera_pose(&JointVector::from(q));
        let dir = b_t_c.rotation * Vector3::from(c.controller.hand_in_camera);
        let origin = b_t_c.translation.vector;
        origin + dir * ((c.flank.distance_m - origin.y) / dir.y)
    }

    /// A table of the image captured at `q`, with one empty hole at `hole`.
    fn table(q: [f64; 7], sequence: u64, captured_ns: u64, hole: Vector3<f64>) -> ScrewTable {
        let mut t = ScrewTable::zeroed();
        (t.q_at_capture, t.image_sequence) = (q, sequence);
        t.header.source_time_ns = captured_ns;
        t.hole_count = 1;
        t.holes[0].base_position = hole.into();
        t.holes[0].state = HoleState::Empty as u32;
        t
    }

    const FRAME_NS: u64 = 33_333_333;

    /// The hand crosses from `from` to `to` in 1 s, stays 2 s, and leaves; `None` after.
    fn visit(l: &mut LookOver, from: Vector3<f64>, to: Vector3<f64>, t0: u64) -> u64 {
        let mut t = t0;
        for i in 0..=30 {
            l.track_hand(Some(from + (to - from) * (i as f64 / 30.0)), t);
            t += FRAME_NS;
        }
        for i in 0..60 {
            // A few millimetres of jitter, as a filtered Kinect hand has.
            let jitter = Vector3::new(((i * 7) % 5) as f64 - 2.0, 0.0, ((i * 3) % 5) as f64 - 2.0);
            l.track_hand(Some(to + jitter * 0.003), t);
            t += FRAME_NS;
        }
        for i in 0..=30 {
            l.track_hand(Some(to + (from - to) * (i as f64 / 30.0)), t);
            t += FRAME_NS;
        }
        l.track_hand(None, t);
        t
    }

    #[test]
    fn the_radius_comes_from_where_ha_puts_the_hand_in_the_image() {
        let c = config();
        let l = LookOver::new(&c);
        let h = Vector3::from(c.controller.hand_in_camera);
        let p = c.camera.project(&h).unwrap();
        let room = (IMAGE_HEIGHT as f64 - p.y).min(p.x).min(p.y);
        assert!((l.radius_m - h.z * room / c.camera.fx.max(c.camera.fy) / 2.0).abs() < 1e-12);
        assert!(l.radius_m > 0.01 && l.radius_m < 0.2, "{}", l.radius_m);
    }

    #[test]
    fn a_hand_that_stays_and_leaves_leaves_where_it_stayed() {
        let c = config();
        let mut l = LookOver::new(&c);
        let y = c.flank.distance_m;
        let (rest, hole) = (Vector3::new(0.7, y, 0.95), Vector3::new(0.3, y, 0.65));
        visit(&mut l, rest, hole, 0);
        let places: Vec<_> = l.places().collect();
        assert_eq!(places.len(), 1);
        assert!((places[0].point - hole).norm() < 0.005, "{:?}", places[0]);
        // The same place again replaces it; another one is added.
        let t = visit(&mut l, rest, hole, 10_000_000_000);
        visit(&mut l, rest, hole + Vector3::new(0.2, 0.0, 0.0), t);
        assert_eq!(l.places().count(), 2);
    }

    #[test]
    fn a_place_is_looked_over_by_images_captured_after_the_hand_left_it() {
        let c = config();
        let mut l = LookOver::new(&c);
        let hole = seen_at(&c, &l, FACING);
        let mut away = FACING;
        away[0] += 0.8;
        assert!(!l.seen_as_ha_sees(&l.robot.camera_pose(&away.into()), &hole));
        assert!(l.seen_as_ha_sees(&l.robot.camera_pose(&FACING.into()), &hole));
        visit(&mut l, hole + Vector3::new(0.4, 0.0, 0.2), hole, 0);
        let left = l.places().next().unwrap().left_ns;
        // An image from before the hand left says nothing of what it did there.
        l.see(&table(FACING, 1, left - 1, hole));
        // Nor does one in which the tool hides the holes there.
        let mut hidden = table(FACING, 2, left + 1, hole);
        hidden.holes[0].state = HoleState::Occluded as u32;
        l.see(&hidden);
        l.see(&table(away, 3, left + 1, hole));
        assert_eq!(l.places().next().unwrap().looks, 0);
        assert_eq!(
            l.next(false, left + 2),
            Some(l.places().next().unwrap().point)
        );
        for i in 0..c.supervisor.look_over_images as u64 {
            assert!(
                l.next(true, left + 3 + i).is_some(),
                "looking until looked over"
            );
            l.see(&table(FACING, 10 + i, left + 3 + i, hole));
            l.see(&table(FACING, 10 + i, left + 3 + i, hole));
        }
        assert_eq!(l.places().count(), 0, "looked over");
        assert_eq!(l.next(true, left + 100), None);
    }

    #[test]
    fn a_place_in_view_is_waited_for_and_one_never_seen_is_given_up() {
        let c = config();
        let mut l = LookOver::new(&c);
        let hole = seen_at(&c, &l, FACING);
        let left = visit(&mut l, hole + Vector3::new(0.4, 0.0, 0.2), hole, 0);
        l.see(&table(FACING, 1, left + 1, hole));
        assert_eq!(l.next(false, left + 2), None, "in view: no motion needed");
        let mut away = FACING;
        away[0] += 0.8;
        l.see(&table(away, 2, left + 3, hole));
        let start = left + 4;
        assert!(l.next(false, start).is_some());
        let give_up = (c.supervisor.look_over_s * 1e9) as u64;
        assert!(l.next(true, start + give_up).is_some());
        assert_eq!(l.next(true, start + give_up + 1), None);
        assert_eq!((l.places().count(), l.given_up), (0, 1));
    }

    #[test]
    fn a_place_near_no_hole_vision_knows_is_never_looked_for() {
        let c = config();
        let mut l = LookOver::new(&c);
        let hole = seen_at(&c, &l, FACING);
        visit(&mut l, hole, hole + Vector3::new(0.3, 0.0, 0.0), 0);
        let left = l.places().next().unwrap().left_ns;
        let mut away = FACING;
        away[0] += 0.8;
        l.see(&table(away, 1, left + 1, hole));
        assert_eq!(
            l.next(false, left + 2),
            None,
            "a head or a bystander, not a hole"
        );
        assert_eq!(l.places().count(), 1);
    }
}
