//! `teleop_gate`: the TAMP-gated executor of one robot (paper Algorithm 1) as a ROS 2 node, in
//! the robot's namespace (decision 0005). It serves the action `run_episode`
//! (hitl_tamp_msgs/action/RunEpisode) and runs each episode through the library's
//! [`teleop_gate::Episode`]:
//!
//! - calls `reset` (task, seed, `noise_level`), publishes `episode` START;
//! - observes `joint_states`, `ee_pose`, `objects/<observation_source>`, `task_state`;
//! - plans through `/plan_tamp`, runs motions on `joint_position_controller/commands` after
//!   `controller_manager/switch_controller`, gripper steps on `gripper_controller/commands`;
//! - at a human action calls `/fleet/enqueue`, takes the grant from `/fleet/status`
//!   (`active_robot`) or the enqueue answer (`queue_position` 0), switches to the OSC and
//!   forwards `teleop/delta_twist_cmds` and `teleop/gripper` (or `policy/*` in POLICY mode)
//!   through the safety filter to `osc_controller/delta_twist_cmds`; `teleop/segment_done` ends
//!   the segment; then `/fleet/release` and a replan;
//! - publishes `segment` events, `/fleet/heartbeat` (5 Hz), action feedback, and the result.
//!
//! One loop, run when a command arrives and at least every millisecond (`Wakeups`): no
//! callbacks, so every input becomes a library event in arrival order, stamped with the node's clock (`use_sim_time` follows `/clock`). Run with
//! `--help` for the parameters. Everything that opens DDS in tests runs in a private network
//! namespace.

use std::collections::VecDeque;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use hitl_core::panda::{ARM_JOINTS, JOINTS};

/// The two finger joints of `joint_states` (their sum is the gripper opening).
const FINGER_JOINTS: [&str; 2] = [JOINTS[7], JOINTS[8]];
use hitl_core::se3::Pose;
use hitl_ros::config::{NodeConfig, NodeSpec};
use hitl_ros::convert::{joint_positions_from_msg, pose_from_msg};
use hitl_ros::isolation::Isolation;
use hitl_ros::node::{create_node, RosNode};
use hitl_ros::params::{ParamDecl, Params, StringFormat};
use hitl_ros::qos;
use hitl_tamp_msgs::action::{RunEpisode, RunEpisodeFeedback, RunEpisodeGoal, RunEpisodeResult};
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::{
    builtin_interfaces::msg::Time, geometry_msgs::msg as geometry_msgs,
    sensor_msgs::msg as sensor_msgs, std_msgs::msg as std_msgs,
};
use hitl_tamp_msgs::std_ext::controller_manager_msgs::srv::{
    SwitchController, SwitchControllerRequest, SwitchControllerResponse,
};
use hitl_tamp_msgs::{msg, srv, RosAction, RosMessage, RosService, Validate};
use ros2_client::action::{
    ActionServer, CancelGoalResponse, GetResultResponse, GoalId, GoalInfo, GoalStatusEnum,
    SendGoalResponse,
};
use ros2_client::action_msgs::{CancelGoalResponseEnum, GoalStatus, GoalStatusArray};
use ros2_client::{Client, MessageTypeName, Publisher, Subscription};
use teleop_gate::ros::{self as conv, Held};
use teleop_gate::{
    Command, Controller, Episode, EpisodeConfig, EpisodeGoal, EpisodeReport, Event, Observation,
    Phase, SafetyConfig, SegmentKind, Source, Twist, WorkspaceBox,
};

/// The loop's longest wait: it runs when a command arrives (operator or policy twist,
/// gripper, segment done: [`Wakeups`]) and at least this often (sensors, services, the action,
/// timers).
const POLL_PERIOD: Duration = Duration::from_millis(1);
/// How often an unanswered `reset` is sent again, s.
const RESET_RESEND_S: f64 = 1.0;
/// Finished goals kept for late result requests.
const KEPT_GOALS: usize = 32;

fn spec() -> NodeSpec {
    NodeSpec::new(
        "teleop_gate",
        "TAMP-gated executor of one robot (paper Algorithm 1): serves run_episode, runs TAMP plans, hands human actions to the operator through the fleet queue.",
    )
    .usage("teleop_gate [--ros-args -r __ns:=/robot_0 ...]")
    .params([
        ParamDecl::string("robot_name", "")
            .format(StringFormat::NameOrEmpty)
            .describe("robot name in /fleet/* (\"\": the namespace without its leading slash)"),
        ParamDecl::string("operator", "scripted")
            .describe("who performs the human actions, written into EpisodeEvent.operator"),
        ParamDecl::double("control_rate_hz", 50.0)
            .units("Hz")
            .range_f64(1.0, 1000.0)
            .read_only()
            .describe("rate of trajectory set-points, timeout and staleness checks"),
        ParamDecl::double("plan_time_budget_s", 2.0)
            .units("s")
            .range_f64(0.01, 600.0)
            .describe("PlanTamp time_budget_s"),
        ParamDecl::double("plan_timeout_s", 10.0)
            .units("s")
            .range_f64(0.1, 3600.0)
            .describe("a plan request unanswered this long ends the episode TAMP_FAILURE (planner gone)"),
        ParamDecl::string("observation_source", "ground_truth")
            .one_of(&["ground_truth", "estimated"])
            .describe("objects topic the planner state comes from: objects/<observation_source>"),
        ParamDecl::string_array("observable_predicates", &["Attached", "Empty"])
            .describe("a human action's effects with these predicates are watched: Attached from task_state, Empty derived by the gate (see released_opening_m)"),
        ParamDecl::integer("noise_level", 0)
            .range_i64(0, 2)
            .describe("reset noise level: 0 none, 1 L1 (5 mm / 5 deg), 2 L2 (10 mm / 10 deg)"),
        ParamDecl::double_array("workspace_min_m", &[0.05, -0.6, 0.0])
            .units("m")
            .length(3)
            .describe("workspace box lower corner (x, y, z) for the TCP, base frame"),
        ParamDecl::double_array("workspace_max_m", &[0.95, 0.6, 0.9])
            .units("m")
            .length(3)
            .describe("workspace box upper corner (x, y, z) for the TCP, base frame"),
        ParamDecl::double("workspace_lookahead_s", 0.05)
            .units("s")
            .range_f64(0.0, 1.0)
            .describe("a twist is limited so this long of motion stays in the box"),
        ParamDecl::double("max_linear_speed_m_per_s", 0.25)
            .units("m/s")
            .range_f64(0.001, 2.0)
            .describe("linear speed limit of forwarded twists (scaled down, direction kept)"),
        ParamDecl::double("max_angular_speed_rad_per_s", 1.0)
            .units("rad/s")
            .range_f64(0.001, 10.0)
            .describe("angular speed limit of forwarded twists"),
        ParamDecl::double("stale_timeout_s", 0.1)
            .units("s")
            .range_f64(0.01, 1.0)
            .describe("operator or policy input older than this stops forwarding; the arm is halted"),
        ParamDecl::double("max_input_age_s", 0.5)
            .units("s")
            .range_f64(0.0, 60.0)
            .describe("an operator twist stamped more than this before (or after) the gate's clock is dropped, however fresh its arrival: a burst queued across a network, a clock offset across hosts beyond this; 0: off; unstamped twists (stamp 0) pass"),
        ParamDecl::double("robot_lost_timeout_s", 0.5)
            .units("s")
            .range_f64(0.05, 60.0)
            .describe("joint_states silent this long: ROBOT_LOST, heartbeat phase LOST"),
        ParamDecl::double("reset_timeout_s", 5.0)
            .units("s")
            .range_f64(0.1, 600.0)
            .describe("reset unanswered this long: ROBOT_LOST"),
        ParamDecl::double("human_timeout_s", 120.0)
            .units("s")
            .range_f64(0.1, 86400.0)
            .describe("a human segment longer than this: HUMAN_TIMEOUT"),
        ParamDecl::double("policy_timeout_s", 60.0)
            .units("s")
            .range_f64(0.1, 86400.0)
            .describe("a policy segment longer than this: POLICY_FAILURE"),
        ParamDecl::double("joint_tolerance_rad", 0.02)
            .units("rad")
            .range_f64(1e-4, 1.0)
            .describe("a trajectory is reached when every joint is this close to its last point"),
        ParamDecl::double("settle_timeout_s", 2.0)
            .units("s")
            .range_f64(0.01, 60.0)
            .describe("time after a trajectory's end to reach it, else TAMP_FAILURE"),
        ParamDecl::double("gripper_duration_s", 0.5)
            .units("s")
            .range_f64(0.01, 10.0)
            .describe("time given to a planned gripper step"),
        ParamDecl::double("released_opening_m", 0.07)
            .units("m")
            .range_f64(0.001, 0.2)
            .describe("the hand counts as empty (literal Empty) once last commanded open and the fingers (panda_finger_joint1 + 2 of joint_states) are this far apart; the command alone when joint_states has no fingers"),
        ParamDecl::integer("max_plans", 10)
            .range_i64(1, 1000)
            .describe("plan requests per episode; one more is a TAMP_FAILURE"),
        ParamDecl::double("heartbeat_rate_hz", 5.0)
            .units("Hz")
            .range_f64(1.0, 100.0)
            .describe("/fleet/heartbeat rate (decision 0005: 5 Hz; the queue drops a robot silent for 1 s)"),
        ParamDecl::double("feedback_rate_hz", 5.0)
            .units("Hz")
            .range_f64(0.1, 100.0)
            .describe("run_episode feedback rate (also sent on every phase change)"),
        ParamDecl::string("bag_root", "bags")
            .describe("result.bag_path = <bag_root>/<task>/<robot>/<robot>-<sequence> when the goal records"),
        ParamDecl::string("base_frame_id", "panda_link0")
            .describe("frame_id of the twists sent to the OSC"),
    ])
}

