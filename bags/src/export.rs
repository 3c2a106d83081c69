//! The training-data export in Rust: the same arrays as `scripts/export_robomimic.py`, written
//! as a NumPy `.npz` ([`crate::npz`]) instead of HDF5 (which would need libhdf5, a C library).
//!
//! Every HDF5 dataset `path` of the Python export is the `.npz` member `path` (`numpy.load`
//! key; file `path.npy`) with the same dtype, shape and values: `data/demo_N/actions`,
//! `…/rewards`, `…/dones`, `…/obs/<key>`, `…/next_obs/<key>`, `mask/train`, `mask/valid`. The
//! HDF5 attributes are the member `attributes.json`: an object keyed by group path (`data`:
//! `total`, `env_args` — the same JSON text —; `data/demo_N`: `num_samples`, `bag`,
//! `segment_index`). The rules (steps, observations, actions, masks) are the Python script's;
//! see its docstring and the package README. A pytest exports the same bags with both and
//! compares them array by array.

use hitl_core::panda::ARM_JOINTS;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use hitl_tamp_msgs::msg::{ObjectStateArray, Segment};
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::geometry_msgs::msg::PoseStamped;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::sensor_msgs::msg::{Image, JointState};
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::std_msgs::msg::Float64MultiArray;

use crate::cdr;
use crate::npz::{NpzError, NpzWriter};
use crate::reader::BagReader;

/// End-effector displacement per step that maps to action 1, m (robomimic's OSC_POSE).
pub const MAX_DELTA_POS_M: f64 = 0.05;
/// End-effector rotation per step that maps to action 1, rad.
pub const MAX_DELTA_ROT_RAD: f64 = 0.5;

/// Errors of the export (a bag that does not read is skipped, not an error).
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// Writing the file failed.
    #[error(transparent)]
    Npz(#[from] NpzError),
}

/// What an export wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExportSummary {
    /// Demos written.
    pub demos: usize,
    /// Samples over all demos.
    pub samples: usize,
    /// Bags that gave nothing, with the reason.
    pub skipped: Vec<String>,
}

/// One observation value: floats (with their shape) or an image.
#[derive(Debug, Clone, PartialEq)]
enum Value {
    Floats(Vec<f64>),
    Image {
        height: usize,
        width: usize,
        data: Vec<u8>,
    },
}

impl Value {
    fn shape(&self) -> Vec<usize> {
        match self {
            Value::Floats(v) => vec![v.len()],
            Value::Image { height, width, .. } => vec![*height, *width, 3],
        }
    }
}

struct HumanSegment {
    index: u32,
    start_ns: u64,
    end_ns: Option<u64>,
    success: bool,
}

#[derive(Default)]
struct Episode {
    times: Vec<u64>,
    obs: BTreeMap<String, Vec<Value>>,
    gripper: Vec<f64>,
    segments: Vec<HumanSegment>,
}

fn image(m: &Image) -> Result<Value, String> {
    if m.encoding != "rgb8" {
        return Err(format!("image encoding {} is not rgb8", m.encoding));
    }
    let (h, w, step) = (m.height as usize, m.width as usize, m.step as usize);
    if step < w * 3 || m.data.len() < h * step {
        return Err(format!(
            "image of {} bytes is not {h} rows of {step}",
            m.data.len()
        ));
    }
    let mut data = Vec::with_capacity(h * w * 3);
    for r in 0..h {
        data.extend_from_slice(&m.data[r * step..r * step + w * 3]);
    }
    Ok(Value::Image {
        height: h,
        width: w,
        data,
    })
}

const TOPICS: [&str; 7] = [
    "/ee_pose",
    "/joint_states",
    "/gripper_controller/commands",
    "/camera/front/image_raw",
    "/camera/wrist/image_raw",
    "/segment",
    "/objects/ground_truth",
];

