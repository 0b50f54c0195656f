//! The field layout of every payload, written once as data, so a recording alone is enough to
//! decode its raw channels: each raw channel's schema carries its payload's [`Layout`] as JSON.
//!
//! The offsets here are literals, not `offset_of!`: the tests check them against the compiler,
//! so a layout change that forgot to bump the type name's version (`.v1`) fails here.

use serde_json::{json, Value};

/// Element type of a field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldType {
    /// Unsigned 8-bit integer.
    U8,
    /// Unsigned 32-bit integer, little endian.
    U32,
    /// Signed 32-bit integer, little endian.
    I32,
    /// Unsigned 64-bit integer, little endian.
    U64,
    /// IEEE 754 single precision, little endian.
    F32,
    /// IEEE 754 double precision, little endian.
    F64,
    /// A nested struct, described by the layout of that name.
    Struct(&'static Layout),
}

impl FieldType {
    /// Bytes of one element.
    pub fn size(self) -> usize {
        match self {
            FieldType::U8 => 1,
            FieldType::U32 | FieldType::I32 | FieldType::F32 => 4,
            FieldType::U64 | FieldType::F64 => 8,
            FieldType::Struct(layout) => layout.size,
        }
    }

    /// The name written into the schema.
    pub fn name(self) -> &'static str {
        match self {
            FieldType::U8 => "u8",
            FieldType::U32 => "u32",
            FieldType::I32 => "i32",
            FieldType::U64 => "u64",
            FieldType::F32 => "f32",
            FieldType::F64 => "f64",
            FieldType::Struct(layout) => layout.type_name,
        }
    }
}

/// One field of a `#[repr(C)]` payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    /// The Rust field name.
    pub name: &'static str,
    /// Byte offset from the start of the payload.
    pub offset: usize,
    /// Element type.
    pub ty: FieldType,
    /// Array shape; `[]` for a scalar, `[7]` for `[f64; 7]`, `[15, 3]` for `[[f64; 3]; 15]`.
    pub shape: &'static [usize],
}

impl Field {
    /// Number of elements (the product of the shape).
    pub fn count(&self) -> usize {
        self.shape.iter().product()
    }
    /// Bytes the field occupies.
    pub fn bytes(&self) -> usize {
        self.count() * self.ty.size()
    }
}

/// The layout of one `#[repr(C)]` struct.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// The layout-versioned type name, e.g. `robotcell.RobotState.v2`.
    pub type_name: &'static str,
    /// `size_of` the struct [bytes].
    pub size: usize,
    /// Fields in memory order.
    pub fields: &'static [Field],
}

impl Layout {
    /// The layout version, the number after the last `.v` of the type name.
    pub fn version(&self) -> Option<u32> {
        self.type_name.rsplit_once(".v")?.1.parse().ok()
    }

    /// The field of that name.
    pub fn field(&self, name: &str) -> Option<&Field> {
        self.fields.iter().find(|f| f.name == name)
    }

    /// This layout as JSON: type name, version, size, endianness, fields, and nested structs.
    pub fn to_json(&self) -> Value {
        let mut structs = serde_json::Map::new();
        self.collect_structs(&mut structs);
        json!({
            "type_name": self.type_name,
            "layout_version": self.version(),
            "size": self.size,
            "endianness": "little",
            "fields": fields_json(self.fields),
            "structs": structs,
        })
    }

    fn collect_structs(&self, into: &mut serde_json::Map<String, Value>) {
        for f in self.fields {
            if let FieldType::Struct(inner) = f.ty {
                into.insert(
                    inner.type_name.into(),
                    json!({"size": inner.size, "fields": fields_json(inner.fields)}),
                );
                inner.collect_structs(into);
            }
        }
    }

    /// The schema record's bytes for a raw channel of this payload.
    pub fn schema_data(&self) -> Vec<u8> {
        serde_json::to_vec_pretty(&self.to_json()).expect("a layout always serialises")
    }
}

