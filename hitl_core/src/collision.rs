//! Collision checking for motion planning: the robot as spheres per link (from its URDF
//! collision elements, positioned by forward kinematics), an environment of fixtures and
//! movable objects made of boxes, cylinders, capsules and spheres, and an object held by the
//! robot. Boolean and signed-distance queries, broad phase first, no allocation per query.
//!
//! # Why not parry3d here
//! The planner's inner loop asks "is this configuration free?" millions of times. The robot is
//! spheres and the obstacles are a few dozen primitives, so each narrow-phase test is a
//! closed-form signed distance (a handful of flops), as in VAMP and cuRobo. parry3d 0.31 keeps
//! its math in glam (via glamx) while this crate uses nalgebra 0.35, so every query would
//! convert types, and its generic shape dispatch costs more than these tests. Implementing the
//! four primitives directly keeps the hot path in one representation, exact (signed distances
//! are exact, not GJK iterations) and cheap to build on two cores. Objects are compounds of the
//! same primitives, which map one to one onto parry / rapier shapes where physics needs them.
//!
//! # Semantics
//! A pair *collides* when its signed distance is below `margin_m` (with `margin_m = 0`,
//! touching is not a collision). Robot link pairs are checked unless the
//! [`AllowedCollisionMatrix`] allows them. An attached (held) object moves with its link; it is
//! covered by spheres when attached (conservatively: the cover contains the object and reaches
//! at most the requested overshoot beyond it), is checked against the environment and against
//! the robot links it is not allowed to touch, and is not checked against itself in the
//! environment.

use nalgebra::{Isometry3, Matrix3, Point3, Vector3};

use crate::geometry::{Aabb, Shape, ShapeError, Sphere};
use crate::model::{CollisionGeometry, KinematicsError, RobotModel};
use crate::se3::Pose;
use crate::srdf::{Srdf, SrdfError};

/// Errors building a collision model or world.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CollisionError {
    /// A link has a mesh collision element and the options say to reject meshes.
    #[error("link {link:?} has mesh collision geometry {filename:?}; use spheres/capsules/boxes/cylinders or MeshPolicy::Skip")]
    MeshGeometry {
        /// Link name.
        link: String,
        /// Mesh file.
        filename: String,
    },
    /// A shape could not be covered with spheres, or has invalid dimensions.
    #[error("{owner}: {source}")]
    Shape {
        /// The link or object.
        owner: String,
        /// The underlying error.
        source: ShapeError,
    },
    /// An unknown link name.
    #[error("unknown link {0:?}")]
    UnknownLink(String),
    /// An SRDF problem.
    #[error(transparent)]
    Srdf(#[from] SrdfError),
    /// An object id that is not (or no longer) in the world.
    #[error("no object with id {0:?}")]
    UnknownObject(ObjectId),
    /// An object with the same name exists.
    #[error("an object named {0:?} already exists")]
    DuplicateObject(String),
    /// An object without parts.
    #[error("object {0:?} has no parts")]
    EmptyObject(String),
    /// Changing the pose of a fixture, or attaching one.
    #[error("object {0:?} is a fixture and cannot move")]
    FixtureMoved(String),
    /// Attaching while another object is attached, or detaching with none.
    #[error("{0}")]
    Attachment(&'static str),
    /// A non-finite pose.
    #[error("non-finite pose for {0}")]
    NonFinitePose(String),
}

/// What to do with mesh collision elements (which this crate cannot test).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MeshPolicy {
    /// Reject the model with [`CollisionError::MeshGeometry`].
    #[default]
    Error,
    /// Ignore mesh elements (the link is then less protected than its URDF says).
    Skip,
}

/// How robot collision geometry becomes spheres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SphereModelOptions {
    /// Largest distance a sphere cover may reach beyond a capsule, box or cylinder, metres.
    pub max_overshoot_m: f64,
    /// Most spheres per collision element.
    pub max_spheres_per_element: usize,
    /// Mesh handling.
    pub meshes: MeshPolicy,
}

impl Default for SphereModelOptions {
    fn default() -> Self {
        Self {
            max_overshoot_m: 0.005,
            max_spheres_per_element: 256,
            meshes: MeshPolicy::Error,
        }
    }
}

/// Which pairs of robot links are not checked for self-collision.
#[derive(Debug, Clone, PartialEq)]
pub struct AllowedCollisionMatrix {
    n: usize,
    allowed: Vec<bool>,
}

