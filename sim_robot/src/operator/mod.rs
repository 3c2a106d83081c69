//! The scripted operator: a synthetic human for simulation (issue 3), sans I/O.
//!
//! Input each control period: the time, what the human sees ([`Observation`]: the TCP pose,
//! the gripper opening, the object poses, the goal literals that hold, success) and, at a
//! hand-off, the action the robot needs ([`NeededAction`]). Output: a [`Command`] (a TCP
//! twist in the base frame for `osc_controller`, a gripper value, and "segment done" once).
//! The `scripted_operator` node puts ROS around it; [`trial`] runs it against a
//! [`crate::Simulator`] directly.
//!
//! The human's behaviour:
//! - **time**: a reaction time after each hand-off, a pause between the steps of a skill,
//!   bounded speeds with a smooth profile and tremor ([`HumanModel`], see [`model`]);
//! - **skills** per task ([`skills`]): pick (over the grasp, down, close, lift; a miss is seen
//!   because the object does not come along, and retried), place (over the target, aligned,
//!   down until placed or blocked, release, retreat). A blocked insertion (the nut on the peg's
//!   rim) is seen as a stall: the human lifts a little, re-aims and tries again;
//! - **`attach`**: from TAMP's pre-contact pose the object is in the hand; the human does the
//!   place skill for the first `Attached` goal that does not hold (and picks the object up
//!   again if it fell). Done when that goal holds and the object is let go;
//! - **`full_teleop`**: from a reset, pick and place for every `Attached` goal in order until
//!   the task succeeds.
//!
//! Deterministic per seed: the same seed, task, action and observations give the same commands.

pub mod model;
pub mod skills;
pub mod trial;

use hitl_core::se3::Pose;
use hitl_core::task::TaskDef;
use nalgebra::{UnitQuaternion, Vector3};
use rand::{rngs::ChaCha8Rng, RngExt, SeedableRng};

pub use model::{HumanModel, ModelError};
pub use skills::SUPPORTED_TASKS;

use model::{normal, GoalDistance, Hand};
use skills::{hand_turn, GraspSpec, PlaceSpec, TaskSkills};

/// Errors of the scripted operator.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OperatorError {
    /// The human has no skills for this task.
    #[error("the scripted operator cannot do task {task:?} yet (it can do: {supported})")]
    UnsupportedTask {
        /// The task (and goal) asked for.
        task: String,
        /// The tasks it can do.
        supported: String,
    },
    /// A bad human-model parameter.
    #[error(transparent)]
    Model(#[from] ModelError),
}

/// What the robot needs from the human (`RobotStatus.needed_action`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NeededAction {
    /// One human step from TAMP's pre-contact pose (`attach`).
    Attach,
    /// The whole task from a reset: conventional teleoperation (`full_teleop`).
    FullTeleop,
}

impl NeededAction {
    /// From the name in `RobotStatus.needed_action`.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "attach" => Some(Self::Attach),
            "full_teleop" => Some(Self::FullTeleop),
            _ => None,
        }
    }

    /// The name in `RobotStatus.needed_action`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Attach => "attach",
            Self::FullTeleop => "full_teleop",
        }
    }
}

/// What the human sees of the robot it controls, in the robot base frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// Time of the observation, s (any clock, monotonic).
    pub time_s: f64,
    /// TCP (`panda_hand_tcp`) pose.
    pub ee_pose: Pose,
    /// Distance between the fingers (both finger joints together), m.
    pub gripper_opening_m: f64,
    /// Object poses by name.
    pub objects: std::collections::BTreeMap<String, Pose>,
    /// Goal literals that hold now, e.g. `Attached(square_nut, square_peg)`.
    pub holding: Vec<String>,
    /// Whether the task succeeded.
    pub success: bool,
}

/// What the human commands for one period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// TCP twist in the base frame: linear m/s, then angular rad/s.
    pub twist: [f64; 6],
    /// Gripper, −1 open … +1 closed.
    pub gripper: f64,
    /// True once, when the human thinks the segment is done.
    pub segment_done: bool,
}

/// The step the human is at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// No robot to control.
    Idle,
    /// Reacting to a hand-off.
    Reacting,
    /// Moving over the object to grasp.
    PreGrasp,
    /// Going down to the grasp.
    Descend,
    /// Closing the gripper.
    Close,
    /// Lifting the object.
    Lift,
    /// Turning the lifted object in the hand into the orientation it goes in with: a lying
    /// object stood up (its z turned up) where the lift left it, an object placed in a fixed
    /// orientation (the tool hung on Tool Hang's frame) turned into it on the way to its
    /// target.
    Turn,
    /// Carrying the object over its target and aligning it.
    Hover,
    /// Putting it on or in the target.
    Insert,
    /// Lifting off a blocked insertion to try again.
    BackOff,
    /// Opening the gripper.
    Release,
    /// Moving the hand away.
    Retreat,
    /// Closing a lid with the fingers.
    Push,
    /// Watching whether the goal holds.
    Check,
    /// The segment is done.
    Done,
    /// The human has no skill for what is needed (it sends nothing but zero twists).
    GaveUp,
}

