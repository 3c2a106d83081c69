//! A robot's kinematic tree loaded from URDF (via `urdf-rs`), validated, with forward
//! kinematics for every link.
//!
//! The configuration vector holds one value per *independent* movable joint (revolute,
//! continuous, prismatic, without `<mimic>`), in the order the joints appear in the URDF.
//! Mimic joints follow `value = multiplier · q[source] + offset`. Floating, planar and spherical
//! joints are rejected.

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::geometry::{Shape, ShapeError};
use crate::se3::{try_pose_from_xyz_rpy, Pose};

/// Errors loading or validating a robot model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The file could not be read.
    #[error("cannot read URDF file {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The text is not a URDF that `urdf-rs` can parse.
    #[error("URDF parse error: {0}")]
    Parse(#[from] urdf_rs::UrdfError),
    /// The robot has no links.
    #[error("URDF robot {robot:?} has no links")]
    NoLinks {
        /// Robot name.
        robot: String,
    },
    /// Two links share a name.
    #[error("duplicate link name {0:?}")]
    DuplicateLink(String),
    /// Two joints share a name.
    #[error("duplicate joint name {0:?}")]
    DuplicateJoint(String),
    /// A joint names a link that does not exist.
    #[error("joint {joint:?} refers to unknown {role} link {link:?}")]
    UnknownLink {
        /// Joint name.
        joint: String,
        /// `"parent"` or `"child"`.
        role: &'static str,
        /// The missing link.
        link: String,
    },
    /// A link is the child of more than one joint.
    #[error("link {link:?} is the child of both {first:?} and {second:?}; URDF needs a tree")]
    MultipleParents {
        /// Link name.
        link: String,
        /// One parent joint.
        first: String,
        /// Another parent joint.
        second: String,
    },
    /// More than one link has no parent.
    #[error("URDF has {} root links ({roots:?}); exactly one is allowed", roots.len())]
    MultipleRoots {
        /// The root links.
        roots: Vec<String>,
    },
    /// Every link has a parent: the joints form a cycle.
    #[error("URDF joints form a cycle (no root link)")]
    NoRoot,
    /// A joint type that this model does not support.
    #[error("joint {joint:?} has unsupported type {kind}; supported: revolute, continuous, prismatic, fixed")]
    UnsupportedJoint {
        /// Joint name.
        joint: String,
        /// The URDF type.
        kind: String,
    },
    /// A movable joint's axis is zero or not finite.
    #[error("joint {joint:?} has an invalid axis {axis:?}")]
    InvalidAxis {
        /// Joint name.
        joint: String,
        /// The rejected axis.
        axis: [f64; 3],
    },
    /// A joint's limits are inconsistent or missing.
    #[error("joint {joint:?} has invalid limits: {reason}")]
    InvalidLimits {
        /// Joint name.
        joint: String,
        /// What is wrong.
        reason: String,
    },
    /// A non-finite origin.
    #[error("{owner} has a non-finite origin: {source}")]
    InvalidOrigin {
        /// The joint or link element.
        owner: String,
        /// The underlying error.
        source: crate::se3::Se3Error,
    },
    /// A `<mimic>` that cannot be resolved.
    #[error("joint {joint:?} mimics {source_joint:?}, which {reason}")]
    InvalidMimic {
        /// The mimic joint.
        joint: String,
        /// The joint it names.
        source_joint: String,
        /// What is wrong.
        reason: &'static str,
    },
    /// A collision geometry with invalid dimensions.
    #[error("link {link:?} collision element {index}: {source}")]
    InvalidGeometry {
        /// Link name.
        link: String,
        /// Index of the `<collision>` element in the link.
        index: usize,
        /// The underlying error.
        source: ShapeError,
    },
}

