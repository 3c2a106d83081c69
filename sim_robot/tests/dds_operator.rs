//! The `scripted_operator` node over DDS, against the `sim_robot` node: a fake fleet queue
//! (this test) publishes `/fleet/status` naming `robot_0` active for `full_teleop` of Square,
//! the operator's `/operator/*` output is remapped straight onto the robot's controllers (the
//! queue's and the gate's routing, left out here), and the operator drives the simulator until
//! `task_state.success`. On the way the grant moves to another robot and back (the operator
//! stops commanding `robot_0`, then takes it up again), and at the end the robot vanishes from
//! the fleet.
//!
//! The test moves its thread into a private network namespace with only loopback (as
//! `tests/dds_node.rs` does; it needs root, as `scripts/netns-run` does) before it starts any
//! process or participant. Every wait has a deadline. Run:
//! `scripts/netns-run cargo nextest run -p sim_robot --test dds_operator`.
#![cfg(feature = "node")]

use std::path::PathBuf;
use std::time::{Duration, Instant};

use hitl_ros::config::{init_from, NodeSpec, Startup};
use hitl_ros::node::RosNode;
use hitl_ros::qos;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::{
    geometry_msgs::msg as geometry_msgs, std_msgs::msg as std_msgs,
};
use hitl_tamp_msgs::std_ext::controller_manager_msgs::srv::{
    SwitchController, SwitchControllerRequest, SwitchControllerResponse,
};
use hitl_tamp_msgs::{msg, RosMessage, RosService};
use ros2_client::{Client, MessageTypeName, Publisher, Subscription};
use tests::process::NodeProcess;

/// The longest any single wait may take.
const STEP: Duration = Duration::from_secs(20);

fn peer() -> RosNode {
    let spec = NodeSpec::new("fake_fleet_queue", "test peer");
    let Startup::Run(config) = init_from(&spec, ["--ros-args"], None, |_| unreachable!()).unwrap()
    else {
        unreachable!("no --help")
    };
    hitl_ros::testing::create_isolated_node(&config).expect("an isolated peer node")
}

fn ty(package: &str, name: &str) -> MessageTypeName {
    MessageTypeName::new(package, name)
}

fn status(active: &str, robots: &[&str]) -> msg::FleetStatus {
    msg::FleetStatus {
        active_robot: active.into(),
        robots: robots
            .iter()
            .map(|r| msg::RobotStatus {
                robot: (*r).into(),
                phase: if *r == active {
                    msg::RobotStatus::HUMAN
                } else {
                    msg::RobotStatus::TAMP
                },
                needed_action: if *r == active {
                    "full_teleop".into()
                } else {
                    String::new()
                },
                ..Default::default()
            })
            .collect(),
        ..Default::default()
    }
}

