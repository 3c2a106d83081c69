//! Task definitions as data: one TOML file per task (see `hitl_core/tasks/`) with the table,
//! the robot base, every object (fixture or movable, a compound of primitive shapes, sites,
//! joints, colour, fixed pose or initial region) and the goal literals with their success
//! conditions.
//!
//! Files are validated on load ([`TaskDef::from_toml_str`]): unknown keys, missing keys,
//! duplicate names, bad dimensions, empty or inverted regions, objects starting below the
//! table, conditions naming unknown objects, sites or joints are reported with the file, the
//! task and the offending field. A loaded task can sample its initial state from a seed
//! ([`TaskDef::sample_initial_state`]), populate a [`CollisionWorld`]
//! ([`TaskDef::add_state_to_world`]) and evaluate its goals on a state
//! ([`TaskDef::evaluate`], [`TaskDef::good_attach`]).
//!
//! Geometry: an object is a rigid root link made of `parts` (primitives), `tubes` (hollow
//! cylinders as rings of boxes) and `grids` (patterns of cubes), plus optional revolute
//! `joints` each carrying a link of its own parts (the coffee machine's lid). `sites` are
//! named frames that conditions refer to as `object.site`.

mod compound;
mod condition;

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use nalgebra::{Point3, UnitQuaternion, Vector3};
use rand::{rngs::ChaCha8Rng, RngExt, SeedableRng};
use serde::Deserialize;

pub use compound::{GridDef, JointDef, JointKind, SiteDef, TubeDef};
pub use condition::{Condition, Literal, PointRef, ATTACHED};

use crate::collision::{CollisionError, CollisionWorld, ObjectId, ObjectKind};
use crate::geometry::{Obb, Shape};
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
    #[error("task file {origin}: task {task:?}: {field}: {reason}")]
    Invalid {
        /// File name (the `origin` given to [`TaskDef::from_toml_str`]; `<memory>` from
        /// [`TaskDef::validate`]).
        origin: String,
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
    /// A goal literal asked for (e.g. by [`TaskDef::good_attach`]) is not one of the task's.
    #[error("task {task:?} has no goal {literal:?}")]
    NoSuchGoal {
        /// Task name.
        task: String,
        /// The literal asked for.
        literal: String,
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

/// Where an object starts: uniform in x, y and yaw at a fixed height. Movable objects are
/// placed there at every reset; a fixture with a region (e.g. the peg of Square Broad) is
/// placed there at reset and then stays put.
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

impl RegionDef {
    /// The region mirrored in the world's xz plane (y → −y): y and yaw ranges negated and
    /// swapped, and the base orientation reflected (roll and yaw negated).
    pub fn mirrored_y(&self) -> RegionDef {
        RegionDef {
            x_m: self.x_m,
            y_m: [-self.y_m[1], -self.y_m[0]],
            z_m: self.z_m,
            yaw_rad: [-self.yaw_rad[1], -self.yaw_rad[0]],
            base_rpy: [-self.base_rpy[0], self.base_rpy[1], -self.base_rpy[2]],
        }
    }

    /// The orientation before the yaw.
    pub fn base_rotation(&self) -> UnitQuaternion<f64> {
        let [r, p, y] = self.base_rpy;
        UnitQuaternion::from_euler_angles(r, p, y)
    }

    /// The pose at `(x, y)` and `yaw` in this region's frame convention: `Rz(yaw) · base`.
    pub fn pose_at(&self, x: f64, y: f64, yaw: f64) -> Pose {
        let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * self.base_rotation();
        Pose::from_parts(nalgebra::Translation3::new(x, y, self.z_m), rot)
    }
}

/// An object of the task.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectDef {
    /// Unique name (used by conditions, messages and the ROS interface); no `.`.
    pub name: String,
    /// Fixture or movable.
    pub role: ObjectRole,
    /// Colour (r, g, b, a) in [0, 1].
    pub rgba: [f64; 4],
    /// Mass of the root link, kilograms (for physics; `None`: the simulator's default).
    #[serde(default)]
    pub mass_kg: Option<f64>,
    /// Its primitives (root link).
    #[serde(default)]
    pub parts: Vec<PartDef>,
    /// Hollow cylinders, each a ring of boxes (root link).
    #[serde(default)]
    pub tubes: Vec<TubeDef>,
    /// Patterns of cubes (root link).
    #[serde(default)]
    pub grids: Vec<GridDef>,
    /// Named frames on the root link.
    #[serde(default)]
    pub sites: Vec<SiteDef>,
    /// Revolute joints, each carrying a link (articulated objects such as the coffee machine).
    #[serde(default)]
    pub joints: Vec<JointDef>,
    /// Fixed pose (fixtures; movable objects with a fixed start).
    #[serde(default)]
    pub pose: Option<PoseSpec>,
    /// Initial region (sampled at each reset).
    #[serde(default)]
    pub initial: Option<RegionDef>,
}

impl ObjectDef {
    /// The root link's shapes (parts, tube boxes and grid boxes) at poses in the object frame.
    /// Links carried by [`Self::joints`] are not included; see [`Self::shapes_at`].
    pub fn shapes(&self) -> Vec<(Pose, Shape)> {
        let mut out: Vec<(Pose, Shape)> = self.parts.iter().map(PartDef::placed).collect();
        for t in &self.tubes {
            out.extend(t.boxes());
        }
        for g in &self.grids {
            out.extend(g.boxes());
        }
        out
    }

    /// Every shape of the object, links included, in the object frame, with each joint at
    /// its position in `joints` (by joint name; a joint absent from the map is at its
    /// initial position).
    pub fn shapes_at(&self, joints: &BTreeMap<String, f64>) -> Vec<(Pose, Shape)> {
        let mut out = self.shapes();
        for j in &self.joints {
            let q = joints.get(&j.name).copied().unwrap_or(j.initial_rad);
            let link = j.link_pose(q);
            out.extend(j.shapes().into_iter().map(|(p, s)| (link * p, s)));
        }
        out
    }

    /// The initial position of each of the object's joints.
    pub fn initial_joint_positions(&self) -> BTreeMap<String, f64> {
        self.joints
            .iter()
            .map(|j| (j.name.clone(), j.initial_rad))
            .collect()
    }

    /// A site by name: the joint whose link carries it (`None` for the root link) and the site.
    pub fn site(&self, name: &str) -> Option<(Option<&JointDef>, &SiteDef)> {
        if let Some(s) = self.sites.iter().find(|s| s.name == name) {
            return Some((None, s));
        }
        self.joints.iter().find_map(|j| {
            j.sites
                .iter()
                .find(|s| s.name == name)
                .map(|s| (Some(j), s))
        })
    }

    /// A joint by name.
    pub fn joint(&self, name: &str) -> Option<&JointDef> {
        self.joints.iter().find(|j| j.name == name)
    }

    /// Oriented bounding boxes of every shape at `pose` (world), joints at `joints`.
    fn obbs(&self, pose: &Pose, joints: &BTreeMap<String, f64>) -> Vec<Obb> {
        self.shapes_at(joints)
            .iter()
            .map(|(p, s)| Obb::of_shape(s, &(pose * p)))
            .collect()
    }

    /// Height of the object's lowest point at `pose`, joints at `joints`.
    pub fn lowest_z_m(&self, pose: &Pose, joints: &BTreeMap<String, f64>) -> f64 {
        let down = -Vector3::z();
        self.shapes_at(joints)
            .iter()
            .map(|(p, s)| -s.max_along(&(pose * p), &down))
            .fold(f64::INFINITY, f64::min)
    }
}

/// A goal literal (e.g. `Attached(nut, square_peg)`) and the conditions that make it hold.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalDef {
    /// The literal, in the planner's syntax: `Predicate(object, ...)`.
    pub literal: String,
    /// All must hold.
    pub conditions: Vec<Condition>,
    /// For an `Attached(object, target)` goal: how the object sits on its target when the
    /// goal holds, and where the hand brings it before the human's attach (the planner's
    /// default pre-attach pose until constraints are learned from demonstrations).
    #[serde(default)]
    pub placement: Option<AttachPlacementDef>,
}