impl AllowedCollisionMatrix {
    /// Nothing allowed (every pair of distinct links is checked).
    pub fn none(model: &RobotModel) -> Self {
        let n = model.links().len();
        let mut allowed = vec![false; n * n];
        for i in 0..n {
            allowed[i * n + i] = true;
        }
        Self { n, allowed }
    }

    /// Allows each link with its nearest ancestor that has collision geometry (its parent, or
    /// further up through links without geometry), as MoveIt's "Adjacent" rule does.
    pub fn with_adjacent(model: &RobotModel) -> Self {
        let mut acm = Self::none(model);
        let has_geom = |l: usize| !model.links()[l].collision.is_empty();
        for l in 0..model.links().len() {
            let mut p = model.parent_link(l);
            while let Some(pl) = p {
                acm.allow(l, pl);
                if has_geom(pl) {
                    break;
                }
                p = model.parent_link(pl);
            }
        }
        acm
    }

    /// Adjacent pairs plus the SRDF's `disable_collisions` pairs.
    pub fn from_srdf(model: &RobotModel, srdf: &Srdf) -> Result<Self, CollisionError> {
        let mut acm = Self::with_adjacent(model);
        for d in &srdf.disabled_collisions {
            let a = model
                .link_id(&d.link1)
                .ok_or_else(|| CollisionError::UnknownLink(d.link1.clone()))?;
            let b = model
                .link_id(&d.link2)
                .ok_or_else(|| CollisionError::UnknownLink(d.link2.clone()))?;
            acm.allow(a, b);
        }
        Ok(acm)
    }

    /// Allows a pair (link ids).
    pub fn allow(&mut self, a: usize, b: usize) {
        self.allowed[a * self.n + b] = true;
        self.allowed[b * self.n + a] = true;
    }

    /// Forbids a pair again.
    pub fn forbid(&mut self, a: usize, b: usize) {
        if a != b {
            self.allowed[a * self.n + b] = false;
            self.allowed[b * self.n + a] = false;
        }
    }

    /// Whether a pair is allowed (not checked).
    pub fn is_allowed(&self, a: usize, b: usize) -> bool {
        self.allowed[a * self.n + b]
    }
}

/// The robot's collision model: spheres per link in link frames, with one bounding sphere per
/// link and the list of link pairs to self-check.
#[derive(Debug, Clone)]
pub struct RobotCollisionModel {
    model: RobotModel,
    spheres: Vec<Sphere>,
    ranges: Vec<(usize, usize)>,
    bounds: Vec<Option<Sphere>>,
    geom_links: Vec<usize>,
    self_pairs: Vec<(usize, usize)>,
    acm: AllowedCollisionMatrix,
    max_overshoot_m: f64,
}

/// Slack added to bounding-sphere radii, metres: the farthest sphere touches its bound from
/// inside, so after a transform rounding could put it a few ulps outside and a pruning test
/// against the bound could wrongly skip it. The slack only makes pruning more conservative.
const BOUND_SLACK_M: f64 = 1e-9;

fn bounding_sphere(spheres: &[Sphere]) -> Option<Sphere> {
    if spheres.is_empty() {
        return None;
    }
    let bb = spheres
        .iter()
        .fold(Aabb::empty(), |b, s| b.merged(&s.aabb()));
    let c = nalgebra::center(&bb.min, &bb.max);
    let r = spheres
        .iter()
        .map(|s| (s.center - c).norm() + s.radius_m)
        .fold(0.0, f64::max);
    Some(Sphere::new(c, r + BOUND_SLACK_M))
}

impl RobotCollisionModel {
    /// Builds the sphere model of `model`'s collision elements.
    pub fn new(
        model: RobotModel,
        acm: AllowedCollisionMatrix,
        options: &SphereModelOptions,
    ) -> Result<Self, CollisionError> {
        let mut spheres = Vec::new();
        let mut ranges = Vec::with_capacity(model.links().len());
        let mut bounds = Vec::with_capacity(model.links().len());
        let mut geom_links = Vec::new();
        let mut max_over = 0.0f64;
        for (li, link) in model.links().iter().enumerate() {
            let start = spheres.len();
            for (ci, g) in link.collision.iter().enumerate() {
                match g {
                    CollisionGeometry::Primitive { origin, shape } => {
                        let over = shape
                            .cover_with_spheres(
                                origin,
                                options.max_overshoot_m,
                                options.max_spheres_per_element,
                                &mut spheres,
                            )
                            .map_err(|source| CollisionError::Shape {
                                owner: format!("link {:?} collision {ci}", link.name),
                                source,
                            })?;
                        max_over = max_over.max(over);
                    }
                    CollisionGeometry::Mesh { filename } => match options.meshes {
                        MeshPolicy::Error => {
                            return Err(CollisionError::MeshGeometry {
                                link: link.name.clone(),
                                filename: filename.clone(),
                            })
                        }
                        MeshPolicy::Skip => {}
                    },
                }
            }
            ranges.push((start, spheres.len()));
            let b = bounding_sphere(&spheres[start..]);
            if b.is_some() {
                geom_links.push(li);
            }
            bounds.push(b);
        }
        let mut self_pairs = Vec::new();
        for (i, &a) in geom_links.iter().enumerate() {
            for &b in &geom_links[i + 1..] {
                if !acm.is_allowed(a, b) {
                    self_pairs.push((a, b));
                }
            }
        }
        Ok(Self {
            model,
            spheres,
            ranges,
            bounds,
            geom_links,
            self_pairs,
            acm,
            max_overshoot_m: max_over,
        })
    }

