//! The Rust streams bound to the symbolic planner: grasp, placement and learned samplers,
//! inverse kinematics, motion planning and the trajectory safety test.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

use hitl_core::collision::{CollisionWorld, ObjectKind};
use hitl_core::panda;
use hitl_core::se3::Pose;
use hitl_core::task::{ObjectRole, TaskDef, TABLE};
use hitl_core::{IkParams, IkSolver};
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rand::seq::SliceRandom;
use rand::{rngs::ChaCha8Rng, RngExt, SeedableRng};
use tamp_symbolic::{ObjRef, StreamCall, StreamEvaluator, StreamResult};

use super::constraints::Constraints;
use super::grasps::{grasp_candidates, OPEN_FINGER_M};
use super::Scene;
use crate::motion::space::{distance, segment_valid};
use crate::motion::{
    plan_and_simplify, ArmCollisionChecker, ArmConfig, PandaMotion, RrtConnect, RrtConnectParams,
    SimplifyParams, ValidityChecker,
};

/// Height of pre-grasp and pre-place configurations above the grasp, metres (base z).
pub const APPROACH_HEIGHT_M: f64 = 0.1;
/// Resolution of the dense re-check of trajectories (`test-safe`, validation), radians.
pub const RECHECK_RESOLUTION_RAD: f64 = 1.0 / 64.0;
/// Largest joint-space distance between a pre-grasp and its grasp, radians (keeps the
/// straight joint-space approach close to the straight Cartesian line).
pub const MAX_APPROACH_RAD: f64 = 1.0;
/// Largest deviation of the approach's joint-space midpoint from the Cartesian line, metres.
pub const MAX_APPROACH_DEVIATION_M: f64 = 0.01;
/// Sphere cover tolerances tried for a held object, finest first, metres: the first whose
/// cover fits in [`HELD_MAX_SPHERES`] is used (a 2 cm nut handle fits at 4 mm, a 4.9 cm pod
/// needs 8 mm).
pub const HELD_COVER_M: [f64; 5] = [0.004, 0.006, 0.008, 0.012, 0.016];
/// Most spheres in a held object's cover.
pub const HELD_MAX_SPHERES: usize = 512;
/// Wall-clock cap of one motion-planning call, seconds.
pub const MOTION_TIMEOUT_S: f64 = 0.25;
/// Cosine below which a grasp's approach counts as top-down (approach z < −0.7: within
/// about 45° of straight down).
pub const TOP_DOWN_COS: f64 = -0.7;
/// From the TCP back to link 7's origin along the approach, metres (0.1034 + 0.107).
pub const TCP_TO_WRIST_M: f64 = 0.2104;
/// Height of the shoulder (joint 2's axis) above the base, metres.
pub const SHOULDER_Z_M: f64 = 0.333;
/// Farthest the wrist (link 7's origin) gets from the shoulder, about (0.316 + 0.384 + 0.088
/// with the 0.0825 offsets), metres: default entries whose wrist would be farther are tried
/// last (the peg of Square Broad at the table's far edge; a tilted grasp reaches it).
pub const WRIST_REACH_M: f64 = 0.78;
/// Bin of the grasp's distance from the object's centroid by which default entries are
/// ordered, metres (grasps within one bin are ordered by the hand-off's reach).
pub const CENTROID_BIN_M: f64 = 0.01;

/// The volume-weighted centroid of `shapes` (solid parts, uniform density), object frame.
fn centroid(shapes: &[(Pose, hitl_core::geometry::Shape)]) -> Vector3<f64> {
    use hitl_core::geometry::Shape;
    let (mut sum, mut vol) = (Vector3::zeros(), 0.0);
    for (p, sh) in shapes {
        let v = match *sh {
            Shape::Cuboid { half_extents_m: h } => 8.0 * h.x * h.y * h.z,
            Shape::Cylinder {
                radius_m,
                half_length_m,
            } => std::f64::consts::PI * radius_m * radius_m * 2.0 * half_length_m,
            Shape::Capsule {
                radius_m,
                half_length_m,
            } => {
                std::f64::consts::PI
                    * radius_m
                    * radius_m
                    * (2.0 * half_length_m + 4.0 / 3.0 * radius_m)
            }
            Shape::Sphere { radius_m } => 4.0 / 3.0 * std::f64::consts::PI * radius_m.powi(3),
        };
        sum += p.translation.vector * v;
        vol += v;
    }
    if vol > 0.0 {
        sum / vol
    } else {
        Vector3::zeros()
    }
}

/// Links that may touch a held object.
pub const TOUCH_LINKS: [&str; 3] = [
    panda::HAND_LINK,
    panda::FINGER_LINKS[0],
    panda::FINGER_LINKS[1],
];

/// A grasp: the object's pose in the TCP frame.
#[derive(Debug, Clone, PartialEq)]
pub struct GraspValue {
    /// Serial id (unique per request).
    pub id: u64,
    /// The grasped object.
    pub object: String,
    /// The object's pose in the `panda_hand_tcp` frame.
    pub tcp_t_obj: Pose,
    /// Finger opening per finger when closed on the object, metres.
    pub finger_m: f64,
    /// The constraints-file entry it came from (learned `AttachGrasp`).
    pub entry: Option<usize>,
}

/// An object pose in the robot base frame.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseValue {
    /// The object.
    pub object: String,
    /// Pose in the base frame.
    pub pose: Pose,
    /// The constraints-file entry it came from (learned `PreAttach`).
    pub entry: Option<usize>,
    /// Whether it is the observed pose (the object is there now).
    pub observed: bool,
    /// For a pre-attach pose relative to a target that a human action of the plan attaches
    /// first (the Tool Hang frame): that target and the nominal attached pose
    /// ([`Streams::nominal`]) this pose is relative to.
    pub target_at: Option<(String, Pose)>,
}

/// An arm configuration, with the pre-grasp it is approached from (grasp and place
/// configurations) or none.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfValue {
    /// Joint positions, rad.
    pub q: ArmConfig,
    /// The pre-grasp configuration ([`APPROACH_HEIGHT_M`] above), approached in a straight
    /// joint-space line.
    pub pre: Option<ArmConfig>,
    /// Objects this grasp configuration assumes moved away (attach targets that a human action
    /// moves first, [`Streams::moved_first`]): only reachable after that action (the motion
    /// into it, checked against the whole scene, fails before it).
    pub assumes_gone: Vec<String>,
    /// Objects this configuration assumes at other poses than observed: a hand-off onto a
    /// target that a human action of the plan attaches first, at the nominal attached pose
    /// it is relative to ([`PoseValue::target_at`]); only reached after that action.
    pub assumes_moved: Vec<(String, Pose)>,
}

/// How a trajectory segment is checked.
#[derive(Debug, Clone, PartialEq)]
pub enum SegmentKind {
    /// Hand empty, fingers open, against the whole scene.
    Free,
    /// Carrying `object` (attached with its grasp), against the scene without it.
    Holding,
    /// The straight lift off (or descent onto) a support while holding: the robot only, with
    /// the fingers closed on the object, against the scene without it (the object leaves or
    /// reaches contact with its support on this segment).
    Lift,
}

/// A piece of a trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// Waypoints (straight joint-space lines between them).
    pub path: Vec<ArmConfig>,
    /// How it was checked.
    pub kind: SegmentKind,
    /// Objects left out of the scene it was checked in (from a configuration that assumes
    /// them moved away, [`ConfValue::assumes_gone`]).
    pub assumes_gone: Vec<String>,
    /// Objects at other poses than observed in the scene it was checked in (a motion into a
    /// configuration that assumes them there, [`ConfValue::assumes_moved`]).
    pub assumes_moved: Vec<(String, Pose)>,
}

/// A trajectory: its segments, and what is held.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajValue {
    /// Segments in order; each starts where the previous ends.
    pub segments: Vec<Segment>,
    /// The held object's grasp, for holding motions.
    pub held: Option<Arc<GraspValue>>,
}

impl TrajValue {
    /// Every waypoint in order, without repeats.
    pub fn waypoints(&self) -> Vec<ArmConfig> {
        let mut out: Vec<ArmConfig> = Vec::new();
        for s in &self.segments {
            for q in &s.path {
                if out.last().is_none_or(|l| distance(l, q) > 1e-12) {
                    out.push(*q);
                }
            }
        }
        out
    }
}

/// A continuous value of the planner.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// A grasp.
    Grasp(Arc<GraspValue>),
    /// An object pose.
    Pose(Arc<PoseValue>),
    /// A configuration.
    Conf(Arc<ConfValue>),
    /// A trajectory.
    Traj(Arc<TrajValue>),
}

