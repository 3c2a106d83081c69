//! The `teleop_gate` node over DDS, against the real `sim_robot` node and an in-test planner,
//! fleet queue and operator ([`common::Peer`]).
//!
//! The test moves its thread into a private network namespace with only loopback (the `tests`
//! package's `netns::enter_private_namespace`, which needs root, as `scripts/netns-run` does)
//! before it starts the node processes or opens a participant. Every wait has a deadline. Run:
//! `scripts/netns-run cargo nextest run -p teleop_gate` (after `cargo build -p sim_robot`).
#![cfg(feature = "node")]

mod common;

use std::time::{Duration, Instant};

use common::{dist, goal, Peer, PlanReply, Procs, STEP};
use hitl_tamp_msgs::action::{RunEpisodeGoal, RunEpisodeResult};
use hitl_tamp_msgs::msg;
use ros2_client::action::GoalStatusEnum;
use tests::process::NodeProcess;

const ROBOT: &str = "robot_0";

fn nonzero(
    t: &hitl_tamp_msgs::ros2_interfaces_jazzy_serde::geometry_msgs::msg::TwistStamped,
) -> bool {
    let l = &t.twist.linear;
    l.x != 0.0 || l.y != 0.0 || l.z != 0.0
}

/// Whether the HUMAN segment of episode `id` has started (the gate holds the operator).
fn human_started(p: &Peer, id: &str) -> bool {
    p.segment_log.iter().any(|(_, s)| {
        s.episode_id == id && s.kind == msg::Segment::HUMAN && s.event == msg::Segment::START
    })
}

