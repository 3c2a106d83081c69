//! Task definitions as data: one TOML file per task (see `hitl_core/tasks/`) with the table,
//! the robot base, every object (fixture or movable, a compound of primitive shapes, colour,
//! fixed pose or initial region) and the goal literals with their success conditions.
//!
//! Files are validated on load ([`TaskDef::from_toml_str`]): unknown keys, missing keys,
//! duplicate names, bad dimensions, empty or inverted regions and conditions naming unknown
//! objects are reported with the task and the offending field. A loaded task can sample its
//! initial state from a seed ([`TaskDef::sample_initial_poses`]), populate a
//! [`CollisionWorld`] ([`TaskDef::add_to_world`]) and evaluate its goals on a state
//! ([`TaskDef::evaluate`]).

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use nalgebra::{UnitQuaternion, Vector3};
use rand::{rngs::ChaCha8Rng, RngExt, SeedableRng};
use serde::Deserialize;

use crate::collision::{CollisionError, CollisionWorld, ObjectId, ObjectKind};
use crate::geometry::Shape;
use crate::se3::{pose_from_xyz_rpy, Pose};

/// Errors loading, validating or using a task definition.
#[derive(Debug, thiserror::Error)]
pub enum TaskError {
    /// The file could not be read.
    #[error("cannot read task file {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The text is not valid TOML for a task (syntax, unknown or missing keys, wrong types).
    #[error("task file {origin}: {message}")]
    Parse {
        /// File name or `<string>`.
        origin: String,
        /// The parser's message, with line and column.
        message: String,
    },
    /// The file parses but is not a valid task.
    #[error("task {task:?}: {field}: {reason}")]
    Invalid {
        /// Task name.
        task: String,
        /// The offending field, e.g. `objects[2] "nut".initial.x_m`.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// The initial-state sampler found no non-overlapping placement.
    #[error("task {task:?}: no placement for {object:?} without overlap after {attempts} tries")]
    PlacementFailed {
        /// Task name.
        task: String,
        /// The object.
        object: String,
        /// Tries made.
        attempts: usize,
    },
    /// A state given to [`TaskDef::evaluate`] lacks something a condition needs.
    #[error("task {task:?}: the state has no {what}")]
    MissingState {
        /// Task name.
        task: String,
        /// What is missing (e.g. `pose of "nut"`).
        what: String,
    },
    /// Adding the task's objects to a collision world failed.
    #[error(transparent)]
    Collision(#[from] CollisionError),
}

/// A pose as written in task files: `xyz` (m) and URDF-style `rpy` (rad, default 0).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseSpec {
    /// Position, metres.
    pub xyz: [f64; 3],
    /// Roll, pitch, yaw, radians.
    #[serde(default)]
    pub rpy: [f64; 3],
}

impl PoseSpec {
    /// The pose.
    pub fn pose(&self) -> Pose {
        pose_from_xyz_rpy(self.xyz, self.rpy)
    }
}

/// Whether an object is part of the static scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectRole {
    /// Static (table, pegs, machine body).
    Fixture,
    /// Can be grasped and moved.
    Movable,
}

/// One primitive of an object, at a pose in the object frame.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(tag = "shape", rename_all = "snake_case", deny_unknown_fields)]
pub enum PartDef {
    /// A box.
    Box {
        /// Half extents, metres.
        half_extents_m: [f64; 3],
        /// Position in the object frame.
        #[serde(default)]
        xyz: [f64; 3],
        /// Orientation in the object frame.
        #[serde(default)]
        rpy: [f64; 3],
    },
    /// A cylinder along the part's z axis.
    Cylinder {
        /// Radius, metres.
        radius_m: f64,
        /// Half height, metres.
        half_length_m: f64,
        /// Position in the object frame.
        #[serde(default)]
        xyz: [f64; 3],
        /// Orientation in the object frame.
        #[serde(default)]
        rpy: [f64; 3],
    },
    /// A capsule along the part's z axis.
    Capsule {
        /// Radius, metres.
        radius_m: f64,
        /// Half length of the axis segment, metres.
        half_length_m: f64,
        /// Position in the object frame.
        #[serde(default)]
        xyz: [f64; 3],
        /// Orientation in the object frame.
        #[serde(default)]
        rpy: [f64; 3],
    },
    /// A sphere.
    Sphere {
        /// Radius, metres.
        radius_m: f64,
        /// Position in the object frame.
        #[serde(default)]
        xyz: [f64; 3],
    },
}

