//! The physics world: the table, a task's fixtures and objects, and the Panda, in rapier3d.
//!
//! # Model
//! - **World frame**: z up, as in the task files; the robot base sits at the task's
//!   `robot_base` pose. Gravity is 9.81 m/s² along −z.
//! - **Table and fixtures** are fixed bodies whose colliders are the task's primitives.
//! - **Movable objects** are dynamic bodies, one collider per primitive of the object's
//!   compound shape, with uniform density [`PhysicsParams::density_kg_per_m3`] (1000 kg/m³,
//!   MuJoCo's default, which robosuite's objects use unless they say otherwise), friction
//!   [`PhysicsParams::friction`] (1.0, MuJoCo's default sliding friction) and no restitution.
//!   Mass and inertia follow from the shapes. Continuous collision detection is on.
//! - **The arm** is a set of kinematic (position-driven) bodies, one per link, posed by forward
//!   kinematics of hitl_core's Panda model at the configuration the active controller asks for:
//!   a Panda is stiff and position-controlled, so its links are not pushed around by objects.
//!   Link colliders are hitl_core's collision spheres, except that each finger's fingertip
//!   sphere is replaced by a box **finger pad** ([`FINGER_PAD_HALF_EXTENTS_M`]) with a flat
//!   inner face at the finger joint's zero plane (pads touch when the gripper is closed).
//! - **Contact with static geometry stops the arm.** A kinematic body in rapier passes through
//!   fixed bodies, so before each substep's motion the world checks the moved links (and a held
//!   object) against the table and the fixtures (and a held object also against the other
//!   objects): a motion is accepted when no pair ends deeper than
//!   [`PhysicsParams::contact_tolerance_m`] (a pair that was already deeper, e.g. placed so,
//!   may stay as deep but not go deeper); otherwise the largest accepted fraction of it
//!   (halving up to 4 times) is taken, and the rest of the substep's motion is lost. This is the behaviour of a position-controlled arm that stops on
//!   contact: a nut held over its peg stops on the peg's top, and it only goes down when the
//!   hole is aligned with the peg. Bare links and fingers push movable objects (kinematic
//!   bodies against dynamic ones).
//!
//! # Grasp rule
//! The gripper holds an object by an *attachment rule*, not by friction: while the gripper
//! closes (its target opening is below the current one) and no object is held, an object is
//! grasped when **both** finger pads touch it (signed distance ≤
//! [`PhysicsParams::grasp_tolerance_m`]) **on their inner faces** (the contact normal out of the
//! pad is within 45° of the pad's closing direction). From then on the object is kinematic and
//! follows the hand rigidly at the relative pose it had, the fingers stay at the opening they
//! had (they grip it), and its motion is checked against static geometry and the other
//! objects as above. When the gripper is commanded to open beyond the grip, the object is
//! released: it becomes dynamic again with the hand's velocity, and falls and settles. An
//! object touched by one finger only, or by the outside of a finger, is never grasped.

use std::collections::{BTreeMap, HashMap};

use hitl_core::collision::RobotCollisionModel;
use hitl_core::geometry::Shape;
use hitl_core::panda::{self, Panda};
use hitl_core::se3::Pose;
use hitl_core::task::{JointDef, ObjectRole, TaskDef, GRIPPER, TABLE};
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rapier3d::parry::bounding_volume::{Aabb, BoundingVolume};
use rapier3d::parry::query;
use rapier3d::prelude::*;

use crate::controllers::ARM_DOF;
use crate::convert::{from_rapier, to_rapier, vec_from_rapier, vec_to_rapier};
use crate::SimError;

/// Half extents of each finger pad box in its finger's frame, m (x across the finger, y
/// through it, z along it). Assumption: about the size of a Franka fingertip pad.
pub const FINGER_PAD_HALF_EXTENTS_M: [f64; 3] = [0.0095, 0.004, 0.0105];
/// Centre of the left finger's pad in the left finger frame, m (the right pad mirrors it in y).
/// The pad spans finger z 0.033…0.054, i.e. hand z 0.0914…0.1124; the TCP (hand z 0.1034) lies
/// between the pads.
pub const FINGER_PAD_CENTER_M: [f64; 3] = [0.0, 0.004, 0.0435];

/// Physics parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhysicsParams {
    /// Density of every movable object, kg/m³.
    pub density_kg_per_m3: f64,
    /// Friction coefficient of objects, fixtures, the table and the fingers.
    pub friction: f64,
    /// Penetration the arm may make into static geometry before it is stopped, m.
    pub contact_tolerance_m: f64,
    /// Largest pad–object distance that counts as touching for the grasp rule, m.
    pub grasp_tolerance_m: f64,
    /// Largest distance at which two objects count as touching (task `touching` checks), m.
    pub touching_tolerance_m: f64,
    /// rapier's length unit, m (sets its slop 0.005 × unit and prediction 0.02 × unit).
    pub length_unit_m: f64,
    /// rapier solver iterations (its internal substeps) per physics step.
    pub solver_iterations: usize,
    /// Finger speed, m/s per finger (franka_description's limit).
    pub finger_speed_m_per_s: f64,
    /// Friction torque of the joints of articulated objects (a lid stays where it is put
    /// but a finger can push it), N·m.
    pub joint_friction_n_m: f64,
}

impl Default for PhysicsParams {
    fn default() -> Self {
        Self {
            density_kg_per_m3: 1000.0,
            friction: 1.0,
            contact_tolerance_m: 0.001,
            grasp_tolerance_m: 0.002,
            touching_tolerance_m: 0.001,
            length_unit_m: 0.1,
            solver_iterations: 4,
            finger_speed_m_per_s: 0.2,
            joint_friction_n_m: 0.01,
        }
    }
}

/// What a collider belongs to (stored in its `user_data`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Owner {
    /// The table.
    Table,
    /// Task object `i` (index into [`SimWorld::objects`]).
    Object(usize),
    /// Robot link (hitl_core model link index).
    RobotLink(usize),
    /// The link carried by joint `joint` (index into the object's joints) of task object
    /// `object` (e.g. the coffee machine's lid).
    ObjectLink {
        /// Index into [`SimWorld::objects`].
        object: usize,
        /// Index into the object's joints.
        joint: usize,
    },
}

