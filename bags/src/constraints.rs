//! Learning `PreAttach` and `AttachGrasp` constraints from recorded human segments (paper
//! Sec. 3.2), written as the constraints file of decision 0006.
//!
//! For each HUMAN segment of a bag and each attachment `(object, target)` it concerns (the
//! task's `Attached` goals whose object and target are the first and last `action_args` of the
//! segment; all of them when the arguments name none, e.g. FULL_TELEOP's `full_teleop`), the
//! bag's states are walked in order. A state is one `objects/ground_truth` message with the
//! latest `ee_pose`, gripper command and `task_state` before it. The learner finds the first
//! state where `GoodAttach(object, target)` holds, then searches backward for the first state
//! where the robot holds `object` and the two objects' shapes are at least `delta_m` apart
//! (their clearance, the smallest distance between them, from the task's geometry:
//! [`crate::clearance`]), and logs the object's pose in the target's frame (PreAttach) and in
//! the hand frame (AttachGrasp) there.
//!
//! δ is a clearance, not a distance between origins: an object's origin may sit anywhere in
//! it (the Square peg's is at its mid-height, 10 cm below its top), so a δ between origins
//! can pick a state where the nut is already around the peg, a pose the planner cannot carry
//! the nut into.
//!
//! `GoodAttach` is `hitl_core::task::TaskDef::good_attach` on the state's object poses (robot
//! base frame turned into the world frame with the task's `robot_base`), or the recorded
//! `task_state` listing `Attached(object, target)` (the simulator's own evaluation, which also
//! knows contacts and joints that a bag does not carry). The robot holds `object` when the last
//! gripper command closes (> 0) and the object's origin is within [`HOLD_RADIUS_M`] of the
//! hand (the bag has no grasp state).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use hitl_core::se3::{pose_from_xyz_quat_xyzw, pose_to_xyz_quat_xyzw, Pose};
use hitl_core::task::{TaskDef, WorldState, ATTACHED};
use hitl_tamp_msgs::msg::{ObjectStateArray, Segment, TaskState};
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::geometry_msgs::msg::{
    Pose as PoseMsg, PoseStamped,
};
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::std_msgs::msg::Float64MultiArray;
use serde::{Deserialize, Serialize};

use crate::cdr;
use crate::clearance::ShapeCover;
use crate::reader::{BagReader, ReadError};

/// The `format` of the constraints file.
pub const FORMAT: &str = "hitl-tamp-constraints/v1";

/// An object within this distance (m) of the hand, with the gripper closed, counts as held.
pub const HOLD_RADIUS_M: f64 = 0.15;

/// Topic suffixes the learner needs.
pub const REQUIRED_TOPICS: [&str; 4] = [
    "/ee_pose",
    "/objects/ground_truth",
    "/segment",
    "/gripper_controller/commands",
];

/// One pose of the file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FilePose {
    /// Position, m.
    pub position: [f64; 3],
    /// Unit quaternion (x, y, z, w).
    pub quaternion_xyzw: [f64; 4],
}

impl FilePose {
    fn from_pose(p: &Pose) -> Self {
        let (position, quaternion_xyzw) = pose_to_xyz_quat_xyzw(p);
        Self {
            position,
            quaternion_xyzw,
        }
    }
}

/// Where a file entry came from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DemoRef {
    /// The bag directory.
    pub bag: String,
    /// The segment's index in its episode.
    pub segment_index: u32,
    /// The control step of the pre-contact state (`task_state.step` when recorded, else the
    /// index of the objects message in the bag).
    pub step: u64,
}

/// The constraints of one attach action.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionConstraints {
    /// The action, `attach`.
    pub action: String,
    /// The object attached.
    pub object: String,
    /// What it is attached to.
    pub target: String,
    /// Object poses in the target's frame, one per demo.
    pub pre_attach: Vec<FilePose>,
    /// Object poses in the hand frame, one per demo.
    pub attach_grasp: Vec<FilePose>,
    /// Where each entry came from.
    pub demos: Vec<DemoRef>,
}