/// The library configuration from the parameters.
fn episode_config(p: &Params) -> Result<EpisodeConfig> {
    let corner = |name: &str| -> Result<[f64; 3]> {
        let v = p.f64_array(name)?;
        Ok([v[0], v[1], v[2]])
    };
    let lost = p.f64("robot_lost_timeout_s")?;
    Ok(EpisodeConfig {
        safety: SafetyConfig {
            max_linear_speed_m_per_s: p.f64("max_linear_speed_m_per_s")?,
            max_angular_speed_rad_per_s: p.f64("max_angular_speed_rad_per_s")?,
            workspace: WorkspaceBox {
                min_m: corner("workspace_min_m")?,
                max_m: corner("workspace_max_m")?,
            },
            workspace_lookahead_s: p.f64("workspace_lookahead_s")?,
            stale_after_s: p.f64("stale_timeout_s")?,
        },
        plan_timeout_s: p.f64("plan_timeout_s")?,
        human_timeout_s: p.f64("human_timeout_s")?,
        policy_timeout_s: p.f64("policy_timeout_s")?,
        robot_timeout_s: lost,
        joint_tolerance_rad: p.f64("joint_tolerance_rad")?,
        settle_timeout_s: p.f64("settle_timeout_s")?,
        gripper_duration_s: p.f64("gripper_duration_s")?,
        max_plans: u32::try_from(p.i64("max_plans")?)?,
        released_opening_m: p.f64("released_opening_m")?,
    })
}

/// The robot's name: the parameter, else the namespace without its leading slash.
fn robot_name(config: &NodeConfig) -> Result<String> {
    let set = config.params().str("robot_name")?;
    let name = if set.is_empty() {
        config.namespace().trim_matches('/').replace('/', "_")
    } else {
        set.to_string()
    };
    anyhow::ensure!(
        !name.is_empty(),
        "no robot name: start the node in the robot's namespace (-r __ns:=/robot_0) or set -p robot_name:=..."
    );
    Ok(name)
}

fn ty(package: &str, name: &str) -> MessageTypeName {
    MessageTypeName::new(package, name)
}

type RunEpisodeServer = ActionServer<RunEpisodeGoal, RunEpisodeResult, RunEpisodeFeedback>;

struct Io {
    joint_states: Subscription<sensor_msgs::JointState>,
    ee_pose: Subscription<geometry_msgs::PoseStamped>,
    objects: Subscription<msg::ObjectStateArray>,
    task_state: Subscription<msg::TaskState>,
    teleop_twist: Subscription<geometry_msgs::TwistStamped>,
    teleop_gripper: Subscription<std_msgs::Float64MultiArray>,
    teleop_done: Subscription<std_msgs::Empty>,
    policy_twist: Subscription<geometry_msgs::TwistStamped>,
    policy_gripper: Subscription<std_msgs::Float64MultiArray>,
    fleet_status: Subscription<msg::FleetStatus>,
    joint_cmd: Publisher<std_msgs::Float64MultiArray>,
    twist_cmd: Publisher<geometry_msgs::TwistStamped>,
    gripper_cmd: Publisher<std_msgs::Float64MultiArray>,
    segment: Publisher<msg::Segment>,
    episode: Publisher<msg::EpisodeEvent>,
    heartbeat: Publisher<msg::RobotStatus>,
    switch: Client<SwitchControllerRequest, SwitchControllerResponse>,
    reset: Client<srv::ResetSceneRequest, srv::ResetSceneResponse>,
    plan: Client<srv::PlanTampRequest, srv::PlanTampResponse>,
    enqueue: Client<srv::EnqueueRobotRequest, srv::EnqueueRobotResponse>,
    release: Client<srv::ReleaseRobotRequest, srv::ReleaseRobotResponse>,
    action: RunEpisodeServer,
}

fn open(node: &mut RosNode, observation_source: &str) -> Result<Io> {
    let sensor = qos::sensor();
    let command = qos::command();
    let service = qos::service();
    let f64s = || ty("std_msgs", "Float64MultiArray");
    let twist = || ty("geometry_msgs", "TwistStamped");
    Ok(Io {
        joint_states: node.create_subscription(
            "joint_states",
            ty("sensor_msgs", "JointState"),
            &sensor,
        )?,
        ee_pose: node.create_subscription(
            "ee_pose",
            ty("geometry_msgs", "PoseStamped"),
            &sensor,
        )?,
        objects: node.create_subscription(
            &format!("objects/{observation_source}"),
            msg::ObjectStateArray::message_type_name(),
            &sensor,
        )?,
        task_state: node.create_subscription(
            "task_state",
            msg::TaskState::message_type_name(),
            &qos::latched(),
        )?,
        teleop_twist: node.create_subscription("teleop/delta_twist_cmds", twist(), &command)?,
        teleop_gripper: node.create_subscription("teleop/gripper", f64s(), &command)?,
        teleop_done: node.create_subscription(
            "teleop/segment_done",
            ty("std_msgs", "Empty"),
            &command,
        )?,
        policy_twist: node.create_subscription("policy/delta_twist_cmds", twist(), &command)?,
        policy_gripper: node.create_subscription("policy/gripper", f64s(), &command)?,
        fleet_status: node.create_subscription(
            "/fleet/status",
            msg::FleetStatus::message_type_name(),
            &qos::latched(),
        )?,
        joint_cmd: node.create_publisher("joint_position_controller/commands", f64s(), &command)?,
        twist_cmd: node.create_publisher("osc_controller/delta_twist_cmds", twist(), &command)?,
        gripper_cmd: node.create_publisher("gripper_controller/commands", f64s(), &command)?,
        segment: node.create_publisher(
            "segment",
            msg::Segment::message_type_name(),
            &qos::event(),
        )?,
        episode: node.create_publisher(
            "episode",
            msg::EpisodeEvent::message_type_name(),
            &qos::event(),
        )?,
        heartbeat: node.create_publisher(
            "/fleet/heartbeat",
            msg::RobotStatus::message_type_name(),
            &sensor,
        )?,
        switch: node.create_client(
            "controller_manager/switch_controller",
            &SwitchController::service_type_name(),
            &service,
        )?,
        reset: node.create_client("reset", &srv::ResetScene::service_type_name(), &service)?,
        plan: node.create_client("/plan_tamp", &srv::PlanTamp::service_type_name(), &service)?,
        enqueue: node.create_client(
            "/fleet/enqueue",
            &srv::EnqueueRobot::service_type_name(),
            &service,
        )?,
        release: node.create_client(
            "/fleet/release",
            &srv::ReleaseRobot::service_type_name(),
            &service,
        )?,
        action: node.create_action_server(
            "run_episode",
            &RunEpisode::action_type_name(),
            qos::action_server(),
        )?,
    })
}

