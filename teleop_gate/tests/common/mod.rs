//! What the gate's DDS test and latency bench share: the binaries, and a [`Peer`] that plays
//! every other node around a gate, in one participant: a fake `/plan_tamp` server (plans built
//! from the request), a fake fleet queue (`/fleet/enqueue`, `/fleet/release`, `/fleet/status`),
//! the operator (`teleop/*` of the robot), the run_episode client, and observers of the robot's
//! state and of what the gate publishes.
//!
//! Callers move their thread into a private network namespace first
//! (`tests::netns::enter_private_namespace`); every wait has a deadline.

// Each user (test, bench) uses a different part.
#![allow(dead_code)]

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use futures::FutureExt;
use hitl_ros::config::{init_from, NodeSpec, Startup};
use hitl_ros::node::{recheck_until, RosNode, DISCOVERY_RECHECK};
use hitl_ros::qos;
use hitl_tamp_msgs::action::{RunEpisode, RunEpisodeFeedback, RunEpisodeGoal, RunEpisodeResult};
use hitl_tamp_msgs::msg::{self, PlanAction};
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::{
    builtin_interfaces::msg::Duration as RosDuration,
    geometry_msgs::msg as geometry_msgs,
    sensor_msgs::msg as sensor_msgs,
    std_msgs::msg as std_msgs,
    trajectory_msgs::msg::{JointTrajectory, JointTrajectoryPoint},
};
use hitl_tamp_msgs::{srv, RosAction, RosMessage, RosService};
use ros2_client::action::{ActionClient, GoalId, GoalStatusEnum};
use ros2_client::{MessageTypeName, Publisher, Server, Subscription};
use tests::process::NodeProcess;

/// The gate binary of this package.
pub fn gate_bin() -> PathBuf {
    std::env::var_os("TELEOP_GATE_BIN").map_or_else(
        || PathBuf::from(env!("CARGO_BIN_EXE_teleop_gate")),
        PathBuf::from,
    )
}

/// The `sim_robot` binary: `$SIM_ROBOT_BIN`, else `target/<profile>/sim_robot` beside this test
/// (built by `cargo nextest run --workspace` or `cargo build -p sim_robot`).
pub fn sim_bin() -> PathBuf {
    workspace_bin("sim_robot", "SIM_ROBOT_BIN")
}

/// The `tamp_planner` binary: `$TAMP_PLANNER_BIN`, else beside this test.
pub fn planner_bin() -> PathBuf {
    workspace_bin("tamp_planner", "TAMP_PLANNER_BIN")
}

/// The `fleet_queue` binary: `$FLEET_QUEUE_BIN`, else beside this test.
pub fn queue_bin() -> PathBuf {
    workspace_bin("fleet_queue", "FLEET_QUEUE_BIN")
}

/// Another package's binary `name`: `$env`, else `target/<profile>/<name>` beside this test.
fn workspace_bin(name: &str, env: &str) -> PathBuf {
    if let Some(p) = std::env::var_os(env) {
        return PathBuf::from(p);
    }
    let exe = std::env::current_exe().expect("the test executable's path");
    let dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("target/<profile>");
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} not found: build it first (`cargo build -p {name}`, or run the tests with \
         `cargo nextest run --workspace`), or set {env}",
        path.display()
    );
    path
}

/// How the fake planner answers a request.
#[derive(Debug, Clone)]
pub enum PlanReply {
    /// A move of joint 1 by `delta_rad` from the requested state over `duration_s`, then the
    /// human `attach(square_nut, square_peg)` with effect `Attached(square_nut, square_peg)`.
    MoveThenAttach {
        /// Joint 1 change, rad.
        delta_rad: f64,
        /// Trajectory duration, s.
        duration_s: f64,
    },
    /// NO_PLAN with this message.
    NoPlan(String),
}