impl Owner {
    fn encode(self) -> u128 {
        match self {
            Owner::Table => 1,
            Owner::Object(i) => (2 << 32) | i as u128,
            Owner::RobotLink(l) => (3 << 32) | l as u128,
            Owner::ObjectLink { object, joint } => {
                (4 << 32) | ((object as u128) << 16) | joint as u128
            }
        }
    }

    /// The task object this belongs to (links of articulated objects belong to their object).
    pub fn object(self) -> Option<usize> {
        match self {
            Owner::Object(i) | Owner::ObjectLink { object: i, .. } => Some(i),
            _ => None,
        }
    }

    /// Decodes a collider's `user_data`.
    pub fn decode(data: u128) -> Option<Self> {
        let idx = (data & 0xffff_ffff) as usize;
        match data >> 32 {
            0 if data == 1 => Some(Owner::Table),
            2 => Some(Owner::Object(idx)),
            3 => Some(Owner::RobotLink(idx)),
            4 => Some(Owner::ObjectLink {
                object: idx >> 16,
                joint: idx & 0xffff,
            }),
            _ => None,
        }
    }
}

/// A task object in the world.
#[derive(Debug, Clone)]
pub struct WorldObject {
    /// Its task name.
    pub name: String,
    /// Fixture or movable.
    pub role: ObjectRole,
    /// Colour (r, g, b, a).
    pub rgba: [f64; 4],
    /// Its body.
    pub body: RigidBodyHandle,
    /// Its colliders, one per part (of the root link).
    pub colliders: Vec<ColliderHandle>,
    /// The links its joints carry (e.g. a lid on its hinge).
    pub links: Vec<ObjectLinkBody>,
}

/// A link of an articulated object: a dynamic body on a revolute joint with friction.
#[derive(Debug, Clone)]
pub struct ObjectLinkBody {
    /// The joint definition.
    pub joint: JointDef,
    /// The link's body.
    pub body: RigidBodyHandle,
    /// Its colliders.
    pub colliders: Vec<ColliderHandle>,
    /// Colour of the link.
    pub rgba: [f64; 4],
}

impl WorldObject {
    /// Every collider of the object, links included.
    pub fn all_colliders(&self) -> impl Iterator<Item = ColliderHandle> + '_ {
        self.colliders
            .iter()
            .copied()
            .chain(self.links.iter().flat_map(|l| l.colliders.iter().copied()))
    }
}

#[derive(Debug, Clone)]
struct LinkBody {
    link: usize,
    body: RigidBodyHandle,
    colliders: Vec<ColliderHandle>,
    /// Whether the link's pose depends on an arm or finger joint.
    moves: bool,
}

/// The grasp in force.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grasp {
    /// Index of the held object.
    pub object: usize,
    /// The object's pose in the hand frame.
    pub hand_to_object: Pose,
    /// Finger opening at the grasp, m per finger.
    pub finger_m: f64,
}

/// Result of moving the arm in one substep.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotionOutcome {
    /// Fraction of the requested arm motion made (1 = all of it).
    pub arm_fraction: f64,
    /// What stopped the arm (moving part, what it pushed into), when it was stopped.
    pub arm_blocked_by: Option<(Owner, Owner)>,
    /// Fraction of the requested finger motion made.
    pub finger_fraction: f64,
    /// Whether an object was grasped in this substep.
    pub grasped: Option<usize>,
    /// Whether an object was released in this substep.
    pub released: Option<usize>,
}

/// A copy of what the cameras see — the colliders, their bodies, the broad phase, their
/// colours and the hand's pose — taken between two steps, so that a camera can be rendered
/// on another thread while the world steps on (issue 15). A few dozen colliders: cheap to copy.
#[derive(Clone)]
pub struct RenderScene {
    bodies: RigidBodySet,
    colliders: ColliderSet,
    broad_phase: BroadPhaseBvh,
    hand_pose: Pose,
    hand_link: Option<usize>,
    object_rgba: Vec<[f64; 4]>,
    object_link_rgba: Vec<Vec<[f64; 4]>>,
    table_rgba: [f64; 4],
}

fn owner_rgba(
    owner: Option<Owner>,
    objects: &[[f64; 4]],
    links: &[Vec<[f64; 4]>],
    table: [f64; 4],
) -> [f64; 4] {
    match owner {
        Some(Owner::Object(i)) => objects[i],
        Some(Owner::Table) => table,
        Some(Owner::RobotLink(_)) => [0.85, 0.85, 0.87, 1.0],
        Some(Owner::ObjectLink { object, joint }) => links[object][joint],
        None => [0.5, 0.5, 0.5, 1.0],
    }
}

impl crate::render::RayScene for RenderScene {
    fn hand_pose(&self) -> Pose {
        self.hand_pose
    }

    fn hand_link(&self) -> Option<usize> {
        self.hand_link
    }

    fn cast_ray_and_get_normal<'a>(
        &'a self,
        ray: &Ray,
        max_toi: f32,
        filter: QueryFilter<'a>,
    ) -> Option<(ColliderHandle, RayIntersection)> {
        self.broad_phase
            .as_query_pipeline(
                &query::DefaultQueryDispatcher,
                &self.bodies,
                &self.colliders,
                filter,
            )
            .cast_ray_and_get_normal(ray, max_toi, true)
    }

    fn rgba(&self, collider: ColliderHandle) -> [f64; 4] {
        owner_rgba(
            self.colliders
                .get(collider)
                .and_then(|c| Owner::decode(c.user_data)),
            &self.object_rgba,
            &self.object_link_rgba,
            self.table_rgba,
        )
    }
}

impl crate::render::RayScene for SimWorld {
    fn hand_pose(&self) -> Pose {
        SimWorld::hand_pose(self)
    }

    fn hand_link(&self) -> Option<usize> {
        self.panda.model.link_id(panda::HAND_LINK)
    }

