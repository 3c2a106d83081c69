//! Task and motion planning of a task from an observed state: the `hitl_core` task
//! definition becomes a PDDL problem over the paper's domain, the Rust streams
//! ([`streams`]) are bound to the symbolic planner (`tamp_symbolic`), and the plan comes back
//! as actions with joint trajectories, gripper commands and expected effects.
//!
//! ```no_run
//! use tamp_planner::tamp::{Observation, PlanOptions, TampPlanner};
//! let planner = TampPlanner::new(None).unwrap();
//! let task = hitl_core::task::builtin("square").unwrap().unwrap();
//! let obs = Observation::from_initial_state(&task, &task.sample_initial_state(3).unwrap());
//! let plan = planner.plan("square", &obs, &PlanOptions::default()).unwrap();
//! for step in &plan.steps { println!("{} {:?}", step.name, step.args); }
//! ```

pub mod constraints;
pub mod grasps;
pub mod problem;
pub mod streams;
pub mod validate;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use hitl_core::collision::{Body, CollisionWorld};
use hitl_core::panda;
use hitl_core::se3::Pose;
use hitl_core::task::{ObjectRole, TaskDef, WorldState, TABLE};
use tamp_symbolic::{
    parse_domain, parse_problem, parse_streams, solve, Arg, Domain, PlanLiteral, PlannerConfig,
    Problem, Solution, Stream, TampProblem,
};

use crate::motion::{time_parameterize, ArmConfig, JointTrajectory, PandaMotion, TimingLimits};
pub use constraints::{load_constraints, Constraints, ConstraintsError};
pub use streams::{ConfValue, GraspValue, PoseValue, Segment, SegmentKind, TrajValue, Value};

/// The paper's domain (`symbolic/pddl/domain.pddl`).
pub const DOMAIN_PDDL: &str = include_str!("../../symbolic/pddl/domain.pddl");
/// The stream declarations (`symbolic/pddl/stream.pddl`).
pub const STREAM_PDDL: &str = include_str!("../../symbolic/pddl/stream.pddl");

/// Tolerance on joint limits and finger range in a request, rad / m (joint states at a limit
/// may read slightly beyond it).
pub const LIMIT_TOLERANCE: f64 = 1e-3;
/// Penetration accepted in the observed state before it counts as in collision, metres
/// (the simulator allows 1 mm contact; estimates are noisier).
pub const STATE_PENETRATION_TOLERANCE_M: f64 = 0.002;

/// A held grasp within this distance of an attach grasp of the constraints counts as one, m.
pub const HELD_GRASP_MATCH_M: f64 = 0.01;
/// A held grasp within this angle of an attach grasp of the constraints counts as one, rad.
pub const HELD_GRASP_MATCH_RAD: f64 = 0.1;

/// An object held in the hand.
#[derive(Debug, Clone, PartialEq)]
pub struct HeldObject {
    /// Task object name.
    pub object: String,
    /// The object's pose in the `panda_hand_tcp` frame.
    pub grasp: Pose,
}

/// The name of the step that opens an empty hand's closed fingers before the first motion
/// (not an action of the PDDL domain; see [`TaskPlan::steps`]).
pub const RELEASE_STEP: &str = "release";

/// Fingers closed by more than this (from fully open, each finger) with nothing held make a
/// plan start with [`RELEASE_STEP`], m.
pub const RELEASE_FINGER_MARGIN_M: f64 = 0.002;

/// Whether a plan from `obs` starts with [`RELEASE_STEP`]: nothing held, the fingers closed
/// by more than [`RELEASE_FINGER_MARGIN_M`].
fn releases_first(obs: &Observation) -> bool {
    obs.held.is_none() && obs.finger_m < grasps::OPEN_FINGER_M - RELEASE_FINGER_MARGIN_M
}

/// The observed state of a request, in the robot base frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// Arm joint positions (`panda_joint1` … `panda_joint7`), rad.
    pub arm_q: ArmConfig,
    /// Opening of each finger, metres (0 … 0.04).
    pub finger_m: f64,
    /// Object poses by task name (base frame). Fixtures with a fixed pose in the task may be
    /// left out; every other object must be given (the held one may be).
    pub objects: BTreeMap<String, Pose>,
    /// The held object, if any.
    pub held: Option<HeldObject>,
    /// `Attached(object, target)` literals that hold now.
    pub attached: Vec<(String, String)>,
    /// Observed positions of the task's articulated joints (the Coffee lid's `lid_hinge`),
    /// rad; a joint not given is taken at its initial position.
    pub joints: BTreeMap<String, f64>,
}