/// The plan of [`PlanReply::MoveThenAttach`] from the arm positions `q0`.
pub fn move_then_attach(q0: &[f64], delta_rad: f64, duration_s: f64) -> Vec<PlanAction> {
    let mut q1 = q0.to_vec();
    q1[0] += delta_rad;
    let point = |q: &[f64], t_s: f64| JointTrajectoryPoint {
        positions: q.to_vec(),
        time_from_start: RosDuration {
            sec: t_s.floor() as i32,
            nanosec: ((t_s - t_s.floor()) * 1e9).round() as u32,
        },
        ..Default::default()
    };
    let arm: Vec<String> = hitl_core_arm_joints();
    let literal = msg::Literal {
        predicate: "Attached".into(),
        args: vec!["square_nut".into(), "square_peg".into()],
        negated: false,
    };
    vec![
        PlanAction {
            name: "move".into(),
            args: vec!["q0".into(), "t1".into(), "q1".into()],
            trajectory: JointTrajectory {
                joint_names: arm,
                points: vec![point(q0, 0.0), point(&q1, duration_s)],
                ..Default::default()
            },
            ..Default::default()
        },
        PlanAction {
            name: "attach".into(),
            args: vec!["square_nut".into(), "square_peg".into()],
            is_human: true,
            effects: vec![literal],
            replan_after: true,
            ..Default::default()
        },
    ]
}

fn hitl_core_arm_joints() -> Vec<String> {
    (1..=7).map(|i| format!("panda_joint{i}")).collect()
}

/// The fake fleet queue's services and status topic.
struct FakeQueue {
    enqueue_server: Server<srv::EnqueueRobotRequest, srv::EnqueueRobotResponse>,
    release_server: Server<srv::ReleaseRobotRequest, srv::ReleaseRobotResponse>,
    status_pub: Publisher<msg::FleetStatus>,
}

type Goals = ActionClient<RunEpisodeGoal, RunEpisodeResult, RunEpisodeFeedback>;

/// Everything around one gate, in one participant in the root namespace.
pub struct Peer {
    /// The peer's node.
    pub node: RosNode,
    /// The robot (its namespace without the slash).
    pub robot: String,
    plan_server: Option<Server<srv::PlanTampRequest, srv::PlanTampResponse>>,
    queue: Option<FakeQueue>,
    status_sub: Subscription<msg::FleetStatus>,
    op_twist_pub: Publisher<geometry_msgs::TwistStamped>,
    op_done_pub: Publisher<std_msgs::Empty>,
    twist_pub: Publisher<geometry_msgs::TwistStamped>,
    done_pub: Publisher<std_msgs::Empty>,
    joint_states: Subscription<sensor_msgs::JointState>,
    ee_pose: Subscription<geometry_msgs::PoseStamped>,
    osc: Subscription<geometry_msgs::TwistStamped>,
    segments: Subscription<msg::Segment>,
    episodes: Subscription<msg::EpisodeEvent>,
    heartbeats: Subscription<msg::RobotStatus>,
    /// The run_episode client.
    pub goals: Goals,
    /// How the planner answers the next requests (front first); the last one repeats.
    pub plan_replies: VecDeque<PlanReply>,
    /// Plan requests seen.
    pub plan_requests: Vec<srv::PlanTampRequest>,
    /// Enqueue requests seen, with their arrival.
    pub enqueues: Vec<(Instant, srv::EnqueueRobotRequest)>,
    /// Release requests seen, with their arrival.
    pub releases: Vec<(Instant, srv::ReleaseRobotRequest)>,
    /// Answer enqueues with queue_position 0 (granted at once) and make the robot active.
    pub grant_on_enqueue: bool,
    /// The robot the fake queue names active on /fleet/status.
    pub active: String,
    /// Latest arm joint positions (7), rad.
    pub arm_rad: Vec<f64>,
    /// Latest TCP position, m.
    pub ee_m: [f64; 3],
    /// Twists the gate sent to the OSC, with their arrival.
    pub osc_cmds: Vec<(Instant, geometry_msgs::TwistStamped)>,
    /// Segment events, with their arrival.
    pub segment_log: Vec<(Instant, msg::Segment)>,
    /// Episode events.
    pub episode_log: Vec<msg::EpisodeEvent>,
    /// Latest heartbeat of the robot.
    pub heartbeat: Option<msg::RobotStatus>,
    next_status: Instant,
    /// Sleep between two pumps in the waits (1 ms; the bench polls faster to measure finer).
    pub poll: Duration,
}

