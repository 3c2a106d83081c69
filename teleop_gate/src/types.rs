//! Plain value types the gate works with. A node converts ROS messages to and from these at its
//! edge; nothing here depends on a message crate.

use std::fmt;

/// A ground literal such as `Attached(nut, peg)`.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Literal {
    /// Predicate name, e.g. `Attached`.
    pub predicate: String,
    /// Ground arguments (object names), in order.
    pub args: Vec<String>,
}

impl Literal {
    /// Builds a literal from a predicate and its arguments.
    pub fn new(predicate: impl Into<String>, args: &[&str]) -> Self {
        Self {
            predicate: predicate.into(),
            args: args.iter().map(|a| (*a).to_owned()).collect(),
        }
    }
}

impl fmt::Display for Literal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}({})", self.predicate, self.args.join(", "))
    }
}

/// One point of a joint-space trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryPoint {
    /// Time of this point, measured from the start of the action, in seconds.
    pub time_from_start_s: f64,
    /// Joint positions in radians, one per arm joint.
    pub positions_rad: Vec<f64>,
}

/// What an action asks of the robot.
#[derive(Debug, Clone, PartialEq)]
pub enum ActionBody {
    /// A planned motion, run through the joint position controller.
    Joint {
        /// The trajectory; times strictly increasing, all positions of the same length.
        points: Vec<TrajectoryPoint>,
        /// Gripper command sent once the trajectory is reached (−1 open … +1 closed), if any.
        gripper_after: Option<f64>,
    },
    /// A human action (`attach`): done by the operator (or a policy) until its effects hold.
    Human {
        /// Literals that must all hold in the observed state for the action to be done.
        effects: Vec<Literal>,
    },
}

/// An action's name and ground arguments: what the fleet queue, the recorder and the action's
/// feedback are told about it.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Default)]
pub struct ActionId {
    /// Action name, e.g. `attach`.
    pub name: String,
    /// Ground arguments of the action, in order.
    pub args: Vec<String>,
}

impl ActionId {
    /// A readable label such as `attach(nut, peg)`.
    pub fn label(&self) -> String {
        format!("{}({})", self.name, self.args.join(", "))
    }
}

/// One action of a plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Action {
    /// Action name, e.g. `move`, `pick`, `attach`.
    pub name: String,
    /// Ground arguments of the action.
    pub args: Vec<String>,
    /// What executing it means.
    pub body: ActionBody,
}

impl Action {
    /// True for a human action (paper: `is-human-action`).
    pub fn is_human(&self) -> bool {
        matches!(self.body, ActionBody::Human { .. })
    }

    /// A readable label such as `attach(nut, peg)`.
    pub fn label(&self) -> String {
        self.id().label()
    }

    /// The action's name and arguments.
    pub fn id(&self) -> ActionId {
        ActionId {
            name: self.name.clone(),
            args: self.args.clone(),
        }
    }
}

/// A plan: actions in execution order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Plan {
    /// The actions, first to run first.
    pub actions: Vec<Action>,
}

/// An end-effector twist in the robot base frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Twist {
    /// Linear velocity (x, y, z) in metres per second.
    pub linear_m_per_s: [f64; 3],
    /// Angular velocity (x, y, z) in radians per second.
    pub angular_rad_per_s: [f64; 3],
}

impl Twist {
    /// The zero twist (hold still).
    pub const ZERO: Twist = Twist {
        linear_m_per_s: [0.0; 3],
        angular_rad_per_s: [0.0; 3],
    };

    /// A twist from its linear and angular parts.
    pub fn new(linear_m_per_s: [f64; 3], angular_rad_per_s: [f64; 3]) -> Self {
        Self {
            linear_m_per_s,
            angular_rad_per_s,
        }
    }

    /// True when all six components are finite.
    pub fn is_finite(&self) -> bool {
        self.linear_m_per_s
            .iter()
            .chain(self.angular_rad_per_s.iter())
            .all(|v| v.is_finite())
    }
}

