//! The learned-constraints file of decision 0006 (`hitl-tamp-constraints/v1`) and the
//! documented per-task defaults used when a task has no file.
//!
//! An entry pairs a `PreAttach` pose (the object in the target's frame) with an `AttachGrasp`
//! (the object in the `panda_hand_tcp` frame) from the same demonstration; the planner draws
//! entries uniformly and always uses both halves of one entry together.

use std::path::{Path, PathBuf};

use hitl_core::se3::Pose;
use hitl_core::task::{ObjectRole, TaskDef};
use nalgebra::{Quaternion, Translation3, UnitQuaternion, Vector3};
use serde_json::Value as Json;

use super::grasps::{grasp_candidates, GraspCandidate};

/// The `format` string of a constraints file.
pub const CONSTRAINTS_FORMAT: &str = "hitl-tamp-constraints/v1";

/// Height of the default pre-attach pose above contact, metres (decision 0006's `delta_m`
/// default: the object's lowest point this far above the target's highest point).
pub const DEFAULT_DELTA_M: f64 = 0.05;

/// Smallest distance from the Square nut's centre to the grasp point of its default attach
/// grasps, metres (sim_robot README: nearer, the wrist meets the peg top before the nut
/// reaches the table).
pub const SQUARE_MIN_HANDLE_REACH_M: f64 = 0.065;

/// How far below the grasped face the finger tips of a *shallow* default attach grasp reach,
/// metres: a person puts a pod into a cup holding it by its upper part (sim_robot's scripted
/// operator: the pads' lower edges 12 mm under the pod's top), so the fingers stay above the
/// rim while the pod goes in.
pub const SHALLOW_GRIP_M: f64 = 0.012;

/// Default attach grasps whose hand lets the object go this much less far down into its
/// target than the best one are dropped, metres (see [`insertion_reach_m`]).
pub const REACH_TIE_M: f64 = 0.002;

/// Longest descent below the pre-attach pose that [`insertion_reach_m`] looks at, metres.
pub const MAX_REACH_M: f64 = 0.3;

/// One demonstrated (or default) pre-contact state.
#[derive(Debug, Clone, PartialEq)]
pub struct ConstraintEntry {
    /// The object's pose in the target's frame (`PreAttach`).
    pub pre_attach: Pose,
    /// The object's pose in the hand (`panda_hand_tcp`) frame (`AttachGrasp`).
    pub attach_grasp: Pose,
    /// Finger opening per finger while holding with this grasp, metres (from the object's
    /// shape; files do not carry it).
    pub finger_m: f64,
}

/// The entries of one `attach(object, …, target)` action.
#[derive(Debug, Clone, PartialEq)]
pub struct AttachConstraints {
    /// The attached object.
    pub object: String,
    /// What it is attached to.
    pub target: String,
    /// Paired entries (never empty).
    pub entries: Vec<ConstraintEntry>,
}

/// Where a task's constraints came from.
#[derive(Debug, Clone, PartialEq)]
pub enum ConstraintSource {
    /// A learned file.
    File(PathBuf),
    /// The documented defaults ([`default_constraints`]).
    Defaults,
}

/// A task's learned (or default) `PreAttach` / `AttachGrasp` constraints.
#[derive(Debug, Clone, PartialEq)]
pub struct Constraints {
    /// Task name.
    pub task: String,
    /// Pre-contact distance of the demonstrations, metres.
    pub delta_m: f64,
    /// Per attach action.
    pub actions: Vec<AttachConstraints>,
    /// File or defaults.
    pub source: ConstraintSource,
}

impl Constraints {
    /// The entries for `attach(object, …, target)`, if any.
    pub fn for_pair(&self, object: &str, target: &str) -> Option<&AttachConstraints> {
        self.actions
            .iter()
            .find(|a| a.object == object && a.target == target)
    }

    /// The entries of any attach action of `object`.
    pub fn for_object(&self, object: &str) -> Option<&AttachConstraints> {
        self.actions.iter().find(|a| a.object == object)
    }

    /// Whether these are the documented defaults.
    pub fn is_default(&self) -> bool {
        self.source == ConstraintSource::Defaults
    }
}