impl Observation {
    /// The state right after a reset: the arm at READY with the gripper open, the objects of
    /// a world-frame `state` (e.g. [`TaskDef::sample_initial_state`]) in the base frame.
    pub fn from_initial_state(task: &TaskDef, state: &WorldState) -> Self {
        let base_inv = task.robot_base.pose().inverse();
        Self {
            arm_q: panda::READY,
            finger_m: grasps::OPEN_FINGER_M,
            objects: state
                .poses
                .iter()
                .filter(|(n, _)| n.as_str() != TABLE)
                .map(|(n, p)| (n.clone(), base_inv * p))
                .collect(),
            held: None,
            attached: Vec::new(),
            joints: state.joints.clone(),
        }
    }
}

/// Options of one request.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanOptions {
    /// Wall-clock budget, seconds.
    pub time_budget_s: f64,
    /// Seed of every sampler.
    pub seed: u64,
    /// Trajectory sampling rate, Hz.
    pub control_rate_hz: f64,
    /// Fraction of the joint velocity limits used by trajectories, (0, 1].
    pub velocity_scaling: f64,
    /// Fraction of the joint acceleration limits used by trajectories, (0, 1].
    pub acceleration_scaling: f64,
}

impl Default for PlanOptions {
    /// 2 s, seed 0, 20 Hz, half the velocity and acceleration limits.
    fn default() -> Self {
        Self {
            time_budget_s: 2.0,
            seed: 0,
            control_rate_hz: crate::motion::DEFAULT_CONTROL_RATE_HZ,
            velocity_scaling: 0.5,
            acceleration_scaling: 0.5,
        }
    }
}

/// What to do with the gripper after an action's trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GripperAfter {
    /// Leave it.
    Unchanged,
    /// Open it (command −1).
    Open,
    /// Close it (command +1).
    Close,
}

/// One action of a plan, ready to execute.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanStep {
    /// Action name as in the domain (`move`, `move-holding`, `pick`, `place`, `attach`).
    pub name: String,
    /// Argument symbols in parameter order (object names, `#…` sampled values, `^…`
    /// deferred values).
    pub args: Vec<String>,
    /// A human action.
    pub is_human: bool,
    /// Some argument is deferred: the action is a placeholder until replanning.
    pub deferred: bool,
    /// The arm trajectory of a motion action (none for other actions and deferred motions).
    pub trajectory: Option<JointTrajectory>,
    /// Gripper command after the trajectory.
    pub gripper_after: GripperAfter,
    /// Expected effects.
    pub effects: Vec<PlanLiteral>,
    /// The executor must replan after this action (human actions).
    pub replan_after: bool,
}

/// How a request ended (errors aside).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlanStatus {
    /// A plan was found.
    Solved,
    /// The goal holds already.
    GoalAlreadySatisfied,
    /// No plan within the budget.
    NoPlan,
}

/// The answer to a request.
#[derive(Debug, Clone)]
pub struct TaskPlan {
    /// Outcome.
    pub status: PlanStatus,
    /// What happened, for a user.
    pub message: String,
    /// Actions in order (empty unless solved); a plan from an empty hand with closed fingers
    /// starts with [`RELEASE_STEP`], which opens them (no trajectory, effect `Empty`).
    pub steps: Vec<PlanStep>,
    /// Whole request, seconds.
    pub planning_time_s: f64,
    /// Symbolic search, seconds.
    pub search_time_s: f64,
    /// Stream evaluation, seconds.
    pub stream_time_s: f64,
    /// Adaptive-loop iterations.
    pub iterations: u32,
    /// Stream calls.
    pub stream_evaluations: u32,
    /// The documented default constraints were used (no learned file).
    pub used_default_constraints: bool,
    /// Calls and failures per stream.
    pub stream_counts: BTreeMap<String, (u32, u32)>,
    /// The symbolic solution (for validation), when solved.
    pub solution: Option<Solution<Value>>,
    /// The generated problem.
    pub problem: Problem,
    /// The generated problem's text.
    pub problem_text: String,
}

