//! Validation of every payload: finite numbers, plausible ranges, known enum values.
//!
//! Consumers call [`crate::samples::Payload::validate`] on what they read; a bad sample is
//! counted and dropped and never reaches a motion. Errors are heap-free `Copy` values, so the
//! 1 kHz loop can return them; they are formatted only off the RT path.
//!
//! The ranges here are plausibility envelopes (what any sensor or robot of this cell could
//! produce), not the LWR IV's limits: those live in [`crate::robot`] and the controller
//! enforces them on every command.

use crate::samples::*;

/// Largest plausible joint angle [rad]: no revolute joint of the cell turns past half a turn
/// either way (the LWR IV stops at 170 deg).
pub const PLAUSIBLE_JOINT_ANGLE: f64 = core::f64::consts::PI;
/// Largest plausible joint speed [rad/s]: three times the LWR IV's fastest joint (204 deg/s).
pub const PLAUSIBLE_JOINT_SPEED: f64 = 3.0 * 204.0 * core::f64::consts::PI / 180.0;
/// Largest plausible joint acceleration [rad/s^2].
pub const PLAUSIBLE_JOINT_ACCELERATION: f64 = 100.0;
/// Largest plausible distance of any point of the cell from a sensor or the base [m].
pub const PLAUSIBLE_REACH: f64 = 10.0;
/// Tolerance on the norm of a unit vector.
pub const UNIT_NORM_TOLERANCE: f64 = 1e-6;

/// Why a sample was rejected. Carries the field and the value that failed.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum SampleError {
    /// A NaN or an infinity.
    #[error("{field}[{index}] is not finite")]
    NotFinite {
        /// Field name.
        field: &'static str,
        /// Element index (0 for scalars).
        index: usize,
    },
    /// A finite number outside its range.
    #[error("{field}[{index}] = {value} is outside [{min}, {max}]")]
    OutOfRange {
        /// Field name.
        field: &'static str,
        /// Element index (0 for scalars).
        index: usize,
        /// The value read.
        value: f64,
        /// Smallest allowed value.
        min: f64,
        /// Largest allowed value.
        max: f64,
    },
    /// An integer that is not one of the field's enum values or flag bits.
    #[error("{field} = {value} is not a known value")]
    UnknownValue {
        /// Field name.
        field: &'static str,
        /// The value read.
        value: i64,
    },
    /// A size or count that does not match what the layout fixes.
    #[error("{field} = {value}, expected {expected}")]
    WrongSize {
        /// Field name.
        field: &'static str,
        /// The value read.
        value: u64,
        /// The only value allowed.
        expected: u64,
    },
    /// The source time lies after the publish time.
    #[error("source time {source_ns} ns is after publish time {publish_ns} ns")]
    TimeOrder {
        /// Header source time [ns].
        source_ns: u64,
        /// Header publish time [ns].
        publish_ns: u64,
    },
}

/// A payload that can check itself; implemented for every stream payload.
pub trait Validate {
    /// Returns the first problem found.
    fn validate(&self) -> Result<(), SampleError>;
}

/// Checks that every element is finite and within `[min, max]`.
pub fn check_range(
    field: &'static str,
    values: &[f64],
    min: f64,
    max: f64,
) -> Result<(), SampleError> {
    for (index, &value) in values.iter().enumerate() {
        if !value.is_finite() {
            return Err(SampleError::NotFinite { field, index });
        }
        if value < min || value > max {
            return Err(SampleError::OutOfRange {
                field,
                index,
                value,
                min,
                max,
            });
        }
    }
    Ok(())
}

fn check_position(field: &'static str, p: &[f64; 3]) -> Result<(), SampleError> {
    check_range(field, p, -PLAUSIBLE_REACH, PLAUSIBLE_REACH)
}

fn check_joints(field: &'static str, q: &[f64; JOINTS]) -> Result<(), SampleError> {
    check_range(field, q, -PLAUSIBLE_JOINT_ANGLE, PLAUSIBLE_JOINT_ANGLE)
}

fn check_speeds(field: &'static str, q_dot: &[f64; JOINTS]) -> Result<(), SampleError> {
    check_range(field, q_dot, -PLAUSIBLE_JOINT_SPEED, PLAUSIBLE_JOINT_SPEED)
}

fn check_flags(field: &'static str, value: u32, all: u32) -> Result<(), SampleError> {
    if value & !all != 0 {
        return Err(SampleError::UnknownValue {
            field,
            value: value.into(),
        });
    }
    Ok(())
}