impl PartDef {
    /// The shape and its pose in the object frame.
    pub fn placed(&self) -> (Pose, Shape) {
        match *self {
            PartDef::Box {
                half_extents_m: h,
                xyz,
                rpy,
            } => (
                pose_from_xyz_rpy(xyz, rpy),
                Shape::Cuboid {
                    half_extents_m: Vector3::from(h),
                },
            ),
            PartDef::Cylinder {
                radius_m,
                half_length_m,
                xyz,
                rpy,
            } => (
                pose_from_xyz_rpy(xyz, rpy),
                Shape::Cylinder {
                    radius_m,
                    half_length_m,
                },
            ),
            PartDef::Capsule {
                radius_m,
                half_length_m,
                xyz,
                rpy,
            } => (
                pose_from_xyz_rpy(xyz, rpy),
                Shape::Capsule {
                    radius_m,
                    half_length_m,
                },
            ),
            PartDef::Sphere { radius_m, xyz } => {
                (pose_from_xyz_rpy(xyz, [0.0; 3]), Shape::Sphere { radius_m })
            }
        }
    }
}

/// Where a movable object starts: uniform in x, y and yaw at a fixed height.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegionDef {
    /// x range `[low, high]`, metres (world frame).
    pub x_m: [f64; 2],
    /// y range `[low, high]`, metres.
    pub y_m: [f64; 2],
    /// Height of the object frame, metres.
    pub z_m: f64,
    /// Yaw range `[low, high]`, radians (about world z, applied after `base_rpy`).
    pub yaw_rad: [f64; 2],
    /// Fixed orientation before the yaw (e.g. an object lying on its side).
    #[serde(default)]
    pub base_rpy: [f64; 3],
}

/// An object of the task.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectDef {
    /// Unique name (used by conditions, messages and the ROS interface).
    pub name: String,
    /// Fixture or movable.
    pub role: ObjectRole,
    /// Colour (r, g, b, a) in [0, 1].
    pub rgba: [f64; 4],
    /// Its primitives.
    pub parts: Vec<PartDef>,
    /// Fixed pose (fixtures; movable objects with a fixed start).
    #[serde(default)]
    pub pose: Option<PoseSpec>,
    /// Initial region (movable objects).
    #[serde(default)]
    pub initial: Option<RegionDef>,
}

impl ObjectDef {
    /// The parts as shapes at poses in the object frame.
    pub fn shapes(&self) -> Vec<(Pose, Shape)> {
        self.parts.iter().map(PartDef::placed).collect()
    }

    /// Radius of the object's footprint in the xy plane about its origin, for a given fixed
    /// orientation (an upper bound: the farthest xy corner of any part's bounding box).
    fn footprint_radius_m(&self, rotation: &UnitQuaternion<f64>) -> f64 {
        let frame = Pose::from_parts(nalgebra::Translation3::identity(), *rotation);
        self.shapes()
            .iter()
            .map(|(p, s)| {
                let bb = s.aabb(&(frame * p));
                let x = bb.min.x.abs().max(bb.max.x.abs());
                let y = bb.min.y.abs().max(bb.max.y.abs());
                x.hypot(y)
            })
            .fold(0.0, f64::max)
    }
}

