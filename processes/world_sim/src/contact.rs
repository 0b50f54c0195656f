//! Contacts of the tool with the flank and the screws (DESIGN section 5, "Flank").
//!
//! The tool is a solid cylinder of radius `R_t` (14 mm diameter, paper Sect. V) along the tool
//! z axis, its end face centred on the tool tip and its body reaching back to the flange. A
//! screw is a cylinder of radius `r_s` (4 mm diameter) along the flank normal, from the flank
//! surface to its tip. The flank is the plane `y = distance`.
//!
//! - **Touched**: the end face reaches the screw tip, with the tip penetrating the face by at
//!   most [`ContactParams::penetration_tolerance_m`] and the screw axis within `R_t - r_s`
//!   (5 mm for 14 mm and 4 mm) of the tool axis, so the whole tip lies on the face.
//! - **Collision**: any other contact: the face or rim on the flank, the rim on a screw whose
//!   axis is off by more than `R_t - r_s`, the side of the tool on a screw, or a touch driven
//!   deeper than the tolerance.
//!
//! Geometry is exact for the tool against the plane. Against a screw it tests the screw *axis*
//! against the tool inflated by `r_s` (exact for parallel axes, slightly conservative when
//! tilted). The arm's links are not checked.

use nalgebra::Vector3;

/// Diameter of the paper's tool [m].
pub const TOOL_DIAMETER_M: f64 = 0.014;

/// The tool in frame B.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolPose {
    /// Centre of the end face (the tool tip) [m].
    pub tip: Vector3<f64>,
    /// Unit axis pointing out of the tool (the tool z axis).
    pub axis: Vector3<f64>,
    /// Length of the body behind the face, back to the flange [m].
    pub length_m: f64,
}

/// One screw in frame B.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Screw {
    /// Hole id.
    pub hole: usize,
    /// Where the screw leaves the flank surface [m].
    pub base: Vector3<f64>,
    /// Centre of its tip face [m].
    pub tip: Vector3<f64>,
}

/// Sizes that decide contacts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactParams {
    /// Tool radius `R_t` [m].
    pub tool_radius_m: f64,
    /// Screw radius `r_s` [m].
    pub screw_radius_m: f64,
    /// Deepest a touch may press the screw tip into the end face [m]: the axial compliance of
    /// a sprung bit holder. At 1 kHz, 2 mm also admits approach speeds up to 2 m/s, so a
    /// touch is never missed between two ticks.
    pub penetration_tolerance_m: f64,
}

impl ContactParams {
    /// The paper's 14 mm tool on screws of `screw_diameter_m`.
    pub fn new(screw_diameter_m: f64) -> Self {
        ContactParams {
            tool_radius_m: TOOL_DIAMETER_M / 2.0,
            screw_radius_m: screw_diameter_m / 2.0,
            penetration_tolerance_m: 0.002,
        }
    }

    /// Largest distance between the axes that still counts as a touch, `R_t - r_s` [m].
    pub fn axis_tolerance_m(&self) -> f64 {
        self.tool_radius_m - self.screw_radius_m
    }
}

/// What a contact is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ContactKind {
    /// A good touch of a screw tip.
    Touched,
    /// Anything else.
    Collision,
}

/// What touches what.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ContactWith {
    /// The flank plane.
    Flank,
    /// The screw in this hole.
    Screw(usize),
}

/// One contact found in one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    /// Touch or collision.
    pub kind: ContactKind,
    /// The other body.
    pub with: ContactWith,
    /// Where, frame B [m].
    pub position: Vector3<f64>,
    /// Distance between tool and screw axes there (0 for the flank) [m].
    pub axis_offset_m: f64,
    /// How deep the bodies overlap [m].
    pub depth_m: f64,
}

/// The flank plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlankPlane {
    /// A point of the surface [m].
    pub point: Vector3<f64>,
    /// Unit normal towards the robot.
    pub normal: Vector3<f64>,
}

fn unit_or(v: Vector3<f64>, fallback: Vector3<f64>) -> Vector3<f64> {
    let n = v.norm();
    if n > 1e-12 {
        v / n
    } else {
        fallback
    }
}

/// The tool against the flank plane: the lowest point of the cylinder below the surface.
pub fn flank_contact(tool: &ToolPose, flank: &FlankPlane, p: &ContactParams) -> Option<Contact> {
    let (n, w) = (flank.normal, -tool.axis);
    let z = if w.dot(&n) >= 0.0 { 0.0 } else { tool.length_m };
    // The rim point furthest down the normal; with the face parallel to the plane any face
    // point is as low as the centre.
    let lateral = n - w * n.dot(&w);
    let rim = match lateral.norm() > 1e-12 {
        true => -lateral.normalize() * p.tool_radius_m,
        false => Vector3::zeros(),
    };
    let lowest = tool.tip + w * z + rim;
    let height = (lowest - flank.point).dot(&n);
    (height < 0.0).then(|| Contact {
        kind: ContactKind::Collision,
        with: ContactWith::Flank,
        position: lowest - n * height,
        axis_offset_m: 0.0,
        depth_m: -height,
    })
}