fn hash_str(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Objects at other poses than observed, with those poses (base frame).
pub type Moved = Vec<(String, Pose)>;

/// The streams of one request.
pub(crate) struct Streams<'a> {
    pub task: &'a TaskDef,
    pub motion: &'a PandaMotion,
    pub constraints: &'a Constraints,
    pub scene: &'a Scene,
    pub seed: u64,
    pub deadline: Instant,
    pub named: HashMap<String, Value>,
    next_id: u64,
    held_worlds: HashMap<u64, Arc<CollisionWorld>>,
    without_worlds: HashMap<String, Arc<CollisionWorld>>,
    /// Held worlds with objects moved ([`Streams::held_world_moved`]): grasp id, the moved
    /// objects and the world.
    moved_worlds: Vec<(u64, Moved, Arc<CollisionWorld>)>,
    grasp_cache: HashMap<String, Vec<(Pose, f64)>>,
    open_config: Vec<f64>,
    /// Calls and failures per stream.
    pub counts: std::collections::BTreeMap<String, (u32, u32)>,
    /// Placements sampled so far (an object may be put there by the plan).
    placements: Vec<(String, Pose)>,
    /// Nominal attached poses (base frame) of objects that are attach targets and are
    /// themselves attached by an earlier human action of the plan.
    pub nominal: HashMap<String, Vec<Pose>>,
    /// The open hand's spheres in the TCP frame ([`super::grasps::open_hand_spheres_in_tcp`]).
    pub hand_in_tcp: Vec<hitl_core::geometry::Sphere>,
    /// Per object, the attach targets that a human action moves before the object's own
    /// attach (the target of `Attached(o, t)` when `t` is itself attached first).
    pub moved_first: HashMap<String, Vec<String>>,
    /// The order of each object's constraint entries (computed on first use).
    entry_orders: HashMap<String, Vec<usize>>,
    /// Per object of [`Streams::nominal`] whose own hand-off turns [`Streams::prune_nominal`]
    /// cut: every nominal attached pose (base frame) and whether the object may be handed
    /// over at that turn.
    nominal_usable: HashMap<String, (Vec<Pose>, Vec<bool>)>,
    /// Per object, default entries that [`Streams::prune_nominal`] found a hand-off for,
    /// tried first.
    preferred_entries: HashMap<String, Vec<usize>>,
    /// The hand-off configurations [`Streams::prune_nominal`] found, per (object, default
    /// entry): the object's pose there, the grasp (TCP in the object frame) and the
    /// configuration (the first
    /// `pre-attach-kinematics` call on that entry returns it).
    probed_handoffs: HashMap<(String, usize), (Pose, Pose, ArmConfig)>,
    /// Remarks for the plan's message (e.g. a hand-off that may need another replan).
    pub notes: Vec<String>,
    /// Pending attaches `(o, t)` whose target a human action attached already (the tool
    /// onto the inserted frame): [`Streams::probe_onto_attached`] looks for their hand-off.
    pub onto_attached: Vec<(String, String)>,
}

/// A hand-off of an attach target itself found by [`Streams::prune_nominal`].
#[derive(Debug, Clone)]
struct OwnHandoff {
    entry: usize,
    /// The object's pose at the hand-off (base frame).
    pre: Pose,
    /// The grasp, TCP in the object frame.
    grasp: Pose,
    q: ArmConfig,
}

/// Entries of a dependent object's constraints tried per nominal attached pose of its
/// target by [`Streams::prune_nominal`] (in the planner's own entry order).
const NOMINAL_PROBE_ENTRIES: usize = 8;

/// Entries of an attach target's own default constraints (the Tool Hang frame) tried per
/// nominal pose by [`Streams::prune_nominal`] (in the planner's entry order).
const OWN_PROBE_ENTRIES: usize = 12;

/// Entries tried by [`Streams::probe_onto_attached`] (round robin over their approach
/// directions, in the planner's entry order).
const ONTO_ATTACHED_PROBE_ENTRIES: usize = 32;

impl<'a> Streams<'a> {
    pub fn new(
        task: &'a TaskDef,
        motion: &'a PandaMotion,
        constraints: &'a Constraints,
        scene: &'a Scene,
        seed: u64,
        deadline: Instant,
    ) -> Self {
        let open_config = motion
            .panda
            .configuration(&panda::READY, OPEN_FINGER_M)
            .expect("READY is a valid configuration");
        Self {
            task,
            motion,
            constraints,
            scene,
            seed,
            deadline,
            named: HashMap::new(),
            next_id: 1,
            held_worlds: HashMap::new(),
            without_worlds: HashMap::new(),
            moved_worlds: Vec::new(),
            grasp_cache: HashMap::new(),
            open_config,
            counts: std::collections::BTreeMap::new(),
            placements: Vec::new(),
            nominal: HashMap::new(),
            hand_in_tcp: super::grasps::open_hand_spheres_in_tcp(&motion.panda, &motion.robot),
            entry_orders: HashMap::new(),
            moved_first: HashMap::new(),
            nominal_usable: HashMap::new(),
            preferred_entries: HashMap::new(),
            probed_handoffs: HashMap::new(),
            notes: Vec::new(),
            onto_attached: Vec::new(),
        }
    }

    /// Keeps, of each target's nominal attached poses ([`Streams::nominal`]: the Tool Hang
    /// frame in the stand at its four quarter turns), the turns where both hand-offs can be
    /// found, each with every check of `pre-attach-kinematics`: that of an object attached to
    /// the target later (the tool, with the frame in the stand at that turn, up to
    /// [`NOMINAL_PROBE_ENTRIES`] entries tried), and the target's own (the frame handed over
    /// above the stand at that turn, up to [`OWN_PROBE_ENTRIES`] of its default entries
    /// tried, round robin over their approach directions), probed turn by turn in the order
    /// the planner reaches them until one is found (turns not probed are kept). The target's
    /// own default entries are then only those handing it over at a kept turn
    /// ([`Streams::entry_index`]), the one the probe found first.
    ///
    /// The human inserts the object at the turn it is handed over at, and the replan after
    /// that attach starts from there: with the frame's arm pointing at or away from the robot
    /// no tool hand-off is reachable, so a plan that handed the frame over that way could
    /// never be finished (regression: the fleet harness's Tool Hang replans after the frame
    /// insertion all failed). With the stand moved and turned (Tool Hang Broad) the frame's
    /// own hand-off is often out of reach at some of the turns the tool allows (regression:
    /// pruning by the tool alone left only such turns in a third of the seeds, and every
    /// frame hand-off then failed). When no turn passes both, the target is handed over at
    /// the turns with a reachable own hand-off, the dependents' provisional hand-offs are
    /// planned against the turns where theirs is found, and the plan says that the replan
    /// after the target's attach may find none ([`Streams::notes`]); when no own hand-off is
    /// found, both use the turns the dependents allow. Nothing is cut where every turn or
    /// none passes, or the constraints are learned. The probe's hand-offs are tried first
    /// and the first `pre-attach-kinematics` call on one returns its configuration.
    pub fn prune_nominal(&mut self) {
        if !self.constraints.is_default() {
            return;
        }
        let targets: Vec<String> = self.nominal.keys().cloned().collect();
        for t in targets {
            let list = self.nominal[&t].clone();
            let dependents: Vec<String> = self
                .task
                .attachments()
                .into_iter()
                .filter(|(_, tt)| *tt == t)
                .map(|(o, _)| o)
                .collect();
            let Some(t_id) = self.scene.world.object_id(&t) else {
                continue;
            };
            // Per turn, a dependent and its entry whose hand-off is found.
            let dependent_found: Vec<Option<(String, usize)>> = (0..list.len())
                .map(|k| {
                    let mut world = self.scene.world.clone();
                    world.set_object_pose(t_id, list[k]).ok()?;
                    dependents.iter().find_map(|d| {
                        self.dependent_handoff_found(d, &t, &world, &list[k])
                            .map(|i| (d.clone(), i))
                    })
                })
                .collect();
            let dependent_ok: Vec<bool> = dependent_found.iter().map(Option::is_some).collect();
            // The target's own hand-off, turn by turn in the order its entries come in the
            // planner's order, until one is found: first where the dependent's is found;
            // elsewhere only when none of those has one. Turns not probed stay usable.
            let mut own: Vec<Option<OwnHandoff>> = vec![None; list.len()];
            let mut own_failed = vec![false; list.len()];
            if let Some(order) = self.own_handoff_order(&t) {
                let mut turns: Vec<usize> = Vec::new();
                for &i in &order {
                    if let Some(k) = self.nominal_turn(&t, i, &list) {
                        if !turns.contains(&k) {
                            turns.push(k);
                        }
                    }
                }
                for pass in [true, false] {
                    for &k in turns.iter().filter(|&&k| dependent_ok[k] == pass) {
                        own[k] = self.own_handoff_found(&t, &list, k);
                        own_failed[k] = own[k].is_none();
                        if own[k].is_some() {
                            break;
                        }
                    }
                    if own.iter().any(Option::is_some) {
                        break;
                    }
                }
            }
            let own_ok: Vec<bool> = own_failed.iter().map(|f| !f).collect();
            let both: Vec<bool> = own_ok
                .iter()
                .zip(&dependent_ok)
                .map(|(a, b)| *a && *b)
                .collect();
            // Which turns the target itself is handed over at, and which the dependents'
            // (provisional) hand-offs are planned against.
            let (own_turns, dependent_turns) = if both.iter().any(|u| *u) {
                (both.clone(), both)
            } else if own.iter().any(Option::is_some) {
                self.notes.push(format!(
                    "no hand-off of {} was found against {t} at the turns where {t} itself can be handed over; the plan after {t}'s attach is provisional and its replan may find none",
                    dependents.join(", ")
                ));
                (own_ok, dependent_ok)
            } else {
                (dependent_ok.clone(), dependent_ok)
            };
            for (k, found) in dependent_found.into_iter().enumerate() {
                if let (Some((d, i)), true) = (found, dependent_turns[k]) {
                    let first = self.preferred_entries.entry(d).or_default();
                    if !first.contains(&i) {
                        first.push(i);
                    }
                }
            }
            for (k, h) in own.into_iter().enumerate() {
                if let (Some(h), true) = (h, own_turns[k]) {
                    self.preferred_entries
                        .entry(t.clone())
                        .or_default()
                        .push(h.entry);
                    self.probed_handoffs
                        .insert((t.clone(), h.entry), (h.pre, h.grasp, h.q));
                }
            }
            let cuts = |u: &[bool]| u.iter().any(|x| *x) && !u.iter().all(|x| *x);
            if cuts(&dependent_turns) {
                let kept = list
                    .iter()
                    .zip(&dependent_turns)
                    .filter(|(_, u)| **u)
                    .map(|(p, _)| *p)
                    .collect();
                self.nominal.insert(t.clone(), kept);
            }
            if cuts(&own_turns) {
                self.nominal_usable.insert(t, (list, own_turns));
            }
        }
    }