fn check_known(field: &'static str, value: u32, known: bool) -> Result<(), SampleError> {
    if known {
        Ok(())
    } else {
        Err(SampleError::UnknownValue {
            field,
            value: value.into(),
        })
    }
}

fn check_exact(field: &'static str, value: u64, expected: u64) -> Result<(), SampleError> {
    if value == expected {
        Ok(())
    } else {
        Err(SampleError::WrongSize {
            field,
            value,
            expected,
        })
    }
}

fn check_count(field: &'static str, value: u32) -> Result<usize, SampleError> {
    let n = value as usize;
    if n > MAX_HOLES {
        return Err(SampleError::OutOfRange {
            field,
            index: 0,
            value: value.into(),
            min: 0.0,
            max: MAX_HOLES as f64,
        });
    }
    Ok(n)
}

fn check_index(field: &'static str, value: i32, len: usize) -> Result<(), SampleError> {
    if value < -1 || value >= len as i32 {
        return Err(SampleError::OutOfRange {
            field,
            index: 0,
            value: value.into(),
            min: -1.0,
            max: len as f64 - 1.0,
        });
    }
    Ok(())
}

impl Validate for SampleHeader {
    fn validate(&self) -> Result<(), SampleError> {
        if self.flags & !header_flags::ALL != 0 {
            return Err(SampleError::UnknownValue {
                field: "header.flags",
                value: self.flags as i64,
            });
        }
        if self.source_time_ns > self.publish_time_ns {
            return Err(SampleError::TimeOrder {
                source_ns: self.source_time_ns,
                publish_ns: self.publish_time_ns,
            });
        }
        Ok(())
    }
}

impl Validate for RobotState {
    fn validate(&self) -> Result<(), SampleError> {
        self.header.validate()?;
        check_joints("q", &self.q)?;
        check_speeds("q_dot", &self.q_dot)?;
        check_flags("status", self.status, robot_status::ALL)
    }
}

impl Validate for RobotCommand {
    fn validate(&self) -> Result<(), SampleError> {
        self.header.validate()?;
        check_joints("q", &self.q)?;
        check_speeds("q_dot", &self.q_dot)?;
        let a = PLAUSIBLE_JOINT_ACCELERATION;
        check_range("q_ddot", &self.q_ddot, -a, a)?;
        check_known("mode", self.mode, Mode::from_wire(self.mode).is_some())?;
        check_flags("flags", self.flags, command_flags::ALL)
    }
}

impl Validate for CameraImage {
    fn validate(&self) -> Result<(), SampleError> {
        self.header.validate()?;
        check_joints("q_at_capture", &self.q_at_capture)?;
        check_exact("width", self.width.into(), IMAGE_WIDTH as u64)?;
        check_exact("height", self.height.into(), IMAGE_HEIGHT as u64)?;
        check_exact("encoding", self.encoding.into(), encoding::MONO8.into())?;
        check_exact("stride", self.stride.into(), IMAGE_WIDTH as u64)
    }
}

impl Validate for KinectSkeleton {
    fn validate(&self) -> Result<(), SampleError> {
        self.header.validate()?;
        check_known("tracked", self.tracked, self.tracked <= 1)?;
        check_exact("reserved", self.reserved.into(), 0)?;
        let confidence = self.confidence.map(f64::from);
        check_range("confidence", &confidence, 0.0, 1.0)?;
        if self.tracked == 1 {
            for joint in &self.joints {
                check_position("joints", joint)?;
            }
        }
        Ok(())
    }
}

impl Validate for Hole {
    fn validate(&self) -> Result<(), SampleError> {
        check_known(
            "holes.state",
            self.state,
            HoleState::from_wire(self.state).is_some(),
        )?;
        check_position("holes.base_position", &self.base_position)?;
        check_range(
            "holes.image_point",
            &self.image_point[..1],
            0.0,
            IMAGE_WIDTH as f64,
        )?;
        check_range(
            "holes.image_point",
            &self.image_point[1..],
            0.0,
            IMAGE_HEIGHT as f64,
        )?;
        check_range("holes.correlation", &[self.correlation], -1.0, 1.0)
    }
}

impl Validate for ScrewTable {
    fn validate(&self) -> Result<(), SampleError> {
        self.header.validate()?;
        check_joints("q_at_capture", &self.q_at_capture)?;
        let n = check_count("hole_count", self.hole_count)?;
        check_index("target", self.target, n)?;
        self.holes[..n].iter().try_for_each(Validate::validate)
    }
}

