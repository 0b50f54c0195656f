//! A plausible standing operator around a hand point: the 15 OpenNI joints in frame B.
//!
//! The operator stands on the far side of the flank, facing the robot (base +Y), and reaches
//! towards the flank with the right hand; the left arm hangs. Segment lengths are those of
//! an adult of about 1.75 m (shoulder height 1.40 m); only their plausibility matters, since
//! the cell uses the right hand alone (paper, section IV-A).

use nalgebra::{Point3, Vector3};
use shared_types::samples::{SkeletonJoint as J, SKELETON_JOINTS};

/// Height of the shoulders above the floor (base z = 0) [m].
pub const SHOULDER_HEIGHT_M: f64 = 1.40;
/// Upper arm, shoulder to elbow [m].
pub const UPPER_ARM_M: f64 = 0.30;
/// Forearm, elbow to hand [m].
pub const FOREARM_M: f64 = 0.28;
/// Shoulder-to-hand distance the body keeps when it can (a slightly bent arm) [m].
const REACH_M: f64 = 0.50;
/// Half the shoulder width [m].
const HALF_SHOULDERS_M: f64 = 0.19;
/// Half the hip width [m].
const HALF_HIPS_M: f64 = 0.10;

/// The joints of the body whose right hand is at `hand` (frame B) [m], indexed by [`J`].
pub fn body_around_hand(hand: &Point3<f64>) -> [Point3<f64>; SKELETON_JOINTS] {
    let up = Vector3::z();
    let forward = Vector3::y();
    let right = forward.cross(&up);
    let dz = (hand.z - SHOULDER_HEIGHT_M).clamp(-0.9 * REACH_M, 0.9 * REACH_M);
    let behind = (REACH_M * REACH_M - dz * dz).sqrt();
    let r_shoulder = Point3::new(hand.x, hand.y - behind, hand.z - dz);
    let neck = r_shoulder - right * HALF_SHOULDERS_M + up * 0.05;
    let l_shoulder = neck - right * HALF_SHOULDERS_M - up * 0.05;
    let torso = neck - up * 0.30;
    let (l_hip, r_hip) = (
        torso - up * 0.25 - right * HALF_HIPS_M,
        torso - up * 0.25 + right * HALF_HIPS_M,
    );
    // Feet on the floor; a low hand makes the legs bend (the knees come forward).
    let foot = |hip: Point3<f64>| Point3::new(hip.x, hip.y + 0.05, 0.0);
    let knee = |hip: Point3<f64>| {
        let h = hip.z.max(0.0);
        let bend = (0.45f64 * 0.45 - h * h / 4.0).max(0.0).sqrt();
        Point3::new(hip.x, hip.y + bend.min(0.2), h / 2.0)
    };
    let l_elbow = l_shoulder - up * UPPER_ARM_M;
    let mut joints = [Point3::origin(); SKELETON_JOINTS];
    joints[J::Head as usize] = neck + up * 0.25;
    joints[J::Neck as usize] = neck;
    joints[J::Torso as usize] = torso;
    joints[J::LeftShoulder as usize] = l_shoulder;
    joints[J::LeftElbow as usize] = l_elbow;
    joints[J::LeftHand as usize] = l_elbow - up * (FOREARM_M * 0.9) + forward * (FOREARM_M * 0.4);
    joints[J::RightShoulder as usize] = r_shoulder;
    joints[J::RightElbow as usize] = elbow(&r_shoulder, hand, &up);
    joints[J::RightHand as usize] = *hand;
    joints[J::LeftHip as usize] = l_hip;
    joints[J::LeftKnee as usize] = knee(l_hip);
    joints[J::LeftFoot as usize] = foot(l_hip);
    joints[J::RightHip as usize] = r_hip;
    joints[J::RightKnee as usize] = knee(r_hip);
    joints[J::RightFoot as usize] = foot(r_hip);
    joints
}

/// The elbow of a two-link arm from `shoulder` to `hand`, bent downwards.
fn elbow(shoulder: &Point3<f64>, hand: &Point3<f64>, up: &Vector3<f64>) -> Point3<f64> {
    let sh = hand - shoulder;
    let d = sh.norm().clamp(1e-6, UPPER_ARM_M + FOREARM_M);
    let axis = sh / d;
    // Distance along the arm axis to the elbow's foot, and the elbow's offset from the axis.
    let along = (UPPER_ARM_M * UPPER_ARM_M - FOREARM_M * FOREARM_M + d * d) / (2.0 * d);
    let off = (UPPER_ARM_M * UPPER_ARM_M - along * along).max(0.0).sqrt();
    let down = -(up - axis * up.dot(&axis));
    let down = if down.norm() > 1e-6 {
        down.normalize()
    } else {
        Vector3::x()
    };
    shoulder + axis * along + down * off
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_body_stands_behind_its_hand_with_human_proportions() {
        let hand = Point3::new(0.05, -0.65, 0.55);
        let j = body_around_hand(&hand);
        assert_eq!(j[J::RightHand as usize], hand);
        let s = j[J::RightShoulder as usize];
        let e = j[J::RightElbow as usize];
        assert!(((s - e).norm() - UPPER_ARM_M).abs() < 1e-9);
        assert!(((e - hand).norm() - FOREARM_M).abs() < 1e-9);
        assert!(e.z < (s.z + hand.z) / 2.0, "the elbow hangs");
        for (i, p) in j.iter().enumerate() {
            if i != J::RightHand as usize && i != J::RightElbow as usize {
                assert!(p.y < hand.y, "joint {i} is behind the hand: {p:?}");
            }
            assert!(
                p.z > -0.01 && p.z < 2.0,
                "joint {i} at a human height: {p:?}"
            );
        }
        assert!(
            j[J::Head as usize].z > j[J::Neck as usize].z
                && j[J::Neck as usize].z > j[J::Torso as usize].z
        );
        assert!(
            j[J::LeftFoot as usize].z.abs() < 0.1,
            "standing on the floor"
        );
    }
}