/// Why a constraints file was rejected.
#[derive(Debug, thiserror::Error)]
pub enum ConstraintsError {
    /// The file exists but could not be read.
    #[error("cannot read constraints file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Not JSON.
    #[error("constraints file {origin}: invalid JSON at line {line}, column {column}: {message}")]
    Json {
        /// The file.
        origin: String,
        /// Line (1-based).
        line: usize,
        /// Column (1-based).
        column: usize,
        /// What the parser said.
        message: String,
    },
    /// A field is missing or wrong.
    #[error("constraints file {origin}: {field}: {message}")]
    Field {
        /// The file.
        origin: String,
        /// JSON path of the field, e.g. `actions[0].pre_attach[2].quaternion_xyzw`.
        field: String,
        /// What is wrong.
        message: String,
    },
}

/// Reads `<dir>/<task>.json`, or returns [`default_constraints`] when `dir` is `None` or the
/// file does not exist (decision 0006: a missing file is not an error).
pub fn load_constraints(
    dir: Option<&Path>,
    task: &TaskDef,
) -> Result<Constraints, ConstraintsError> {
    let Some(dir) = dir else {
        return Ok(default_constraints(task));
    };
    let path = dir.join(format!("{}.json", task.name));
    match std::fs::read_to_string(&path) {
        Ok(text) => {
            let mut c = parse_constraints(&text, &path.display().to_string(), task)?;
            c.source = ConstraintSource::File(path);
            Ok(c)
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(default_constraints(task)),
        Err(source) => Err(ConstraintsError::Io { path, source }),
    }
}

/// Parses a constraints file for `task` (`origin` names it in errors). Rejects another
/// `format`, another task, objects or targets the task does not have, non-finite numbers,
/// non-unit quaternions (|‖q‖ − 1| > 1e-3), unequal `pre_attach` / `attach_grasp` lengths and
/// empty lists.
pub fn parse_constraints(
    text: &str,
    origin: &str,
    task: &TaskDef,
) -> Result<Constraints, ConstraintsError> {
    let json: Json = serde_json::from_str(text).map_err(|e| ConstraintsError::Json {
        origin: origin.to_string(),
        line: e.line(),
        column: e.column(),
        message: e.to_string(),
    })?;
    let err = |field: &str, message: String| ConstraintsError::Field {
        origin: origin.to_string(),
        field: field.to_string(),
        message,
    };
    let format = json
        .get("format")
        .and_then(Json::as_str)
        .ok_or_else(|| err("format", "missing or not a string".into()))?;
    if format != CONSTRAINTS_FORMAT {
        return Err(err(
            "format",
            format!("expected {CONSTRAINTS_FORMAT:?}, got {format:?}"),
        ));
    }
    let t = json
        .get("task")
        .and_then(Json::as_str)
        .ok_or_else(|| err("task", "missing or not a string".into()))?;
    if t != task.name {
        return Err(err(
            "task",
            format!(
                "the file is for task {t:?}, the request is for {:?}",
                task.name
            ),
        ));
    }
    let delta_m = json
        .get("delta_m")
        .and_then(Json::as_f64)
        .ok_or_else(|| err("delta_m", "missing or not a number".into()))?;
    if !(delta_m.is_finite() && delta_m >= 0.0) {
        return Err(err(
            "delta_m",
            format!("{delta_m} is not a finite length >= 0"),
        ));
    }
    let actions = json
        .get("actions")
        .and_then(Json::as_array)
        .ok_or_else(|| err("actions", "missing or not an array".into()))?;
    if actions.is_empty() {
        return Err(err("actions", "empty".into()));
    }
    let mut out = Vec::new();
    for (i, a) in actions.iter().enumerate() {
        let f = |s: &str| format!("actions[{i}].{s}");
        let name = |key: &str| {
            a.get(key)
                .and_then(Json::as_str)
                .ok_or_else(|| err(&f(key), "missing or not a string".into()))
        };
        let action = name("action")?;
        if action != "attach" {
            return Err(err(
                &f("action"),
                format!("unknown action {action:?} (only \"attach\")"),
            ));
        }
        let object = name("object")?;
        let target = name("target")?;
        let obj = task.object(object).ok_or_else(|| {
            err(
                &f("object"),
                format!("task {:?} has no object {object:?}", task.name),
            )
        })?;
        if target != hitl_core::task::TABLE && task.object(target).is_none() {
            return Err(err(
                &f("target"),
                format!("task {:?} has no object {target:?}", task.name),
            ));
        }
        let poses = |key: &str| -> Result<Vec<Pose>, ConstraintsError> {
            let list = a
                .get(key)
                .and_then(Json::as_array)
                .ok_or_else(|| err(&f(key), "missing or not an array".into()))?;
            if list.is_empty() {
                return Err(err(&f(key), "empty".into()));
            }
            list.iter()
                .enumerate()
                .map(|(k, p)| parse_pose(p).map_err(|m| err(&f(&format!("{key}[{k}]")), m)))
                .collect()
        };
        let pre = poses("pre_attach")?;
        let grasp = poses("attach_grasp")?;
        if pre.len() != grasp.len() {
            return Err(err(
                &f("attach_grasp"),
                format!(
                    "{} entries but pre_attach has {} (entry k of both comes from demo k)",
                    grasp.len(),
                    pre.len()
                ),
            ));
        }
        let entries = pre
            .into_iter()
            .zip(grasp)
            .map(|(pre_attach, attach_grasp)| ConstraintEntry {
                finger_m: finger_for_grasp(obj, &attach_grasp),
                pre_attach,
                attach_grasp,
            })
            .collect();
        out.push(AttachConstraints {
            object: object.to_string(),
            target: target.to_string(),
            entries,
        });
    }
    Ok(Constraints {
        task: task.name.clone(),
        delta_m,
        actions: out,
        source: ConstraintSource::Defaults,
    })
}

fn parse_pose(p: &Json) -> Result<Pose, String> {
    let nums = |key: &str, n: usize| -> Result<Vec<f64>, String> {
        let v = p
            .get(key)
            .and_then(Json::as_array)
            .ok_or_else(|| format!("{key}: missing or not an array"))?;
        if v.len() != n {
            return Err(format!("{key}: expected {n} numbers, got {}", v.len()));
        }
        v.iter()
            .map(|x| {
                x.as_f64()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| format!("{key}: {x} is not a finite number"))
            })
            .collect()
    };
    let t = nums("position", 3)?;
    let q = nums("quaternion_xyzw", 4)?;
    let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > 1e-3 {
        return Err(format!("quaternion_xyzw: norm {norm:.6} is not 1 (±1e-3)"));
    }
    Ok(Pose::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2])),
    ))
}