impl Validate for SupervisorMode {
    fn validate(&self) -> Result<(), SampleError> {
        self.header.validate()?;
        check_known("mode", self.mode, Mode::from_wire(self.mode).is_some())?;
        let reason_known = TransitionReason::from_wire(self.reason).is_some();
        check_known("reason", self.reason, reason_known)?;
        check_position("hand_point", &self.hand_point)?;
        check_index("target_hole", self.target_hole, MAX_HOLES)?;
        check_exact("reserved", self.reserved.into(), 0)
    }
}

impl Validate for ControllerStatus {
    fn validate(&self) -> Result<(), SampleError> {
        self.header.validate()?;
        check_known("mode", self.mode, Mode::from_wire(self.mode).is_some())?;
        let reason_known = HaltReason::from_wire(self.halt_reason).is_some();
        check_known("halt_reason", self.halt_reason, reason_known)?;
        check_known("halt_latched", self.halt_latched, self.halt_latched <= 1)?;
        check_index("target_hole", self.target_hole, MAX_HOLES)?;
        check_range("task_error", &self.task_error, -f64::MAX, f64::MAX)?;
        check_speeds("q_dot", &self.q_dot)?;
        check_range("ct_progress", &[self.ct_progress], 0.0, 1.0)?;
        self.rt.validate()
    }
}

impl Validate for RtReport {
    fn validate(&self) -> Result<(), SampleError> {
        let known = |code| RtRefusal::from_wire(code).is_some();
        check_known(
            "rt.fifo_refusal",
            self.fifo_refusal,
            known(self.fifo_refusal),
        )?;
        check_known(
            "rt.memory_refusal",
            self.memory_refusal,
            known(self.memory_refusal),
        )?;
        check_known(
            "rt.memory_locked",
            self.memory_locked,
            self.memory_locked <= 1,
        )?;
        check_exact("rt.reserved", self.reserved.into(), 0)
    }
}

impl Validate for RearmRequest {
    fn validate(&self) -> Result<(), SampleError> {
        self.header.validate()?;
        let known = HaltReason::from_wire(self.clears).is_some_and(|r| r != HaltReason::None);
        check_exact("clears (a known halt reason)", u64::from(known), 1)
    }
}