/// One success check on a world state.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "check", rename_all = "snake_case", deny_unknown_fields)]
pub enum Condition {
    /// `|dx| < tolerance_m` and `|dy| < tolerance_m` between the two objects' origins.
    XyAligned {
        /// The object placed.
        object: String,
        /// The reference object.
        target: String,
        /// Per-axis tolerance, metres.
        tolerance_m: f64,
    },
    /// Horizontal distance between the origins below `max_m`.
    XyDistanceBelow {
        /// The object placed.
        object: String,
        /// The reference object.
        target: String,
        /// Largest horizontal distance, metres.
        max_m: f64,
    },
    /// Origin height above the table top greater than `min_m`.
    HeightAboveTable {
        /// The object.
        object: String,
        /// Smallest height over the table top, metres.
        min_m: f64,
    },
    /// Origin height above the table top less than `max_m`.
    HeightBelowTable {
        /// The object.
        object: String,
        /// Largest height over the table top, metres.
        max_m: f64,
    },
    /// The object is not held by the gripper.
    NotGrasped {
        /// The object.
        object: String,
    },
    /// The two objects are in contact.
    Touching {
        /// One object.
        a: String,
        /// The other.
        b: String,
    },
}

impl Condition {
    fn objects(&self) -> Vec<&str> {
        match self {
            Condition::XyAligned { object, target, .. }
            | Condition::XyDistanceBelow { object, target, .. } => vec![object, target],
            Condition::HeightAboveTable { object, .. }
            | Condition::HeightBelowTable { object, .. }
            | Condition::NotGrasped { object } => vec![object],
            Condition::Touching { a, b } => vec![a, b],
        }
    }

    fn threshold(&self) -> Option<(&'static str, f64)> {
        match *self {
            Condition::XyAligned { tolerance_m, .. } => Some(("tolerance_m", tolerance_m)),
            Condition::XyDistanceBelow { max_m, .. } => Some(("max_m", max_m)),
            _ => None,
        }
    }
}

/// A goal literal (e.g. `Attached(nut, square_peg)`) and the conditions that make it hold.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalDef {
    /// The literal, in the planner's syntax.
    pub literal: String,
    /// All must hold.
    pub conditions: Vec<Condition>,
}

/// The table: a box whose top face is at [`TaskDef::table_top_z_m`]. It becomes the fixture
/// named `table` (a reserved object name) and is the surface objects are sampled on, so it is
/// not part of the overlap test.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableDef {
    /// Half extents, metres.
    pub half_extents_m: [f64; 3],
    /// Centre of the top face in x, y, metres.
    #[serde(default)]
    pub xy_m: [f64; 2],
    /// Colour.
    pub rgba: [f64; 4],
}

/// The reserved name of the table object.
pub const TABLE: &str = "table";

/// A task definition.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskDef {
    /// Unique task name (e.g. `square`).
    pub name: String,
    /// One line for people.
    pub description: String,
    /// Height of the table top, metres.
    pub table_top_z_m: f64,
    /// The table.
    pub table: TableDef,
    /// Pose of the robot's base link in the world.
    pub robot_base: PoseSpec,
    /// Episode length limit in control steps, if the task has one.
    #[serde(default)]
    pub horizon_steps: Option<u32>,
    /// Objects, fixtures first by convention.
    pub objects: Vec<ObjectDef>,
    /// Goal literals; the task succeeds when all hold.
    pub goals: Vec<GoalDef>,
}

/// What [`TaskDef::evaluate`] looks at.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WorldState {
    /// Object poses in the world, by name.
    pub poses: BTreeMap<String, Pose>,
    /// Objects the gripper holds.
    pub grasped: BTreeSet<String>,
    /// Object pairs in contact (either order).
    pub contacts: BTreeSet<(String, String)>,
}

impl WorldState {
    /// Records that `a` and `b` touch.
    pub fn add_contact(&mut self, a: &str, b: &str) {
        let (x, y) = if a <= b { (a, b) } else { (b, a) };
        self.contacts.insert((x.to_string(), y.to_string()));
    }

    /// Whether `a` and `b` touch.
    pub fn touching(&self, a: &str, b: &str) -> bool {
        let (x, y) = if a <= b { (a, b) } else { (b, a) };
        self.contacts.contains(&(x.to_string(), y.to_string()))
    }
}

/// The outcome of one goal literal.
#[derive(Debug, Clone, PartialEq)]
pub struct GoalResult {
    /// The literal.
    pub literal: String,
    /// Whether every condition holds.
    pub holds: bool,
    /// Indices of the conditions that fail.
    pub failed_conditions: Vec<usize>,
}