/// Why a request is invalid (the node's INVALID_REQUEST) or could not be served.
#[derive(Debug, thiserror::Error)]
pub enum RequestError {
    /// No such task.
    #[error("unknown task {task:?}; known tasks: {known}")]
    UnknownTask {
        /// Requested.
        task: String,
        /// Shipped task names.
        known: String,
    },
    /// An object the task does not have.
    #[error("task {task:?} has no object {object:?} (objects: {known})")]
    UnknownObject {
        /// Task.
        task: String,
        /// Requested name.
        object: String,
        /// The task's objects.
        known: String,
    },
    /// A joint position for a joint the task does not have.
    #[error("task {task:?} has no articulated joint {joint:?} (joints: {known})")]
    UnknownJoint {
        /// The task.
        task: String,
        /// The joint named.
        joint: String,
        /// The task's joints.
        known: String,
    },
    /// An object whose pose is needed is missing.
    #[error("the state has no pose for {object:?}, which task {task:?} needs")]
    MissingObject {
        /// Task.
        task: String,
        /// Object.
        object: String,
    },
    /// A non-finite number.
    #[error("{what} is not finite")]
    NonFinite {
        /// Which value.
        what: String,
    },
    /// A value outside its limits.
    #[error("{what} = {value} is outside its limits [{lower}, {upper}]")]
    OutOfLimits {
        /// Which value.
        what: String,
        /// Its value.
        value: f64,
        /// Lower limit.
        lower: f64,
        /// Upper limit.
        upper: f64,
    },
    /// The held object cannot be held.
    #[error("held object {object:?}: {reason}")]
    BadHeld {
        /// Object.
        object: String,
        /// Why.
        reason: String,
    },
    /// An attached literal the task does not have.
    #[error("Attached({object}, {target}) is not a goal of task {task:?} (attach goals: {known})")]
    BadAttached {
        /// Task.
        task: String,
        /// Object.
        object: String,
        /// Target.
        target: String,
        /// The task's attach goals.
        known: String,
    },
    /// The robot collides in the observed state.
    #[error("the observed state is in collision: {a} penetrates {b} by {depth_mm:.1} mm")]
    InCollision {
        /// One body.
        a: String,
        /// The other.
        b: String,
        /// Penetration, mm.
        depth_mm: f64,
    },
    /// Bad options.
    #[error("invalid option {what}: {reason}")]
    BadOption {
        /// Option.
        what: &'static str,
        /// Why.
        reason: String,
    },
    /// The task's constraints file is invalid.
    #[error(transparent)]
    Constraints(#[from] ConstraintsError),
    /// The task could not be set up (a broken task file or problem generation).
    #[error("cannot set up task {task:?}: {reason}")]
    Setup {
        /// Task.
        task: String,
        /// Why.
        reason: String,
    },
}

/// Errors creating a [`TampPlanner`].
#[derive(Debug, thiserror::Error)]
pub enum PlannerSetupError {
    /// The Panda could not be loaded.
    #[error(transparent)]
    Motion(#[from] crate::motion::SetupError),
    /// The domain or stream file does not parse.
    #[error(transparent)]
    Parse(#[from] tamp_symbolic::ParseError),
}

/// The observed scene of a request in the robot base frame.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Every object at its observed pose except the held one (plus the table).
    pub world: CollisionWorld,
    /// Base-frame poses of every object (the held one at the TCP times its grasp).
    pub poses: BTreeMap<String, Pose>,
    /// Articulated joints (task initial positions).
    pub joints: BTreeMap<String, f64>,
    /// The observed arm configuration.
    pub q0: ArmConfig,
}

/// The planner: the Panda, the domain and streams, the constraints directory. Shareable
/// between threads (each request builds its own scene and streams).
#[derive(Debug, Clone)]
pub struct TampPlanner {
    motion: PandaMotion,
    domain: Domain,
    streams: Vec<Stream>,
    constraints_dir: Option<PathBuf>,
    /// Lower-case predicate name → its spelling in the domain file (the parser folds case;
    /// plans report predicates as the domain spells them, e.g. `Attached`).
    spelling: BTreeMap<String, String>,
}

/// Every `(Name` in `text` whose name has an upper-case letter, by its lower-case form.
fn predicate_spelling(text: &str) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    for chunk in text.split('(').skip(1) {
        let name: String = chunk
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '-' || *c == '_')
            .collect();
        if name.chars().any(char::is_uppercase) {
            out.entry(name.to_lowercase()).or_insert(name);
        }
    }
    out
}