/// What the gate last sensed of its robot (times on the node's clock, at reception).
#[derive(Default)]
struct Sensed {
    joint_state: Option<sensor_msgs::JointState>,
    arm_rad: Vec<f64>,
    joints_at_s: Option<f64>,
    ee: Option<Pose>,
    ee_position_m: [f64; 3],
    objects: Vec<msg::ObjectState>,
    /// Header stamp of the last objects message (s, the simulator's clock).
    objects_stamp_s: Option<f64>,
    task: Option<msg::TaskState>,
}

enum Stage {
    /// Waiting for the `reset` answer. The request is sent again every [`RESET_RESEND_S`]
    /// (a request sent before the client matched the server is lost; a reset is idempotent).
    /// Wall-clock times: a simulated clock stands still while the simulator is not there.
    Resetting {
        requests: Vec<ros2_client::service::request_id::RmwRequestId>,
        since: Instant,
        sent: Instant,
    },
    /// Reset done at `since_s`; observations count once the sim reports the new episode.
    Active { since_s: f64, observed: bool },
}

/// One running episode.
struct Running {
    goal_id: GoalId,
    goal: RunEpisodeGoal,
    episode: Episode,
    sequence: u32,
    id: String,
    stage: Stage,
    plan_request: Option<(ros2_client::service::request_id::RmwRequestId, u64)>,
    plan_msgs: Vec<msg::PlanAction>,
    held: Held,
    enqueue_request: Option<ros2_client::service::request_id::RmwRequestId>,
    /// When the enqueue answer came (a grant on /fleet/status counts after it).
    enqueue_answered_s: Option<f64>,
    waiting_since_s: Option<f64>,
    granted_at_s: Option<f64>,
    segment_start_step: Option<u64>,
    human_steps: u64,
    demos: u32,
    last_phase: Phase,
    last_feedback_s: f64,
    /// Stamp of the first `task_state` of this episode (s): estimates stamped before it
    /// describe the previous scene.
    first_state_stamp_s: Option<f64>,
    /// A plan request held until an estimate of this episode's scene arrives (request id, task).
    deferred_plan: Option<(u64, String)>,
}

struct GoalRecord {
    id: GoalId,
    accepted: ros2_client::builtin_interfaces::Time,
    status: GoalStatusEnum,
    result: Option<RunEpisodeResult>,
}

/// Where a cancel request's goal id sits (ros2-client keeps the field private; it is read back
/// through serde).
#[derive(serde::Deserialize)]
struct CancelRequestFields {
    goal_info: GoalInfo,
}

struct Gate {
    node: RosNode,
    io: Io,
    robot: String,
    operator: String,
    config: EpisodeConfig,
    noise_level: u8,
    plan_time_budget_s: f64,
    observable: Vec<String>,
    robot_lost_timeout_s: f64,
    /// `observation_source` is `estimated`: the first plan waits for an estimate from a cloud
    /// taken after the reset (perception publishes at the camera's rate, so the last estimate
    /// at the reset shows the previous episode's scene).
    estimated: bool,
    reset_timeout_s: f64,
    bag_root: String,
    base_frame: String,
    tick_period_s: f64,
    heartbeat_period_s: f64,
    feedback_period_s: f64,
    sensed: Sensed,
    run: Option<Running>,
    goals: VecDeque<GoalRecord>,
    result_waiters: Vec<(ros2_client::service::request_id::RmwRequestId, GoalId)>,
    next_sequence: u32,
    episodes_completed: u32,
    demos_completed: u32,
    next_tick_s: f64,
    next_heartbeat_s: f64,
    /// When the loop last ran (gate clock, s): a long gap is a stalled host (issue 15).
    last_spin_s: f64,
    /// `max_input_age_s` (0: off).
    max_input_age_s: f64,
    /// Operator twists dropped for their stamp's age, and when that was last logged.
    aged_twists: u64,
    aged_logged_s: f64,
}

/// A header stamp in seconds.
fn stamp_s(h: &std_msgs::Header) -> f64 {
    f64::from(h.stamp.sec) + f64::from(h.stamp.nanosec) * 1e-9
}

fn stamp_of(node: &RosNode) -> Time {
    node.stamp_now()
}

fn lib_twist(m: &geometry_msgs::TwistStamped) -> Twist {
    let (l, a) = (&m.twist.linear, &m.twist.angular);
    // Unchecked: the library drops and counts non-finite twists.
    Twist::new([l.x, l.y, l.z], [a.x, a.y, a.z])
}

/// The next time a periodic job is due after it ran at `now`: one period after the last due
/// time, or one period from now when it fell behind (or the clock stood still, as a simulated
/// clock does before the first `/clock`), so it never runs on every poll.
fn next_due(due_s: f64, period_s: f64, now_s: f64) -> f64 {
    let next = due_s + period_s;
    if next <= now_s {
        now_s + period_s
    } else {
        next
    }
}

/// The report of an episode cancelled before the state machine ran (during the reset).
fn cancelled_report(message: &str) -> EpisodeReport {
    EpisodeReport {
        outcome: teleop_gate::Outcome::Cancelled,
        message: message.to_string(),
        stats: teleop_gate::EpisodeStats::default(),
        duration_s: 0.0,
    }
}

fn other(c: Controller) -> Controller {
    match c {
        Controller::JointPosition => Controller::Osc,
        Controller::Osc => Controller::JointPosition,
    }
}

impl Gate {
    fn now_s(&self) -> f64 {
        self.node.node().time_now().to_nanos() as f64 * 1e-9
    }

    fn header(&self, frame: &str) -> std_msgs::Header {
        std_msgs::Header {
            stamp: stamp_of(&self.node),
            frame_id: frame.to_string(),
        }
    }

    fn robot_lost(&self, now: f64) -> bool {
        self.sensed
            .joints_at_s
            .is_some_and(|t| now - t > self.robot_lost_timeout_s)
    }

    // ---- the action protocol --------------------------------------------------------------

    fn publish_statuses(&self) {
        let status_list = self
            .goals
            .iter()
            .map(|g| GoalStatus {
                goal_info: GoalInfo {
                    goal_id: g.id,
                    stamp: g.accepted,
                },
                status: g.status,
            })
            .collect();
        if let Err(e) = self
            .io
            .action
            .send_goal_statuses(GoalStatusArray { status_list })
        {
            log::warn!("run_episode: publishing goal statuses: {e:?}");
        }
    }

    fn record_goal(&mut self, id: GoalId) -> ros2_client::builtin_interfaces::Time {
        let accepted = ros2_client::builtin_interfaces::Time::now();
        self.goals.push_back(GoalRecord {
            id,
            accepted,
            status: GoalStatusEnum::Executing,
            result: None,
        });
        while self.goals.len() > KEPT_GOALS {
            self.goals.pop_front();
        }
        accepted
    }

    /// Sets a goal's final status and result, answers whoever waits for it.
    fn end_goal(&mut self, id: GoalId, status: GoalStatusEnum, result: RunEpisodeResult) {
        if let Some(g) = self.goals.iter_mut().find(|g| g.id == id) {
            g.status = status;
            g.result = Some(result);
        }
        self.answer_result_waiters();
        self.publish_statuses();
    }

    fn answer_result_waiters(&mut self) {
        let goals = &self.goals;
        let server = &self.io.action;
        self.result_waiters.retain(|(req, id)| {
            let Some(g) = goals.iter().find(|g| g.id == *id) else {
                // Unknown (or long forgotten) goal: answer UNKNOWN, as rclcpp does.
                let _ = server.send_result(
                    *req,
                    GetResultResponse {
                        status: GoalStatusEnum::Unknown,
                        result: RunEpisodeResult::default(),
                    },
                );
                return false;
            };
            match &g.result {
                Some(r) => {
                    if let Err(e) = server.send_result(
                        *req,
                        GetResultResponse {
                            status: g.status,
                            result: r.clone(),
                        },
                    ) {
                        log::warn!("run_episode: sending a result: {e:?}");
                    }
                    false
                }
                None => true,
            }
        });
    }

    /// A goal is refused with a message: accepted at the protocol level so that the client gets
    /// the INVALID_GOAL result and its message (a protocol-level rejection carries no text).
    fn refuse(
        &mut self,
        req: ros2_client::service::request_id::RmwRequestId,
        id: GoalId,
        why: String,
    ) {
        log::warn!("run_episode: goal refused: {why}");
        let accepted = self.record_goal(id);
        let _ = self.io.action.send_goal_response(
            req,
            SendGoalResponse {
                accepted: true,
                stamp: accepted,
            },
        );
        let result = RunEpisodeResult {
            outcome: RunEpisodeResult::INVALID_GOAL,
            message: why,
            ..RunEpisodeResult::default()
        };
        self.end_goal(id, GoalStatusEnum::Aborted, result);
    }