/// Counts of what happened in a segment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct OperatorStats {
    /// Attempts at precise steps (grasps and insertions).
    pub attempts: u32,
    /// Of which fumbles (deliberately misaligned by the model).
    pub fumbles: u32,
    /// Insertions seen blocked and retried.
    pub blocked: u32,
    /// Grasps seen missed and retried.
    pub missed_grasps: u32,
}

/// Normalises a literal for comparison (`Attached(a,b)` = `Attached(a, b)`).
fn literal_key(s: &str) -> String {
    s.chars().filter(|c| !c.is_whitespace()).collect()
}

/// The scripted human.
#[derive(Debug)]
pub struct ScriptedOperator {
    task: TaskDef,
    skills: TaskSkills,
    model: HumanModel,
    rng: ChaCha8Rng,
    action: Option<NeededAction>,
    phase: Phase,
    phase_since_s: f64,
    hold_until_s: f64,
    now_s: f64,
    last_time_s: Option<f64>,
    hand: Hand,
    gripper: f64,
    /// The `Attached` goal worked on (object, target).
    current: Option<(String, String)>,
    /// `object⁻¹ · tcp` while the human believes it holds the object.
    grasp: Option<Pose>,
    /// Aim errors of the current attempt (base frame) and in yaw.
    aim: Vector3<f64>,
    aim_yaw: f64,
    /// Phase anchors: the TCP and object poses at the phase's start, the opening at the grip.
    tcp_at_entry: Pose,
    object_at_entry: Pose,
    grip_opening_m: f64,
    last_opening_m: f64,
    hover_dz_m: f64,
    /// Progress watch: best distance to the goal so far and when.
    best_m: f64,
    best_at_s: f64,
    done_sent: bool,
    stats: OperatorStats,
    /// Tries at the current goal's pick and place (a fumble can only be a first try).
    pick_tries: u32,
    place_tries: u32,
    /// The lid push: the next waypoint, and the hand's yaw.
    push_index: usize,
    push_yaw: f64,
    /// Before a pick with the hand not pointing down (after standing the frame up), the
    /// human first turns it down where it is, raised to a clear height: this waypoint.
    reorient: Option<Pose>,
    /// The TCP as last seen, and how fast it moved since, m/s.
    last_tcp: Option<Pose>,
    seen_speed_m_per_s: f64,
}

/// How much a grasped object may move relative to the hand before the human thinks it fell, m.
const DROP_TOLERANCE_M: f64 = 0.02;
/// Height of the pre-grasp pose over the grasp, m.
const PRE_GRASP_HEIGHT_M: f64 = 0.08;
/// How high the hand goes after letting go, m.
const RETREAT_HEIGHT_M: f64 = 0.06;
/// How far up a blocked insertion is backed off, m.
const BACK_OFF_M: f64 = 0.02;
/// A grasp with the hand tilted more than this against the object is redone, rad.
const GRASP_TILT_TOLERANCE_RAD: f64 = 0.1;
/// An object placed in a fixed orientation is turned into it on the way to this far beyond its
/// hover point along the approach and this far up, m (turned where the lift left it, over the
/// tool's place on the table, the wrist of the arm reaching out to the side runs into its
/// limits).
const TURN_OUT_M: f64 = 0.05;
/// See [`TURN_OUT_M`].
const TURN_UP_M: f64 = 0.05;
/// A hand turned back to pointing down before a pick is first raised to at least this height
/// over the robot base (the table top), m.
const REORIENT_HEIGHT_M: f64 = 0.3;
/// ... when the object to pick is farther from the TCP than this, m.
const REORIENT_MIN_DISTANCE_M: f64 = 0.15;
/// An empty grip: the fingers closed to less than this, m.
const EMPTY_GRIP_M: f64 = 0.002;

impl ScriptedOperator {
    /// A human for `task` with `model`, its randomness seeded by `seed`.
    pub fn new(task: TaskDef, model: HumanModel, seed: u64) -> Result<Self, OperatorError> {
        model.validate()?;
        let skills = TaskSkills::for_task(&task)?;
        Ok(Self {
            task,
            skills,
            model,
            rng: ChaCha8Rng::seed_from_u64(seed),
            action: None,
            phase: Phase::Idle,
            phase_since_s: 0.0,
            hold_until_s: 0.0,
            now_s: 0.0,
            last_time_s: None,
            hand: Hand::default(),
            gripper: -1.0,
            current: None,
            grasp: None,
            aim: Vector3::zeros(),
            aim_yaw: 0.0,
            tcp_at_entry: Pose::identity(),
            object_at_entry: Pose::identity(),
            grip_opening_m: 0.0,
            last_opening_m: 0.0,
            hover_dz_m: 0.0,
            best_m: f64::INFINITY,
            best_at_s: 0.0,
            done_sent: false,
            stats: OperatorStats::default(),
            pick_tries: 0,
            place_tries: 0,
            push_index: 0,
            push_yaw: 0.0,
            reorient: None,
            last_tcp: None,
            seen_speed_m_per_s: 0.0,
        })
    }

    /// The task.
    pub fn task(&self) -> &TaskDef {
        &self.task
    }

    /// The model.
    pub fn model(&self) -> &HumanModel {
        &self.model
    }

