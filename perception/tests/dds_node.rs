//! The `perception` node over DDS against the `sim_robot` node: the simulator publishes its
//! Square scene's `camera/front/points` and `objects/ground_truth`; perception's
//! `objects/estimated` and its `estimate_objects` service must match the ground truth within L1
//! (5 mm, 5°, symmetry-aware) for the nut and both pegs; a bad cloud is logged and skipped.
//!
//! The test moves its thread into a private network namespace with only loopback (the `tests`
//! package's `netns::enter_private_namespace`, which needs root, as `scripts/netns-run` does)
//! before it starts the node processes or opens a participant; it never touches a real network.
//! Every wait has a deadline. It needs the `sim_robot` binary: `$SIM_ROBOT_BIN`, else next to
//! the test's target directory (built by `cargo nextest run --workspace`, or first run
//! `cargo build -p sim_robot`). Run: `scripts/netns-run cargo nextest run -p perception`.
#![cfg(feature = "node")]

use std::path::PathBuf;
use std::time::{Duration, Instant};

use hitl_ros::config::{init_from, NodeSpec, Startup};
use hitl_ros::convert::pose_from_msg;
use hitl_ros::node::RosNode;
use hitl_ros::qos;
use hitl_tamp_msgs::std_ext::sensor_msgs::msg::PointCloud2;
use hitl_tamp_msgs::{msg, srv, RosMessage, RosService};
use perception::eval::{L1_ROTATION_RAD, L1_TRANSLATION_M};
use perception::task::{default_task_models, TaskModels};
use ros2_client::{Client, MessageTypeName, Subscription};
use tests::process::NodeProcess;

/// The longest any single wait may take (discovery on loopback takes well under a second).
const STEP: Duration = Duration::from_secs(20);

fn sim_robot_bin() -> PathBuf {
    if let Some(path) = std::env::var_os("SIM_ROBOT_BIN") {
        return PathBuf::from(path);
    }
    // target/<profile>/deps/<test> → target/<profile>/sim_robot
    let exe = std::env::current_exe().expect("the test executable's path");
    let path = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("target/<profile>")
        .join("sim_robot");
    assert!(
        path.is_file(),
        "{} not found: build it first (`cargo build -p sim_robot`, or run the tests with \
         `cargo nextest run --workspace`), or set SIM_ROBOT_BIN",
        path.display()
    );
    path
}

fn peer() -> RosNode {
    let spec = NodeSpec::new("perception_peer", "test peer");
    let args = ["--ros-args", "-r", "__ns:=/robot_0"];
    let Startup::Run(config) = init_from(&spec, args, None, |_| unreachable!()).unwrap() else {
        unreachable!("no --help")
    };
    hitl_ros::testing::create_isolated_node(&config).expect("an isolated peer node")
}