    fn reset_request(&self, goal: &RunEpisodeGoal) -> srv::ResetSceneRequest {
        srv::ResetSceneRequest {
            task: goal.task.clone(),
            seed: goal.seed,
            noise_level: self.noise_level,
        }
    }

    fn validate_goal(&self, goal: &RunEpisodeGoal) -> Result<EpisodeGoal, String> {
        goal.validate()
            .map_err(|e| format!("malformed goal: {e}"))?;
        let mode = conv::mode_from_msg(goal.mode).ok_or_else(|| {
            format!(
                "unknown mode {} (HUMAN=0, POLICY=1, FULL_TELEOP=2, FULL_POLICY=3)",
                goal.mode
            )
        })?;
        if hitl_core::task::builtin(&goal.task).is_none() {
            let known: Vec<&str> = hitl_core::task::BUILTIN_TASK_FILES
                .iter()
                .map(|(f, _)| f.trim_end_matches(".toml"))
                .collect();
            return Err(format!(
                "unknown task `{}` (known: {})",
                goal.task,
                known.join(", ")
            ));
        }
        if !(goal.time_limit_s.is_finite() && goal.time_limit_s > 0.0) {
            return Err(format!(
                "time_limit_s must be finite and > 0 s, got {}",
                goal.time_limit_s
            ));
        }
        Ok(EpisodeGoal {
            task: goal.task.clone(),
            mode,
            time_limit_s: goal.time_limit_s,
        })
    }

    fn poll_action(&mut self) {
        while let Ok(Some((req, send_goal))) = self.io.action.receive_goal() {
            let id = send_goal.goal_id;
            let goal = send_goal.goal;
            if let Some(run) = &self.run {
                let why = format!(
                    "episode {} is still running on {}; cancel it or wait for its result",
                    run.id, self.robot
                );
                self.refuse(req, id, why);
                continue;
            }
            let now = self.now_s();
            let episode = self
                .validate_goal(&goal)
                .and_then(|g| Episode::new(g, self.config.clone(), now).map_err(|e| e.to_string()));
            let episode = match episode {
                Ok(e) => e,
                Err(why) => {
                    self.refuse(req, id, why);
                    continue;
                }
            };
            let accepted = self.record_goal(id);
            let _ = self.io.action.send_goal_response(
                req,
                SendGoalResponse {
                    accepted: true,
                    stamp: accepted,
                },
            );
            self.publish_statuses();
            let sequence = self.next_sequence;
            self.next_sequence += 1;
            let request = match self.io.reset.send_request(self.reset_request(&goal)) {
                Ok(r) => r,
                Err(e) => {
                    let result = RunEpisodeResult {
                        outcome: RunEpisodeResult::ROBOT_LOST,
                        message: format!("sending reset: {e:?}"),
                        ..RunEpisodeResult::default()
                    };
                    self.end_goal(id, GoalStatusEnum::Aborted, result);
                    continue;
                }
            };
            let episode_id = conv::episode_id(&self.robot, sequence);
            log::info!(
                "episode {episode_id}: task {}, seed {}, mode {}, time limit {} s",
                goal.task,
                goal.seed,
                goal.mode,
                goal.time_limit_s
            );
            self.run = Some(Running {
                goal_id: id,
                goal,
                last_phase: episode.phase(),
                episode,
                sequence,
                id: episode_id,
                stage: Stage::Resetting {
                    requests: vec![request],
                    since: Instant::now(),
                    sent: Instant::now(),
                },
                plan_request: None,
                plan_msgs: Vec::new(),
                held: Held::default(),
                enqueue_request: None,
                enqueue_answered_s: None,
                waiting_since_s: None,
                granted_at_s: None,
                segment_start_step: None,
                human_steps: 0,
                demos: 0,
                last_feedback_s: f64::NEG_INFINITY,
                first_state_stamp_s: None,
                deferred_plan: None,
            });
        }
        loop {
            let (req, cancel) = match self.io.action.receive_cancel_request() {
                Ok(Some(r)) => r,
                Ok(None) => break,
                Err(e) => {
                    log::warn!("run_episode: reading a cancel request: {e:?}");
                    break;
                }
            };
            let target = serde_json::to_value(&cancel)
                .ok()
                .and_then(|v| serde_json::from_value::<CancelRequestFields>(v).ok())
                .map(|c| c.goal_info.goal_id);
            let running = self.run.as_ref().map(|r| r.goal_id);
            let cancels = match (running, target) {
                // A zero id cancels every goal (the one running); else it must be ours.
                (Some(run), Some(t)) => t == GoalId::ZERO || t == run,
                (Some(_), None) => true,
                (None, _) => false,
            };
            let goals_canceling = if cancels {
                let run_id = running.expect("cancels implies running");
                let g = self.goals.iter_mut().find(|g| g.id == run_id);
                g.map(|g| {
                    g.status = GoalStatusEnum::Canceling;
                    vec![GoalInfo {
                        goal_id: g.id,
                        stamp: g.accepted,
                    }]
                })
                .unwrap_or_default()
            } else {
                Vec::new()
            };
            let return_code = if cancels {
                CancelGoalResponseEnum::None
            } else if target.is_some_and(|t| self.goals.iter().any(|g| g.id == t)) {
                CancelGoalResponseEnum::GoalTerminated
            } else {
                CancelGoalResponseEnum::UnknownGoal
            };
            let _ = self.io.action.send_cancel_response(
                req,
                CancelGoalResponse {
                    return_code,
                    goals_canceling,
                },
            );
            if cancels {
                self.publish_statuses();
                let now = self.now_s();
                log::info!("run_episode: cancel requested");
                if matches!(
                    self.run.as_ref().map(|r| &r.stage),
                    Some(Stage::Resetting { .. })
                ) {
                    // Nothing moved yet: end without an episode START.
                    let report = cancelled_report("cancelled by the client during the reset");
                    self.finish(report, Phase::Planning);
                } else {
                    self.feed(Event::Cancel { time_s: now });
                }
            }
        }
        while let Ok(Some((req, get))) = self.io.action.receive_result_request() {
            self.result_waiters.push((req, get.goal_id));
        }
        if !self.result_waiters.is_empty() {
            self.answer_result_waiters();
        }
    }

    // ---- inputs ---------------------------------------------------------------------------

    fn poll_sensors(&mut self, now: f64) {
        while let Ok(Some((m, _))) = self.io.ee_pose.take() {
            match pose_from_msg(&m.pose, "ee_pose.pose") {
                Ok(p) => {
                    let t = p.translation.vector;
                    self.sensed.ee_position_m = [t.x, t.y, t.z];
                    self.sensed.ee = Some(p);
                }
                Err(e) => log::warn!("ee_pose: {e}; ignored"),
            }
        }
        while let Ok(Some((m, _))) = self.io.objects.take() {
            self.sensed.objects = m.objects;
            self.sensed.objects_stamp_s = Some(stamp_s(&m.header));
        }
        while let Ok(Some((m, _))) = self.io.task_state.take() {
            if let Some(run) = &mut self.run {
                if let Stage::Active { observed, .. } = &mut run.stage {
                    let this_episode = m.task == run.goal.task && m.seed == run.goal.seed;
                    if this_episode && !*observed {
                        run.first_state_stamp_s = Some(stamp_s(&m.header));
                    }
                    *observed |= this_episode;
                }
            }
            self.sensed.task = Some(m);
        }
        let mut fresh = false;
        while let Ok(Some((m, _))) = self.io.joint_states.take() {
            match joint_positions_from_msg(&m, &ARM_JOINTS) {
                Ok(q) => {
                    self.sensed.arm_rad = q;
                    self.sensed.joint_state = Some(m);
                    self.sensed.joints_at_s = Some(now);
                    fresh = true;
                }
                Err(e) => log::warn!("joint_states: {e}; ignored"),
            }
        }
        if fresh {
            if let Some(obs) = self.observation(now) {
                self.feed(Event::Observation(obs));
            }
        }
    }