/// One observation of the robot and the task, as the gate sees it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Observation {
    /// Time of the observation in seconds (the same clock as every other event).
    pub time_s: f64,
    /// Measured joint positions in radians.
    pub joint_positions_rad: Vec<f64>,
    /// End-effector position in the base frame, metres.
    pub ee_position_m: [f64; 3],
    /// Goal-relevant literals that hold now (e.g. `Attached(nut, peg)`).
    pub literals: Vec<Literal>,
    /// Whether the task goal holds now.
    pub goal_satisfied: bool,
    /// Measured gripper opening (the two fingers together), metres; `None` when the robot
    /// does not report its fingers. With the last gripper command it decides the derived
    /// literal [`EMPTY_PREDICATE`] (see [`crate::Episode`]).
    pub gripper_opening_m: Option<f64>,
}

/// The predicate of the literal `Empty()` (the hand holds nothing), which the gate derives
/// itself from its last gripper command and the measured finger opening: the human `attach`
/// ends with it among its effects, so a human segment ends once the operator has let go.
pub const EMPTY_PREDICATE: &str = "Empty";

impl Observation {
    /// True when every literal of `effects` holds in this observation.
    pub fn satisfies(&self, effects: &[Literal]) -> bool {
        effects.iter().all(|e| self.literals.contains(e))
    }
}

/// Who does the human actions of an episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Mode {
    /// HITL-TAMP data collection: TAMP runs, the operator does the human actions.
    Human,
    /// Deployment: TAMP runs, a learned policy does the human actions.
    Policy,
    /// Conventional baseline: the operator does the whole task; no planning.
    FullTeleop,
    /// The ungated policy baseline: a learned policy does the whole task; no planning.
    FullPolicy,
}

impl Mode {
    /// Whether one human action spans the whole episode (no planning): FULL_TELEOP and
    /// FULL_POLICY.
    pub fn is_whole_task(self) -> bool {
        matches!(self, Mode::FullTeleop | Mode::FullPolicy)
    }
}

/// What the gate is doing now (the action's feedback).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Phase {
    /// Observing and waiting for a plan.
    Planning,
    /// Executing planned (non-human) actions.
    Tamp,
    /// Queued, waiting for the fleet queue to grant the operator.
    WaitingForOperator,
    /// The operator controls the robot.
    Human,
    /// A policy controls the robot.
    Policy,
    /// The episode ended; see the outcome.
    Done,
}

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Outcome {
    /// The goal holds.
    Success,
    /// The planner failed, timed out, gave an empty plan, or a planned motion was not tracked.
    /// Kept apart from human and policy failures, as the paper does.
    TampFailure,
    /// The operator did not finish a human segment in time.
    HumanTimeout,
    /// The operator ended the task without reaching the goal (FULL_TELEOP).
    HumanFailure,
    /// The policy did not finish a segment in time.
    PolicyFailure,
    /// The episode's time limit ran out.
    TimeLimit,
    /// The client cancelled the episode.
    Cancelled,
    /// The robot stopped reporting (no observation within the configured time).
    RobotLost,
    /// The fleet queue refused or dropped this robot.
    QueueFailure,
    /// The goal was rejected before anything ran.
    InvalidGoal,
}

/// Kind of a segment, as recorded for the bag and the statistics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SegmentKind {
    /// Planned motion run by TAMP.
    Tamp,
    /// Operator control.
    Human,
    /// Policy control.
    Policy,
}

/// Which low-level controller is active on the robot (ros2_control names).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Controller {
    /// `joint_position_controller`.
    JointPosition,
    /// `osc_controller` (end-effector twists).
    Osc,
}

impl Controller {
    /// The ros2_control controller name.
    pub fn ros_name(self) -> &'static str {
        match self {
            Controller::JointPosition => "joint_position_controller",
            Controller::Osc => "osc_controller",
        }
    }
}