    fn cast_ray_and_get_normal<'a>(
        &'a self,
        ray: &Ray,
        max_toi: f32,
        filter: QueryFilter<'a>,
    ) -> Option<(ColliderHandle, RayIntersection)> {
        self.physics
            .cast_ray_and_get_normal(ray, max_toi, true, filter)
    }

    fn rgba(&self, collider: ColliderHandle) -> [f64; 4] {
        self.collider_rgba(&self.physics.colliders[collider])
    }
}

/// The simulated scene.
pub struct SimWorld {
    physics: PhysicsWorld,
    params: PhysicsParams,
    panda: Panda,
    robot_base: Pose,
    table_top_z_m: f64,
    table: ColliderHandle,
    table_rgba: [f64; 4],
    objects: Vec<WorldObject>,
    links: Vec<LinkBody>,
    pads: [ColliderHandle; 2],
    finger_links: [usize; 2],
    hand_link: usize,
    tcp_link: usize,
    finger_dof: usize,
    q_arm: [f64; ARM_DOF],
    finger_m: f64,
    held: Option<Grasp>,
    /// Hand poses before and after the last substep, and its length (release velocity).
    last_hand_motion: Option<(Pose, Pose, f64)>,
    /// Scratch: full configuration and link poses (world frame).
    q_full: Vec<f64>,
    link_poses: Vec<Pose>,
    /// Shapes of the robot colliders in their link frames, by collider (looked up, never
    /// iterated, so the map's order cannot affect the simulation).
    local: HashMap<ColliderHandle, (Pose, SharedShape)>,
    /// Static colliders (table and fixtures) with their AABBs.
    statics: Vec<(ColliderHandle, Aabb)>,
}

impl std::fmt::Debug for SimWorld {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimWorld")
            .field("objects", &self.objects.len())
            .field("q_arm", &self.q_arm)
            .field("finger_m", &self.finger_m)
            .field("held", &self.held)
            .finish_non_exhaustive()
    }
}

/// Adds a body's colliders for `shapes` (object-frame poses): with `mass_kg`, that mass shared
/// in proportion to the parts' volumes, otherwise the uniform density.
/// How deep two colliders overlap, m (0 when they do not): the least translation that parts
/// them. Two boxes (most pairs here: the objects' parts, the fixtures, the finger pads) are
/// checked on all 15 separating axes ([`cuboid_separation`]); other shapes by parry's contact
/// query.
pub fn penetration_depth(
    p1: &rapier3d::math::Pose,
    s1: &dyn rapier3d::parry::shape::Shape,
    p2: &rapier3d::math::Pose,
    s2: &dyn rapier3d::parry::shape::Shape,
) -> f32 {
    if let (Some(c1), Some(c2)) = (s1.as_cuboid(), s2.as_cuboid()) {
        return (-cuboid_separation(p1, c1.half_extents, p2, c2.half_extents)).max(0.0);
    }
    match query::contact(p1, s1, p2, s2, 0.0) {
        Ok(Some(c)) => (-c.dist).max(0.0),
        _ => 0.0,
    }
}

/// The separation of two boxes (poses and half extents) along their best separating axis,
/// among the 3 + 3 face normals and the 9 edge-pair directions, m: negative when they overlap,
/// and then minus the depth of the overlap (for convex polyhedra the axes' least overlap is
/// the least translation that parts them). Positive values are a lower bound on the distance.
///
/// Why not parry's `contact_cuboid_cuboid` (parry3d 0.31): for an overlapping pair whose best
/// face normal's support point of the other box lies outside that face (a tilted rod's tip
/// sunk into the top edge of a wall, its lowest corner in the bore beside the wall), it
/// projects that point onto the box's side, finds a positive gap and reports no contact. The
/// arm's contact check then let Tool Hang's frame sink 3 mm into the stand's column wall, and
/// the depth then seen at the next pose blocked every motion of the arm, a lift included.
pub fn cuboid_separation(
    p1: &rapier3d::math::Pose,
    h1: Vector,
    p2: &rapier3d::math::Pose,
    h2: Vector,
) -> f32 {
    use rapier3d::math::Vector as V;
    let a1 = [p1.rotation * V::X, p1.rotation * V::Y, p1.rotation * V::Z];
    let a2 = [p2.rotation * V::X, p2.rotation * V::Y, p2.rotation * V::Z];
    let (e1, e2) = (h1.to_array(), h2.to_array());
    let d = p2.translation - p1.translation;
    let sep = |axis: V| -> f32 {
        let r1: f32 = (0..3).map(|i| e1[i] * axis.dot(a1[i]).abs()).sum();
        let r2: f32 = (0..3).map(|i| e2[i] * axis.dot(a2[i]).abs()).sum();
        axis.dot(d).abs() - r1 - r2
    };
    let mut best = f32::MIN;
    for axis in a1.iter().chain(a2.iter()) {
        best = best.max(sep(*axis));
    }
    for u in a1 {
        for v in a2 {
            // Any unit axis bounds the separation from below, so the direction of a cross
            // product of nearly parallel edges (rounding) does no harm; only a null one is
            // skipped.
            let c = u.cross(v);
            let n = c.length();
            if n > 1e-6 {
                best = best.max(sep(c / n));
            }
        }
    }
    best
}

fn add_parts(
    physics: &mut PhysicsWorld,
    body: RigidBodyHandle,
    shapes: &[(Pose, Shape)],
    mass_kg: Option<f64>,
    params: &PhysicsParams,
    owner: Owner,
) -> Vec<ColliderHandle> {
    let built: Vec<(Pose, SharedShape)> = shapes
        .iter()
        .map(|(part_pose, shape)| {
            let (fix, s) = shared_shape(shape);
            (part_pose * fix, s)
        })
        .collect();
    let volume: f64 = built
        .iter()
        .map(|(_, s)| f64::from(s.mass_properties(1.0).mass()))
        .sum();
    let density = match mass_kg {
        Some(m) if volume > 0.0 => m / volume,
        _ => params.density_kg_per_m3,
    };
    built
        .into_iter()
        .map(|(pose, s)| {
            let c = ColliderBuilder::new(s)
                .position(to_rapier(&pose))
                .density(density as f32)
                .friction(params.friction as f32)
                .restitution(0.0)
                .user_data(owner.encode());
            physics.insert_collider(c, Some(body))
        })
        .collect()
}