    /// Whether the human has the skills for `action` on its task: every goal (pick and place)
    /// for `full_teleop`, some goal's place for `attach`.
    pub fn supports(&self, action: NeededAction) -> bool {
        let goals = self.task.attachments();
        match action {
            NeededAction::FullTeleop => goals
                .iter()
                .all(|(o, t)| self.skills.can_pick_and_place(o, t)),
            NeededAction::Attach => goals.iter().any(|(o, t)| self.skills.place(o, t).is_some()),
        }
    }

    /// The step the human is at.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The action of the current hand-off, if the human controls a robot.
    pub fn action(&self) -> Option<NeededAction> {
        self.action
    }

    /// What happened since the last hand-off.
    pub fn stats(&self) -> OperatorStats {
        self.stats
    }

    /// The human is given a robot at `time_s` for `action`: it reacts, then works. In `attach`
    /// the object is taken to be in the hand (closed gripper) until the human sees otherwise.
    pub fn hand_off(&mut self, action: NeededAction, time_s: f64) {
        self.action = Some(action);
        self.current = None;
        self.pick_tries = 0;
        self.place_tries = 0;
        self.grasp = None;
        self.done_sent = false;
        self.stats = OperatorStats::default();
        self.hand = Hand::default();
        self.gripper = match action {
            NeededAction::Attach => 1.0,
            NeededAction::FullTeleop => -1.0,
        };
        let jitter = self.model.reaction_jitter_s;
        let reaction = self.model.reaction_time_s
            + if jitter > 0.0 {
                self.rng.random_range(-jitter..=jitter)
            } else {
                0.0
            };
        self.now_s = time_s;
        self.last_time_s = Some(time_s);
        self.enter(Phase::Reacting, time_s);
        self.hold_until_s = time_s + reaction;
    }

    /// The robot is taken away (another robot is active, or none).
    pub fn release(&mut self) {
        self.action = None;
        self.phase = Phase::Idle;
        self.hand = Hand::default();
    }

    fn enter(&mut self, phase: Phase, now_s: f64) {
        log::debug!(
            "operator: {:?} -> {phase:?} at {now_s:.2} s ({:?})",
            self.phase,
            self.current
        );
        self.phase = phase;
        self.phase_since_s = now_s;
        self.best_m = f64::INFINITY;
        self.best_at_s = now_s;
    }

    /// Enters `phase` after a short pause (the human looks and decides).
    fn next(&mut self, phase: Phase, obs: &Observation) {
        self.enter(phase, obs.time_s);
        self.tcp_at_entry = obs.ee_pose;
        if let Some(o) = self.current_object(obs) {
            self.object_at_entry = o;
        }
        self.hold_until_s = obs.time_s + self.model.pause_s;
        self.hand.stop();
    }

    fn current_object(&self, obs: &Observation) -> Option<Pose> {
        let (o, _) = self.current.as_ref()?;
        obs.objects.get(o).copied()
    }

    /// The place's anchor on the current target (where the object goes over).
    fn current_target(&self, obs: &Observation) -> Option<Pose> {
        let (_, t) = self.current.as_ref()?;
        let target = obs.objects.get(t)?;
        Some(self.place_spec()?.anchor(target))
    }

    /// The current target's own frame.
    fn current_target_frame(&self, obs: &Observation) -> Option<Pose> {
        let (_, t) = self.current.as_ref()?;
        obs.objects.get(t).copied()
    }

    fn holds(obs: &Observation, object: &str, target: &str) -> bool {
        let want = literal_key(&format!("Attached({object}, {target})"));
        obs.holding.iter().any(|l| literal_key(l) == want)
    }

    /// Draws the aim error of a new attempt at a precise step; `fumble_offset` is the
    /// misalignment of a fumble along a random horizontal direction (`None`) or a given one.
    /// Only a first try (`tries` = 0) can be a fumble, and each retry halves the aim error:
    /// after a failure the human takes more care.
    fn new_attempt(
        &mut self,
        tries: u32,
        fumble_offset_m: f64,
        fumble_direction: Option<Vector3<f64>>,
    ) {
        self.stats.attempts += 1;
        let first = tries == 0;
        let care = 0.5f64.powi(i32::try_from(tries.min(10)).unwrap_or(10));
        let sd = self.model.aim_error_m * care;
        self.aim = Vector3::new(sd * normal(&mut self.rng), sd * normal(&mut self.rng), 0.0);
        self.aim_yaw = self.model.aim_error_rad * care * normal(&mut self.rng);
        let draw: f64 = self.rng.random_range(0.0..1.0);
        if first && draw < self.model.fumble_probability {
            self.stats.fumbles += 1;
            let dir = fumble_direction.unwrap_or_else(|| {
                let a = self.rng.random_range(0.0..std::f64::consts::TAU);
                Vector3::new(a.cos(), a.sin(), 0.0)
            });
            self.aim += dir * fumble_offset_m;
        }
    }

    fn grasp_spec(&self) -> Option<GraspSpec> {
        let (o, _) = self.current.as_ref()?;
        self.skills.grasp(o).copied()
    }

