//! What a screw position must be before SA (eqs. 16-23) moves the arm towards it. Anything
//! else halts SA where it is, as the paper's halting (eq. 8) does, and is counted.
//!
//! - On the flank plane: vision maps every detection onto the calibrated flank plane, so a
//!   position off it by more than a hole radius was not computed from this cell's flank.
//! - Within reach: where SA ends (the screw on the tool axis at `E_Z_S*`, the flange facing
//!   the flank with `B_R_E*`), the wrist centre must lie within the arm's two long links of
//!   the shoulder.
//! - Its row holds a screw that is inserted and not tightened (occluded by the tool only once
//!   it was seen inserted).

use nalgebra::{Rotation3, Vector3};
use shared_types::robot::DH_D;
use shared_types::samples::{Hole, HoleState, Refusal};

/// Bounds of an admissible SA target, all from the config and the robot model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetBounds {
    /// Position of the flank plane along base Y [m].
    pub flank_y: f64,
    /// Largest distance of a target from the flank plane [m] (a hole radius).
    pub plane_tolerance: f64,
    /// The tool axis z_E at the end of SA (`B_R_E* z`), pointing at the flank.
    pub axis: Vector3<f64>,
    /// Distance from the screw back to the wrist centre along the axis at the end of SA:
    /// `E_Z_S*` plus the flange offset d7 [m].
    pub wrist_offset: f64,
}

/// The shoulder (joints 2 and 3 axes meet here) in B [m].
fn shoulder() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, DH_D[0])
}

/// The wrist centre's distance from the shoulder spans `[|d3 - d5|, d3 + d5]`.
fn reach() -> (f64, f64) {
    ((DH_D[2] - DH_D[4]).abs(), DH_D[2] + DH_D[4])
}

impl TargetBounds {
    /// The bounds of a flank at `flank_y` with holes of `hole_diameter`, for SA ending at
    /// `standoff` from the flange with the flange rotation `b_r_e_star`.
    pub fn new(
        flank_y: f64,
        hole_diameter: f64,
        standoff: f64,
        b_r_e_star: &Rotation3<f64>,
    ) -> Self {
        TargetBounds {
            flank_y,
            plane_tolerance: hole_diameter / 2.0,
            axis: b_r_e_star * Vector3::z(),
            wrist_offset: standoff + DH_D[6],
        }
    }

    /// Checks a target position `B_X_S` [m].
    pub fn check(&self, b_x_s: &Vector3<f64>) -> Result<(), Refusal> {
        if (b_x_s.y - self.flank_y).abs() > self.plane_tolerance {
            return Err(Refusal::TargetOffFlank);
        }
        let wrist = b_x_s - self.axis * self.wrist_offset;
        let (near, far) = reach();
        let d = (wrist - shoulder()).norm();
        if !(near..=far).contains(&d) {
            return Err(Refusal::TargetOutOfReach);
        }
        Ok(())
    }
}

/// Whether `row` holds a screw to approach: inserted, or hidden by the tool after it was
/// seen inserted (`seen_inserted`), and not tightened by this controller (`tightened_mask`).
pub fn holds_untightened_screw(row: &Hole, tightened_mask: u64, seen_inserted: bool) -> bool {
    let tightened = row.id < 64 && tightened_mask & (1u64 << row.id) != 0;
    let state = HoleState::from_wire(row.state);
    let inserted =
        state == Some(HoleState::Inserted) || (state == Some(HoleState::Occluded) && seen_inserted);
    inserted && !tightened
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hand_approach::flank_facing_rotation;
    use bytemuck::Zeroable;

    fn bounds() -> TargetBounds {
        TargetBounds::new(-0.6, 0.008, 0.16, &flank_facing_rotation())
    }

    #[test]
    fn a_screw_on_the_flank_within_reach_passes() {
        assert_eq!(bounds().check(&Vector3::new(0.1, -0.6, 0.45)), Ok(()));
        // 3 mm off the plane: inside a hole radius.
        assert_eq!(bounds().check(&Vector3::new(0.1, -0.597, 0.45)), Ok(()));
    }

    #[test]
    fn off_the_plane_or_out_of_reach_is_refused() {
        let b = bounds();
        assert_eq!(
            b.check(&Vector3::new(0.1, -0.59, 0.45)),
            Err(Refusal::TargetOffFlank)
        );
        assert_eq!(
            b.check(&Vector3::new(0.1, 9.0, 0.45)),
            Err(Refusal::TargetOffFlank)
        );
        // On the plane, but 2 m up: no pose of the arm ends SA there.
        assert_eq!(
            b.check(&Vector3::new(0.1, -0.6, 2.0)),
            Err(Refusal::TargetOutOfReach)
        );
        assert_eq!(
            b.check(&Vector3::new(1.2, -0.6, 0.3)),
            Err(Refusal::TargetOutOfReach)
        );
    }

    #[test]
    fn only_an_inserted_untightened_screw_is_a_target() {
        let mut row = Hole::zeroed();
        row.id = 3;
        for (state, seen, tightened, ok) in [
            (HoleState::Inserted, false, 0, true),
            (HoleState::Empty, false, 0, false),
            (HoleState::Tightened, true, 0, false),
            (HoleState::Occluded, false, 0, false),
            (HoleState::Occluded, true, 0, true),
            (HoleState::Inserted, true, 1 << 3, false),
        ] {
            row.state = state as u32;
            assert_eq!(
                holds_untightened_screw(&row, tightened, seen),
                ok,
                "{state:?} seen {seen} mask {tightened:#x}"
            );
        }
    }
}