fn shared_shape(shape: &Shape) -> (Pose, SharedShape) {
    match *shape {
        Shape::Sphere { radius_m } => (Pose::identity(), SharedShape::ball(radius_m as f32)),
        Shape::Cuboid { half_extents_m: h } => (
            Pose::identity(),
            SharedShape::cuboid(h.x as f32, h.y as f32, h.z as f32),
        ),
        // parry's cylinders are along y; hitl_core's along z: rotate y onto z.
        Shape::Cylinder {
            radius_m,
            half_length_m,
        } => (
            Pose::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2),
            ),
            SharedShape::cylinder(half_length_m as f32, radius_m as f32),
        ),
        Shape::Capsule {
            radius_m,
            half_length_m,
        } => (
            Pose::identity(),
            SharedShape::capsule_z(half_length_m as f32, radius_m as f32),
        ),
    }
}

impl SimWorld {
    /// Builds the scene of `task` with objects at `poses` (world frame; every object of the
    /// task must have one, e.g. from [`TaskDef::sample_initial_poses`]), the arm at `q_arm`
    /// and the fingers open by `finger_m` each.
    pub fn new(
        task: &TaskDef,
        poses: &BTreeMap<String, Pose>,
        q_arm: &[f64; ARM_DOF],
        finger_m: f64,
        params: PhysicsParams,
        control_period_s: f64,
        substeps: u32,
    ) -> Result<Self, SimError> {
        let panda = Panda::load()?;
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::new(0.0, 0.0, -9.81);
        let ip = &mut physics.integration_parameters;
        ip.dt = (control_period_s / f64::from(substeps)) as f32;
        ip.length_unit = params.length_unit_m as f32;
        ip.num_solver_iterations = params.solver_iterations.max(1);
        let friction = params.friction as f32;

        // The table.
        let table_body = physics.insert_body(
            RigidBodyBuilder::fixed()
                .pose(to_rapier(&task.table_pose()))
                .user_data(Owner::Table.encode()),
        );
        let h = task.table.half_extents_m;
        let table = physics.insert_collider(
            ColliderBuilder::cuboid(h[0] as f32, h[1] as f32, h[2] as f32)
                .friction(friction)
                .user_data(Owner::Table.encode()),
            Some(table_body),
        );

        // Objects.
        let mut objects = Vec::with_capacity(task.objects.len());
        let joints_at = task.initial_joint_positions();
        for (i, o) in task.objects.iter().enumerate() {
            let pose = poses
                .get(&o.name)
                .ok_or_else(|| SimError::MissingPose(o.name.clone()))?;
            let builder = match o.role {
                ObjectRole::Fixture => RigidBodyBuilder::fixed(),
                ObjectRole::Movable => RigidBodyBuilder::dynamic().ccd_enabled(true),
            };
            let body = physics.insert_body(
                builder
                    .pose(to_rapier(pose))
                    .user_data(Owner::Object(i).encode()),
            );
            let colliders = add_parts(
                &mut physics,
                body,
                &o.shapes(),
                o.mass_kg,
                &params,
                Owner::Object(i),
            );
            let mut links = Vec::new();
            for (k, j) in o.joints.iter().enumerate() {
                let q = joints_at.get(&j.name).copied().unwrap_or(j.initial_rad);
                let link_body = physics.insert_body(
                    RigidBodyBuilder::dynamic()
                        .pose(to_rapier(&(pose * j.link_pose(q))))
                        .ccd_enabled(true)
                        .user_data(
                            Owner::ObjectLink {
                                object: i,
                                joint: k,
                            }
                            .encode(),
                        ),
                );
                let link_colliders = add_parts(
                    &mut physics,
                    link_body,
                    &j.shapes(),
                    j.mass_kg,
                    &params,
                    Owner::ObjectLink {
                        object: i,
                        joint: k,
                    },
                );
                // rapier's revolute joints turn about the joint frame's x axis.
                let align = to_rapier(&Pose::from_parts(
                    Translation3::identity(),
                    UnitQuaternion::rotation_between(&Vector3::x(), &j.axis_unit()).unwrap_or_else(
                        || {
                            UnitQuaternion::from_axis_angle(
                                &Vector3::z_axis(),
                                std::f64::consts::PI,
                            )
                        },
                    ),
                ));
                let [lo, hi] = j.range_rad;
                let hinge = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                    .local_frame1(to_rapier(&j.origin.pose()) * align)
                    .local_frame2(align)
                    .limits(JointAxis::AngX, [lo as f32, hi as f32])
                    .motor_velocity(JointAxis::AngX, 0.0, 1.0)
                    .motor_max_force(JointAxis::AngX, params.joint_friction_n_m as f32)
                    .contacts_enabled(false);
                physics.insert_impulse_joint(body, link_body, hinge);
                links.push(ObjectLinkBody {
                    joint: j.clone(),
                    body: link_body,
                    colliders: link_colliders,
                    rgba: j.rgba.unwrap_or(o.rgba),
                });
            }
            objects.push(WorldObject {
                name: o.name.clone(),
                role: o.role,
                rgba: o.rgba,
                body,
                colliders,
                links,
            });
        }

        // The robot.
        let model = &panda.model;
        let finger_links = [
            model.require_link(panda::FINGER_LINKS[0])?,
            model.require_link(panda::FINGER_LINKS[1])?,
        ];
        let hand_link = model.require_link(panda::HAND_LINK)?;
        let tcp_link = model.require_link(panda::TCP_LINK)?;
        let base_link = model.require_link(panda::BASE_LINK)?;
        let finger_dof = model
            .dof_index("panda_finger_joint1")
            .ok_or_else(|| SimError::Model("no panda_finger_joint1".into()))?;
        let robot_base = task.robot_base.pose();
        let mut q_full = vec![0.0; model.dof()];
        panda.arm.to_robot_config(q_arm, &mut q_full)?;
        q_full[finger_dof] = finger_m;
        let mut link_poses = vec![Pose::identity(); model.links().len()];
        model.link_poses_into(&q_full, &mut link_poses)?;
        let collision: &RobotCollisionModel = &panda.collision;
        let mut links = Vec::new();
        let mut local = HashMap::new();
        let mut pads = [ColliderHandle::invalid(); 2];
        for (link, link_pose) in link_poses.iter().enumerate() {
            let spheres = collision.link_spheres(link);
            let finger = finger_links.iter().position(|&f| f == link);
            if spheres.is_empty() && finger.is_none() {
                continue;
            }
            let body = physics.insert_body(
                RigidBodyBuilder::kinematic_position_based()
                    .pose(to_rapier(&(robot_base * link_pose)))
                    .user_data(Owner::RobotLink(link).encode()),
            );
            let mut colliders = Vec::new();
            let mut add = |physics: &mut PhysicsWorld, pose: Pose, shape: SharedShape| {
                let c = physics.insert_collider(
                    ColliderBuilder::new(shape.clone())
                        .position(to_rapier(&pose))
                        .friction(friction)
                        .user_data(Owner::RobotLink(link).encode()),
                    Some(body),
                );
                local.insert(c, (pose, shape));
                colliders.push(c);
                c
            };
            for s in spheres {
                // The fingertip spheres (those reaching across the finger's zero plane) give
                // way to the pads.
                if finger.is_some() && s.center.z > 0.03 {
                    continue;
                }
                add(
                    &mut physics,
                    Pose::from_parts(
                        Translation3::from(s.center.coords),
                        UnitQuaternion::identity(),
                    ),
                    SharedShape::ball(s.radius_m as f32),
                );
            }
            if let Some(side) = finger {
                let sign = if side == 0 { 1.0 } else { -1.0 };
                let [x, y, z] = FINGER_PAD_CENTER_M;
                let [hx, hy, hz] = FINGER_PAD_HALF_EXTENTS_M;
                pads[side] = add(
                    &mut physics,
                    Pose::from_parts(
                        Translation3::new(x, sign * y, z),
                        UnitQuaternion::identity(),
                    ),
                    SharedShape::cuboid(hx as f32, hy as f32, hz as f32),
                );
            }
            links.push(LinkBody {
                link,
                body,
                colliders,
                moves: link != base_link,
            });
        }

        let mut statics = Vec::new();
        for (h, c) in physics.colliders.iter() {
            let is_static = matches!(
                c.parent().map(|b| physics.bodies[b].body_type()),
                Some(RigidBodyType::Fixed) | None
            );
            if is_static {
                statics.push((h, c.compute_aabb()));
            }
        }
        statics.sort_by_key(|(h, _)| h.into_raw_parts());

        let mut world = Self {
            physics,
            params,
            panda,
            robot_base,
            table_top_z_m: task.table_top_z_m,
            table,
            table_rgba: task.table.rgba,
            objects,
            links,
            pads,
            finger_links,
            hand_link,
            tcp_link,
            finger_dof,
            q_arm: *q_arm,
            finger_m,
            held: None,
            last_hand_motion: None,
            q_full,
            link_poses,
            local,
            statics,
        };
        // A step of zero length makes the broad phase (ray casts) and contacts current before
        // the first real step, without moving anything.
        let dt = world.physics.integration_parameters.dt;
        world.physics.integration_parameters.dt = 0.0;
        world.physics.step();
        world.physics.integration_parameters.dt = dt;
        Ok(world)
    }