/// The longest a single wait may take.
pub const STEP: Duration = Duration::from_secs(15);

fn ty(package: &str, name: &str) -> MessageTypeName {
    MessageTypeName::new(package, name)
}

impl Peer {
    /// Creates the peer for robot `robot` (namespace `/<robot>`), isolated, with the fake
    /// planner.
    pub fn new(robot: &str) -> Self {
        Self::create(robot, true, true)
    }

    /// The same without a `/plan_tamp` server (a real planner serves it).
    pub fn without_planner(robot: &str) -> Self {
        Self::create(robot, false, true)
    }

    /// The same without the fake fleet queue (the `fleet_queue` node serves it; `active`
    /// follows its `/fleet/status`, and [`Peer::operator_via_queue`] publishes `/operator/*`).
    pub fn without_queue(robot: &str) -> Self {
        Self::create(robot, true, false)
    }

    fn create(robot: &str, fake_planner: bool, fake_queue: bool) -> Self {
        let spec = NodeSpec::new("gate_test_peer", "test peer");
        let Startup::Run(config) =
            init_from(&spec, ["--ros-args"], None, |_| unreachable!()).expect("peer args")
        else {
            unreachable!("no --help")
        };
        let mut node =
            hitl_ros::testing::create_isolated_node(&config).expect("an isolated peer node");
        let r = |name: &str| format!("/{robot}/{name}");
        let (sensor, command, service) = (qos::sensor(), qos::command(), qos::service());
        let plan_server = fake_planner.then(|| {
            node.create_server("/plan_tamp", &srv::PlanTamp::service_type_name(), &service)
                .unwrap()
        });
        let queue = fake_queue.then(|| FakeQueue {
            enqueue_server: node
                .create_server(
                    "/fleet/enqueue",
                    &srv::EnqueueRobot::service_type_name(),
                    &service,
                )
                .unwrap(),
            release_server: node
                .create_server(
                    "/fleet/release",
                    &srv::ReleaseRobot::service_type_name(),
                    &service,
                )
                .unwrap(),
            status_pub: node
                .create_publisher(
                    "/fleet/status",
                    msg::FleetStatus::message_type_name(),
                    &qos::latched(),
                )
                .unwrap(),
        });
        let status_sub = node
            .create_subscription(
                "/fleet/status",
                msg::FleetStatus::message_type_name(),
                &qos::latched(),
            )
            .unwrap();
        let op_twist_pub = node
            .create_publisher(
                "/operator/delta_twist_cmds",
                ty("geometry_msgs", "TwistStamped"),
                &command,
            )
            .unwrap();
        let op_done_pub = node
            .create_publisher("/operator/segment_done", ty("std_msgs", "Empty"), &command)
            .unwrap();
        let twist_pub = node
            .create_publisher(
                &r("teleop/delta_twist_cmds"),
                ty("geometry_msgs", "TwistStamped"),
                &command,
            )
            .unwrap();
        let done_pub = node
            .create_publisher(&r("teleop/segment_done"), ty("std_msgs", "Empty"), &command)
            .unwrap();
        let joint_states = node
            .create_subscription(&r("joint_states"), ty("sensor_msgs", "JointState"), &sensor)
            .unwrap();
        let ee_pose = node
            .create_subscription(&r("ee_pose"), ty("geometry_msgs", "PoseStamped"), &sensor)
            .unwrap();
        let osc = node
            .create_subscription(
                &r("osc_controller/delta_twist_cmds"),
                ty("geometry_msgs", "TwistStamped"),
                &command,
            )
            .unwrap();
        let segments = node
            .create_subscription(
                &r("segment"),
                msg::Segment::message_type_name(),
                &qos::event(),
            )
            .unwrap();
        let episodes = node
            .create_subscription(
                &r("episode"),
                msg::EpisodeEvent::message_type_name(),
                &qos::event(),
            )
            .unwrap();
        let heartbeats = node
            .create_subscription(
                "/fleet/heartbeat",
                msg::RobotStatus::message_type_name(),
                &sensor,
            )
            .unwrap();
        let goals = node
            .create_action_client(
                &r("run_episode"),
                &RunEpisode::action_type_name(),
                qos::action_client(),
            )
            .unwrap();
        Self {
            node,
            robot: robot.to_string(),
            plan_server,
            queue,
            status_sub,
            op_twist_pub,
            op_done_pub,
            twist_pub,
            done_pub,
            joint_states,
            ee_pose,
            osc,
            segments,
            episodes,
            heartbeats,
            goals,
            plan_replies: VecDeque::new(),
            plan_requests: Vec::new(),
            enqueues: Vec::new(),
            releases: Vec::new(),
            grant_on_enqueue: false,
            active: String::new(),
            arm_rad: Vec::new(),
            ee_m: [0.0; 3],
            osc_cmds: Vec::new(),
            segment_log: Vec::new(),
            episode_log: Vec::new(),
            heartbeat: None,
            next_status: Instant::now(),
            poll: Duration::from_millis(1),
        }
    }