    /// For each pending attach onto a target that a human action attached already
    /// ([`Streams::onto_attached`]: the tool onto the inserted frame), the first of the
    /// object's default entries (up to [`ONTO_ATTACHED_PROBE_ENTRIES`], round robin over
    /// their approach directions) whose hand-off passes every check of
    /// `pre-attach-kinematics` at the target's observed pose: tried first, and the first
    /// `pre-attach-kinematics` call on it returns that configuration. The first plan found
    /// such a hand-off with the target at that pose ([`Streams::prune_nominal`]), but the
    /// replan orders the entries from the observed pose, and the first ones can all fail
    /// (regression: 2 of 100 Tool Hang Broad replans after the frame's insertion spent their
    /// budget on 6 tool entries, 130 failed hand-offs).
    pub fn probe_onto_attached(&mut self) {
        if !self.constraints.is_default() {
            return;
        }
        for (o, t) in self.onto_attached.clone() {
            let (Some(ac), Some(target)) = (
                self.constraints.for_pair(&o, &t),
                self.scene.poses.get(&t).copied(),
            ) else {
                continue;
            };
            let order = self.entry_order(&o, ac.entries.len());
            let found = self.first_reachable_handoff(
                &o,
                ac,
                &target,
                &order,
                ONTO_ATTACHED_PROBE_ENTRIES,
                "handoff-probe",
            );
            if let Some(h) = found {
                self.preferred_entries
                    .entry(o.clone())
                    .or_default()
                    .push(h.entry);
                self.probed_handoffs
                    .insert((o, h.entry), (h.pre, h.grasp, h.q));
            }
        }
    }

    /// The first of `d`'s default entries (up to [`NOMINAL_PROBE_ENTRIES`] tried, in the
    /// order [`Streams::probe_onto_attached`] tries them in the replan after `t`'s attach at
    /// `pose`) whose hand-off onto `t` has a configuration (every check of
    /// `pre-attach-kinematics`) with `t` at `pose` (one of its nominal poses) in `world`.
    fn dependent_handoff_found(
        &self,
        d: &str,
        t: &str,
        world: &CollisionWorld,
        pose: &Pose,
    ) -> Option<usize> {
        let ac = self.constraints.for_pair(d, t)?;
        let order = self.entry_order_at(d, ac.entries.len(), Some(pose));
        let grasps: Vec<Pose> = order.iter().map(|&i| ac.entries[i].attach_grasp).collect();
        round_robin_by_approach(&order, &grasps)
            .into_iter()
            .take(NOMINAL_PROBE_ENTRIES)
            .find(|&i| {
                let e = &ac.entries[i];
                let g = GraspValue {
                    id: 0,
                    object: d.to_string(),
                    tcp_t_obj: e.attach_grasp,
                    finger_m: e.finger_m,
                    entry: Some(i),
                };
                held_world(self.task, world, &self.scene.joints, &g).is_some_and(|w| {
                    self.handoff_conf(
                        &w,
                        d,
                        t,
                        &g,
                        &(pose * e.pre_attach),
                        self.seed ^ hash_str(&format!("handoff-probe/{d}/{i}")),
                    )
                    .is_some()
                })
            })
    }

    /// `t`'s default entries in the planner's order (before any pruning), when `t` has
    /// default constraints onto a target with an observed pose.
    fn own_handoff_order(&self, t: &str) -> Option<Vec<usize>> {
        let ac = self.constraints.for_object(t)?;
        self.scene
            .poses
            .contains_key(&ac.target)
            .then(|| self.entry_order(t, ac.entries.len()))
    }

    /// The first of `t`'s default entries (in the planner's order, up to
    /// [`OWN_PROBE_ENTRIES`] tried) that hands it over at the turn of its `k`-th nominal pose
    /// (of `list`) with a configuration passing every check of `pre-attach-kinematics`.
    fn own_handoff_found(&self, t: &str, list: &[Pose], k: usize) -> Option<OwnHandoff> {
        let ac = self.constraints.for_object(t)?;
        let target = *self.scene.poses.get(&ac.target)?;
        let order: Vec<usize> = self
            .own_handoff_order(t)?
            .into_iter()
            .filter(|&i| self.nominal_turn(t, i, list) == Some(k))
            .collect();
        self.first_reachable_handoff(t, ac, &target, &order, OWN_PROBE_ENTRIES, "own-probe")
    }

    /// The first of `order` (entries of `ac`, `object`'s constraints, tried round robin over
    /// their approach directions, at most `take`) whose hand-off onto `ac.target` at
    /// `target` (base frame) has a configuration passing every check of
    /// `pre-attach-kinematics`; `salt` names the probe in the IK seeds.
    fn first_reachable_handoff(
        &self,
        object: &str,
        ac: &super::constraints::AttachConstraints,
        target: &Pose,
        order: &[usize],
        take: usize,
        salt: &str,
    ) -> Option<OwnHandoff> {
        let grasps: Vec<Pose> = order.iter().map(|&i| ac.entries[i].attach_grasp).collect();
        round_robin_by_approach(order, &grasps)
            .into_iter()
            .take(take)
            .find_map(|i| {
                let e = &ac.entries[i];
                let g = GraspValue {
                    id: 0,
                    object: object.to_string(),
                    tcp_t_obj: e.attach_grasp,
                    finger_m: e.finger_m,
                    entry: Some(i),
                };
                let w = held_world(self.task, &self.scene.world, &self.scene.joints, &g)?;
                let pre = target * e.pre_attach;
                let q = self.handoff_conf(
                    &w,
                    object,
                    &ac.target,
                    &g,
                    &pre,
                    self.seed ^ hash_str(&format!("{salt}/{object}/{i}")),
                )?;
                Some(OwnHandoff {
                    entry: i,
                    pre,
                    grasp: e.attach_grasp,
                    q,
                })
            })
    }

    /// The index in `list` (`object`'s nominal attached poses) of the turn that `object`'s
    /// default entry `entry` hands it over at: the nominal pose nearest in rotation to the
    /// entry's pre-attach pose.
    fn nominal_turn(&self, object: &str, entry: usize, list: &[Pose]) -> Option<usize> {
        let ac = self.constraints.for_object(object)?;
        let target = self.scene.poses.get(&ac.target)?;
        let rot = (target * ac.entries.get(entry)?.pre_attach).rotation;
        list.iter()
            .enumerate()
            .min_by(|a, b| {
                a.1.rotation
                    .angle_to(&rot)
                    .total_cmp(&b.1.rotation.angle_to(&rot))
            })
            .map(|(k, _)| k)
    }

    /// Whether `object`'s default entry `entry` hands it over at a turn that
    /// [`Streams::prune_nominal`] kept (true when nothing was cut).
    fn hands_over_usably(&self, object: &str, entry: usize) -> bool {
        let Some((list, usable)) = self.nominal_usable.get(object) else {
            return true;
        };
        self.nominal_turn(object, entry, list)
            .is_none_or(|k| usable[k])
    }

