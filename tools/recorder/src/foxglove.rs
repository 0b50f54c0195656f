//! Foxglove well-known messages (JSON encoding), derived from the raw samples so that Foxglove
//! shows the cell without knowing our layouts (NOTES section 7: schema names exact, schema
//! encoding `jsonschema`, message encoding `json`, bytes base64, times `{sec, nsec}`).
//!
//! Everything here is pure: samples and poses in, `serde_json::Value` out.

use base64::Engine;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde_json::{json, Value};
use shared_types::robot::{LinkFrames, Pose, JOINTS};
use shared_types::samples::*;
use std::collections::BTreeMap;

/// The Foxglove channels the tap writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum FoxgloveTopic {
    /// The camera as `foxglove.CompressedImage`: every frame as JPEG, with the rest of the
    /// frame, so that readers rebuild camera/image from it.
    Camera,
    /// Base, links, tool, camera and Kinect frames as `foxglove.FrameTransforms`.
    Transforms,
    /// Measured joint positions and velocities as `foxglove.JointStates`.
    Joints,
    /// Mode transitions and controller halts as `foxglove.Log`.
    Log,
    /// The Kinect skeleton as `foxglove.SceneUpdate`.
    Skeleton,
    /// The vision hole table as `foxglove.SceneUpdate`.
    Screws,
    /// controller/status's mode, latch, e and q_dot as `robotcell.Controller`, for the Plot
    /// and State Transitions panels.
    Controller,
}

impl FoxgloveTopic {
    /// Every topic.
    pub const ALL: [FoxgloveTopic; 7] = [
        FoxgloveTopic::Camera,
        FoxgloveTopic::Transforms,
        FoxgloveTopic::Joints,
        FoxgloveTopic::Log,
        FoxgloveTopic::Skeleton,
        FoxgloveTopic::Screws,
        FoxgloveTopic::Controller,
    ];

    /// The MCAP topic.
    pub fn topic(self) -> &'static str {
        match self {
            FoxgloveTopic::Camera => "/foxglove/camera",
            FoxgloveTopic::Transforms => "/foxglove/tf",
            FoxgloveTopic::Joints => "/foxglove/joint_states",
            FoxgloveTopic::Log => "/foxglove/log",
            FoxgloveTopic::Skeleton => "/foxglove/skeleton",
            FoxgloveTopic::Screws => "/foxglove/screws",
            FoxgloveTopic::Controller => "/robotcell/controller",
        }
    }

    /// The well-known schema name, exactly as Foxglove expects it.
    pub fn schema_name(self) -> &'static str {
        match self {
            FoxgloveTopic::Camera => "foxglove.CompressedImage",
            FoxgloveTopic::Transforms => "foxglove.FrameTransforms",
            FoxgloveTopic::Joints => "foxglove.JointStates",
            FoxgloveTopic::Log => "foxglove.Log",
            FoxgloveTopic::Skeleton | FoxgloveTopic::Screws => "foxglove.SceneUpdate",
            FoxgloveTopic::Controller => "robotcell.Controller",
        }
    }

    /// The official JSON Schema (a copy of foxglove-schemas/jsonschema in this crate), or
    /// ours for `robotcell.Controller`.
    pub fn schema(self) -> &'static str {
        match self {
            FoxgloveTopic::Camera => include_str!("../schemas/CompressedImage.json"),
            FoxgloveTopic::Transforms => include_str!("../schemas/FrameTransforms.json"),
            FoxgloveTopic::Joints => include_str!("../schemas/JointStates.json"),
            FoxgloveTopic::Log => include_str!("../schemas/Log.json"),
            FoxgloveTopic::Skeleton | FoxgloveTopic::Screws => {
                include_str!("../schemas/SceneUpdate.json")
            }
            FoxgloveTopic::Controller => include_str!("../schemas/Controller.json"),
        }
    }
}

/// Frame ids of the 3D scene.
pub mod frames {
    /// Robot base B.
    pub const BASE: &str = "base";
    /// Links 1..7 are `link1` .. `link7`; link 7 is the flange E.
    pub const LINKS: [&str; 7] = [
        "link1", "link2", "link3", "link4", "link5", "link6", "link7",
    ];
    /// The tool tip.
    pub const TOOL: &str = "tool";
    /// The camera C.
    pub const CAMERA: &str = "camera";
    /// The Kinect K.
    pub const KINECT: &str = "kinect";
}