/// The exporter's observation, built from a robot's messages as they arrive: the latest
/// `ee_pose`, `joint_states`, gripper command and camera images, and one step per
/// `objects/ground_truth` message. [`export_npz`] reads bags through it and the policy runner
/// builds its live observation through it, so a deployed policy sees exactly what it was trained
/// on.
///
/// Keys: `robot0_eef_pos` (3), `robot0_eef_quat` (4, x y z w), `robot0_gripper_qpos` (2, the
/// finger joints; zeros until `joint_states` names them), `robot0_joint_pos` (7), `object` (7 per
/// object: position, quaternion), `fixture_joint_pos` (the scene's articulated fixtures' joints in
/// `joint_states` order after the robot's, e.g. Coffee's `lid_hinge`; only when there are some),
/// `agentview_image` and `robot0_eye_in_hand_image` (rgb8).
#[derive(Debug, Clone)]
pub struct ObservationBuilder {
    latest: BTreeMap<String, Value>,
    gripper: f64,
}

impl Default for ObservationBuilder {
    fn default() -> Self {
        Self::new()
    }
}

const FINGER_JOINTS: [&str; 2] = ["panda_finger_joint1", "panda_finger_joint2"];

impl ObservationBuilder {
    /// No message seen yet; the gripper counts as open (−1).
    pub fn new() -> Self {
        Self {
            latest: BTreeMap::new(),
            gripper: -1.0,
        }
    }

    /// An `ee_pose` message.
    pub fn ee_pose(&mut self, p: &PoseStamped) {
        let (x, q) = (&p.pose.position, &p.pose.orientation);
        self.latest
            .insert("robot0_eef_pos".into(), Value::Floats(vec![x.x, x.y, x.z]));
        self.latest.insert(
            "robot0_eef_quat".into(),
            Value::Floats(vec![q.x, q.y, q.z, q.w]),
        );
    }

    /// A `joint_states` message.
    pub fn joint_states(&mut self, js: &JointState) {
        let at = |n: &str| {
            js.name
                .iter()
                .position(|x| x == n)
                .and_then(|i| js.position.get(i).copied())
        };
        let fingers: Vec<f64> = FINGER_JOINTS.iter().filter_map(|n| at(n)).collect();
        if fingers.len() == 2 {
            self.latest
                .insert("robot0_gripper_qpos".into(), Value::Floats(fingers));
        }
        let arm: Vec<f64> = ARM_JOINTS.iter().filter_map(|n| at(n)).collect();
        if arm.len() == ARM_JOINTS.len() {
            self.latest
                .insert("robot0_joint_pos".into(), Value::Floats(arm));
        }
        let fixtures: Vec<f64> = js
            .name
            .iter()
            .zip(&js.position)
            .filter(|(n, _)| {
                !ARM_JOINTS.contains(&n.as_str()) && !FINGER_JOINTS.contains(&n.as_str())
            })
            .map(|(_, &p)| p)
            .collect();
        if !fixtures.is_empty() {
            self.latest
                .insert("fixture_joint_pos".into(), Value::Floats(fixtures));
        }
    }

    /// A `gripper_controller/commands` message: the gripper part of the action (+1 close, −1
    /// open).
    pub fn gripper_command(&mut self, c: &Float64MultiArray) {
        if let Some(&v) = c.data.first() {
            self.gripper = if v > 0.0 { 1.0 } else { -1.0 };
        }
    }

    /// The last gripper command as an action value (+1 close, −1 open).
    pub fn gripper(&self) -> f64 {
        self.gripper
    }

    fn image(&mut self, key: &str, m: &Image) -> Result<(), String> {
        self.latest.insert(key.into(), image(m)?);
        Ok(())
    }

    /// The step an `objects/ground_truth` message makes; `None` before the first `ee_pose`.
    fn step(&self, a: &ObjectStateArray) -> Option<BTreeMap<String, Value>> {
        if !self.latest.contains_key("robot0_eef_pos") {
            return None;
        }
        let mut obj = Vec::with_capacity(7 * a.objects.len());
        for o in &a.objects {
            let (p, q) = (&o.pose.position, &o.pose.orientation);
            obj.extend_from_slice(&[p.x, p.y, p.z, q.x, q.y, q.z, q.w]);
        }
        let mut step = self.latest.clone();
        step.insert("object".into(), Value::Floats(obj));
        step.entry("robot0_gripper_qpos".into())
            .or_insert_with(|| Value::Floats(vec![0.0, 0.0]));
        Some(step)
    }