    /// The Panda model the world uses.
    pub fn panda(&self) -> &Panda {
        &self.panda
    }

    /// The robot base pose in the world.
    pub fn robot_base(&self) -> &Pose {
        &self.robot_base
    }

    /// Height of the table top, m.
    pub fn table_top_z_m(&self) -> f64 {
        self.table_top_z_m
    }

    /// The task objects, in task order.
    pub fn objects(&self) -> &[WorldObject] {
        &self.objects
    }

    /// Index of an object by name.
    pub fn object_index(&self, name: &str) -> Option<usize> {
        self.objects.iter().position(|o| o.name == name)
    }

    /// Pose of object `i` in the world.
    pub fn object_pose(&self, i: usize) -> Pose {
        from_rapier(self.physics.bodies[self.objects[i].body].position())
    }

    /// Linear velocity of object `i`, m/s (zero for fixtures).
    pub fn object_linvel(&self, i: usize) -> Vector3<f64> {
        vec_from_rapier(self.physics.bodies[self.objects[i].body].linvel())
    }

    /// Places object `i` at `pose` at rest (for tests and scripted states).
    pub fn set_object_pose(&mut self, i: usize, pose: &Pose) {
        let b = &mut self.physics.bodies[self.objects[i].body];
        b.set_position(to_rapier(pose), true);
        b.set_linvel(Vector::ZERO, true);
        b.set_angvel(Vector::ZERO, true);
    }

    /// The arm configuration, rad.
    pub fn q_arm(&self) -> &[f64; ARM_DOF] {
        &self.q_arm
    }

    /// The finger opening, m per finger (the joint value of both finger joints).
    pub fn finger_m(&self) -> f64 {
        self.finger_m
    }

    /// The grasp in force.
    pub fn held(&self) -> Option<&Grasp> {
        self.held.as_ref()
    }

    /// Pose of a robot link (model link index) in the world at the current configuration.
    pub fn link_pose(&self, link: usize) -> Pose {
        self.robot_base * self.link_poses[link]
    }

    /// The TCP pose in the world.
    pub fn tcp_pose(&self) -> Pose {
        self.link_pose(self.tcp_link)
    }

    /// The hand link's pose in the world.
    pub fn hand_pose(&self) -> Pose {
        self.link_pose(self.hand_link)
    }

    /// The rapier world (read-only: queries, rendering).
    pub fn physics(&self) -> &PhysicsWorld {
        &self.physics
    }

