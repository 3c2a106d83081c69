//! `fleet_queue`: one operator's queue as a ROS 2 node (decision 0005), a thin layer over the
//! `fleet_queue` library.
//!
//! - serves `/fleet/enqueue` (hitl_tamp_msgs/srv/EnqueueRobot) and `/fleet/release`
//!   (hitl_tamp_msgs/srv/ReleaseRobot);
//! - subscribes to `/fleet/heartbeat` (hitl_tamp_msgs/RobotStatus): a robot silent for more than
//!   `heartbeat_timeout_s` is dropped, one whose gate reports phase `LOST` at once; the operator
//!   moves on to the next waiting robot;
//! - routes `/operator/delta_twist_cmds`, `/operator/gripper` and `/operator/segment_done` to
//!   `/<active>/teleop/…` unchanged (stamp included), and to no other robot; input with no
//!   active robot is discarded;
//! - publishes `/fleet/status` (hitl_tamp_msgs/FleetStatus, reliable, transient local) at
//!   `status_rate_hz` and at once on every change: the grant is `active_robot`.
//!
//! Times (queue waits, busy and idle time, heartbeat ages) are on the node's monotonic clock;
//! the status stamp is the node's clock (`use_sim_time` aware). Run with `--help` for the
//! parameters; in tests everything runs inside `scripts/netns-run`.

use std::collections::BTreeMap;
use std::pin::pin;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use futures::{select, FutureExt, StreamExt};
use hitl_ros::config::NodeSpec;
use hitl_ros::isolation::Isolation;
use hitl_ros::node::{create_node, RosNode};
use hitl_ros::params::ParamDecl;
use hitl_ros::qos;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::{
    builtin_interfaces::msg::Time, geometry_msgs::msg::TwistStamped, std_msgs::msg as std_msgs,
};
use hitl_tamp_msgs::{msg, srv, RosMessage, RosService};
use ros2_client::{MessageTypeName, Publisher};

use crate::core::Fleet;

fn spec() -> NodeSpec {
    NodeSpec::new(
        "fleet_queue",
        "One operator, many robots: FIFO queue for the operator, routing of /operator/* to the active robot, /fleet/status.",
    )
    .usage("fleet_queue [--ros-args ...]")
    .params([
        ParamDecl::double("heartbeat_timeout_s", 1.0)
            .units("s")
            .range_f64(0.05, 600.0)
            .read_only()
            .describe("a robot with no /fleet/heartbeat (or request) for longer than this is dropped"),
        ParamDecl::double("status_rate_hz", 5.0)
            .units("Hz")
            .range_f64(0.5, 100.0)
            .read_only()
            .describe("/fleet/status rate; it is also published at once on every change"),
    ])
}

/// One robot's `teleop/*` publishers.
struct RobotRoute {
    twist: Publisher<TwistStamped>,
    gripper: Publisher<std_msgs::Float64MultiArray>,
    done: Publisher<std_msgs::Empty>,
}

fn ty(package: &str, name: &str) -> MessageTypeName {
    MessageTypeName::new(package, name)
}

fn open_route(node: &mut RosNode, robot: &str) -> Result<RobotRoute> {
    let command = qos::command();
    Ok(RobotRoute {
        twist: node.create_publisher(
            &format!("/{robot}/teleop/delta_twist_cmds"),
            ty("geometry_msgs", "TwistStamped"),
            &command,
        )?,
        gripper: node.create_publisher(
            &format!("/{robot}/teleop/gripper"),
            ty("std_msgs", "Float64MultiArray"),
            &command,
        )?,
        done: node.create_publisher(
            &format!("/{robot}/teleop/segment_done"),
            ty("std_msgs", "Empty"),
            &command,
        )?,
    })
}

fn stamp(node: &RosNode) -> Time {
    node.stamp_now()
}

