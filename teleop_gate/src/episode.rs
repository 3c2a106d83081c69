//! Paper Algorithm 1 (TAMP-gated control) as a sans-I/O state machine.
//!
//! The caller feeds [`Event`]s (observations, plan results, queue grants, operator or policy
//! commands, timer ticks, cancel) into [`Episode::handle`] and carries out the [`Command`]s it
//! returns. Every event carries its own time; the machine never reads a clock, so whole episodes
//! run deterministically in tests.
//!
//! The loop: observe → goal satisfied? (success) → request a plan → run its non-human actions
//! through the joint position controller → at a human action: enqueue with the fleet queue, wait
//! for the grant, switch to the OSC controller, forward the (filtered) operator commands until the
//! action's effects hold or the operator says the segment is done → release the operator →
//! observe and replan. In POLICY mode a policy takes the operator's place (no queue); in
//! FULL_TELEOP mode there is no planning and the operator does the whole task.
//!
//! Two rules keep one operator's commands to one robot:
//! - **The hand must be empty.** The gate derives the literal `Empty()` ([`EMPTY_PREDICATE`])
//!   itself: its last gripper command opened the gripper and the measured opening
//!   ([`Observation::gripper_opening_m`]) is at least [`EpisodeConfig::released_opening_m`]
//!   (the command alone where the robot reports no fingers). A human `attach` has `Empty` among
//!   its effects, so its segment ends once the object is attached *and* let go — not while the
//!   operator still holds it, which would hand the operator to the next robot mid-motion.
//! - **Gripper take-over.** The operator's gripper command is a level (−1 open … +1 closed) that
//!   a device keeps sending; right after a hand-off it still says what it said to the previous
//!   robot (an operator who just let go of robot A's object sends "open" to robot B, which
//!   holds its object at the hand-off). So, as a MIDI controller's "soft take-over", operator
//!   gripper commands are ignored after a grant until one agrees with the gripper's state at
//!   the grant (open or closed, from the gate's last gripper command); from then on they are
//!   followed. A policy is not subject to it (it is this robot's own).

use crate::safety::{SafetyConfig, SafetyConfigError, SafetyFilter};
use crate::types::{
    Action, ActionBody, ActionId, Controller, Literal, Mode, Observation, Outcome, Phase, Plan,
    SegmentKind, Twist, EMPTY_PREDICATE,
};
use thiserror::Error;

/// Name of the single human action of a FULL_TELEOP episode (the fleet queue's
/// `needed_action` for the conventional baseline; decision 0005). Its one argument is the task.
pub const FULL_TELEOP_ACTION: &str = "full_teleop";

/// What the client asked for (the `run_episode` goal, as plain values).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeGoal {
    /// Task name, e.g. `square`.
    pub task: String,
    /// Who does the human actions.
    pub mode: Mode,
    /// Wall budget for the whole episode, seconds of event time.
    pub time_limit_s: f64,
}

/// Tuning of the executor.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeConfig {
    /// Limits applied to streamed twist and gripper commands.
    pub safety: SafetyConfig,
    /// A plan request not answered within this time fails the episode (TAMP_FAILURE), s.
    pub plan_timeout_s: f64,
    /// A human segment longer than this ends the episode with HUMAN_TIMEOUT, s (from the grant).
    pub human_timeout_s: f64,
    /// A policy segment longer than this ends the episode with POLICY_FAILURE, s.
    pub policy_timeout_s: f64,
    /// No observation for this long means the robot is gone (ROBOT_LOST), s.
    pub robot_timeout_s: f64,
    /// A joint trajectory is reached when every joint is within this of its last point, rad.
    pub joint_tolerance_rad: f64,
    /// Time allowed after a trajectory's last point to reach it, s; then TAMP_FAILURE.
    pub settle_timeout_s: f64,
    /// Time given to the gripper after an action's gripper command, s.
    pub gripper_duration_s: f64,
    /// Most plan requests per episode; one more fails the episode (TAMP_FAILURE).
    pub max_plans: u32,
    /// The hand counts as empty (the derived literal `Empty()`) once the gripper was last
    /// commanded open and its measured opening is at least this, m.
    pub released_opening_m: f64,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        Self {
            safety: SafetyConfig::default(),
            plan_timeout_s: 30.0,
            human_timeout_s: 120.0,
            policy_timeout_s: 60.0,
            robot_timeout_s: 1.0,
            joint_tolerance_rad: 0.02,
            settle_timeout_s: 2.0,
            gripper_duration_s: 0.5,
            max_plans: 10,
            released_opening_m: 0.07,
        }
    }
}

/// Why a goal or configuration was refused (the episode then ends INVALID_GOAL).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GoalError {
    /// The task name is empty.
    #[error("goal has an empty task name")]
    EmptyTask,
    /// The time limit is not a finite positive number of seconds.
    #[error("time limit must be finite and > 0 s, got {0} s")]
    BadTimeLimit(f64),
    /// The start time is not finite.
    #[error("start time must be finite, got {0} s")]
    BadStartTime(f64),
    /// A timing parameter of the configuration is not finite and positive.
    #[error("episode parameter {name} must be finite and > 0, got {value}")]
    BadParameter {
        /// Parameter name.
        name: &'static str,
        /// The value given.
        value: f64,
    },
    /// The safety configuration is unusable.
    #[error(transparent)]
    Safety(#[from] SafetyConfigError),
}