/// Newest ee_pose position, waiting up to `STEP` for one.
fn ee_now(sub: &Subscription<geometry_msgs::PoseStamped>) -> [f64; 3] {
    let t0 = Instant::now();
    let mut last = None;
    while last.is_none() && t0.elapsed() < STEP {
        while let Ok(Some((m, _))) = sub.take() {
            last = Some([m.pose.position.x, m.pose.position.y, m.pose.position.z]);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    last.expect("ee_pose arrives")
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Publishes `st` (the queue does so at 5 Hz and on change) while waiting `d`.
fn hold_status(p: &Publisher<msg::FleetStatus>, st: &msg::FleetStatus, d: Duration) {
    let until = Instant::now() + d;
    while Instant::now() < until {
        p.publish(st.clone()).unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn the_scripted_operator_completes_square_by_full_teleop_over_dds() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let begun = Instant::now();
    let sim_bin = PathBuf::from(env!("CARGO_BIN_EXE_sim_robot"));
    let op_bin = PathBuf::from(env!("CARGO_BIN_EXE_scripted_operator"));
    let sim = NodeProcess::spawn(
        "sim_robot",
        &sim_bin,
        &[
            "--ros-args",
            "-r",
            "__ns:=/robot_0",
            "-p",
            "task:=square",
            "-p",
            "seed:=1",
            "-p",
            "time_scale:=3.0",
            "-p",
            "front_image_rate_hz:=0.0",
            "-p",
            "wrist_image_rate_hz:=0.0",
            "-p",
            "front_points_rate_hz:=0.0",
        ],
        &[],
    );
    let mut op = NodeProcess::spawn(
        "scripted_operator",
        &op_bin,
        &[
            "--ros-args",
            "-p",
            "seed:=2",
            "-r",
            "/operator/delta_twist_cmds:=/robot_0/osc_controller/delta_twist_cmds",
            "-r",
            "/operator/gripper:=/robot_0/gripper_controller/commands",
        ],
        &[],
    );
    let mut node = peer();
    let fleet: Publisher<msg::FleetStatus> = node
        .create_publisher(
            "/fleet/status",
            msg::FleetStatus::message_type_name(),
            &qos::latched(),
        )
        .unwrap();
    let task: Subscription<msg::TaskState> = node
        .create_subscription(
            "/robot_0/task_state",
            msg::TaskState::message_type_name(),
            &qos::latched(),
        )
        .unwrap();
    let ee: Subscription<geometry_msgs::PoseStamped> = node
        .create_subscription(
            "/robot_0/ee_pose",
            ty("geometry_msgs", "PoseStamped"),
            &qos::sensor(),
        )
        .unwrap();
    let done: Subscription<std_msgs::Empty> = node
        .create_subscription(
            "/operator/segment_done",
            ty("std_msgs", "Empty"),
            &qos::command(),
        )
        .unwrap();
    let switch: Client<SwitchControllerRequest, SwitchControllerResponse> = node
        .create_client(
            "/robot_0/controller_manager/switch_controller",
            &SwitchController::service_type_name(),
            &qos::service(),
        )
        .unwrap();

    // The gate's part: the OSC active before the operator gets the robot. The request is
    // resent every 0.5 s until the server (discovered meanwhile) answers.
    let t0 = Instant::now();
    let mut switched = false;
    while !switched && t0.elapsed() < STEP {
        let id = switch
            .send_request(SwitchControllerRequest {
                activate_controllers: vec!["osc_controller".into()],
                deactivate_controllers: vec!["joint_position_controller".into()],
                strictness: SwitchControllerRequest::STRICT,
                ..Default::default()
            })
            .unwrap();
        let sent = Instant::now();
        while sent.elapsed() < Duration::from_millis(500) && !switched {
            if let Ok(Some((rid, resp))) = switch.receive_response() {
                assert!(rid != id || resp.ok, "{}", resp.message);
                switched = rid == id;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    assert!(switched, "no switch_controller response");
    let start = ee_now(&ee);
    eprintln!("[{:.2} s] OSC active", begun.elapsed().as_secs_f64());

    // robot_0 granted: the operator moves the arm.
    let granted = status("robot_0", &["robot_0", "robot_1"]);
    // Latched: the operator gets it whenever it matches.
    fleet.publish(granted.clone()).unwrap();
    op.wait_for_stderr("watching robot_0", STEP);
    let t0 = Instant::now();
    while dist(ee_now(&ee), start) < 0.03 && t0.elapsed() < STEP {
        hold_status(&fleet, &granted, Duration::from_millis(100));
    }
    assert!(
        dist(ee_now(&ee), start) >= 0.03,
        "the operator never moved robot_0"
    );

    eprintln!("[{:.2} s] robot_0 moved", begun.elapsed().as_secs_f64());
    // The grant moves to robot_1 (no sim behind it): robot_0 gets no more twists and halts.
    let other = status("robot_1", &["robot_0", "robot_1"]);
    hold_status(&fleet, &other, Duration::from_millis(400));
    let rest = ee_now(&ee);
    hold_status(&fleet, &other, Duration::from_millis(300));
    let drift = dist(ee_now(&ee), rest);
    assert!(
        drift < 1e-6,
        "robot_0 kept moving by {drift} m without the grant"
    );

    // Back to robot_0: a new hand-off, and the task gets done.
    let t0 = Instant::now();
    let mut success = false;
    while !success && t0.elapsed() < Duration::from_secs(40) {
        fleet.publish(granted.clone()).unwrap();
        std::thread::sleep(Duration::from_millis(50));
        while let Ok(Some((m, _))) = task.take() {
            success |= m.success;
        }
    }
    assert!(
        success,
        "Square not solved by the operator within 40 s:\n{}",
        op.stderr()
    );
    eprintln!("[{:.2} s] success", begun.elapsed().as_secs_f64());
    // The operator says it is done.
    let t0 = Instant::now();
    let mut said_done = false;
    while !said_done && t0.elapsed() < STEP {
        fleet.publish(granted.clone()).unwrap();
        std::thread::sleep(Duration::from_millis(50));
        said_done = matches!(done.take(), Ok(Some(_)));
    }
    assert!(said_done, "no /operator/segment_done");

    // robot_0 vanishes from the fleet: the operator forgets it and keeps running.
    hold_status(&fleet, &status("", &[]), Duration::from_millis(200));
    op.wait_for_stderr("robot_0 left the fleet", STEP);

    for p in [&op, &sim] {
        p.terminate();
    }
    for (name, p) in [("scripted_operator", op), ("sim_robot", sim)] {
        let finished = p.finish(STEP);
        assert!(
            finished.status.success(),
            "{name} exited with {:?}:\n{}",
            finished.status,
            finished.stderr
        );
    }
}