/// How the object of an `Attached(object, target)` goal sits on its target (in the target's
/// frame): `point` of the object at `anchor` of the target plus `offset_m`, the object turned
/// by `rpy` relative to the target; before the attach, `approach_m` further. `turns` equal
/// turns about the vertical axis through the anchor give as many equivalent placements (4 for
/// a square hole).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttachPlacementDef {
    /// A point of the object: `object` (its origin) or `object.site`.
    pub point: String,
    /// A point of the target: `target` or `target.site`.
    pub anchor: String,
    /// The object's orientation in the target's frame (URDF roll-pitch-yaw), rad.
    #[serde(default)]
    pub rpy: [f64; 3],
    /// Where `point` sits relative to `anchor` when attached, target frame, metres.
    #[serde(default)]
    pub offset_m: [f64; 3],
    /// From the attached placement to the pre-attach (hand-off) one, target frame, metres.
    pub approach_m: [f64; 3],
    /// Equivalent turns about the vertical through the anchor (1: one placement).
    #[serde(default = "one_turn")]
    pub turns: u32,
}

fn one_turn() -> u32 {
    1
}

/// One placement of [`AttachPlacementDef`]: the object's pose in the target's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttachPlacement {
    /// Attached (the goal holds).
    pub attached: Pose,
    /// Just before the attach: the pose the planner hands over at.
    pub pre_attach: Pose,
}

impl GoalDef {
    /// The literal parsed (validated on load).
    pub fn parsed_literal(&self) -> Result<Literal, String> {
        Literal::parse(&self.literal)
    }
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

/// The reserved body name of the robot's gripper (fingers) in contacts
/// ([`WorldState::add_contact`]) and in `touching` / `not_touching` conditions.
pub const GRIPPER: &str = "gripper";

/// Smallest gap the sampler keeps between the bounding boxes of different objects' parts,
/// metres (so sampled scenes start without contact).
pub const PLACEMENT_CLEARANCE_M: f64 = 0.002;

/// A left/right mirror of the initial regions (Coffee Broad: with probability `probability`
/// the listed objects are placed in their regions mirrored in y, all together).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MirrorDef {
    /// Probability of the mirrored layout, in [0, 1].
    pub probability: f64,
    /// Objects (with an `initial` region) that are mirrored together.
    pub objects: Vec<String>,
}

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
    /// Optional left/right mirror of the initial regions.
    #[serde(default)]
    pub mirror_y: Option<MirrorDef>,
    /// Objects, fixtures first by convention; regions are sampled in this order.
    pub objects: Vec<ObjectDef>,
    /// Goal literals; the task succeeds when all hold.
    pub goals: Vec<GoalDef>,
}

