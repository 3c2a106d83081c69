//! What the DDS test and the latency bench of the `fleet_queue` node share: a peer node that
//! plays the gates (heartbeats, enqueue, release, the robots' `teleop/*` subscriptions) and the
//! operator (`/operator/*`), with a deadline on every wait.
//!
//! Opens DDS: call only after `tests::netns::enter_private_namespace`.

// Each user (test, bench) uses a different part of these helpers.
#![allow(dead_code)]

use std::path::Path;
use std::time::{Duration, Instant};

use hitl_ros::config::{init_from, NodeSpec, Startup};
use hitl_ros::node::{recheck_until, RosNode, DISCOVERY_RECHECK};
use hitl_ros::qos;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::{
    geometry_msgs::msg::TwistStamped, std_msgs::msg as std_msgs,
};
use hitl_tamp_msgs::{msg, srv, RosMessage, RosService};
use ros2_client::{Client, MessageTypeName, Publisher, Subscription};
use tests::process::NodeProcess;

/// The longest any single wait may take (discovery on loopback takes well under a second).
pub const STEP: Duration = Duration::from_secs(20);

/// Starts the `fleet_queue` node with extra `--ros-args` items.
pub fn spawn_queue(bin: &Path, ros_args: &[&str]) -> NodeProcess {
    let mut args = vec!["--ros-args"];
    args.extend_from_slice(ros_args);
    NodeProcess::spawn("fleet_queue", bin, &args, &[])
}

/// An isolated peer node at `/`.
pub fn peer(name: &str) -> RosNode {
    let spec = NodeSpec::new(name, "test peer");
    let Startup::Run(config) = init_from(&spec, ["--ros-args"], None, |_| unreachable!()).unwrap()
    else {
        unreachable!("no --help")
    };
    hitl_ros::testing::create_isolated_node(&config).expect("an isolated peer node")
}

fn ty(package: &str, name: &str) -> MessageTypeName {
    MessageTypeName::new(package, name)
}

/// A fake robot's view: what the queue routes to it.
pub struct RobotTopics {
    /// `/<robot>/teleop/delta_twist_cmds`.
    pub twist: Subscription<TwistStamped>,
    /// `/<robot>/teleop/gripper`.
    pub gripper: Subscription<std_msgs::Float64MultiArray>,
    /// `/<robot>/teleop/segment_done`.
    pub done: Subscription<std_msgs::Empty>,
}

/// The gate and operator side of the queue's interface.
pub struct Peer {
    /// The node.
    pub node: RosNode,
    /// `/fleet/heartbeat`.
    pub heartbeat: Publisher<msg::RobotStatus>,
    /// `/fleet/status`.
    pub status: Subscription<msg::FleetStatus>,
    /// `/fleet/enqueue`.
    pub enqueue: Client<srv::EnqueueRobotRequest, srv::EnqueueRobotResponse>,
    /// `/fleet/release`.
    pub release: Client<srv::ReleaseRobotRequest, srv::ReleaseRobotResponse>,
    /// `/operator/delta_twist_cmds`.
    pub op_twist: Publisher<TwistStamped>,
    /// `/operator/gripper`.
    pub op_gripper: Publisher<std_msgs::Float64MultiArray>,
    /// `/operator/segment_done`.
    pub op_done: Publisher<std_msgs::Empty>,
}

impl Peer {
    /// Opens every endpoint.
    pub fn new() -> Self {
        let mut node = peer("fleet_queue_peer");
        let command = qos::command();
        let service = qos::service();
        Self {
            heartbeat: node
                .create_publisher(
                    "/fleet/heartbeat",
                    msg::RobotStatus::message_type_name(),
                    &qos::sensor(),
                )
                .unwrap(),
            status: node
                .create_subscription(
                    "/fleet/status",
                    msg::FleetStatus::message_type_name(),
                    &qos::latched(),
                )
                .unwrap(),
            enqueue: node
                .create_client(
                    "/fleet/enqueue",
                    &srv::EnqueueRobot::service_type_name(),
                    &service,
                )
                .unwrap(),
            release: node
                .create_client(
                    "/fleet/release",
                    &srv::ReleaseRobot::service_type_name(),
                    &service,
                )
                .unwrap(),
            op_twist: node
                .create_publisher(
                    "/operator/delta_twist_cmds",
                    ty("geometry_msgs", "TwistStamped"),
                    &command,
                )
                .unwrap(),
            op_gripper: node
                .create_publisher(
                    "/operator/gripper",
                    ty("std_msgs", "Float64MultiArray"),
                    &command,
                )
                .unwrap(),
            op_done: node
                .create_publisher("/operator/segment_done", ty("std_msgs", "Empty"), &command)
                .unwrap(),
            node,
        }
    }