    /// Builds the model with the SRDF's allowed pairs.
    pub fn from_srdf(
        model: RobotModel,
        srdf: &Srdf,
        options: &SphereModelOptions,
    ) -> Result<Self, CollisionError> {
        srdf.validate(&model)?;
        let acm = AllowedCollisionMatrix::from_srdf(&model, srdf)?;
        Self::new(model, acm, options)
    }

    /// The kinematic model.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    /// Spheres of link `link` in its own frame.
    pub fn link_spheres(&self, link: usize) -> &[Sphere] {
        let (a, b) = self.ranges[link];
        &self.spheres[a..b]
    }

    /// Total number of robot spheres.
    pub fn sphere_count(&self) -> usize {
        self.spheres.len()
    }

    /// The link pairs checked for self-collision.
    pub fn self_collision_pairs(&self) -> &[(usize, usize)] {
        &self.self_pairs
    }

    /// The allowed-collision matrix.
    pub fn allowed_collisions(&self) -> &AllowedCollisionMatrix {
        &self.acm
    }

    /// The largest overshoot of the sphere covers of non-sphere elements, metres.
    pub fn max_overshoot_m(&self) -> f64 {
        self.max_overshoot_m
    }
}

/// Identifies an object in a [`CollisionWorld`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ObjectId(pub usize);

/// Whether an object may move.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObjectKind {
    /// Static scene geometry (table, pegs, machine).
    Fixture,
    /// An object that can be moved, grasped and attached.
    Movable,
}

/// One side of a colliding or closest pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Body {
    /// A robot link (link id).
    Link(usize),
    /// An environment object.
    Object(ObjectId),
    /// The held object.
    Held(ObjectId),
}

/// The result of a distance query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DistanceResult {
    /// Smallest signed distance over all checked pairs, metres (negative: penetration depth;
    /// infinite when nothing is checked).
    pub distance_m: f64,
    /// The pair that attains it (`None` when nothing is checked).
    pub pair: Option<(Body, Body)>,
}

#[derive(Debug, Clone)]
struct Object {
    name: String,
    kind: ObjectKind,
    pose: Pose,
    parts: Vec<(Pose, Shape)>,
    /// Robot links allowed to touch it (indexed by link id).
    allowed_links: Vec<bool>,
    held: bool,
}

#[derive(Debug, Clone, Copy)]
struct WorldPart {
    object: usize,
    /// The world-to-part transform as a matrix (the hot path applies it to many points).
    world_to_part: Affine,
    shape: Shape,
    aabb: Aabb,
}

#[derive(Debug, Clone)]
struct Held {
    object: usize,
    link: usize,
    spheres: Vec<Sphere>,
    bound: Sphere,
    touch: Vec<bool>,
    overshoot_m: f64,
}

/// Per-thread buffers for queries: link poses and world-frame spheres.
#[derive(Debug, Clone)]
pub struct CollisionScratch {
    link_poses: Vec<Pose>,
    spheres: Vec<Sphere>,
    bounds: Vec<Sphere>,
    held: Vec<Sphere>,
    held_bound: Sphere,
}

impl CollisionScratch {
    /// Link poses computed by the last query (indexed by link id).
    pub fn link_poses(&self) -> &[Pose] {
        &self.link_poses
    }

    /// World-frame robot spheres of the last query (all links concatenated).
    pub fn robot_spheres(&self) -> &[Sphere] {
        &self.spheres
    }

    /// World-frame held-object spheres of the last query.
    pub fn held_spheres(&self) -> &[Sphere] {
        &self.held
    }
}

/// The robot in a world of fixtures, movable objects and at most one held object.
#[derive(Debug, Clone)]
pub struct CollisionWorld {
    robot: std::sync::Arc<RobotCollisionModel>,
    objects: Vec<Option<Object>>,
    parts: Vec<WorldPart>,
    held: Option<Held>,
}

