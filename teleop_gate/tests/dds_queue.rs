//! The `teleop_gate` node with the real fleet queue: `sim_robot`, `fleet_queue` and the gate as
//! processes; the planner (a canned move, then the human attach) and the operator are in the
//! test ([`common::Peer`]). The queue grants the operator on `/fleet/status`, routes
//! `/operator/*` to the robot's `teleop/*`, and is released at the end of the segment.
//!
//! In a private network namespace (the `tests` package's `netns::enter_private_namespace`).
//! Run: `scripts/netns-run cargo nextest run -p teleop_gate` after
//! `cargo build -p sim_robot -p fleet_queue`.
#![cfg(feature = "node")]

mod common;

use std::time::Duration;

use common::{goal, Peer, PlanReply, Procs, STEP};
use hitl_tamp_msgs::action::{RunEpisodeGoal, RunEpisodeResult};
use hitl_tamp_msgs::msg;
use tests::process::NodeProcess;

const ROBOT: &str = "robot_0";

#[test]
fn the_fleet_queue_grants_routes_the_operator_and_takes_the_release() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let ns = format!("__ns:=/{ROBOT}");
    let mut procs = Procs::default();
    procs.add(
        "fleet_queue",
        NodeProcess::spawn("fleet_queue", &common::queue_bin(), &["--ros-args"], &[]),
    );
    procs.add(
        "sim_robot",
        NodeProcess::spawn(
            "sim_robot",
            &common::sim_bin(),
            &["--ros-args", "-r", &ns],
            &[],
        ),
    );
    procs.add(
        "teleop_gate",
        NodeProcess::spawn(
            "teleop_gate",
            &common::gate_bin(),
            &["--ros-args", "-r", &ns],
            &[],
        ),
    );
    let mut peer = Peer::without_queue(ROBOT);
    peer.plan_replies = [
        PlanReply::MoveThenAttach {
            delta_rad: 0.2,
            duration_s: 0.5,
        },
        PlanReply::NoPlan("test: after the attach".into()),
    ]
    .into();
    peer.wait_until("an IDLE heartbeat", STEP, |p| {
        p.phase() == Some(msg::RobotStatus::IDLE)
    });
    peer.wait_until("joint_states", STEP, |p| p.arm_rad.len() == 7);
    let id = peer.send_goal(goal("square", RunEpisodeGoal::HUMAN, 60.0));
    peer.wait_until("the queue's grant", STEP, |p| p.active == ROBOT);
    peer.wait_until("a HUMAN heartbeat", STEP, |p| {
        p.phase() == Some(msg::RobotStatus::HUMAN)
    });
    // Operator input through the queue moves the arm.
    let ee0 = peer.ee_m;
    peer.pump_for(Duration::from_millis(800), Duration::from_millis(20), |p| {
        p.operator_via_queue([0.05, 0.0, 0.0])
    });
    let moved = peer.ee_m[0] - ee0[0];
    assert!(moved > 0.015, "the TCP moved {moved} m along x");
    // "Done" through the queue: the gate releases, replans, and the planner fails.
    peer.segment_done_via_queue();
    let (_, result) = peer.result(id, STEP);
    assert_eq!(
        result.outcome,
        RunEpisodeResult::TAMP_FAILURE,
        "{}",
        result.message
    );
    assert!(
        result.message.contains("test: after the attach"),
        "{}",
        result.message
    );
    assert_eq!((result.human_segments, result.handoffs), (1, 1));
    peer.wait_until("the operator released", STEP, |p| p.active.is_empty());
    procs.finish_all();
}