/// The outcome of evaluating a task's goals.
#[derive(Debug, Clone, PartialEq)]
pub struct GoalReport {
    /// Per literal.
    pub goals: Vec<GoalResult>,
    /// Whether all literals hold.
    pub success: bool,
}

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

impl TaskDef {
    /// Parses and validates a task file's text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, TaskError> {
        let task: TaskDef = toml::from_str(text).map_err(|e| TaskError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        task.validate()?;
        Ok(task)
    }

    /// Reads, parses and validates a task file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, TaskError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| TaskError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    fn invalid(&self, field: impl Into<String>, reason: impl Into<String>) -> TaskError {
        TaskError::Invalid {
            task: self.name.clone(),
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// Checks everything the types cannot: names, dimensions, regions, references.
    pub fn validate(&self) -> Result<(), TaskError> {
        if self.name.trim().is_empty() {
            return Err(self.invalid("name", "must not be empty"));
        }
        if !self.table_top_z_m.is_finite() {
            return Err(self.invalid("table_top_z_m", "must be finite"));
        }
        if !finite(&self.robot_base.xyz) || !finite(&self.robot_base.rpy) {
            return Err(self.invalid("robot_base", "must be finite"));
        }
        let h = self.table.half_extents_m;
        if !h.iter().all(|v| v.is_finite() && *v > 0.0) || !finite(&self.table.xy_m) {
            return Err(self.invalid("table", "half_extents_m must be > 0 and xy_m finite"));
        }
        if !self.table.rgba.iter().all(|c| (0.0..=1.0).contains(c)) {
            return Err(self.invalid("table.rgba", "components must be in [0, 1]"));
        }
        if self.objects.is_empty() {
            return Err(self.invalid("objects", "a task needs at least one object"));
        }
        let mut names = BTreeSet::from([TABLE]);
        for (i, o) in self.objects.iter().enumerate() {
            let f = |sub: &str| format!("objects[{i}] {:?}{sub}", o.name);
            if o.name.trim().is_empty() {
                return Err(self.invalid(format!("objects[{i}].name"), "must not be empty"));
            }
            if !names.insert(o.name.as_str()) {
                let why = if o.name == TABLE {
                    "`table` is reserved for the table"
                } else {
                    "duplicate object name"
                };
                return Err(self.invalid(f(".name"), why));
            }
            if !o.rgba.iter().all(|c| (0.0..=1.0).contains(c)) {
                return Err(self.invalid(
                    f(".rgba"),
                    format!("{:?}: components must be in [0, 1]", o.rgba),
                ));
            }
            if o.parts.is_empty() {
                return Err(self.invalid(f(".parts"), "an object needs at least one part"));
            }
            for (k, part) in o.parts.iter().enumerate() {
                let (pose, shape) = part.placed();
                let pose_ok = finite(pose.translation.vector.as_slice())
                    && finite(pose.rotation.coords.as_slice());
                if !pose_ok {
                    return Err(self.invalid(f(&format!(".parts[{k}]")), "non-finite xyz or rpy"));
                }
                shape
                    .validate()
                    .map_err(|e| self.invalid(f(&format!(".parts[{k}]")), e.to_string()))?;
            }
            match (o.role, &o.pose, &o.initial) {
                (_, Some(_), Some(_)) => {
                    return Err(self.invalid(f(""), "give either `pose` or `initial`, not both"))
                }
                (ObjectRole::Fixture, None, _) => {
                    return Err(self.invalid(f(".pose"), "a fixture needs a fixed pose"))
                }
                (ObjectRole::Movable, None, None) => {
                    return Err(self.invalid(f(""), "a movable object needs `pose` or `initial`"))
                }
                _ => {}
            }
            if let Some(p) = &o.pose {
                if !finite(&p.xyz) || !finite(&p.rpy) {
                    return Err(self.invalid(f(".pose"), "must be finite"));
                }
            }
            if let Some(r) = &o.initial {
                for (key, range) in [("x_m", r.x_m), ("y_m", r.y_m), ("yaw_rad", r.yaw_rad)] {
                    if !finite(&range) || range[0] > range[1] {
                        return Err(self.invalid(
                            f(&format!(".initial.{key}")),
                            format!("{range:?} must be finite with low <= high"),
                        ));
                    }
                }
                if !r.z_m.is_finite() || !finite(&r.base_rpy) {
                    return Err(self.invalid(f(".initial"), "z_m and base_rpy must be finite"));
                }
            }
        }
        if self.goals.is_empty() {
            return Err(self.invalid("goals", "a task needs at least one goal"));
        }
        for (g, goal) in self.goals.iter().enumerate() {
            if goal.conditions.is_empty() {
                return Err(self.invalid(format!("goals[{g}] {:?}", goal.literal), "no conditions"));
            }
            for (c, cond) in goal.conditions.iter().enumerate() {
                let field = format!("goals[{g}] {:?}.conditions[{c}]", goal.literal);
                for name in cond.objects() {
                    if !names.contains(name) {
                        return Err(self.invalid(field, format!("unknown object {name:?}")));
                    }
                }
                if let Some((key, v)) = cond.threshold() {
                    if !(v.is_finite() && v > 0.0) {
                        return Err(
                            self.invalid(format!("{field}.{key}"), format!("{v} must be > 0"))
                        );
                    }
                }
            }
        }
        Ok(())
    }

    /// The table box's centre pose.
    pub fn table_pose(&self) -> Pose {
        let [x, y] = self.table.xy_m;
        pose_from_xyz_rpy(
            [x, y, self.table_top_z_m - self.table.half_extents_m[2]],
            [0.0; 3],
        )
    }

    /// The table as a shape (its pose is [`Self::table_pose`]).
    pub fn table_shape(&self) -> Shape {
        Shape::Cuboid {
            half_extents_m: Vector3::from(self.table.half_extents_m),
        }
    }

    /// An object by name.
    pub fn object(&self, name: &str) -> Option<&ObjectDef> {
        self.objects.iter().find(|o| o.name == name)
    }

    /// Poses of every object at the start of an episode: fixed poses as given, regions sampled
    /// uniformly (ChaCha8 seeded by `seed`), rejecting placements whose xy footprint overlaps
    /// an object already placed (fixtures included). Deterministic for a seed.
    pub fn sample_initial_poses(&self, seed: u64) -> Result<BTreeMap<String, Pose>, TaskError> {
        const MAX_TRIES: usize = 5000;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = BTreeMap::new();
        out.insert(TABLE.to_string(), self.table_pose());
        // Footprints of placed objects (xy centre, radius).
        let mut placed: Vec<(f64, f64, f64)> = Vec::new();
        for o in self.objects.iter().filter(|o| o.initial.is_none()) {
            let pose = o
                .pose
                .expect("validated: objects without a region have a pose")
                .pose();
            let r = o.footprint_radius_m(&pose.rotation);
            placed.push((pose.translation.x, pose.translation.y, r));
            out.insert(o.name.clone(), pose);
        }
        for o in self.objects.iter().filter(|o| o.initial.is_some()) {
            let r = o.initial.expect("filtered");
            let base =
                UnitQuaternion::from_euler_angles(r.base_rpy[0], r.base_rpy[1], r.base_rpy[2]);
            // Yaw does not change the footprint radius about the vertical axis.
            let radius = o.footprint_radius_m(&base);
            let sample = |rng: &mut ChaCha8Rng, range: [f64; 2]| {
                if range[1] > range[0] {
                    rng.random_range(range[0]..=range[1])
                } else {
                    range[0]
                }
            };
            let mut found = None;
            for _ in 0..MAX_TRIES {
                let (x, y, yaw) = (
                    sample(&mut rng, r.x_m),
                    sample(&mut rng, r.y_m),
                    sample(&mut rng, r.yaw_rad),
                );
                let clear = placed
                    .iter()
                    .all(|&(px, py, pr)| (x - px).hypot(y - py) >= pr + radius);
                if clear {
                    found = Some((x, y, yaw));
                    break;
                }
            }
            let (x, y, yaw) = found.ok_or_else(|| TaskError::PlacementFailed {
                task: self.name.clone(),
                object: o.name.clone(),
                attempts: MAX_TRIES,
            })?;
            placed.push((x, y, radius));
            let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * base;
            out.insert(
                o.name.clone(),
                Pose::from_parts(nalgebra::Translation3::new(x, y, r.z_m), rot),
            );
        }
        Ok(out)
    }

    /// Adds every object to `world` at `poses` (world frame). The collision world is in the
    /// robot base frame, so poses are mapped by the inverse of [`Self::robot_base`]. Returns
    /// the ids by name.
    pub fn add_to_world(
        &self,
        world: &mut CollisionWorld,
        poses: &BTreeMap<String, Pose>,
    ) -> Result<BTreeMap<String, ObjectId>, TaskError> {
        let base_inv = self.robot_base.pose().inverse();
        let mut ids = BTreeMap::new();
        let table = world.add_object(
            TABLE,
            ObjectKind::Fixture,
            base_inv * self.table_pose(),
            vec![(Pose::identity(), self.table_shape())],
        )?;
        ids.insert(TABLE.to_string(), table);
        for o in &self.objects {
            let pose = poses.get(&o.name).ok_or_else(|| TaskError::MissingState {
                task: self.name.clone(),
                what: format!("pose of {:?}", o.name),
            })?;
            let kind = match o.role {
                ObjectRole::Fixture => ObjectKind::Fixture,
                ObjectRole::Movable => ObjectKind::Movable,
            };
            ids.insert(
                o.name.clone(),
                world.add_object(&o.name, kind, base_inv * pose, o.shapes())?,
            );
        }
        Ok(ids)
    }

    /// Evaluates every goal literal on `state`.
    pub fn evaluate(&self, state: &WorldState) -> Result<GoalReport, TaskError> {
        let pose = |name: &str| {
            state
                .poses
                .get(name)
                .ok_or_else(|| TaskError::MissingState {
                    task: self.name.clone(),
                    what: format!("pose of {name:?}"),
                })
        };
        let table = self.table_top_z_m;
        let mut goals = Vec::with_capacity(self.goals.len());
        for g in &self.goals {
            let mut failed = Vec::new();
            for (i, c) in g.conditions.iter().enumerate() {
                let ok = match c {
                    Condition::XyAligned {
                        object,
                        target,
                        tolerance_m,
                    } => {
                        let d = pose(object)?.translation.vector - pose(target)?.translation.vector;
                        d.x.abs() < *tolerance_m && d.y.abs() < *tolerance_m
                    }
                    Condition::XyDistanceBelow {
                        object,
                        target,
                        max_m,
                    } => {
                        let d = pose(object)?.translation.vector - pose(target)?.translation.vector;
                        d.x.hypot(d.y) < *max_m
                    }
                    Condition::HeightAboveTable { object, min_m } => {
                        pose(object)?.translation.z > table + min_m
                    }
                    Condition::HeightBelowTable { object, max_m } => {
                        pose(object)?.translation.z < table + max_m
                    }
                    Condition::NotGrasped { object } => !state.grasped.contains(object),
                    Condition::Touching { a, b } => state.touching(a, b),
                };
                if !ok {
                    failed.push(i);
                }
            }
            goals.push(GoalResult {
                literal: g.literal.clone(),
                holds: failed.is_empty(),
                failed_conditions: failed,
            });
        }
        let success = goals.iter().all(|g| g.holds);
        Ok(GoalReport { goals, success })
    }
}

/// The task files shipped with the crate, by file name.
pub const BUILTIN_TASK_FILES: [(&str, &str); 2] = [
    (
        "stack_three.toml",
        include_str!("../tasks/stack_three.toml"),
    ),
    ("square.toml", include_str!("../tasks/square.toml")),
];

/// Loads a shipped task by its `name` (`None` if there is none; an error if a shipped file
/// before it does not load, which the crate's tests rule out).
pub fn builtin(name: &str) -> Option<Result<TaskDef, TaskError>> {
    BUILTIN_TASK_FILES
        .iter()
        .map(|(file, text)| TaskDef::from_toml_str(text, file))
        .find(|t| t.as_ref().map_or(true, |t| t.name == name))
}