#[test]
fn the_gate_runs_an_episode_on_sim_robot_hands_off_to_the_operator_and_survives_bad_input() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let ns = format!("__ns:=/{ROBOT}");
    let mut procs = Procs::default();
    procs.add(
        "sim_robot",
        NodeProcess::spawn(
            "sim_robot",
            &common::sim_bin(),
            &["--ros-args", "-r", &ns, "-p", "task:=square"],
            &[],
        ),
    );
    let gate = NodeProcess::spawn(
        "teleop_gate",
        &common::gate_bin(),
        &[
            "--ros-args",
            "-r",
            &ns,
            "-p",
            "operator:=dds_test",
            "-p",
            "bag_root:=/tmp/gate_test_bags",
        ],
        &[],
    );
    procs.add("teleop_gate", gate);
    let mut peer = Peer::new(ROBOT);
    peer.wait_until("an IDLE heartbeat", STEP, |p| {
        p.phase() == Some(msg::RobotStatus::IDLE)
    });
    peer.wait_until("joint_states", STEP, |p| p.arm_rad.len() == 7);

    // Bad goals: INVALID_GOAL with a message saying what is wrong; nothing runs.
    let bad: [(RunEpisodeGoal, &str); 4] = [
        (goal("no_such_task", 0, 60.0), "unknown task `no_such_task`"),
        (
            goal("square", 0, -1.0),
            "time_limit_s must be finite and > 0",
        ),
        (
            goal("square", 0, f64::NAN),
            "time_limit_s must be finite and > 0",
        ),
        (goal("square", 7, 60.0), "unknown mode 7"),
    ];
    for (g, why) in bad {
        let id = peer.send_goal(g);
        let (status, result) = peer.result(id, STEP);
        assert_eq!(status, GoalStatusEnum::Aborted);
        assert_eq!(result.outcome, RunEpisodeResult::INVALID_GOAL);
        assert!(result.message.contains(why), "{}", result.message);
    }
    assert!(peer.plan_requests.is_empty() && peer.episode_log.is_empty());

    // A HUMAN episode: a planned move, then the human attach, granted by the fake queue.
    peer.plan_replies = [
        PlanReply::MoveThenAttach {
            delta_rad: 0.3,
            duration_s: 1.0,
        },
        PlanReply::NoPlan("test: no plan after the attach".into()),
    ]
    .into();
    let q_start = peer.arm_rad[0];
    let id = peer.send_goal(goal("square", RunEpisodeGoal::HUMAN, 60.0));
    peer.wait_until("episode START", STEP, |p| !p.episode_log.is_empty());
    let start = &peer.episode_log[0];
    assert_eq!(
        (start.event, start.episode_id.as_str(), start.robot.as_str()),
        (msg::EpisodeEvent::START, "robot_0/0000", ROBOT)
    );
    assert_eq!((start.task.as_str(), start.seed), ("square", 3));
    assert_eq!(start.operator, "dds_test");
    // The plan request carries the observed state: 9 joints, the Square objects, empty hand.
    peer.wait_until("a plan request", STEP, |p| !p.plan_requests.is_empty());
    let req = &peer.plan_requests[0];
    assert_eq!((req.task.as_str(), req.robot.name.len()), ("square", 9));
    assert!(req.objects.iter().any(|o| o.name == "square_nut"));
    assert_eq!(req.held_object, "");
    // The arm follows the trajectory: joint 1 reaches start + 0.3 rad.
    peer.wait_until("joint 1 at the trajectory's end", STEP, |p| {
        (p.arm_rad[0] - (q_start + 0.3)).abs() < 0.01
    });
    peer.wait_until("the enqueue", STEP, |p| !p.enqueues.is_empty());
    let enq = &peer.enqueues[0].1;
    assert_eq!((enq.robot.as_str(), enq.action.as_str()), (ROBOT, "attach"));
    assert_eq!(enq.action_args, vec!["square_nut", "square_peg"]);
    assert_eq!(enq.episode_id, "robot_0/0000");
    peer.wait_until("a WAITING_FOR_OPERATOR heartbeat", STEP, |p| {
        p.heartbeat.as_ref().is_some_and(|h| {
            h.phase == msg::RobotStatus::WAITING_FOR_OPERATOR && h.needed_action == "attach"
        })
    });

    // Before the grant, operator twists are not forwarded and the arm stays put.
    let ee_before = peer.ee_m;
    let osc_before = peer.osc_cmds.len();
    peer.pump_for(Duration::from_millis(400), Duration::from_millis(20), |p| {
        p.operator_twist([0.05, 0.0, 0.0], [0.0; 3])
    });
    assert!(
        peer.osc_cmds[osc_before..].iter().all(|(_, t)| !nonzero(t)),
        "a twist was forwarded before the grant"
    );
    assert!(
        dist(ee_before, peer.ee_m) < 2e-3,
        "the arm moved before the grant"
    );

    // The grant: the gate switches to the OSC and forwards the operator's twists.
    peer.set_active(ROBOT);
    peer.wait_until("a HUMAN heartbeat", STEP, |p| {
        p.phase() == Some(msg::RobotStatus::HUMAN)
    });
    procs
        .get("teleop_gate")
        .wait_for_stderr("switch_controller: active: osc_controller", STEP);
    let ee0 = peer.ee_m;
    peer.pump_for(Duration::from_millis(800), Duration::from_millis(20), |p| {
        p.operator_twist([0.05, 0.0, 0.0], [0.0; 3])
    });
    assert!(
        peer.osc_cmds.iter().any(|(_, t)| nonzero(t)),
        "no twist forwarded after the grant"
    );
    let moved = peer.ee_m[0] - ee0[0];
    assert!(
        moved > 0.015,
        "the TCP moved {moved} m along x under teleoperation"
    );

    // Input stops: the gate sends a zero twist within 0.2 s, and the arm halts.
    let stop = Instant::now();
    peer.pump_for(
        Duration::from_millis(600),
        Duration::from_millis(20),
        |_| {},
    );
    let last_nonzero = peer
        .osc_cmds
        .iter()
        .rposition(|(_, t)| nonzero(t))
        .expect("forwarded twists");
    let halt = peer.osc_cmds[last_nonzero + 1..]
        .iter()
        .find(|(_, t)| !nonzero(t))
        .map(|(at, _)| at.saturating_duration_since(stop))
        .expect("a zero twist after the input stopped");
    assert!(halt < Duration::from_millis(200), "halt after {halt:?}");
    let rest = peer.ee_m;
    peer.pump_for(
        Duration::from_millis(300),
        Duration::from_millis(20),
        |_| {},
    );
    assert!(
        dist(rest, peer.ee_m) < 1e-4,
        "the arm kept moving with no operator input"
    );
    // Input resumes: the segment continues.
    peer.pump_for(Duration::from_millis(500), Duration::from_millis(20), |p| {
        p.operator_twist([0.0, 0.05, 0.0], [0.0; 3])
    });
    assert!(
        peer.ee_m[1] - rest[1] > 0.01,
        "no motion after input resumed"
    );
    assert_eq!(peer.phase(), Some(msg::RobotStatus::HUMAN));
    // Twists stamped 2 s ago arrive fresh but are too old on the gate's clock (issue 18:
    // `max_input_age_s` 0.5): dropped, the arm halts as without input. Stamped 50 ms ago,
    // they move it again.
    peer.pump_for(
        Duration::from_millis(300),
        Duration::from_millis(20),
        |_| {},
    );
    let still = peer.ee_m;
    peer.pump_for(Duration::from_millis(500), Duration::from_millis(20), |p| {
        p.operator_twist_aged([0.0, 0.05, 0.0], 2.0)
    });
    assert!(
        dist(still, peer.ee_m) < 1e-4,
        "twists stamped 2 s ago moved the arm {} m",
        dist(still, peer.ee_m)
    );
    procs
        .get("teleop_gate")
        .wait_for_stderr("dropped an operator twist stamped 2.0", STEP);
    peer.pump_for(Duration::from_millis(500), Duration::from_millis(20), |p| {
        p.operator_twist_aged([0.0, 0.05, 0.0], 0.05)
    });
    assert!(
        peer.ee_m[1] - still[1] > 0.01,
        "twists stamped 50 ms ago did not move the arm"
    );

    // "Segment done": release (no demo: the effect does not hold), replan, planner fails.
    peer.segment_done();
    let (status, result) = peer.result(id, STEP);
    assert_eq!(status, GoalStatusEnum::Aborted);
    assert_eq!(
        result.outcome,
        RunEpisodeResult::TAMP_FAILURE,
        "{}",
        result.message
    );
    assert!(
        result.message.contains("test: no plan after the attach"),
        "{}",
        result.message
    );
    assert_eq!(result.episode_id, "robot_0/0000");
    assert_eq!(
        (result.tamp_segments, result.human_segments, result.handoffs),
        (1, 1, 1)
    );
    assert!(result.waiting_duration_s > 0.3, "{result:?}");
    assert!(
        result.human_duration_s > 1.5 && result.tamp_duration_s > 0.9,
        "{result:?}"
    );
    assert!(
        result.human_steps > 20 && result.episode_steps > result.human_steps,
        "{result:?}"
    );
    assert_eq!(
        result.bag_path,
        "/tmp/gate_test_bags/square/robot_0/robot_0-0000"
    );
    assert_eq!(peer.releases.len(), 1);
    assert!(!peer.releases[0].1.demo_completed);
    assert_eq!(
        peer.plan_requests.len(),
        2,
        "replanned after the human segment"
    );
    peer.wait_until("episode END", STEP, |p| p.episode_log.len() == 2);
    let end = &peer.episode_log[1];
    assert_eq!(
        (end.event, end.outcome),
        (msg::EpisodeEvent::END, RunEpisodeResult::TAMP_FAILURE)
    );
    let segs: Vec<(u32, u8, u8, &str, bool)> = peer
        .segment_log
        .iter()
        .map(|(_, s)| {
            (
                s.segment_index,
                s.kind,
                s.event,
                s.action.as_str(),
                s.success,
            )
        })
        .collect();
    use msg::Segment as S;
    assert_eq!(
        segs,
        vec![
            (0, S::TAMP, S::START, "move", false),
            (0, S::TAMP, S::END, "move", true),
            (1, S::HUMAN, S::START, "attach", false),
            (1, S::HUMAN, S::END, "attach", false),
        ]
    );
    assert!(peer
        .segment_log
        .iter()
        .all(|(_, s)| s.episode_id == "robot_0/0000"));
    peer.wait_until("an IDLE heartbeat after the episode", STEP, |p| {
        p.heartbeat
            .as_ref()
            .is_some_and(|h| h.phase == msg::RobotStatus::IDLE && h.episodes_completed == 1)
    });

    // Cancel during the human segment: the robot is stopped and the operator released.
    peer.plan_replies = [PlanReply::MoveThenAttach {
        delta_rad: -0.1,
        duration_s: 0.3,
    }]
    .into();
    peer.grant_on_enqueue = true;
    let mut g = goal("square", RunEpisodeGoal::HUMAN, 60.0);
    g.record = false;
    let id = peer.send_goal(g);
    peer.wait_until("HUMAN in the second episode", STEP, |p| {
        human_started(p, "robot_0/0001")
    });
    peer.pump_for(Duration::from_millis(200), Duration::from_millis(20), |p| {
        p.operator_twist([0.0, 0.0, 0.03], [0.0; 3])
    });
    let n_osc = peer.osc_cmds.len();
    peer.cancel(id);
    let (status, result) = peer.result(id, STEP);
    assert_eq!(status, GoalStatusEnum::Canceled);
    assert_eq!(
        result.outcome,
        RunEpisodeResult::CANCELLED,
        "{}",
        result.message
    );
    assert_eq!(
        (result.episode_id.as_str(), result.bag_path.as_str()),
        ("robot_0/0001", "")
    );
    peer.wait_until("the release after the cancel", STEP, |p| {
        p.releases.len() == 2
    });
    peer.wait_until("the stop twist", STEP, |p| {
        p.osc_cmds[n_osc..].iter().any(|(_, t)| !nonzero(t))
    });
    assert!(peer.active.is_empty(), "the operator is free again");

    // FULL_TELEOP (the conventional baseline): no plan, the operator is asked for `full_teleop`
    // at once; "done" without the goal is a HUMAN_FAILURE.
    let plans_before = peer.plan_requests.len();
    let id = peer.send_goal(goal("square", RunEpisodeGoal::FULL_TELEOP, 60.0));
    peer.wait_until("HUMAN in the FULL_TELEOP episode", STEP, |p| {
        human_started(p, "robot_0/0002")
    });
    let enq = &peer.enqueues[2].1;
    assert_eq!(
        (enq.action.as_str(), enq.action_args.as_slice()),
        ("full_teleop", ["square".to_string()].as_slice())
    );
    peer.wait_until("a heartbeat needing full_teleop", STEP, |p| {
        p.heartbeat
            .as_ref()
            .is_some_and(|h| h.phase == msg::RobotStatus::HUMAN && h.needed_action == "full_teleop")
    });
    peer.segment_done();
    let (_, result) = peer.result(id, STEP);
    assert_eq!(
        result.outcome,
        RunEpisodeResult::HUMAN_FAILURE,
        "{}",
        result.message
    );
    assert_eq!((result.human_segments, result.tamp_segments), (1, 0));
    assert_eq!(
        peer.plan_requests.len(),
        plans_before,
        "FULL_TELEOP does not plan"
    );
    peer.wait_until("the release after FULL_TELEOP", STEP, |p| {
        p.releases.len() == 3
    });

    // The robot's simulator dies mid-human-segment: ROBOT_LOST, the operator is released and
    // the heartbeat says LOST.
    let id = peer.send_goal(goal("square", RunEpisodeGoal::HUMAN, 60.0));
    peer.wait_until("HUMAN in the third episode", STEP, |p| {
        human_started(p, "robot_0/0003")
    });
    drop(procs.take("sim_robot")); // SIGKILL
    let killed = Instant::now();
    let (status, result) = peer.result(id, STEP);
    let lost_after = killed.elapsed();
    assert_eq!(status, GoalStatusEnum::Aborted);
    assert_eq!(
        result.outcome,
        RunEpisodeResult::ROBOT_LOST,
        "{}",
        result.message
    );
    assert!(
        lost_after < Duration::from_secs(2),
        "ROBOT_LOST after {lost_after:?}"
    );
    peer.wait_until("the release after the loss", STEP, |p| {
        p.releases.len() == 4
    });
    peer.wait_until("a LOST heartbeat", STEP, |p| {
        p.phase() == Some(msg::RobotStatus::LOST)
    });

    procs.finish_all();
}