    fn place_spec(&self) -> Option<PlaceSpec> {
        let (o, t) = self.current.as_ref()?;
        self.skills.place(o, t).copied()
    }

    /// Chooses what to do next: the first `Attached` goal that does not hold, picked if the
    /// object is not in the hand, then placed.
    fn plan(&mut self, obs: &Observation) {
        let action = self.action.unwrap_or(NeededAction::FullTeleop);
        let finished = match (action, &self.current) {
            (NeededAction::FullTeleop, _) => obs.success,
            (NeededAction::Attach, Some((o, t))) => Self::holds(obs, o, t) && self.grasp.is_none(),
            (NeededAction::Attach, None) => false,
        };
        if finished {
            self.next(Phase::Done, obs);
            return;
        }
        let keep_current = matches!(action, NeededAction::Attach) && self.current.is_some();
        if !keep_current {
            let next = self
                .task
                .attachments()
                .into_iter()
                .find(|(o, t)| !Self::holds(obs, o, t));
            match next {
                Some(goal) => {
                    if self.current.as_ref() != Some(&goal) {
                        self.grasp = None;
                        self.pick_tries = 0;
                        self.place_tries = 0;
                    }
                    self.current = Some(goal);
                }
                None => {
                    // Every Attached goal holds; success may need the hand to let go.
                    self.gripper = -1.0;
                    self.next(Phase::Done, obs);
                    return;
                }
            }
        }
        if self.place_spec().is_none() {
            log::warn!(
                "operator: no skill for {:?} in task {}; giving up",
                self.current,
                self.task.name
            );
            self.next(Phase::GaveUp, obs);
            return;
        }
        if self.grasp.is_none() && action == NeededAction::Attach && self.stats.attempts == 0 {
            // At a hand-off for `attach`, TAMP holds the object: believe it if the object is
            // near the hand and the fingers are not shut.
            if let Some(o) = self.current_object(obs) {
                let rel = o.inverse() * obs.ee_pose;
                if rel.translation.vector.norm() < 0.15 && obs.gripper_opening_m > EMPTY_GRIP_M {
                    self.grasp = Some(rel);
                    self.grip_opening_m = obs.gripper_opening_m;
                }
            }
        }
        let can_pick = self.grasp_spec().is_some_and(|g| g.from_rest);
        if self.grasp.is_none() && !can_pick && !self.object_placed(obs) {
            log::warn!(
                "operator: cannot pick {:?} in task {}; giving up",
                self.current,
                self.task.name
            );
            self.next(Phase::GaveUp, obs);
            return;
        }
        let has_lid = self
            .place_spec()
            .is_some_and(|p| !p.lid_push_path_in_target.is_empty());
        if self.grasp.is_some() {
            self.start_hover(obs);
        } else if has_lid && self.object_placed(obs) {
            self.start_push(obs);
        } else {
            self.start_pick(obs);
        }
    }

    /// Whether the current object sits in its place (over its anchor, low enough).
    fn object_placed(&self, obs: &Observation) -> bool {
        match (
            self.place_spec(),
            self.current_object(obs),
            self.current_target(obs),
        ) {
            (Some(p), Some(o), Some(a)) => {
                let d = o.translation.vector - a.translation.vector;
                d.x.hypot(d.y) < 0.005 && d.z <= p.release_dz_m
            }
            _ => false,
        }
    }

    /// Starts pushing a lid closed, the hand's x axis along the target's (the way nearer the
    /// hand's turn now), the fingers closed.
    fn start_push(&mut self, obs: &Observation) {
        let yaw = self
            .current_target_frame(obs)
            .map_or(0.0, |t| skills::yaw_of(&t));
        let turn = |y: f64| {
            skills::turn_between(
                hand_turn(&obs.ee_pose),
                hand_turn(&skills::top_down(obs.ee_pose.translation.vector, y)),
            )
            .abs()
        };
        let flipped = skills::wrap(yaw + std::f64::consts::PI);
        self.push_yaw = if turn(flipped) < turn(yaw) {
            flipped
        } else {
            yaw
        };
        self.push_index = 0;
        self.gripper = 1.0;
        self.next(Phase::Push, obs);
    }

    fn start_pick(&mut self, obs: &Observation) {
        // A fumbled grasp is off along the hand's x axis (across the fingers' width, so they
        // close beside the part, not on top of it), on the side of the object's fumble
        // direction (towards the end of the nut's handle).
        let dir = self.grasp_spec().and_then(|g| {
            let o = self.current_object(obs)?;
            let tcp = g.tcp(&o, &obs.ee_pose, Vector3::zeros(), 0.0, 0);
            let hand_x = tcp.rotation * Vector3::x();
            let toward = o.rotation * g.fumble_direction_in_object;
            Some(if hand_x.dot(&toward) < 0.0 {
                -hand_x
            } else {
                hand_x
            })
        });
        let dir = dir.map(|d| Vector3::new(d.x, d.y, 0.0).normalize());
        self.new_attempt(self.pick_tries, self.model.fumble_grasp_offset_m, dir);
        self.pick_tries += 1;
        self.gripper = -1.0;
        self.next(Phase::PreGrasp, obs);
        // A hand on its side (after standing the frame up and letting go) is first turned to
        // point down where it is, raised to a clear height, its x axis where it pointed, then
        // carried over the grasp: turned and carried at once, the arm stretched out and ran
        // into its limits (Tool Hang's tool picked after the frame). Not for an object at hand
        // (picked again where the hand let it go, as a tool that did not stay on its hook).
        let hand_z = obs.ee_pose.rotation * Vector3::z();
        let far = self.current_object(obs).is_some_and(|o| {
            (o.translation.vector - obs.ee_pose.translation.vector).norm() > REORIENT_MIN_DISTANCE_M
        });
        self.reorient = (hand_z.z > -0.7 && far).then(|| {
            let mut p = obs.ee_pose.translation.vector;
            p.z = p.z.max(REORIENT_HEIGHT_M);
            skills::top_down(p, hand_z.y.atan2(hand_z.x))
        });
    }