/// The constraints file (decision 0006).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConstraintsFile {
    /// [`FORMAT`].
    pub format: String,
    /// The task.
    pub task: String,
    /// The clearance δ used: the smallest distance between the two objects' shapes at the
    /// pre-contact states, m.
    pub delta_m: f64,
    /// One entry per attach action with at least one demo.
    pub actions: Vec<ActionConstraints>,
}

/// Why a bag or a segment gave nothing.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Skip {
    /// The bag lacks topics (or they have no messages).
    MissingTopics {
        /// The bag.
        bag: PathBuf,
        /// The missing topic suffixes.
        topics: Vec<String>,
    },
    /// The bag has no HUMAN segment.
    NoHumanSegments {
        /// The bag.
        bag: PathBuf,
    },
    /// The bag does not open or read.
    Unreadable {
        /// The bag.
        bag: PathBuf,
        /// The error.
        error: String,
    },
    /// The bag was recorded for another task.
    OtherTask {
        /// The bag.
        bag: PathBuf,
        /// Its task.
        task: String,
    },
    /// A segment in which `GoodAttach` never holds, or no pre-contact state precedes it.
    NoConstraint {
        /// The bag.
        bag: PathBuf,
        /// The segment.
        segment_index: u32,
        /// The attachment.
        attachment: (String, String),
        /// Why.
        reason: String,
    },
}

impl std::fmt::Display for Skip {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Skip::MissingTopics { bag, topics } => write!(
                f,
                "{}: skipped: no messages on {}",
                bag.display(),
                topics.join(", ")
            ),
            Skip::NoHumanSegments { bag } => {
                write!(f, "{}: skipped: no HUMAN segment", bag.display())
            }
            Skip::Unreadable { bag, error } => write!(f, "{}: skipped: {error}", bag.display()),
            Skip::OtherTask { bag, task } => {
                write!(f, "{}: skipped: recorded for task {task}", bag.display())
            }
            Skip::NoConstraint {
                bag,
                segment_index,
                attachment,
                reason,
            } => write!(
                f,
                "{}: segment {segment_index}: Attached({}, {}): {reason}",
                bag.display(),
                attachment.0,
                attachment.1
            ),
        }
    }
}

/// Errors of learning.
#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    /// The task is not a shipped one or does not load.
    #[error("task {0}: {1}")]
    Task(String, String),
    /// The task has no `Attached` goal (no human action to learn).
    #[error("task {0} has no Attached goal")]
    NoAttachments(String),
    /// δ must be finite and non-negative.
    #[error("delta_m must be finite and >= 0, not {0}")]
    Delta(f64),
}

/// The result of [`learn`]: the file (possibly with no actions) and what was skipped.
#[derive(Debug, Clone, PartialEq)]
pub struct Learned {
    /// The constraints.
    pub file: ConstraintsFile,
    /// Bags and segments that gave nothing, with the reason.
    pub skipped: Vec<Skip>,
}

#[derive(Debug, Clone)]
struct State {
    log_time_ns: u64,
    step: u64,
    objects: BTreeMap<String, Pose>,
    hand: Option<Pose>,
    gripper_closed: bool,
    attached: Vec<(String, String)>,
}

struct HumanSegment {
    index: u32,
    args: Vec<String>,
    start_ns: u64,
    end_ns: u64,
}

/// A pose as the `geometry_msgs/Pose` of the recorded topics (the inverse of how the learner
/// reads them); for writers of test and fixture bags.
pub fn pose_msg(p: &Pose) -> PoseMsg {
    let (xyz, q) = pose_to_xyz_quat_xyzw(p);
    let mut m = PoseMsg::default();
    m.position.x = xyz[0];
    m.position.y = xyz[1];
    m.position.z = xyz[2];
    m.orientation.x = q[0];
    m.orientation.y = q[1];
    m.orientation.z = q[2];
    m.orientation.w = q[3];
    m
}

fn pose_of(p: &PoseMsg) -> Option<Pose> {
    let xyz = [p.position.x, p.position.y, p.position.z];
    let q = [
        p.orientation.x,
        p.orientation.y,
        p.orientation.z,
        p.orientation.w,
    ];
    pose_from_xyz_quat_xyzw(xyz, q).ok()
}