    /// A copy of what the cameras see now (see [`RenderScene`]).
    pub fn render_scene(&self) -> RenderScene {
        RenderScene {
            bodies: self.physics.bodies.clone(),
            colliders: self.physics.colliders.clone(),
            broad_phase: self.physics.broad_phase.clone(),
            hand_pose: self.hand_pose(),
            hand_link: self.panda.model.link_id(panda::HAND_LINK),
            object_rgba: self.objects.iter().map(|o| o.rgba).collect(),
            object_link_rgba: self
                .objects
                .iter()
                .map(|o| o.links.iter().map(|l| l.rgba).collect())
                .collect(),
            table_rgba: self.table_rgba,
        }
    }

    /// Colour of a collider (the robot is light grey).
    pub fn collider_rgba(&self, c: &Collider) -> [f64; 4] {
        match Owner::decode(c.user_data) {
            Some(Owner::Object(i)) => self.objects[i].rgba,
            Some(Owner::Table) => self.table_rgba,
            Some(Owner::RobotLink(_)) => [0.85, 0.85, 0.87, 1.0],
            Some(Owner::ObjectLink { object, joint }) => self.objects[object].links[joint].rgba,
            None => [0.5, 0.5, 0.5, 1.0],
        }
    }

    /// The table's collider.
    pub fn table_collider(&self) -> ColliderHandle {
        self.table
    }

    fn compute_link_poses(&self, q_arm: &[f64; ARM_DOF], finger_m: f64, out: &mut Vec<Pose>) {
        let mut q = self.q_full.clone();
        self.panda
            .arm
            .to_robot_config(q_arm, &mut q)
            .expect("7 arm joints");
        q[self.finger_dof] = finger_m;
        out.resize(self.panda.model.links().len(), Pose::identity());
        self.panda
            .model
            .link_poses_into(&q, out)
            .expect("configuration sized for the model");
    }

    /// Whether moving `movers` (colliders with old and new world poses) is blocked by the
    /// static colliders or, with `against_objects`, by the movable objects other than
    /// `skip_object`: a pair blocks when it would penetrate deeper than the contact tolerance,
    /// unless it already did before the motion and gets no deeper.
    fn motion_blocked(
        &self,
        movers: &[(Pose, Pose, &SharedShape, Owner)],
        against_objects: bool,
        skip_object: Option<usize>,
    ) -> Option<(Owner, Owner)> {
        let tol = self.params.contact_tolerance_m as f32;
        let depth = |p1: &rapier3d::math::Pose,
                     s1: &dyn rapier3d::parry::shape::Shape,
                     p2: &rapier3d::math::Pose,
                     s2: &dyn rapier3d::parry::shape::Shape| {
            penetration_depth(p1, s1, p2, s2)
        };
        let check = |obs: &Collider, obs_aabb: &Aabb| -> Option<(Owner, Owner)> {
            let obs_owner = Owner::decode(obs.user_data)?;
            for (old, new, shape, owner) in movers {
                let new_r = to_rapier(new);
                let aabb = shape.compute_aabb(&new_r).loosened(tol);
                if !aabb.intersects(obs_aabb) {
                    continue;
                }
                let d_new = depth(&new_r, shape.as_ref(), obs.position(), obs.shape());
                if d_new <= tol {
                    continue;
                }
                // Deeper than the tolerance now: blocked, unless the pair was already that deep
                // (e.g. placed so) and gets no deeper (up to rounding).
                let d_old = depth(&to_rapier(old), shape.as_ref(), obs.position(), obs.shape());
                if d_old <= tol || d_new > d_old + 1e-6 {
                    return Some((*owner, obs_owner));
                }
            }
            None
        };
        for (h, aabb) in &self.statics {
            if let Some(pair) = check(&self.physics.colliders[*h], aabb) {
                return Some(pair);
            }
        }
        if against_objects {
            for (i, o) in self.objects.iter().enumerate() {
                if Some(i) == skip_object {
                    continue;
                }
                // Movable objects and links of articulated objects (fixtures' roots are in
                // the statics already).
                let movable = o.role == ObjectRole::Movable;
                let dynamic = o
                    .colliders
                    .iter()
                    .filter(|_| movable)
                    .chain(o.links.iter().flat_map(|l| l.colliders.iter()));
                for &c in dynamic {
                    let col = &self.physics.colliders[c];
                    if let Some(pair) = check(col, &col.compute_aabb()) {
                        return Some(pair);
                    }
                }
            }
        }
        None
    }

    /// World poses of the robot colliders (of moving links) for link poses `poses`.
    fn robot_movers<'a>(
        &'a self,
        old: &[Pose],
        new: &[Pose],
        out: &mut Vec<(Pose, Pose, &'a SharedShape, Owner)>,
    ) {
        for lb in self.links.iter().filter(|l| l.moves) {
            for c in &lb.colliders {
                let (local, shape) = &self.local[c];
                out.push((
                    self.robot_base * old[lb.link] * local,
                    self.robot_base * new[lb.link] * local,
                    shape,
                    Owner::RobotLink(lb.link),
                ));
            }
        }
    }

    fn held_movers<'a>(
        &'a self,
        old_hand: &Pose,
        new_hand: &Pose,
        out: &mut Vec<(Pose, Pose, &'a SharedShape, Owner)>,
    ) {
        if let Some(g) = &self.held {
            for &c in &self.objects[g.object].colliders {
                let col = &self.physics.colliders[c];
                let local = col
                    .position_wrt_parent()
                    .map(from_rapier)
                    .unwrap_or_else(Pose::identity);
                out.push((
                    old_hand * g.hand_to_object * local,
                    new_hand * g.hand_to_object * local,
                    col.shared_shape(),
                    Owner::Object(g.object),
                ));
            }
        }
    }

    /// What would stop a motion from the current state to (`q_arm`, `finger_m`): the moving
    /// part and what it would push into.
    fn blocked(
        &self,
        q_arm: &[f64; ARM_DOF],
        finger_m: f64,
        scratch: &mut Vec<Pose>,
    ) -> Option<(Owner, Owner)> {
        self.compute_link_poses(q_arm, finger_m, scratch);
        let mut movers = Vec::new();
        self.robot_movers(&self.link_poses, scratch, &mut movers);
        if let Some(pair) = self.motion_blocked(&movers, false, None) {
            return Some(pair);
        }
        if self.held.is_some() {
            movers.clear();
            let old_hand = self.robot_base * self.link_poses[self.hand_link];
            let new_hand = self.robot_base * scratch[self.hand_link];
            self.held_movers(&old_hand, &new_hand, &mut movers);
            let skip = self.held.map(|g| g.object);
            return self.motion_blocked(&movers, true, skip);
        }
        None
    }