/// The tool against one screw: a touch, a collision, or nothing.
pub fn screw_contact(tool: &ToolPose, screw: &Screw, p: &ContactParams) -> Option<Contact> {
    let w = -tool.axis;
    let d = screw.tip - screw.base;
    let n = unit_or(d, w);
    let sin_theta = (w - n * w.dot(&n)).norm();
    let depth = (screw.tip - tool.tip).dot(&w) + p.screw_radius_m * sin_theta;
    let z = |u: f64| (screw.base + d * u - tool.tip).dot(&w);
    let (z0, z1) = (z(0.0), z(1.0));
    let (lo, hi) = (-p.screw_radius_m * sin_theta, tool.length_m);
    let (u_min, u_max) = clip_linear(z0, z1, lo, hi)?;
    let radial = |u: f64| {
        let r = screw.base + d * u - tool.tip;
        (r - w * r.dot(&w)).norm()
    };
    let u_star = min_radial(screw, tool, u_min, u_max);
    let closest = radial(u_star);
    if closest >= p.tool_radius_m + p.screw_radius_m {
        return None;
    }
    let tip_offset = radial(1.0);
    let touched =
        depth >= 0.0 && depth <= p.penetration_tolerance_m && tip_offset <= p.axis_tolerance_m();
    let (kind, position, axis_offset_m) = if touched {
        (ContactKind::Touched, screw.tip, tip_offset)
    } else {
        (ContactKind::Collision, screw.base + d * u_star, closest)
    };
    Some(Contact {
        kind,
        with: ContactWith::Screw(screw.hole),
        position,
        axis_offset_m,
        depth_m: depth.max(0.0),
    })
}

/// The parameter interval of `u` in [0, 1] where the linear `z(u)` (z0 at 0, z1 at 1) lies
/// in [lo, hi].
fn clip_linear(z0: f64, z1: f64, lo: f64, hi: f64) -> Option<(f64, f64)> {
    let dz = z1 - z0;
    if dz.abs() < 1e-15 {
        return (z0 >= lo && z0 <= hi).then_some((0.0, 1.0));
    }
    let (a, b) = ((lo - z0) / dz, (hi - z0) / dz);
    let (u0, u1) = (a.min(b).max(0.0), a.max(b).min(1.0));
    (u0 <= u1).then_some((u0, u1))
}

/// The `u` in `[u0, u1]` whose screw-axis point is nearest the tool axis (a quadratic in u).
fn min_radial(screw: &Screw, tool: &ToolPose, u0: f64, u1: f64) -> f64 {
    let w = -tool.axis;
    let perp = |v: Vector3<f64>| v - w * v.dot(&w);
    let r0 = perp(screw.base - tool.tip);
    let dr = perp(screw.tip - screw.base);
    let dd = dr.norm_squared();
    let u = if dd < 1e-18 { u0 } else { -r0.dot(&dr) / dd };
    u.clamp(u0, u1)
}

/// The most severe contact of the tool this tick: a collision before a touch.
pub fn worst_contact(
    tool: &ToolPose,
    flank: &FlankPlane,
    screws: impl Iterator<Item = Screw>,
    p: &ContactParams,
) -> Option<Contact> {
    let mut worst = flank_contact(tool, flank, p);
    for screw in screws {
        if worst.is_some_and(|c| c.kind == ContactKind::Collision) {
            break;
        }
        if let Some(c) = screw_contact(tool, &screw, p) {
            worst = Some(c);
        }
    }
    worst
}

#[cfg(test)]
mod tests {
    use super::*;

    const SCREW_DIAMETER: f64 = 0.004;
    const PROTRUSION: f64 = 0.02;
    const FLANK_Y: f64 = -0.6;

    fn params() -> ContactParams {
        ContactParams::new(SCREW_DIAMETER)
    }

    fn flank() -> FlankPlane {
        FlankPlane {
            point: Vector3::new(0.0, FLANK_Y, 0.0),
            normal: Vector3::y(),
        }
    }

    fn screw() -> Screw {
        Screw {
            hole: 3,
            base: Vector3::new(0.4, FLANK_Y, 0.6),
            tip: Vector3::new(0.4, FLANK_Y + PROTRUSION, 0.6),
        }
    }

    /// The tool facing the flank (axis -Y), its tip `gap` in front of the screw tip (negative:
    /// pressed in), its axis offset by `offset` along base x.
    fn tool(gap: f64, offset: f64) -> ToolPose {
        let s = screw();
        ToolPose {
            tip: s.tip + Vector3::new(offset, gap, 0.0),
            axis: -Vector3::y(),
            length_m: 0.12,
        }
    }

    #[test]
    fn the_axis_tolerance_comes_from_the_diameters() {
        assert!((params().axis_tolerance_m() - 0.005).abs() < 1e-15);
    }