    fn status(&self) -> msg::FleetStatus {
        msg::FleetStatus {
            active_robot: self.active.clone(),
            ..Default::default()
        }
    }

    /// Names `robot` active (the grant) or nobody (""), published at once.
    pub fn set_active(&mut self, robot: &str) {
        self.active = robot.to_string();
        if let Some(q) = &self.queue {
            let _ = q.status_pub.publish(self.status());
        }
        self.next_status = Instant::now() + Duration::from_millis(200);
    }

    /// Serves the fake services, drains the observed topics, publishes /fleet/status at 5 Hz.
    pub fn pump(&mut self) {
        while let Some(Ok(Some((id, req)))) = self.plan_server.as_ref().map(|s| s.receive_request())
        {
            let reply = if self.plan_replies.len() > 1 {
                self.plan_replies.pop_front()
            } else {
                self.plan_replies.front().cloned()
            };
            let q0 = req.robot.position[..7].to_vec();
            let resp = match reply {
                Some(PlanReply::MoveThenAttach {
                    delta_rad,
                    duration_s,
                }) => srv::PlanTampResponse {
                    status: srv::PlanTampResponse::SOLVED,
                    plan: move_then_attach(&q0, delta_rad, duration_s),
                    ..Default::default()
                },
                Some(PlanReply::NoPlan(m)) => srv::PlanTampResponse {
                    status: srv::PlanTampResponse::NO_PLAN,
                    message: m,
                    ..Default::default()
                },
                None => srv::PlanTampResponse {
                    status: srv::PlanTampResponse::NO_PLAN,
                    message: "no reply scripted".into(),
                    ..Default::default()
                },
            };
            self.plan_requests.push(req);
            if let Some(server) = &self.plan_server {
                let _ = server.send_response(id, resp);
            }
        }
        self.pump_queue();
        while let Ok(Some((m, _))) = self.status_sub.take() {
            if self.queue.is_none() {
                self.active = m.active_robot;
            }
        }
        while let Ok(Some((m, _))) = self.joint_states.take() {
            if m.position.len() >= 7 {
                self.arm_rad = m.position[..7].to_vec();
            }
        }
        while let Ok(Some((m, _))) = self.ee_pose.take() {
            let p = m.pose.position;
            self.ee_m = [p.x, p.y, p.z];
        }
        while let Ok(Some((m, _))) = self.osc.take() {
            self.osc_cmds.push((Instant::now(), m));
        }
        while let Ok(Some((m, _))) = self.segments.take() {
            self.segment_log.push((Instant::now(), m));
        }
        while let Ok(Some((m, _))) = self.episodes.take() {
            self.episode_log.push(m);
        }
        while let Ok(Some((m, _))) = self.heartbeats.take() {
            if m.robot == self.robot {
                self.heartbeat = Some(m);
            }
        }
    }