/// The scene state: what [`TaskDef::evaluate`] looks at and what
/// [`TaskDef::sample_initial_state`] produces.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WorldState {
    /// Object poses in the world, by name.
    pub poses: BTreeMap<String, Pose>,
    /// Objects the gripper holds (a simulator fact: the held object's name).
    pub grasped: BTreeSet<String>,
    /// Body pairs in contact (either order); [`GRIPPER`] names the robot's fingers.
    pub contacts: BTreeSet<(String, String)>,
    /// Positions of articulated objects' joints, by joint name (e.g. the coffee machine's
    /// `lid_hinge`, radians).
    pub joints: BTreeMap<String, f64>,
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

    /// Sets what the gripper holds (at most one object).
    pub fn set_held(&mut self, object: Option<&str>) {
        self.grasped.clear();
        if let Some(o) = object {
            self.grasped.insert(o.to_string());
        }
    }
}

/// A sampled initial state and the layout choice made.
#[derive(Debug, Clone, PartialEq)]
pub struct InitialSample {
    /// Poses (table included) and joint positions.
    pub state: WorldState,
    /// Whether the mirrored layout ([`TaskDef::mirror_y`]) was drawn.
    pub mirrored: bool,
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

fn unit_interval(v: &[f64]) -> bool {
    v.iter().all(|c| (0.0..=1.0).contains(c))
}

/// Origin used in errors of [`TaskDef::validate`] called on a task built in memory.
const MEMORY_ORIGIN: &str = "<memory>";

impl TaskDef {
    /// Parses and validates a task file's text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, TaskError> {
        let task: TaskDef = toml::from_str(text).map_err(|e| TaskError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        task.validate_as(origin)?;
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

    /// Checks everything the types cannot: names, dimensions, regions, references.
    pub fn validate(&self) -> Result<(), TaskError> {
        self.validate_as(MEMORY_ORIGIN)
    }

    fn validate_as(&self, origin: &str) -> Result<(), TaskError> {
        let invalid = |field: String, reason: String| TaskError::Invalid {
            origin: origin.to_string(),
            task: self.name.clone(),
            field,
            reason,
        };
        self.check().map_err(|(f, r)| invalid(f, r))
    }

    /// The validation proper: `Err((field, reason))`.
    fn check(&self) -> Result<(), (String, String)> {
        let err = |f: &str, r: &str| Err((f.to_string(), r.to_string()));
        if self.name.trim().is_empty() {
            return err("name", "must not be empty");
        }
        if !self.table_top_z_m.is_finite() {
            return err("table_top_z_m", "must be finite");
        }
        if !finite(&self.robot_base.xyz) || !finite(&self.robot_base.rpy) {
            return err("robot_base", "must be finite");
        }
        let h = self.table.half_extents_m;
        if !h.iter().all(|v| v.is_finite() && *v > 0.0) || !finite(&self.table.xy_m) {
            return err("table", "half_extents_m must be > 0 and xy_m finite");
        }
        if !unit_interval(&self.table.rgba) {
            return err("table.rgba", "components must be in [0, 1]");
        }
        if self.objects.is_empty() {
            return err("objects", "a task needs at least one object");
        }
        let mut names = BTreeSet::from([TABLE]);
        let mut joint_names = BTreeSet::new();
        for (i, o) in self.objects.iter().enumerate() {
            self.check_object(i, o, &mut names, &mut joint_names)?;
        }
        if let Some(m) = &self.mirror_y {
            if !(0.0..=1.0).contains(&m.probability) {
                return Err((
                    "mirror_y.probability".into(),
                    format!("{} must be in [0, 1]", m.probability),
                ));
            }
            if m.objects.is_empty() {
                return err("mirror_y.objects", "list at least one object");
            }
            let mut seen = BTreeSet::new();
            for (k, name) in m.objects.iter().enumerate() {
                let f = format!("mirror_y.objects[{k}]");
                match self.object(name) {
                    None => return Err((f, format!("unknown object {name:?}"))),
                    Some(o) if o.initial.is_none() => {
                        return Err((f, format!("{name:?} has no `initial` region to mirror")))
                    }
                    _ => {}
                }
                if !seen.insert(name) {
                    return Err((f, format!("{name:?} listed twice")));
                }
            }
        }
        if self.goals.is_empty() {
            return err("goals", "a task needs at least one goal");
        }
        let mut literals = BTreeSet::new();
        for (g, goal) in self.goals.iter().enumerate() {
            self.check_goal(g, goal, &mut literals)?;
        }
        Ok(())
    }

    fn check_object<'a>(
        &self,
        i: usize,
        o: &'a ObjectDef,
        names: &mut BTreeSet<&'a str>,
        joint_names: &mut BTreeSet<&'a str>,
    ) -> Result<(), (String, String)> {
        let f = |sub: &str| format!("objects[{i}] {:?}{sub}", o.name);
        if o.name.trim().is_empty() {
            return Err((format!("objects[{i}].name"), "must not be empty".into()));
        }
        if o.name.contains('.') {
            return Err((
                f(".name"),
                "must not contain `.` (it separates sites)".into(),
            ));
        }
        if o.name == GRIPPER {
            return Err((
                f(".name"),
                "`gripper` is reserved for the robot's fingers".into(),
            ));
        }
        if !names.insert(o.name.as_str()) {
            let why = if o.name == TABLE {
                "`table` is reserved for the table"
            } else {
                "duplicate object name"
            };
            return Err((f(".name"), why.into()));
        }
        if !unit_interval(&o.rgba) {
            return Err((
                f(".rgba"),
                format!("{:?}: components must be in [0, 1]", o.rgba),
            ));
        }
        if let Some(m) = o.mass_kg {
            if !(m.is_finite() && m > 0.0) {
                return Err((f(".mass_kg"), format!("{m} must be > 0")));
            }
        }
        if o.parts.is_empty() && o.tubes.is_empty() && o.grids.is_empty() {
            return Err((
                f(".parts"),
                "an object needs at least one part, tube or grid".into(),
            ));
        }
        check_parts(&o.parts, &f(".parts"))?;
        for (k, t) in o.tubes.iter().enumerate() {
            t.validate().map_err(|r| (f(&format!(".tubes[{k}]")), r))?;
        }
        for (k, g) in o.grids.iter().enumerate() {
            g.validate().map_err(|r| (f(&format!(".grids[{k}]")), r))?;
        }
        let mut site_names = BTreeSet::new();
        check_sites(&o.sites, &f(".sites"), &mut site_names)?;
        let mut links = BTreeSet::new();
        for (k, j) in o.joints.iter().enumerate() {
            let jf = |sub: &str| f(&format!(".joints[{k}] {:?}{sub}", j.name));
            if j.name.trim().is_empty() || j.name.contains('.') {
                return Err((jf(".name"), "must be non-empty without `.`".into()));
            }
            if !joint_names.insert(j.name.as_str()) {
                return Err((jf(".name"), "joint names must be unique in the task".into()));
            }
            if j.link.trim().is_empty() || !links.insert(j.link.as_str()) {
                return Err((
                    jf(".link"),
                    "must be non-empty and unique in the object".into(),
                ));
            }
            if !finite(&j.origin.xyz) || !finite(&j.origin.rpy) {
                return Err((jf(".origin"), "must be finite".into()));
            }
            let axis = Vector3::from(j.axis);
            if !finite(&j.axis) || axis.norm() < 1e-9 {
                return Err((
                    jf(".axis"),
                    format!("{:?} must be finite and non-zero", j.axis),
                ));
            }
            let [lo, hi] = j.range_rad;
            if !finite(&j.range_rad) || lo > hi {
                return Err((
                    jf(".range_rad"),
                    format!("{:?} must be finite with low <= high", j.range_rad),
                ));
            }
            if !(j.initial_rad.is_finite() && (lo..=hi).contains(&j.initial_rad)) {
                return Err((
                    jf(".initial_rad"),
                    format!("{} must lie in range_rad {:?}", j.initial_rad, j.range_rad),
                ));
            }
            if let Some(c) = j.rgba {
                if !unit_interval(&c) {
                    return Err((jf(".rgba"), format!("{c:?}: components must be in [0, 1]")));
                }
            }
            if let Some(m) = j.mass_kg {
                if !(m.is_finite() && m > 0.0) {
                    return Err((jf(".mass_kg"), format!("{m} must be > 0")));
                }
            }
            if j.parts.is_empty() {
                return Err((jf(".parts"), "a link needs at least one part".into()));
            }
            check_parts(&j.parts, &jf(".parts"))?;
            check_sites(&j.sites, &jf(".sites"), &mut site_names)?;
        }
        match (o.role, &o.pose, &o.initial) {
            (_, Some(_), Some(_)) => {
                return Err((f(""), "give either `pose` or `initial`, not both".into()))
            }
            (ObjectRole::Fixture, None, None) => {
                return Err((
                    f(".pose"),
                    "a fixture needs a fixed pose (or an `initial` region sampled at reset)".into(),
                ))
            }
            (ObjectRole::Movable, None, None) => {
                return Err((f(""), "a movable object needs `pose` or `initial`".into()))
            }
            _ => {}
        }
        if let Some(p) = &o.pose {
            if !finite(&p.xyz) || !finite(&p.rpy) {
                return Err((f(".pose"), "must be finite".into()));
            }
        }
        if let Some(r) = &o.initial {
            for (key, range) in [("x_m", r.x_m), ("y_m", r.y_m), ("yaw_rad", r.yaw_rad)] {
                if !finite(&range) || range[0] > range[1] {
                    return Err((
                        f(&format!(".initial.{key}")),
                        format!("{range:?} must be finite with low <= high"),
                    ));
                }
            }
            if !r.z_m.is_finite() || !finite(&r.base_rpy) {
                return Err((f(".initial"), "z_m and base_rpy must be finite".into()));
            }
            if o.role == ObjectRole::Movable {
                // Yaw does not change heights, so the base orientation decides.
                let mirrored = self
                    .mirror_y
                    .as_ref()
                    .is_some_and(|m| m.objects.contains(&o.name));
                let mut regions = vec![*r];
                if mirrored {
                    regions.push(r.mirrored_y());
                }
                for reg in regions {
                    let low =
                        o.lowest_z_m(&reg.pose_at(0.0, 0.0, 0.0), &o.initial_joint_positions());
                    if low < self.table_top_z_m - 1e-6 {
                        return Err((
                            f(".initial.z_m"),
                            format!(
                                "{}: the object's lowest point is {:.1} mm below the table top",
                                r.z_m,
                                (self.table_top_z_m - low) * 1e3
                            ),
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    fn check_goal<'a>(
        &self,
        g: usize,
        goal: &'a GoalDef,
        literals: &mut BTreeSet<&'a str>,
    ) -> Result<(), (String, String)> {
        let gf = format!("goals[{g}] {:?}", goal.literal);
        let lit = goal
            .parsed_literal()
            .map_err(|r| (format!("{gf}.literal"), r))?;
        for a in &lit.args {
            if self.object(a).is_none() {
                return Err((format!("{gf}.literal"), format!("unknown object {a:?}")));
            }
        }
        if lit.predicate == ATTACHED && (lit.args.len() != 2 || lit.args[0] == lit.args[1]) {
            return Err((
                format!("{gf}.literal"),
                "Attached takes two different objects: Attached(object, target)".into(),
            ));
        }
        if !literals.insert(goal.literal.as_str()) {
            return Err((format!("{gf}.literal"), "duplicate goal literal".into()));
        }
        if goal.conditions.is_empty() {
            return Err((gf, "no conditions".into()));
        }
        if let Some(pl) = &goal.placement {
            let pf = format!("{gf}.placement");
            if lit.predicate != ATTACHED {
                return Err((pf, "only Attached goals have a placement".into()));
            }
            for (key, text, owner) in [
                ("point", &pl.point, &lit.args[0]),
                ("anchor", &pl.anchor, &lit.args[1]),
            ] {
                let p = PointRef::parse(text).map_err(|r| (format!("{pf}.{key}"), r))?;
                if p.object != owner.as_str() {
                    return Err((
                        format!("{pf}.{key}"),
                        format!("{text:?} must be a point of {owner:?}"),
                    ));
                }
                if let Some(site) = p.site {
                    if self.object(owner).and_then(|o| o.site(site)).is_none() {
                        return Err((
                            format!("{pf}.{key}"),
                            format!("{text:?}: {owner:?} has no site {site:?}"),
                        ));
                    }
                }
            }
            for (key, v) in [
                ("rpy", pl.rpy),
                ("offset_m", pl.offset_m),
                ("approach_m", pl.approach_m),
            ] {
                if v.iter().any(|x| !x.is_finite()) {
                    return Err((format!("{pf}.{key}"), format!("{v:?} must be finite")));
                }
            }
            if pl.turns == 0 {
                return Err((format!("{pf}.turns"), "must be at least 1".into()));
            }
        }
        for (c, cond) in goal.conditions.iter().enumerate() {
            let field = format!("{gf}.conditions[{c}]");
            let refs = cond.refs();
            for name in refs.objects {
                if name != TABLE && self.object(name).is_none() {
                    return Err((field, format!("unknown object {name:?}")));
                }
            }
            for name in refs.bodies {
                if name != TABLE && name != GRIPPER && self.object(name).is_none() {
                    return Err((field, format!("unknown object {name:?}")));
                }
            }
            for text in refs.points {
                let p = PointRef::parse(text).map_err(|r| (field.clone(), r))?;
                let Some(o) = self.object(p.object) else {
                    if p.object == TABLE && p.site.is_none() {
                        continue;
                    }
                    return Err((field, format!("{text:?}: unknown object {:?}", p.object)));
                };
                if let Some(site) = p.site {
                    if o.site(site).is_none() {
                        return Err((
                            field,
                            format!("{text:?}: {:?} has no site {site:?}", o.name),
                        ));
                    }
                }
            }
            for (object, joint) in refs.joints {
                let has = self
                    .object(object)
                    .is_some_and(|o| o.joint(joint).is_some());
                if !has {
                    return Err((
                        format!("{field}.joint"),
                        format!("{object:?} has no joint {joint:?}"),
                    ));
                }
            }
            for (key, v) in cond.positive_fields() {
                if !(v.is_finite() && v > 0.0) {
                    return Err((format!("{field}.{key}"), format!("{v} must be > 0")));
                }
            }
            for (key, v) in cond.finite_fields() {
                if !v.is_finite() {
                    return Err((format!("{field}.{key}"), format!("{v} must be finite")));
                }
            }
            if let Condition::LineSeparates { pairs, .. } = cond {
                if pairs.is_empty() {
                    return Err((format!("{field}.pairs"), "give at least one pair".into()));
                }
            }
            if let Condition::PointAlongSegment {
                min_fraction,
                max_fraction,
                ..
            } = cond
            {
                if min_fraction >= max_fraction {
                    return Err((
                        format!("{field}.min_fraction"),
                        format!("{min_fraction} must be below max_fraction {max_fraction}"),
                    ));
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

    /// The initial position of every joint of every object, by joint name.
    pub fn initial_joint_positions(&self) -> BTreeMap<String, f64> {
        self.objects
            .iter()
            .flat_map(ObjectDef::initial_joint_positions)
            .collect()
    }

    /// The region an object is sampled from, mirrored or not (`None` for fixed objects).
    pub fn region(&self, object: &ObjectDef, mirrored: bool) -> Option<RegionDef> {
        let r = object.initial?;
        let flip = mirrored
            && self
                .mirror_y
                .as_ref()
                .is_some_and(|m| m.objects.contains(&object.name));
        Some(if flip { r.mirrored_y() } else { r })
    }

    /// Poses of every object at the start of an episode (see [`Self::sample_initial`]).
    pub fn sample_initial_poses(&self, seed: u64) -> Result<BTreeMap<String, Pose>, TaskError> {
        Ok(self.sample_initial(seed)?.state.poses)
    }

    /// The scene at the start of an episode: poses (see [`Self::sample_initial`]) and every
    /// joint at its initial position; nothing grasped, no contacts.
    pub fn sample_initial_state(&self, seed: u64) -> Result<WorldState, TaskError> {
        Ok(self.sample_initial(seed)?.state)
    }

    /// Samples the initial scene from a seed (ChaCha8): first the mirror choice (if the task
    /// has [`Self::mirror_y`]), then each object with a region, in file order, uniformly in x,
    /// y and yaw, rejecting placements whose parts' bounding boxes come within
    /// [`PLACEMENT_CLEARANCE_M`] of an object already placed (fixed ones included; the table
    /// is the support and not tested). Deterministic for a seed, on every platform.
    pub fn sample_initial(&self, seed: u64) -> Result<InitialSample, TaskError> {
        const MAX_TRIES: usize = 5000;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mirrored = match &self.mirror_y {
            Some(m) => rng.random_bool(m.probability),
            None => false,
        };
        let joints = self.initial_joint_positions();
        let mut poses = BTreeMap::new();
        poses.insert(TABLE.to_string(), self.table_pose());
        let mut placed: Vec<Vec<Obb>> = Vec::new();
        for o in self.objects.iter().filter(|o| o.initial.is_none()) {
            let pose = o
                .pose
                .expect("validated: objects without a region have a pose")
                .pose();
            placed.push(o.obbs(&pose, &joints));
            poses.insert(o.name.clone(), pose);
        }
        let draw = |rng: &mut ChaCha8Rng, range: [f64; 2]| {
            if range[1] > range[0] {
                rng.random_range(range[0]..=range[1])
            } else {
                range[0]
            }
        };
        for o in self.objects.iter() {
            let Some(r) = self.region(o, mirrored) else {
                continue;
            };
            let mut found = None;
            for _ in 0..MAX_TRIES {
                let (x, y, yaw) = (
                    draw(&mut rng, r.x_m),
                    draw(&mut rng, r.y_m),
                    draw(&mut rng, r.yaw_rad),
                );
                let pose = r.pose_at(x, y, yaw);
                let boxes = o.obbs(&pose, &joints);
                let clear = placed.iter().flatten().all(|other| {
                    boxes
                        .iter()
                        .all(|b| !b.intersects(other, PLACEMENT_CLEARANCE_M))
                });
                if clear {
                    found = Some((pose, boxes));
                    break;
                }
            }
            let (pose, boxes) = found.ok_or_else(|| TaskError::PlacementFailed {
                task: self.name.clone(),
                object: o.name.clone(),
                attempts: MAX_TRIES,
            })?;
            placed.push(boxes);
            poses.insert(o.name.clone(), pose);
        }
        Ok(InitialSample {
            state: WorldState {
                poses,
                joints,
                ..WorldState::default()
            },
            mirrored,
        })
    }

    /// Adds every object to `world` at `poses` (world frame), articulated objects with their
    /// joints at the initial positions. See [`Self::add_state_to_world`].
    pub fn add_to_world(
        &self,
        world: &mut CollisionWorld,
        poses: &BTreeMap<String, Pose>,
    ) -> Result<BTreeMap<String, ObjectId>, TaskError> {
        let state = WorldState {
            poses: poses.clone(),
            joints: self.initial_joint_positions(),
            ..WorldState::default()
        };
        self.add_state_to_world(world, &state)
    }

    /// Adds the table and every object to `world` at the state's poses, each articulated
    /// object as one compound with its links at the state's joint positions. The collision
    /// world is in the robot base frame, so poses are mapped by the inverse of
    /// [`Self::robot_base`]. Returns the ids by name.
    pub fn add_state_to_world(
        &self,
        world: &mut CollisionWorld,
        state: &WorldState,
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
            let pose = state
                .poses
                .get(&o.name)
                .ok_or_else(|| self.missing(format!("pose of {:?}", o.name)))?;
            if let Some(j) = o
                .joints
                .iter()
                .find(|j| !state.joints.contains_key(&j.name))
            {
                return Err(self.missing(format!("position of joint {:?}", j.name)));
            }
            let kind = match o.role {
                ObjectRole::Fixture => ObjectKind::Fixture,
                ObjectRole::Movable => ObjectKind::Movable,
            };
            ids.insert(
                o.name.clone(),
                world.add_object(&o.name, kind, base_inv * pose, o.shapes_at(&state.joints))?,
            );
        }
        Ok(ids)
    }

    fn missing(&self, what: String) -> TaskError {
        TaskError::MissingState {
            task: self.name.clone(),
            what,
        }
    }

    /// The world pose of a site of an object in `state` (its link's joint position taken
    /// from the state).
    pub fn site_pose(
        &self,
        object: &str,
        site: &str,
        state: &WorldState,
    ) -> Result<Pose, TaskError> {
        let o = self.object(object).ok_or_else(|| TaskError::Invalid {
            origin: MEMORY_ORIGIN.into(),
            task: self.name.clone(),
            field: "point".into(),
            reason: format!("unknown object {object:?}"),
        })?;
        let (joint, s) = o.site(site).ok_or_else(|| TaskError::Invalid {
            origin: MEMORY_ORIGIN.into(),
            task: self.name.clone(),
            field: "point".into(),
            reason: format!("{object:?} has no site {site:?}"),
        })?;
        let base = *state
            .poses
            .get(object)
            .ok_or_else(|| self.missing(format!("pose of {object:?}")))?;
        let link = match joint {
            None => Pose::identity(),
            Some(j) => {
                let q = state
                    .joints
                    .get(&j.name)
                    .ok_or_else(|| self.missing(format!("position of joint {:?}", j.name)))?;
                j.link_pose(*q)
            }
        };
        Ok(base * link * s.pose())
    }

    /// The world position of a point reference (`object` or `object.site`) in `state`.
    pub fn point(&self, reference: &str, state: &WorldState) -> Result<Point3<f64>, TaskError> {
        let p = PointRef::parse(reference).map_err(|reason| TaskError::Invalid {
            origin: MEMORY_ORIGIN.into(),
            task: self.name.clone(),
            field: "point".into(),
            reason,
        })?;
        match p.site {
            None => state
                .poses
                .get(p.object)
                .map(|pose| Point3::from(pose.translation.vector))
                .ok_or_else(|| self.missing(format!("pose of {:?}", p.object))),
            Some(site) => Ok(Point3::from(
                self.site_pose(p.object, site, state)?.translation.vector,
            )),
        }
    }

    /// Whether one condition holds on `state`.
    pub fn condition_holds(&self, c: &Condition, state: &WorldState) -> Result<bool, TaskError> {
        let pt = |r: &str| self.point(r, state);
        let table = self.table_top_z_m;
        Ok(match c {
            Condition::XyAligned {
                object,
                target,
                tolerance_m,
            } => {
                let d = pt(object)? - pt(target)?;
                d.x.abs() < *tolerance_m && d.y.abs() < *tolerance_m
            }
            Condition::XyDistanceBelow {
                object,
                target,
                max_m,
            }
            | Condition::PointXyDistanceBelow {
                a: object,
                b: target,
                max_m,
            } => {
                let d = pt(object)? - pt(target)?;
                d.x.hypot(d.y) < *max_m
            }
            Condition::HeightAboveTable { object, min_m } => pt(object)?.z > table + min_m,
            Condition::HeightBelowTable { object, max_m } => pt(object)?.z < table + max_m,
            Condition::NotGrasped { object } => !state.grasped.contains(object),
            Condition::Touching { a, b } => state.touching(a, b),
            Condition::NotTouching { a, b } => !state.touching(a, b),
            Condition::JointBelow { joint, max_rad, .. } => {
                self.joint_position(joint, state)? < *max_rad
            }
            Condition::JointAbove { joint, min_rad, .. } => {
                self.joint_position(joint, state)? > *min_rad
            }
            Condition::PointDistanceBelow { a, b, max_m } => (pt(a)? - pt(b)?).norm() < *max_m,
            Condition::PointAbove {
                upper,
                lower,
                min_m,
            } => pt(upper)?.z > pt(lower)?.z + min_m,
            Condition::RelativeHeightNear {
                point,
                reference,
                offset_m,
                tolerance_m,
            } => (pt(point)?.z - (pt(reference)?.z + offset_m)).abs() < *tolerance_m,
            Condition::TiltBelow { from, to, max_rad } => {
                let d = pt(to)? - pt(from)?;
                let n = d.norm();
                n > 0.0 && (d.z / n).clamp(-1.0, 1.0).acos() < *max_rad
            }
            Condition::LineSeparates {
                line_from,
                line_to,
                pairs,
            } => {
                let f = pt(line_from)?;
                let d = pt(line_to)? - f;
                let mut all = true;
                for [a, b] in pairs {
                    let ca = (pt(a)? - f).cross(&d);
                    let cb = (pt(b)? - f).cross(&d);
                    all &= ca.dot(&cb) < 0.0;
                }
                all
            }
            Condition::PointNearLine {
                point,
                line_from,
                line_to,
                max_m,
            } => {
                let f = pt(line_from)?;
                let d = pt(line_to)? - f;
                let n = d.norm();
                let v = pt(point)? - f;
                n > 0.0 && (v - d * (v.dot(&d) / (n * n))).norm() < *max_m
            }
            Condition::PointAlongSegment {
                point,
                from,
                to,
                min_fraction,
                max_fraction,
            } => {
                let f = pt(from)?;
                let d = pt(to)? - f;
                let n2 = d.norm_squared();
                let t = if n2 > 0.0 {
                    (pt(point)? - f).dot(&d) / n2
                } else {
                    f64::NAN
                };
                t > *min_fraction && t < *max_fraction
            }
        })
    }

    fn joint_position(&self, joint: &str, state: &WorldState) -> Result<f64, TaskError> {
        state
            .joints
            .get(joint)
            .copied()
            .ok_or_else(|| self.missing(format!("position of joint {joint:?}")))
    }

    /// Evaluates one goal on `state`.
    pub fn evaluate_goal(
        &self,
        goal: &GoalDef,
        state: &WorldState,
    ) -> Result<GoalResult, TaskError> {
        let mut failed = Vec::new();
        for (i, c) in goal.conditions.iter().enumerate() {
            if !self.condition_holds(c, state)? {
                failed.push(i);
            }
        }
        Ok(GoalResult {
            literal: goal.literal.clone(),
            holds: failed.is_empty(),
            failed_conditions: failed,
        })
    }

    /// Evaluates every goal literal on `state`.
    pub fn evaluate(&self, state: &WorldState) -> Result<GoalReport, TaskError> {
        let goals = self
            .goals
            .iter()
            .map(|g| self.evaluate_goal(g, state))
            .collect::<Result<Vec<_>, _>>()?;
        let success = goals.iter().all(|g| g.holds);
        Ok(GoalReport { goals, success })
    }

    /// The goal whose literal is `Attached(object, target)`.
    pub fn attached_goal(&self, object: &str, target: &str) -> Option<&GoalDef> {
        self.goals.iter().find(|g| {
            g.parsed_literal().is_ok_and(|l| {
                l.predicate == ATTACHED
                    && l.args.len() == 2
                    && l.args[0] == object
                    && l.args[1] == target
            })
        })
    }

    /// The placements of `Attached(object, target)`'s `placement` (one per turn), object poses
    /// in the target's frame; `None` when the goal has none. Sites on joint links are taken at
    /// the joint's initial position.
    pub fn attach_placements(&self, object: &str, target: &str) -> Option<Vec<AttachPlacement>> {
        let def = self.attached_goal(object, target)?.placement.as_ref()?;
        let local = |reference: &str| -> Option<Vector3<f64>> {
            let p = PointRef::parse(reference).ok()?;
            let o = self.object(p.object)?;
            Some(match p.site {
                None => Vector3::zeros(),
                Some(site) => {
                    let (joint, s) = o.site(site)?;
                    let link = joint.map_or_else(Pose::identity, |j| j.link_pose(j.initial_rad));
                    (link * s.pose()).translation.vector
                }
            })
        };
        let point = local(&def.point)?;
        let anchor = local(&def.anchor)?;
        let rot = pose_from_xyz_rpy([0.0; 3], def.rpy).rotation;
        let offset = Vector3::from(def.offset_m);
        let approach = Vector3::from(def.approach_m);
        let turns = def.turns.max(1);
        Some(
            (0..turns)
                .map(|k| {
                    let yaw = UnitQuaternion::from_axis_angle(
                        &Vector3::z_axis(),
                        std::f64::consts::TAU * f64::from(k) / f64::from(turns),
                    );
                    let r = yaw * rot;
                    let at = |d: Vector3<f64>| {
                        Pose::from_parts(
                            nalgebra::Translation3::from(anchor + yaw * d - r * point),
                            r,
                        )
                    };
                    AttachPlacement {
                        attached: at(offset),
                        pre_attach: at(offset + approach),
                    }
                })
                .collect(),
        )
    }

    /// The `(object, target)` pairs of the task's `Attached` goals, in goal order: the human
    /// (`attach`) actions of the plan.
    pub fn attachments(&self) -> Vec<(String, String)> {
        self.goals
            .iter()
            .filter_map(|g| g.parsed_literal().ok())
            .filter(|l| l.predicate == ATTACHED && l.args.len() == 2)
            .map(|l| (l.args[0].clone(), l.args[1].clone()))
            .collect()
    }

    /// The paper's `GoodAttach(object, pose, target)`: whether `object` at `pose` (world)
    /// satisfies the goal `Attached(object, target)` in `state` otherwise unchanged (other
    /// objects, joints, grasp and contacts as given).
    pub fn good_attach(
        &self,
        object: &str,
        pose: &Pose,
        target: &str,
        state: &WorldState,
    ) -> Result<bool, TaskError> {
        let goal = self
            .attached_goal(object, target)
            .ok_or_else(|| TaskError::NoSuchGoal {
                task: self.name.clone(),
                literal: format!("{ATTACHED}({object}, {target})"),
            })?;
        let mut s = state.clone();
        s.poses.insert(object.to_string(), *pose);
        Ok(self.evaluate_goal(goal, &s)?.holds)
    }
}

fn check_parts(parts: &[PartDef], field: &str) -> Result<(), (String, String)> {
    for (k, part) in parts.iter().enumerate() {
        let (pose, shape) = part.placed();
        let pose_ok =
            finite(pose.translation.vector.as_slice()) && finite(pose.rotation.coords.as_slice());
        if !pose_ok {
            return Err((format!("{field}[{k}]"), "non-finite xyz or rpy".into()));
        }
        shape
            .validate()
            .map_err(|e| (format!("{field}[{k}]"), e.to_string()))?;
    }
    Ok(())
}

fn check_sites<'a>(
    sites: &'a [SiteDef],
    field: &str,
    names: &mut BTreeSet<&'a str>,
) -> Result<(), (String, String)> {
    for (k, s) in sites.iter().enumerate() {
        let f = format!("{field}[{k}] {:?}", s.name);
        if s.name.trim().is_empty() || s.name.contains('.') {
            return Err((f, "site names must be non-empty without `.`".into()));
        }
        if !names.insert(s.name.as_str()) {
            return Err((f, "duplicate site name in the object".into()));
        }
        if !finite(&s.xyz) || !finite(&s.rpy) {
            return Err((f, "xyz and rpy must be finite".into()));
        }
    }
    Ok(())
}

/// The task files shipped with the crate, by file name.
pub const BUILTIN_TASK_FILES: [(&str, &str); 9] = [
    (
        "stack_three.toml",
        include_str!("../../tasks/stack_three.toml"),
    ),
    ("square.toml", include_str!("../../tasks/square.toml")),
    (
        "square_broad.toml",
        include_str!("../../tasks/square_broad.toml"),
    ),
    ("coffee.toml", include_str!("../../tasks/coffee.toml")),
    (
        "coffee_broad.toml",
        include_str!("../../tasks/coffee_broad.toml"),
    ),
    (
        "three_piece_assembly.toml",
        include_str!("../../tasks/three_piece_assembly.toml"),
    ),
    (
        "three_piece_assembly_broad.toml",
        include_str!("../../tasks/three_piece_assembly_broad.toml"),
    ),
    ("tool_hang.toml", include_str!("../../tasks/tool_hang.toml")),
    (
        "tool_hang_broad.toml",
        include_str!("../../tasks/tool_hang_broad.toml"),
    ),
];

/// The names of the shipped tasks (each file's name without `.toml`, which is its task's
/// `name`), in [`BUILTIN_TASK_FILES`] order: the valid values of every node's `task`.
pub fn builtin_names() -> Vec<&'static str> {
    BUILTIN_TASK_FILES
        .iter()
        .map(|(file, _)| file.trim_end_matches(".toml"))
        .collect()
}

/// Loads a shipped task by its `name` (`None` if there is none; an error if a shipped file
/// before it does not load, which the crate's tests rule out).
pub fn builtin(name: &str) -> Option<Result<TaskDef, TaskError>> {
    BUILTIN_TASK_FILES
        .iter()
        .map(|(file, text)| TaskDef::from_toml_str(text, file))
        .find(|t| t.as_ref().map_or(true, |t| t.name == name))
}