/// A rigid transform as a rotation matrix and a translation: applying it to a point costs 9
/// multiplications and 9 additions, against about twice that for the unit quaternion of an
/// [`Isometry3`]. Built once per link pose (or world part) and applied to many points.
#[derive(Debug, Clone, Copy)]
struct Affine {
    r: Matrix3<f64>,
    t: Vector3<f64>,
}

impl Affine {
    #[inline]
    fn from_pose(p: &Pose) -> Self {
        Self {
            r: p.rotation.to_rotation_matrix().into_inner(),
            t: p.translation.vector,
        }
    }

    #[inline]
    fn apply(&self, x: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.r * x.coords + self.t)
    }

    #[inline]
    fn sphere(&self, s: &Sphere) -> Sphere {
        Sphere::new(self.apply(&s.center), s.radius_m)
    }
}

/// Whether two spheres are closer than `margin_m` (signed surface distance below it), without
/// a square root: `|ca − cb| − ra − rb < m` ⇔ `|ca − cb|² < (ra + rb + m)²` when
/// `ra + rb + m > 0`, and never otherwise.
#[inline]
fn spheres_within(a: &Sphere, b: &Sphere, margin_m: f64) -> bool {
    let reach = a.radius_m + b.radius_m + margin_m;
    reach > 0.0 && (a.center - b.center).norm_squared() < reach * reach
}

/// Whether an AABB gap proves a pair cannot beat `best`: the gap bounds the distance from
/// below only when it is positive (overlapping boxes say nothing about penetration depth).
#[inline]
fn aabb_prunes(gap: f64, best: f64) -> bool {
    gap > 0.0 && gap >= best
}

#[inline]
fn aabb_gap(a: &Aabb, b: &Aabb) -> f64 {
    let d = (a.min - b.max).sup(&(b.min - a.max)).sup(&Vector3::zeros());
    d.norm()
}

fn finite_pose(p: &Pose) -> bool {
    p.translation.vector.iter().all(|v| v.is_finite())
        && p.rotation.coords.iter().all(|v| v.is_finite())
}

impl CollisionWorld {
    /// An empty world around `robot`.
    pub fn new(robot: std::sync::Arc<RobotCollisionModel>) -> Self {
        Self {
            robot,
            objects: Vec::new(),
            parts: Vec::new(),
            held: None,
        }
    }

    /// The robot model.
    pub fn robot(&self) -> &RobotCollisionModel {
        &self.robot
    }

    /// Buffers for queries on this world.
    pub fn scratch(&self) -> CollisionScratch {
        let n = self.robot.model.links().len();
        CollisionScratch {
            link_poses: vec![Isometry3::identity(); n],
            spheres: self.robot.spheres.clone(),
            bounds: vec![Sphere::new(Point3::origin(), -1.0); n],
            held: Vec::new(),
            held_bound: Sphere::new(Point3::origin(), -1.0),
        }
    }

    /// Adds an object made of `parts` (each a shape at a pose in the object frame) at `pose`.
    pub fn add_object(
        &mut self,
        name: &str,
        kind: ObjectKind,
        pose: Pose,
        parts: Vec<(Pose, Shape)>,
    ) -> Result<ObjectId, CollisionError> {
        if self.objects.iter().flatten().any(|o| o.name == name) {
            return Err(CollisionError::DuplicateObject(name.to_string()));
        }
        if parts.is_empty() {
            return Err(CollisionError::EmptyObject(name.to_string()));
        }
        if !finite_pose(&pose) || parts.iter().any(|(p, _)| !finite_pose(p)) {
            return Err(CollisionError::NonFinitePose(format!("object {name:?}")));
        }
        for (i, (_, s)) in parts.iter().enumerate() {
            s.validate().map_err(|source| CollisionError::Shape {
                owner: format!("object {name:?} part {i}"),
                source,
            })?;
        }
        let n = self.robot.model.links().len();
        self.objects.push(Some(Object {
            name: name.to_string(),
            kind,
            pose,
            parts,
            allowed_links: vec![false; n],
            held: false,
        }));
        self.rebuild_parts();
        Ok(ObjectId(self.objects.len() - 1))
    }

    /// Removes an object (its id is not reused). A held object must be detached first.
    pub fn remove_object(&mut self, id: ObjectId) -> Result<(), CollisionError> {
        let o = self.object(id)?;
        if o.held {
            return Err(CollisionError::Attachment(
                "cannot remove the held object; detach it first",
            ));
        }
        self.objects[id.0] = None;
        self.rebuild_parts();
        Ok(())
    }