    /// The fake queue's part of [`Peer::pump`].
    fn pump_queue(&mut self) {
        let Some(q) = &self.queue else { return };
        let mut grant = None;
        let mut release = false;
        while let Ok(Some((id, req))) = q.enqueue_server.receive_request() {
            let now = self.grant_on_enqueue;
            let robot = req.robot.clone();
            self.enqueues.push((Instant::now(), req));
            let _ = q.enqueue_server.send_response(
                id,
                srv::EnqueueRobotResponse {
                    accepted: true,
                    queue_position: if now { 0 } else { 1 },
                    message: "queued".into(),
                },
            );
            if now {
                grant = Some(robot);
            }
        }
        while let Ok(Some((id, req))) = q.release_server.receive_request() {
            release |= req.robot == self.active;
            self.releases.push((Instant::now(), req));
            let _ = q.release_server.send_response(
                id,
                srv::ReleaseRobotResponse {
                    released: true,
                    message: "released".into(),
                },
            );
        }
        if let Some(robot) = grant {
            self.set_active(&robot);
        }
        if release {
            self.set_active("");
        }
        if Instant::now() >= self.next_status {
            if let Some(q) = &self.queue {
                let _ = q.status_pub.publish(self.status());
            }
            self.next_status = Instant::now() + Duration::from_millis(200);
        }
    }

    /// Pumps until `pred` holds; panics with `what` after `timeout`.
    pub fn wait_until(
        &mut self,
        what: &str,
        timeout: Duration,
        mut pred: impl FnMut(&mut Peer) -> bool,
    ) {
        let t0 = Instant::now();
        loop {
            self.pump();
            if pred(self) {
                return;
            }
            assert!(t0.elapsed() < timeout, "no {what} within {timeout:?}");
            std::thread::sleep(self.poll);
        }
    }

    /// Pumps for `d`, calling `each` every `period` (e.g. to stream operator twists).
    pub fn pump_for(&mut self, d: Duration, period: Duration, mut each: impl FnMut(&mut Peer)) {
        let end = Instant::now() + d;
        let mut next = Instant::now();
        while Instant::now() < end {
            if Instant::now() >= next {
                each(self);
                next += period;
            }
            self.pump();
            std::thread::sleep(self.poll);
        }
    }

    /// Publishes one operator twist (linear m/s, angular rad/s) on `teleop/delta_twist_cmds`.
    pub fn operator_twist(&self, linear: [f64; 3], angular: [f64; 3]) {
        let mut m = geometry_msgs::TwistStamped::default();
        (m.twist.linear.x, m.twist.linear.y, m.twist.linear.z) = (linear[0], linear[1], linear[2]);
        (m.twist.angular.x, m.twist.angular.y, m.twist.angular.z) =
            (angular[0], angular[1], angular[2]);
        self.twist_pub.publish(m).expect("twist published");
    }

    /// Publishes one operator twist stamped `age_s` before the system clock (the gate's, without
    /// `use_sim_time`).
    pub fn operator_twist_aged(&self, linear: [f64; 3], age_s: f64) {
        let mut m = geometry_msgs::TwistStamped::default();
        (m.twist.linear.x, m.twist.linear.y, m.twist.linear.z) = (linear[0], linear[1], linear[2]);
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .expect("a clock after 1970")
            .as_secs_f64()
            - age_s;
        m.header.stamp.sec = now.floor() as i32;
        m.header.stamp.nanosec = ((now - now.floor()) * 1e9) as u32;
        self.twist_pub.publish(m).expect("twist published");
    }

    /// Publishes one operator twist on `/operator/delta_twist_cmds` (the queue routes it).
    pub fn operator_via_queue(&self, linear: [f64; 3]) {
        let mut m = geometry_msgs::TwistStamped::default();
        (m.twist.linear.x, m.twist.linear.y, m.twist.linear.z) = (linear[0], linear[1], linear[2]);
        self.op_twist_pub.publish(m).expect("twist published");
    }

    /// The operator says the segment is done, on `/operator/segment_done` (the queue routes it).
    pub fn segment_done_via_queue(&self) {
        self.op_done_pub
            .publish(std_msgs::Empty::default())
            .expect("segment_done published");
    }

    /// The operator says the segment is done.
    pub fn segment_done(&self) {
        self.done_pub
            .publish(std_msgs::Empty::default())
            .expect("segment_done published");
    }