    /// Moves the arm towards `q_target` and the fingers towards `finger_target_m` (the finger
    /// motion limited to the finger speed over `dt_s`), stopping on static contact, applies
    /// the grasp rule, and advances the physics by one step of `dt_s` (the world's step).
    pub fn substep(&mut self, q_target: &[f64; ARM_DOF], finger_target_m: f64) -> MotionOutcome {
        let dt = f64::from(self.physics.integration_parameters.dt);
        let mut out = MotionOutcome::default();
        let mut scratch = Vec::with_capacity(self.link_poses.len());
        let old_hand = self.hand_pose();

        // Release first: opening beyond the grip lets go.
        let max_open = self.finger_limit_m();
        let finger_target = finger_target_m.clamp(0.0, max_open);
        if let Some(g) = self.held {
            if finger_target > g.finger_m + 1e-4 {
                out.released = Some(g.object);
                self.release();
            }
        }

        // Arm motion, fingers as they are.
        let q0 = self.q_arm;
        let fractions = [1.0, 0.5, 0.25, 0.125, 0.0625];
        out.arm_fraction = 0.0;
        if q_target != &q0 {
            for f in fractions {
                let mut q = [0.0; ARM_DOF];
                for i in 0..ARM_DOF {
                    q[i] = q0[i] + f * (q_target[i] - q0[i]);
                }
                match self.blocked(&q, self.finger_m, &mut scratch) {
                    None => {
                        self.q_arm = q;
                        out.arm_fraction = f;
                        std::mem::swap(&mut self.link_poses, &mut scratch);
                        break;
                    }
                    Some(pair) => out.arm_blocked_by = out.arm_blocked_by.or(Some(pair)),
                }
            }
        } else {
            out.arm_fraction = 1.0;
        }

        // Finger motion (frozen while holding).
        out.finger_fraction = 1.0;
        if self.held.is_none() {
            let max_step = self.params.finger_speed_m_per_s * dt;
            let f_target =
                self.finger_m + (finger_target - self.finger_m).clamp(-max_step, max_step);
            if f_target != self.finger_m {
                out.finger_fraction = 0.0;
                let f0 = self.finger_m;
                for f in fractions {
                    let w = f0 + f * (f_target - f0);
                    if self.blocked(&self.q_arm.clone(), w, &mut scratch).is_none() {
                        self.finger_m = w;
                        out.finger_fraction = f;
                        std::mem::swap(&mut self.link_poses, &mut scratch);
                        break;
                    }
                }
            }
            // The grasp rule runs while the gripper closes (or holds closed).
            if finger_target < max_open && finger_target <= self.finger_m + 1e-9 {
                if let Some(i) = self.grasp_candidate() {
                    let hand = self.hand_pose();
                    let obj = self.object_pose(i);
                    self.held = Some(Grasp {
                        object: i,
                        hand_to_object: hand.inverse() * obj,
                        finger_m: self.finger_m,
                    });
                    let body = &mut self.physics.bodies[self.objects[i].body];
                    body.set_body_type(RigidBodyType::KinematicPositionBased, true);
                    out.grasped = Some(i);
                }
            }
        }

        // Drive the kinematic bodies and step.
        self.q_full_update();
        for lb in &self.links {
            let pose = to_rapier(&(self.robot_base * self.link_poses[lb.link]));
            self.physics.bodies[lb.body].set_next_kinematic_position(pose);
        }
        let new_hand = self.hand_pose();
        if let Some(g) = self.held {
            let pose = to_rapier(&(new_hand * g.hand_to_object));
            self.physics.bodies[self.objects[g.object].body].set_next_kinematic_position(pose);
        }
        self.last_hand_motion = Some((old_hand, new_hand, dt));
        self.physics.step();
        out
    }

    /// Largest finger opening, m per finger (the finger joint's upper limit).
    pub fn finger_limit_m(&self) -> f64 {
        let (_, upper) = self.panda.model.position_limits();
        upper[self.finger_dof]
    }

    fn q_full_update(&mut self) {
        self.panda
            .arm
            .to_robot_config(&self.q_arm, &mut self.q_full)
            .expect("7 arm joints");
        self.q_full[self.finger_dof] = self.finger_m;
    }

    /// Lets go of the held object: dynamic again, with the hand's last velocity.
    fn release(&mut self) {
        let Some(g) = self.held.take() else { return };
        let body = &mut self.physics.bodies[self.objects[g.object].body];
        body.set_body_type(RigidBodyType::Dynamic, true);
        if let Some((before, after, dt)) = self.last_hand_motion {
            let obj_before = before * g.hand_to_object;
            let obj_after = after * g.hand_to_object;
            let v = (obj_after.translation.vector - obj_before.translation.vector) / dt;
            let w = (obj_after.rotation * obj_before.rotation.inverse()).scaled_axis() / dt;
            body.set_linvel(vec_to_rapier(&v), true);
            body.set_angvel(vec_to_rapier(&w), true);
        }
    }