    /// The id of the object named `name`.
    pub fn object_id(&self, name: &str) -> Option<ObjectId> {
        self.objects
            .iter()
            .position(|o| o.as_ref().is_some_and(|o| o.name == name))
            .map(ObjectId)
    }

    /// The object's current pose (for a held object, its pose when it was attached).
    pub fn object_pose(&self, id: ObjectId) -> Result<Pose, CollisionError> {
        Ok(self.object(id)?.pose)
    }

    /// The object's name.
    pub fn object_name(&self, id: ObjectId) -> Result<&str, CollisionError> {
        Ok(&self.object(id)?.name)
    }

    fn object(&self, id: ObjectId) -> Result<&Object, CollisionError> {
        self.objects
            .get(id.0)
            .and_then(Option::as_ref)
            .ok_or(CollisionError::UnknownObject(id))
    }

    /// Moves a movable object (not a fixture, not the held object).
    pub fn set_object_pose(&mut self, id: ObjectId, pose: Pose) -> Result<(), CollisionError> {
        let o = self
            .objects
            .get_mut(id.0)
            .and_then(Option::as_mut)
            .ok_or(CollisionError::UnknownObject(id))?;
        if o.kind == ObjectKind::Fixture {
            return Err(CollisionError::FixtureMoved(o.name.clone()));
        }
        if o.held {
            return Err(CollisionError::Attachment(
                "the held object moves with its link; detach it to place it",
            ));
        }
        if !finite_pose(&pose) {
            return Err(CollisionError::NonFinitePose(format!(
                "object {:?}",
                o.name
            )));
        }
        o.pose = pose;
        // Parts of one object are contiguous in `self.parts`, in the object's order.
        let o = &*o;
        for (p, (local, _)) in self
            .parts
            .iter_mut()
            .filter(|p| p.object == id.0)
            .zip(&o.parts)
        {
            let world = pose * local;
            p.world_to_part = Affine::from_pose(&world.inverse());
            p.aabb = p.shape.aabb(&world);
        }
        Ok(())
    }

    /// Allows (or forbids again) contact between robot link `link` and an object, e.g. the
    /// fingers and the object they are about to grasp.
    pub fn set_allowed_contact(
        &mut self,
        id: ObjectId,
        link: &str,
        allowed: bool,
    ) -> Result<(), CollisionError> {
        let l = self
            .robot
            .model
            .link_id(link)
            .ok_or_else(|| CollisionError::UnknownLink(link.to_string()))?;
        let o = self
            .objects
            .get_mut(id.0)
            .and_then(Option::as_mut)
            .ok_or(CollisionError::UnknownObject(id))?;
        o.allowed_links[l] = allowed;
        Ok(())
    }

    /// Attaches a movable object to `link` with `link_to_object` (the object's pose in the link
    /// frame, i.e. the grasp). `touch_links` (plus `link` itself) may touch it. The object is
    /// covered by spheres within `max_overshoot_m` (at most `max_spheres`).
    pub fn attach(
        &mut self,
        id: ObjectId,
        link: &str,
        link_to_object: Pose,
        touch_links: &[&str],
        max_overshoot_m: f64,
        max_spheres: usize,
    ) -> Result<(), CollisionError> {
        if self.held.is_some() {
            return Err(CollisionError::Attachment(
                "an object is already attached; detach it first",
            ));
        }
        if !finite_pose(&link_to_object) {
            return Err(CollisionError::NonFinitePose("grasp".into()));
        }
        let model = &self.robot.model;
        let l = model
            .link_id(link)
            .ok_or_else(|| CollisionError::UnknownLink(link.to_string()))?;
        let mut touch = vec![false; model.links().len()];
        touch[l] = true;
        for t in touch_links {
            touch[model
                .link_id(t)
                .ok_or_else(|| CollisionError::UnknownLink(t.to_string()))?] = true;
        }
        let o = self.object(id)?;
        if o.kind == ObjectKind::Fixture {
            return Err(CollisionError::FixtureMoved(o.name.clone()));
        }
        let mut spheres = Vec::new();
        let mut overshoot_m = 0.0f64;
        for (i, (part_pose, shape)) in o.parts.iter().enumerate() {
            let over = shape
                .cover_with_spheres(
                    &(link_to_object * part_pose),
                    max_overshoot_m,
                    max_spheres,
                    &mut spheres,
                )
                .map_err(|source| CollisionError::Shape {
                    owner: format!("object {:?} part {i}", o.name),
                    source,
                })?;
            overshoot_m = overshoot_m.max(over);
        }
        if spheres.len() > max_spheres {
            return Err(CollisionError::Shape {
                owner: format!("object {:?}", o.name),
                source: ShapeError::TooManySpheres {
                    shape: "compound",
                    max_overshoot_m,
                    needed: spheres.len(),
                    limit: max_spheres,
                },
            });
        }
        let bound = bounding_sphere(&spheres).expect("objects have parts");
        self.objects[id.0].as_mut().expect("checked above").held = true;
        self.held = Some(Held {
            object: id.0,
            link: l,
            spheres,
            bound,
            touch,
            overshoot_m,
        });
        self.rebuild_parts();
        Ok(())
    }