    /// The library observation, once the reset episode is visible on `task_state`.
    fn observation(&self, now: f64) -> Option<Observation> {
        let run = self.run.as_ref()?;
        let Stage::Active { observed: true, .. } = run.stage else {
            return None;
        };
        let task = self.sensed.task.as_ref()?;
        self.sensed.ee.as_ref()?;
        Some(Observation {
            time_s: now,
            joint_positions_rad: self.sensed.arm_rad.clone(),
            ee_position_m: self.sensed.ee_position_m,
            literals: task
                .holding
                .iter()
                .filter_map(conv::literal_from_msg)
                .collect(),
            goal_satisfied: task.success,
            gripper_opening_m: self
                .sensed
                .joint_state
                .as_ref()
                .and_then(|m| joint_positions_from_msg(m, &FINGER_JOINTS).ok())
                .map(|f| f.iter().sum()),
        })
    }

    fn poll_commands(&mut self, now: f64) {
        let mut events = Vec::new();
        for (sub, source) in [
            (&self.io.teleop_twist, Source::Operator),
            (&self.io.policy_twist, Source::Policy),
        ] {
            while let Ok(Some((m, _))) = sub.take() {
                // Issue 18: a twist stamped too far from this gate's clock is dropped (it then
                // does not count as fresh input, so the stale rule halts the arm).
                let stamp = stamp_s(&m.header);
                let age = now - stamp;
                if source == Source::Operator
                    && self.max_input_age_s > 0.0
                    && stamp > 0.0
                    && (!age.is_finite() || age.abs() > self.max_input_age_s)
                {
                    self.aged_twists += 1;
                    if now - self.aged_logged_s >= 1.0 {
                        log::warn!(
                            "dropped an operator twist stamped {age:.3} s before this gate's clock (max_input_age_s {}; {} dropped so far): late input or clocks out of step across hosts",
                            self.max_input_age_s,
                            self.aged_twists
                        );
                        self.aged_logged_s = now;
                    }
                    continue;
                }
                events.push(Event::Twist {
                    time_s: now,
                    source,
                    twist: lib_twist(&m),
                });
            }
        }
        for (sub, source) in [
            (&self.io.teleop_gripper, Source::Operator),
            (&self.io.policy_gripper, Source::Policy),
        ] {
            while let Ok(Some((m, _))) = sub.take() {
                // One value, −1 open … +1 closed; anything else is dropped (NaN → library).
                let value = match m.data.as_slice() {
                    [v] => *v,
                    _ => f64::NAN,
                };
                events.push(Event::Gripper {
                    time_s: now,
                    source,
                    value,
                });
            }
        }
        while let Ok(Some(_)) = self.io.teleop_done.take() {
            events.push(Event::SegmentDone {
                time_s: now,
                source: Source::Operator,
            });
        }
        for e in events {
            self.feed(e);
        }
    }

    fn poll_services(&mut self, now: f64) {
        while let Ok(Some((id, resp))) = self.io.switch.receive_response() {
            if resp.ok {
                log::info!("switch_controller: {}", resp.message);
            } else {
                log::warn!("switch_controller ({id:?}) failed: {}", resp.message);
            }
        }
        while let Ok(Some((_, resp))) = self.io.release.receive_response() {
            log::info!(
                "fleet release: released {}: {}",
                resp.released,
                resp.message
            );
        }
        while let Ok(Some((id, resp))) = self.io.reset.receive_response() {
            self.on_reset(id, resp, now);
        }
        while let Ok(Some((id, resp))) = self.io.plan.receive_response() {
            let Some(run) = &mut self.run else { continue };
            let Some((rid, request_id)) = run.plan_request else {
                continue;
            };
            if rid != id {
                continue;
            }
            run.plan_request = None;
            log::info!(
                "plan {request_id}: status {} in {:.3} s, {} actions: {}",
                resp.status,
                resp.planning_time_s,
                resp.plan.len(),
                resp.message
            );
            for a in &resp.plan {
                log::debug!(
                    "  {}({}): human {}, {} points, gripper_after {}, effects {:?}",
                    a.name,
                    a.args.join(", "),
                    a.is_human,
                    a.trajectory.points.len(),
                    a.gripper_after,
                    a.effects
                        .iter()
                        .map(|e| format!("{}{}", if e.negated { "!" } else { "" }, e.predicate))
                        .collect::<Vec<_>>()
                );
            }
            let result = conv::plan_from_response(&resp, &self.sensed.arm_rad, &self.observable)
                .map(|(plan, kept)| {
                    run.plan_msgs = kept;
                    plan
                });
            self.feed(Event::PlanResult {
                time_s: now,
                request_id,
                result,
            });
        }
        while let Ok(Some((id, resp))) = self.io.enqueue.receive_response() {
            let Some(run) = &mut self.run else { continue };
            if run.enqueue_request != Some(id) {
                continue;
            }
            run.enqueue_request = None;
            log::info!(
                "fleet enqueue: accepted {}, position {}: {}",
                resp.accepted,
                resp.queue_position,
                resp.message
            );
            if !resp.accepted {
                self.feed(Event::QueueRejected {
                    time_s: now,
                    reason: resp.message,
                });
            } else {
                run.enqueue_answered_s = Some(now);
                if resp.queue_position == 0 {
                    self.grant(now);
                }
            }
        }
    }

    fn on_reset(
        &mut self,
        id: ros2_client::service::request_id::RmwRequestId,
        resp: srv::ResetSceneResponse,
        now: f64,
    ) {
        let header = self.header("");
        let Some(run) = &mut self.run else { return };
        let Stage::Resetting { requests, .. } = &run.stage else {
            return;
        };
        if !requests.contains(&id) {
            return;
        }
        if !resp.success {
            let (goal_id, message) = (run.goal_id, format!("reset refused: {}", resp.message));
            self.run = None;
            log::warn!("{message}");
            let result = RunEpisodeResult {
                outcome: RunEpisodeResult::INVALID_GOAL,
                message,
                ..RunEpisodeResult::default()
            };
            self.end_goal(goal_id, GoalStatusEnum::Aborted, result);
            return;
        }
        run.stage = Stage::Active {
            since_s: now,
            observed: false,
        };
        // The episode's clock starts now: the time limit and the robot timeout count from the
        // reset (with use_sim_time the clock may even have jumped from 0 meanwhile).
        match Episode::new(run.episode.goal().clone(), self.config.clone(), now) {
            Ok(e) => {
                run.last_phase = e.phase();
                run.episode = e;
            }
            Err(e) => log::error!("restarting the episode at the reset: {e}"),
        }
        let event = msg::EpisodeEvent {
            header,
            event: msg::EpisodeEvent::START,
            episode_id: run.id.clone(),
            robot: self.robot.clone(),
            task: run.goal.task.clone(),
            seed: run.goal.seed,
            mode: run.goal.mode,
            operator: self.operator.clone(),
            outcome: 0,
            message: resp.message,
        };
        if let Err(e) = self.io.episode.publish(event) {
            log::warn!("episode START: {e:?}");
        }
    }

    fn poll_fleet(&mut self, now: f64) {
        while let Ok(Some((status, _))) = self.io.fleet_status.take() {
            let Some(run) = &self.run else { continue };
            let active = status.active_robot == self.robot;
            match run.episode.phase() {
                Phase::WaitingForOperator if active && run.enqueue_answered_s.is_some() => {
                    self.grant(now)
                }
                Phase::Human
                    if !active
                        && run
                            .granted_at_s
                            .is_some_and(|t| now - t > 2.0 * self.heartbeat_period_s) =>
                {
                    let reason = format!(
                        "the fleet queue gave the operator to `{}`",
                        status.active_robot
                    );
                    self.feed(Event::QueueRejected {
                        time_s: now,
                        reason,
                    });
                }
                _ => {}
            }
        }
    }

    fn grant(&mut self, now: f64) {
        if let Some(run) = &mut self.run {
            if run.episode.phase() == Phase::WaitingForOperator {
                run.granted_at_s = Some(now);
                run.waiting_since_s = None;
                self.feed(Event::OperatorGranted { time_s: now });
            }
        }
    }

    // ---- the state machine and its commands ----------------------------------------------

    fn feed(&mut self, event: Event) {
        let Some(run) = &mut self.run else { return };
        if !matches!(run.stage, Stage::Active { .. }) {
            return;
        }
        let phase = run.episode.phase();
        let commands = run.episode.handle(event);
        self.carry_out(commands, phase);
    }