impl Validate for WorldTruth {
    fn validate(&self) -> Result<(), SampleError> {
        self.header.validate()?;
        check_position("hand", &self.hand)?;
        check_position("tool_tip", &self.tool_tip)?;
        check_position("contact_position", &self.contact_position)?;
        let norm = self.tool_axis.iter().map(|v| v * v).sum::<f64>().sqrt();
        // A unit vector out of a rotation may have a component a rounding past 1.
        let tol = UNIT_NORM_TOLERANCE;
        check_range("tool_axis", &self.tool_axis, -1.0 - tol, 1.0 + tol)?;
        check_range("tool_axis.norm", &[norm], 1.0 - tol, 1.0 + tol)?;
        check_range(
            "contact_axis_offset",
            &[self.contact_axis_offset],
            0.0,
            PLAUSIBLE_REACH,
        )?;
        check_known("hand_present", self.hand_present, self.hand_present <= 1)?;
        check_known("contact", self.contact, self.contact <= contact::COLLISION)?;
        let n = check_count("hole_count", self.hole_count)?;
        check_index("contact_hole", self.contact_hole, MAX_HOLES)?;
        for hole in &self.holes[..n] {
            check_position("holes.position", &hole.position)?;
            let known = HoleState::from_wire(hole.state).is_some();
            check_known("holes.state", hole.state, known)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;
    use proptest::prelude::*;

    fn state() -> RobotState {
        let mut s = RobotState::zeroed();
        s.header.publish_time_ns = 10;
        s.header.source_time_ns = 5;
        s
    }

    fn bad_floats() -> impl Strategy<Value = f64> {
        prop_oneof![
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(f64::NEG_INFINITY),
            (4.0f64..1e300).prop_map(|v| v),
            (-1e300f64..-4.0).prop_map(|v| v),
        ]
    }

    #[test]
    fn a_zeroed_sample_of_every_stream_is_valid_once_its_fixed_fields_are_set() {
        assert_eq!(state().validate(), Ok(()));
        assert_eq!(RobotCommand::zeroed().validate(), Ok(()));
        let mut image: Box<CameraImage> = bytemuck::zeroed_box();
        image.width = IMAGE_WIDTH as u32;
        image.height = IMAGE_HEIGHT as u32;
        image.stride = IMAGE_WIDTH as u32;
        image.encoding = encoding::MONO8;
        assert_eq!(image.validate(), Ok(()));
        assert_eq!(KinectSkeleton::zeroed().validate(), Ok(()));
        let mut table = ScrewTable::zeroed();
        assert!(table.validate().is_err(), "target 0 of an empty table");
        table.target = -1;
        assert_eq!(table.validate(), Ok(()));
        assert_eq!(SupervisorMode::zeroed().validate(), Ok(()));
        assert_eq!(ControllerStatus::zeroed().validate(), Ok(()));
        let mut truth = WorldTruth::zeroed();
        truth.tool_axis = [0.0, 1.0, 0.0];
        assert_eq!(truth.validate(), Ok(()));
        // The tool exactly facing the flank: -Y_B, one rounding long.
        truth.tool_axis = [0.0, -1.000_000_000_000_000_2, 0.0];
        assert_eq!(truth.validate(), Ok(()));
    }

    proptest! {
        #[test]
        fn any_bad_joint_value_is_rejected_with_its_index(i in 0usize..JOINTS, v in bad_floats()) {
            let mut s = state();
            s.q[i] = v;
            match s.validate() {
                Err(SampleError::NotFinite { field: "q", index }) => prop_assert_eq!(index, i),
                Err(SampleError::OutOfRange { field: "q", index, .. }) => prop_assert_eq!(index, i),
                other => prop_assert!(false, "unexpected {:?}", other),
            }
        }

        #[test]
        fn a_bad_skeleton_joint_is_rejected_only_while_tracked(j in 0usize..SKELETON_JOINTS, v in bad_floats()) {
            let mut k = KinectSkeleton::zeroed();
            k.joints[j][1] = if v.is_finite() { v * 10.0 } else { v };
            prop_assert_eq!(k.validate(), Ok(()));
            k.tracked = 1;
            prop_assert!(k.validate().is_err());
        }

        #[test]
        fn valid_joint_states_pass(q in proptest::array::uniform7(-3.0f64..3.0)) {
            let mut s = state();
            s.q = q;
            prop_assert_eq!(s.validate(), Ok(()));
        }
    }

    #[test]
    fn wrong_image_geometry_is_named() {
        let mut image: Box<CameraImage> = bytemuck::zeroed_box();
        image.width = 640;
        assert_eq!(
            image.validate(),
            Err(SampleError::WrongSize {
                field: "width",
                value: 640,
                expected: IMAGE_WIDTH as u64
            })
        );
    }

    #[test]
    fn unknown_enums_and_flags_are_rejected() {
        let mut c = RobotCommand::zeroed();
        c.mode = 9;
        assert!(matches!(
            c.validate(),
            Err(SampleError::UnknownValue {
                field: "mode",
                value: 9
            })
        ));
        let mut s = state();
        s.status = 1 << 7;
        assert!(matches!(
            s.validate(),
            Err(SampleError::UnknownValue {
                field: "status",
                ..
            })
        ));
        let mut m = SupervisorMode::zeroed();
        m.target_hole = MAX_HOLES as i32;
        assert!(matches!(
            m.validate(),
            Err(SampleError::OutOfRange {
                field: "target_hole",
                ..
            })
        ));
    }

    #[test]
    fn hole_tables_check_their_count_target_and_rows() {
        let mut t = ScrewTable::zeroed();
        t.target = -1;
        t.hole_count = MAX_HOLES as u32 + 1;
        assert!(matches!(
            t.validate(),
            Err(SampleError::OutOfRange {
                field: "hole_count",
                ..
            })
        ));
        t.hole_count = 1;
        t.target = 1;
        assert!(matches!(
            t.validate(),
            Err(SampleError::OutOfRange {
                field: "target",
                ..
            })
        ));
        t.target = 0;
        t.holes[0].correlation = f64::NAN;
        assert!(matches!(
            t.validate(),
            Err(SampleError::NotFinite {
                field: "holes.correlation",
                ..
            })
        ));
        // Rows past the count are not looked at.
        t.holes[0].correlation = 0.5;
        t.holes[5].correlation = f64::NAN;
        assert_eq!(t.validate(), Ok(()));
    }

    #[test]
    fn time_order_and_unit_axes_are_checked() {
        let mut s = state();
        s.header.source_time_ns = 11;
        assert!(matches!(s.validate(), Err(SampleError::TimeOrder { .. })));
        let mut truth = WorldTruth::zeroed();
        truth.tool_axis = [0.0, 0.9, 0.0];
        assert!(matches!(
            truth.validate(),
            Err(SampleError::OutOfRange {
                field: "tool_axis.norm",
                ..
            })
        ));
    }
}