    /// The movable object both finger pads touch on their inner faces, if any.
    fn grasp_candidate(&self) -> Option<usize> {
        let tol = self.params.grasp_tolerance_m as f32;
        let cos_max = std::f32::consts::FRAC_1_SQRT_2;
        let hand = self.hand_pose();
        // Closing directions: the left finger opens along +y of the hand, the right along −y.
        let y = vec_to_rapier(&(hand.rotation * Vector3::y()));
        let closing = [-y, y];
        let mut touched: [Vec<usize>; 2] = [Vec::new(), Vec::new()];
        for side in 0..2 {
            let (local, shape) = &self.local[&self.pads[side]];
            let pad_pose = to_rapier(&(self.link_pose(self.finger_links[side]) * local));
            let pad_aabb = shape.compute_aabb(&pad_pose).loosened(tol);
            for (i, o) in self.objects.iter().enumerate() {
                if o.role != ObjectRole::Movable {
                    continue;
                }
                let hit = o.colliders.iter().any(|&c| {
                    let col = &self.physics.colliders[c];
                    if !col.compute_aabb().intersects(&pad_aabb) {
                        return false;
                    }
                    match query::contact(
                        &pad_pose,
                        shape.as_ref(),
                        col.position(),
                        col.shape(),
                        tol,
                    ) {
                        Ok(Some(ct)) => ct.dist <= tol && ct.normal1.dot(closing[side]) >= cos_max,
                        _ => false,
                    }
                });
                if hit {
                    touched[side].push(i);
                }
            }
        }
        touched[0].iter().copied().find(|i| touched[1].contains(i))
    }

    /// Puts the arm and fingers at a configuration at once (reset and scripted states); drops
    /// any grasp.
    pub fn teleport_robot(&mut self, q_arm: &[f64; ARM_DOF], finger_m: f64) {
        self.release();
        self.q_arm = *q_arm;
        self.finger_m = finger_m.clamp(0.0, self.finger_limit_m());
        self.q_full_update();
        let mut poses = std::mem::take(&mut self.link_poses);
        self.compute_link_poses(q_arm, self.finger_m, &mut poses);
        self.link_poses = poses;
        for lb in &self.links {
            let pose = to_rapier(&(self.robot_base * self.link_poses[lb.link]));
            let b = &mut self.physics.bodies[lb.body];
            b.set_position(pose, true);
            b.set_next_kinematic_position(pose);
        }
        self.last_hand_motion = None;
    }

    /// Grasps object `i` at once at its current relative pose to the hand, whatever the
    /// fingers touch (for scripted test states only; the grasp rule is bypassed).
    pub fn force_grasp(&mut self, i: usize) {
        self.release();
        let hand = self.hand_pose();
        self.held = Some(Grasp {
            object: i,
            hand_to_object: hand.inverse() * self.object_pose(i),
            finger_m: self.finger_m,
        });
        self.physics.bodies[self.objects[i].body]
            .set_body_type(RigidBodyType::KinematicPositionBased, true);
    }

    /// Pairs of bodies closer than the touching tolerance, by name, each pair sorted: the
    /// table, the task objects (with their links) and [`GRIPPER`] (both fingers).
    /// Pairs of static bodies are not reported.
    pub fn touching_pairs(&self) -> Vec<(String, String)> {
        let tol = self.params.touching_tolerance_m as f32;
        // (name, colliders, static)
        let mut owners: Vec<(String, Vec<ColliderHandle>, bool)> =
            vec![(TABLE.to_string(), vec![self.table], true)];
        owners.extend(self.objects.iter().map(|o| {
            let is_static = o.role == ObjectRole::Fixture && o.links.is_empty();
            (o.name.clone(), o.all_colliders().collect(), is_static)
        }));
        let fingers: Vec<ColliderHandle> = self
            .links
            .iter()
            .filter(|l| self.finger_links.contains(&l.link))
            .flat_map(|l| l.colliders.iter().copied())
            .collect();
        owners.push((GRIPPER.to_string(), fingers, false));
        let aabbs: Vec<Vec<Aabb>> = owners
            .iter()
            .map(|(_, cs, _)| {
                cs.iter()
                    .map(|c| self.physics.colliders[*c].compute_aabb().loosened(tol))
                    .collect()
            })
            .collect();
        let mut out = Vec::new();
        for a in 0..owners.len() {
            for b in (a + 1)..owners.len() {
                if owners[a].2 && owners[b].2 {
                    continue;
                }
                let touching = owners[a].1.iter().zip(&aabbs[a]).any(|(ca, aa)| {
                    owners[b].1.iter().zip(&aabbs[b]).any(|(cb, ab)| {
                        if !aa.intersects(ab) {
                            return false;
                        }
                        let (c1, c2) = (&self.physics.colliders[*ca], &self.physics.colliders[*cb]);
                        penetration_depth(c1.position(), c1.shape(), c2.position(), c2.shape())
                            > 0.0
                            || matches!(
                                query::contact(c1.position(), c1.shape(), c2.position(), c2.shape(), tol),
                                Ok(Some(ct)) if ct.dist <= tol
                            )
                    })
                });
                if touching {
                    let (x, y) = (owners[a].0.clone(), owners[b].0.clone());
                    out.push(if x <= y { (x, y) } else { (y, x) });
                }
            }
        }
        out
    }

    /// Positions of the joints of articulated objects, rad, by joint name (measured from the
    /// link's pose relative to its parent, about the joint axis).
    pub fn joint_positions(&self) -> BTreeMap<String, f64> {
        let mut out = BTreeMap::new();
        for (i, o) in self.objects.iter().enumerate() {
            let parent = self.object_pose(i);
            for l in &o.links {
                let link = from_rapier(self.physics.bodies[l.body].position());
                let rel = (parent * l.joint.origin.pose()).rotation.inverse() * link.rotation;
                let axis = l.joint.axis_unit();
                let q = rel.quaternion();
                let s = q.imag().dot(&axis);
                out.insert(l.joint.name.clone(), 2.0 * s.atan2(q.w));
            }
        }
        out
    }

    /// Puts joint `name` of an articulated object at `q_rad` at once, at rest (for scripted
    /// states). Returns false if no object has that joint.
    pub fn set_joint_position(&mut self, name: &str, q_rad: f64) -> bool {
        for i in 0..self.objects.len() {
            let parent = self.object_pose(i);
            let Some(l) = self.objects[i].links.iter().find(|l| l.joint.name == name) else {
                continue;
            };
            let pose = to_rapier(&(parent * l.joint.link_pose(q_rad)));
            let b = &mut self.physics.bodies[l.body];
            b.set_position(pose, true);
            b.set_linvel(Vector::ZERO, true);
            b.set_angvel(Vector::ZERO, true);
            return true;
        }
        false
    }
}