    /// Detaches the held object, leaving it at `object_pose` (usually the link pose at release
    /// times the grasp). Returns its id.
    pub fn detach(&mut self, object_pose: Pose) -> Result<ObjectId, CollisionError> {
        if !finite_pose(&object_pose) {
            return Err(CollisionError::NonFinitePose("detached object".into()));
        }
        let h = self
            .held
            .take()
            .ok_or(CollisionError::Attachment("no object is attached"))?;
        let o = self.objects[h.object].as_mut().expect("held objects exist");
        o.held = false;
        o.pose = object_pose;
        self.rebuild_parts();
        Ok(ObjectId(h.object))
    }

    /// The held object and the overshoot bound of its sphere cover, if any.
    pub fn held(&self) -> Option<(ObjectId, f64)> {
        self.held
            .as_ref()
            .map(|h| (ObjectId(h.object), h.overshoot_m))
    }

    fn rebuild_parts(&mut self) {
        self.parts.clear();
        for (i, o) in self.objects.iter().enumerate() {
            let Some(o) = o else { continue };
            if o.held {
                continue;
            }
            for (p, s) in &o.parts {
                let world = o.pose * p;
                self.parts.push(WorldPart {
                    object: i,
                    world_to_part: Affine::from_pose(&world.inverse()),
                    shape: *s,
                    aabb: s.aabb(&world),
                });
            }
        }
    }

    /// Resizes `scratch` for this world if it was made for another robot model.
    fn fit_scratch(&self, scratch: &mut CollisionScratch) {
        let r = &*self.robot;
        if scratch.link_poses.len() != r.model.links().len()
            || scratch.spheres.len() != r.spheres.len()
        {
            *scratch = self.scratch();
        }
    }

    /// World spheres of link `l` from its pose in `scratch` (the link's bound included).
    #[inline]
    fn transform_link(&self, l: usize, scratch: &mut CollisionScratch) {
        let r = &*self.robot;
        let pose = Affine::from_pose(&scratch.link_poses[l]);
        let (a, b) = r.ranges[l];
        for (w, local) in scratch.spheres[a..b].iter_mut().zip(&r.spheres[a..b]) {
            *w = pose.sphere(local);
        }
        if let Some(bnd) = &r.bounds[l] {
            scratch.bounds[l] = pose.sphere(bnd);
        }
    }

    /// World spheres of the held object (if any) from the link poses in `scratch`.
    fn transform_held(&self, scratch: &mut CollisionScratch) {
        scratch.held.clear();
        if let Some(h) = &self.held {
            let pose = Affine::from_pose(&scratch.link_poses[h.link]);
            // `extend` reuses the buffer's capacity after the first query.
            scratch
                .held
                .extend(h.spheres.iter().map(|s| pose.sphere(s)));
            scratch.held_bound = pose.sphere(&h.bound);
        }
    }

    /// Computes link poses and world spheres for robot configuration `q` into `scratch`.
    pub fn update(&self, q: &[f64], scratch: &mut CollisionScratch) -> Result<(), KinematicsError> {
        self.fit_scratch(scratch);
        self.robot
            .model
            .link_poses_into(q, &mut scratch.link_poses)?;
        for &l in &self.robot.geom_links {
            self.transform_link(l, scratch);
        }
        self.transform_held(scratch);
        Ok(())
    }

    /// Whether configuration `q` collides (signed distance below `margin_m` for some checked
    /// pair). Stops at the first colliding pair.
    pub fn in_collision(
        &self,
        q: &[f64],
        margin_m: f64,
        scratch: &mut CollisionScratch,
    ) -> Result<bool, KinematicsError> {
        Ok(self.first_collision(q, margin_m, scratch)?.is_some())
    }