fn run() -> Result<ExitCode> {
    let Some(config) = hitl_ros::node::start(&spec())? else {
        return Ok(ExitCode::SUCCESS);
    };
    let p = config.params().clone();
    let heartbeat_timeout_s = p.f64("heartbeat_timeout_s")?;
    let status_period = Duration::from_secs_f64(1.0 / p.f64("status_rate_hz")?);
    // Expiry is checked often enough that a drop comes at most 1/20 of the timeout late.
    let expire_period = Duration::from_secs_f64((heartbeat_timeout_s / 20.0).min(0.05));

    let (stop_tx, stop_rx) = smol::channel::bounded::<()>(1);
    ctrlc::set_handler(move || {
        let _ = stop_tx.try_send(());
    })
    .context("installing the SIGINT/SIGTERM handler")?;

    let mut node = create_node(&config, Isolation::FromEnv)?;
    let command = qos::command();
    let service = qos::service();
    let heartbeat = node.create_subscription::<msg::RobotStatus>(
        "/fleet/heartbeat",
        msg::RobotStatus::message_type_name(),
        &qos::sensor(),
    )?;
    let status_pub = node.create_publisher::<msg::FleetStatus>(
        "/fleet/status",
        msg::FleetStatus::message_type_name(),
        &qos::latched(),
    )?;
    let enqueue = node.create_server::<srv::EnqueueRobotRequest, srv::EnqueueRobotResponse>(
        "/fleet/enqueue",
        &srv::EnqueueRobot::service_type_name(),
        &service,
    )?;
    let release = node.create_server::<srv::ReleaseRobotRequest, srv::ReleaseRobotResponse>(
        "/fleet/release",
        &srv::ReleaseRobot::service_type_name(),
        &service,
    )?;
    let op_twist = node.create_subscription::<TwistStamped>(
        "/operator/delta_twist_cmds",
        ty("geometry_msgs", "TwistStamped"),
        &command,
    )?;
    let op_gripper = node.create_subscription::<std_msgs::Float64MultiArray>(
        "/operator/gripper",
        ty("std_msgs", "Float64MultiArray"),
        &command,
    )?;
    let op_done = node.create_subscription::<std_msgs::Empty>(
        "/operator/segment_done",
        ty("std_msgs", "Empty"),
        &command,
    )?;

    let t0 = Instant::now();
    let now_s = || t0.elapsed().as_secs_f64();
    let mut fleet = Fleet::new(0.0, heartbeat_timeout_s)?;
    let mut routes: BTreeMap<String, RobotRoute> = BTreeMap::new();
    log::info!(
        "{} up: heartbeat timeout {heartbeat_timeout_s} s, status every {:.0} ms",
        config.fully_qualified_name(),
        status_period.as_secs_f64() * 1e3
    );

    smol::block_on(async {
        let mut heartbeats = pin!(heartbeat.async_stream());
        let mut enqueues = pin!(enqueue.receive_request_stream());
        let mut releases = pin!(release.receive_request_stream());
        let mut twists = pin!(op_twist.async_stream());
        let mut grippers = pin!(op_gripper.async_stream());
        let mut dones = pin!(op_done.async_stream());
        let mut status_tick = StreamExt::fuse(smol::Timer::interval(status_period));
        let mut expire_tick = StreamExt::fuse(smol::Timer::interval(expire_period));
        let mut stop = pin!(stop_rx.recv().fuse());
        // Rate-limits the warning about input that has no robot to go to.
        let mut unrouted = 0_u64;
        loop {
            let mut publish_now = false;
            select! {
                _ = stop => break,
                m = heartbeats.next() => if let Some(Ok((m, _))) = m {
                    if let Err(e) = fleet.heartbeat(m, now_s()) {
                        log::warn!("{e}");
                    }
                },
                r = enqueues.next() => if let Some(Ok((id, req))) = r {
                    let resp = fleet.enqueue(&req, now_s());
                    log::info!("enqueue {}: {}", req.robot, resp.message);
                    if enqueue.send_response(id, resp).is_err() {
                        log::warn!("enqueue: could not send the response to {}", req.robot);
                    }
                },
                r = releases.next() => if let Some(Ok((id, req))) = r {
                    let resp = fleet.release(&req, now_s());
                    log::info!("release {}: {}", req.robot, resp.message);
                    if release.send_response(id, resp).is_err() {
                        log::warn!("release: could not send the response to {}", req.robot);
                    }
                },
                m = twists.next() => if let Some(Ok((m, _))) = m {
                    match fleet.active_robot().and_then(|r| routes.get(r)) {
                        Some(route) => { let _ = route.twist.publish(m); }
                        None => unrouted += 1,
                    }
                },
                m = grippers.next() => if let Some(Ok((m, _))) = m {
                    match fleet.active_robot().and_then(|r| routes.get(r)) {
                        Some(route) => { let _ = route.gripper.publish(m); }
                        None => unrouted += 1,
                    }
                },
                m = dones.next() => if let Some(Ok((m, _))) = m {
                    match fleet.active_robot().and_then(|r| routes.get(r)) {
                        Some(route) => {
                            log::info!("segment done → {}", fleet.active_robot().unwrap_or(""));
                            let _ = route.done.publish(m);
                        }
                        None => {
                            log::warn!("/operator/segment_done with no active robot: discarded");
                        }
                    }
                },
                _ = expire_tick.next() => {
                    // Heartbeats that arrived while this process was not scheduled count first:
                    // a starved queue must not drop robots whose heartbeats wait in its reader.
                    while let Ok(Some((m, _))) = heartbeat.take() {
                        if let Err(e) = fleet.heartbeat(m, now_s()) {
                            log::warn!("{e}");
                        }
                    }
                    fleet.expire(now_s());
                }
                _ = status_tick.next() => {
                    publish_now = true;
                    if unrouted > 0 {
                        log::debug!("{unrouted} operator commands with no active robot discarded");
                        unrouted = 0;
                    }
                },
            }
            for robot in fleet.take_new_robots() {
                match open_route(&mut node, &robot) {
                    Ok(route) => {
                        log::info!("{robot}: teleop/* publishers ready");
                        routes.insert(robot, route);
                    }
                    Err(e) => log::error!("{robot}: cannot create its teleop/* publishers: {e:#}"),
                }
            }
            if fleet.take_changed() || publish_now {
                let status = fleet.status_msg(now_s(), stamp(&node));
                if status_pub.publish(status).is_err() {
                    log::warn!("/fleet/status: publish failed");
                }
            }
        }
    });
    log::info!("{} stopping", config.fully_qualified_name());
    Ok(ExitCode::SUCCESS)
}

/// The node's entry point (called by `main.rs`).
pub fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("fleet_queue: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hitl_ros::config::{self, Startup};

    #[test]
    fn help_lists_the_parameters_with_units() {
        let Startup::Help(text) =
            config::init_from(&spec(), ["--help"], None, |_| unreachable!()).unwrap()
        else {
            panic!("--help gives help")
        };
        for name in ["heartbeat_timeout_s", "status_rate_hz", "Hz"] {
            assert!(text.contains(name), "{name} missing from:\n{text}");
        }
        let bad = config::init_from(
            &spec(),
            ["--ros-args", "-p", "heartbeat_timeout_s:=0.0"],
            None,
            |_| unreachable!(),
        );
        assert!(bad.is_err());
    }
}