fn read_states(bag: &BagReader) -> Result<(Vec<State>, Vec<HumanSegment>), ReadError> {
    let mut states = Vec::new();
    let mut segments: BTreeMap<u32, HumanSegment> = BTreeMap::new();
    let mut hand = None;
    let mut gripper_closed = false;
    let mut attached = Vec::new();
    let mut task_step = None;
    let mut count = 0u64;
    let mut messages: Vec<_> = bag.messages().collect::<Result<_, _>>()?;
    messages.sort_by_key(|m| m.log_time_ns);
    for m in messages {
        let t = m.log_time_ns;
        if m.topic.ends_with("/ee_pose") {
            if let Ok(p) = cdr::decode::<PoseStamped>(&m.data) {
                hand = pose_of(&p.pose);
            }
        } else if m.topic.ends_with("/gripper_controller/commands") {
            if let Ok(c) = cdr::decode::<Float64MultiArray>(&m.data) {
                if let Some(&v) = c.data.first() {
                    gripper_closed = v > 0.0;
                }
            }
        } else if m.topic.ends_with("/task_state") {
            if let Ok(s) = cdr::decode::<TaskState>(&m.data) {
                task_step = Some(s.step);
                attached = s
                    .holding
                    .iter()
                    .filter(|l| l.predicate == ATTACHED && !l.negated && l.args.len() == 2)
                    .map(|l| (l.args[0].clone(), l.args[1].clone()))
                    .collect();
            }
        } else if m.topic.ends_with("/segment") {
            if let Ok(s) = cdr::decode::<Segment>(&m.data) {
                if s.kind == Segment::HUMAN {
                    let e = segments.entry(s.segment_index).or_insert(HumanSegment {
                        index: s.segment_index,
                        args: s.action_args.clone(),
                        start_ns: t,
                        end_ns: u64::MAX,
                    });
                    if s.event == Segment::END {
                        e.end_ns = t;
                    } else {
                        e.start_ns = t;
                        e.args = s.action_args;
                    }
                }
            }
        } else if m.topic.ends_with("/objects/ground_truth") {
            if let Ok(a) = cdr::decode::<ObjectStateArray>(&m.data) {
                let objects = a
                    .objects
                    .iter()
                    .filter_map(|o| pose_of(&o.pose).map(|p| (o.name.clone(), p)))
                    .collect();
                states.push(State {
                    log_time_ns: t,
                    step: task_step.unwrap_or(count),
                    objects,
                    hand,
                    gripper_closed,
                    attached: attached.clone(),
                });
                count += 1;
            }
        }
    }
    Ok((states, segments.into_values().collect()))
}

fn held(s: &State, object: &str) -> bool {
    match (s.hand, s.objects.get(object)) {
        (Some(hand), Some(obj)) => {
            s.gripper_closed && (hand.inverse() * obj).translation.vector.norm() <= HOLD_RADIUS_M
        }
        _ => false,
    }
}

fn good_attach(task: &TaskDef, base: &Pose, s: &State, object: &str, target: &str) -> bool {
    if s.attached.iter().any(|(o, t)| o == object && t == target) {
        return true;
    }
    let mut world = WorldState::default();
    for (name, p) in &s.objects {
        world.poses.insert(name.clone(), base * p);
    }
    if held(s, object) {
        world.set_held(Some(object));
    }
    let Some(pose) = world.poses.get(object).copied() else {
        return false;
    };
    task.good_attach(object, &pose, target, &world)
        .unwrap_or(false)
}

/// The shapes of an attachment's two objects (joints at the task's initial positions: a bag
/// carries no joint positions).
struct Geometry {
    object: ShapeCover,
    target: Vec<(Pose, hitl_core::geometry::Shape)>,
}

impl Geometry {
    fn of(task: &TaskDef, object: &str, target: &str) -> Option<Self> {
        let joints = task.initial_joint_positions();
        let object = ShapeCover::new(&task.object(object)?.shapes_at(&joints)).ok()?;
        let target = task.object(target)?.shapes_at(&joints);
        (!object.is_empty() && !target.is_empty()).then_some(Self { object, target })
    }