/// Largest distance of an object (each coordinate) from the robot base a request may give,
/// m: the Panda reaches 0.855 m, a scene's fixtures lie within a few metres. A pose beyond it
/// (1e300 from a broken estimate) is INVALID_REQUEST at once instead of a search that spends
/// the whole budget.
pub const MAX_OBJECT_COORDINATE_M: f64 = 10.0;

fn finite_pose(p: &Pose) -> bool {
    p.translation.vector.iter().all(|v| v.is_finite())
        && p.rotation.coords.iter().all(|v| v.is_finite())
}

impl TampPlanner {
    /// A planner reading learned constraints from `<constraints_dir>/<task>.json` (defaults
    /// when `None` or the file is missing).
    pub fn new(constraints_dir: Option<PathBuf>) -> Result<Self, PlannerSetupError> {
        let domain = parse_domain("domain.pddl", DOMAIN_PDDL)?;
        let streams = parse_streams("stream.pddl", STREAM_PDDL, &domain)?;
        Ok(Self {
            motion: PandaMotion::new(2.0 * grasps::OPEN_FINGER_M)?,
            domain,
            streams,
            constraints_dir,
            spelling: predicate_spelling(DOMAIN_PDDL),
        })
    }

    /// The Panda set-up used for motion planning.
    pub fn motion(&self) -> &PandaMotion {
        &self.motion
    }

    /// The parsed domain.
    pub fn domain(&self) -> &Domain {
        &self.domain
    }

    /// The arm joint names of every trajectory.
    pub fn joint_names(&self) -> Vec<String> {
        self.motion.joint_names()
    }

    /// Loads a shipped task.
    pub fn task(&self, name: &str) -> Result<TaskDef, RequestError> {
        match hitl_core::task::builtin(name) {
            Some(Ok(t)) => Ok(t),
            Some(Err(e)) => Err(RequestError::Setup {
                task: name.to_string(),
                reason: e.to_string(),
            }),
            None => Err(RequestError::UnknownTask {
                task: name.to_string(),
                known: hitl_core::task::BUILTIN_TASK_FILES
                    .iter()
                    .map(|(f, _)| f.trim_end_matches(".toml"))
                    .collect::<Vec<_>>()
                    .join(", "),
            }),
        }
    }