    fn step_now(&self) -> u64 {
        self.sensed.task.as_ref().map_or(0, |t| t.step)
    }

    fn carry_out(&mut self, commands: Vec<Command>, phase_before: Phase) {
        for command in commands {
            let now = self.now_s();
            match command {
                Command::SwitchController(c) => {
                    let req = SwitchControllerRequest {
                        activate_controllers: vec![c.ros_name().to_string()],
                        deactivate_controllers: vec![other(c).ros_name().to_string()],
                        // The other one may be inactive already: skip it rather than fail.
                        strictness: SwitchControllerRequest::BEST_EFFORT,
                        activate_asap: true,
                        ..Default::default()
                    };
                    if let Err(e) = self.io.switch.send_request(req) {
                        log::warn!("switch_controller to {}: {e:?}", c.ros_name());
                    }
                }
                Command::SendJointPositions(q) => {
                    let _ = self.io.joint_cmd.publish(std_msgs::Float64MultiArray {
                        data: q,
                        ..Default::default()
                    });
                }
                Command::SendTwist(t) => {
                    let [lx, ly, lz] = t.linear_m_per_s;
                    let [ax, ay, az] = t.angular_rad_per_s;
                    let mut m = geometry_msgs::TwistStamped {
                        header: self.header(&self.base_frame),
                        ..Default::default()
                    };
                    (m.twist.linear.x, m.twist.linear.y, m.twist.linear.z) = (lx, ly, lz);
                    (m.twist.angular.x, m.twist.angular.y, m.twist.angular.z) = (ax, ay, az);
                    let _ = self.io.twist_cmd.publish(m);
                }
                Command::SendGripper(v) => {
                    if let Some(run) = &mut self.run {
                        run.held.on_gripper(v);
                    }
                    let _ = self.io.gripper_cmd.publish(std_msgs::Float64MultiArray {
                        data: vec![v],
                        ..Default::default()
                    });
                }
                Command::RequestPlan {
                    request_id,
                    task,
                    literals: _,
                } => self.request_plan(request_id, task),
                Command::Enqueue { id, .. } => {
                    let Some(run) = &mut self.run else { continue };
                    let req = srv::EnqueueRobotRequest {
                        robot: self.robot.clone(),
                        action: id.name,
                        action_args: id.args,
                        episode_id: run.id.clone(),
                    };
                    run.waiting_since_s = Some(now);
                    run.enqueue_answered_s = None;
                    run.granted_at_s = None;
                    match self.io.enqueue.send_request(req) {
                        Ok(r) => run.enqueue_request = Some(r),
                        Err(e) => log::warn!("fleet enqueue: {e:?}"),
                    }
                }
                Command::Release { demo_completed } => {
                    if let Some(run) = &mut self.run {
                        run.demos += u32::from(demo_completed);
                        run.enqueue_request = None;
                        run.enqueue_answered_s = None;
                        run.waiting_since_s = None;
                        run.granted_at_s = None;
                    }
                    let req = srv::ReleaseRobotRequest {
                        robot: self.robot.clone(),
                        demo_completed,
                    };
                    if let Err(e) = self.io.release.send_request(req) {
                        log::warn!("fleet release: {e:?}");
                    }
                }
                Command::StartPolicy { action, .. } => {
                    log::info!("policy segment for {action}: forwarding policy/*")
                }
                Command::StopPolicy => log::info!("policy segment over"),
                Command::SegmentStart {
                    index, kind, id, ..
                } => {
                    let step = self.step_now();
                    if let Some(run) = &mut self.run {
                        if kind != SegmentKind::Tamp {
                            run.segment_start_step = Some(step);
                        }
                    }
                    self.publish_segment(index, kind, msg::Segment::START, id, false);
                }
                Command::SegmentEnd {
                    index,
                    kind,
                    id,
                    completed,
                    ..
                } => {
                    let step = self.step_now();
                    if let Some(run) = &mut self.run {
                        if let Some(s0) = run.segment_start_step.take() {
                            run.human_steps += step.saturating_sub(s0);
                        }
                    }
                    self.publish_segment(index, kind, msg::Segment::END, id, completed);
                }
                Command::ActionCompleted { plan_index, .. } => {
                    let Some(run) = &mut self.run else { continue };
                    if let Some(a) = run.plan_msgs.get(plan_index) {
                        let before = run.held.object.as_ref().map(|h| h.0.clone());
                        run.held
                            .on_completed(a, self.sensed.ee.as_ref(), &self.sensed.objects);
                        match &run.held.object {
                            Some((o, g)) if before.as_ref() != Some(o) => log::info!(
                                "{} done: holding {o}, grasp at {:.3?} m in the TCP frame",
                                a.name,
                                g.translation.vector.as_slice()
                            ),
                            None if before.is_some() => {
                                log::info!("{} done: the hand is empty", a.name)
                            }
                            _ => {}
                        }
                    }
                }
                Command::Finished(report) => self.finish(report, phase_before),
            }
        }
    }

    fn publish_segment(
        &self,
        index: u32,
        kind: SegmentKind,
        event: u8,
        id: teleop_gate::ActionId,
        success: bool,
    ) {
        let Some(run) = &self.run else { return };
        let m = msg::Segment {
            header: self.header(""),
            episode_id: run.id.clone(),
            segment_index: index,
            kind: match kind {
                SegmentKind::Tamp => msg::Segment::TAMP,
                SegmentKind::Human => msg::Segment::HUMAN,
                SegmentKind::Policy => msg::Segment::POLICY,
            },
            event,
            action: id.name,
            action_args: id.args,
            success,
        };
        if let Err(e) = self.io.segment.publish(m) {
            log::warn!("segment: {e:?}");
        }
    }

    /// Whether the objects observed are of this episode's scene (always, for ground truth).
    fn objects_current(&self) -> bool {
        let Some(run) = &self.run else { return false };
        !self.estimated
            || run
                .first_state_stamp_s
                .zip(self.sensed.objects_stamp_s)
                .is_some_and(|(first, objects)| objects >= first)
    }

    /// Sends a deferred plan request once an estimate of this episode's scene is in.
    fn send_deferred_plan(&mut self) {
        if !self.objects_current() {
            return;
        }
        if let Some((request_id, task)) = self.run.as_mut().and_then(|r| r.deferred_plan.take()) {
            self.request_plan(request_id, task);
        }
    }

    fn request_plan(&mut self, request_id: u64, task: String) {
        if !self.objects_current() {
            // The library's plan_timeout_s bounds the wait (no estimate: TAMP_FAILURE).
            log::info!("plan {request_id}: waiting for objects/estimated of this episode's scene");
            if let Some(run) = &mut self.run {
                run.deferred_plan = Some((request_id, task));
            }
            return;
        }
        let Some(run) = &mut self.run else { return };
        let (held_object, grasp) = run.held.to_request();
        let attached = self
            .sensed
            .task
            .as_ref()
            .map(|t| {
                t.holding
                    .iter()
                    .filter(|l| l.predicate == "Attached" && !l.negated)
                    .cloned()
                    .collect()
            })
            .unwrap_or_default();
        let req = srv::PlanTampRequest {
            task,
            robot: self.sensed.joint_state.clone().unwrap_or_default(),
            objects: self.sensed.objects.clone(),
            held_object,
            grasp,
            attached,
            time_budget_s: self.plan_time_budget_s,
            seed: run
                .goal
                .seed
                .wrapping_add(u32::try_from(request_id).unwrap_or(0).wrapping_sub(1)),
        };
        log::info!(
            "plan {request_id}: requesting ({} objects, held `{}`)",
            req.objects.len(),
            req.held_object
        );
        match self.io.plan.send_request(req) {
            // Unanswered (planner gone): the library's plan_timeout_s ends it TAMP_FAILURE.
            Ok(r) => run.plan_request = Some((r, request_id)),
            Err(e) => log::warn!("plan_tamp: {e:?}"),
        }
    }