/// Who sent a streamed command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Source {
    /// The operator, routed by the fleet queue (`teleop/*`).
    Operator,
    /// The policy runner (`policy/*`).
    Policy,
}

/// Inputs to the state machine. Every event carries the time it happened, in seconds.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// A new observation of robot and task (carries its own time).
    Observation(Observation),
    /// The answer to a [`Command::RequestPlan`].
    PlanResult {
        /// Time the answer arrived, s.
        time_s: f64,
        /// The id of the request it answers; answers to old requests are ignored.
        request_id: u64,
        /// The plan, or the planner's failure message.
        result: Result<Plan, String>,
    },
    /// The fleet queue gave this robot the operator.
    OperatorGranted {
        /// Time of the grant, s.
        time_s: f64,
    },
    /// The fleet queue refused or dropped this robot.
    QueueRejected {
        /// Time, s.
        time_s: f64,
        /// Why.
        reason: String,
    },
    /// A streamed end-effector twist.
    Twist {
        /// Time it was received, s.
        time_s: f64,
        /// Who sent it.
        source: Source,
        /// The twist, base frame.
        twist: Twist,
    },
    /// A streamed gripper command (−1 open … +1 closed).
    Gripper {
        /// Time it was received, s.
        time_s: f64,
        /// Who sent it.
        source: Source,
        /// The command.
        value: f64,
    },
    /// The operator (or policy) says the current segment is done.
    SegmentDone {
        /// Time, s.
        time_s: f64,
        /// Who said it.
        source: Source,
    },
    /// Timer tick: advances trajectories and checks timeouts and staleness.
    Tick {
        /// Time, s.
        time_s: f64,
    },
    /// The client cancelled the episode.
    Cancel {
        /// Time, s.
        time_s: f64,
    },
    /// The robot is known to be gone (e.g. its node disappeared).
    RobotLost {
        /// Time, s.
        time_s: f64,
    },
}

impl Event {
    /// The time the event carries, s.
    pub fn time_s(&self) -> f64 {
        match self {
            Event::Observation(o) => o.time_s,
            Event::PlanResult { time_s, .. }
            | Event::OperatorGranted { time_s }
            | Event::QueueRejected { time_s, .. }
            | Event::Twist { time_s, .. }
            | Event::Gripper { time_s, .. }
            | Event::SegmentDone { time_s, .. }
            | Event::Tick { time_s }
            | Event::Cancel { time_s }
            | Event::RobotLost { time_s } => *time_s,
        }
    }
}

/// Outputs of the state machine, for the caller to carry out in order.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// Activate this controller (and deactivate the other).
    SwitchController(Controller),
    /// Joint position set-point for `joint_position_controller`, rad.
    SendJointPositions(Vec<f64>),
    /// End-effector twist for `osc_controller`.
    SendTwist(Twist),
    /// Gripper command (−1 open … +1 closed).
    SendGripper(f64),
    /// Ask the planner for a plan from the current state.
    RequestPlan {
        /// Id the answer must carry.
        request_id: u64,
        /// Task name.
        task: String,
        /// Literals that hold in the latest observation.
        literals: Vec<Literal>,
    },
    /// Put this robot in the fleet queue for a human action.
    Enqueue {
        /// Label of the action needing the operator.
        action: String,
        /// Its name and arguments.
        id: ActionId,
    },
    /// Give the operator back (or leave the queue).
    Release {
        /// Whether the human segment achieved its effects (a completed demonstration).
        demo_completed: bool,
    },
    /// Let the policy run the action.
    StartPolicy {
        /// Label of the action.
        action: String,
        /// Its name and arguments.
        id: ActionId,
    },
    /// Stop the policy.
    StopPolicy,
    /// A segment starts (for the recorder).
    SegmentStart {
        /// Segment index in the episode, from 0.
        index: u32,
        /// Segment kind.
        kind: SegmentKind,
        /// Label of the (first) action of the segment.
        action: String,
        /// Its name and arguments.
        id: ActionId,
        /// Time, s.
        time_s: f64,
    },
    /// A segment ends.
    SegmentEnd {
        /// Segment index.
        index: u32,
        /// Segment kind.
        kind: SegmentKind,
        /// Label of the (first) action of the segment.
        action: String,
        /// Its name and arguments.
        id: ActionId,
        /// Time, s.
        time_s: f64,
        /// Whether it ended as intended (effects observed, trajectory done).
        completed: bool,
    },
    /// An action of the current plan is done: a planned motion reached (and its gripper step
    /// run), or a human or policy action whose effects were observed. A node uses it to track
    /// what the plan changed that the observation does not show (e.g. the object now held).
    ActionCompleted {
        /// Index of the action in the plan of the last [`Event::PlanResult`].
        plan_index: usize,
        /// Its name and arguments.
        id: ActionId,
    },
    /// The episode is over; nothing more will be emitted.
    Finished(EpisodeReport),
}