    /// The low-dimensional keys of the step an `objects/ground_truth` message makes (images
    /// left out); `None` before the first `ee_pose`.
    pub fn low_dim_step(&self, a: &ObjectStateArray) -> Option<BTreeMap<String, Vec<f64>>> {
        let step = self.step(a)?;
        Some(
            step.into_iter()
                .filter_map(|(k, v)| match v {
                    Value::Floats(f) => Some((k, f)),
                    Value::Image { .. } => None,
                })
                .collect(),
        )
    }
}

fn read_episode(dir: &Path) -> Result<Episode, String> {
    let bag = BagReader::open(dir).map_err(|e| e.to_string())?;
    let mut messages: Vec<_> = bag
        .messages()
        .collect::<Result<_, _>>()
        .map_err(|e| e.to_string())?;
    messages.sort_by_key(|m| m.log_time_ns);
    let mut ep = Episode::default();
    let mut obs = ObservationBuilder::new();
    let mut segments: BTreeMap<u32, HumanSegment> = BTreeMap::new();
    for m in messages {
        let topic = m.topic.as_str();
        if !TOPICS.iter().any(|s| topic.ends_with(s)) {
            continue;
        }
        let t = m.log_time_ns;
        let bad = |e: cdr::CdrError| format!("{topic}: {e}");
        if topic.ends_with("/ee_pose") {
            obs.ee_pose(&cdr::decode(&m.data).map_err(bad)?);
        } else if topic.ends_with("/joint_states") {
            obs.joint_states(&cdr::decode(&m.data).map_err(bad)?);
        } else if topic.ends_with("/gripper_controller/commands") {
            obs.gripper_command(&cdr::decode(&m.data).map_err(bad)?);
        } else if topic.ends_with("/camera/front/image_raw") {
            obs.image("agentview_image", &cdr::decode(&m.data).map_err(bad)?)?;
        } else if topic.ends_with("/camera/wrist/image_raw") {
            obs.image(
                "robot0_eye_in_hand_image",
                &cdr::decode(&m.data).map_err(bad)?,
            )?;
        } else if topic.ends_with("/segment") {
            let s: Segment = cdr::decode(&m.data).map_err(bad)?;
            if s.kind != Segment::HUMAN {
                continue;
            }
            let seg = segments
                .entry(s.segment_index)
                .or_insert_with(|| HumanSegment {
                    index: s.segment_index,
                    start_ns: t,
                    end_ns: None,
                    success: false,
                });
            if s.event == Segment::END {
                seg.end_ns = Some(t);
                seg.success = s.success;
            } else {
                seg.start_ns = t;
            }
        } else if topic.ends_with("/objects/ground_truth") {
            let a: ObjectStateArray = cdr::decode(&m.data).map_err(bad)?;
            let Some(step) = obs.step(&a) else {
                continue;
            };
            ep.times.push(t);
            for (k, v) in step {
                ep.obs.entry(k).or_default().push(v);
            }
            ep.gripper.push(obs.gripper());
        }
    }
    // Keys first seen after some steps: the earlier steps get their first value.
    let n = ep.times.len();
    for vals in ep.obs.values_mut() {
        if vals.len() < n {
            let mut filled = vec![vals[0].clone(); n - vals.len()];
            filled.append(vals);
            *vals = filled;
        }
    }
    ep.segments = segments.into_values().collect();
    Ok(ep)
}

fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// Rotation vector (axis × angle, rad) of a unit quaternion (x, y, z, w).
fn axis_angle(q: [f64; 4]) -> [f64; 3] {
    let n = norm(&q);
    let mut q = q.map(|x| x / n);
    if q[3] < 0.0 {
        q = q.map(|x| -x);
    }
    let s = norm(&q[..3]);
    if s < 1e-12 {
        return [2.0 * q[0], 2.0 * q[1], 2.0 * q[2]];
    }
    let angle = 2.0 * s.atan2(q[3]);
    [q[0] / s * angle, q[1] / s * angle, q[2] / s * angle]
}

/// The N − 1 actions (row-major N−1 × 7) between N end-effector poses.
fn actions_of(pos: &[[f64; 3]], quat: &[[f64; 4]], gripper: &[f64]) -> Vec<f32> {
    let mut out = Vec::with_capacity(7 * pos.len().saturating_sub(1));
    for k in 0..pos.len().saturating_sub(1) {
        for (next, now) in pos[k + 1].iter().zip(&pos[k]) {
            let dp = (next - now) / MAX_DELTA_POS_M;
            out.push(dp.clamp(-1.0, 1.0) as f32);
        }
        let [x, y, z, w] = quat[k];
        let dr = axis_angle(quat_mul(quat[k + 1], [-x, -y, -z, w]));
        for d in dr {
            out.push((d / MAX_DELTA_ROT_RAD).clamp(-1.0, 1.0) as f32);
        }
        out.push(gripper[k + 1] as f32);
    }
    out
}