/// Finger opening per finger for a grasp given as the object's pose in the TCP frame: the
/// opening of the nearest generated grasp candidate, or fully open (0.04 m) if none is near.
fn finger_for_grasp(obj: &hitl_core::task::ObjectDef, tcp_t_obj: &Pose) -> f64 {
    let c = grasp_candidates(obj);
    c.iter()
        .map(|g| {
            let d = hitl_core::se3::pose_distance(&g.tcp_t_obj, tcp_t_obj);
            (d.position_m + 0.05 * d.angle_rad, g.finger_m)
        })
        .filter(|(d, _)| *d < 0.02)
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map_or(super::grasps::OPEN_FINGER_M, |(_, f)| f)
}

/// The hand's and the fingers' collision spheres in the TCP frame with each finger
/// `finger_m` open (the built-in Panda, loaded once per process), or `None` if it does not
/// load.
fn hand_in_tcp(finger_m: f64) -> Option<Vec<hitl_core::geometry::Sphere>> {
    static PANDA: std::sync::OnceLock<Option<hitl_core::panda::Panda>> = std::sync::OnceLock::new();
    let panda = PANDA
        .get_or_init(|| hitl_core::panda::Panda::load().ok())
        .as_ref()?;
    let spheres = super::grasps::hand_spheres_in_tcp(panda, &panda.collision, finger_m);
    (!spheres.is_empty()).then_some(spheres)
}

/// The grasp `g` moved back along its approach so that the finger tips reach only
/// [`SHALLOW_GRIP_M`] below the face it approaches (`None` when `g` is already within 3 mm of
/// that).
fn shallow_variant(
    obj_shapes: &[(Pose, hitl_core::geometry::Shape)],
    g: &GraspCandidate,
) -> Option<Pose> {
    let approach = g.approach_in_object();
    let near = obj_shapes
        .iter()
        .map(|(p, sh)| sh.max_along(p, &(-approach)))
        .fold(f64::NEG_INFINITY, f64::max);
    let tcp = g.tcp_t_obj.inverse().translation.vector;
    let tips_depth = near + approach.dot(&tcp) + super::grasps::TCP_TO_TIP_M;
    let shift = tips_depth - SHALLOW_GRIP_M;
    (shift > 0.003).then(|| {
        let obj_t_tcp = g.tcp_t_obj.inverse();
        let moved = Pose::from_parts(
            Translation3::from(obj_t_tcp.translation.vector - approach * shift),
            obj_t_tcp.rotation,
        );
        moved.inverse()
    })
}