/// Errors from kinematic queries.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KinematicsError {
    /// A configuration vector of the wrong length.
    #[error("configuration has {got} values, expected {expected}")]
    ConfigLength {
        /// The expected length.
        expected: usize,
        /// The given length.
        got: usize,
    },
    /// A configuration value that is NaN or infinite.
    #[error("configuration value {index} is not finite ({value})")]
    NonFinite {
        /// Its index.
        index: usize,
        /// The value.
        value: f64,
    },
    /// An output buffer of the wrong length.
    #[error("output buffer has {got} entries, expected {expected}")]
    BufferLength {
        /// The expected length.
        expected: usize,
        /// The given length.
        got: usize,
    },
    /// A link name that the model does not have.
    #[error("unknown link {0:?}")]
    UnknownLink(String),
    /// The requested base link is not an ancestor of the tip link.
    #[error("link {base:?} is not an ancestor of {tip:?}: no serial chain from base to tip")]
    NotAncestor {
        /// Base link.
        base: String,
        /// Tip link.
        tip: String,
    },
}

/// The kind of a joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis within position limits.
    Revolute,
    /// Rotation about the axis without position limits.
    Continuous,
    /// Translation along the axis within position limits.
    Prismatic,
    /// No motion.
    Fixed,
}

impl JointKind {
    /// Whether the joint moves.
    pub fn is_movable(self) -> bool {
        !matches!(self, JointKind::Fixed)
    }
}

/// Limits of a movable joint (SI units: rad or m; per second, second², second³). Absent limits
/// are infinite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lowest position.
    pub lower: f64,
    /// Highest position.
    pub upper: f64,
    /// Largest speed magnitude.
    pub velocity: f64,
    /// Largest effort magnitude (N·m or N).
    pub effort: f64,
    /// Largest acceleration magnitude (URDF 1.2 `acceleration`).
    pub acceleration: f64,
    /// Largest jerk magnitude (URDF 1.2 `jerk`).
    pub jerk: f64,
}

/// How a mimic joint follows another joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mimic {
    /// Index, in the configuration vector, of the joint it follows.
    pub source_dof: usize,
    /// Multiplier.
    pub multiplier: f64,
    /// Offset.
    pub offset: f64,
}

/// What sets a joint's value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum JointDrive {
    /// A fixed joint.
    None,
    /// An independent joint: its value is `q[index]`.
    Dof(usize),
    /// A mimic joint.
    Mimic(Mimic),
}

/// A joint of the tree.
#[derive(Debug, Clone)]
pub struct Joint {
    /// Name.
    pub name: String,
    /// Kind.
    pub kind: JointKind,
    /// Parent link index.
    pub parent: usize,
    /// Child link index.
    pub child: usize,
    /// `T_parent_joint`: the joint frame in the parent link frame (URDF `<origin>`).
    pub origin: Pose,
    /// Unit axis in the joint frame (movable joints).
    pub axis: Unit<Vector3<f64>>,
    /// Limits (movable joints; continuous joints have infinite position limits).
    pub limits: Option<JointLimits>,
    /// What sets its value.
    pub drive: JointDrive,
}

impl Joint {
    /// The child frame in the parent frame at joint value `value`.
    #[inline]
    pub fn transform(&self, value: f64) -> Pose {
        match self.kind {
            JointKind::Fixed => self.origin,
            JointKind::Revolute | JointKind::Continuous => {
                self.origin * UnitQuaternion::from_axis_angle(&self.axis, value)
            }
            JointKind::Prismatic => {
                self.origin * Translation3::from(self.axis.into_inner() * value)
            }
        }
    }

    /// The joint's value in configuration `q` (0 for fixed joints). `q` must be valid.
    #[inline]
    pub fn value(&self, q: &[f64]) -> f64 {
        match self.drive {
            JointDrive::None => 0.0,
            JointDrive::Dof(i) => q[i],
            JointDrive::Mimic(m) => m.multiplier * q[m.source_dof] + m.offset,
        }
    }
}