    /// Subscribes to what the queue routes to `robot`.
    pub fn robot(&mut self, robot: &str) -> RobotTopics {
        let command = qos::command();
        RobotTopics {
            twist: self
                .node
                .create_subscription(
                    &format!("/{robot}/teleop/delta_twist_cmds"),
                    ty("geometry_msgs", "TwistStamped"),
                    &command,
                )
                .unwrap(),
            gripper: self
                .node
                .create_subscription(
                    &format!("/{robot}/teleop/gripper"),
                    ty("std_msgs", "Float64MultiArray"),
                    &command,
                )
                .unwrap(),
            done: self
                .node
                .create_subscription(
                    &format!("/{robot}/teleop/segment_done"),
                    ty("std_msgs", "Empty"),
                    &command,
                )
                .unwrap(),
        }
    }

    /// Sends one heartbeat.
    pub fn beat(&self, robot: &str, phase: u8) {
        self.heartbeat
            .publish(msg::RobotStatus {
                robot: robot.to_owned(),
                phase,
                ..Default::default()
            })
            .unwrap();
    }

    /// Waits until both services are matched.
    pub fn wait_for_services(&self) {
        let node = self.node.node();
        let ok = smol::block_on(smol::future::or(
            async {
                recheck_until(|| self.enqueue.wait_for_service(node), DISCOVERY_RECHECK).await;
                recheck_until(|| self.release.wait_for_service(node), DISCOVERY_RECHECK).await;
                true
            },
            async {
                smol::Timer::after(STEP).await;
                false
            },
        ));
        assert!(
            ok,
            "/fleet/enqueue and /fleet/release not matched within {STEP:?}"
        );
    }

    /// Releases `robot`, resending until an answer comes: safe for requests that change nothing
    /// (a robot the queue does not hold), which is how a test proves the service path works
    /// both ways before it sends requests that must be sent once.
    pub fn release_idempotent(&self, robot: &str) -> srv::ReleaseRobotResponse {
        let t0 = Instant::now();
        while t0.elapsed() < STEP {
            let id = self
                .release
                .send_request(srv::ReleaseRobotRequest {
                    robot: robot.to_owned(),
                    demo_completed: false,
                })
                .unwrap();
            let sent = Instant::now();
            while sent.elapsed() < Duration::from_millis(500) {
                if let Ok(Some((rid, resp))) = self.release.receive_response() {
                    if rid == id {
                        return resp;
                    }
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        }
        panic!("no /fleet/release response within {STEP:?}");
    }

    /// One `/fleet/enqueue` call (sent once).
    pub fn call_enqueue(&self, robot: &str, action: &str) -> srv::EnqueueRobotResponse {
        let id = self
            .enqueue
            .send_request(srv::EnqueueRobotRequest {
                robot: robot.to_owned(),
                action: action.to_owned(),
                episode_id: format!("{robot}-test"),
                ..Default::default()
            })
            .unwrap();
        wait_response(&self.enqueue, id, "/fleet/enqueue")
    }

    /// One `/fleet/release` call (sent once).
    pub fn call_release(&self, robot: &str, demo_completed: bool) -> srv::ReleaseRobotResponse {
        let id = self
            .release
            .send_request(srv::ReleaseRobotRequest {
                robot: robot.to_owned(),
                demo_completed,
            })
            .unwrap();
        wait_response(&self.release, id, "/fleet/release")
    }

    /// The first `/fleet/status` satisfying `pred`, waiting up to `timeout`.
    pub fn status_where(
        &self,
        what: &str,
        timeout: Duration,
        mut pred: impl FnMut(&msg::FleetStatus) -> bool,
    ) -> msg::FleetStatus {
        let t0 = Instant::now();
        let mut last = None;
        while t0.elapsed() < timeout {
            while let Ok(Some((m, _))) = self.status.take() {
                if pred(&m) {
                    return m;
                }
                last = Some(m);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        panic!("no /fleet/status with {what} within {timeout:?}; last: {last:#?}");
    }
}

fn wait_response<Req, Resp>(
    client: &Client<Req, Resp>,
    id: ros2_client::service::RmwRequestId,
    what: &str,
) -> Resp
where
    Req: ros2_client::Message + Clone + 'static,
    Resp: ros2_client::Message + 'static,
{
    let t0 = Instant::now();
    while t0.elapsed() < STEP {
        if let Ok(Some((rid, resp))) = client.receive_response() {
            if rid == id {
                return resp;
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    panic!("no {what} response within {STEP:?}");
}

/// A twist whose `linear.x` tags it and whose stamp is `sec`.
pub fn tagged_twist(tag: f64, sec: i32) -> TwistStamped {
    let mut m = TwistStamped::default();
    m.twist.linear.x = tag;
    m.header.stamp.sec = sec;
    m.header.frame_id = "panda_link0".to_owned();
    m
}