    fn id(&mut self) -> u64 {
        self.next_id += 1;
        self.next_id
    }

    fn config_with_fingers(&self, finger_m: f64) -> Vec<f64> {
        self.motion
            .panda
            .configuration(&panda::READY, finger_m.clamp(0.0, OPEN_FINGER_M))
            .expect("READY is a valid configuration")
    }

    fn checker<'w>(&self, world: &'w CollisionWorld, finger_m: f64) -> ArmCollisionChecker<'w> {
        ArmCollisionChecker::new(
            world,
            &self.motion.panda.arm,
            if finger_m >= OPEN_FINGER_M {
                self.open_config.clone()
            } else {
                self.config_with_fingers(finger_m)
            },
            0.0,
        )
        .expect("the Panda arm has 7 joints and a valid base configuration")
    }

    /// The scene without `object`.
    pub fn world_without(&mut self, object: &str) -> Arc<CollisionWorld> {
        if let Some(w) = self.without_worlds.get(object) {
            return w.clone();
        }
        let mut w = self.scene.world.clone();
        if let Some(id) = w.object_id(object) {
            w.remove_object(id).expect("not held in the scene world");
        }
        let w = Arc::new(w);
        self.without_worlds.insert(object.to_string(), w.clone());
        w
    }

    /// `world` plus a copy of every object at every placement sampled so far, except those of
    /// `except` (the held object): motions stay clear of where the plan may have put objects,
    /// since a motion stream does not know which placements an earlier action used.
    fn with_placements(
        &self,
        world: &CollisionWorld,
        except: Option<&str>,
    ) -> Option<CollisionWorld> {
        let mut w = world.clone();
        for (k, (o, pose)) in self.placements.iter().enumerate() {
            if Some(o.as_str()) == except {
                continue;
            }
            let def = self.task.object(o)?;
            w.add_object(
                &format!("{o}@placement{k}"),
                ObjectKind::Fixture,
                *pose,
                def.shapes_at(&self.scene.joints),
            )
            .ok()?;
        }
        Some(w)
    }

    /// The scene with `object` at `pose` (base frame).
    fn world_with_object_at(&self, object: &str, pose: &Pose) -> Option<CollisionWorld> {
        let mut w = self.scene.world.clone();
        match w.object_id(object) {
            Some(id) => w.set_object_pose(id, *pose).ok()?,
            None => {
                let o = self.task.object(object)?;
                w.add_object(
                    object,
                    ObjectKind::Movable,
                    *pose,
                    o.shapes_at(&self.scene.joints),
                )
                .ok()?;
            }
        }
        Some(w)
    }

    /// The scene with `g.object` attached to the TCP with `g`.
    pub fn held_world(&mut self, g: &GraspValue) -> Option<Arc<CollisionWorld>> {
        if let Some(w) = self.held_worlds.get(&g.id) {
            return Some(w.clone());
        }
        let w = Arc::new(held_world(
            self.task,
            &self.scene.world,
            &self.scene.joints,
            g,
        )?);
        self.held_worlds.insert(g.id, w.clone());
        Some(w)
    }

    /// [`Streams::held_world`] with the objects of `moved` at those poses (cached).
    fn held_world_moved(
        &mut self,
        g: &GraspValue,
        moved: &[(String, Pose)],
    ) -> Option<Arc<CollisionWorld>> {
        let held = self.held_world(g)?;
        if moved.is_empty() {
            return Some(held);
        }
        if let Some((_, _, w)) = self
            .moved_worlds
            .iter()
            .find(|(id, m, _)| *id == g.id && m.as_slice() == moved)
        {
            return Some(w.clone());
        }
        let w = Arc::new(world_moved(&held, moved)?);
        self.moved_worlds.push((g.id, moved.to_vec(), w.clone()));
        Some(w)
    }

    fn value<'v>(&'v self, r: &ObjRef<'v, Value>) -> Option<&'v Value> {
        match r {
            ObjRef::Value(v) => Some(v),
            ObjRef::Named(n) => self.named.get(*n),
        }
    }

    fn body<'v>(r: &ObjRef<'v, Value>) -> Option<&'v str> {
        match r {
            ObjRef::Named(n) => Some(n),
            ObjRef::Value(_) => None,
        }
    }

    fn grasp(&self, r: &ObjRef<'_, Value>) -> Option<Arc<GraspValue>> {
        match self.value(r)? {
            Value::Grasp(g) => Some(g.clone()),
            _ => None,
        }
    }

    fn pose(&self, r: &ObjRef<'_, Value>) -> Option<Arc<PoseValue>> {
        match self.value(r)? {
            Value::Pose(p) => Some(p.clone()),
            _ => None,
        }
    }

    fn conf(&self, r: &ObjRef<'_, Value>) -> Option<Arc<ConfValue>> {
        match self.value(r)? {
            Value::Conf(c) => Some(c.clone()),
            _ => None,
        }
    }

    /// A permutation of `0..n`, fixed for the request's seed and `key`.
    fn permutation(&self, key: &str, n: usize) -> Vec<usize> {
        let mut v: Vec<usize> = (0..n).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ hash_str(key));
        v.shuffle(&mut rng);
        v
    }

    /// Top-down grasp candidates of `object` at its current pose, in the request's order.
    fn grasps_of(&mut self, object: &str) -> &[(Pose, f64)] {
        if !self.grasp_cache.contains_key(object) {
            let list = match (self.task.object(object), self.scene.poses.get(object)) {
                (Some(o), Some(pose)) => {
                    let c = grasp_candidates(o);
                    let mut perm = self.permutation(object, c.len());
                    // Grasps whose open hand is clear of the other objects where this one is
                    // now first, then untilted ones first (stable: the seeded order within
                    // each group).
                    perm.sort_by_key(|&i| {
                        (
                            self.blocked_at_observed(object, &c[i].tcp_t_obj, None),
                            c[i].tilt_rad != 0.0,
                        )
                    });
                    let shapes = o.shapes_at(&self.scene.joints);
                    let hand = &self.hand_in_tcp;
                    perm.into_iter()
                        .map(|i| &c[i])
                        .filter(|g| (pose.rotation * g.approach_in_object()).z < TOP_DOWN_COS)
                        .filter(|g| super::grasps::clear_of_object(&shapes, hand, &g.tcp_t_obj))
                        .map(|g| (g.tcp_t_obj, g.finger_m))
                        .collect()
                }
                _ => Vec::new(),
            };
            self.grasp_cache.insert(object.to_string(), list);
        }
        &self.grasp_cache[object]
    }

    fn sample_grasp(&mut self, call: &StreamCall<'_, Value>) -> Option<Vec<Value>> {
        let o = Self::body(&call.inputs[0])?.to_string();
        let (tcp_t_obj, finger_m) = *self.grasps_of(&o).get(call.call_index as usize)?;
        let id = self.id();
        Some(vec![Value::Grasp(Arc::new(GraspValue {
            id,
            object: o,
            tcp_t_obj,
            finger_m,
            entry: None,
        }))])
    }

    /// The entry of call `call_index` of the learned samplers of `object`: a uniform draw
    /// without repeats (a seeded permutation) for a learned file; for the defaults (every
    /// pre-attach × grasp pair, none learned) the entries whose TCP would be nearest the robot
    /// base come first (a reachability heuristic: with the handle turned away the arm must
    /// reach over the target), ties in the seeded order.
    fn entry_index(&mut self, object: &str, n: usize, call_index: u32) -> Option<usize> {
        if let Some(order) = self.entry_orders.get(object) {
            return order.get(call_index as usize).copied();
        }
        let mut order = self.entry_order(object, n);
        if self.constraints.is_default() {
            order.retain(|&i| self.hands_over_usably(object, i));
            // The hand-offs the probe found first (stable: in the order above).
            if let Some(first) = self.preferred_entries.get(object) {
                order.sort_by_key(|i| !first.contains(i));
            }
        }
        let out = order.get(call_index as usize).copied();
        self.entry_orders.insert(object.to_string(), order);
        out
    }

    /// `object`'s `n` constraint entries in the order of [`Streams::entry_index`], before
    /// the turns [`Streams::prune_nominal`] cut are left out.
    fn entry_order(&self, object: &str, n: usize) -> Vec<usize> {
        self.entry_order_at(object, n, None)
    }

    /// [`Streams::entry_order`], with the target at `at` (base frame) instead of where it is
    /// observed or its nominal poses: the order a replan with the target there will use.
    fn entry_order_at(&self, object: &str, n: usize, at: Option<&Pose>) -> Vec<usize> {
        let mut order = self.permutation(&format!("entries/{object}"), n);
        if self.constraints.is_default() {
            if let Some(ac) = self.constraints.for_object(object) {
                if self.scene.poses.contains_key(&ac.target) {
                    let centroid = self.task.object(object).map_or_else(Vector3::zeros, |o| {
                        centroid(&o.shapes_at(&self.scene.joints))
                    });
                    // Grasps that cannot be picked where the object is (the open hand meets a
                    // neighbour) last.
                    let key = |i: usize| {
                        let e = &ac.entries[i];
                        let target = at.copied().unwrap_or_else(|| {
                            self.target_pose(&ac.target, &e.pre_attach, &e.attach_grasp, 0)
                                .unwrap_or_else(Pose::identity)
                        });
                        let tcp = target * e.pre_attach * e.attach_grasp.inverse();
                        // Straight grasps (the approach along an axis of the object) before
                        // tilted ones, unless their wrist is out of reach.
                        let approach = e.attach_grasp.inverse().rotation * Vector3::z();
                        let tilted = approach.amax() < 1.0 - 1e-6;
                        let wrist =
                            tcp.translation.vector - tcp.rotation * Vector3::z() * TCP_TO_WRIST_M;
                        let reach = (wrist - Vector3::new(0.0, 0.0, SHOULDER_Z_M)).norm();
                        // Then the grasp nearest the object's centroid (1 cm bins), then the
                        // hand-off nearest the robot base.
                        let off = (e.attach_grasp.inverse().translation.vector - centroid).norm();
                        (
                            // (with the target where the key has it: where a target
                            // that a human action attaches first will be by then)
                            self.blocked_at_observed(
                                object,
                                &e.attach_grasp,
                                Some((&ac.target, &target)),
                            ),
                            reach > WRIST_REACH_M,
                            tilted,
                            (off / CENTROID_BIN_M).floor() as i64,
                            (tcp.translation.vector.xy().norm() * 1e3).round() as i64,
                        )
                    };
                    order.sort_by_cached_key(|&i| key(i));
                }
            }
        }
        order
    }

    /// Whether the open hand, grasping `object` with `tcp_t_obj` where it is observed, meets
    /// another object or the table (a neighbour too close on that side: that grasp cannot
    /// pick it there), with the object of `moved`, if any, at that pose instead of where it
    /// is observed.
    fn blocked_at_observed(
        &self,
        object: &str,
        tcp_t_obj: &Pose,
        moved: Option<(&str, &Pose)>,
    ) -> bool {
        let Some(pose) = self.scene.poses.get(object) else {
            return false;
        };
        let tcp = pose * tcp_t_obj.inverse();
        let spheres: Vec<(nalgebra::Point3<f64>, f64)> = self
            .hand_in_tcp
            .iter()
            .map(|s| (tcp * s.center, s.radius_m))
            .collect();
        let base_inv = self.task.robot_base.pose().inverse();
        let table = (base_inv * self.task.table_pose(), self.task.table_shape());
        let others = self
            .task
            .objects
            .iter()
            .filter(|o| o.name != object)
            .filter_map(|o| match moved {
                Some((m, p)) if m == o.name => Some((o, p)),
                _ => self.scene.poses.get(&o.name).map(|p| (o, p)),
            })
            .flat_map(|(o, p)| {
                o.shapes_at(&self.scene.joints)
                    .into_iter()
                    .map(move |(sp, sh)| (p * sp, sh))
            })
            .chain(std::iter::once(table));
        for (sp, sh) in others {
            let inv = sp.inverse();
            if spheres
                .iter()
                .any(|(c, r)| sh.signed_distance(&(inv * c)) <= *r)
            {
                return true;
            }
        }
        false
    }

    /// The pose of an attach target that pre-attach poses are relative to: where it is
    /// now, or, for a target that a human action of the plan attaches first (the Tool Hang
    /// frame, piece 1), its `k`-th nominal attached pose ([`Streams::nominal`]) in the order
    /// of how directly the hand-off TCP (`pre` held with `grasp`) points away from the robot
    /// base. Provisional either way: the gate replans after that attach, from the pose the human
    /// left it at.
    fn target_pose(&self, target: &str, pre: &Pose, grasp: &Pose, k: usize) -> Option<Pose> {
        match self.nominal.get(target) {
            Some(list) if !list.is_empty() => {
                let mut order: Vec<&Pose> = list.iter().collect();
                // The hand pointing away from the robot base is the easiest reach.
                order.sort_by_key(|p| {
                    let tcp = **p * pre * grasp.inverse();
                    let radial = tcp.translation.vector.xy();
                    let approach = (tcp.rotation * Vector3::z()).xy();
                    -(approach.dot(&radial) / radial.norm().max(1e-9) * 1e6).round() as i64
                });
                Some(*order[k % order.len()])
            }
            _ => self.scene.poses.get(target).copied(),
        }
    }

    fn sample_attach_grasp(&mut self, call: &StreamCall<'_, Value>) -> Option<Vec<Value>> {
        let o = Self::body(&call.inputs[0])?.to_string();
        let ac = self.constraints.for_object(&o)?;
        let e = self.entry_index(&o, ac.entries.len(), call.call_index)?;
        let entry = &ac.entries[e];
        let (tcp_t_obj, finger_m) = (entry.attach_grasp, entry.finger_m);
        let id = self.id();
        Some(vec![Value::Grasp(Arc::new(GraspValue {
            id,
            object: o,
            tcp_t_obj,
            finger_m,
            entry: Some(e),
        }))])
    }

    fn sample_pre_attach(&mut self, call: &StreamCall<'_, Value>) -> Option<Vec<Value>> {
        let o = Self::body(&call.inputs[0])?;
        let t = Self::body(&call.inputs[1])?;
        let ac = self.constraints.for_pair(o, t)?;
        // Against a nominal target, calls go through its nominal poses for each entry.
        let turns = self.nominal.get(t).map_or(1, |l| l.len().max(1)) as u32;
        let e = self.entry_index(o, ac.entries.len(), call.call_index / turns)?;
        let pre = ac.entries[e].pre_attach;
        let k = (call.call_index % turns) as usize;
        let target = self.target_pose(t, &pre, &ac.entries[e].attach_grasp, k)?;
        let nominal = self.nominal.get(t).is_some_and(|l| !l.is_empty());
        Some(vec![Value::Pose(Arc::new(PoseValue {
            object: o.to_string(),
            pose: target * pre,
            entry: Some(e),
            observed: false,
            target_at: nominal.then(|| (t.to_string(), target)),
        }))])
    }

    /// A stable placement on the table: the object's current tilt, a random yaw, a random
    /// position on the table within reach, resting on the top, clear of the other objects'
    /// bounding boxes by 1 cm.
    fn sample_pose(&mut self, call: &StreamCall<'_, Value>) -> Option<Vec<Value>> {
        let o = Self::body(&call.inputs[0])?;
        let r = Self::body(&call.inputs[1])?;
        if r != TABLE {
            return None;
        }
        let def = self.task.object(o)?;
        let current = *self.scene.poses.get(o)?;
        let mut rng = ChaCha8Rng::seed_from_u64(call.seed);
        let base = self.task.robot_base.pose();
        let base_inv = base.inverse();
        for _ in 0..20 {
            let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let x = rng.random_range(0.35..0.7);
            let y = rng.random_range(-0.3..0.3);
            let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * current.rotation;
            let mut world_pose = base * Pose::from_parts(Translation3::new(x, y, 0.0), rot);
            let low = def.lowest_z_m(&world_pose, &self.scene.joints);
            world_pose.translation.z += self.task.table_top_z_m + 0.001 - low;
            let pose = base_inv * world_pose;
            if self.placement_clear(o, &pose) {
                self.placements.push((o.to_string(), pose));
                return Some(vec![Value::Pose(Arc::new(PoseValue {
                    object: o.to_string(),
                    pose,
                    entry: None,
                    observed: false,
                    target_at: None,
                }))]);
            }
        }
        None
    }

    fn placement_clear(&self, object: &str, pose: &Pose) -> bool {
        let Some(def) = self.task.object(object) else {
            return false;
        };
        let aabb = |p: &Pose, shapes: &[(Pose, hitl_core::geometry::Shape)]| {
            let mut b = hitl_core::geometry::Aabb::empty();
            for (sp, s) in shapes {
                b = b.merged(&s.aabb(&(p * sp)));
            }
            b
        };
        let mine = aabb(pose, &def.shapes_at(&self.scene.joints));
        self.task
            .objects
            .iter()
            .filter(|o| o.name != object)
            .all(|o| {
                self.scene.poses.get(&o.name).is_none_or(|p| {
                    let other = aabb(p, &o.shapes_at(&self.scene.joints));
                    !mine.intersects(&other, 0.01)
                })
            })
    }

    #[allow(clippy::too_many_arguments)] // one private helper; the arguments are the IK problem
    fn ik(
        &self,
        world: &CollisionWorld,
        finger_m: f64,
        tcp: &Pose,
        seed_q: &ArmConfig,
        rng_seed: u64,
        accept_near: Option<&ArmConfig>,
        limit_margin_rad: f64,
    ) -> Option<ArmConfig> {
        self.ik_accepting(
            world,
            finger_m,
            tcp,
            seed_q,
            rng_seed,
            accept_near,
            limit_margin_rad,
            |_| true,
        )
    }

    /// [`Streams::ik`] with a further acceptance test on each solution the solver finds (a
    /// rejected one makes it restart elsewhere).
    #[allow(clippy::too_many_arguments)] // as `ik`, plus the test
    fn ik_accepting(
        &self,
        world: &CollisionWorld,
        finger_m: f64,
        tcp: &Pose,
        seed_q: &ArmConfig,
        rng_seed: u64,
        accept_near: Option<&ArmConfig>,
        limit_margin_rad: f64,
        mut accept: impl FnMut(&ArmConfig) -> bool,
    ) -> Option<ArmConfig> {
        let mut checker = self.checker(world, finger_m);
        let mut solver = IkSolver::new(
            &self.motion.panda.arm,
            IkParams {
                rng_seed,
                max_attempts: if accept_near.is_some() { 4 } else { 12 },
                ..IkParams::default()
            },
        )
        .ok()?;
        let sol = solver
            .solve_filtered(tcp, seed_q, |q| {
                let q: ArmConfig = q.try_into().expect("7 joints");
                accept_near.is_none_or(|n| distance(n, &q) < MAX_APPROACH_RAD)
                    && self.motion.bounds.check(&q).is_ok()
                    && within_margin(&self.motion.bounds, &q, limit_margin_rad)
                    && checker.is_valid(&q)
                    && accept(&q)
            })
            .ok()?;
        sol.q.try_into().ok()
    }

    fn inverse_kinematics(&mut self, call: &StreamCall<'_, Value>) -> Option<Vec<Value>> {
        let o = Self::body(&call.inputs[0])?;
        let g = self.grasp(&call.inputs[1])?;
        let p = self.pose(&call.inputs[2])?;
        let world = if p.observed {
            self.scene.world.clone()
        } else {
            self.world_with_object_at(o, &p.pose)?
        };
        let tcp = p.pose * g.tcp_t_obj.inverse();
        let pre_tcp = Translation3::new(0.0, 0.0, APPROACH_HEIGHT_M) * tcp;
        if let Some(v) = self.grasp_conf(&world, &tcp, &pre_tcp, call.seed, Vec::new()) {
            return Some(v);
        }
        // Where the object is now, a target that a human action moves before this object's
        // own attach (Stack Three's cube A, next to cube C) may be in the way. A pick after
        // that attach is planned from a deferred configuration (provisional, replanned), so
        // it may assume the target gone; before it, the free motion into this configuration
        // ends with the approach checked against the whole scene and fails there.
        if !p.observed {
            return None;
        }
        let moved: Vec<String> = self.moved_first.get(o).cloned().unwrap_or_default();
        if moved.is_empty() {
            return None;
        }
        let w = world_minus(&world, &moved)?;
        self.grasp_conf(&w, &tcp, &pre_tcp, call.seed, moved)
    }

    /// A grasp configuration at `tcp` with its pre-grasp at `pre_tcp`, in `world`.
    fn grasp_conf(
        &self,
        world: &CollisionWorld,
        tcp: &Pose,
        pre_tcp: &Pose,
        seed: u64,
        assumes_gone: Vec<String>,
    ) -> Option<Vec<Value>> {
        // A grasp configuration is accepted only with its pre-grasp: in some IK branches the
        // pre-grasp is more than MAX_APPROACH_RAD away or the approach leaves the Cartesian
        // line, and the solver then restarts elsewhere (a retry of the stream would start
        // from the same place and find the same branch again).
        let mut pre = None;
        let q = self.ik_accepting(
            world,
            OPEN_FINGER_M,
            tcp,
            &self.scene.q0,
            seed,
            None,
            0.0,
            |q| {
                pre = self.approach(world, tcp, pre_tcp, q, seed ^ 1);
                pre.is_some()
            },
        )?;
        Some(vec![Value::Conf(Arc::new(ConfValue {
            q,
            pre: Some(pre?),
            assumes_gone,
            assumes_moved: Vec::new(),
        }))])
    }

    /// The pre-grasp of grasp configuration `q` (TCP at `tcp`): IK of `pre_tcp` near `q`, the
    /// straight joint-space approach collision-free with open fingers and close to the
    /// Cartesian line.
    fn approach(
        &self,
        world: &CollisionWorld,
        tcp: &Pose,
        pre_tcp: &Pose,
        q: &ArmConfig,
        rng_seed: u64,
    ) -> Option<ArmConfig> {
        let pre = self.ik(world, OPEN_FINGER_M, pre_tcp, q, rng_seed, Some(q), 0.0)?;
        let mut checker = self.checker(world, OPEN_FINGER_M);
        if !segment_valid(&mut checker, &pre, q, RECHECK_RESOLUTION_RAD, false) {
            return None;
        }
        let mid = crate::motion::space::interpolate(&pre, q, 0.5);
        let fk = self.motion.panda.arm.forward(&mid).ok()?;
        let want = (tcp.translation.vector + pre_tcp.translation.vector) * 0.5;
        if (fk.translation.vector - want).norm() > MAX_APPROACH_DEVIATION_M {
            return None;
        }
        Some(pre)
    }

    fn pre_attach_kinematics(&mut self, call: &StreamCall<'_, Value>) -> Option<Vec<Value>> {
        let g = self.grasp(&call.inputs[1])?;
        let p = self.pose(&call.inputs[2])?;
        // A learned grasp goes with the approach of its own demonstration. The defaults are
        // every (pre-attach, grasp) pair, so any two of their halves make an entry.
        if let (Some(a), Some(b)) = (g.entry, p.entry) {
            if a != b && !self.constraints.is_default() {
                return None;
            }
        }
        let o = Self::body(&call.inputs[0])?;
        let t = Self::body(&call.inputs[3])?;
        // The first call on an entry whose hand-off the probe found returns that.
        if let (Some(a), Some(b), 0) = (g.entry, p.entry, call.call_index) {
            if let Some((pre, grasp, q)) = self.probed_handoffs.get(&(o.to_string(), a)) {
                let same = |x: &Pose, y: &Pose| {
                    let d = hitl_core::se3::pose_distance(x, y);
                    d.position_m < 1e-9 && d.angle_rad < 1e-9
                };
                if a == b
                    && same(pre, &p.pose)
                    && same(grasp, &g.tcp_t_obj)
                    && p.target_at.is_none()
                {
                    let q = *q;
                    return Some(vec![Value::Conf(Arc::new(ConfValue {
                        q,
                        pre: None,
                        assumes_gone: Vec::new(),
                        assumes_moved: Vec::new(),
                    }))]);
                }
            }
        }
        // Onto a target that a human action attaches first, the hand-off is reached after
        // that action: against the target at the nominal pose it is relative to, not where
        // it is now (regression: a Tool Hang Broad frame lying on the table under the tool's
        // hand-off blocked every one of them, and the plan ran out of time).
        let moved: Vec<(String, Pose)> = p.target_at.iter().cloned().collect();
        let world = self.held_world_moved(&g, &moved)?;
        let q = self.handoff_conf(&world, o, t, &g, &p.pose, call.seed)?;
        Some(vec![Value::Conf(Arc::new(ConfValue {
            q,
            pre: None,
            assumes_gone: Vec::new(),
            assumes_moved: moved,
        }))])
    }

    /// A hand-off configuration holding `o` with `g` at `pre` (base frame) before its attach
    /// onto `t`, in `world` (with `o` held): IK within [`HANDOFF_LIMIT_MARGIN_RAD`] of the
    /// limits, [`HANDOFF_SELF_CLEARANCE_M`] of self-clearance, and the human's motion to the
    /// attached pose reachable from it ([`Streams::descent_reachable`]).
    fn handoff_conf(
        &self,
        world: &CollisionWorld,
        o: &str,
        t: &str,
        g: &GraspValue,
        pre: &Pose,
        seed: u64,
    ) -> Option<ArmConfig> {
        let tcp = pre * g.tcp_t_obj.inverse();
        // The operator takes over here and moves the hand by end-effector twists: a
        // configuration at a joint limit would stop the arm in some directions, and the human
        // step would fail for reasons the human cannot see (regression: Square hand-offs with
        // joint 2 within 0.003 rad of its limit were blocked on every try).
        let self_world = CollisionWorld::new(self.motion.robot.clone());
        let descent = self.handoff_descent(o, t, pre, &g.tcp_t_obj);
        self.ik_accepting(
            world,
            g.finger_m,
            &tcp,
            &self.scene.q0,
            seed,
            None,
            HANDOFF_LIMIT_MARGIN_RAD,
            |q| {
                self_clear_for_handoff(self.motion, &self_world, q, g.finger_m)
                    && self.descent_reachable(&self_world, g.finger_m, q, &descent, seed)
            },
        )
    }

    /// The TCP poses along the human's motion from the hand-off `pre` (the object's pose,
    /// held with `tcp_t_obj`) to the attached pose, every [`DESCENT_STEP_M`], where the goal
    /// gives placements (Three Piece Assembly, Tool Hang: the frame goes 21 cm down into the
    /// stand); empty otherwise. The placement is the one whose target pose, implied by
    /// `pre`, is nearest the target's observed or nominal poses.
    fn handoff_descent(&self, o: &str, t: &str, pre: &Pose, tcp_t_obj: &Pose) -> Vec<Pose> {
        let Some(list) = self.task.attach_placements(o, t) else {
            return Vec::new();
        };
        let mut known: Vec<Pose> = self.scene.poses.get(t).copied().into_iter().collect();
        if let Some(n) = self.nominal.get(t) {
            known.extend(n.iter().copied());
        }
        let score = |pl: &hitl_core::task::AttachPlacement| {
            let tp = pre * pl.pre_attach.inverse();
            known
                .iter()
                .map(|k| {
                    let d = hitl_core::se3::pose_distance(&tp, k);
                    d.position_m + 0.1 * d.angle_rad
                })
                .fold(f64::INFINITY, f64::min)
        };
        let Some(pl) = list.iter().min_by(|a, b| score(a).total_cmp(&score(b))) else {
            return Vec::new();
        };
        let attached = pre * pl.pre_attach.inverse() * pl.attached;
        let len = (attached.translation.vector - pre.translation.vector).norm();
        let n = (len / DESCENT_STEP_M).ceil().max(1.0) as usize;
        (1..=n)
            .map(|i| {
                let s = i as f64 / n as f64;
                let obj = Pose::from_parts(
                    Translation3::from(
                        pre.translation.vector.lerp(&attached.translation.vector, s),
                    ),
                    pre.rotation.slerp(&attached.rotation, s),
                );
                obj * tcp_t_obj.inverse()
            })
            .collect()
    }

    /// Whether the arm follows `descent` from `q` (IK seeded from the previous point, each
    /// close to it) within the joint limits and keeping [`DESCENT_SELF_CLEARANCE_M`] between
    /// its own links: the operator moves the hand there by twists without posture control
    /// (regression: Tool Hang frames handed over with the wrist folded (joint 6 at 0.31 rad)
    /// ended their 21 cm descent with link 5 3-8 mm into the hand, and the replan was refused).
    fn descent_reachable(
        &self,
        self_world: &CollisionWorld,
        finger_m: f64,
        q: &ArmConfig,
        descent: &[Pose],
        seed: u64,
    ) -> bool {
        let mut prev = *q;
        for (i, tcp) in descent.iter().enumerate() {
            let next = self.ik_accepting(
                self_world,
                finger_m,
                tcp,
                &prev,
                seed ^ (i as u64 + 1),
                Some(&prev),
                DESCENT_LIMIT_MARGIN_RAD,
                |qq| {
                    distance(&prev, qq) < DESCENT_MAX_STEP_RAD
                        && self_world
                            .distance(
                                &self
                                    .motion
                                    .panda
                                    .configuration(qq, finger_m)
                                    .unwrap_or_default(),
                                &mut self_world.scratch(),
                            )
                            .is_ok_and(|d| d.distance_m >= DESCENT_SELF_CLEARANCE_M)
                },
            );
            match next {
                Some(n) => prev = n,
                None => return false,
            }
        }
        true
    }

    fn rrt(
        &self,
        world: &CollisionWorld,
        finger_m: f64,
        start: &ArmConfig,
        goal: &ArmConfig,
        seed: u64,
    ) -> Option<Vec<ArmConfig>> {
        if distance(start, goal) < 1e-12 {
            return Some(vec![*start]);
        }
        let left = self
            .deadline
            .saturating_duration_since(Instant::now())
            .as_secs_f64();
        if left <= 0.0 {
            return None;
        }
        let mut checker = self.checker(world, finger_m);
        let mut planner = RrtConnect::new(
            self.motion.bounds,
            RrtConnectParams {
                seed,
                timeout_s: left.min(MOTION_TIMEOUT_S),
                ..RrtConnectParams::default()
            },
        )
        .ok()?;
        let plan = plan_and_simplify(
            &mut planner,
            &mut checker,
            start,
            &[*goal],
            &SimplifyParams::default(),
        )
        .ok()?;
        Some(plan.path)
    }

    fn plan_free_motion(&mut self, call: &StreamCall<'_, Value>) -> Option<Vec<Value>> {
        let q1 = self.conf(&call.inputs[0])?;
        let q2 = self.conf(&call.inputs[1])?;
        let start = q1.pre.unwrap_or(q1.q);
        let goal = q2.pre.unwrap_or(q2.q);
        let mut segments = Vec::new();
        if let Some(pre) = q1.pre {
            segments.push(Segment {
                path: vec![q1.q, pre],
                kind: SegmentKind::Free,
                assumes_gone: Vec::new(),
                assumes_moved: Vec::new(),
            });
        }
        let path = if self.placements.is_empty() {
            self.rrt(&self.scene.world, OPEN_FINGER_M, &start, &goal, call.seed)?
        } else {
            let w = self.with_placements(&self.scene.world, None)?;
            self.rrt(&w, OPEN_FINGER_M, &start, &goal, call.seed)?
        };
        segments.push(Segment {
            path,
            kind: SegmentKind::Free,
            assumes_gone: Vec::new(),
            assumes_moved: Vec::new(),
        });
        if let Some(pre) = q2.pre {
            segments.push(Segment {
                path: vec![pre, q2.q],
                kind: SegmentKind::Free,
                assumes_gone: Vec::new(),
                assumes_moved: Vec::new(),
            });
        }
        Some(vec![Value::Traj(Arc::new(TrajValue {
            segments,
            held: None,
        }))])
    }

    fn plan_holding_motion(&mut self, call: &StreamCall<'_, Value>) -> Option<Vec<Value>> {
        let q1 = self.conf(&call.inputs[0])?;
        let q2 = self.conf(&call.inputs[1])?;
        let o = Self::body(&call.inputs[2])?.to_string();
        let g = self.grasp(&call.inputs[3])?;
        let held = self.held_world(&g)?;
        let without = self.world_without(&o);
        let start = q1.pre.unwrap_or(q1.q);
        let goal = q2.pre.unwrap_or(q2.q);
        let mut segments = Vec::new();
        // From a pick that assumes objects moved away, the lift and the carry leave them out;
        // into a hand-off that assumes a target at its nominal attached pose (reached after
        // the human attaches it, and this object is held from before until then), the whole
        // motion has it there.
        let gone = q1.assumes_gone.clone();
        let mut moved = q1.assumes_moved.clone();
        moved.extend(q2.assumes_moved.iter().cloned());
        let held_from = world_variant(&held, &moved, &gone)?;
        let without_from = world_variant(&without, &moved, &gone)?;
        if let Some(pre) = q1.pre {
            let mut lift_checker = self.checker(&without_from, g.finger_m);
            if !segment_valid(&mut lift_checker, &q1.q, &pre, RECHECK_RESOLUTION_RAD, true) {
                return None;
            }
            segments.push(Segment {
                path: vec![q1.q, pre],
                kind: SegmentKind::Lift,
                assumes_gone: gone.clone(),
                assumes_moved: moved.clone(),
            });
        }
        let without_to = world_variant(&without, &moved, &[])?;
        if let Some(pre) = q2.pre {
            let mut lift_checker = self.checker(&without_to, g.finger_m);
            if !segment_valid(&mut lift_checker, &pre, &q2.q, RECHECK_RESOLUTION_RAD, true) {
                return None;
            }
        }
        let path = if self.placements.is_empty() {
            self.rrt(&held_from, g.finger_m, &start, &goal, call.seed)?
        } else {
            let w = self.with_placements(&held_from, Some(&o))?;
            self.rrt(&w, g.finger_m, &start, &goal, call.seed)?
        };
        segments.push(Segment {
            path,
            kind: SegmentKind::Holding,
            assumes_gone: gone,
            assumes_moved: moved.clone(),
        });
        if let Some(pre) = q2.pre {
            segments.push(Segment {
                path: vec![pre, q2.q],
                kind: SegmentKind::Lift,
                assumes_gone: Vec::new(),
                assumes_moved: moved,
            });
        }
        Some(vec![Value::Traj(Arc::new(TrajValue {
            segments,
            held: Some(g),
        }))])
    }

    fn test_safe(&mut self, call: &StreamCall<'_, Value>) -> Option<Vec<Value>> {
        let Some(Value::Traj(t)) = self.value(&call.inputs[0]).cloned() else {
            return None;
        };
        let free = self.scene.world.clone();
        for s in &t.segments {
            let ok = match (&s.kind, &t.held) {
                (SegmentKind::Free, _) => path_ok(&mut self.checker(&free, OPEN_FINGER_M), &s.path),
                (SegmentKind::Holding, Some(g)) => {
                    let held = self.held_world(g)?;
                    let w = world_variant(&held, &s.assumes_moved, &s.assumes_gone)?;
                    path_ok(&mut self.checker(&w, g.finger_m), &s.path)
                }
                (SegmentKind::Lift, Some(g)) => {
                    let without = self.world_without(&g.object);
                    let w = world_variant(&without, &s.assumes_moved, &s.assumes_gone)?;
                    path_ok(&mut self.checker(&w, g.finger_m), &s.path)
                }
                (_, None) => false,
            };
            if !ok {
                return None;
            }
        }
        Some(vec![])
    }
}