/// Least clearance between the hand and the target with the object at its attached
/// placement kept by the default entries of tasks with placements, metres.
pub const ATTACHED_HAND_CLEARANCE_M: f64 = 0.001;

/// Smallest clearance (metres; negative: penetration) between the hand (`hand_in_tcp`, TCP
/// frame) holding the object with `tcp_t_obj` at `obj_in_target` and the target's shapes
/// (target frame).
pub fn hand_clearance_m(
    target_shapes: &[(Pose, hitl_core::geometry::Shape)],
    hand_in_tcp: &[hitl_core::geometry::Sphere],
    obj_in_target: &Pose,
    tcp_t_obj: &Pose,
) -> f64 {
    let at = obj_in_target * tcp_t_obj.inverse();
    let mut least = f64::INFINITY;
    for sp in hand_in_tcp {
        let c = at * sp.center;
        for (p, sh) in target_shapes {
            least = least.min(sh.signed_distance(&(p.inverse() * c)) - sp.radius_m);
        }
    }
    least
}

/// How far (metres, up to [`MAX_REACH_M`], 1 mm resolution) the object held with `tcp_t_obj`
/// can be lowered straight down (the target's −z) from `pre_attach` (its pose in the target's
/// frame) before the hand (`hand_in_tcp`, the TCP frame) touches the target's shapes
/// (target frame).
pub fn insertion_reach_m(
    target_shapes: &[(Pose, hitl_core::geometry::Shape)],
    hand_in_tcp: &[hitl_core::geometry::Sphere],
    pre_attach: &Pose,
    tcp_t_obj: &Pose,
) -> f64 {
    let touches = |d: f64| {
        let lowered = Translation3::new(0.0, 0.0, -d) * pre_attach;
        hand_clearance_m(target_shapes, hand_in_tcp, &lowered, tcp_t_obj) <= 0.0
    };
    // 5 mm scan, then 1 mm within the first step that touches.
    let coarse = 0.005;
    let mut d = 0.0;
    while d < MAX_REACH_M {
        if touches(d + coarse) {
            let mut fine = d;
            while fine + 0.001 <= d + coarse && !touches(fine + 0.001) {
                fine += 0.001;
            }
            return fine;
        }
        d += coarse;
    }
    MAX_REACH_M
}

/// The documented defaults of a task, one action per `Attached(object, target)` goal:
/// - `pre_attach`: the object upright (its initial region's `base_rpy`), its origin above the
///   target's origin (for Coffee: above the holder axis, `coffee_machine.holder_axis`), its
///   lowest point [`DEFAULT_DELTA_M`] above the target's highest point, turned by each
///   quarter turn about z relative to the target (4 poses); where the goal gives a
///   `placement` (`hitl_core`: Three Piece Assembly, Tool Hang), its pre-attach placements
///   instead (the Tool Hang frame stood up over the column, the tool across the frame's arm
///   beyond its end);
/// - `attach_grasp`: every top-down grasp candidate (tilted ones too, tried after the
///   straight ones) of the object's shape
///   ([`grasp_candidates`]) in its resting orientation (the region's `base_rpy`: how it is
///   picked from the table; the same grasp then holds it at the pre-attach pose, turned with
///   the hand) (Square: only those on the handle at
///   least [`SQUARE_MIN_HANDLE_REACH_M`] from the nut's centre);
/// - entries: every (pre_attach, attach_grasp) pair, so a uniform draw of an entry is a
///   uniform draw of both; where the goal gives no `placement` (the human lowers the object
///   straight into its target), only the pairs whose hand, closed on the object, lets it go
///   furthest down ([`insertion_reach_m`], ties within [`REACH_TIE_M`]), a grasp moved to a
///   [`SHALLOW_GRIP_M`]-deep grip where that goes further (Coffee's pod by its upper part).
pub fn default_constraints(task: &TaskDef) -> Constraints {
    // Computed once per task definition (the reach scan takes milliseconds, a plan request
    // of Square about three): a process plans the same few tasks over and over.
    type Cache = std::sync::Mutex<Vec<(TaskDef, Constraints)>>;
    static CACHE: std::sync::OnceLock<Cache> = std::sync::OnceLock::new();
    let cache = CACHE.get_or_init(Default::default);
    if let Ok(c) = cache.lock() {
        if let Some((_, hit)) = c.iter().find(|(t, _)| t == task) {
            return hit.clone();
        }
    }
    let computed = compute_default_constraints(task);
    if let Ok(mut c) = cache.lock() {
        c.push((task.clone(), computed.clone()));
    }
    computed
}