/// The first message on `sub` that satisfies `pred`, waiting up to `STEP`.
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
        while sent.elapsed() < Duration::from_secs(5) {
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

/// Checks every task object of `estimated` against `truth` (both in the base frame).
fn assert_within_l1(
    models: &TaskModels,
    estimated: &msg::ObjectStateArray,
    truth: &msg::ObjectStateArray,
) {
    assert_eq!(estimated.header.frame_id, "panda_link0");
    for o in &models.objects {
        let e = estimated
            .objects
            .iter()
            .find(|s| s.name == o.name)
            .unwrap_or_else(|| panic!("{} not in {estimated:?}", o.name));
        let t = truth
            .objects
            .iter()
            .find(|s| s.name == o.name)
            .unwrap_or_else(|| panic!("{} not in the ground truth", o.name));
        assert_eq!(e.status, msg::ObjectState::VISIBLE, "{e:?}");
        assert_eq!(e.kind, o.name);
        assert!(
            e.confidence > 0.3 && e.fitness > 0.75 && e.inlier_rmse_m < 0.004,
            "{e:?}"
        );
        let pe = pose_from_msg(&e.pose, "estimate").unwrap();
        let pt = pose_from_msg(&t.pose, "truth").unwrap();
        let dt = (pe.translation.vector - pt.translation.vector).norm();
        let dr = o.model.symmetry.rotation_error_rad(
            pe.rotation.to_rotation_matrix().matrix(),
            pt.rotation.to_rotation_matrix().matrix(),
        );
        assert!(
            dt <= L1_TRANSLATION_M && dr <= L1_ROTATION_RAD,
            "{}: {:.2} mm, {:.2}°",
            o.name,
            dt * 1e3,
            dr.to_degrees()
        );
    }
}

#[test]
fn estimates_of_the_simulated_square_scene_match_the_ground_truth_within_l1() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let models =
        default_task_models(&hitl_core::task::builtin("square").unwrap().unwrap()).unwrap();
    let sim = NodeProcess::spawn(
        "sim_robot",
        &sim_robot_bin(),
        &[
            "--ros-args",
            "-r",
            "__ns:=/robot_0",
            "-p",
            "task:=square",
            "-p",
            "seed:=5",
            "-p",
            "front_points_rate_hz:=4.0",
            "-p",
            "front_image_rate_hz:=0.0",
            "-p",
            "wrist_image_rate_hz:=0.0",
        ],
        &[],
    );
    let mut perception = NodeProcess::spawn(
        "perception",
        &PathBuf::from(env!("CARGO_BIN_EXE_perception")),
        &["--ros-args", "-r", "__ns:=/robot_0", "-p", "task:=square"],
        &[],
    );
    let mut node = peer();
    let sensor = qos::sensor();
    let truth: Subscription<msg::ObjectStateArray> = node
        .create_subscription(
            "objects/ground_truth",
            msg::ObjectStateArray::message_type_name(),
            &sensor,
        )
        .unwrap();
    let estimated: Subscription<msg::ObjectStateArray> = node
        .create_subscription(
            "objects/estimated",
            msg::ObjectStateArray::message_type_name(),
            &sensor,
        )
        .unwrap();
    let bad_points = node
        .create_publisher::<PointCloud2>(
            "camera/front/points",
            MessageTypeName::new("sensor_msgs", "PointCloud2"),
            &sensor,
        )
        .unwrap();
    let estimate: Client<srv::EstimateObjectsRequest, srv::EstimateObjectsResponse> = node
        .create_client(
            "estimate_objects",
            &srv::EstimateObjects::service_type_name(),
            &qos::service(),
        )
        .unwrap();

    // The scene is static (nothing commands the arm): any ground-truth message is the truth.
    let gt = wait_for(&truth, "objects/ground_truth", |m| !m.objects.is_empty());
    let est = wait_for(&estimated, "objects/estimated", |_| true);
    assert_within_l1(&models, &est, &gt);
    // The robot arm (unmodelled) is outside the workspace box: no unmatched clusters.
    assert_eq!(est.objects.len(), 3, "{est:?}");

    // The one-shot estimate, for the node's task.
    let resp = call(
        &node,
        &estimate,
        srv::EstimateObjectsRequest {
            task: String::new(),
            timeout_s: 10.0,
        },
    );
    assert!(resp.success, "{}", resp.message);
    assert_within_l1(&models, &resp.objects, &gt);
    // An unknown task is refused at once.
    let resp = call(
        &node,
        &estimate,
        srv::EstimateObjectsRequest {
            task: "no_such_task".into(),
            timeout_s: 10.0,
        },
    );
    assert!(
        !resp.success && resp.message.contains("no_such_task"),
        "{}",
        resp.message
    );

    // A bad cloud (an empty one, then one whose data is too short) is logged and skipped, and
    // the node keeps estimating from the simulator's clouds.
    bad_points.publish(PointCloud2::default()).unwrap();
    perception.wait_for_stderr("cloud skipped", STEP);
    let mut short = PointCloud2 {
        width: 10,
        height: 10,
        point_step: 16,
        row_step: 160,
        ..PointCloud2::default()
    };
    short.data = vec![0; 100];
    bad_points.publish(short).unwrap();
    while estimated.take().ok().flatten().is_some() {}
    let est = wait_for(&estimated, "objects/estimated after the bad clouds", |_| {
        true
    });
    assert_within_l1(&models, &est, &gt);

    for (name, p) in [("perception", perception), ("sim_robot", sim)] {
        p.terminate();
        let finished = p.finish(STEP);
        assert!(
            finished.status.success(),
            "{name} exited with {:?}:\n{}",
            finished.status,
            finished.stderr
        );
    }
}
