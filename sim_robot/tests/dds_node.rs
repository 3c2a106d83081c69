//! The `sim_robot` node over DDS: a peer drives it through its ROS interface as the gate would.
//!
//! The test moves its thread into a private network namespace with only loopback (the `tests`
//! package's `netns::enter_private_namespace`, which needs root, as `scripts/netns-run` does)
//! before it starts the node process or opens a participant; it never touches a real network.
//! Every wait has a deadline. Run: `scripts/netns-run cargo nextest run -p sim_robot`.
#![cfg(feature = "node")]

use std::path::PathBuf;
use std::time::{Duration, Instant};

use hitl_ros::config::{init_from, NodeSpec, Startup};
use hitl_ros::node::RosNode;
use hitl_ros::qos;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::{
    geometry_msgs::msg as geometry_msgs, sensor_msgs::msg as sensor_msgs, std_msgs::msg as std_msgs,
};
use hitl_tamp_msgs::std_ext::controller_manager_msgs::srv::{
    SwitchController, SwitchControllerRequest, SwitchControllerResponse,
};
use hitl_tamp_msgs::{msg, srv, RosMessage, RosService};
use ros2_client::{Client, MessageTypeName, Subscription};
use tests::process::NodeProcess;

/// The longest any single wait may take (discovery on loopback takes well under a second).
const STEP: Duration = Duration::from_secs(20);

fn peer() -> RosNode {
    let spec = NodeSpec::new("sim_robot_peer", "test peer");
    let args = ["--ros-args", "-r", "__ns:=/robot_0"];
    let Startup::Run(config) = init_from(&spec, args, None, |_| unreachable!()).unwrap() else {
        unreachable!("no --help")
    };
    hitl_ros::testing::create_isolated_node(&config).expect("an isolated peer node")
}