fn fields_json(fields: &[Field]) -> Value {
    fields
        .iter()
        .map(|f| {
            json!({
                "name": f.name,
                "offset": f.offset,
                "type": f.ty.name(),
                "count": f.count(),
                "shape": f.shape,
            })
        })
        .collect()
}

const fn field(name: &'static str, offset: usize, ty: FieldType, shape: &'static [usize]) -> Field {
    Field {
        name,
        offset,
        ty,
        shape,
    }
}

use FieldType::*;

const HEADER: Field = field("header", 0, Struct(&SAMPLE_HEADER), &[]);

/// `SampleHeader`.
pub const SAMPLE_HEADER: Layout = Layout {
    type_name: "robotcell.SampleHeader.v2",
    size: 32,
    fields: &[
        field("sequence", 0, U64, &[]),
        field("source_time_ns", 8, U64, &[]),
        field("publish_time_ns", 16, U64, &[]),
        field("flags", 24, U32, &[]),
        field("reserved", 28, U32, &[]),
    ],
};

/// `RobotState`.
pub const ROBOT_STATE: Layout = Layout {
    type_name: "robotcell.RobotState.v2",
    size: 160,
    fields: &[
        HEADER,
        field("q", 32, F64, &[7]),
        field("q_dot", 88, F64, &[7]),
        field("status", 144, U32, &[]),
        field("fault_events", 148, U32, &[]),
        field("last_command_sequence", 152, U64, &[]),
    ],
};

/// `RobotCommand`.
pub const ROBOT_COMMAND: Layout = Layout {
    type_name: "robotcell.RobotCommand.v2",
    size: 208,
    fields: &[
        HEADER,
        field("q", 32, F64, &[7]),
        field("q_dot", 88, F64, &[7]),
        field("q_ddot", 144, F64, &[7]),
        field("mode", 200, U32, &[]),
        field("flags", 204, U32, &[]),
    ],
};

/// `CameraImage`.
pub const CAMERA_IMAGE: Layout = Layout {
    type_name: "robotcell.CameraImage.v2",
    size: 104 + 1024 * 768,
    fields: &[
        HEADER,
        field("q_at_capture", 32, F64, &[7]),
        field("width", 88, U32, &[]),
        field("height", 92, U32, &[]),
        field("encoding", 96, U32, &[]),
        field("stride", 100, U32, &[]),
        field("pixels", 104, U8, &[768, 1024]),
    ],
};

/// `KinectSkeleton`.
pub const KINECT_SKELETON: Layout = Layout {
    type_name: "robotcell.KinectSkeleton.v2",
    size: 464,
    fields: &[
        HEADER,
        field("joints", 32, F64, &[15, 3]),
        field("confidence", 392, F32, &[15]),
        field("tracked", 452, U32, &[]),
        field("user_id", 456, U32, &[]),
        field("reserved", 460, U32, &[]),
    ],
};

/// `Hole`, a row of `ScrewTable`.
pub const HOLE: Layout = Layout {
    type_name: "robotcell.Hole.v1",
    size: 56,
    fields: &[
        field("id", 0, U32, &[]),
        field("state", 4, U32, &[]),
        field("base_position", 8, F64, &[3]),
        field("image_point", 32, F64, &[2]),
        field("correlation", 48, F64, &[]),
    ],
};

/// `ScrewTable`.
pub const SCREW_TABLE: Layout = Layout {
    type_name: "robotcell.ScrewTable.v2",
    size: 104 + 32 * 56,
    fields: &[
        HEADER,
        field("image_sequence", 32, U64, &[]),
        field("q_at_capture", 40, F64, &[7]),
        field("hole_count", 96, U32, &[]),
        field("target", 100, I32, &[]),
        field("holes", 104, Struct(&HOLE), &[32]),
    ],
};