/// One `<collision>` element of a link.
#[derive(Debug, Clone, PartialEq)]
pub enum CollisionGeometry {
    /// A primitive at a pose in the link frame.
    Primitive {
        /// `T_link_shape`.
        origin: Pose,
        /// The shape.
        shape: Shape,
    },
    /// A mesh; kept so that a collision model can report it instead of silently dropping it.
    Mesh {
        /// The mesh file name as written in the URDF.
        filename: String,
    },
}

/// A link of the tree.
#[derive(Debug, Clone)]
pub struct Link {
    /// Name.
    pub name: String,
    /// The joint whose child this link is (`None` for the root).
    pub parent_joint: Option<usize>,
    /// Collision elements.
    pub collision: Vec<CollisionGeometry>,
}

/// A validated kinematic tree.
#[derive(Debug, Clone)]
pub struct RobotModel {
    name: String,
    links: Vec<Link>,
    /// Joints sorted so that every joint comes after the joint of its parent link.
    joints: Vec<Joint>,
    root: usize,
    dof_joints: Vec<usize>,
    link_index: HashMap<String, usize>,
    joint_index: HashMap<String, usize>,
}

fn limits_from_urdf(j: &urdf_rs::Joint, kind: JointKind) -> Result<JointLimits, ModelError> {
    let l = &j.limit;
    let bad = |reason: String| ModelError::InvalidLimits {
        joint: j.name.clone(),
        reason,
    };
    let inf_if_unset = |v: f64| if v > 0.0 { v } else { f64::INFINITY };
    let (lower, upper) = match kind {
        JointKind::Continuous => (f64::NEG_INFINITY, f64::INFINITY),
        _ => {
            if l.lower.is_nan() || l.upper.is_nan() || l.lower > l.upper {
                return Err(bad(format!("lower {} > upper {}", l.lower, l.upper)));
            }
            if l.lower == 0.0 && l.upper == 0.0 && l.velocity == 0.0 {
                return Err(bad(
                    "missing <limit> (revolute and prismatic joints need one)".into(),
                ));
            }
            (l.lower, l.upper)
        }
    };
    if l.velocity.is_nan() || l.effort.is_nan() || l.velocity < 0.0 || l.effort < 0.0 {
        return Err(bad(format!(
            "negative velocity {} or effort {}",
            l.velocity, l.effort
        )));
    }
    Ok(JointLimits {
        lower,
        upper,
        velocity: inf_if_unset(l.velocity),
        effort: inf_if_unset(l.effort),
        acceleration: if l.acceleration > 0.0 {
            l.acceleration
        } else {
            f64::INFINITY
        },
        jerk: if l.jerk > 0.0 { l.jerk } else { f64::INFINITY },
    })
}

fn geometry_from_urdf(
    link: &str,
    index: usize,
    c: &urdf_rs::Collision,
) -> Result<CollisionGeometry, ModelError> {
    let origin = try_pose_from_xyz_rpy(c.origin.xyz.0, c.origin.rpy.0).map_err(|source| {
        ModelError::InvalidOrigin {
            owner: format!("link {link:?} collision {index}"),
            source,
        }
    })?;
    let shape = match &c.geometry {
        urdf_rs::Geometry::Sphere { radius } => Shape::Sphere { radius_m: *radius },
        urdf_rs::Geometry::Box { size } => Shape::Cuboid {
            half_extents_m: Vector3::new(size[0], size[1], size[2]) * 0.5,
        },
        urdf_rs::Geometry::Cylinder { radius, length } => Shape::Cylinder {
            radius_m: *radius,
            half_length_m: length * 0.5,
        },
        urdf_rs::Geometry::Capsule { radius, length } => Shape::Capsule {
            radius_m: *radius,
            half_length_m: length * 0.5,
        },
        urdf_rs::Geometry::Mesh { filename, .. } => {
            return Ok(CollisionGeometry::Mesh {
                filename: filename.clone(),
            })
        }
    };
    shape
        .validate()
        .map_err(|source| ModelError::InvalidGeometry {
            link: link.to_string(),
            index,
            source,
        })?;
    Ok(CollisionGeometry::Primitive { origin, shape })
}