    /// The clearance between the object at `object` and the target at `target` (same frame).
    fn clearance_m(&self, object: &Pose, target: &Pose) -> f64 {
        self.object.clearance_m(object, &self.target, target)
    }
}

/// Learns the constraints of `task` from `bags` with clearance `delta_m` (the smallest
/// distance between the object's and the target's shapes at the pre-contact state).
pub fn learn(task_name: &str, bags: &[PathBuf], delta_m: f64) -> Result<Learned, LearnError> {
    if !delta_m.is_finite() || delta_m < 0.0 {
        return Err(LearnError::Delta(delta_m));
    }
    let task = hitl_core::task::builtin(task_name)
        .ok_or_else(|| LearnError::Task(task_name.into(), "not a shipped task".into()))?
        .map_err(|e| LearnError::Task(task_name.into(), e.to_string()))?;
    let attachments = task.attachments();
    if attachments.is_empty() {
        return Err(LearnError::NoAttachments(task_name.into()));
    }
    let base = task.robot_base.pose();
    let mut actions: Vec<ActionConstraints> = attachments
        .iter()
        .map(|(o, t)| ActionConstraints {
            action: "attach".into(),
            object: o.clone(),
            target: t.clone(),
            pre_attach: Vec::new(),
            attach_grasp: Vec::new(),
            demos: Vec::new(),
        })
        .collect();
    let mut skipped = Vec::new();
    for dir in bags {
        learn_bag(&task, &base, dir, delta_m, &mut actions, &mut skipped);
    }
    actions.retain(|a| !a.demos.is_empty());
    Ok(Learned {
        file: ConstraintsFile {
            format: FORMAT.into(),
            task: task_name.into(),
            delta_m,
            actions,
        },
        skipped,
    })
}

fn learn_bag(
    task: &TaskDef,
    base: &Pose,
    dir: &Path,
    delta_m: f64,
    actions: &mut [ActionConstraints],
    skipped: &mut Vec<Skip>,
) {
    let unreadable = |e: ReadError| Skip::Unreadable {
        bag: dir.to_owned(),
        error: e.to_string(),
    };
    let bag = match BagReader::open(dir) {
        Ok(b) => b,
        Err(e) => return skipped.push(unreadable(e)),
    };
    if let Some(t) = bag.metadata().custom_data.get("task") {
        if t != &task.name {
            return skipped.push(Skip::OtherTask {
                bag: dir.to_owned(),
                task: t.clone(),
            });
        }
    }
    let missing: Vec<String> = REQUIRED_TOPICS
        .iter()
        .filter(|suffix| {
            !bag.metadata()
                .topics_with_message_count
                .iter()
                .any(|t| t.topic_metadata.name.ends_with(*suffix) && t.message_count > 0)
        })
        .map(|s| s.trim_start_matches('/').to_owned())
        .collect();
    if !missing.is_empty() {
        return skipped.push(Skip::MissingTopics {
            bag: dir.to_owned(),
            topics: missing,
        });
    }
    let (states, segments) = match read_states(&bag) {
        Ok(x) => x,
        Err(e) => return skipped.push(unreadable(e)),
    };
    if segments.is_empty() {
        return skipped.push(Skip::NoHumanSegments {
            bag: dir.to_owned(),
        });
    }
    for seg in &segments {
        let named: Vec<usize> = actions
            .iter()
            .enumerate()
            .filter(|(_, a)| {
                seg.args.first() == Some(&a.object) && seg.args.last() == Some(&a.target)
            })
            .map(|(i, _)| i)
            .collect();
        let which = if named.is_empty() {
            (0..actions.len()).collect()
        } else {
            named
        };
        let window: Vec<&State> = states
            .iter()
            .filter(|s| s.log_time_ns >= seg.start_ns && s.log_time_ns <= seg.end_ns)
            .collect();
        for i in which {
            let (object, target) = (actions[i].object.clone(), actions[i].target.clone());
            let no = |reason: &str| Skip::NoConstraint {
                bag: dir.to_owned(),
                segment_index: seg.index,
                attachment: (object.clone(), target.clone()),
                reason: reason.into(),
            };
            let Some(first) = window
                .iter()
                .position(|s| good_attach(task, base, s, &object, &target))
            else {
                skipped.push(no("GoodAttach never holds in the segment"));
                continue;
            };
            let Some(geometry) = Geometry::of(task, &object, &target) else {
                skipped.push(no("the task has no shapes for the object or the target"));
                continue;
            };
            let found = window[..first].iter().rev().find(|s| {
                let (Some(o), Some(t)) = (s.objects.get(&object), s.objects.get(&target)) else {
                    return false;
                };
                held(s, &object) && geometry.clearance_m(o, t) >= delta_m
            });
            let Some(s) = found else {
                skipped.push(no(
                    "no earlier state of the segment holds the object with at least delta_m clearance from the target",
                ));
                continue;
            };
            let (o, t) = (s.objects[&object], s.objects[&target]);
            let hand = s.hand.unwrap_or_else(Pose::identity);
            let a = &mut actions[i];
            a.pre_attach.push(FilePose::from_pose(&(t.inverse() * o)));
            a.attach_grasp
                .push(FilePose::from_pose(&(hand.inverse() * o)));
            a.demos.push(DemoRef {
                bag: dir.display().to_string(),
                segment_index: seg.index,
                step: s.step,
            });
        }
    }
}