/// `env_args` exactly as the Python script writes it (`json.dumps` with its default separators).
pub fn env_args(task: &str) -> String {
    format!(
        "{{\"env_name\": {}, \"type\": 1, \"env_kwargs\": {{\"controller\": \"OSC_POSE\", \
         \"max_delta_pos_m\": {MAX_DELTA_POS_M}, \"max_delta_rot_rad\": {MAX_DELTA_ROT_RAD}, \
         \"source\": \"hitl-tamp ros2 bags\"}}}}",
        serde_json::Value::from(task)
    )
}

fn floats(v: &[Value], idx: &[usize]) -> Vec<f64> {
    idx.iter()
        .flat_map(|&i| match &v[i] {
            Value::Floats(f) => f.clone(),
            Value::Image { .. } => Vec::new(),
        })
        .collect()
}

/// Exports the HUMAN segments of `bags` into the `.npz` file `out` (see the module docs).
pub fn export_npz(
    bags: &[PathBuf],
    out: &Path,
    task: &str,
    valid_fraction: f64,
) -> Result<ExportSummary, ExportError> {
    let mut w = NpzWriter::create(out)?;
    let mut skipped = Vec::new();
    let mut names: Vec<String> = Vec::new();
    let mut total = 0usize;
    let mut attrs = serde_json::Map::new();
    for bag in bags {
        let ep = match read_episode(bag) {
            Ok(ep) => ep,
            Err(e) => {
                skipped.push(format!("{}: {e}", bag.display()));
                continue;
            }
        };
        let mut found = false;
        for seg in &ep.segments {
            let end = seg.end_ns.unwrap_or(i64::MAX as u64);
            let idx: Vec<usize> = (0..ep.times.len())
                .filter(|&i| ep.times[i] >= seg.start_ns && ep.times[i] <= end)
                .collect();
            if idx.len() < 2 {
                continue;
            }
            found = true;
            let name = format!("demo_{}", names.len());
            let g = format!("data/{name}");
            let pos: Vec<[f64; 3]> = floats(&ep.obs["robot0_eef_pos"], &idx)
                .chunks(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect();
            let quat: Vec<[f64; 4]> = floats(&ep.obs["robot0_eef_quat"], &idx)
                .chunks(4)
                .map(|c| [c[0], c[1], c[2], c[3]])
                .collect();
            let grip: Vec<f64> = idx.iter().map(|&i| ep.gripper[i]).collect();
            let acts = actions_of(&pos, &quat, &grip);
            let n = idx.len() - 1;
            w.add_f32(&format!("{g}/actions"), &[n, 7], &acts)?;
            let mut rewards = vec![0.0f32; n];
            let mut dones = vec![0u8; n];
            dones[n - 1] = 1;
            if seg.success {
                rewards[n - 1] = 1.0;
            }
            w.add_f32(&format!("{g}/rewards"), &[n], &rewards)?;
            w.add_u8(&format!("{g}/dones"), &[n], &dones)?;
            for (key, vals) in &ep.obs {
                let shape = vals[idx[0]].shape();
                let mut full = vec![n];
                full.extend_from_slice(&shape);
                for (part, range) in [("obs", &idx[..n]), ("next_obs", &idx[1..])] {
                    let member = format!("{g}/{part}/{key}");
                    if matches!(vals[idx[0]], Value::Image { .. }) {
                        let data: Vec<u8> = range
                            .iter()
                            .flat_map(|&i| match &vals[i] {
                                Value::Image { data, .. } => data.clone(),
                                Value::Floats(_) => Vec::new(),
                            })
                            .collect();
                        w.add_u8(&member, &full, &data)?;
                    } else {
                        w.add_f64(&member, &full, &floats(vals, range))?;
                    }
                }
            }
            attrs.insert(
                g,
                serde_json::json!({
                    "num_samples": n,
                    "bag": bag.display().to_string(),
                    "segment_index": seg.index,
                }),
            );
            names.push(name);
            total += n;
        }
        if !found {
            skipped.push(format!(
                "{}: no HUMAN segment with at least 2 steps",
                bag.display()
            ));
        }
    }
    // Python's round() rounds half to even.
    let mut n_valid = (names.len() as f64 * valid_fraction)
        .round_ties_even()
        .max(0.0) as usize;
    if names.len() >= 2 {
        n_valid = n_valid.max(1);
    }
    n_valid = n_valid.min(names.len());
    let split = names.len() - n_valid;
    w.add_strings("mask/train", &names[..split])?;
    w.add_strings("mask/valid", &names[split..])?;
    attrs.insert(
        "data".into(),
        serde_json::json!({ "total": total, "env_args": env_args(task) }),
    );
    let text = serde_json::to_vec_pretty(&serde_json::Value::Object(attrs))
        .expect("a JSON value serializes");
    w.add_file("attributes.json", &text)?;
    w.finish()?;
    Ok(ExportSummary {
        demos: names.len(),
        samples: total,
        skipped,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observation_builder_steps_only_after_a_pose_and_reports_fixture_joints() {
        let mut b = ObservationBuilder::new();
        let objects = ObjectStateArray::default();
        assert!(
            b.low_dim_step(&objects).is_none(),
            "no step before the first ee_pose"
        );
        b.ee_pose(&PoseStamped::default());
        let step = b.low_dim_step(&objects).expect("a step after ee_pose");
        assert_eq!(step["robot0_gripper_qpos"], vec![0.0, 0.0]);
        assert!(!step.contains_key("fixture_joint_pos"));
        let mut names: Vec<String> = ARM_JOINTS.iter().map(|s| s.to_string()).collect();
        names.extend(FINGER_JOINTS.iter().map(|s| s.to_string()));
        names.push("lid_hinge".into());
        let mut position: Vec<f64> = (0..7).map(f64::from).collect();
        position.extend([0.01, 0.02, 1.25]);
        b.joint_states(&JointState {
            name: names,
            position,
            ..Default::default()
        });
        let step = b.low_dim_step(&objects).unwrap();
        assert_eq!(step["robot0_gripper_qpos"], vec![0.01, 0.02]);
        assert_eq!(step["fixture_joint_pos"], vec![1.25]);
        assert_eq!(step["robot0_joint_pos"].len(), 7);
        assert_eq!(b.gripper(), -1.0);
        b.gripper_command(&Float64MultiArray {
            data: vec![0.5],
            ..Default::default()
        });
        assert_eq!(b.gripper(), 1.0);
    }

    #[test]
    fn axis_angle_of_known_rotations() {
        let half = 0.3_f64;
        let q = [0.0, 0.0, half.sin(), half.cos()];
        let r = axis_angle(q);
        assert!((r[2] - 0.6).abs() < 1e-12 && r[0] == 0.0 && r[1] == 0.0);
        // The negated quaternion is the same rotation.
        let r2 = axis_angle(q.map(|x| -x));
        assert!((r2[2] - 0.6).abs() < 1e-12);
        assert_eq!(axis_angle([0.0, 0.0, 0.0, 1.0]), [0.0, 0.0, 0.0]);
    }

    #[test]
    fn actions_scale_clip_and_take_the_next_gripper() {
        let pos = [[0.0, 0.0, 0.0], [0.01, -0.2, 0.0]];
        let quat = [[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.1f64.sin(), 0.1f64.cos()]];
        let a = actions_of(&pos, &quat, &[-1.0, 1.0]);
        assert_eq!(a.len(), 7);
        assert!((a[0] - 0.2).abs() < 1e-6, "{a:?}");
        assert_eq!(a[1], -1.0);
        assert!((a[5] - 0.4).abs() < 1e-6);
        assert_eq!(a[6], 1.0);
    }

    #[test]
    fn env_args_is_pythons_json() {
        let v: serde_json::Value = serde_json::from_str(&env_args("square")).unwrap();
        assert_eq!(v["env_name"], "square");
        assert_eq!(v["env_kwargs"]["max_delta_pos_m"], 0.05);
        assert!(env_args("square").starts_with("{\"env_name\": \"square\", \"type\": 1, "));
    }
}