/// `{sec, nsec}` of a nanosecond time.
pub fn time(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn vector3(v: &Vector3<f64>) -> Value {
    json!({"x": v.x, "y": v.y, "z": v.z})
}

fn point(p: &[f64; 3]) -> Value {
    json!({"x": p[0], "y": p[1], "z": p[2]})
}

fn quaternion(r: &Matrix3<f64>) -> Value {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    json!({"x": q.i, "y": q.j, "z": q.k, "w": q.w})
}

fn transform(stamp: u64, parent: &str, child: &str, pose: &Pose) -> Value {
    json!({
        "timestamp": time(stamp),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": vector3(&pose.translation.vector),
        "rotation": quaternion(pose.rotation.matrix()),
    })
}

/// `foxglove.FrameTransforms`: base -> link1 -> ... -> link7, link7 -> tool and camera (the
/// calibrated `E_T_tool`, `E_T_C`), base -> kinect (`B_T_K`), from forward kinematics at q.
pub fn frame_transforms(
    stamp: u64,
    links: &LinkFrames,
    e_t_tool: &Pose,
    e_t_c: &Pose,
    b_t_k: &Pose,
) -> Value {
    let mut list = Vec::with_capacity(JOINTS + 3);
    let mut parent_pose = Pose::identity();
    let mut parent = frames::BASE;
    for (i, name) in frames::LINKS.iter().enumerate() {
        let b_t_i = links.frame(i + 1);
        list.push(transform(
            stamp,
            parent,
            name,
            &(parent_pose.inverse() * b_t_i),
        ));
        parent_pose = b_t_i;
        parent = name;
    }
    list.push(transform(stamp, parent, frames::TOOL, e_t_tool));
    list.push(transform(stamp, parent, frames::CAMERA, e_t_c));
    list.push(transform(stamp, frames::BASE, frames::KINECT, b_t_k));
    json!({ "transforms": list })
}

/// `foxglove.JointStates` of the measured joints.
pub fn joint_states(stamp: u64, state: &RobotState) -> Value {
    let joints: Vec<Value> = (0..JOINTS)
        .map(|i| {
            json!({
                "name": format!("joint{}", i + 1),
                "position": state.q[i],
                "velocity": state.q_dot[i],
            })
        })
        .collect();
    json!({"timestamp": time(stamp), "joints": joints})
}

/// Levels of `foxglove.Log`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogLevel {
    /// Normal operation (mode transitions).
    Info = 2,
    /// Something an operator must see (a latched halt).
    Error = 4,
}

/// `foxglove.Log`.
pub fn log(stamp: u64, level: LogLevel, name: &str, message: &str) -> Value {
    json!({
        "timestamp": time(stamp),
        "level": level as u8,
        "message": message,
        "name": name,
        "file": "",
        "line": 0,
    })
}

/// `robotcell.Controller` of one controller/status sample.
pub fn controller(stamp: u64, s: &ControllerStatus) -> Value {
    json!({
        "timestamp": time(stamp),
        "mode": Mode::from_wire(s.mode).map_or("?", Mode::short_name),
        "halt_reason": halt_reason_name(s.halt_reason),
        "target_hole": s.target_hole,
        "task_error": s.task_error,
        "q_dot": s.q_dot,
        "ct_progress": s.ct_progress,
    })
}

/// The log line of a supervisor transition, e.g. `SA (ScrewSeen), transition 3, hole 2`.
pub fn mode_message(mode: &SupervisorMode) -> String {
    let name = Mode::from_wire(mode.mode).map_or("unknown mode", Mode::short_name);
    let reason = TransitionReason::from_wire(mode.reason)
        .map_or_else(|| format!("reason {}", mode.reason), |r| format!("{r:?}"));
    let mut text = format!("{name} ({reason}), transition {}", mode.transition_count);
    if mode.target_hole >= 0 {
        text.push_str(&format!(
            ", {}",
            cell_runtime::log::hole_name(mode.target_hole)
        ));
    }
    text
}

/// The log line of a controller halt change.
pub fn halt_message(status: &ControllerStatus) -> (LogLevel, String) {
    if status.halt_latched != 0 {
        let reason = HaltReason::from_wire(status.halt_reason).map_or_else(
            || format!("reason {}", status.halt_reason),
            |r| format!("{r:?}"),
        );
        (LogLevel::Error, format!("fault halt latched: {reason}"))
    } else {
        (LogLevel::Info, "fault halt cleared (re-armed)".to_string())
    }
}