impl RobotModel {
    /// Parses and validates a URDF document.
    pub fn from_urdf_str(urdf: &str) -> Result<Self, ModelError> {
        Self::from_urdf(&urdf_rs::read_from_string(urdf)?)
    }

    /// Reads, parses and validates a URDF file.
    pub fn from_urdf_file(path: impl AsRef<Path>) -> Result<Self, ModelError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ModelError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_urdf_str(&text)
    }

    /// Builds and validates a model from a parsed `urdf-rs` robot.
    pub fn from_urdf(robot: &urdf_rs::Robot) -> Result<Self, ModelError> {
        if robot.links.is_empty() {
            return Err(ModelError::NoLinks {
                robot: robot.name.clone(),
            });
        }
        let mut link_index = HashMap::new();
        let mut links = Vec::with_capacity(robot.links.len());
        for l in &robot.links {
            if link_index.insert(l.name.clone(), links.len()).is_some() {
                return Err(ModelError::DuplicateLink(l.name.clone()));
            }
            let collision = l
                .collision
                .iter()
                .enumerate()
                .map(|(i, c)| geometry_from_urdf(&l.name, i, c))
                .collect::<Result<Vec<_>, _>>()?;
            links.push(Link {
                name: l.name.clone(),
                parent_joint: None,
                collision,
            });
        }

        // Joints in URDF order first (this fixes the DoF order), then sorted topologically.
        let mut joint_names = HashMap::new();
        let mut raw = Vec::with_capacity(robot.joints.len());
        for (ji, j) in robot.joints.iter().enumerate() {
            if joint_names.insert(j.name.clone(), ji).is_some() {
                return Err(ModelError::DuplicateJoint(j.name.clone()));
            }
            let find = |role: &'static str, name: &str| {
                link_index
                    .get(name)
                    .copied()
                    .ok_or_else(|| ModelError::UnknownLink {
                        joint: j.name.clone(),
                        role,
                        link: name.to_string(),
                    })
            };
            let parent = find("parent", &j.parent.link)?;
            let child = find("child", &j.child.link)?;
            if let Some(prev) = links[child].parent_joint {
                return Err(ModelError::MultipleParents {
                    link: links[child].name.clone(),
                    first: robot.joints[prev].name.clone(),
                    second: j.name.clone(),
                });
            }
            links[child].parent_joint = Some(ji);
            let kind = match j.joint_type {
                urdf_rs::JointType::Revolute => JointKind::Revolute,
                urdf_rs::JointType::Continuous => JointKind::Continuous,
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                urdf_rs::JointType::Fixed => JointKind::Fixed,
                ref other => {
                    return Err(ModelError::UnsupportedJoint {
                        joint: j.name.clone(),
                        kind: format!("{other:?}").to_lowercase(),
                    })
                }
            };
            let origin =
                try_pose_from_xyz_rpy(j.origin.xyz.0, j.origin.rpy.0).map_err(|source| {
                    ModelError::InvalidOrigin {
                        owner: format!("joint {:?}", j.name),
                        source,
                    }
                })?;
            let axis_v = Vector3::from(j.axis.xyz.0);
            let axis = if kind.is_movable() {
                let n = axis_v.norm();
                if !n.is_finite() || n < 1e-9 {
                    return Err(ModelError::InvalidAxis {
                        joint: j.name.clone(),
                        axis: j.axis.xyz.0,
                    });
                }
                Unit::new_normalize(axis_v)
            } else {
                Vector3::z_axis()
            };
            let limits = if kind.is_movable() {
                Some(limits_from_urdf(j, kind)?)
            } else {
                None
            };
            raw.push(Joint {
                name: j.name.clone(),
                kind,
                parent,
                child,
                origin,
                axis,
                limits,
                drive: JointDrive::None,
            });
        }

        // DoF indices for independent movable joints, in URDF order.
        let mut dof_joints_urdf = Vec::new();
        for (ji, j) in raw.iter_mut().enumerate() {
            if j.kind.is_movable() && robot.joints[ji].mimic.is_none() {
                j.drive = JointDrive::Dof(dof_joints_urdf.len());
                dof_joints_urdf.push(ji);
            }
        }
        for (ji, j) in robot.joints.iter().enumerate() {
            let Some(m) = &j.mimic else { continue };
            if !raw[ji].kind.is_movable() {
                continue;
            }
            let err = |reason| ModelError::InvalidMimic {
                joint: j.name.clone(),
                source_joint: m.joint.clone(),
                reason,
            };
            let &src = joint_names
                .get(&m.joint)
                .ok_or_else(|| err("does not exist"))?;
            let JointDrive::Dof(source_dof) = raw[src].drive else {
                return Err(err("is not an independent movable joint"));
            };
            raw[ji].drive = JointDrive::Mimic(Mimic {
                source_dof,
                multiplier: m.multiplier.unwrap_or(1.0),
                offset: m.offset.unwrap_or(0.0),
            });
        }

        let roots: Vec<usize> = (0..links.len())
            .filter(|&i| links[i].parent_joint.is_none())
            .collect();
        let root = match roots.as_slice() {
            [r] => *r,
            [] => return Err(ModelError::NoRoot),
            _ => {
                return Err(ModelError::MultipleRoots {
                    roots: roots.iter().map(|&i| links[i].name.clone()).collect(),
                })
            }
        };

        // Topological order: breadth-first from the root. A link unreachable from the root
        // would be a second root or sit on a cycle; both are caught above or here.
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); links.len()];
        for (ji, j) in raw.iter().enumerate() {
            children[j.parent].push(ji);
        }
        let mut order = Vec::with_capacity(raw.len());
        let mut frontier = vec![root];
        while let Some(l) = frontier.pop() {
            for &ji in &children[l] {
                order.push(ji);
                frontier.push(raw[ji].child);
            }
        }
        if order.len() != raw.len() {
            return Err(ModelError::NoRoot);
        }
        let mut new_index = vec![0usize; raw.len()];
        for (new, &old) in order.iter().enumerate() {
            new_index[old] = new;
        }
        let joints: Vec<Joint> = order.iter().map(|&old| raw[old].clone()).collect();
        for l in &mut links {
            l.parent_joint = l.parent_joint.map(|old| new_index[old]);
        }
        let dof_joints = dof_joints_urdf.iter().map(|&old| new_index[old]).collect();
        let joint_index = joints
            .iter()
            .enumerate()
            .map(|(i, j)| (j.name.clone(), i))
            .collect();
        Ok(Self {
            name: robot.name.clone(),
            links,
            joints,
            root,
            dof_joints,
            link_index,
            joint_index,
        })
    }

    /// The robot's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Number of independent movable joints (length of a configuration vector).
    pub fn dof(&self) -> usize {
        self.dof_joints.len()
    }

    /// Links, indexed as in [`Self::link_id`].
    pub fn links(&self) -> &[Link] {
        &self.links
    }

    /// Joints, in topological order (parents before children).
    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }

    /// The root link's index.
    pub fn root_link(&self) -> usize {
        self.root
    }

    /// Index of a link by name.
    pub fn link_id(&self, name: &str) -> Option<usize> {
        self.link_index.get(name).copied()
    }

    /// Index of a link by name, or [`KinematicsError::UnknownLink`].
    pub fn require_link(&self, name: &str) -> Result<usize, KinematicsError> {
        self.link_id(name)
            .ok_or_else(|| KinematicsError::UnknownLink(name.to_string()))
    }

    /// Index (into [`Self::joints`]) of a joint by name.
    pub fn joint_id(&self, name: &str) -> Option<usize> {
        self.joint_index.get(name).copied()
    }

    /// The joint driven by configuration entry `dof`.
    pub fn dof_joint(&self, dof: usize) -> &Joint {
        &self.joints[self.dof_joints[dof]]
    }

    /// Names of the configuration entries, in order.
    pub fn dof_names(&self) -> impl Iterator<Item = &str> {
        self.dof_joints
            .iter()
            .map(|&j| self.joints[j].name.as_str())
    }

    /// Index in the configuration vector of the independent joint `name`.
    pub fn dof_index(&self, name: &str) -> Option<usize> {
        let j = self.joint_id(name)?;
        match self.joints[j].drive {
            JointDrive::Dof(i) => Some(i),
            _ => None,
        }
    }

    /// Lower and upper position limits per configuration entry.
    pub fn position_limits(&self) -> (Vec<f64>, Vec<f64>) {
        let lim = |dof| {
            self.dof_joint(dof)
                .limits
                .expect("movable joints have limits")
        };
        (
            (0..self.dof()).map(|d| lim(d).lower).collect(),
            (0..self.dof()).map(|d| lim(d).upper).collect(),
        )
    }

    /// A configuration with every joint at the middle of its range (0 for unbounded joints).
    pub fn mid_configuration(&self) -> Vec<f64> {
        let (lo, hi) = self.position_limits();
        lo.iter()
            .zip(&hi)
            .map(|(l, h)| {
                if l.is_finite() && h.is_finite() {
                    0.5 * (l + h)
                } else {
                    0.0
                }
            })
            .collect()
    }

    /// Whether `q` is within the position limits (inclusive, with `tolerance`).
    pub fn within_limits(&self, q: &[f64], tolerance: f64) -> bool {
        q.len() == self.dof()
            && q.iter().enumerate().all(|(d, v)| {
                let l = self
                    .dof_joint(d)
                    .limits
                    .expect("movable joints have limits");
                *v >= l.lower - tolerance && *v <= l.upper + tolerance
            })
    }

    /// Checks a configuration's length and finiteness.
    pub fn check_config(&self, q: &[f64]) -> Result<(), KinematicsError> {
        if q.len() != self.dof() {
            return Err(KinematicsError::ConfigLength {
                expected: self.dof(),
                got: q.len(),
            });
        }
        if let Some((index, &value)) = q.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(KinematicsError::NonFinite { index, value });
        }
        Ok(())
    }

    /// Forward kinematics: writes every link's pose in the root link's frame into `out`
    /// (indexed by link id; `out.len()` must equal the number of links). Allocates nothing.
    pub fn link_poses_into(&self, q: &[f64], out: &mut [Pose]) -> Result<(), KinematicsError> {
        self.check_config(q)?;
        if out.len() != self.links.len() {
            return Err(KinematicsError::BufferLength {
                expected: self.links.len(),
                got: out.len(),
            });
        }
        out[self.root] = Isometry3::identity();
        for j in &self.joints {
            out[j.child] = out[j.parent] * j.transform(j.value(q));
        }
        Ok(())
    }

    /// Forward kinematics for every link (allocating convenience over [`Self::link_poses_into`]).
    pub fn link_poses(&self, q: &[f64]) -> Result<Vec<Pose>, KinematicsError> {
        let mut out = vec![Isometry3::identity(); self.links.len()];
        self.link_poses_into(q, &mut out)?;
        Ok(out)
    }

    /// The pose of one link in the root frame.
    pub fn link_pose(&self, q: &[f64], link: &str) -> Result<Pose, KinematicsError> {
        let id = self.require_link(link)?;
        Ok(self.link_poses(q)?[id])
    }

    /// Whether link `ancestor` is on the path from the root to `link` (a link is its own
    /// ancestor).
    pub fn is_ancestor(&self, ancestor: usize, mut link: usize) -> bool {
        loop {
            if link == ancestor {
                return true;
            }
            match self.links[link].parent_joint {
                Some(j) => link = self.joints[j].parent,
                None => return false,
            }
        }
    }

    /// The parent link of `link`, if any.
    pub fn parent_link(&self, link: usize) -> Option<usize> {
        self.links[link].parent_joint.map(|j| self.joints[j].parent)
    }
}
