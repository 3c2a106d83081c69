//! The `teleop_gate` node with the real planner: `sim_robot`, `tamp_planner` and the gate as
//! processes, the fleet queue and the operator in the test ([`common::Peer`], granting at once).
//! Square: the planner's move / pick / move run on the simulator, the gate asks the queue for
//! the operator at the planned `attach`, and after the operator's "done" it replans with the nut
//! it picked in the hand.
//!
//! In a private network namespace (the `tests` package's `netns::enter_private_namespace`).
//! Run: `scripts/netns-run cargo nextest run -p teleop_gate` after
//! `cargo build -p sim_robot -p tamp_planner`.
#![cfg(feature = "node")]

mod common;

use std::time::Duration;

use common::{goal, Peer, Procs, STEP};
use hitl_tamp_msgs::action::{RunEpisodeGoal, RunEpisodeResult};
use hitl_tamp_msgs::msg;
use tests::process::NodeProcess;

const ROBOT: &str = "robot_0";

#[test]
fn square_plans_from_tamp_planner_run_on_sim_robot_up_to_the_human_attach() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let ns = format!("__ns:=/{ROBOT}");
    let mut procs = Procs::default();
    procs.add(
        "tamp_planner",
        NodeProcess::spawn(
            "tamp_planner",
            &common::planner_bin(),
            &["--ros-args", "-p", "workers:=1"],
            &[],
        ),
    );
    procs.add(
        "sim_robot",
        NodeProcess::spawn(
            "sim_robot",
            &common::sim_bin(),
            &[
                "--ros-args",
                "-r",
                &ns,
                "-p",
                "time_scale:=3.0",
                "-p",
                "use_sim_time:=true",
                "-p",
                "front_image_rate_hz:=0.0",
                "-p",
                "wrist_image_rate_hz:=0.0",
                "-p",
                "front_points_rate_hz:=0.0",
            ],
            &[],
        ),
    );
    procs.add(
        "teleop_gate",
        NodeProcess::spawn(
            "teleop_gate",
            &common::gate_bin(),
            &[
                "--ros-args",
                "-r",
                &ns,
                "-p",
                "use_sim_time:=true",
                "-p",
                "plan_time_budget_s:=5.0",
                "-p",
                "plan_timeout_s:=60.0",
                "--log-level",
                "teleop_gate:=debug",
            ],
            &[],
        ),
    );
    let mut peer = Peer::without_planner(ROBOT);
    peer.grant_on_enqueue = true;
    peer.wait_until("an IDLE heartbeat", STEP, |p| {
        p.phase() == Some(msg::RobotStatus::IDLE)
    });
    peer.wait_until("joint_states", STEP, |p| p.arm_rad.len() == 7);
    let id = peer.send_goal(goal("square", RunEpisodeGoal::HUMAN, 600.0));
    peer.wait_until("the attach enqueued", Duration::from_secs(40), |p| {
        !p.enqueues.is_empty()
    });
    let enq = peer.enqueues[0].1.clone();
    assert_eq!(enq.action, "attach");
    assert!(
        enq.action_args.contains(&"square_nut".to_string())
            && enq.action_args.contains(&"square_peg".to_string()),
        "{enq:?}"
    );
    // The TAMP segment (the planned motions) ended successfully before it.
    let tamp: Vec<&msg::Segment> = peer
        .segment_log
        .iter()
        .map(|(_, s)| s)
        .filter(|s| s.kind == msg::Segment::TAMP && s.event == msg::Segment::END)
        .collect();
    assert!(tamp.len() == 1 && tamp[0].success, "{tamp:?}");
    // "Done" without the effect: the gate replans with the nut it picked still in the hand.
    peer.segment_done();
    procs
        .get("teleop_gate")
        .wait_for_stderr("plan 2: requesting (", STEP);
    let stderr = procs.get("teleop_gate").stderr();
    assert!(
        stderr.contains("plan 2: requesting") && stderr.contains("held `square_nut`"),
        "{stderr}"
    );
    peer.wait_until("the second human segment", Duration::from_secs(40), |p| {
        p.segment_log
            .iter()
            .filter(|(_, s)| s.kind == msg::Segment::HUMAN && s.event == msg::Segment::START)
            .count()
            == 2
    });
    let enqueues: Vec<String> = peer
        .enqueues
        .iter()
        .map(|(at, e)| format!("{at:?} {} {:?}", e.action, e.action_args))
        .collect();
    peer.cancel(id);
    let (_, result) = peer.result(id, STEP);
    assert_eq!(
        result.outcome,
        RunEpisodeResult::CANCELLED,
        "{}",
        result.message
    );
    assert!(
        result.tamp_segments == 2 && result.handoffs == 2,
        "{result:?} {enqueues:?}"
    );
    procs.finish_all();
}