/// `world` with the objects of `moved` (those it has) at those poses.
fn world_moved(world: &CollisionWorld, moved: &[(String, Pose)]) -> Option<CollisionWorld> {
    let mut w = world.clone();
    for (name, pose) in moved {
        if let Some(id) = w.object_id(name) {
            w.set_object_pose(id, *pose).ok()?;
        }
    }
    Some(w)
}

/// `world` with the objects of `moved` at those poses and without those of `gone` that
/// `moved` does not place (gone from where they are observed, but known to be there).
fn world_variant(
    world: &Arc<CollisionWorld>,
    moved: &[(String, Pose)],
    gone: &[String],
) -> Option<Arc<CollisionWorld>> {
    let gone: Vec<String> = gone
        .iter()
        .filter(|g| !moved.iter().any(|(m, _)| m == *g))
        .cloned()
        .collect();
    if moved.is_empty() && gone.is_empty() {
        return Some(world.clone());
    }
    Some(Arc::new(world_minus(&world_moved(world, moved)?, &gone)?))
}

/// `world` without the objects named in `gone` (those it has).
fn world_minus(world: &CollisionWorld, gone: &[String]) -> Option<CollisionWorld> {
    let mut w = world.clone();
    for name in gone {
        if let Some(id) = w.object_id(name) {
            w.remove_object(id).ok()?;
        }
    }
    Some(w)
}