    #[test]
    fn a_tool_in_front_of_the_screw_touches_nothing() {
        let p = params();
        for offset in [0.0, 0.003, 0.02] {
            assert_eq!(screw_contact(&tool(1e-4, offset), &screw(), &p), None);
        }
        assert_eq!(flank_contact(&tool(1e-4, 0.0), &flank(), &p), None);
    }

    #[test]
    fn the_face_on_the_tip_within_the_axis_tolerance_is_a_touch() {
        let p = params();
        let tol = p.axis_tolerance_m();
        for offset in [0.0, 0.5 * tol, -0.99 * tol, tol - 1e-9] {
            for press in [0.0, 0.5, 0.999].map(|f| f * p.penetration_tolerance_m) {
                let c = screw_contact(&tool(-press, offset), &screw(), &p).expect("contact");
                assert_eq!(
                    c.kind,
                    ContactKind::Touched,
                    "offset {offset} press {press}"
                );
                assert_eq!(c.with, ContactWith::Screw(3));
                assert!((c.axis_offset_m - offset.abs()).abs() < 1e-12);
                assert!((c.position - screw().tip).norm() < 1e-15);
            }
        }
    }

    #[test]
    fn the_rim_on_an_off_axis_screw_is_a_collision() {
        let p = params();
        let (tol, reach) = (p.axis_tolerance_m(), p.tool_radius_m + p.screw_radius_m);
        for offset in [tol + 1e-6, 0.5 * (tol + reach), reach - 1e-6] {
            let c = screw_contact(&tool(-1e-4, offset), &screw(), &p).expect("contact");
            assert_eq!(c.kind, ContactKind::Collision, "offset {offset}");
        }
        // Past R_t + r_s the tool passes beside the screw.
        assert_eq!(
            screw_contact(&tool(-0.01, reach + 1e-6), &screw(), &p),
            None
        );
    }

    #[test]
    fn pressing_deeper_than_the_tolerance_is_a_collision() {
        let p = params();
        let c = screw_contact(&tool(-p.penetration_tolerance_m - 1e-4, 0.0), &screw(), &p).unwrap();
        assert_eq!(c.kind, ContactKind::Collision);
    }

    #[test]
    fn the_side_of_the_tool_on_a_screw_is_a_collision() {
        let p = params();
        // The tool parallel to the flank (axis along +x), its side resting across the screw.
        let s = screw();
        let side = ToolPose {
            tip: s.tip + Vector3::new(0.05, -0.005, 0.0) + Vector3::new(0.0, p.tool_radius_m, 0.0),
            axis: Vector3::x(),
            length_m: 0.12,
        };
        let c = screw_contact(&side, &s, &p).expect("contact");
        assert_eq!(c.kind, ContactKind::Collision);
    }

    #[test]
    fn the_face_or_body_on_the_flank_is_a_collision() {
        let p = params();
        // Facing the flank, 1 mm into it, away from any screw.
        let mut t = tool(0.0, 0.0);
        t.tip = Vector3::new(0.0, FLANK_Y - 0.001, 0.3);
        let c = flank_contact(&t, &flank(), &p).expect("contact");
        assert_eq!(
            (c.kind, c.with),
            (ContactKind::Collision, ContactWith::Flank)
        );
        assert!((c.depth_m - 0.001).abs() < 1e-12);
        assert!((c.position.y - FLANK_Y).abs() < 1e-12);
        // Tilted 30 deg about x, tip 1 mm above: the rim dips R_t sin 30 deg = 3.5 mm deeper.
        let a = 30f64.to_radians();
        t.axis = Vector3::new(0.0, -a.cos(), a.sin());
        t.tip = Vector3::new(0.0, FLANK_Y + 0.001, 0.3);
        let c = flank_contact(&t, &flank(), &p).expect("rim contact");
        assert!(
            (c.depth_m - (p.tool_radius_m * a.sin() - 0.001)).abs() < 1e-12,
            "{}",
            c.depth_m
        );
        // Lying flat on the flank, its side 1 mm in.
        t.axis = Vector3::x();
        t.tip = Vector3::new(0.0, FLANK_Y + p.tool_radius_m - 0.001, 0.3);
        assert!((flank_contact(&t, &flank(), &p).unwrap().depth_m - 0.001).abs() < 1e-12);
    }

    #[test]
    fn a_collision_outranks_a_touch() {
        let p = params();
        let s = screw();
        let neighbour = Screw {
            hole: 4,
            base: s.base + Vector3::new(0.008, 0.0, 0.0),
            tip: s.tip + Vector3::new(0.008, 0.0, 0.0),
        };
        let c = worst_contact(&tool(-1e-4, 0.0), &flank(), [s, neighbour].into_iter(), &p).unwrap();
        assert_eq!(
            (c.kind, c.with),
            (ContactKind::Collision, ContactWith::Screw(4))
        );
        let c = worst_contact(&tool(-1e-4, 0.0), &flank(), [s].into_iter(), &p).unwrap();
        assert_eq!(c.kind, ContactKind::Touched);
    }
}