fn compute_default_constraints(task: &TaskDef) -> Constraints {
    let mut actions = Vec::new();
    for (object, target) in task.attachments() {
        let Some(obj) = task.object(&object) else {
            continue;
        };
        let upright = obj
            .initial
            .as_ref()
            .map_or_else(UnitQuaternion::identity, |r| r.base_rotation());
        let up = Vector3::z();
        let joints = task.initial_joint_positions();
        // Object: lowest point relative to its origin when upright.
        let obj_low = obj.lowest_z_m(
            &Pose::from_parts(Translation3::identity(), upright),
            &joints,
        );
        let (target_top, xy) = match task.object(&target) {
            Some(t) => {
                let top = t
                    .shapes_at(&joints)
                    .iter()
                    .map(|(p, s)| s.max_along(p, &up))
                    .fold(f64::NEG_INFINITY, f64::max);
                let site = (task.name.starts_with("coffee"))
                    .then(|| t.site("holder_axis"))
                    .flatten()
                    .map(|(_, s)| Vector3::new(s.xyz[0], s.xyz[1], 0.0));
                (top, site.unwrap_or_else(Vector3::zeros))
            }
            None => (0.0, Vector3::zeros()),
        };
        let z = target_top - obj_low + DEFAULT_DELTA_M;
        // The task's own hand-off placements where it gives them (the object turned as it
        // is attached: the Tool Hang frame stood up, the tool across the frame's arm).
        let pres: Vec<Pose> = match task.attach_placements(&object, &target) {
            Some(list) => list.iter().map(|p| p.pre_attach).collect(),
            None => (0..4)
                .map(|k| {
                    let yaw = UnitQuaternion::from_axis_angle(
                        &Vector3::z_axis(),
                        f64::from(k) * std::f64::consts::FRAC_PI_2,
                    );
                    Pose::from_parts(Translation3::new(xy.x, xy.y, z), yaw * upright)
                })
                .collect(),
        };
        let grasps: Vec<GraspCandidate> = grasp_candidates(obj)
            .into_iter()
            .filter(|g| {
                // Top-down when the object rests upright (tilted grasps included: the
                // sampler tries them after the straight ones).
                let approach = upright * (g.tcp_t_obj.inverse().rotation * Vector3::z());
                approach.z < -0.9
            })
            .filter(|g| {
                if task.name.starts_with("square") && obj.role == ObjectRole::Movable {
                    let p = g.tcp_t_obj.inverse().translation.vector;
                    p.x >= SQUARE_MIN_HANDLE_REACH_M && p.y.abs() < 0.005
                } else {
                    true
                }
            })
            .collect();
        let mut entries = Vec::new();
        for pre in &pres {
            for g in &grasps {
                entries.push(ConstraintEntry {
                    pre_attach: *pre,
                    attach_grasp: g.tcp_t_obj,
                    finger_m: g.finger_m,
                });
            }
        }
        // Where the human lowers the object straight into its target (no `placement`: Square,
        // Stack Three, Coffee), only the grasps that let it go furthest down before the hand,
        // closed on it, meets the target, a grasp moved to a shallow grip where that goes
        // further (Coffee: with the deep grasp the
        // fingers met the holder's rim with the pod 1.7 cm in; the scripted operator, and a
        // person, expect to let go with it 3.4 cm in, so every insertion was retried until the
        // gate's 120 s ran out).
        if task.attach_placements(&object, &target).is_none() {
            if let Some(t) = task.object(&target) {
                let target_shapes = t.shapes_at(&joints);
                let target_low = target_shapes
                    .iter()
                    .map(|(p, sh)| -sh.max_along(p, &(-up)))
                    .fold(f64::INFINITY, f64::min);
                let obj_shapes = obj.shapes_at(&joints);
                let mut hands: Vec<(f64, Option<Vec<hitl_core::geometry::Sphere>>)> = Vec::new();
                let mut all = Vec::new();
                for g in &grasps {
                    let hand = match hands.iter().find(|(f, _)| *f == g.finger_m) {
                        Some((_, h)) => h.clone(),
                        None => {
                            let h = hand_in_tcp(g.finger_m);
                            hands.push((g.finger_m, h.clone()));
                            h
                        }
                    };
                    let Some(hand) = hand else { continue };
                    let shallow = shallow_variant(&obj_shapes, g);
                    for pre in &pres {
                        // No deeper than the object's lowest point down to the target's lowest
                        // (Square: the nut on the table round the peg's foot).
                        let needed = (pre.translation.vector.z + obj_low - target_low).max(0.0);
                        let reach = |grip: &Pose| {
                            insertion_reach_m(&target_shapes, &hand, pre, grip).min(needed)
                        };
                        let deep = reach(&g.tcp_t_obj);
                        // The shallow grip only where it lets the object go further in.
                        let (grip, r) = match shallow.map(|s| (s, reach(&s))) {
                            Some((s, rs)) if rs > deep + REACH_TIE_M => (s, rs),
                            _ => (g.tcp_t_obj, deep),
                        };
                        all.push((
                            r,
                            ConstraintEntry {
                                pre_attach: *pre,
                                attach_grasp: grip,
                                finger_m: g.finger_m,
                            },
                        ));
                    }
                }
                if all.len() == entries.len() {
                    let best = all.iter().map(|(r, _)| *r).fold(0.0, f64::max);
                    entries = all
                        .into_iter()
                        .filter(|(r, _)| *r >= best - REACH_TIE_M)
                        .map(|(_, e)| e)
                        .collect();
                }
            }
        }
        // Where the goal gives placements (Three Piece Assembly, Tool Hang): only the entries
        // whose hand, closed on the object, stays clear of the target with the object at its
        // attached placement, where the human lets go (before: 152 of Tool Hang's 328 frame
        // entries had the fingers 2-7 mm into the stand's column there, 272 of piece 2's 520
        // into piece 1 by up to 18 mm, and the operator's insertion from such a hand-off was
        // blocked until the gate's 120 s ran out). All are kept if none is clear.
        if let (Some(list), Some(t)) = (
            task.attach_placements(&object, &target),
            task.object(&target),
        ) {
            let target_shapes = t.shapes_at(&joints);
            let clear: Vec<bool> = entries
                .iter()
                .map(|e| {
                    let attached = list.iter().find(|p| {
                        hitl_core::se3::pose_distance(&p.pre_attach, &e.pre_attach).position_m
                            < 1e-9
                    });
                    match (attached, hand_in_tcp(e.finger_m)) {
                        (Some(p), Some(hand)) => {
                            hand_clearance_m(&target_shapes, &hand, &p.attached, &e.attach_grasp)
                                >= ATTACHED_HAND_CLEARANCE_M
                        }
                        _ => true,
                    }
                })
                .collect();
            if clear.iter().any(|c| *c) {
                let mut k = clear.iter();
                entries.retain(|_| *k.next().unwrap_or(&true));
            }
        }
        if !entries.is_empty() {
            actions.push(AttachConstraints {
                object,
                target,
                entries,
            });
        }
    }
    Constraints {
        task: task.name.clone(),
        delta_m: DEFAULT_DELTA_M,
        actions,
        source: ConstraintSource::Defaults,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn task(name: &str) -> TaskDef {
        hitl_core::task::builtin(name).unwrap().unwrap()
    }

    /// How far below the object's top (its upright resting pose) the finger tips of `grasp`
    /// reach, metres.
    fn tips_below_top(t: &TaskDef, object: &str, grasp: &Pose) -> f64 {
        let obj = t.object(object).unwrap();
        let top = obj
            .shapes_at(&t.initial_joint_positions())
            .iter()
            .map(|(p, s)| s.max_along(p, &Vector3::z()))
            .fold(f64::NEG_INFINITY, f64::max);
        let tcp_z = grasp.inverse().translation.vector.z;
        top - (tcp_z - super::super::grasps::TCP_TO_TIP_M)
    }

    #[test]
    fn coffee_default_attach_grasps_hold_the_pod_by_its_upper_part() {
        let t = task("coffee");
        let c = compute_default_constraints(&t);
        let entries = &c.actions[0].entries;
        assert!(!entries.is_empty());
        for e in entries {
            let d = tips_below_top(&t, "coffee_pod", &e.attach_grasp);
            assert!(
                (d - SHALLOW_GRIP_M).abs() < 1e-6,
                "tips {d} m below the pod's top, not {SHALLOW_GRIP_M}"
            );
        }
        // The deep grips are gone: the hand meets the holder's rim sooner with them.
        let hand = hand_in_tcp(entries[0].finger_m).unwrap();
        let machine = t.object("coffee_machine").unwrap();
        let shapes = machine.shapes_at(&t.initial_joint_positions());
        let e = &entries[0];
        let shallow = insertion_reach_m(&shapes, &hand, &e.pre_attach, &e.attach_grasp);
        let deep_grasp = grasp_candidates(t.object("coffee_pod").unwrap())
            .into_iter()
            .find(|g| g.approach_in_object().z < -0.9)
            .unwrap();
        let deep = insertion_reach_m(&shapes, &hand, &e.pre_attach, &deep_grasp.tcp_t_obj);
        assert!(shallow > deep + 0.01, "shallow {shallow} m, deep {deep} m");
        eprintln!(
            "coffee: {} entries, reach shallow {shallow:.3} m, deep {deep:.3} m",
            entries.len()
        );
    }

    #[test]
    fn square_defaults_drop_only_the_grasps_whose_hand_meets_the_peg_first() {
        // Of the top-down handle grasps, those tilted towards the nut have the hand meet the
        // peg's top 12.6 cm down, with the nut still 12 cm over the table: dropped. Every
        // other pair stays, unchanged (no shallow variant: it gets no further).
        let t = task("square");
        let c = compute_default_constraints(&t);
        let entries = &c.actions[0].entries;
        let grasps = grasp_candidates(t.object("square_nut").unwrap());
        for e in entries {
            assert!(grasps.iter().any(|g| g.tcp_t_obj == e.attach_grasp));
        }
        let nut = t.object("square_nut").unwrap();
        let upright = nut.initial.as_ref().unwrap().base_rotation();
        let pairs = 4 * grasps
            .iter()
            .filter(|g| (upright * (g.tcp_t_obj.inverse().rotation * Vector3::z())).z < -0.9)
            .filter(|g| {
                let p = g.tcp_t_obj.inverse().translation.vector;
                p.x >= SQUARE_MIN_HANDLE_REACH_M && p.y.abs() < 0.005
            })
            .count();
        assert_eq!((entries.len(), pairs), (16, 24));
        let peg = t.object("square_peg").unwrap();
        let shapes = peg.shapes_at(&t.initial_joint_positions());
        let hand = hand_in_tcp(entries[0].finger_m).unwrap();
        for e in entries {
            let r = insertion_reach_m(&shapes, &hand, &e.pre_attach, &e.attach_grasp);
            assert!(r > 0.2, "kept a grasp reaching only {r} m");
        }
        // The cache hands out the same constraints.
        assert_eq!(default_constraints(&t), c);
    }

    #[test]
    fn placement_defaults_keep_the_hand_clear_of_the_target_where_the_human_lets_go() {
        // Regression: the Tool Hang frame handed over with the fingers round its grip so low
        // that, with the rod in the column, they were 2-7 mm into the column; the scripted
        // operator's insertion from such hand-offs was blocked (Tool Hang Broad seed 401).
        for (name, object, least_dropped) in [
            ("tool_hang", "frame", 100),
            ("three_piece_assembly", "piece_2", 200),
        ] {
            let t = task(name);
            let c = compute_default_constraints(&t);
            let ac = c.for_object(object).unwrap();
            let list = t.attach_placements(&ac.object, &ac.target).unwrap();
            let target = t.object(&ac.target).unwrap();
            let shapes = target.shapes_at(&t.initial_joint_positions());
            let grasps = grasp_candidates(t.object(object).unwrap()).len();
            assert!(
                ac.entries.len() + least_dropped <= list.len() * grasps,
                "{name}: {} entries",
                ac.entries.len()
            );
            for e in &ac.entries {
                let p = list
                    .iter()
                    .find(|p| {
                        hitl_core::se3::pose_distance(&p.pre_attach, &e.pre_attach).position_m
                            < 1e-9
                    })
                    .unwrap();
                let hand = hand_in_tcp(e.finger_m).unwrap();
                let c = hand_clearance_m(&shapes, &hand, &p.attached, &e.attach_grasp);
                assert!(c >= ATTACHED_HAND_CLEARANCE_M, "{name}: {c} m");
            }
        }
    }
}