/// Synthetic Square demonstrations, for tests: a scripted approach-and-insert of the nut with
/// HUMAN segment events, written with this crate's writer.
pub mod scripted {
    use super::*;
    use crate::encoder::{EncoderOptions, Topic};
    use crate::msgdef;
    use crate::writer::{BagWriter, WriteError};
    use hitl_tamp_msgs::msg::{Literal, ObjectState};
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    /// The Square peg's pose in the world (hitl_core's square.toml).
    pub const PEG_WORLD: [f64; 3] = [0.23, 0.10, 0.85];

    /// How a scripted demo goes.
    #[derive(Debug, Clone)]
    pub struct Script {
        /// Nut offset from the peg axis in x and y, m.
        pub offset_xy_m: [f64; 2],
        /// Nut yaw about z, rad.
        pub yaw_rad: f64,
        /// Nut height of the first state (world z), m.
        pub start_z_m: f64,
        /// Lowest nut height (world z), m.
        pub end_z_m: f64,
        /// Descent per state, m.
        pub step_m: f64,
        /// The nut in the hand frame.
        pub grasp: Pose,
        /// Record the segment events.
        pub segments: bool,
        /// Report `Attached(square_nut, square_peg)` in `task_state` once it holds by pose.
        pub task_state_literal: bool,
    }

    impl Default for Script {
        fn default() -> Self {
            Self {
                offset_xy_m: [0.004, -0.003],
                yaw_rad: 0.3,
                start_z_m: 1.0525,
                end_z_m: 0.855,
                step_m: 0.005,
                grasp: Pose::from_parts(
                    Translation3::new(-0.07, 0.0, 0.0),
                    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
                ),
                segments: true,
                task_state_literal: false,
            }
        }
    }