/// `SupervisorMode`.
pub const SUPERVISOR_MODE: Layout = Layout {
    type_name: "robotcell.SupervisorMode.v3",
    size: 88,
    fields: &[
        HEADER,
        field("mode", 32, U32, &[]),
        field("reason", 36, U32, &[]),
        field("transition_count", 40, U64, &[]),
        field("mode_since_ns", 48, U64, &[]),
        field("hand_point", 56, F64, &[3]),
        field("target_hole", 80, I32, &[]),
        field("reserved", 84, U32, &[]),
    ],
};

/// `RtReport`, the controller's real-time set-up in `ControllerStatus`.
pub const RT_REPORT: Layout = Layout {
    type_name: "robotcell.RtReport.v1",
    size: 32,
    fields: &[
        field("policy", 0, U32, &[]),
        field("priority", 4, I32, &[]),
        field("fifo_refusal", 8, U32, &[]),
        field("memory_locked", 12, U32, &[]),
        field("memory_refusal", 16, U32, &[]),
        field("reserved", 20, U32, &[]),
        field("cpus", 24, U64, &[]),
    ],
};

/// `ControllerStatus`.
pub const CONTROLLER_STATUS: Layout = Layout {
    type_name: "robotcell.ControllerStatus.v3",
    size: 336,
    fields: &[
        HEADER,
        field("mode", 32, U32, &[]),
        field("halt_reason", 36, U32, &[]),
        field("halt_latched", 40, U32, &[]),
        field("target_hole", 44, I32, &[]),
        field("task_error", 48, F64, &[6]),
        field("q_dot", 96, F64, &[7]),
        field("ct_progress", 152, F64, &[]),
        field("tightened_mask", 160, U64, &[]),
        field("ticks", 168, U64, &[]),
        field("overruns", 176, U64, &[]),
        field("wakeup_histogram", 184, U32, &[16]),
        field("compute_ns", 248, U64, &[]),
        field("compute_ns_max", 256, U64, &[]),
        field("wakeup_ns_max", 264, U64, &[]),
        field("refused_rearms", 272, U64, &[]),
        field("refused_replayed", 280, U64, &[]),
        field("refused_targets", 288, U64, &[]),
        field("last_refusal", 296, U32, &[]),
        field("robot_status", 300, U32, &[]),
        field("rt", 304, Struct(&RT_REPORT), &[]),
    ],
};

/// `RearmRequest`.
pub const REARM_REQUEST: Layout = Layout {
    type_name: "robotcell.RearmRequest.v3",
    size: 40,
    fields: &[
        HEADER,
        field("requester_pid", 32, U32, &[]),
        field("clears", 36, U32, &[]),
    ],
};

/// `TruthHole`, a row of `WorldTruth`.
pub const TRUTH_HOLE: Layout = Layout {
    type_name: "robotcell.TruthHole.v1",
    size: 32,
    fields: &[
        field("position", 0, F64, &[3]),
        field("state", 24, U32, &[]),
        field("id", 28, U32, &[]),
    ],
};