/// With `use_sim_time`, the gate's durations are in simulated time (`/clock`): a 1 s planned
/// move at `time_scale` 4 takes about 0.25 s of wall time but reports about 1 s.
#[test]
fn with_use_sim_time_the_gate_measures_in_simulated_time() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let ns = format!("__ns:=/{ROBOT}");
    let mut procs = Procs::default();
    let sim = NodeProcess::spawn(
        "sim_robot",
        &common::sim_bin(),
        &[
            "--ros-args",
            "-r",
            &ns,
            "-p",
            "time_scale:=4.0",
            "-p",
            "use_sim_time:=true",
        ],
        &[],
    );
    let gate = NodeProcess::spawn(
        "teleop_gate",
        &common::gate_bin(),
        &["--ros-args", "-r", &ns, "-p", "use_sim_time:=true"],
        &[],
    );
    procs.add("sim_robot", sim);
    procs.add("teleop_gate", gate);
    let mut peer = Peer::new(ROBOT);
    peer.grant_on_enqueue = true;
    peer.plan_replies = [
        PlanReply::MoveThenAttach {
            delta_rad: 0.2,
            duration_s: 1.0,
        },
        PlanReply::NoPlan("done".into()),
    ]
    .into();
    peer.wait_until("an IDLE heartbeat", STEP, |p| {
        p.phase() == Some(msg::RobotStatus::IDLE)
    });
    peer.wait_until("joint_states", STEP, |p| p.arm_rad.len() == 7);
    let id = peer.send_goal(goal("square", RunEpisodeGoal::HUMAN, 60.0));
    peer.wait_until("HUMAN", STEP, |p| {
        p.phase() == Some(msg::RobotStatus::HUMAN)
    });
    let tamp_end = peer
        .segment_log
        .iter()
        .find(|(_, s)| s.kind == msg::Segment::TAMP && s.event == msg::Segment::END)
        .map(|(at, _)| *at)
        .expect("the TAMP segment ended");
    let tamp_start = peer.segment_log[0].0;
    let wall_s = tamp_end.duration_since(tamp_start).as_secs_f64();
    peer.segment_done();
    let (_, result) = peer.result(id, STEP);
    assert_eq!(
        result.outcome,
        RunEpisodeResult::TAMP_FAILURE,
        "{}",
        result.message
    );
    // At least the trajectory's 1 s, at most 1 s plus settling, in simulated time; the wall
    // clock saw about a quarter of it.
    assert!(
        (1.0..1.6).contains(&result.tamp_duration_s),
        "TAMP segment took {} s of simulated time",
        result.tamp_duration_s
    );
    assert!(
        wall_s < 0.75 * result.tamp_duration_s,
        "wall {wall_s} s vs simulated {} s",
        result.tamp_duration_s
    );
    // Stamps are simulated time too (the sim's clock starts at 0 with the node).
    peer.wait_until("episode END", STEP, |p| {
        p.episode_log
            .iter()
            .any(|e| e.event == msg::EpisodeEvent::END)
    });
    let end = peer
        .episode_log
        .iter()
        .find(|e| e.event == msg::EpisodeEvent::END)
        .map(|e| f64::from(e.header.stamp.sec))
        .unwrap_or(f64::NAN);
    assert!(
        end < 600.0,
        "episode END stamped {end} s: not simulated time"
    );
    procs.finish_all();
}