    fn finish(&mut self, report: EpisodeReport, phase: Phase) {
        let Some(run) = self.run.take() else { return };
        let outcome = conv::outcome_code(report.outcome, phase);
        let started = matches!(run.stage, Stage::Active { .. });
        if started {
            let event = msg::EpisodeEvent {
                header: self.header(""),
                event: msg::EpisodeEvent::END,
                episode_id: run.id.clone(),
                robot: self.robot.clone(),
                task: run.goal.task.clone(),
                seed: run.goal.seed,
                mode: run.goal.mode,
                operator: self.operator.clone(),
                outcome,
                message: report.message.clone(),
            };
            if let Err(e) = self.io.episode.publish(event) {
                log::warn!("episode END: {e:?}");
            }
        }
        // Only an episode that started (published START) has a bag (issue 15: the harness
        // checks every bag a result names).
        let bag_path = if run.goal.record && started {
            conv::bag_path(&self.bag_root, &run.goal.task, &self.robot, run.sequence)
        } else {
            String::new()
        };
        let result = conv::result_msg(
            &report,
            outcome,
            &run.id,
            self.step_now(),
            run.human_steps,
            bag_path,
        );
        log::info!(
            "episode {}: outcome {outcome} ({:?}): {}; {} TAMP / {} human segments, {} hand-offs",
            run.id,
            report.outcome,
            report.message,
            result.tamp_segments,
            result.human_segments,
            result.handoffs
        );
        let status = match outcome {
            RunEpisodeResult::SUCCESS => GoalStatusEnum::Succeeded,
            RunEpisodeResult::CANCELLED => GoalStatusEnum::Canceled,
            _ => GoalStatusEnum::Aborted,
        };
        self.episodes_completed += 1;
        self.demos_completed += run.demos;
        self.end_goal(run.goal_id, status, result);
    }

    // ---- timers ---------------------------------------------------------------------------

    fn on_timers(&mut self, now: f64) {
        if let Some(run) = &self.run {
            match run.stage {
                Stage::Resetting { since, .. }
                    if since.elapsed().as_secs_f64() > self.reset_timeout_s =>
                {
                    let goal_id = run.goal_id;
                    self.run = None;
                    let result = RunEpisodeResult {
                        outcome: RunEpisodeResult::ROBOT_LOST,
                        message: format!(
                            "reset not answered within {} s (is sim_robot running in this namespace?)",
                            self.reset_timeout_s
                        ),
                        ..RunEpisodeResult::default()
                    };
                    log::warn!("{}", result.message);
                    self.end_goal(goal_id, GoalStatusEnum::Aborted, result);
                }
                Stage::Active { since_s, .. } => {
                    let silent_since = self.sensed.joints_at_s.map_or(since_s, |t| t.max(since_s));
                    if now - silent_since > self.robot_lost_timeout_s
                        && self.sensed.joints_at_s.is_some()
                    {
                        self.feed(Event::RobotLost { time_s: now });
                    }
                }
                Stage::Resetting { sent, .. } if sent.elapsed().as_secs_f64() > RESET_RESEND_S => {
                    let req = self.reset_request(&run.goal);
                    match self.io.reset.send_request(req) {
                        Ok(r) => {
                            if let Some(Running {
                                stage: Stage::Resetting { requests, sent, .. },
                                ..
                            }) = &mut self.run
                            {
                                requests.push(r);
                                *sent = Instant::now();
                            }
                        }
                        Err(e) => log::warn!("resending reset: {e:?}"),
                    }
                }
                Stage::Resetting { .. } => {}
            }
        }
        if now >= self.next_tick_s {
            self.next_tick_s = next_due(self.next_tick_s, self.tick_period_s, now);
            self.feed(Event::Tick { time_s: now });
        }
        self.send_feedback(now);
        if now >= self.next_heartbeat_s {
            self.next_heartbeat_s = next_due(self.next_heartbeat_s, self.heartbeat_period_s, now);
            self.heartbeat(now);
        }
    }

    fn send_feedback(&mut self, now: f64) {
        let Some(run) = &mut self.run else { return };
        let phase = run.episode.phase();
        let due = now - run.last_feedback_s >= self.feedback_period_s || phase != run.last_phase;
        run.last_phase = phase;
        if !due || !matches!(run.stage, Stage::Active { .. }) {
            return;
        }
        let Some(code) = conv::feedback_phase(phase) else {
            return;
        };
        run.last_feedback_s = now;
        let fb = run.episode.feedback();
        let open = fb.segment_elapsed_s.unwrap_or(0.0);
        let (tamp_open, human_open) = match phase {
            Phase::Tamp => (open, 0.0),
            Phase::Human | Phase::Policy => (0.0, open),
            _ => (0.0, 0.0),
        };
        let feedback = RunEpisodeFeedback {
            phase: code,
            current_action: fb.action_id.map(|a| a.name).unwrap_or_default(),
            segment_index: fb.segment_index.unwrap_or(0),
            elapsed_s: fb.elapsed_s,
            tamp_s: fb.stats.tamp_time_s + tamp_open,
            human_s: fb.stats.human_time_s + fb.stats.policy_time_s + human_open,
            waiting_s: fb.stats.waiting_time_s + run.waiting_since_s.map_or(0.0, |t| now - t),
        };
        if let Err(e) = self.io.action.send_feedback(run.goal_id, feedback) {
            log::warn!("run_episode feedback: {e:?}");
        }
    }

    fn heartbeat(&self, now: f64) {
        let (phase, needed, waiting_s, demos) = match &self.run {
            Some(run) => {
                let p = run.episode.phase();
                let id = run.episode.feedback().action_id;
                (
                    conv::status_phase(Some(p)),
                    conv::needed_action(p, id.as_ref()),
                    run.waiting_since_s.map_or(0.0, |t| now - t),
                    run.demos,
                )
            }
            None => (conv::status_phase(None), String::new(), 0.0, 0),
        };
        let phase = if self.robot_lost(now) {
            msg::RobotStatus::LOST
        } else {
            phase
        };
        let status = msg::RobotStatus {
            robot: self.robot.clone(),
            phase,
            needed_action: needed,
            waiting_s,
            demos_completed: self.demos_completed + demos,
            episodes_completed: self.episodes_completed,
        };
        let _ = self.io.heartbeat.publish(status);
    }

    fn spin_once(&mut self) {
        let now = self.now_s();
        let (joints_at_s, stalled) = silence_after_stall(
            self.sensed.joints_at_s,
            self.last_spin_s,
            now,
            self.robot_lost_timeout_s,
        );
        if stalled {
            log::warn!(
                "this loop did not run for {:.3} s (the host stalled?): joint_states silence \
                 during it is not counted against the robot",
                now - self.last_spin_s
            );
        }
        self.sensed.joints_at_s = joints_at_s;
        self.last_spin_s = now;
        self.poll_action();
        self.poll_services(now);
        self.poll_sensors(now);
        self.send_deferred_plan();
        self.poll_commands(now);
        self.poll_fleet(now);
        self.on_timers(now);
    }

    /// On shutdown: stop the robot and give the operator back (as a cancel would).
    fn shutdown(&mut self) {
        if self.run.is_some() {
            let now = self.now_s();
            log::info!("shutting down: cancelling the running episode");
            self.feed(Event::Cancel { time_s: now });
            if self.run.is_some() {
                self.finish(cancelled_report("the gate shut down"), Phase::Planning);
            }
        }
    }
}