/// The planner killed and restarted: the episode that needed it ends TAMP_FAILURE (its request
/// is never answered), the next one plans again once the planner is back.
///
/// Ignored: the gate behaves as it should (TAMP_FAILURE while the planner is gone, plans again
/// once it is back), but after the SIGKILL this test's own run_episode client intermittently
/// stops getting answers from the gate (cancel and result requests are not seen by the gate),
/// so the test fails about one run in two on the peer's side. See README "Known issue". Run it
/// with `--run-ignored all`.
#[test]
#[ignore = "intermittent: the test peer's run_episode requests stop reaching the gate after another participant is SIGKILLed (README, Known issue)"]
fn a_killed_planner_fails_the_episode_and_a_restarted_one_serves_the_next() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let ns = format!("__ns:=/{ROBOT}");
    let planner = || {
        NodeProcess::spawn(
            "tamp_planner",
            &common::planner_bin(),
            &["--ros-args", "-p", "workers:=1"],
            &[],
        )
    };
    let mut procs = Procs::default();
    procs.add("tamp_planner", planner());
    procs.add(
        "sim_robot",
        NodeProcess::spawn(
            "sim_robot",
            &common::sim_bin(),
            &["--ros-args", "-r", &ns, "-p", "time_scale:=3.0"],
            &[],
        ),
    );
    procs.add(
        "teleop_gate",
        NodeProcess::spawn(
            "teleop_gate",
            &common::gate_bin(),
            &["--ros-args", "-r", &ns, "-p", "plan_timeout_s:=1.5"],
            &[],
        ),
    );
    let mut peer = Peer::without_planner(ROBOT);
    peer.grant_on_enqueue = true;
    peer.wait_until("an IDLE heartbeat", STEP, |p| {
        p.phase() == Some(msg::RobotStatus::IDLE)
    });
    peer.wait_until("joint_states", STEP, |p| p.arm_rad.len() == 7);
    // A first episode while the planner is up: it plans (the client has matched the server).
    let id = peer.send_goal(goal("square", RunEpisodeGoal::HUMAN, 600.0));
    peer.wait_until("the attach enqueued", Duration::from_secs(40), |p| {
        !p.enqueues.is_empty()
    });
    peer.cancel(id);
    let (_, r) = peer.result(id, STEP);
    assert_eq!(r.outcome, RunEpisodeResult::CANCELLED, "{}", r.message);
    // Killed: the next episode's request goes unanswered.
    drop(procs.take("tamp_planner")); // SIGKILL
    let id = peer.send_goal(goal("square", RunEpisodeGoal::HUMAN, 600.0));
    let (_, r) = peer.result(id, STEP);
    assert_eq!(r.outcome, RunEpisodeResult::TAMP_FAILURE, "{}", r.message);
    assert!(r.message.contains("no plan within 1.5 s"), "{}", r.message);
    // Restarted: the gate carries on.
    procs.add("tamp_planner", planner());
    // The first request may still go to the old server's address (discovery of the new one
    // takes a moment): such an episode fails as above, and the next one plans. (The served
    // episode is not cancelled from here: after the SIGKILL, this peer's cancel requests were
    // seen not to reach the gate any more — a DDS-level effect under investigation — so the
    // gate's own shutdown ends it.)
    let t0 = std::time::Instant::now();
    let mut served = false;
    while !served && t0.elapsed() < Duration::from_secs(40) {
        let enqueued = peer.enqueues.len();
        let completed = |p: &Peer| p.heartbeat.as_ref().map_or(0, |h| h.episodes_completed);
        let ended = completed(&peer);
        let id = peer.send_goal(goal("square", RunEpisodeGoal::HUMAN, 600.0));
        peer.wait_until(
            "an enqueue or the episode's end",
            Duration::from_secs(40),
            |p| p.enqueues.len() > enqueued || completed(p) > ended,
        );
        served = peer.enqueues.len() > enqueued;
        if !served {
            let (_, r) = peer.result(id, STEP);
            assert_eq!(r.outcome, RunEpisodeResult::TAMP_FAILURE, "{}", r.message);
        }
    }
    assert!(served, "no plan from the restarted planner");
    // SIGTERM: the gate cancels its episode, stops the arm and releases the operator.
    let releases = peer.releases.len();
    procs.get("teleop_gate").terminate();
    peer.wait_until("the release at the gate's shutdown", STEP, |p| {
        p.releases.len() > releases
    });
    procs.finish_all();
}