    /// Waits for the run_episode server, then sends `goal`; returns its id once answered.
    pub fn send_goal(&mut self, goal: RunEpisodeGoal) -> GoalId {
        let n = self.node.node();
        let g = &self.goals;
        let found = smol::block_on(async {
            let ready = async {
                futures::join!(
                    recheck_until(|| g.goal_client().wait_for_service(n), DISCOVERY_RECHECK),
                    recheck_until(|| g.result_client().wait_for_service(n), DISCOVERY_RECHECK),
                    recheck_until(|| g.cancel_client().wait_for_service(n), DISCOVERY_RECHECK),
                )
            };
            futures::select! {
                _ = ready.fuse() => true,
                _ = smol::Timer::after(STEP).fuse() => false,
            }
        });
        assert!(found, "run_episode server not found within {STEP:?}");
        let (req, id) = self.goals.send_goal(goal).expect("goal sent");
        let t0 = Instant::now();
        loop {
            self.pump();
            if let Ok(Some(resp)) = self.goals.receive_goal_response(req) {
                assert!(resp.accepted, "the gate answers goals by accepting them");
                return id;
            }
            assert!(t0.elapsed() < STEP, "no goal response within {STEP:?}");
            std::thread::sleep(self.poll);
        }
    }

    /// Requests the result of `id` and pumps until it comes.
    pub fn result(&mut self, id: GoalId, timeout: Duration) -> (GoalStatusEnum, RunEpisodeResult) {
        let req = self.goals.request_result(id).expect("result requested");
        let t0 = Instant::now();
        loop {
            self.pump();
            if let Ok(Some(r)) = self.goals.receive_result(req) {
                return r;
            }
            assert!(t0.elapsed() < timeout, "no result within {timeout:?}");
            std::thread::sleep(self.poll);
        }
    }

    /// Asks the gate to cancel `id`.
    pub fn cancel(&mut self, id: GoalId) {
        self.goals.cancel_goal(id).expect("cancel sent");
    }

    /// The heartbeat phase, if one came.
    pub fn phase(&self) -> Option<u8> {
        self.heartbeat.as_ref().map(|h| h.phase)
    }
}

/// A goal for `task` in `mode`.
pub fn goal(task: &str, mode: u8, time_limit_s: f64) -> RunEpisodeGoal {
    RunEpisodeGoal {
        task: task.into(),
        seed: 3,
        mode,
        time_limit_s,
        record: true,
    }
}

/// Distance between two points, m.
pub fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Node processes that print their stderr when the test panics while they run (so a CI failure
/// shows what the nodes said). Dropping a process kills it.
#[derive(Default)]
pub struct Procs(Vec<(&'static str, NodeProcess)>);

impl Procs {
    /// Adds a started process under `name`.
    pub fn add(&mut self, name: &'static str, p: NodeProcess) {
        self.0.push((name, p));
    }

    /// The process `name`.
    pub fn get(&mut self, name: &str) -> &mut NodeProcess {
        &mut self
            .0
            .iter_mut()
            .find(|(n, _)| *n == name)
            .unwrap_or_else(|| panic!("no process {name}"))
            .1
    }

    /// Takes the process `name` out (to finish or kill it).
    pub fn take(&mut self, name: &str) -> NodeProcess {
        let i = self
            .0
            .iter()
            .position(|(n, _)| *n == name)
            .unwrap_or_else(|| panic!("no process {name}"));
        self.0.remove(i).1
    }

    /// SIGTERM to all, then waits for each to exit cleanly.
    pub fn finish_all(&mut self) {
        for (_, p) in &self.0 {
            p.terminate();
        }
        for (name, p) in std::mem::take(&mut self.0) {
            let f = p.finish(STEP);
            assert!(
                f.status.success(),
                "{name} exited with {:?}:\n{}",
                f.status,
                f.stderr
            );
        }
    }
}

impl Drop for Procs {
    fn drop(&mut self) {
        if std::thread::panicking() {
            for (name, p) in &self.0 {
                eprintln!("---- {name} stderr ----\n{}", p.stderr());
            }
        }
    }
}