    /// Validates `obs` for `task` and builds its scene.
    pub fn scene(&self, task: &TaskDef, obs: &Observation) -> Result<Scene, RequestError> {
        let known = || {
            task.objects
                .iter()
                .map(|o| o.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        };
        // Arm and fingers.
        let b = &self.motion.bounds;
        let mut q0 = obs.arm_q;
        for (i, v) in q0.iter_mut().enumerate() {
            let name = panda::ARM_JOINTS[i];
            if !v.is_finite() {
                return Err(RequestError::NonFinite {
                    what: format!("joint {name}"),
                });
            }
            let (lo, hi) = (b.lower[i], b.upper[i]);
            if *v < lo - LIMIT_TOLERANCE || *v > hi + LIMIT_TOLERANCE {
                return Err(RequestError::OutOfLimits {
                    what: format!("joint {name}"),
                    value: *v,
                    lower: lo,
                    upper: hi,
                });
            }
            *v = v.clamp(lo, hi);
        }
        if !obs.finger_m.is_finite() {
            return Err(RequestError::NonFinite {
                what: "finger position".into(),
            });
        }
        if obs.finger_m < -LIMIT_TOLERANCE || obs.finger_m > grasps::OPEN_FINGER_M + LIMIT_TOLERANCE
        {
            return Err(RequestError::OutOfLimits {
                what: "finger position".into(),
                value: obs.finger_m,
                lower: 0.0,
                upper: grasps::OPEN_FINGER_M,
            });
        }
        // An empty hand with closed fingers is planned from, and checked, with them open: the
        // plan starts by opening them (`RELEASE_STEP`). Closed on the object the human just
        // attached (the Tool Hang frame's grip), the fingers' spheres overlap it by a few mm.
        let finger_m = if obs.held.is_none() && releases_first(obs) {
            grasps::OPEN_FINGER_M
        } else {
            obs.finger_m.clamp(0.0, grasps::OPEN_FINGER_M)
        };
        // Objects.
        for (name, pose) in &obs.objects {
            if task.object(name).is_none() {
                return Err(RequestError::UnknownObject {
                    task: task.name.clone(),
                    object: name.clone(),
                    known: known(),
                });
            }
            if !finite_pose(pose) {
                return Err(RequestError::NonFinite {
                    what: format!("pose of {name:?}"),
                });
            }
            for (axis, &v) in ["x", "y", "z"].iter().zip(pose.translation.vector.iter()) {
                if v.abs() > MAX_OBJECT_COORDINATE_M {
                    return Err(RequestError::OutOfLimits {
                        what: format!("{axis} of {name:?} (m, robot base frame)"),
                        value: v,
                        lower: -MAX_OBJECT_COORDINATE_M,
                        upper: MAX_OBJECT_COORDINATE_M,
                    });
                }
            }
        }
        let held = match &obs.held {
            None => None,
            Some(h) => {
                let o = task
                    .object(&h.object)
                    .ok_or_else(|| RequestError::UnknownObject {
                        task: task.name.clone(),
                        object: h.object.clone(),
                        known: known(),
                    })?;
                if o.role != ObjectRole::Movable {
                    return Err(RequestError::BadHeld {
                        object: h.object.clone(),
                        reason: "it is a fixture".into(),
                    });
                }
                if !finite_pose(&h.grasp) {
                    return Err(RequestError::NonFinite {
                        what: format!("grasp of {:?}", h.object),
                    });
                }
                if h.grasp.translation.vector.norm() > 0.5 {
                    return Err(RequestError::BadHeld {
                        object: h.object.clone(),
                        reason: format!(
                            "the grasp puts the object {:.2} m from the hand",
                            h.grasp.translation.vector.norm()
                        ),
                    });
                }
                Some(h)
            }
        };
        let attachments = task.attachments();
        for (o, t) in &obs.attached {
            if !attachments.iter().any(|(a, b)| a == o && b == t) {
                return Err(RequestError::BadAttached {
                    task: task.name.clone(),
                    object: o.clone(),
                    target: t.clone(),
                    known: attachments
                        .iter()
                        .map(|(a, b)| format!("Attached({a}, {b})"))
                        .collect::<Vec<_>>()
                        .join(", "),
                });
            }
            if held.is_some_and(|h| h.object == *o) {
                return Err(RequestError::BadHeld {
                    object: o.clone(),
                    reason: "it is held and attached at once".into(),
                });
            }
        }
        let base = task.robot_base.pose();
        let tcp0 = self
            .motion
            .panda
            .arm
            .forward(&q0)
            .map_err(|e| RequestError::Setup {
                task: task.name.clone(),
                reason: e.to_string(),
            })?;
        let mut poses = BTreeMap::new();
        let mut state = WorldState {
            joints: task.initial_joint_positions(),
            ..WorldState::default()
        };
        for (name, &v) in &obs.joints {
            let Some(j) = task
                .objects
                .iter()
                .flat_map(|o| o.joints.iter())
                .find(|j| j.name == *name)
            else {
                let known: Vec<String> = state.joints.keys().cloned().collect();
                return Err(RequestError::UnknownJoint {
                    task: task.name.clone(),
                    joint: name.clone(),
                    known: if known.is_empty() {
                        "none".into()
                    } else {
                        known.join(", ")
                    },
                });
            };
            if !v.is_finite() {
                return Err(RequestError::NonFinite {
                    what: format!("joint {name}"),
                });
            }
            let [lo, hi] = j.range_rad;
            if v < lo - LIMIT_TOLERANCE || v > hi + LIMIT_TOLERANCE {
                return Err(RequestError::OutOfLimits {
                    what: format!("joint {name}"),
                    value: v,
                    lower: lo,
                    upper: hi,
                });
            }
            state.joints.insert(name.clone(), v.clamp(lo, hi));
        }
        for o in &task.objects {
            let pose = if held.is_some_and(|h| h.object == o.name) {
                tcp0 * held.expect("checked").grasp
            } else if let Some(p) = obs.objects.get(&o.name) {
                *p
            } else if let (ObjectRole::Fixture, Some(p), None) = (o.role, &o.pose, &o.initial) {
                base.inverse() * p.pose()
            } else {
                return Err(RequestError::MissingObject {
                    task: task.name.clone(),
                    object: o.name.clone(),
                });
            };
            poses.insert(o.name.clone(), pose);
            state.poses.insert(o.name.clone(), base * pose);
        }
        let robot = self.motion.robot.clone();
        let mut world = CollisionWorld::new(robot);
        task.add_state_to_world(&mut world, &state)
            .map_err(|e| RequestError::Setup {
                task: task.name.clone(),
                reason: e.to_string(),
            })?;
        // The held object is not part of the static scene.
        if let Some(h) = held {
            let id = world.object_id(&h.object).expect("added above");
            world.remove_object(id).expect("not attached");
        }
        let scene = Scene {
            world,
            poses,
            joints: state.joints.clone(),
            q0,
        };
        // Collision of the observed state (the held object attached with its grasp).
        let check_world = match held {
            None => scene.world.clone(),
            Some(h) => {
                let g = GraspValue {
                    id: 0,
                    object: h.object.clone(),
                    tcp_t_obj: h.grasp,
                    finger_m,
                    entry: None,
                };
                streams::held_world(task, &scene.world, &scene.joints, &g).ok_or_else(|| {
                    RequestError::BadHeld {
                        object: h.object.clone(),
                        reason: "its shape cannot be attached to the hand".into(),
                    }
                })?
            }
        };
        let full = self
            .motion
            .panda
            .configuration(&q0, finger_m)
            .map_err(|e| RequestError::Setup {
                task: task.name.clone(),
                reason: e.to_string(),
            })?;
        let mut scratch = check_world.scratch();
        if let Some(pair) = check_world
            .first_collision(&full, -STATE_PENETRATION_TOLERANCE_M, &mut scratch)
            .map_err(|e| RequestError::Setup {
                task: task.name.clone(),
                reason: e.to_string(),
            })?
        {
            check_world.update(&full, &mut scratch).ok();
            let d = check_world.distance_updated(&scratch);
            let name = |b: Body| match b {
                Body::Link(l) => self
                    .motion
                    .robot
                    .model()
                    .links()
                    .get(l)
                    .map_or_else(|| format!("link {l}"), |k| k.name.clone()),
                Body::Object(id) | Body::Held(id) => check_world
                    .object_name(id)
                    .map_or_else(|_| "an object".to_string(), str::to_string),
            };
            return Err(RequestError::InCollision {
                a: name(pair.0),
                b: name(pair.1),
                depth_mm: -d.distance_m * 1e3,
            });
        }
        Ok(scene)
    }

    /// Plans `task_name` from `obs`.
    pub fn plan(
        &self,
        task_name: &str,
        obs: &Observation,
        opts: &PlanOptions,
    ) -> Result<TaskPlan, RequestError> {
        let t0 = Instant::now();
        if !(opts.time_budget_s.is_finite()
            && opts.time_budget_s > 0.0
            && opts.time_budget_s <= 600.0)
        {
            return Err(RequestError::BadOption {
                what: "time_budget_s",
                reason: format!("{} must be in (0, 600] s", opts.time_budget_s),
            });
        }
        if !(opts.control_rate_hz.is_finite()
            && opts.control_rate_hz >= 1.0
            && opts.control_rate_hz <= 1000.0)
        {
            return Err(RequestError::BadOption {
                what: "control_rate_hz",
                reason: format!("{} must be in [1, 1000] Hz", opts.control_rate_hz),
            });
        }
        let limits = TimingLimits::panda(
            &self.motion.panda.arm,
            opts.velocity_scaling,
            opts.acceleration_scaling,
        )
        .map_err(|e| RequestError::BadOption {
            what: "velocity/acceleration scaling",
            reason: e.to_string(),
        })?;
        let task = self.task(task_name)?;
        let scene = self.scene(&task, obs)?;
        let mut constraints = load_constraints(self.constraints_dir.as_deref(), &task)?;
        if constraints.is_default() {
            // Default attach grasps whose open hand would meet the object itself (a grid's
            // inner wall, the nut's far wall) are dropped; learned ones were demonstrated.
            let hand = grasps::open_hand_spheres_in_tcp(&self.motion.panda, &self.motion.robot);
            for ac in &mut constraints.actions {
                if let Some(o) = task.object(&ac.object) {
                    let shapes = o.shapes_at(&scene.joints);
                    ac.entries
                        .retain(|e| grasps::clear_of_object(&shapes, &hand, &e.attach_grasp));
                }
            }
            constraints.actions.retain(|ac| !ac.entries.is_empty());
        }
        let held_attach_grasp = obs.held.as_ref().is_some_and(|h| {
            constraints.for_object(&h.object).is_some_and(|ac| {
                ac.entries.iter().any(|e| {
                    let d = hitl_core::se3::pose_distance(&e.attach_grasp, &h.grasp);
                    d.position_m < HELD_GRASP_MATCH_M && d.angle_rad < HELD_GRASP_MATCH_RAD
                })
            })
        });
        let text = problem::problem_text(&task, obs, held_attach_grasp);
        let problem = parse_problem(&format!("<{} request>", task.name), &text, &self.domain)
            .map_err(|e| RequestError::Setup {
                task: task.name.clone(),
                reason: e.to_string(),
            })?;
        let deadline = t0 + Duration::from_secs_f64(opts.time_budget_s);
        let mut ev = streams::Streams::new(
            &task,
            &self.motion,
            &constraints,
            &scene,
            opts.seed,
            deadline,
        );
        // Targets that a human action of this plan attaches first (the Tool Hang frame, piece
        // 1): later pre-attach poses relative to them use their nominal attached poses.
        for (o, t) in task.attachments() {
            let pending = |a: &str, b: &str| !obs.attached.iter().any(|(x, y)| x == a && y == b);
            // `t` is attached by a human action before `o` can be.
            if pending(&o, &t)
                && task
                    .attachments()
                    .iter()
                    .any(|(a, b)| *a == t && pending(a, b))
            {
                ev.moved_first.entry(o.clone()).or_default().push(t.clone());
            }
            // `t` is attached already (the replan after the frame's insertion).
            if pending(&o, &t)
                && task
                    .attachments()
                    .iter()
                    .any(|(a, b)| *a == t && !pending(a, b))
            {
                ev.onto_attached.push((o.clone(), t.clone()));
            }
            if obs.attached.iter().any(|(a, b)| *a == o && *b == t)
                || !task.attachments().iter().any(|(_, tt)| *tt == o)
            {
                continue;
            }
            if let (Some(list), Some(tp)) = (task.attach_placements(&o, &t), scene.poses.get(&t)) {
                ev.nominal
                    .insert(o.clone(), list.iter().map(|p| tp * p.attached).collect());
            }
        }
        ev.prune_nominal();
        ev.probe_onto_attached();
        ev.named.insert(
            problem::Q0.into(),
            Value::Conf(std::sync::Arc::new(ConfValue {
                q: scene.q0,
                pre: None,
                assumes_gone: Vec::new(),
                assumes_moved: Vec::new(),
            })),
        );
        for o in &task.objects {
            if o.role != ObjectRole::Movable {
                continue;
            }
            match &obs.held {
                Some(h) if h.object == o.name => {
                    ev.named.insert(
                        problem::grasp_name(&o.name),
                        Value::Grasp(std::sync::Arc::new(GraspValue {
                            id: 1,
                            object: o.name.clone(),
                            tcp_t_obj: h.grasp,
                            finger_m: obs.finger_m.clamp(0.0, grasps::OPEN_FINGER_M),
                            entry: None,
                        })),
                    );
                }
                _ => {
                    ev.named.insert(
                        problem::pose_name(&o.name),
                        Value::Pose(std::sync::Arc::new(PoseValue {
                            object: o.name.clone(),
                            pose: scene.poses[&o.name],
                            entry: None,
                            observed: true,
                            target_at: None,
                        })),
                    );
                }
            }
        }
        let cfg = PlannerConfig {
            time_budget_s: (opts.time_budget_s - t0.elapsed().as_secs_f64()).max(1e-3),
            seed: opts.seed,
            ..PlannerConfig::default()
        };
        let tp = TampProblem {
            domain: &self.domain,
            streams: &self.streams,
            problem: &problem,
        };
        let used_default_constraints = constraints.is_default();
        let result = solve(tp, &mut ev, &cfg);
        let mut out = TaskPlan {
            status: PlanStatus::NoPlan,
            message: String::new(),
            steps: Vec::new(),
            planning_time_s: 0.0,
            search_time_s: 0.0,
            stream_time_s: 0.0,
            iterations: 0,
            stream_evaluations: 0,
            used_default_constraints,
            stream_counts: ev.counts.clone(),
            solution: None,
            problem: problem.clone(),
            problem_text: text,
        };
        match result {
            Ok(sol) => {
                out.search_time_s = sol.stats.search_s;
                out.stream_time_s = sol.stats.sampling_s;
                out.iterations = sol.stats.iterations as u32;
                out.stream_evaluations = sol.stats.stream_calls as u32;
                if sol.actions.is_empty() {
                    out.status = PlanStatus::GoalAlreadySatisfied;
                    out.message = "the goal holds already".into();
                } else {
                    match self.steps(&sol, &limits, opts.control_rate_hz) {
                        Ok(mut steps) => {
                            // The hand holds nothing but its fingers are closed: the human
                            // step ended once its effect held, with the object still in the
                            // fingers (the Tool Hang frame is `Attached` 5 cm before it is
                            // fully in, and the human lets go later). The first motion would
                            // drag it against its target (regression: every Tool Hang replan
                            // after the frame's insertion stopped on "move not reached"), so
                            // the plan opens the gripper first.
                            if releases_first(obs) && steps.first().is_some_and(|s| !s.is_human) {
                                steps.insert(0, self.release_step());
                            }
                            out.steps = steps;
                            out.status = PlanStatus::Solved;
                            out.message = format!(
                                "{} actions, {} human{}",
                                sol.actions.len(),
                                sol.actions.iter().filter(|a| a.human).count(),
                                if used_default_constraints {
                                    "; no learned constraints file, used the default PreAttach/AttachGrasp constraints"
                                } else {
                                    ""
                                }
                            );
                            for note in &ev.notes {
                                out.message.push_str("; ");
                                out.message.push_str(note);
                            }
                            out.solution = Some(sol);
                        }
                        Err(e) => {
                            out.message = format!("a planned trajectory could not be timed: {e}");
                        }
                    }
                }
            }
            Err(e) => {
                out.message = match e {
                    tamp_symbolic::PlanError::Timeout { .. } => format!(
                        "no plan within the {:.2} s budget ({e}); retry with a larger time_budget_s or another seed",
                        opts.time_budget_s
                    ),
                    tamp_symbolic::PlanError::ComplexityExhausted { .. } => format!(
                        "no plan: every stream combination up to the complexity limit failed ({e}); the state may be unreachable"
                    ),
                    tamp_symbolic::PlanError::Invalid(m) => {
                        return Err(RequestError::Setup {
                            task: task.name.clone(),
                            reason: m,
                        })
                    }
                };
            }
        }
        out.planning_time_s = t0.elapsed().as_secs_f64();
        Ok(out)
    }

    /// A leading step that opens the gripper where it stands ([`RELEASE_STEP`]: no
    /// trajectory, `Empty` as its effect; executed as a gate executes `pick`).
    fn release_step(&self) -> PlanStep {
        PlanStep {
            name: RELEASE_STEP.into(),
            args: Vec::new(),
            is_human: false,
            deferred: false,
            trajectory: None,
            gripper_after: GripperAfter::Open,
            effects: vec![PlanLiteral {
                positive: true,
                predicate: self
                    .spelling
                    .get("empty")
                    .cloned()
                    .unwrap_or_else(|| "Empty".into()),
                args: Vec::new(),
            }],
            replan_after: false,
        }
    }

    fn steps(
        &self,
        sol: &Solution<Value>,
        limits: &TimingLimits,
        rate_hz: f64,
    ) -> Result<Vec<PlanStep>, crate::motion::TimingError> {
        let names = self.joint_names();
        let mut out = Vec::new();
        for a in &sol.actions {
            let trajectory = match a.name.as_str() {
                "move" | "move-holding" => match a.args.get(1) {
                    Some(Arg::Value {
                        value: Value::Traj(t),
                        ..
                    }) => Some(time_parameterize(&t.waypoints(), &names, limits, rate_hz)?),
                    _ => None,
                },
                _ => None,
            };
            let gripper_after = match a.name.as_str() {
                "pick" => GripperAfter::Close,
                "place" => GripperAfter::Open,
                _ => GripperAfter::Unchanged,
            };
            out.push(PlanStep {
                name: a.name.clone(),
                args: a.args.iter().map(|x| x.label().to_string()).collect(),
                is_human: a.human,
                deferred: a.deferred,
                trajectory,
                gripper_after,
                effects: a
                    .effects
                    .iter()
                    .map(|l| PlanLiteral {
                        predicate: self
                            .spelling
                            .get(&l.predicate)
                            .cloned()
                            .unwrap_or_else(|| l.predicate.clone()),
                        ..l.clone()
                    })
                    .collect(),
                replan_after: a.human,
            });
        }
        Ok(out)
    }
}