/// Whether every waypoint and segment of `path` is valid at [`RECHECK_RESOLUTION_RAD`].
pub fn path_ok<C: ValidityChecker>(checker: &mut C, path: &[ArmConfig]) -> bool {
    crate::motion::space::path_valid(checker, path, RECHECK_RESOLUTION_RAD)
}

/// `scene` with `g.object` attached to the TCP with `g` (added first if the scene lacks it).
pub fn held_world(
    task: &TaskDef,
    scene: &CollisionWorld,
    joints: &std::collections::BTreeMap<String, f64>,
    g: &GraspValue,
) -> Option<CollisionWorld> {
    let mut w = scene.clone();
    let id = match w.object_id(&g.object) {
        Some(id) => id,
        None => {
            let o = task.object(&g.object)?;
            if o.role != ObjectRole::Movable {
                return None;
            }
            w.add_object(
                &g.object,
                ObjectKind::Movable,
                Pose::identity(),
                o.shapes_at(joints),
            )
            .ok()?
        }
    };
    for tol in HELD_COVER_M {
        let mut attached = w.clone();
        if attached
            .attach(
                id,
                panda::TCP_LINK,
                g.tcp_t_obj,
                &TOUCH_LINKS,
                tol,
                HELD_MAX_SPHERES,
            )
            .is_ok()
        {
            return Some(attached);
        }
    }
    None
}