    /// The first colliding pair found for configuration `q`, if any: the same pair as
    /// [`Self::update`] followed by [`Self::first_collision_updated`] returns.
    ///
    /// It computes every link pose, but world spheres only as far as it needs them: each
    /// link's spheres just before that link is checked against the environment, the held
    /// object's after all links are. So after a query that finds a collision,
    /// [`CollisionScratch::robot_spheres`] and [`CollisionScratch::held_spheres`] may hold
    /// stale entries; call [`Self::update`] to get all of them.
    pub fn first_collision(
        &self,
        q: &[f64],
        margin_m: f64,
        scratch: &mut CollisionScratch,
    ) -> Result<Option<(Body, Body)>, KinematicsError> {
        self.fit_scratch(scratch);
        self.robot
            .model
            .link_poses_into(q, &mut scratch.link_poses)?;
        let aabb_margin = margin_m.max(0.0);
        for &l in &self.robot.geom_links {
            self.transform_link(l, scratch);
            if let Some(hit) = self.link_vs_environment(l, margin_m, aabb_margin, scratch) {
                return Ok(Some(hit));
            }
        }
        if let Some(hit) = self.self_collision(margin_m, scratch) {
            return Ok(Some(hit));
        }
        self.transform_held(scratch);
        Ok(self.held_collision(margin_m, aabb_margin, scratch))
    }

    /// [`Self::first_collision`] on the state already computed by [`Self::update`].
    pub fn first_collision_updated(
        &self,
        margin_m: f64,
        s: &CollisionScratch,
    ) -> Option<(Body, Body)> {
        // Boxes overlapping by less than a penetration allowance may still hold pairs that
        // penetrate more (depth is not axis-aligned), so AABBs are never shrunk.
        let aabb_margin = margin_m.max(0.0);
        for &l in &self.robot.geom_links {
            if let Some(hit) = self.link_vs_environment(l, margin_m, aabb_margin, s) {
                return Some(hit);
            }
        }
        self.self_collision(margin_m, s)
            .or_else(|| self.held_collision(margin_m, aabb_margin, s))
    }

    /// Robot link `l` (its world spheres in `s`) against the environment.
    #[inline]
    fn link_vs_environment(
        &self,
        l: usize,
        margin_m: f64,
        aabb_margin: f64,
        s: &CollisionScratch,
    ) -> Option<(Body, Body)> {
        let r = &*self.robot;
        let b = &s.bounds[l];
        let bb = b.aabb();
        let (lo, hi) = r.ranges[l];
        for p in &self.parts {
            if !bb.intersects(&p.aabb, aabb_margin) || self.link_allowed(p.object, l) {
                continue;
            }
            if p.shape.signed_distance(&p.world_to_part.apply(&b.center)) - b.radius_m >= margin_m {
                continue;
            }
            for sp in &s.spheres[lo..hi] {
                if p.shape.signed_distance(&p.world_to_part.apply(&sp.center)) - sp.radius_m
                    < margin_m
                {
                    return Some((Body::Link(l), Body::Object(ObjectId(p.object))));
                }
            }
        }
        None
    }

    /// The checked self-collision pairs, each pruned by the link bounds, then each sphere of
    /// the first link by the bound of the second.
    fn self_collision(&self, margin_m: f64, s: &CollisionScratch) -> Option<(Body, Body)> {
        let r = &*self.robot;
        for &(a, b) in &r.self_pairs {
            let bound_b = &s.bounds[b];
            if !spheres_within(&s.bounds[a], bound_b, margin_m) {
                continue;
            }
            let (a0, a1) = r.ranges[a];
            let (b0, b1) = r.ranges[b];
            for sa in &s.spheres[a0..a1] {
                if !spheres_within(sa, bound_b, margin_m) {
                    continue;
                }
                for sb in &s.spheres[b0..b1] {
                    if spheres_within(sa, sb, margin_m) {
                        return Some((Body::Link(a), Body::Link(b)));
                    }
                }
            }
        }
        None
    }