/// `WorldTruth`.
pub const WORLD_TRUTH: Layout = Layout {
    type_name: "robotcell.WorldTruth.v2",
    size: 152 + 32 * 32,
    fields: &[
        HEADER,
        field("hand", 32, F64, &[3]),
        field("tool_tip", 56, F64, &[3]),
        field("tool_axis", 80, F64, &[3]),
        field("contact_position", 104, F64, &[3]),
        field("contact_axis_offset", 128, F64, &[]),
        field("hand_present", 136, U32, &[]),
        field("hole_count", 140, U32, &[]),
        field("contact", 144, U32, &[]),
        field("contact_hole", 148, I32, &[]),
        field("holes", 152, Struct(&TRUTH_HOLE), &[32]),
    ],
};

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{offset_of, size_of};
    use shared_types::samples::*;

    /// Checks the table against the compiler: the field names in order, each offset, the
    /// size, and that the fields tile the struct with no gap (the payloads are Pod).
    macro_rules! check_layout {
        ($layout:expr, $t:ty, [$($f:ident),* $(,)?]) => {{
            let layout: &Layout = &$layout;
            let names: Vec<&str> = layout.fields.iter().map(|f| f.name).collect();
            assert_eq!(names, vec![$(stringify!($f)),*], "{}", layout.type_name);
            $(
                assert_eq!(
                    layout.field(stringify!($f)).unwrap().offset,
                    offset_of!($t, $f),
                    "{}.{}", layout.type_name, stringify!($f)
                );
            )*
            assert_eq!(layout.size, size_of::<$t>(), "{}", layout.type_name);
            let mut end = 0;
            for f in layout.fields {
                assert_eq!(f.offset, end, "gap before {}.{}", layout.type_name, f.name);
                end = f.offset + f.bytes();
            }
            assert_eq!(end, layout.size, "{} tail", layout.type_name);
        }};
    }

    #[test]
    fn offsets_and_sizes_match_the_compiler() {
        check_layout!(
            SAMPLE_HEADER,
            SampleHeader,
            [sequence, source_time_ns, publish_time_ns, flags, reserved]
        );
        check_layout!(
            ROBOT_STATE,
            RobotState,
            [
                header,
                q,
                q_dot,
                status,
                fault_events,
                last_command_sequence
            ]
        );
        check_layout!(
            ROBOT_COMMAND,
            RobotCommand,
            [header, q, q_dot, q_ddot, mode, flags]
        );
        check_layout!(
            CAMERA_IMAGE,
            CameraImage,
            [
                header,
                q_at_capture,
                width,
                height,
                encoding,
                stride,
                pixels
            ]
        );
        check_layout!(
            KINECT_SKELETON,
            KinectSkeleton,
            [header, joints, confidence, tracked, user_id, reserved]
        );
        check_layout!(
            HOLE,
            Hole,
            [id, state, base_position, image_point, correlation]
        );
        check_layout!(
            SCREW_TABLE,
            ScrewTable,
            [
                header,
                image_sequence,
                q_at_capture,
                hole_count,
                target,
                holes
            ]
        );
        check_layout!(
            SUPERVISOR_MODE,
            SupervisorMode,
            [
                header,
                mode,
                reason,
                transition_count,
                mode_since_ns,
                hand_point,
                target_hole,
                reserved
            ]
        );
        check_layout!(
            CONTROLLER_STATUS,
            ControllerStatus,
            [
                header,
                mode,
                halt_reason,
                halt_latched,
                target_hole,
                task_error,
                q_dot,
                ct_progress,
                tightened_mask,
                ticks,
                overruns,
                wakeup_histogram,
                compute_ns,
                compute_ns_max,
                wakeup_ns_max,
                refused_rearms,
                refused_replayed,
                refused_targets,
                last_refusal,
                robot_status,
                rt
            ]
        );
        check_layout!(
            RT_REPORT,
            RtReport,
            [
                policy,
                priority,
                fifo_refusal,
                memory_locked,
                memory_refusal,
                reserved,
                cpus
            ]
        );
        check_layout!(REARM_REQUEST, RearmRequest, [header, requester_pid, clears]);
        check_layout!(TRUTH_HOLE, TruthHole, [position, state, id]);
        check_layout!(
            WORLD_TRUTH,
            WorldTruth,
            [
                header,
                hand,
                tool_tip,
                tool_axis,
                contact_position,
                contact_axis_offset,
                hand_present,
                hole_count,
                contact,
                contact_hole,
                holes
            ]
        );
    }

    #[test]
    fn the_schema_json_names_nested_structs_and_the_version() {
        let v = SCREW_TABLE.to_json();
        assert_eq!(v["type_name"], "robotcell.ScrewTable.v2");
        assert_eq!(v["layout_version"], 2);
        assert_eq!(v["fields"][5]["type"], "robotcell.Hole.v1");
        assert_eq!(v["fields"][5]["count"], 32);
        assert_eq!(v["structs"]["robotcell.Hole.v1"]["size"], 56);
        assert_eq!(
            v["structs"]["robotcell.SampleHeader.v2"]["fields"][3]["offset"],
            24
        );
    }
}