impl StreamEvaluator for Streams<'_> {
    type Value = Value;

    fn evaluate(&mut self, call: &StreamCall<'_, Value>) -> StreamResult<Value> {
        if Instant::now() >= self.deadline {
            return StreamResult::Failure;
        }
        let out = match call.stream {
            "sample-grasp" => self.sample_grasp(call),
            "sample-attach-grasp" => self.sample_attach_grasp(call),
            "sample-pose" => self.sample_pose(call),
            "sample-pre-attach" => self.sample_pre_attach(call),
            "inverse-kinematics" => self.inverse_kinematics(call),
            "pre-attach-kinematics" => self.pre_attach_kinematics(call),
            "plan-free-motion" => self.plan_free_motion(call),
            "plan-holding-motion" => self.plan_holding_motion(call),
            "test-safe" => self.test_safe(call),
            _ => None,
        };
        let c = self.counts.entry(call.stream.to_string()).or_default();
        c.0 += 1;
        if out.is_none() {
            c.1 += 1;
        }
        match out {
            Some(v) => StreamResult::Success(v),
            None => StreamResult::Failure,
        }
    }

    fn expected_time_s(&self, stream: &str) -> f64 {
        match stream {
            "plan-free-motion" | "plan-holding-motion" => 1e-3,
            "inverse-kinematics" | "pre-attach-kinematics" => 2e-4,
            "test-safe" => 1e-4,
            _ => 1e-5,
        }
    }
}