/// Counts and durations of an episode.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EpisodeStats {
    /// TAMP segments run.
    pub tamp_segments: u32,
    /// Human segments run.
    pub human_segments: u32,
    /// Policy segments run.
    pub policy_segments: u32,
    /// Total time in TAMP segments, s.
    pub tamp_time_s: f64,
    /// Total time in human segments, s.
    pub human_time_s: f64,
    /// Total time in policy segments, s.
    pub policy_time_s: f64,
    /// Total time queued waiting for the operator, s.
    pub waiting_time_s: f64,
    /// Times the operator was handed to this robot.
    pub handoffs: u32,
    /// Plan requests made.
    pub plans_requested: u32,
    /// Streamed commands dropped (wrong source or phase, non-finite).
    pub dropped_commands: u32,
    /// Times the arm was halted because input went stale.
    pub stale_halts: u32,
}

/// The result of an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeReport {
    /// How it ended.
    pub outcome: Outcome,
    /// A readable reason.
    pub message: String,
    /// Counts and durations.
    pub stats: EpisodeStats,
    /// From start to end, s.
    pub duration_s: f64,
}

/// Progress, for the action's feedback.
#[derive(Debug, Clone, PartialEq)]
pub struct Feedback {
    /// Current phase.
    pub phase: Phase,
    /// Label of the current action, if any.
    pub action: Option<String>,
    /// Name and arguments of the current action, if any.
    pub action_id: Option<ActionId>,
    /// Index of the current (or last) segment; `None` before the first.
    pub segment_index: Option<u32>,
    /// Time since the start, s.
    pub elapsed_s: f64,
    /// Time since the open segment started, s; `None` between segments.
    pub segment_elapsed_s: Option<f64>,
    /// Counts and durations so far (closed segments only).
    pub stats: EpisodeStats,
}

#[derive(Debug, Clone)]
enum State {
    /// Waiting for an observation to decide goal or plan.
    Observing,
    AwaitingPlan {
        request_id: u64,
        since_s: f64,
    },
    RunningJoint {
        actions: Vec<Action>,
        index: usize,
        started_s: f64,
        gripper_since_s: Option<f64>,
    },
    WaitingForOperator {
        action: Action,
        plan_index: Option<usize>,
        since_s: f64,
    },
    Controlling {
        action: Action,
        plan_index: Option<usize>,
        by: Source,
        since_s: f64,
    },
    Done,
}

#[derive(Debug, Clone)]
struct OpenSegment {
    index: u32,
    kind: SegmentKind,
    id: ActionId,
    since_s: f64,
}

/// One TAMP-gated episode (Algorithm 1).
#[derive(Debug, Clone)]
pub struct Episode {
    goal: EpisodeGoal,
    config: EpisodeConfig,
    filter: SafetyFilter,
    state: State,
    start_s: f64,
    now_s: f64,
    last_obs: Option<Observation>,
    last_obs_s: f64,
    active_controller: Option<Controller>,
    next_request_id: u64,
    next_segment: u32,
    open_segment: Option<OpenSegment>,
    stats: EpisodeStats,
    report: Option<EpisodeReport>,
    /// The last gripper command sent to the robot (plan steps and forwarded commands).
    last_gripper: Option<f64>,
    /// After a grant to the operator: `Some(closed)` until an operator gripper command on the
    /// `closed` side (> 0) or open side (≤ 0) arrives (soft take-over).
    gripper_takeover: Option<bool>,
}

