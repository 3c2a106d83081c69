//! The `tamp_planner` node over DDS: a peer calls `/plan_tamp` as the gates do.
//!
//! The test moves its thread into a private network namespace with only loopback (the `tests`
//! package's `netns::enter_private_namespace`, which needs root, as `scripts/netns-run` does)
//! before it starts the node process or opens a participant; it never touches a real network.
//! Every wait has a deadline. Run: `scripts/netns-run cargo nextest run -p tamp_planner`.
#![cfg(feature = "node")]

use std::path::PathBuf;
use std::time::{Duration, Instant};

use hitl_core::panda::{ARM_JOINTS, READY};
use hitl_ros::config::{init_from, NodeSpec, Startup};
use hitl_ros::convert::object_state_to_msg;
use hitl_ros::node::RosNode;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::sensor_msgs::msg as sensor_msgs;
use hitl_tamp_msgs::srv::{self, PlanTampRequest, PlanTampResponse};
use hitl_tamp_msgs::RosService;
use ros2_client::Client;
use tests::process::NodeProcess;

/// The longest any single wait may take.
const STEP: Duration = Duration::from_secs(20);

fn peer() -> RosNode {
    let spec = NodeSpec::new("tamp_planner_peer", "test peer");
    let Startup::Run(config) = init_from(&spec, ["--ros-args"], None, |_| unreachable!()).unwrap()
    else {
        unreachable!("no --help")
    };
    hitl_ros::testing::create_isolated_node(&config).expect("an isolated peer node")
}

/// A Square request from the initial state of `seed`, as a gate right after a reset sends it.
fn square_request(seed: u32) -> PlanTampRequest {
    let task = hitl_core::task::builtin("square").unwrap().unwrap();
    let state = task.sample_initial_state(u64::from(seed)).unwrap();
    let base_inv = task.robot_base.pose().inverse();
    let mut name: Vec<String> = ARM_JOINTS.iter().map(|s| s.to_string()).collect();
    name.push("panda_finger_joint1".into());
    name.push("panda_finger_joint2".into());
    let mut position = READY.to_vec();
    position.extend([0.04, 0.04]);
    PlanTampRequest {
        task: "square".into(),
        robot: sensor_msgs::JointState {
            name,
            position,
            ..sensor_msgs::JointState::default()
        },
        objects: task
            .objects
            .iter()
            .map(|o| object_state_to_msg(&o.name, &o.name, &(base_inv * state.poses[&o.name])))
            .collect(),
        time_budget_s: 5.0,
        seed,
        ..PlanTampRequest::default()
    }
}