/// Margin from every joint limit that a hand-off configuration (where the operator or policy
/// takes over with end-effector twists) keeps, rad.
pub const HANDOFF_LIMIT_MARGIN_RAD: f64 = 0.3;

/// Clearance between the robot's own links (its collision spheres, the self-checked pairs)
/// that a hand-off configuration keeps, m. The operator's twists move the arm without
/// posture control, so a hand-off with the wrist folded against link 5 ends the human step
/// with the arm in self-collision, and the replan from there is refused as penetrating
/// (regression: Tool Hang frames handed over with their arm sideways, link 5 3-8 mm into the
/// hand after the insertion).
pub const HANDOFF_SELF_CLEARANCE_M: f64 = 0.01;

/// Spacing of the checked points of the human's motion after a hand-off, m.
pub const DESCENT_STEP_M: f64 = 0.02;
/// Self-clearance kept along the human's motion after a hand-off, m.
pub const DESCENT_SELF_CLEARANCE_M: f64 = 0.005;
/// Joint-limit margin kept along the human's motion after a hand-off, rad.
pub const DESCENT_LIMIT_MARGIN_RAD: f64 = 0.05;
/// Largest joint-space step between consecutive checked points of that motion, rad.
pub const DESCENT_MAX_STEP_RAD: f64 = 0.3;

/// Whether the arm at `q` (fingers at `finger_m`) keeps [`HANDOFF_SELF_CLEARANCE_M`] between
/// its own links.
pub fn self_clear_for_handoff(
    motion: &PandaMotion,
    self_world: &CollisionWorld,
    q: &ArmConfig,
    finger_m: f64,
) -> bool {
    let Ok(full) = motion.panda.configuration(q, finger_m) else {
        return false;
    };
    let mut scratch = self_world.scratch();
    self_world
        .distance(&full, &mut scratch)
        .is_ok_and(|d| d.distance_m >= HANDOFF_SELF_CLEARANCE_M)
}

/// `items` (each with its grasp, TCP in the object frame, in `grasps`) reordered round robin
/// over their approach directions in the object frame: the first of each direction (in the
/// order of their first appearance), then the second of each, and so on. The grasps along
/// one direction tend to succeed or fail together (the Tool Hang frame's straight grip
/// grasps at some turns of Broad's stand, the first 28 in the planner's order), so a probe
/// of a few entries tries every direction first.
fn round_robin_by_approach(items: &[usize], grasps: &[Pose]) -> Vec<usize> {
    let mut groups: Vec<(Vector3<f64>, Vec<usize>)> = Vec::new();
    for (&i, g) in items.iter().zip(grasps) {
        let approach = g.inverse().rotation * Vector3::z();
        match groups
            .iter_mut()
            .find(|(a, _)| a.dot(&approach) > APPROACH_GROUP_COS)
        {
            Some((_, list)) => list.push(i),
            None => groups.push((approach, vec![i])),
        }
    }
    let longest = groups.iter().map(|(_, l)| l.len()).max().unwrap_or(0);
    (0..longest)
        .flat_map(|r| groups.iter().filter_map(move |(_, l)| l.get(r).copied()))
        .collect()
}

/// Cosine above which two approach directions count as one for [`round_robin_by_approach`]
/// (about 8°).
const APPROACH_GROUP_COS: f64 = 0.99;

/// Whether every joint of `q` is at least `margin_rad` inside `bounds`.
fn within_margin(
    bounds: &crate::motion::space::JointBounds,
    q: &ArmConfig,
    margin_rad: f64,
) -> bool {
    q.iter()
        .zip(bounds.lower.iter().zip(bounds.upper.iter()))
        .all(|(&v, (&lo, &hi))| v >= lo + margin_rad && v <= hi - margin_rad)
}