/// The latest message on `sub` that satisfies `pred`, waiting up to `STEP`.
fn wait_for<M>(sub: &Subscription<M>, what: &str, mut pred: impl FnMut(&M) -> bool) -> M
where
    M: 'static + serde::de::DeserializeOwned,
{
    let t0 = Instant::now();
    while t0.elapsed() < STEP {
        while let Ok(Some((m, _))) = sub.take() {
            if pred(&m) {
                return m;
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    panic!("no {what} within {STEP:?}");
}

/// Calls a service, resending until the server is matched and answers.
fn call<Req, Resp>(node: &RosNode, client: &Client<Req, Resp>, req: Req) -> Resp
where
    Req: ros2_client::Message + Clone + 'static,
    Resp: ros2_client::Message + 'static,
{
    let t0 = Instant::now();
    smol::block_on(smol::future::or(
        async {
            client.wait_for_service(node.node()).await;
        },
        async {
            smol::Timer::after(STEP).await;
        },
    ));
    while t0.elapsed() < STEP {
        let id = client.send_request(req.clone()).expect("request sent");
        let sent = Instant::now();
        while sent.elapsed() < Duration::from_secs(1) {
            if let Ok(Some((rid, resp))) = client.receive_response() {
                if rid == id {
                    return resp;
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    panic!("no service response within {STEP:?}");
}

/// The newest message on `sub` (what is queued is drained; waits for one if none is).
fn latest<M>(sub: &Subscription<M>, what: &str) -> M
where
    M: 'static + serde::de::DeserializeOwned,
{
    let mut last = None;
    while let Ok(Some((m, _))) = sub.take() {
        last = Some(m);
    }
    last.unwrap_or_else(|| wait_for(sub, what, |_| true))
}

/// A `objects/ground_truth` and an `objects/operator_view` message of the same control step
/// (the same stamp), waiting up to `STEP`.
fn same_step_views(
    ground_truth: &Subscription<msg::ObjectStateArray>,
    operator_view: &Subscription<msg::ObjectStateArray>,
) -> (msg::ObjectStateArray, msg::ObjectStateArray) {
    let key = |m: &msg::ObjectStateArray| (m.header.stamp.sec, m.header.stamp.nanosec);
    let mut seen = std::collections::BTreeMap::new();
    let t0 = Instant::now();
    while t0.elapsed() < STEP {
        while let Ok(Some((m, _))) = ground_truth.take() {
            seen.insert(key(&m), m);
        }
        while let Ok(Some((m, _))) = operator_view.take() {
            if let Some(gt) = seen.remove(&key(&m)) {
                return (gt, m);
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    panic!("no ground_truth and operator_view of the same step within {STEP:?}");
}

/// Largest position difference between the same objects of two messages, m.
fn max_offset_m(a: &msg::ObjectStateArray, b: &msg::ObjectStateArray) -> f64 {
    assert_eq!(a.objects.len(), b.objects.len());
    a.objects
        .iter()
        .zip(&b.objects)
        .map(|(x, y)| {
            assert_eq!(x.name, y.name);
            let (p, q) = (&x.pose.position, &y.pose.position);
            ((p.x - q.x).powi(2) + (p.y - q.y).powi(2) + (p.z - q.z).powi(2)).sqrt()
        })
        .fold(0.0, f64::max)
}

/// A message stamp in seconds.
fn stamp_s(t: &ros2_interfaces_jazzy_serde::builtin_interfaces::msg::Time) -> f64 {
    f64::from(t.sec) + 1e-9 * f64::from(t.nanosec)
}

fn ty(package: &str, name: &str) -> MessageTypeName {
    MessageTypeName::new(package, name)
}

#[test]
fn a_dds_peer_moves_the_arm_by_joint_targets_and_twists_and_a_stale_stream_halts_it() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_sim_robot"));
    let mut sim = NodeProcess::spawn(
        "sim_robot",
        &bin,
        &[
            "--ros-args",
            "-r",
            "__ns:=/robot_0",
            "-p",
            "task:=stack_three",
            "-p",
            "time_scale:=2.0",
            // Stamps in simulated time, so the camera check below counts simulated seconds.
            "-p",
            "use_sim_time:=true",
        ],
        &[],
    );
    let mut node = peer();
    let sensor = qos::sensor();
    let command = qos::command();
    let joints: Subscription<sensor_msgs::JointState> = node
        .create_subscription("joint_states", ty("sensor_msgs", "JointState"), &sensor)
        .unwrap();
    let ee: Subscription<geometry_msgs::PoseStamped> = node
        .create_subscription("ee_pose", ty("geometry_msgs", "PoseStamped"), &sensor)
        .unwrap();
    let task: Subscription<msg::TaskState> = node
        .create_subscription(
            "task_state",
            msg::TaskState::message_type_name(),
            &qos::latched(),
        )
        .unwrap();
    let ground_truth: Subscription<msg::ObjectStateArray> = node
        .create_subscription(
            "objects/ground_truth",
            msg::ObjectStateArray::message_type_name(),
            &sensor,
        )
        .unwrap();
    let operator_view: Subscription<msg::ObjectStateArray> = node
        .create_subscription(
            "objects/operator_view",
            msg::ObjectStateArray::message_type_name(),
            &sensor,
        )
        .unwrap();
    let wrist: Subscription<sensor_msgs::Image> = node
        .create_subscription(
            "camera/wrist/image_raw",
            ty("sensor_msgs", "Image"),
            &sensor,
        )
        .unwrap();
    let joint_cmd = node
        .create_publisher::<std_msgs::Float64MultiArray>(
            "joint_position_controller/commands",
            ty("std_msgs", "Float64MultiArray"),
            &command,
        )
        .unwrap();
    let twist_cmd = node
        .create_publisher::<geometry_msgs::TwistStamped>(
            "osc_controller/delta_twist_cmds",
            ty("geometry_msgs", "TwistStamped"),
            &command,
        )
        .unwrap();
    let switch: Client<SwitchControllerRequest, SwitchControllerResponse> = node
        .create_client(
            "controller_manager/switch_controller",
            &SwitchController::service_type_name(),
            &qos::service(),
        )
        .unwrap();
    let reset: Client<srv::ResetSceneRequest, srv::ResetSceneResponse> = node
        .create_client(
            "reset",
            &srv::ResetScene::service_type_name(),
            &qos::service(),
        )
        .unwrap();

    // joint_states arrive, with the Panda's joint names.
    let first = wait_for(&joints, "joint_states", |_| true);
    assert_eq!(first.name.len(), 9);
    assert_eq!(first.name[0], "panda_joint1");
    let state = wait_for(&task, "task_state", |_| true);
    assert_eq!(state.task, "stack_three");
    // Without pose noise the operator's view is the ground truth, to the bit.
    let (gt, view) = same_step_views(&ground_truth, &operator_view);
    assert_eq!(gt.objects.len(), 3);
    assert_eq!(max_offset_m(&gt, &view), 0.0);

    // A joint position command moves the arm; joint_states report it.
    let mut target = first.position[..7].to_vec();
    target[0] += 0.3;
    let t0 = Instant::now();
    let mut reached = false;
    while t0.elapsed() < STEP && !reached {
        joint_cmd
            .publish(std_msgs::Float64MultiArray {
                data: target.clone(),
                ..Default::default()
            })
            .unwrap();
        std::thread::sleep(Duration::from_millis(50));
        while let Ok(Some((m, _))) = joints.take() {
            reached |= (m.position[0] - target[0]).abs() < 1e-6;
        }
    }
    assert!(reached, "joint 1 never reached {}", target[0]);
    // A wrong-size command is dropped (the node logs why) and changes nothing.
    joint_cmd
        .publish(std_msgs::Float64MultiArray {
            data: vec![0.0; 3],
            ..Default::default()
        })
        .unwrap();
    sim.wait_for_stderr("expected 7 values, got 3", STEP);

    // Switch to the OSC; a twist stream moves ee_pose along +x.
    let resp = call(
        &node,
        &switch,
        SwitchControllerRequest {
            activate_controllers: vec!["osc_controller".into()],
            deactivate_controllers: vec!["joint_position_controller".into()],
            strictness: SwitchControllerRequest::STRICT,
            ..Default::default()
        },
    );
    assert!(resp.ok, "{}", resp.message);
    let start = latest(&ee, "ee_pose").pose.position;
    let stream_until = Instant::now() + Duration::from_millis(600);
    while Instant::now() < stream_until {
        let mut m = geometry_msgs::TwistStamped::default();
        m.twist.linear.x = 0.05;
        twist_cmd.publish(m).unwrap();
        std::thread::sleep(Duration::from_millis(25));
    }
    let moved = latest(&ee, "ee_pose").pose.position;
    let dx = moved.x - start.x;
    assert!(dx > 0.02, "ee moved {dx} m along x");
    assert!((moved.y - start.y).abs() < 0.2 * dx && (moved.z - start.z).abs() < 0.2 * dx);

    // The stream stops: within 0.2 s of simulated time (0.1 s at time_scale 2) the arm is at
    // rest; ee_pose stays put afterwards.
    std::thread::sleep(Duration::from_millis(300));
    let rest = latest(&ee, "ee_pose").pose.position;
    std::thread::sleep(Duration::from_millis(300));
    let later = latest(&ee, "ee_pose").pose.position;
    let drift =
        ((later.x - rest.x).powi(2) + (later.y - rest.y).powi(2) + (later.z - rest.z).powi(2))
            .sqrt();
    assert!(
        drift < 1e-6,
        "the arm kept moving by {drift} m after the stream stopped"
    );

    // The wrist camera publishes (20 Hz while subscribed); how long this episode has run.
    let episode_s =
        stamp_s(&latest(&wrist, "a wrist image").header.stamp) - stamp_s(&first.header.stamp);
    assert!(episode_s > 1.0, "the first episode ran only {episode_s} s");

    // Reset: a new episode of another task.
    let resp = call(
        &node,
        &reset,
        srv::ResetSceneRequest {
            task: "square".into(),
            seed: 7,
            noise_level: srv::ResetSceneRequest::L1,
        },
    );
    assert!(resp.success, "{}", resp.message);
    let state = wait_for(&task, "task_state of the new episode", |s| {
        s.task == "square"
    });
    assert_eq!(state.seed, 7);
    // Regression: the cameras were scheduled on the episode's time, which restarts at 0, and
    // stayed silent after a reset until the new episode was as old as the previous one (here
    // `episode_s`). The next wrist image follows the new episode's first state within a few
    // control steps.
    let reset_s = stamp_s(&state.header.stamp);
    let image = wait_for(&wrist, "a wrist image after the reset", |m| {
        stamp_s(&m.header.stamp) >= reset_s
    });
    let silent_s = stamp_s(&image.header.stamp) - reset_s;
    assert!(
        silent_s <= 0.2,
        "no wrist image for {silent_s} s of simulated time after the reset (the episode before ran {episode_s} s)"
    );
    // With L1 noise, objects/ground_truth carries the pose errors (at most 5 mm) and
    // objects/operator_view does not (decision 0007): the two differ, by no more than that.
    let (gt, view) = loop {
        let (gt, view) = same_step_views(&ground_truth, &operator_view);
        if gt.objects.iter().any(|o| o.name == "square_nut") {
            break (gt, view);
        }
    };
    let offset = max_offset_m(&gt, &view);
    assert!(
        offset > 1e-4 && offset <= 0.005 + 1e-9,
        "views {offset} m apart"
    );
    let bad = call(
        &node,
        &reset,
        srv::ResetSceneRequest {
            task: "no_such_task".into(),
            ..Default::default()
        },
    );
    assert!(
        !bad.success && bad.message.contains("no_such_task"),
        "{}",
        bad.message
    );

    sim.terminate();
    let finished = sim.finish(STEP);
    assert!(
        finished.status.success(),
        "sim_robot exited with {:?}:\n{}",
        finished.status,
        finished.stderr
    );
}