    /// The nut's world pose at state `k` of `script`.
    pub fn nut_world(script: &Script, k: usize) -> Pose {
        Pose::from_parts(
            Translation3::new(
                PEG_WORLD[0] + script.offset_xy_m[0],
                PEG_WORLD[1] + script.offset_xy_m[1],
                script.start_z_m - script.step_m * k as f64,
            ),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), script.yaw_rad),
        )
    }

    /// Writes a demo bag into `dir` (which must not exist); returns the number of states.
    pub fn write_demo(dir: &Path, script: &Script) -> Result<usize, WriteError> {
        let task = hitl_core::task::builtin("square")
            .and_then(Result::ok)
            .expect("the shipped square task loads");
        let base = task.robot_base.pose();
        let mut w = BagWriter::create(dir, msgdef::builtin(), EncoderOptions::default())?;
        w.set_custom_data("task", "square")?;
        let topic = |n: &str, t: &str| Topic::new(format!("/robot_0/{n}"), t);
        let ee = w.add_topic(&topic("ee_pose", "geometry_msgs/msg/PoseStamped"))?;
        let objs = w.add_topic(&topic(
            "objects/ground_truth",
            "hitl_tamp_msgs/msg/ObjectStateArray",
        ))?;
        let grip = w.add_topic(&topic(
            "gripper_controller/commands",
            "std_msgs/msg/Float64MultiArray",
        ))?;
        let ts = w.add_topic(&topic("task_state", "hitl_tamp_msgs/msg/TaskState"))?;
        let seg = w.add_topic(&topic("segment", "hitl_tamp_msgs/msg/Segment"))?;
        let t0 = 1_000_000_000_000u64;
        let enc = |v: &dyn erased::Encode| v.encode();
        let segment = |event| Segment {
            episode_id: "robot_0/0001".into(),
            segment_index: 1,
            kind: Segment::HUMAN,
            event,
            action: "attach".into(),
            action_args: ["square_nut", "g0", "p0", "q0", "ph0", "qh0", "square_peg"]
                .map(String::from)
                .to_vec(),
            success: event == Segment::END,
            ..Segment::default()
        };
        let grip_msg = Float64MultiArray {
            data: vec![1.0],
            ..Float64MultiArray::default()
        };
        w.write(grip, t0, t0, &enc(&grip_msg))?;
        if script.segments {
            w.write(seg, t0 + 1, t0 + 1, &enc(&segment(Segment::START)))?;
        }
        let peg_world = Pose::from_parts(
            Translation3::new(PEG_WORLD[0], PEG_WORLD[1], PEG_WORLD[2]),
            UnitQuaternion::identity(),
        );
        let n = ((script.start_z_m - script.end_z_m) / script.step_m).floor() as usize + 1;
        for k in 0..n {
            let t = t0 + 10 + k as u64 * 50_000_000;
            let nut = base.inverse() * nut_world(script, k);
            let peg = base.inverse() * peg_world;
            let hand = nut * script.grasp.inverse();
            let ps = PoseStamped {
                pose: pose_msg(&hand),
                ..PoseStamped::default()
            };
            w.write(ee, t, t, &enc(&ps))?;
            let mut arr = ObjectStateArray::default();
            for (name, p) in [("square_nut", nut), ("square_peg", peg)] {
                arr.objects.push(ObjectState {
                    name: name.into(),
                    kind: name.into(),
                    pose: pose_msg(&p),
                    ..ObjectState::default()
                });
            }
            let world_z = script.start_z_m - script.step_m * k as f64;
            let holds = world_z < task.table_top_z_m + 0.05
                && script.offset_xy_m.iter().all(|d| d.abs() < 0.03);
            let state = TaskState {
                task: "square".into(),
                step: 100 + k as u64,
                holding: if script.task_state_literal && holds {
                    vec![Literal {
                        predicate: ATTACHED.into(),
                        args: vec!["square_nut".into(), "square_peg".into()],
                        negated: false,
                    }]
                } else {
                    Vec::new()
                },
                ..TaskState::default()
            };
            w.write(ts, t + 1, t + 1, &enc(&state))?;
            w.write(objs, t + 2, t + 2, &enc(&arr))?;
        }
        if script.segments {
            let t = t0 + 20 + n as u64 * 50_000_000;
            w.write(seg, t, t, &enc(&segment(Segment::END)))?;
        }
        w.close()?;
        Ok(n)
    }

    mod erased {
        /// Object-safe CDR encoding for the helper above.
        pub trait Encode {
            fn encode(&self) -> Vec<u8>;
        }
        impl<T: serde::Serialize> Encode for T {
            fn encode(&self) -> Vec<u8> {
                crate::cdr::encode(self).expect("test messages encode")
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::scripted::{write_demo, Script, PEG_WORLD};
    use super::*;

    fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
    }

    #[test]
    fn three_scripted_square_demos_give_three_paired_constraints() {
        let tmp = tempfile::tempdir().unwrap();
        let offsets = [[0.004, -0.003], [-0.002, 0.001], [0.0, 0.006]];
        let mut bags = Vec::new();
        for (i, off) in offsets.iter().enumerate() {
            let dir = tmp.path().join(format!("demo{i}"));
            let script = Script {
                offset_xy_m: *off,
                task_state_literal: i == 2,
                ..Script::default()
            };
            write_demo(&dir, &script).unwrap();
            bags.push(dir);
        }
        let learned = learn("square", &bags, 0.05).unwrap();
        assert!(learned.skipped.is_empty(), "{:?}", learned.skipped);
        let f = &learned.file;
        assert_eq!(f.format, FORMAT);
        assert_eq!(f.actions.len(), 1);
        let a = &f.actions[0];
        assert_eq!(
            (a.object.as_str(), a.target.as_str()),
            ("square_nut", "square_peg")
        );
        assert_eq!(a.pre_attach.len(), 3);
        assert_eq!(a.attach_grasp.len(), 3);
        let script = Script::default();
        let (g_xyz, g_q) = pose_to_xyz_quat_xyzw(&script.grasp);
        for (k, off) in offsets.iter().enumerate() {
            // Descending 5 mm a state from z = 1.0525, GoodAttach (z < 0.87) first holds at
            // 0.8675; backward, the first state whose shapes are at least 5 cm apart is at
            // z = 1.0125: the nut's bottom (z − 0.01) 5.25 cm above the peg's top (0.95);
            // at 1.0075 the gap is at most hypot(4.75, 0.675) cm < 5 cm.
            let p = &a.pre_attach[k];
            assert!(
                close(&p.position, &[off[0], off[1], 1.0125 - PEG_WORLD[2]], 1e-9),
                "{k}: {:?}",
                p.position
            );
            let half = 0.15_f64; // yaw 0.3 about z
            assert!(close(
                &p.quaternion_xyzw,
                &[0.0, 0.0, half.sin(), half.cos()],
                1e-9
            ));
            let g = &a.attach_grasp[k];
            assert!(close(&g.position, &g_xyz, 1e-9), "{:?}", g.position);
            let same = close(&g.quaternion_xyzw, &g_q, 1e-9)
                || close(&g.quaternion_xyzw, &g_q.map(|x| -x), 1e-9);
            assert!(same, "{:?} vs {g_q:?}", g.quaternion_xyzw);
            assert_eq!(a.demos[k].segment_index, 1);
            assert_eq!(a.demos[k].step, 100 + 8);
            assert_eq!(a.demos[k].bag, bags[k].display().to_string());
        }
        // The JSON has decision 0006's fields.
        let json: serde_json::Value = serde_json::to_value(f).unwrap();
        for key in ["format", "task", "delta_m", "actions"] {
            assert!(json.get(key).is_some(), "{key}");
        }
        assert!(json["actions"][0]["pre_attach"][0]["quaternion_xyzw"].is_array());
    }

    #[test]
    fn delta_moves_the_pre_contact_state_back() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("demo");
        write_demo(&dir, &Script::default()).unwrap();
        let near = learn("square", std::slice::from_ref(&dir), 0.02).unwrap();
        let far = learn("square", std::slice::from_ref(&dir), 0.08).unwrap();
        let z = |l: &Learned| l.file.actions[0].pre_attach[0].position[2];
        // The default script's nut (turned 0.3 rad, off axis) overlaps the peg's top in xy, so
        // the clearance is the height of its bottom over the peg's top (0.95). First state
        // backward >= 2 cm clear: z = 0.9825 (2.25 cm); >= 8 cm: z = 1.0425 (8.25 cm).
        assert!(
            (z(&near) - (0.9825 - PEG_WORLD[2])).abs() < 1e-9,
            "{}",
            z(&near)
        );
        assert!(
            (z(&far) - (1.0425 - PEG_WORLD[2])).abs() < 1e-9,
            "{}",
            z(&far)
        );
        // Nothing that far up: a δ the demo never clears skips the segment.
        let none = learn("square", std::slice::from_ref(&dir), 0.2).unwrap();
        assert!(none.file.actions.is_empty());
        assert!(
            none.skipped[0]
                .to_string()
                .contains("at least delta_m clearance"),
            "{}",
            none.skipped[0]
        );
    }

    /// Issue 6 regression: δ was measured between the objects' origins. The Square peg's
    /// origin is at its mid-height, 10 cm below its top, so with the default δ (5 cm) the
    /// learned PreAttach had the nut already around the peg (5.25 cm above the peg's origin),
    /// and the planner answered NO_PLAN to every request. δ is the clearance between the
    /// shapes: the nut must be above the peg's top with 5 cm to spare.
    #[test]
    fn delta_is_a_clearance_between_shapes_not_between_origins() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("demo");
        // Centred and square to the peg, as a human inserts it; from 25.25 cm above the peg's
        // origin down to 0.75 cm above it.
        let script = Script {
            offset_xy_m: [0.0, 0.0],
            yaw_rad: 0.0,
            start_z_m: 1.1025,
            ..Script::default()
        };
        write_demo(&dir, &script).unwrap();
        let learned = learn("square", std::slice::from_ref(&dir), 0.05).unwrap();
        assert!(learned.skipped.is_empty(), "{:?}", learned.skipped);
        let p = &learned.file.actions[0].pre_attach[0].position;
        let task = hitl_core::task::builtin("square").unwrap().unwrap();
        let peg_top = task
            .object("square_peg")
            .unwrap()
            .shapes()
            .iter()
            .map(|(pose, s)| s.max_along(pose, &nalgebra::Vector3::z()))
            .fold(f64::NEG_INFINITY, f64::max);
        let nut_bottom_below_origin = 0.01;
        // The old rule's answer: the first state 5 cm from the peg's origin, nut around the peg.
        assert!(
            p[2] - nut_bottom_below_origin > peg_top,
            "PreAttach z {} puts the nut's bottom below the peg's top {peg_top}",
            p[2]
        );
        // Exactly: the nearest points are the peg's top edge and the nut's inner bottom edge,
        // 6.75 mm apart sideways, so the gap in z must be >= sqrt(0.05² − 0.00675²) = 4.954 cm
        // (the clearance is exact between boxes); states come every 5 mm:
        // at 0.1625 in the peg frame the gap in z is 5.25 cm (clearance 5.29 cm), at 0.1575
        // only 4.75 cm (clearance 4.80 cm).
        assert!((p[2] - 0.1625).abs() < 1e-9, "{}", p[2]);
        assert!(p[0].abs() < 1e-9 && p[1].abs() < 1e-9, "{p:?}");
    }

    #[test]
    fn bags_without_topics_segments_or_success_are_reported_and_skipped() {
        let tmp = tempfile::tempdir().unwrap();
        let good = tmp.path().join("good");
        write_demo(&good, &Script::default()).unwrap();
        let no_segments = tmp.path().join("no_segments");
        write_demo(
            &no_segments,
            &Script {
                segments: false,
                ..Script::default()
            },
        )
        .unwrap();
        let never_inserted = tmp.path().join("never_inserted");
        write_demo(
            &never_inserted,
            &Script {
                end_z_m: 0.95,
                ..Script::default()
            },
        )
        .unwrap();
        let missing = tmp.path().join("nothing_here");
        let learned = learn(
            "square",
            &[
                good.clone(),
                no_segments.clone(),
                never_inserted.clone(),
                missing.clone(),
            ],
            0.05,
        )
        .unwrap();
        assert_eq!(learned.file.actions[0].demos.len(), 1);
        let text: Vec<String> = learned.skipped.iter().map(ToString::to_string).collect();
        assert_eq!(text.len(), 3, "{text:?}");
        assert!(
            text[0].contains("no_segments") && text[0].contains("segment"),
            "{}",
            text[0]
        );
        assert!(
            matches!(&learned.skipped[0], Skip::MissingTopics { topics, .. } if topics == &["segment"])
        );
        assert!(text[1].contains("never_inserted") && text[1].contains("GoodAttach never holds"));
        assert!(text[2].contains("nothing_here"));
        // Errors of the call itself.
        assert!(matches!(
            learn("no_such_task", std::slice::from_ref(&good), 0.05),
            Err(LearnError::Task(..))
        ));
        assert!(matches!(
            learn("square", &[good], f64::NAN),
            Err(LearnError::Delta(_))
        ));
    }
}