/// Sends every request at once and waits for all the answers (resending one that gets no
/// answer within 10 s, e.g. sent before the server was matched).
fn call_all(
    node: &RosNode,
    client: &Client<PlanTampRequest, PlanTampResponse>,
    reqs: &[PlanTampRequest],
) -> Vec<PlanTampResponse> {
    smol::block_on(smol::future::or(
        async {
            client.wait_for_service(node.node()).await;
        },
        async {
            smol::Timer::after(STEP).await;
        },
    ));
    let t0 = Instant::now();
    let mut out: Vec<Option<PlanTampResponse>> = vec![None; reqs.len()];
    let mut pending: Vec<(ros2_client::RmwRequestId, usize)> = Vec::new();
    let mut sent_at = vec![Instant::now(); reqs.len()];
    for (k, r) in reqs.iter().enumerate() {
        pending.push((client.send_request(r.clone()).expect("request sent"), k));
    }
    while out.iter().any(Option::is_none) {
        assert!(
            t0.elapsed() < 3 * STEP,
            "no answer to every request in time"
        );
        if let Ok(Some((id, resp))) = client.receive_response() {
            if let Some(i) = pending.iter().position(|(p, _)| *p == id) {
                let (_, k) = pending.remove(i);
                out[k] = Some(resp);
            }
            continue;
        }
        for k in 0..reqs.len() {
            if out[k].is_none() && sent_at[k].elapsed() > Duration::from_secs(10) {
                pending.push((client.send_request(reqs[k].clone()).expect("resent"), k));
                sent_at[k] = Instant::now();
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    out.into_iter().map(Option::unwrap).collect()
}

#[test]
fn plan_tamp_solves_square_rejects_bad_requests_and_serves_concurrent_requests() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_tamp_planner"));
    let planner = NodeProcess::spawn(
        "tamp_planner",
        &bin,
        &["--ros-args", "-p", "workers:=2"],
        &[],
    );
    let mut node = peer();
    let client: Client<PlanTampRequest, PlanTampResponse> = node
        .create_client(
            "/plan_tamp",
            &srv::PlanTamp::service_type_name(),
            &hitl_ros::qos::service(),
        )
        .expect("client");

    // A Square request from a sampled initial state.
    let resp = call_all(&node, &client, &[square_request(1)]).remove(0);
    assert_eq!(resp.status, PlanTampResponse::SOLVED, "{}", resp.message);
    assert!(resp.used_default_constraints);
    let names: Vec<&str> = resp.plan.iter().map(|a| a.name.as_str()).collect();
    assert_eq!(names, ["move", "pick", "move-holding", "attach"]);
    for a in &resp.plan[..3] {
        assert!(!a.is_human);
        if a.name.starts_with("move") {
            assert_eq!(a.trajectory.joint_names, ARM_JOINTS);
            assert!(a.trajectory.points.len() > 2);
            assert!(a.trajectory.points.iter().all(|p| p.positions.len() == 7));
        }
    }
    assert_eq!(
        resp.plan[1].gripper_after,
        hitl_tamp_msgs::msg::PlanAction::GRIPPER_CLOSE
    );
    let attach = &resp.plan[3];
    assert!(attach.is_human && attach.replan_after && attach.trajectory.points.is_empty());
    assert!(
        attach.effects.iter().any(|e| e.predicate == "Attached"
            && !e.negated
            && e.args == ["square_nut", "square_peg"]),
        "{:?}",
        attach.effects
    );
    assert!(resp.planning_time_s > 0.0 && resp.stream_evaluations > 0);

    // Bad requests: each answered INVALID_REQUEST with a message naming the problem.
    let mut unknown_task = square_request(1);
    unknown_task.task = "no_such_task".into();
    let mut nan_joint = square_request(1);
    nan_joint.robot.position[3] = f64::NAN;
    let mut out_of_limits = square_request(1);
    out_of_limits.robot.position[3] = 0.5;
    let mut unknown_object = square_request(1);
    unknown_object.objects[0].name = "mystery".into();
    let mut missing_joint = square_request(1);
    missing_joint.robot.name[2] = "elbow".into();
    let bad = [
        (unknown_task, "unknown task"),
        (nan_joint, "not finite"),
        (out_of_limits, "outside its limits"),
        (unknown_object, "mystery"),
        (missing_joint, "panda_joint3"),
    ];
    let reqs: Vec<PlanTampRequest> = bad.iter().map(|(r, _)| r.clone()).collect();
    for (resp, (_, needle)) in call_all(&node, &client, &reqs).iter().zip(&bad) {
        assert_eq!(
            resp.status,
            PlanTampResponse::INVALID_REQUEST,
            "{}",
            resp.message
        );
        assert!(
            resp.message.contains(needle),
            "message {:?} should mention {needle:?}",
            resp.message
        );
    }

    // Two requests at once: both answered, each with its own plan.
    let both = call_all(&node, &client, &[square_request(2), square_request(3)]);
    for r in &both {
        assert_eq!(r.status, PlanTampResponse::SOLVED, "{}", r.message);
    }
    assert_ne!(
        both[0].plan[0]
            .trajectory
            .points
            .last()
            .map(|p| p.positions.clone()),
        both[1].plan[0]
            .trajectory
            .points
            .last()
            .map(|p| p.positions.clone()),
        "different scenes give different grasp configurations"
    );
    // The node survived every request and shuts down cleanly.
    drop(client);
    drop(node);
    planner.terminate();
    let finished = planner.finish(STEP);
    assert!(
        finished.status.success(),
        "exit {:?}; stderr:\n{}",
        finished.status,
        finished.stderr
    );
}