fn run() -> Result<ExitCode> {
    let Some(config) = hitl_ros::node::start(&spec())? else {
        return Ok(ExitCode::SUCCESS);
    };
    let p = config.params().clone();
    let episode_config = episode_config(&p)?;
    // Refuse a bad configuration at start-up, not at the first goal.
    teleop_gate::SafetyFilter::new(episode_config.safety).context("safety parameters")?;
    let robot = robot_name(&config)?;
    let observation_source = p.str("observation_source")?.to_string();

    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("installing the SIGINT/SIGTERM handler")?;

    let mut node = create_node(&config, Isolation::FromEnv)?;
    let io = open(&mut node, &observation_source)?;
    let mut gate = Gate {
        io,
        robot,
        operator: p.str("operator")?.to_string(),
        config: episode_config,
        noise_level: u8::try_from(p.i64("noise_level")?)?,
        plan_time_budget_s: p.f64("plan_time_budget_s")?,
        observable: p.str_array("observable_predicates")?.to_vec(),
        robot_lost_timeout_s: p.f64("robot_lost_timeout_s")?,
        estimated: observation_source == "estimated",
        reset_timeout_s: p.f64("reset_timeout_s")?,
        bag_root: p.str("bag_root")?.to_string(),
        base_frame: p.str("base_frame_id")?.to_string(),
        tick_period_s: 1.0 / p.f64("control_rate_hz")?,
        heartbeat_period_s: 1.0 / p.f64("heartbeat_rate_hz")?,
        feedback_period_s: 1.0 / p.f64("feedback_rate_hz")?,
        sensed: Sensed::default(),
        run: None,
        goals: VecDeque::new(),
        result_waiters: Vec::new(),
        next_sequence: 0,
        episodes_completed: 0,
        demos_completed: 0,
        next_tick_s: f64::NEG_INFINITY,
        next_heartbeat_s: f64::NEG_INFINITY,
        last_spin_s: f64::NEG_INFINITY,
        max_input_age_s: p.f64("max_input_age_s")?,
        aged_twists: 0,
        aged_logged_s: f64::NEG_INFINITY,
        node,
    };
    log::info!(
        "{} up: robot {}, objects/{observation_source}, use_sim_time {}",
        config.fully_qualified_name(),
        gate.robot,
        p.bool("use_sim_time")?
    );
    let mut wakeups = Wakeups::new(&mut gate.io)?;
    while !stop.load(Ordering::SeqCst) {
        gate.spin_once();
        wakeups.wait(POLL_PERIOD);
    }
    gate.shutdown();
    // Let the last commands, the release and the result leave before the participant closes.
    let flush_until = Instant::now() + Duration::from_millis(200);
    while Instant::now() < flush_until {
        gate.poll_action();
        std::thread::sleep(POLL_PERIOD);
    }
    log::info!("{} stopping", config.fully_qualified_name());
    Ok(ExitCode::SUCCESS)
}

/// What the loop waits on (issue 15): the command readers, registered with one `mio` poll.
/// A twist is forwarded as soon as it arrives, and between commands the loop wakes once per
/// [`POLL_PERIOD`] instead of polling every 0.2 ms while streaming (5000 wake-ups a second per
/// robot). Edge-triggered: `spin_once` drains every reader, and the timeout bounds any
/// readiness a reader reported before it was drained.
struct Wakeups {
    poll: mio::Poll,
    events: mio::Events,
}

impl Wakeups {
    fn new(io: &mut Io) -> Result<Self> {
        use mio::{Interest, Token};
        let poll = mio::Poll::new().context("creating the loop's poll")?;
        let registry = poll.registry();
        let readers: [&mut dyn mio::event::Source; 5] = [
            &mut io.teleop_twist,
            &mut io.policy_twist,
            &mut io.teleop_gripper,
            &mut io.policy_gripper,
            &mut io.teleop_done,
        ];
        for (i, reader) in readers.into_iter().enumerate() {
            registry
                .register(reader, Token(i), Interest::READABLE)
                .context("registering a command reader with the loop's poll")?;
        }
        Ok(Self {
            poll,
            events: mio::Events::with_capacity(16),
        })
    }

    /// Until a command reader has data, at most `timeout` (a signal ends it early: the loop
    /// then checks its stop flag).
    fn wait(&mut self, timeout: Duration) {
        if let Err(e) = self.poll.poll(&mut self.events, Some(timeout)) {
            if e.kind() != std::io::ErrorKind::Interrupted {
                log::warn!("the loop's poll failed ({e}); sleeping instead");
                std::thread::sleep(timeout);
            }
        }
    }
}

/// The node's entry point (called by `main.rs`).
pub fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("teleop_gate: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// The lost-robot rule's clock after a gap in the gate's own loop (issue 15). When the loop
/// did not run for more than half of `timeout_s` (since `last_spin_s`), the host stalled: the
/// gate was not scheduled either, and a simulator starved with it published nothing; that
/// silence is the host's, not the robot's. The last `joint_states` time is moved forward by the
/// gap (never past `now`), so the robot gets the whole timeout once the host runs again; a dead
/// robot still goes LOST `timeout_s` after the stall. Returns the new time and whether it moved.
fn silence_after_stall(
    joints_at_s: Option<f64>,
    last_spin_s: f64,
    now: f64,
    timeout_s: f64,
) -> (Option<f64>, bool) {
    let gap = now - last_spin_s;
    match joints_at_s {
        Some(t) if last_spin_s.is_finite() && gap > 0.5 * timeout_s => {
            (Some((t + gap).min(now)), true)
        }
        other => (other, false),
    }
}

#[cfg(test)]
mod tests {
    /// Issue 15: a stalled host (every process starved for 1 s, so no joint_states) is not a
    /// lost robot; a robot that stays silent after the stall still is.
    #[test]
    fn a_stalled_host_is_not_a_lost_robot() {
        let timeout = 0.5;
        // joint_states at 10.0 s, the loop ran at 10.01 s, then nothing until 11.01 s.
        let (t, stalled) = silence_after_stall(Some(10.0), 10.01, 11.01, timeout);
        assert!(stalled);
        let t = t.unwrap();
        assert!(11.01 - t <= timeout, "not lost right after the stall: {t}");
        // Still silent `timeout` after the stall (the loop running normally): lost.
        let (t2, stalled) = silence_after_stall(Some(t), 11.51, 11.52, timeout);
        assert!(!stalled);
        assert!(11.52 - t2.unwrap() > timeout);
        // A normal loop changes nothing.
        assert_eq!(
            silence_after_stall(Some(10.0), 10.3, 10.31, timeout),
            (Some(10.0), false)
        );
        assert_eq!(
            silence_after_stall(None, 10.0, 12.0, timeout),
            (None, false)
        );
    }

    use super::*;
    use hitl_ros::config::{self, Startup};

    fn parsed(args: &[&str]) -> NodeConfig {
        match config::init_from(&spec(), args.iter().copied(), None, |_| unreachable!()).unwrap() {
            Startup::Run(c) => c,
            Startup::Help(_) => panic!("no --help"),
        }
    }

    #[test]
    fn periodic_jobs_keep_their_period_and_never_run_every_poll() {
        assert_eq!(next_due(1.0, 0.2, 1.05), 1.2);
        // Behind (or the first run, or a clock standing at 0): one period from now.
        assert_eq!(next_due(f64::NEG_INFINITY, 0.2, 0.0), 0.2);
        assert_eq!(next_due(0.0, 0.2, 5.0), 5.2);
    }

    #[test]
    fn help_lists_every_parameter_with_units() {
        let Startup::Help(text) =
            config::init_from(&spec(), ["--help"], None, |_| unreachable!()).unwrap()
        else {
            panic!("--help gives help")
        };
        for name in [
            "control_rate_hz",
            "plan_time_budget_s",
            "observation_source",
            "noise_level",
            "workspace_min_m",
            "max_linear_speed_m_per_s",
            "stale_timeout_s",
            "robot_lost_timeout_s",
            "robot_name",
            "operator",
            "bag_root",
        ] {
            assert!(text.contains(name), "{name} missing from:\n{text}");
        }
        assert!(text.contains("m/s") && text.contains("Hz"));
    }

    #[test]
    fn parameters_reach_the_episode_configuration_and_the_robot_name() {
        let c = parsed(&[
            "--ros-args",
            "-r",
            "__ns:=/robot_3",
            "-p",
            "stale_timeout_s:=0.2",
            "-p",
            "workspace_max_m:=[1.0, 0.5, 0.8]",
            "-p",
            "robot_lost_timeout_s:=0.7",
        ]);
        let e = episode_config(c.params()).unwrap();
        assert_eq!(e.safety.stale_after_s, 0.2);
        assert_eq!(e.safety.workspace.max_m, [1.0, 0.5, 0.8]);
        assert_eq!(e.robot_timeout_s, 0.7);
        assert_eq!(robot_name(&c).unwrap(), "robot_3");
        let named = parsed(&["--ros-args", "-p", "robot_name:=arm_a"]);
        assert_eq!(robot_name(&named).unwrap(), "arm_a");
        // In the root namespace without a name there is no robot name.
        assert!(robot_name(&parsed(&[])).is_err());
        // Out of range or not one of the choices: refused at start-up.
        for bad in [
            "noise_level:=3",
            "observation_source:=lidar",
            "stale_timeout_s:=-1.0",
            "workspace_min_m:=[0.0, 0.0]",
        ] {
            let r = config::init_from(&spec(), ["--ros-args", "-p", bad], None, |_| unreachable!());
            assert!(r.is_err(), "{bad} accepted");
        }
    }
}