    /// The held object (its world spheres in `s`) against the environment and the robot.
    fn held_collision(
        &self,
        margin_m: f64,
        aabb_margin: f64,
        s: &CollisionScratch,
    ) -> Option<(Body, Body)> {
        let r = &*self.robot;
        let h = self.held.as_ref()?;
        let hb = &s.held_bound;
        let hbb = hb.aabb();
        let held = Body::Held(ObjectId(h.object));
        for p in &self.parts {
            if !hbb.intersects(&p.aabb, aabb_margin)
                || p.shape.signed_distance(&p.world_to_part.apply(&hb.center)) - hb.radius_m
                    >= margin_m
            {
                continue;
            }
            for sp in &s.held {
                if p.shape.signed_distance(&p.world_to_part.apply(&sp.center)) - sp.radius_m
                    < margin_m
                {
                    return Some((held, Body::Object(ObjectId(p.object))));
                }
            }
        }
        for &l in &r.geom_links {
            if h.touch[l] || !spheres_within(&s.bounds[l], hb, margin_m) {
                continue;
            }
            let (lo, hi) = r.ranges[l];
            for sl in &s.spheres[lo..hi] {
                if !spheres_within(sl, hb, margin_m) {
                    continue;
                }
                for sh in &s.held {
                    if spheres_within(sl, sh, margin_m) {
                        return Some((Body::Link(l), held));
                    }
                }
            }
        }
        None
    }
    #[inline]
    fn link_allowed(&self, object: usize, link: usize) -> bool {
        self.objects[object]
            .as_ref()
            .is_some_and(|o| o.allowed_links[link])
    }

    /// The smallest signed distance over every checked pair at configuration `q`.
    pub fn distance(
        &self,
        q: &[f64],
        scratch: &mut CollisionScratch,
    ) -> Result<DistanceResult, KinematicsError> {
        self.update(q, scratch)?;
        Ok(self.distance_updated(scratch))
    }

    /// [`Self::distance`] on the state already computed by [`Self::update`].
    pub fn distance_updated(&self, s: &CollisionScratch) -> DistanceResult {
        let r = &*self.robot;
        let mut best = DistanceResult {
            distance_m: f64::INFINITY,
            pair: None,
        };
        // Lower bounds prune: the AABB gap, then the bounding sphere's signed distance (valid
        // because signed distance is 1-Lipschitz and every sphere lies inside the bound).
        for &l in &r.geom_links {
            let b = &s.bounds[l];
            let bb = b.aabb();
            let (lo, hi) = r.ranges[l];
            for p in &self.parts {
                if self.link_allowed(p.object, l)
                    || aabb_prunes(aabb_gap(&bb, &p.aabb), best.distance_m)
                {
                    continue;
                }
                if p.shape.signed_distance(&(p.world_to_part.apply(&b.center))) - b.radius_m
                    >= best.distance_m
                {
                    continue;
                }
                for sp in &s.spheres[lo..hi] {
                    let d = p
                        .shape
                        .signed_distance(&(p.world_to_part.apply(&sp.center)))
                        - sp.radius_m;
                    consider(
                        &mut best,
                        d,
                        Body::Link(l),
                        Body::Object(ObjectId(p.object)),
                    );
                }
            }
        }
        for &(a, b) in &r.self_pairs {
            if s.bounds[a].distance_to_sphere(&s.bounds[b]) >= best.distance_m {
                continue;
            }
            let (a0, a1) = r.ranges[a];
            let (b0, b1) = r.ranges[b];
            for sa in &s.spheres[a0..a1] {
                if sa.distance_to_sphere(&s.bounds[b]) >= best.distance_m {
                    continue;
                }
                for sb in &s.spheres[b0..b1] {
                    consider(
                        &mut best,
                        sa.distance_to_sphere(sb),
                        Body::Link(a),
                        Body::Link(b),
                    );
                }
            }
        }
        if let Some(h) = &self.held {
            let hb = &s.held_bound;
            let hbb = hb.aabb();
            let held = Body::Held(ObjectId(h.object));
            for p in &self.parts {
                if aabb_prunes(aabb_gap(&hbb, &p.aabb), best.distance_m)
                    || p.shape
                        .signed_distance(&(p.world_to_part.apply(&hb.center)))
                        - hb.radius_m
                        >= best.distance_m
                {
                    continue;
                }
                for sp in &s.held {
                    let d = p
                        .shape
                        .signed_distance(&(p.world_to_part.apply(&sp.center)))
                        - sp.radius_m;
                    consider(&mut best, d, held, Body::Object(ObjectId(p.object)));
                }
            }
            for &l in &r.geom_links {
                if h.touch[l] || s.bounds[l].distance_to_sphere(hb) >= best.distance_m {
                    continue;
                }
                let (lo, hi) = r.ranges[l];
                for sl in &s.spheres[lo..hi] {
                    if sl.distance_to_sphere(hb) >= best.distance_m {
                        continue;
                    }
                    for sh in &s.held {
                        consider(&mut best, sl.distance_to_sphere(sh), Body::Link(l), held);
                    }
                }
            }
        }
        best
    }
}

#[inline]
fn consider(best: &mut DistanceResult, d: f64, a: Body, b: Body) {
    if d < best.distance_m {
        *best = DistanceResult {
            distance_m: d,
            pair: Some((a, b)),
        };
    }
}