    fn start_hover(&mut self, obs: &Observation) {
        self.new_attempt(self.place_tries, self.model.fumble_offset_m, None);
        let step_m = self.place_spec().map_or(0.0, |p| p.search_step_m);
        if self.place_tries >= 2 && step_m > 0.0 {
            // Feeling around: a sunflower spiral about where the human aims.
            let n = f64::from(self.place_tries - 1);
            let r = step_m * n.sqrt();
            let a = n * std::f64::consts::PI * (3.0 - 5f64.sqrt());
            self.aim += Vector3::new(r * a.cos(), r * a.sin(), 0.0);
        }
        self.place_tries += 1;
        if let (Some(p), Some(o), Some(t)) = (
            self.place_spec(),
            self.current_object(obs),
            self.current_target(obs),
        ) {
            self.hover_dz_m = p.height(&o, &t).clamp(p.clear_dz_m, p.hover_dz_m);
        }
        self.next(Phase::Hover, obs);
    }

    /// The TCP goal of grasping the current object, `above_m` over the grasp.
    fn grasp_goal(&self, obs: &Observation, above_m: f64) -> Option<Pose> {
        let g = self.grasp_spec()?;
        let o = self.current_object(obs)?;
        let variant = self.pick_tries.saturating_sub(1);
        let mut tcp = g.tcp(&o, &obs.ee_pose, self.aim, self.aim_yaw, variant);
        tcp.translation.z += above_m;
        Some(tcp)
    }

    /// The TCP goal putting the held object at height `dz_m` over its target.
    fn place_goal(&self, obs: &Observation, dz_m: f64) -> Option<Pose> {
        let p = self.place_spec()?;
        let o = self.current_object(obs)?;
        let t = self.current_target(obs)?;
        let rel = self.grasp?;
        let later = self.later_place_cost();
        // In `full_teleop` the human also keeps the wrist uncramped; in `attach` TAMP chose
        // the hand-off's turn (Tool Hang's frame: the one from which the tool's hand-off is
        // reachable) and checked the descent from it, so the human keeps that turn: turning
        // away from it for a less cramped wrist left the replan after the insertion with no
        // tool hand-off (Tool Hang Broad seeds 400, 403, 410).
        let full = self.action == Some(NeededAction::FullTeleop);
        let cost = |g: &Pose| {
            later(g)
                + if full {
                    skills::cramped_penalty(&(g * rel))
                } else {
                    0.0
                }
        };
        let goal = p.object_goal_with(&o, &rel, &t, dz_m, self.aim, self.aim_yaw, &cost);
        Some(goal * rel)
    }