impl Episode {
    /// Starts an episode at `start_time_s`. Nothing is commanded until the first observation.
    pub fn new(
        goal: EpisodeGoal,
        config: EpisodeConfig,
        start_time_s: f64,
    ) -> Result<Self, GoalError> {
        if goal.task.trim().is_empty() {
            return Err(GoalError::EmptyTask);
        }
        if !(goal.time_limit_s.is_finite() && goal.time_limit_s > 0.0) {
            return Err(GoalError::BadTimeLimit(goal.time_limit_s));
        }
        if !start_time_s.is_finite() {
            return Err(GoalError::BadStartTime(start_time_s));
        }
        for (name, value) in [
            ("plan_timeout_s", config.plan_timeout_s),
            ("human_timeout_s", config.human_timeout_s),
            ("policy_timeout_s", config.policy_timeout_s),
            ("robot_timeout_s", config.robot_timeout_s),
            ("joint_tolerance_rad", config.joint_tolerance_rad),
            ("settle_timeout_s", config.settle_timeout_s),
            ("gripper_duration_s", config.gripper_duration_s),
            ("released_opening_m", config.released_opening_m),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(GoalError::BadParameter { name, value });
            }
        }
        let filter = SafetyFilter::new(config.safety)?;
        Ok(Self {
            goal,
            config,
            filter,
            state: State::Observing,
            start_s: start_time_s,
            now_s: start_time_s,
            last_obs: None,
            last_obs_s: start_time_s,
            active_controller: None,
            next_request_id: 1,
            next_segment: 0,
            open_segment: None,
            stats: EpisodeStats::default(),
            report: None,
            last_gripper: None,
            gripper_takeover: None,
        })
    }

    /// The report of an invalid goal, for a node that must still answer the client.
    pub fn invalid_goal_report(error: &GoalError) -> EpisodeReport {
        EpisodeReport {
            outcome: Outcome::InvalidGoal,
            message: error.to_string(),
            stats: EpisodeStats::default(),
            duration_s: 0.0,
        }
    }

    /// The goal being run.
    pub fn goal(&self) -> &EpisodeGoal {
        &self.goal
    }

    /// The report, once the episode is over.
    pub fn report(&self) -> Option<&EpisodeReport> {
        self.report.as_ref()
    }

    /// True once the episode is over.
    pub fn is_done(&self) -> bool {
        self.report.is_some()
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        match &self.state {
            State::Observing | State::AwaitingPlan { .. } => Phase::Planning,
            State::RunningJoint { .. } => Phase::Tamp,
            State::WaitingForOperator { .. } => Phase::WaitingForOperator,
            State::Controlling {
                by: Source::Operator,
                ..
            } => Phase::Human,
            State::Controlling {
                by: Source::Policy, ..
            } => Phase::Policy,
            State::Done => Phase::Done,
        }
    }

    /// Progress for the action's feedback.
    pub fn feedback(&self) -> Feedback {
        let action_id = match &self.state {
            State::RunningJoint { actions, index, .. } => actions.get(*index).map(Action::id),
            State::WaitingForOperator { action, .. } | State::Controlling { action, .. } => {
                Some(action.id())
            }
            _ => None,
        };
        Feedback {
            phase: self.phase(),
            action: action_id.as_ref().map(ActionId::label),
            action_id,
            segment_index: self.next_segment.checked_sub(1),
            elapsed_s: self.now_s - self.start_s,
            segment_elapsed_s: self.open_segment.as_ref().map(|g| self.now_s - g.since_s),
            stats: self.stats.clone(),
        }
    }

    /// Feeds one event; returns the commands to carry out, in order. After the episode is done,
    /// every event returns nothing.
    pub fn handle(&mut self, event: Event) -> Vec<Command> {
        let mut out = Vec::new();
        if self.is_done() {
            return out;
        }
        let t = event.time_s();
        if !t.is_finite() {
            self.stats.dropped_commands += 1;
            return out;
        }
        self.now_s = self.now_s.max(t);
        match event {
            Event::Observation(obs) => self.on_observation(obs, &mut out),
            Event::PlanResult {
                request_id, result, ..
            } => self.on_plan(request_id, result, &mut out),
            Event::OperatorGranted { .. } => self.on_grant(&mut out),
            Event::QueueRejected { reason, .. } => {
                if matches!(self.state, State::WaitingForOperator { .. })
                    || self.controlled_by(Source::Operator)
                {
                    self.finish(
                        Outcome::QueueFailure,
                        format!("fleet queue: {reason}"),
                        &mut out,
                    );
                }
            }
            Event::Twist { source, twist, .. } => self.on_twist(source, &twist, t, &mut out),
            Event::Gripper { source, value, .. } => match self.filter.filter_gripper(value) {
                Ok(v) if self.controlled_by(source) => self.on_gripper(source, v, &mut out),
                _ => self.stats.dropped_commands += 1,
            },
            Event::SegmentDone { source, .. } => {
                if self.controlled_by(source) {
                    self.end_control(false, &mut out);
                } else {
                    self.stats.dropped_commands += 1;
                }
            }
            Event::Tick { .. } => self.on_tick(&mut out),
            Event::Cancel { .. } => self.finish(
                Outcome::Cancelled,
                "cancelled by the client".into(),
                &mut out,
            ),
            Event::RobotLost { .. } => {
                self.finish(Outcome::RobotLost, "robot reported lost".into(), &mut out)
            }
        }
        out
    }

    fn controlled_by(&self, source: Source) -> bool {
        matches!(&self.state, State::Controlling { by, .. } if *by == source)
    }

    /// Forwards a (filtered) gripper command of the controlling `source`, unless an operator
    /// take-over is pending and the command disagrees with the gripper's state at the grant.
    fn on_gripper(&mut self, source: Source, value: f64, out: &mut Vec<Command>) {
        if source == Source::Operator {
            if let Some(closed) = self.gripper_takeover {
                if (value > 0.0) != closed {
                    self.stats.dropped_commands += 1;
                    return;
                }
                self.gripper_takeover = None;
            }
        }
        self.last_gripper = Some(value);
        out.push(Command::SendGripper(value));
    }

    /// Whether the hand is empty by the last gripper command and the measured opening.
    fn hand_released(&self, obs: &Observation) -> bool {
        let opened = obs
            .gripper_opening_m
            .map(|o| o >= self.config.released_opening_m);
        match self.last_gripper {
            Some(g) => g <= 0.0 && opened.unwrap_or(true),
            None => opened.unwrap_or(false),
        }
    }

    fn on_observation(&mut self, mut obs: Observation, out: &mut Vec<Command>) {
        if obs.time_s < self.last_obs_s && self.last_obs.is_some() {
            return; // out of order: keep the newer one
        }
        let empty = Literal::new(EMPTY_PREDICATE, &[]);
        obs.literals.retain(|l| *l != empty);
        if self.hand_released(&obs) {
            obs.literals.push(empty);
        }
        self.last_obs_s = obs.time_s;
        let goal_now = obs.goal_satisfied;
        self.last_obs = Some(obs);
        match &self.state {
            State::Observing => {
                if goal_now {
                    self.finish(Outcome::Success, "goal satisfied".into(), out);
                } else if self.goal.mode.is_whole_task() {
                    let action = Action {
                        name: FULL_TELEOP_ACTION.into(),
                        args: vec![self.goal.task.clone()],
                        body: ActionBody::Human {
                            effects: Vec::new(),
                        },
                    };
                    self.begin_human(action, None, out);
                } else {
                    self.request_plan(out);
                }
            }
            State::Controlling { action, .. } => {
                let obs = self.last_obs.as_ref().expect("just stored");
                let done = match &action.body {
                    _ if self.goal.mode.is_whole_task() => obs.goal_satisfied,
                    ActionBody::Human { effects } => {
                        obs.goal_satisfied || (!effects.is_empty() && obs.satisfies(effects))
                    }
                    ActionBody::Joint { .. } => false,
                };
                if done {
                    self.end_control(true, out);
                }
            }
            _ => {}
        }
    }

    fn request_plan(&mut self, out: &mut Vec<Command>) {
        if self.stats.plans_requested >= self.config.max_plans {
            let msg = format!(
                "replanning limit of {} plans reached",
                self.config.max_plans
            );
            self.finish(Outcome::TampFailure, msg, out);
            return;
        }
        let request_id = self.next_request_id;
        self.next_request_id += 1;
        self.stats.plans_requested += 1;
        let literals = self
            .last_obs
            .as_ref()
            .map(|o| o.literals.clone())
            .unwrap_or_default();
        out.push(Command::RequestPlan {
            request_id,
            task: self.goal.task.clone(),
            literals,
        });
        self.state = State::AwaitingPlan {
            request_id,
            since_s: self.now_s,
        };
    }

    fn on_plan(&mut self, id: u64, result: Result<Plan, String>, out: &mut Vec<Command>) {
        let State::AwaitingPlan { request_id, .. } = &self.state else {
            return;
        };
        if *request_id != id {
            return;
        }
        let plan = match result {
            Ok(plan) => plan,
            Err(msg) => {
                self.finish(Outcome::TampFailure, format!("planner: {msg}"), out);
                return;
            }
        };
        if plan.actions.is_empty() {
            let msg = "planner returned an empty plan while the goal does not hold".to_string();
            self.finish(Outcome::TampFailure, msg, out);
            return;
        }
        let joints = self
            .last_obs
            .as_ref()
            .map_or(0, |o| o.joint_positions_rad.len());
        if let Err(msg) = validate_plan(&plan, joints) {
            self.finish(Outcome::TampFailure, format!("invalid plan: {msg}"), out);
            return;
        }
        self.start_action(plan.actions, 0, out);
    }

    fn start_action(&mut self, actions: Vec<Action>, index: usize, out: &mut Vec<Command>) {
        let Some(action) = actions.get(index).cloned() else {
            // Plan ran out without a human action: re-observe (goal check) and maybe replan.
            self.close_segment(true, out);
            self.state = State::Observing;
            return;
        };
        if action.is_human() {
            self.close_segment(true, out);
            self.begin_human(action, Some(index), out);
            return;
        }
        if self.open_segment.is_none() {
            self.open(SegmentKind::Tamp, action.id(), out);
        }
        self.switch_to(Controller::JointPosition, out);
        self.state = State::RunningJoint {
            actions,
            index,
            started_s: self.now_s,
            gripper_since_s: None,
        };
        self.on_tick(out);
    }

    fn begin_human(&mut self, action: Action, plan_index: Option<usize>, out: &mut Vec<Command>) {
        match self.goal.mode {
            Mode::Human | Mode::FullTeleop => {
                out.push(Command::Enqueue {
                    action: action.label(),
                    id: action.id(),
                });
                self.state = State::WaitingForOperator {
                    action,
                    plan_index,
                    since_s: self.now_s,
                };
            }
            Mode::Policy | Mode::FullPolicy => {
                self.take_control(action, plan_index, Source::Policy, out);
                if let State::Controlling { action, .. } = &self.state {
                    out.push(Command::StartPolicy {
                        action: action.label(),
                        id: action.id(),
                    });
                }
            }
        }
    }

    fn on_grant(&mut self, out: &mut Vec<Command>) {
        let State::WaitingForOperator {
            action,
            plan_index,
            since_s,
        } = &self.state
        else {
            if !self.controlled_by(Source::Operator) {
                // A grant we did not ask for: give it straight back so the operator moves on.
                out.push(Command::Release {
                    demo_completed: false,
                });
            }
            // A repeated grant while in control changes nothing.
            return;
        };
        let (action, plan_index) = (action.clone(), *plan_index);
        self.stats.waiting_time_s += self.now_s - since_s;
        self.stats.handoffs += 1;
        self.take_control(action, plan_index, Source::Operator, out);
    }

    fn take_control(
        &mut self,
        action: Action,
        plan_index: Option<usize>,
        by: Source,
        out: &mut Vec<Command>,
    ) {
        let kind = match by {
            Source::Operator => SegmentKind::Human,
            Source::Policy => SegmentKind::Policy,
        };
        self.switch_to(Controller::Osc, out);
        out.push(Command::SendTwist(Twist::ZERO));
        self.filter.reset();
        self.gripper_takeover = match by {
            Source::Operator => self.last_gripper.map(|g| g > 0.0),
            Source::Policy => None,
        };
        self.open(kind, action.id(), out);
        self.state = State::Controlling {
            action,
            plan_index,
            by,
            since_s: self.now_s,
        };
    }

    /// Ends a human or policy segment; `completed` when its effects were observed.
    fn end_control(&mut self, completed: bool, out: &mut Vec<Command>) {
        let State::Controlling {
            by,
            plan_index,
            action,
            ..
        } = &self.state
        else {
            return;
        };
        let (by, plan_index, id) = (*by, *plan_index, action.id());
        let effects_ok = completed || {
            // Explicit "segment done": record whether the effects hold anyway.
            match (&self.state, &self.last_obs) {
                (
                    State::Controlling {
                        action:
                            Action {
                                body: ActionBody::Human { effects },
                                ..
                            },
                        ..
                    },
                    Some(obs),
                ) => obs.goal_satisfied || (!effects.is_empty() && obs.satisfies(effects)),
                _ => false,
            }
        };
        out.push(Command::SendTwist(Twist::ZERO));
        self.close_segment(effects_ok, out);
        match by {
            Source::Operator => out.push(Command::Release {
                demo_completed: effects_ok,
            }),
            Source::Policy => out.push(Command::StopPolicy),
        }
        if let (true, Some(plan_index)) = (effects_ok, plan_index) {
            out.push(Command::ActionCompleted { plan_index, id });
        }
        // The operator or policy is given back above; `finish` must not do it again.
        self.state = State::Observing;
        if self.goal.mode.is_whole_task() {
            if self.last_obs.as_ref().is_some_and(|o| o.goal_satisfied) {
                self.finish(Outcome::Success, "goal satisfied".into(), out);
            } else if by == Source::Policy {
                let msg = "the policy ended the task without reaching the goal".to_string();
                self.finish(Outcome::PolicyFailure, msg, out);
            } else {
                let msg = "operator ended the task without reaching the goal".to_string();
                self.finish(Outcome::HumanFailure, msg, out);
            }
        }
        // Otherwise Algorithm 1 breaks out of the plan: re-observe (state is Observing), replan.
    }

    /// Forwards a streamed twist received with event time `time_s`, after the safety filter.
    /// A twist older than the staleness limit by the current clock (delivered late) is dropped.
    fn on_twist(&mut self, source: Source, twist: &Twist, time_s: f64, out: &mut Vec<Command>) {
        if !self.controlled_by(source) || self.now_s - time_s > self.config.safety.stale_after_s {
            self.stats.dropped_commands += 1;
            return;
        }
        let ee = self
            .last_obs
            .as_ref()
            .map_or([f64::NAN; 3], |o| o.ee_position_m);
        match self.filter.filter_twist(twist, time_s, ee) {
            Ok(t) => out.push(Command::SendTwist(t)),
            Err(_) => self.stats.dropped_commands += 1,
        }
    }

    fn on_tick(&mut self, out: &mut Vec<Command>) {
        let now = self.now_s;
        if now - self.start_s > self.goal.time_limit_s {
            let msg = format!("time limit of {} s reached", self.goal.time_limit_s);
            self.finish(Outcome::TimeLimit, msg, out);
            return;
        }
        if now - self.last_obs_s > self.config.robot_timeout_s {
            let msg = format!(
                "no observation for {:.3} s (limit {} s)",
                now - self.last_obs_s,
                self.config.robot_timeout_s
            );
            self.finish(Outcome::RobotLost, msg, out);
            return;
        }
        match &self.state {
            State::AwaitingPlan { since_s, .. } => {
                if now - *since_s > self.config.plan_timeout_s {
                    let msg = format!("no plan within {} s", self.config.plan_timeout_s);
                    self.finish(Outcome::TampFailure, msg, out);
                }
            }
            State::Controlling { by, since_s, .. } => {
                let (limit, outcome) = match by {
                    Source::Operator => (self.config.human_timeout_s, Outcome::HumanTimeout),
                    Source::Policy => (self.config.policy_timeout_s, Outcome::PolicyFailure),
                };
                if now - *since_s > limit {
                    let msg = format!("segment not done within {limit} s");
                    self.finish(outcome, msg, out);
                    return;
                }
                if self.filter.check_stale(now) {
                    self.stats.stale_halts += 1;
                    out.push(Command::SendTwist(Twist::ZERO));
                }
            }
            State::RunningJoint { .. } => self.tick_joint(out),
            State::Observing | State::WaitingForOperator { .. } | State::Done => {}
        }
    }

    /// Advances the running joint action: streams its set-point, checks that it was reached,
    /// runs its gripper step, and moves on to the next action.
    fn tick_joint(&mut self, out: &mut Vec<Command>) {
        let now = self.now_s;
        let State::RunningJoint {
            actions,
            index,
            started_s,
            gripper_since_s,
        } = &mut self.state
        else {
            return;
        };
        if let Some(g0) = *gripper_since_s {
            if now - g0 >= self.config.gripper_duration_s {
                let (actions, next) = (std::mem::take(actions), *index + 1);
                out.push(Command::ActionCompleted {
                    plan_index: next - 1,
                    id: actions[next - 1].id(),
                });
                self.start_action(actions, next, out);
            }
            return;
        }
        let action = &actions[*index];
        let ActionBody::Joint {
            points,
            gripper_after,
        } = &action.body
        else {
            // Human actions never enter RunningJoint; treat one as a plan we cannot run.
            let msg = format!("{} is not a joint action", action.label());
            self.finish(Outcome::TampFailure, msg, out);
            return;
        };
        let elapsed = now - *started_s;
        let target = interpolate(points, elapsed);
        let end_s = points.last().map_or(0.0, |p| p.time_from_start_s);
        let gripper_after = *gripper_after;
        let label = action.label();
        out.push(Command::SendJointPositions(target.clone()));
        if elapsed < end_s {
            return;
        }
        let tol = self.config.joint_tolerance_rad;
        let reached = self.last_obs.as_ref().is_some_and(|o| {
            o.joint_positions_rad.len() == target.len()
                && o.joint_positions_rad
                    .iter()
                    .zip(&target)
                    .all(|(q, t)| (q - t).abs() <= tol)
        });
        if reached {
            if let Some(g) = gripper_after {
                let g = g.clamp(-1.0, 1.0);
                self.last_gripper = Some(g);
                out.push(Command::SendGripper(g));
                *gripper_since_s = Some(now);
            } else {
                let (actions, next) = (std::mem::take(actions), *index + 1);
                out.push(Command::ActionCompleted {
                    plan_index: next - 1,
                    id: actions[next - 1].id(),
                });
                self.start_action(actions, next, out);
            }
        } else if elapsed - end_s > self.config.settle_timeout_s {
            let msg = format!(
                "{label} not reached within {} s of its end",
                self.config.settle_timeout_s
            );
            self.finish(Outcome::TampFailure, msg, out);
        }
    }

    fn switch_to(&mut self, controller: Controller, out: &mut Vec<Command>) {
        if self.active_controller != Some(controller) {
            self.active_controller = Some(controller);
            out.push(Command::SwitchController(controller));
        }
    }

    fn open(&mut self, kind: SegmentKind, id: ActionId, out: &mut Vec<Command>) {
        let index = self.next_segment;
        self.next_segment += 1;
        out.push(Command::SegmentStart {
            index,
            kind,
            action: id.label(),
            id: id.clone(),
            time_s: self.now_s,
        });
        self.open_segment = Some(OpenSegment {
            index,
            kind,
            id,
            since_s: self.now_s,
        });
    }

    fn close_segment(&mut self, completed: bool, out: &mut Vec<Command>) {
        let Some(seg) = self.open_segment.take() else {
            return;
        };
        let duration = self.now_s - seg.since_s;
        match seg.kind {
            SegmentKind::Tamp => {
                self.stats.tamp_segments += 1;
                self.stats.tamp_time_s += duration;
            }
            SegmentKind::Human => {
                self.stats.human_segments += 1;
                self.stats.human_time_s += duration;
            }
            SegmentKind::Policy => {
                self.stats.policy_segments += 1;
                self.stats.policy_time_s += duration;
            }
        }
        out.push(Command::SegmentEnd {
            index: seg.index,
            kind: seg.kind,
            action: seg.id.label(),
            id: seg.id,
            time_s: self.now_s,
            completed,
        });
    }

    /// Ends the episode: stops the robot, gives back the operator or stops the policy, closes
    /// the open segment, and reports.
    fn finish(&mut self, outcome: Outcome, message: String, out: &mut Vec<Command>) {
        let success = outcome == Outcome::Success;
        let state = std::mem::replace(&mut self.state, State::Done);
        if outcome != Outcome::RobotLost {
            match self.active_controller {
                Some(Controller::Osc) => out.push(Command::SendTwist(Twist::ZERO)),
                Some(Controller::JointPosition) => {
                    if let Some(obs) = &self.last_obs {
                        out.push(Command::SendJointPositions(obs.joint_positions_rad.clone()));
                    }
                }
                None => {}
            }
        }
        match state {
            State::WaitingForOperator { since_s, .. } => {
                self.stats.waiting_time_s += self.now_s - since_s;
                out.push(Command::Release {
                    demo_completed: false,
                });
            }
            State::Controlling {
                by: Source::Operator,
                ..
            } => out.push(Command::Release {
                demo_completed: false,
            }),
            State::Controlling {
                by: Source::Policy, ..
            } => out.push(Command::StopPolicy),
            _ => {}
        }
        self.close_segment(success, out);
        let report = EpisodeReport {
            outcome,
            message,
            stats: self.stats.clone(),
            duration_s: self.now_s - self.start_s,
        };
        self.report = Some(report.clone());
        out.push(Command::Finished(report));
    }
}