#[derive(Debug, Clone, Copy)]
struct Rgba(f64, f64, f64, f64);

fn color(c: Rgba) -> Value {
    json!({"r": c.0, "g": c.1, "b": c.2, "a": c.3})
}

fn identity_pose() -> Value {
    json!({"position": {"x": 0.0, "y": 0.0, "z": 0.0},
           "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}})
}

fn pose_at(p: &[f64; 3]) -> Value {
    json!({"position": point(p), "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}})
}

fn sphere(p: &[f64; 3], diameter: f64, c: Rgba) -> Value {
    json!({"pose": pose_at(p), "size": {"x": diameter, "y": diameter, "z": diameter},
           "color": color(c)})
}

fn text(p: &[f64; 3], s: &str) -> Value {
    json!({"pose": pose_at(p), "billboard": true, "font_size": 14.0, "scale_invariant": true,
           "color": color(Rgba(1.0, 1.0, 1.0, 1.0)), "text": s})
}

fn entity(
    stamp: u64,
    frame: &str,
    id: &str,
    spheres: Vec<Value>,
    lines: Vec<Value>,
    texts: Vec<Value>,
) -> Value {
    json!({
        "timestamp": time(stamp),
        "frame_id": frame,
        "id": id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": false,
        "metadata": [],
        "arrows": [], "cubes": [], "spheres": spheres, "cylinders": [], "lines": lines,
        "triangles": [], "texts": texts, "models": [],
    })
}

/// Bones of the OpenNI skeleton, as pairs of joint indices.
const BONES: [(SkeletonJoint, SkeletonJoint); 14] = {
    use SkeletonJoint::*;
    [
        (Head, Neck),
        (Neck, Torso),
        (Neck, LeftShoulder),
        (LeftShoulder, LeftElbow),
        (LeftElbow, LeftHand),
        (Neck, RightShoulder),
        (RightShoulder, RightElbow),
        (RightElbow, RightHand),
        (Torso, LeftHip),
        (LeftHip, LeftKnee),
        (LeftKnee, LeftFoot),
        (Torso, RightHip),
        (RightHip, RightKnee),
        (RightKnee, RightFoot),
    ]
};

/// `foxglove.SceneUpdate` of the skeleton in frame K: a sphere per joint (alpha = confidence)
/// and the bones. An untracked skeleton is drawn as nothing.
pub fn skeleton_scene(stamp: u64, s: &KinectSkeleton) -> Value {
    let (mut spheres, mut lines) = (Vec::new(), Vec::new());
    if s.tracked != 0 {
        for (p, &c) in s.joints.iter().zip(&s.confidence) {
            spheres.push(sphere(
                p,
                0.05,
                Rgba(0.2, 0.8, 1.0, f64::from(c).clamp(0.2, 1.0)),
            ));
        }
        let points: Vec<Value> = BONES
            .iter()
            .flat_map(|&(a, b)| [point(&s.joints[a as usize]), point(&s.joints[b as usize])])
            .collect();
        lines.push(json!({
            "type": 2, "pose": identity_pose(), "thickness": 0.02, "scale_invariant": false,
            "points": points, "color": color(Rgba(0.2, 0.8, 1.0, 1.0)), "colors": [], "indices": [],
        }));
    }
    let id = format!("user{}", s.user_id);
    json!({"deletions": [], "entities": [entity(stamp, frames::KINECT, &id, spheres, lines, vec![])]})
}

fn hole_color(state: u32, target: bool) -> Rgba {
    match (HoleState::from_wire(state), target) {
        (_, true) => Rgba(1.0, 0.1, 0.1, 1.0),
        (Some(HoleState::Inserted), _) => Rgba(1.0, 0.8, 0.0, 1.0),
        (Some(HoleState::Tightened), _) => Rgba(0.1, 0.9, 0.2, 1.0),
        (Some(HoleState::Occluded), _) => Rgba(0.5, 0.5, 0.5, 0.5),
        _ => Rgba(0.3, 0.3, 1.0, 0.8),
    }
}

/// `foxglove.SceneUpdate` of the vision hole table in frame B: a sphere per hole coloured by
/// state (the target red) and its name (`hole 2`, as in the log and Fig. 3).
pub fn screws_scene(stamp: u64, t: &ScrewTable) -> Value {
    let n = (t.hole_count as usize).min(MAX_HOLES);
    let (mut spheres, mut texts) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for (i, h) in t.holes[..n].iter().enumerate() {
        spheres.push(sphere(
            &h.base_position,
            0.012,
            hole_color(h.state, t.target == i as i32),
        ));
        texts.push(text(&h.base_position, &cell_runtime::log::hole_name(h.id)));
    }
    json!({"deletions": [], "entities": [entity(stamp, frames::BASE, "screws", spheres, vec![], texts)]})
}

/// Channel metadata of the camera channel: how its frames are encoded and whether the raw
/// frames are in the file too, so that a reader never guesses (read.rs).
pub fn camera_channel_metadata(jpeg_quality: u8, raw_frames: bool) -> BTreeMap<String, String> {
    let raw = match raw_frames {
        true => "camera/image (robotcell.raw)",
        false => "none",
    };
    BTreeMap::from([
        (
            "stream".to_string(),
            shared_types::streams::CAMERA_IMAGE.spec.name.to_string(),
        ),
        ("format".to_string(), "jpeg".to_string()),
        ("jpeg_quality".to_string(), jpeg_quality.to_string()),
        ("raw_frames".to_string(), raw.to_string()),
        (
            "frame_fields".to_string(),
            format!(
                "robotcell: the rest of {} (header, q_at_capture, width, height, encoding, stride)",
                crate::layout::CAMERA_IMAGE.type_name
            ),
        ),
    ])
}

/// `foxglove.CompressedImage` around the JPEG of `image`, in the camera frame, stamped with
/// its capture time. `robotcell` holds the rest of the frame, so that `cell replay` and
/// `cell eval recording` rebuild the [`CameraImage`] from this message alone.
pub fn camera_frame(image: &CameraImage, jpeg: &[u8]) -> Value {
    let h = &image.header;
    json!({
        "timestamp": time(h.source_time_ns),
        "frame_id": frames::CAMERA,
        "data": base64::engine::general_purpose::STANDARD.encode(jpeg),
        "format": "jpeg",
        "robotcell": {
            "sequence": h.sequence,
            "source_time_ns": h.source_time_ns,
            "publish_time_ns": h.publish_time_ns,
            "flags": h.flags,
            "q_at_capture": image.q_at_capture,
            "width": image.width,
            "height": image.height,
            "encoding": image.encoding,
            "stride": image.stride,
        },
    })
}

/// Why a camera channel message could not be turned back into a frame.
#[derive(Debug, thiserror::Error)]
pub enum CameraFrameError {
    /// Not the JSON [`camera_frame`] writes.
    #[error("not a robotcell camera frame: {0}")]
    Json(String),
    /// The data field is not base64.
    #[error("the data field is not base64: {0}")]
    Base64(#[from] base64::DecodeError),
    /// The JPEG or the frame's fields are wrong.
    #[error(transparent)]
    Jpeg(#[from] crate::jpeg::JpegError),
}

#[derive(serde::Deserialize)]
struct FrameJson {
    data: String,
    format: String,
    robotcell: FrameFields,
}

#[derive(serde::Deserialize)]
struct FrameFields {
    sequence: u64,
    source_time_ns: u64,
    publish_time_ns: u64,
    flags: u32,
    q_at_capture: [f64; JOINTS],
    width: u32,
    height: u32,
    encoding: u32,
    stride: u32,
}

/// Rebuilds into `image` the frame a [`camera_frame`] message holds, JPEG decoded.
pub fn parse_camera_frame(message: &[u8], image: &mut CameraImage) -> Result<(), CameraFrameError> {
    let m: FrameJson =
        serde_json::from_slice(message).map_err(|e| CameraFrameError::Json(e.to_string()))?;
    if m.format != "jpeg" {
        return Err(CameraFrameError::Json(format!(
            "format {:?}, expected \"jpeg\"",
            m.format
        )));
    }
    let f = m.robotcell;
    image.header = SampleHeader {
        sequence: f.sequence,
        source_time_ns: f.source_time_ns,
        publish_time_ns: f.publish_time_ns,
        flags: f.flags,
        reserved: 0,
    };
    image.q_at_capture = f.q_at_capture;
    image.width = f.width;
    image.height = f.height;
    image.encoding = f.encoding;
    image.stride = f.stride;
    crate::jpeg::check_geometry(image)?;
    let jpeg = base64::engine::general_purpose::STANDARD.decode(m.data)?;
    crate::jpeg::decode_into(&jpeg, &mut image.pixels)?;
    Ok(())
}