    /// What a goal pose of the current object means for a later goal that puts another object
    /// on it (Tool Hang: the tool hung on the frame's arm): a cost if the hand that will hold
    /// that object at its hover is level and cramped against the robot or out of its reach,
    /// for the grasp's symmetric ways (the worse counts: the human picks the tool the way that
    /// turns the hand least, not the way the hang needs). Only in `full_teleop`: in `attach`,
    /// TAMP makes the next approach.
    fn later_place_cost(&self) -> impl Fn(&Pose) -> f64 + '_ {
        let (current, _) = self.current.clone().unwrap_or_default();
        // In `attach` the next approach is TAMP's, not the human's.
        let full = self.action == Some(NeededAction::FullTeleop);
        let later: Vec<(PlaceSpec, GraspSpec)> = self
            .task
            .attachments()
            .into_iter()
            .filter(|(_, t)| full && *t == current)
            .filter_map(|(o, t)| Some((*self.skills.place(&o, &t)?, *self.skills.grasp(&o)?)))
            .filter(|(p, _)| p.object_rotation_in_target().is_some())
            .collect();
        move |goal: &Pose| {
            later
                .iter()
                .map(|(p, g)| {
                    let anchor = p.anchor(goal);
                    let n = (std::f64::consts::TAU / g.yaw_symmetry_rad)
                        .round()
                        .max(1.0) as usize;
                    (0..n)
                        .map(|k| {
                            let rel = g.object_to_tcp(k as f64 * g.yaw_symmetry_rad);
                            let obj = p.object_goal(
                                goal,
                                &rel,
                                &anchor,
                                p.hover_dz_m,
                                Vector3::zeros(),
                                0.0,
                            );
                            skills::cramped_penalty(&(obj * rel))
                        })
                        .fold(0.0, f64::max)
                })
                .sum()
        }
    }

    /// Drives towards `goal` and watches progress; returns the distance and whether the
    /// motion stalled (no 1 mm of progress for `stall_time_s`).
    fn drive(
        &mut self,
        obs: &Observation,
        goal: &Pose,
        dt_s: f64,
    ) -> (GoalDistance, bool, [f64; 6]) {
        // A large turn goes the way that keeps the last joint in range (not necessarily the
        // shorter way), through a goal at most 1 rad ahead.
        // (Only for a hand pointing down or nearly: the turn is the hand's yaw.)
        let level = |p: &Pose| (p.rotation * Vector3::x()).z.abs() < 0.7;
        let turn = if level(goal) && level(&obs.ee_pose) {
            skills::turn_between(hand_turn(&obs.ee_pose), hand_turn(goal))
        } else {
            0.0
        };
        let mut via = *goal;
        if turn.abs() > 1.0 {
            via.rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn.signum())
                * obs.ee_pose.rotation;
        }
        let (twist, mut d) = self
            .hand
            .drive(&self.model, &obs.ee_pose, &via, dt_s, &mut self.rng);
        if turn.abs() > 1.0 {
            d.angle_rad = turn.abs();
        }
        let metric = d.position_m + 0.05 * d.angle_rad;
        if metric < self.best_m - 0.001 {
            self.best_m = metric;
            self.best_at_s = obs.time_s;
        }
        let stalled = obs.time_s - self.best_at_s > self.model.stall_time_s;
        (d, stalled, twist)
    }

    fn reached(&self, d: &GoalDistance, scale: f64) -> bool {
        d.position_m < self.model.position_tolerance_m * scale
            && d.angle_rad < self.model.angle_tolerance_rad * scale
    }

    /// Whether the held object moved away from the hand (it fell or was knocked out).
    fn dropped(&self, obs: &Observation) -> bool {
        match (self.grasp, self.current_object(obs)) {
            (Some(rel), Some(o)) => {
                let expected = o * rel;
                (expected.translation.vector - obs.ee_pose.translation.vector).norm()
                    > DROP_TOLERANCE_M
            }
            _ => false,
        }
    }

    /// One control period: the command for what the human sees now.
    pub fn step(&mut self, obs: &Observation) -> Command {
        let dt_s = match self.last_time_s {
            Some(t) if obs.time_s > t => (obs.time_s - t).min(0.25),
            _ => self.model.nominal_period_s,
        };
        self.last_time_s = Some(obs.time_s);
        self.now_s = obs.time_s;
        self.seen_speed_m_per_s = self.last_tcp.map_or(0.0, |p| {
            (obs.ee_pose.translation.vector - p.translation.vector).norm() / dt_s
        });
        self.last_tcp = Some(obs.ee_pose);
        let zero = [0.0; 6];
        if self.action.is_none() {
            return Command {
                twist: zero,
                gripper: self.gripper,
                segment_done: false,
            };
        }
        if obs.time_s < self.hold_until_s && self.phase != Phase::Done {
            self.hand.stop();
            return Command {
                twist: zero,
                gripper: self.gripper,
                segment_done: false,
            };
        }
        let twist = self.act(obs, dt_s);
        let segment_done = self.phase == Phase::Done && !self.done_sent;
        if segment_done {
            self.done_sent = true;
        }
        Command {
            twist,
            gripper: self.gripper,
            segment_done,
        }
    }

    fn act(&mut self, obs: &Observation, dt_s: f64) -> [f64; 6] {
        let zero = [0.0; 6];
        let in_phase_s = obs.time_s - self.phase_since_s;
        match self.phase {
            Phase::Idle | Phase::Done | Phase::GaveUp => {
                self.hand.stop();
                zero
            }
            Phase::Reacting | Phase::Check => {
                if self.phase == Phase::Check && in_phase_s < 0.3 {
                    // Let the released object settle before judging.
                    self.hand.stop();
                    return zero;
                }
                self.plan(obs);
                zero
            }
            Phase::PreGrasp => {
                if let Some(way) = self.reorient {
                    let (d, stalled, twist) = self.drive(obs, &way, dt_s);
                    if self.reached(&d, 2.0) || stalled {
                        self.reorient = None;
                        self.best_m = f64::INFINITY;
                        self.best_at_s = obs.time_s;
                    }
                    return twist;
                }
                let Some(goal) = self.grasp_goal(obs, PRE_GRASP_HEIGHT_M) else {
                    return self.lost(obs);
                };
                let (d, stalled, twist) = self.drive(obs, &goal, dt_s);
                if self.reached(&d, 2.0) || stalled {
                    self.next(Phase::Descend, obs);
                }
                twist
            }
            Phase::Descend => {
                let Some(goal) = self.grasp_goal(obs, 0.0) else {
                    return self.lost(obs);
                };
                let (d, stalled, twist) = self.drive(obs, &goal, dt_s);
                if self.reached(&d, 1.0) || stalled {
                    self.gripper = 1.0;
                    self.last_opening_m = obs.gripper_opening_m;
                    self.next(Phase::Close, obs);
                }
                twist
            }
            Phase::Close => {
                self.hand.stop();
                let settled = (obs.gripper_opening_m - self.last_opening_m).abs() < 2e-4;
                self.last_opening_m = obs.gripper_opening_m;
                if (in_phase_s >= 0.2 && settled) || in_phase_s > 1.0 {
                    if obs.gripper_opening_m < EMPTY_GRIP_M {
                        self.missed(obs);
                    } else if let Some(o) = self.current_object(obs) {
                        let rel = o.inverse() * obs.ee_pose;
                        // The grasps are top-down on an upright object: a hand tilted against
                        // the object (the fingers closed on an edge of a pushed, tipped piece)
                        // is a bad grasp the human sees and redoes. An object grasped as it
                        // lies on its side: the hand tilted against the base frame's down.
                        let lying = self.grasp_spec().is_some_and(|g| g.stands_up);
                        let tilt = if lying {
                            (obs.ee_pose.rotation * Vector3::z()).angle(&-Vector3::z())
                        } else {
                            (rel.rotation * Vector3::z()).angle(&-Vector3::z())
                        };
                        if tilt > GRASP_TILT_TOLERANCE_RAD {
                            self.missed(obs);
                            return zero;
                        }
                        self.grasp = Some(rel);
                        self.grip_opening_m = obs.gripper_opening_m;
                        self.next(Phase::Lift, obs);
                    } else {
                        return self.lost(obs);
                    }
                }
                zero
            }
            Phase::Lift => {
                let Some(goal) = self.lift_goal(obs) else {
                    return self.lost(obs);
                };
                let (d, stalled, twist) = self.drive(obs, &goal, dt_s);
                let rose = obs.ee_pose.translation.z - self.tcp_at_entry.translation.z;
                if rose > 0.03 {
                    let came = self
                        .current_object(obs)
                        .map(|o| o.translation.z - self.object_at_entry.translation.z)
                        .unwrap_or(0.0);
                    if came < 0.6 * rose {
                        self.missed(obs);
                        return zero;
                    }
                }
                if self.reached(&d, 2.0) || stalled {
                    if self.needs_turning(obs) {
                        self.next(Phase::Turn, obs);
                    } else {
                        self.start_hover(obs);
                    }
                }
                twist
            }
            Phase::Turn => {
                if self.dropped(obs) {
                    return self.fell(obs);
                }
                let Some(goal) = self.turn_goal(obs) else {
                    return self.lost(obs);
                };
                let (d, stalled, twist) = self.drive(obs, &goal, dt_s);
                if self.reached(&d, 1.0) || stalled {
                    if stalled {
                        log::debug!("operator: the turn stalled {d:?}");
                    }
                    self.start_hover(obs);
                }
                twist
            }
            Phase::Hover => {
                if self.dropped(obs) {
                    return self.fell(obs);
                }
                let Some(goal) = self.place_goal(obs, self.hover_dz_m) else {
                    return self.lost(obs);
                };
                let (d, stalled, twist) = self.drive(obs, &goal, dt_s);
                let align_m = self
                    .place_spec()
                    .map_or(self.model.position_tolerance_m, |p| {
                        p.align_tolerance_m.min(self.model.position_tolerance_m)
                    });
                let slow = self
                    .place_spec()
                    .is_none_or(|p| self.seen_speed_m_per_s < p.align_speed_m_per_s);
                let aligned =
                    d.position_m < align_m && d.angle_rad < self.model.angle_tolerance_rad && slow;
                if aligned || stalled {
                    self.next(Phase::Insert, obs);
                }
                twist
            }
            Phase::Insert => {
                if self.dropped(obs) {
                    return self.fell(obs);
                }
                let (Some(p), Some(goal)) = (
                    self.place_spec(),
                    self.place_spec()
                        .and_then(|p| self.place_goal(obs, p.final_dz_m)),
                ) else {
                    return self.lost(obs);
                };
                let (d, stalled, twist) = self.drive(obs, &goal, dt_s);
                let low_enough = match (self.current_object(obs), self.current_target(obs)) {
                    (Some(o), Some(t)) => p.height(&o, &t) <= p.release_dz_m,
                    _ => false,
                };
                if self.reached(&d, 1.0) || (low_enough && (stalled || d.position_m < 0.005)) {
                    self.gripper = -1.0;
                    self.next(Phase::Release, obs);
                } else if stalled {
                    self.stats.blocked += 1;
                    self.next(Phase::BackOff, obs);
                }
                twist
            }
            Phase::BackOff => {
                let mut goal = self.tcp_at_entry;
                let back = match (self.place_spec(), self.current_target(obs)) {
                    (Some(p), Some(t)) => p.back(&t),
                    _ => Vector3::z(),
                };
                goal.translation.vector += back * BACK_OFF_M;
                let (d, stalled, twist) = self.drive(obs, &goal, dt_s);
                if self.reached(&d, 1.0) || stalled {
                    self.start_hover(obs);
                }
                twist
            }
            Phase::Release => {
                self.hand.stop();
                let opened = obs.gripper_opening_m > self.grip_opening_m + 0.01;
                if opened || in_phase_s > 0.5 {
                    self.grasp = None;
                    self.next(Phase::Retreat, obs);
                }
                zero
            }
            Phase::Push => {
                let (Some(p), Some(t)) = (self.place_spec(), self.current_target_frame(obs)) else {
                    return self.lost(obs);
                };
                let path = p.lid_push_path_in_target;
                let Some(&[x, y, z]) = path.get(self.push_index) else {
                    self.next(Phase::Check, obs);
                    return zero;
                };
                let point = t * nalgebra::Point3::new(x, y, z);
                let goal = skills::top_down(point.coords, self.push_yaw);
                let (d, stalled, twist) = self.drive(obs, &goal, dt_s);
                if self.reached(&d, 2.0) || stalled {
                    self.push_index += 1;
                    self.best_m = f64::INFINITY;
                    self.best_at_s = obs.time_s;
                }
                twist
            }
            Phase::Retreat => {
                let mut goal = self.tcp_at_entry;
                let hand_z = self.tcp_at_entry.rotation * Vector3::z();
                let on_side = hand_z.z > -0.7;
                let away = match (self.place_spec(), self.current_target_frame(obs)) {
                    // A hand lying on its side (the fingers one over the other, as after
                    // standing the frame up) backs out along its own axis: going up, the
                    // lower finger would lift the object.
                    (Some(p), _) if p.axes.retreat_in_target.is_none() && on_side => -hand_z,
                    (Some(p), Some(t)) => p.retreat(&t),
                    _ => Vector3::z(),
                };
                goal.translation.vector += away * RETREAT_HEIGHT_M;
                let (d, stalled, twist) = self.drive(obs, &goal, dt_s);
                if self.reached(&d, 2.0) || stalled {
                    self.next(Phase::Check, obs);
                }
                twist
            }
        }
    }

    /// The lift goal: straight up to the carrying height over the target (at least 5 cm).
    fn lift_goal(&self, obs: &Observation) -> Option<Pose> {
        let p = self.place_spec()?;
        let t = self.current_target(obs)?;
        let o = self.object_at_entry;
        let tcp = self.tcp_at_entry;
        let carry_object_z = t.translation.z + p.hover_dz_m;
        let lift = (carry_object_z - o.translation.z).max(0.05);
        let mut goal = tcp;
        goal.translation.z += lift;
        Some(goal)
    }

    /// Whether the held object must be turned before it is carried over its target: it still
    /// lies on its side and its grasp is one that stands it up, or its place has a fixed
    /// orientation it is far from (more than 0.3 rad).
    fn needs_turning(&self, obs: &Observation) -> bool {
        let Some(o) = self.current_object(obs) else {
            return false;
        };
        let lying = self.grasp_spec().is_some_and(|g| g.stands_up);
        if lying {
            return (o.rotation * Vector3::z()).angle(&Vector3::z()) > 0.1;
        }
        let fixed = self
            .place_spec()
            .is_some_and(|p| p.object_rotation_in_target().is_some());
        fixed
            && self
                .object_turn_goal(obs)
                .is_some_and(|g| g.rotation.angle_to(&o.rotation) > 0.3)
    }

    /// The object's goal of the turn: stood up where the lift left it, or turned into its
    /// fixed placed orientation on the way to its hover point.
    fn object_turn_goal(&self, obs: &Observation) -> Option<Pose> {
        let o = self.object_at_entry;
        let mut goal = o;
        if self.grasp_spec().is_some_and(|g| g.stands_up) {
            // The shortest way that brings its z up (for the lying frame, a quarter turn about
            // its arm).
            let z = o.rotation * Vector3::z();
            goal.rotation = UnitQuaternion::rotation_between(&z, &Vector3::z())? * o.rotation;
        } else {
            // The orientation of the hover goal (without the aim's errors), turned on the way
            // to a point beyond and above the hover point, clear of the target.
            let p = self.place_spec()?;
            let t = self.current_target(obs)?;
            let rel = self.grasp?;
            let hover = p.object_goal(&o, &rel, &t, p.hover_dz_m, Vector3::zeros(), 0.0);
            goal.rotation = hover.rotation;
            goal.translation.vector = hover.translation.vector;
            goal.translation.vector += p.back(&t) * TURN_OUT_M;
            goal.translation.z += TURN_UP_M;
        }
        Some(goal)
    }

    /// The TCP goal of the turn: the object's, the hand carried along in its grasp.
    fn turn_goal(&self, obs: &Observation) -> Option<Pose> {
        Some(self.object_turn_goal(obs)? * self.grasp?)
    }

    /// A grasp came up empty: open, and try again from above.
    fn missed(&mut self, obs: &Observation) {
        self.stats.missed_grasps += 1;
        self.grasp = None;
        self.start_pick(obs);
    }

    /// The held object fell: pick it up again.
    fn fell(&mut self, obs: &Observation) -> [f64; 6] {
        self.grasp = None;
        self.start_pick(obs);
        [0.0; 6]
    }

    /// An object the skill needs is not in the observation: wait, and plan again.
    fn lost(&mut self, obs: &Observation) -> [f64; 6] {
        self.hand.stop();
        self.next(Phase::Reacting, obs);
        [0.0; 6]
    }
}