/// Checks a plan's joint trajectories against the robot's joint count.
fn validate_plan(plan: &Plan, joints: usize) -> Result<(), String> {
    for action in &plan.actions {
        let ActionBody::Joint {
            points,
            gripper_after,
        } = &action.body
        else {
            continue;
        };
        let label = action.label();
        if points.is_empty() {
            return Err(format!("{label} has no trajectory points"));
        }
        if gripper_after.is_some_and(|g| !g.is_finite()) {
            return Err(format!("{label} has a non-finite gripper command"));
        }
        let mut last_t = f64::NEG_INFINITY;
        for p in points {
            if !p.time_from_start_s.is_finite() || p.time_from_start_s < 0.0 {
                return Err(format!("{label} has a bad point time"));
            }
            if p.time_from_start_s <= last_t {
                return Err(format!("{label}: point times must increase"));
            }
            last_t = p.time_from_start_s;
            if p.positions_rad.len() != joints {
                return Err(format!(
                    "{label}: point has {} joints, robot has {joints}",
                    p.positions_rad.len()
                ));
            }
            if p.positions_rad.iter().any(|q| !q.is_finite()) {
                return Err(format!("{label} has a non-finite joint position"));
            }
        }
    }
    Ok(())
}

/// Piecewise-linear interpolation of a (validated, non-empty) trajectory at `t_s`.
fn interpolate(points: &[crate::types::TrajectoryPoint], t_s: f64) -> Vec<f64> {
    let first = &points[0];
    if t_s <= first.time_from_start_s {
        return first.positions_rad.clone();
    }
    for w in points.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        if t_s <= b.time_from_start_s {
            let k = (t_s - a.time_from_start_s) / (b.time_from_start_s - a.time_from_start_s);
            return a
                .positions_rad
                .iter()
                .zip(&b.positions_rad)
                .map(|(x, y)| x + k * (y - x))
                .collect();
        }
    }
    points[points.len() - 1].positions_rad.clone()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::TrajectoryPoint;

    fn goal(mode: Mode) -> EpisodeGoal {
        EpisodeGoal {
            task: "square".into(),
            mode,
            time_limit_s: 100.0,
        }
    }

    #[test]
    fn invalid_goals_are_refused() {
        let mut g = goal(Mode::Human);
        g.time_limit_s = -1.0;
        let e = Episode::new(g, EpisodeConfig::default(), 0.0).unwrap_err();
        assert_eq!(e, GoalError::BadTimeLimit(-1.0));
        assert_eq!(
            Episode::invalid_goal_report(&e).outcome,
            Outcome::InvalidGoal
        );
        let mut g = goal(Mode::Human);
        g.task = " ".into();
        assert_eq!(
            Episode::new(g, EpisodeConfig::default(), 0.0).unwrap_err(),
            GoalError::EmptyTask
        );
        let mut g = goal(Mode::Human);
        g.time_limit_s = f64::NAN;
        assert!(Episode::new(g, EpisodeConfig::default(), 0.0).is_err());
        let c = EpisodeConfig {
            human_timeout_s: 0.0,
            ..EpisodeConfig::default()
        };
        assert!(matches!(
            Episode::new(goal(Mode::Human), c, 0.0),
            Err(GoalError::BadParameter {
                name: "human_timeout_s",
                ..
            })
        ));
    }

    #[test]
    fn interpolation_is_piecewise_linear_and_clamped() {
        let pts = vec![
            TrajectoryPoint {
                time_from_start_s: 0.0,
                positions_rad: vec![0.0],
            },
            TrajectoryPoint {
                time_from_start_s: 1.0,
                positions_rad: vec![1.0],
            },
            TrajectoryPoint {
                time_from_start_s: 3.0,
                positions_rad: vec![0.0],
            },
        ];
        assert_eq!(interpolate(&pts, -1.0), vec![0.0]);
        assert_eq!(interpolate(&pts, 0.5), vec![0.5]);
        assert_eq!(interpolate(&pts, 2.0), vec![0.5]);
        assert_eq!(interpolate(&pts, 9.0), vec![0.0]);
    }

    #[test]
    fn bad_plans_fail_as_tamp_failures() {
        let mut ep = Episode::new(goal(Mode::Human), EpisodeConfig::default(), 0.0).unwrap();
        let cmds = ep.handle(Event::Observation(Observation {
            time_s: 0.0,
            joint_positions_rad: vec![0.0; 2],
            ..Observation::default()
        }));
        let Some(Command::RequestPlan { request_id, .. }) = cmds.first().cloned() else {
            panic!("expected a plan request, got {cmds:?}");
        };
        // An answer to another request is ignored.
        assert!(ep
            .handle(Event::PlanResult {
                time_s: 0.1,
                request_id: request_id + 7,
                result: Err("old".into()),
            })
            .is_empty());
        let plan = Plan {
            actions: vec![Action {
                name: "move".into(),
                args: vec![],
                body: ActionBody::Joint {
                    points: vec![TrajectoryPoint {
                        time_from_start_s: 0.0,
                        positions_rad: vec![0.0; 3],
                    }],
                    gripper_after: None,
                },
            }],
        };
        ep.handle(Event::PlanResult {
            time_s: 0.2,
            request_id,
            result: Ok(plan),
        });
        let r = ep.report().unwrap();
        assert_eq!(r.outcome, Outcome::TampFailure);
        assert!(r.message.contains("3 joints"), "{}", r.message);
    }

    #[test]
    fn events_after_the_end_do_nothing() {
        let mut ep = Episode::new(goal(Mode::Human), EpisodeConfig::default(), 0.0).unwrap();
        let cmds = ep.handle(Event::Cancel { time_s: 0.5 });
        assert!(
            matches!(cmds.last(), Some(Command::Finished(r)) if r.outcome == Outcome::Cancelled)
        );
        assert!(ep.handle(Event::Tick { time_s: 1.0 }).is_empty());
        assert_eq!(ep.phase(), Phase::Done);
    }
}
