//! Whole episodes of the gate against the in-memory doubles (no DDS): Algorithm 1 end to end.

use teleop_gate::testing::{
    human_action, joint_move, square_like_plan, EffectRegion, FakePlanner, FakeQueue, FakeRobot,
    Harness, PlanResponse, RobotCall, ScriptedOperator,
};
use teleop_gate::{
    Command, Controller, Episode, EpisodeConfig, EpisodeGoal, Event, Literal, Mode, Outcome, Phase,
    Plan, SegmentKind, Source, Twist,
};

const JOINTS: usize = 7;
const START_EE: [f64; 3] = [0.1, 0.0, 1.0];
const PEG: [f64; 3] = [0.2, 0.1, 0.9];
const POT: [f64; 3] = [0.0, -0.1, 1.0];
const GRANT_DELAY_S: f64 = 0.5;

fn attached() -> Literal {
    Literal::new("Attached", &["nut", "peg"])
}

fn lid_on() -> Literal {
    Literal::new("Attached", &["lid", "pot"])
}

fn config() -> EpisodeConfig {
    EpisodeConfig {
        human_timeout_s: 5.0,
        policy_timeout_s: 5.0,
        plan_timeout_s: 2.0,
        ..EpisodeConfig::default()
    }
}

fn harness(mode: Mode, responses: Vec<PlanResponse>, config: EpisodeConfig) -> Harness {
    let goal = EpisodeGoal {
        task: "square".into(),
        mode,
        time_limit_s: 60.0,
    };
    let episode = Episode::new(goal, config, 0.0).expect("valid goal");
    let mut robot = FakeRobot::new(JOINTS, START_EE);
    robot.regions.push(EffectRegion {
        literal: attached(),
        center_m: PEG,
        radius_m: 0.01,
    });
    robot.goal = vec![attached()];
    Harness::new(
        episode,
        robot,
        FakePlanner::new(responses),
        FakeQueue::new(GRANT_DELAY_S),
    )
}

fn square(mode: Mode) -> Harness {
    harness(
        mode,
        vec![PlanResponse::Plan(square_like_plan(JOINTS))],
        config(),
    )
}

fn operator(targets: Vec<[f64; 3]>) -> ScriptedOperator {
    ScriptedOperator::new(targets, Source::Operator)
}

fn switches(h: &Harness) -> Vec<Controller> {
    h.robot
        .log
        .iter()
        .filter_map(|(_, c)| match c {
            RobotCall::Switch(c) => Some(*c),
            _ => None,
        })
        .collect()
}

fn phase_sequence(h: &Harness) -> Vec<Phase> {
    let mut seq: Vec<Phase> = vec![Phase::Planning];
    for (_, p) in &h.phases {
        if seq.last() != Some(p) {
            seq.push(*p);
        }
    }
    seq
}

fn norm(v: [f64; 3]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

#[test]
fn square_with_one_human_attach_succeeds() {
    let mut h = square(Mode::Human);
    let mut op = operator(vec![PEG]);
    let report = h.run(30.0, &mut |t, r, p| op.input(t, r, p)).expect("ends");
    assert_eq!(report.outcome, Outcome::Success, "{}", report.message);
    let s = &report.stats;
    assert_eq!(
        (s.tamp_segments, s.human_segments, s.policy_segments),
        (1, 1, 0)
    );
    assert_eq!((s.handoffs, s.plans_requested), (1, 1));
    assert!((s.waiting_time_s - GRANT_DELAY_S).abs() < 0.02, "{s:?}");
    assert!(s.tamp_time_s > 1.0 && s.human_time_s > 0.3, "{s:?}");
    assert_eq!(
        phase_sequence(&h),
        vec![
            Phase::Planning,
            Phase::Tamp,
            Phase::WaitingForOperator,
            Phase::Human,
            // Algorithm 1 re-observes after the human action; the goal holds.
            Phase::Planning,
            Phase::Done
        ]
    );
    assert_eq!(
        switches(&h),
        vec![Controller::JointPosition, Controller::Osc]
    );
    assert_eq!(h.queue.enqueues.len(), 1);
    assert_eq!(h.queue.enqueues[0].1, "attach(nut, peg)");
    assert_eq!(h.queue.releases.len(), 1);
    assert_eq!(h.queue.release_demos, vec![true], "the attach is a demo");
    assert!(!h.queue.granted);
    // Every action of the plan is reported done, in order, the human attach last.
    let done: Vec<(usize, String)> = h
        .completed
        .iter()
        .map(|(i, id)| (*i, id.name.clone()))
        .collect();
    assert_eq!(
        done,
        vec![
            (0, "move".to_string()),
            (1, "pick".to_string()),
            (2, "move".to_string()),
            (3, "attach".to_string())
        ]
    );
    // The planned motions ran: the arm is at the pre-attach pose and the gripper closed.
    assert!(h.robot.joints_rad.iter().all(|q| (q + 0.2).abs() < 0.03));
    assert!(h
        .robot
        .log
        .iter()
        .any(|(_, c)| *c == RobotCall::Gripper(1.0)));
    // Segments: TAMP then HUMAN, both completed.
    let seg: Vec<(bool, SegmentKind, bool)> = h
        .segments
        .iter()
        .map(|c| match c {
            Command::SegmentStart { kind, .. } => (true, *kind, true),
            Command::SegmentEnd {
                kind, completed, ..
            } => (false, *kind, *completed),
            other => panic!("not a segment command: {other:?}"),
        })
        .collect();
    assert_eq!(
        seg,
        vec![
            (true, SegmentKind::Tamp, true),
            (false, SegmentKind::Tamp, true),
            (true, SegmentKind::Human, true),
            (false, SegmentKind::Human, true),
        ]
    );
    // No operator twist reached the robot before the OSC switch.
    let osc_at = h
        .robot
        .log
        .iter()
        .position(|(_, c)| *c == RobotCall::Switch(Controller::Osc))
        .unwrap();
    assert!(h.robot.log[..osc_at]
        .iter()
        .all(|(_, c)| !matches!(c, RobotCall::Twist(_))));
}

#[test]
fn feedback_reports_phase_and_action() {
    let mut h = square(Mode::Human);
    let mut op = operator(vec![PEG]);
    assert!(
        h.run_until(30.0, &mut |t, r, p| op.input(t, r, p), &mut |h| h
            .episode
            .phase()
            == Phase::Human)
    );
    let fb = h.episode.feedback();
    assert_eq!(fb.phase, Phase::Human);
    assert_eq!(fb.action.as_deref(), Some("attach(nut, peg)"));
    assert_eq!(fb.segment_index, Some(1));
    assert_eq!(fb.stats.tamp_segments, 1);
    assert!(fb.elapsed_s > 1.0);
}

#[test]
fn planner_failure_is_a_tamp_failure() {
    let mut h = harness(
        Mode::Human,
        vec![PlanResponse::Fail("no skeleton found".into())],
        config(),
    );
    let report = h.run(10.0, &mut |_, _, _| Vec::new()).expect("ends");
    assert_eq!(report.outcome, Outcome::TampFailure);
    assert!(report.message.contains("no skeleton found"));
    assert_eq!(report.stats.human_segments, 0);
    assert!(h.queue.enqueues.is_empty());
}

#[test]
fn silent_planner_times_out_as_tamp_failure() {
    let mut h = harness(Mode::Human, vec![PlanResponse::Silent], config());
    let report = h.run(10.0, &mut |_, _, _| Vec::new()).expect("ends");
    assert_eq!(report.outcome, Outcome::TampFailure);
    assert!(report.message.contains("no plan within"));
    assert!(
        (report.duration_s - 2.0).abs() < 0.05,
        "{}",
        report.duration_s
    );
}

#[test]
fn untracked_trajectory_is_a_tamp_failure() {
    let mut h = square(Mode::Human);
    h.robot.frozen_joints = true;
    let report = h.run(10.0, &mut |_, _, _| Vec::new()).expect("ends");
    assert_eq!(report.outcome, Outcome::TampFailure);
    assert!(report.message.contains("not reached"), "{}", report.message);
}

#[test]
fn quiet_operator_halts_the_arm_and_the_segment_resumes() {
    let mut h = square(Mode::Human);
    let mut op = operator(vec![PEG]);
    assert!(
        h.run_until(30.0, &mut |t, r, p| op.input(t, r, p), &mut |h| h
            .episode
            .phase()
            == Phase::Human)
    );
    let quiet_from = h.time_s + 0.2;
    let quiet_to = quiet_from + 1.0;
    op.quiet_s.push((quiet_from, quiet_to));
    let mut input = |t, r: &FakeRobot, p| op.input(t, r, p);
    assert!(h.run_until(30.0, &mut input, &mut |h| h.time_s >= quiet_from + 0.5));
    // Last operator input before the gap, and the first zero twist after it.
    let twists = h.robot.twists();
    let last_moving = twists
        .iter()
        .filter(|(t, tw)| *t < quiet_from && norm(tw.linear_m_per_s) > 0.0)
        .map(|(t, _)| *t)
        .fold(f64::NEG_INFINITY, f64::max);
    let halt = twists
        .iter()
        .find(|(t, tw)| *t > last_moving && *tw == Twist::ZERO)
        .map(|(t, _)| *t)
        .expect("a zero twist after input stopped");
    assert!(
        halt - last_moving <= 0.1 + h.dt_s + 1e-9,
        "halted {:.3} s after the last input",
        halt - last_moving
    );
    assert_eq!(h.robot.current_twist(), Twist::ZERO);
    let parked = h.robot.ee_position_m;
    assert!(h.run_until(30.0, &mut input, &mut |h| h.time_s >= quiet_to - 0.05));
    assert_eq!(
        h.robot.ee_position_m, parked,
        "arm stays halted while quiet"
    );
    assert_eq!(h.episode.phase(), Phase::Human, "segment still open");
    let report = h.run(30.0, &mut input).expect("ends");
    assert_eq!(report.outcome, Outcome::Success, "{}", report.message);
    assert_eq!(report.stats.stale_halts, 1);
    assert_eq!(report.stats.human_segments, 1);
}

#[test]
fn absent_operator_times_out_and_is_released() {
    let mut h = square(Mode::Human);
    let report = h.run(30.0, &mut |_, _, _| Vec::new()).expect("ends");
    assert_eq!(report.outcome, Outcome::HumanTimeout);
    assert_eq!(h.queue.releases.len(), 1);
    assert!(!h.queue.granted);
    assert_eq!(h.robot.current_twist(), Twist::ZERO);
    assert!((report.stats.human_time_s - 5.0).abs() < 0.05);
}

#[test]
fn cancel_mid_human_segment_stops_and_releases() {
    let mut h = square(Mode::Human);
    let mut op = operator(vec![PEG]);
    let mut input = |t, r: &FakeRobot, p| op.input(t, r, p);
    assert!(h.run_until(30.0, &mut input, &mut |h| h.episode.phase() == Phase::Human));
    assert!(h.run_until(30.0, &mut input, &mut |h| norm(
        h.robot.current_twist().linear_m_per_s
    ) > 0.0));
    assert!(h.queue.granted);
    let t = h.time_s;
    h.feed(Event::Cancel { time_s: t });
    let report = h.report.clone().expect("cancel ends the episode at once");
    assert_eq!(report.outcome, Outcome::Cancelled);
    assert_eq!(h.robot.current_twist(), Twist::ZERO, "robot stopped");
    assert_eq!(h.queue.releases, vec![t], "operator released");
    assert_eq!(
        h.queue.release_demos,
        vec![false],
        "a cancelled segment is no demo"
    );
    assert!(
        h.completed.iter().all(|(_, id)| id.name != "attach"),
        "the cancelled attach is not reported done"
    );
    assert!(matches!(
        h.segments.last(),
        Some(Command::SegmentEnd {
            kind: SegmentKind::Human,
            completed: false,
            ..
        })
    ));
    // Later operator input goes nowhere.
    let n = h.robot.log.len();
    h.step(&mut input);
    assert_eq!(h.robot.log.len(), n);
}

#[test]
fn cancel_while_queued_leaves_the_queue() {
    let mut h = square(Mode::Human);
    assert!(
        h.run_until(30.0, &mut |_, _, _| Vec::new(), &mut |h| h.episode.phase()
            == Phase::WaitingForOperator)
    );
    let t = h.time_s;
    h.feed(Event::Cancel { time_s: t });
    assert_eq!(h.report.as_ref().unwrap().outcome, Outcome::Cancelled);
    assert_eq!(h.queue.releases.len(), 1);
}

#[test]
fn robot_that_goes_silent_is_lost_and_the_operator_released() {
    let mut h = square(Mode::Human);
    let mut op = operator(vec![PEG]);
    let mut input = |t, r: &FakeRobot, p| op.input(t, r, p);
    assert!(h.run_until(30.0, &mut input, &mut |h| h.episode.phase() == Phase::Human));
    h.robot.alive = false;
    let died = h.time_s;
    let report = h.run(30.0, &mut input).expect("ends");
    assert_eq!(report.outcome, Outcome::RobotLost);
    assert!(report.duration_s - died <= 1.0 + 2.0 * h.dt_s);
    assert_eq!(h.queue.releases.len(), 1);
}

#[test]
fn explicit_robot_lost_event_ends_the_episode() {
    let mut h = square(Mode::Human);
    assert!(
        h.run_until(30.0, &mut |_, _, _| Vec::new(), &mut |h| h.episode.phase()
            == Phase::Tamp)
    );
    let t = h.time_s;
    h.feed(Event::RobotLost { time_s: t });
    assert_eq!(h.report.as_ref().unwrap().outcome, Outcome::RobotLost);
    assert!(
        h.queue.releases.is_empty(),
        "never queued, nothing to release"
    );
}

#[test]
fn full_teleop_runs_without_planning() {
    let mut h = harness(Mode::FullTeleop, Vec::new(), config());
    let mut op = operator(vec![PEG]);
    let report = h.run(30.0, &mut |t, r, p| op.input(t, r, p)).expect("ends");
    assert_eq!(report.outcome, Outcome::Success, "{}", report.message);
    assert!(h.planner.requests.is_empty());
    assert_eq!(report.stats.tamp_segments, 0);
    assert_eq!(report.stats.human_segments, 1);
    assert_eq!(h.queue.enqueues[0].1, "full_teleop(square)");
    assert_eq!(switches(&h), vec![Controller::Osc]);
}

#[test]
fn full_teleop_done_without_the_goal_is_a_human_failure() {
    let mut h = harness(Mode::FullTeleop, Vec::new(), config());
    let mut op = operator(vec![[0.1, 0.05, 1.0]]);
    op.say_done = true;
    let report = h.run(30.0, &mut |t, r, p| op.input(t, r, p)).expect("ends");
    assert_eq!(report.outcome, Outcome::HumanFailure);
    assert!(report.message.contains("without reaching the goal"));
    assert_eq!(h.queue.releases.len(), 1);
}

#[test]
fn replans_after_the_human_segment() {
    let q0 = vec![0.0; JOINTS];
    let q1 = vec![0.2; JOINTS];
    let plan1 = Plan {
        actions: vec![
            joint_move("move", &["q0", "q1"], &q0, &q1, 0.3, None),
            human_action("attach", &["nut", "peg"], vec![attached()]),
            // Never reached: Algorithm 1 breaks out of the plan after a human action.
            joint_move("move", &["q1", "q0"], &q1, &q0, 0.3, None),
        ],
    };
    let plan2 = Plan {
        actions: vec![
            joint_move("move", &["q1", "q0"], &q1, &q0, 0.3, None),
            human_action("attach", &["lid", "pot"], vec![lid_on()]),
        ],
    };
    let mut h = harness(
        Mode::Human,
        vec![PlanResponse::Plan(plan1), PlanResponse::Plan(plan2)],
        config(),
    );
    h.robot.regions.push(EffectRegion {
        literal: lid_on(),
        center_m: POT,
        radius_m: 0.01,
    });
    h.robot.goal = vec![attached(), lid_on()];
    let mut op = operator(vec![PEG, POT]);
    let report = h.run(60.0, &mut |t, r, p| op.input(t, r, p)).expect("ends");
    assert_eq!(report.outcome, Outcome::Success, "{}", report.message);
    assert_eq!(h.planner.requests.len(), 2);
    assert!(!h.planner.requests[0].2.contains(&attached()));
    assert!(
        h.planner.requests[1].2.contains(&attached()),
        "replanned from the observed state"
    );
    let s = &report.stats;
    assert_eq!((s.tamp_segments, s.human_segments, s.handoffs), (2, 2, 2));
    assert_eq!(h.queue.releases.len(), 2);
    assert_eq!(
        switches(&h),
        vec![
            Controller::JointPosition,
            Controller::Osc,
            Controller::JointPosition,
            Controller::Osc
        ]
    );
    assert_eq!(h.robot.joints_rad, q0, "second plan's move ran");
}

#[test]
fn operator_segment_done_ends_the_segment_and_replans() {
    // The effect never appears (no region), the operator says done; the gate replans, and the
    // planner (out of scripted plans) fails: a TAMP failure, not a human one.
    let mut h = square(Mode::Human);
    h.robot.regions.clear();
    let mut op = operator(vec![PEG]);
    op.say_done = true;
    let report = h.run(30.0, &mut |t, r, p| op.input(t, r, p)).expect("ends");
    assert_eq!(report.outcome, Outcome::TampFailure);
    assert_eq!(report.stats.human_segments, 1);
    assert_eq!(h.planner.requests.len(), 2);
    assert!(h.segments.iter().any(|c| matches!(
        c,
        Command::SegmentEnd {
            kind: SegmentKind::Human,
            completed: false,
            ..
        }
    )));
}

#[test]
fn nan_and_wrong_source_commands_are_dropped() {
    let mut h = square(Mode::Human);
    let mut op = operator(vec![PEG]);
    let mut input = |t, r: &FakeRobot, p| op.input(t, r, p);
    // During TAMP, operator input is not forwarded.
    assert!(h.run_until(30.0, &mut input, &mut |h| h.episode.phase() == Phase::Tamp));
    let t = h.time_s;
    let n = h.robot.twists().len();
    h.feed(Event::Twist {
        time_s: t,
        source: Source::Operator,
        twist: Twist::new([0.1, 0.0, 0.0], [0.0; 3]),
    });
    assert_eq!(h.robot.twists().len(), n);
    assert!(h.run_until(30.0, &mut input, &mut |h| h.episode.phase() == Phase::Human));
    let n = h.robot.twists().len();
    let grippers = |h: &Harness| {
        h.robot
            .log
            .iter()
            .filter(|(_, c)| matches!(c, RobotCall::Gripper(_)))
            .count()
    };
    let g = grippers(&h);
    let dropped = h.episode.feedback().stats.dropped_commands;
    let t = h.time_s;
    for twist in [
        Twist::new([f64::NAN, 0.0, 0.0], [0.0; 3]),
        Twist::new([0.0; 3], [0.0, 0.0, f64::INFINITY]),
    ] {
        h.feed(Event::Twist {
            time_s: t,
            source: Source::Operator,
            twist,
        });
    }
    h.feed(Event::Gripper {
        time_s: t,
        source: Source::Operator,
        value: f64::NAN,
    });
    // The policy does not control the robot in HUMAN mode.
    h.feed(Event::Twist {
        time_s: t,
        source: Source::Policy,
        twist: Twist::new([0.1, 0.0, 0.0], [0.0; 3]),
    });
    assert_eq!(h.robot.twists().len(), n, "nothing forwarded");
    assert_eq!(grippers(&h), g);
    assert_eq!(h.episode.feedback().stats.dropped_commands, dropped + 4);
    // A valid gripper command goes through, clamped.
    h.feed(Event::Gripper {
        time_s: t,
        source: Source::Operator,
        value: 2.0,
    });
    assert_eq!(h.robot.log.last().unwrap().1, RobotCall::Gripper(1.0));
    let report = h.run(30.0, &mut input).expect("ends");
    assert_eq!(report.outcome, Outcome::Success);
}

#[test]
fn workspace_box_and_speed_limits_hold() {
    let mut h = square(Mode::Human);
    let limits = EpisodeConfig::default().safety;
    // The operator pushes hard, down through the table and out along +x.
    let mut op = operator(vec![[0.9, 0.0, 0.4]]);
    op.gain_per_s = 50.0;
    let report = h.run(30.0, &mut |t, r, p| op.input(t, r, p)).expect("ends");
    assert_eq!(report.outcome, Outcome::HumanTimeout);
    let ee = h.robot.ee_position_m;
    assert!(
        (ee[2] - limits.workspace.min_m[2]).abs() < 1e-6,
        "held at the floor: {ee:?}"
    );
    assert!(
        (ee[0] - limits.workspace.max_m[0]).abs() < 1e-6,
        "held at the x face: {ee:?}"
    );
    for (_, tw) in h.robot.twists() {
        assert!(norm(tw.linear_m_per_s) <= limits.max_linear_speed_m_per_s + 1e-12);
    }
}

#[test]
fn policy_mode_uses_the_policy_not_the_queue() {
    let mut h = square(Mode::Policy);
    let mut policy = ScriptedOperator::new(vec![PEG], Source::Policy);
    let mut human = operator(vec![[0.5, 0.5, 1.4]]);
    let report = h
        .run(30.0, &mut |t, r, p| {
            let mut e = human.input(t, r, p);
            e.extend(policy.input(t, r, p));
            e
        })
        .expect("ends");
    assert_eq!(report.outcome, Outcome::Success, "{}", report.message);
    assert!(h.queue.enqueues.is_empty());
    assert_eq!(h.policy.started, vec!["attach(nut, peg)".to_string()]);
    assert_eq!(h.policy.stops, 1);
    assert!(!h.policy.running);
    assert_eq!(report.stats.policy_segments, 1);
    assert_eq!(report.stats.human_segments, 0);
    assert!(phase_sequence(&h).contains(&Phase::Policy));
}

#[test]
fn full_policy_does_the_whole_task_without_planning_or_the_queue() {
    let mut h = harness(Mode::FullPolicy, Vec::new(), config());
    let mut policy = ScriptedOperator::new(vec![PEG], Source::Policy);
    let report = h
        .run(30.0, &mut |t, r, p| policy.input(t, r, p))
        .expect("ends");
    assert_eq!(report.outcome, Outcome::Success, "{}", report.message);
    assert!(h.planner.requests.is_empty());
    assert!(h.queue.enqueues.is_empty());
    assert_eq!(h.policy.started, vec!["full_teleop(square)".to_string()]);
    assert_eq!(report.stats.policy_segments, 1);
    assert_eq!(report.stats.tamp_segments, 0);
    assert_eq!(switches(&h), vec![Controller::Osc]);
}

#[test]
fn idle_policy_is_a_policy_failure() {
    let mut h = square(Mode::Policy);
    let report = h.run(30.0, &mut |_, _, _| Vec::new()).expect("ends");
    assert_eq!(report.outcome, Outcome::PolicyFailure);
    assert_eq!(h.policy.stops, 1);
}

#[test]
fn time_limit_ends_the_episode() {
    let goal = EpisodeGoal {
        task: "square".into(),
        mode: Mode::Human,
        time_limit_s: 1.5,
    };
    let mut h = square(Mode::Human);
    h.episode = Episode::new(goal, config(), 0.0).unwrap();
    let report = h.run(30.0, &mut |_, _, _| Vec::new()).expect("ends");
    assert_eq!(report.outcome, Outcome::TimeLimit);
    assert!((report.duration_s - 1.5).abs() < 0.02);
}

#[test]
fn goal_already_satisfied_succeeds_without_planning() {
    let mut h = square(Mode::Human);
    h.robot.literals.push(attached());
    let report = h.run(5.0, &mut |_, _, _| Vec::new()).expect("ends");
    assert_eq!(report.outcome, Outcome::Success);
    assert!(h.planner.requests.is_empty());
}

#[test]
fn late_twists_are_dropped_and_repeated_grants_ignored() {
    let mut h = square(Mode::Human);
    let mut op = operator(vec![PEG]);
    let mut input = |t, r: &FakeRobot, p| op.input(t, r, p);
    assert!(h.run_until(30.0, &mut input, &mut |h| h.episode.phase() == Phase::Human));
    let n = h.robot.twists().len();
    let t = h.time_s;
    // Stamped 0.2 s ago: stale on arrival.
    h.feed(Event::Twist {
        time_s: t - 0.2,
        source: Source::Operator,
        twist: Twist::new([0.1, 0.0, 0.0], [0.0; 3]),
    });
    assert_eq!(h.robot.twists().len(), n);
    // Within the limit: forwarded.
    h.feed(Event::Twist {
        time_s: t - 0.05,
        source: Source::Operator,
        twist: Twist::new([0.1, 0.0, 0.0], [0.0; 3]),
    });
    assert_eq!(h.robot.twists().len(), n + 1);
    // A repeated grant while in control changes nothing.
    h.feed(Event::OperatorGranted { time_s: t });
    assert!(h.queue.releases.is_empty());
    assert_eq!(h.episode.phase(), Phase::Human);
}

#[test]
fn unsolicited_grant_is_given_back() {
    let mut h = square(Mode::Human);
    assert!(
        h.run_until(30.0, &mut |_, _, _| Vec::new(), &mut |h| h.episode.phase()
            == Phase::Tamp)
    );
    let t = h.time_s;
    h.feed(Event::OperatorGranted { time_s: t });
    assert_eq!(h.queue.releases, vec![t]);
    assert_eq!(h.episode.phase(), Phase::Tamp);
}

#[test]
fn queue_rejection_while_waiting_is_a_queue_failure() {
    let mut h = square(Mode::Human);
    assert!(
        h.run_until(30.0, &mut |_, _, _| Vec::new(), &mut |h| h.episode.phase()
            == Phase::WaitingForOperator)
    );
    let t = h.time_s;
    h.feed(Event::QueueRejected {
        time_s: t,
        reason: "robot unknown".into(),
    });
    let report = h.report.clone().unwrap();
    assert_eq!(report.outcome, Outcome::QueueFailure);
    assert!(report.message.contains("robot unknown"));
}

#[test]
fn cancel_during_tamp_holds_the_measured_joints() {
    let mut h = square(Mode::Human);
    assert!(
        h.run_until(30.0, &mut |_, _, _| Vec::new(), &mut |h| h.time_s > 0.3
            && h.episode.phase() == Phase::Tamp)
    );
    let fb = h.episode.feedback();
    assert_eq!(fb.action.as_deref(), Some("move(q0, q_grasp)"));
    assert!(fb.segment_elapsed_s.is_some_and(|s| s > 0.2));
    let measured = h.robot.joints_rad.clone();
    let t = h.time_s;
    h.feed(Event::Cancel { time_s: t });
    assert_eq!(h.report.as_ref().unwrap().outcome, Outcome::Cancelled);
    assert_eq!(
        h.robot.log.last().unwrap().1,
        RobotCall::Joints(measured.clone())
    );
    h.robot.step(0.5);
    assert_eq!(h.robot.joints_rad, measured, "the arm stays where it was");
    assert!(h.queue.releases.is_empty());
}

/// A Square-like plan whose human `attach` has the domain's `Empty` among its effects, and a
/// goal the attach alone does not satisfy (as the Tool Hang frame insertion), so the segment
/// ends on the effects and the gate replans (here: the planner then fails, which ends it).
fn attach_then_more() -> Harness {
    let mut plan = square_like_plan(JOINTS);
    if let Some(a) = plan.actions.last_mut() {
        *a = human_action(
            "attach",
            &["nut", "peg"],
            vec![attached(), Literal::new("Empty", &[])],
        );
    }
    let mut h = harness(
        Mode::Human,
        vec![
            PlanResponse::Plan(plan),
            PlanResponse::Fail("replan".into()),
        ],
        config(),
    );
    h.robot.goal = vec![attached(), lid_on()];
    h
}

fn grippers(h: &Harness) -> Vec<(f64, f64)> {
    h.robot
        .log
        .iter()
        .filter_map(|(t, c)| match c {
            RobotCall::Gripper(g) => Some((*t, *g)),
            _ => None,
        })
        .collect()
}

#[test]
fn human_attach_ends_only_once_the_operator_lets_go() {
    // Regression: the Tool Hang frame's `Attached` holds while the operator still holds it;
    // the gate ended the segment there and handed the operator to the next robot mid-motion.
    let mut h = attach_then_more();
    let mut op = operator(vec![PEG]);
    let mut release_at_s = None;
    let report = h
        .run(30.0, &mut |t, r, p| {
            let mut ev = op.input(t, r, p);
            if p == Phase::Human {
                let at_peg = r.literals.contains(&attached());
                // Hold on for a second at the peg, then open.
                let t_release = *release_at_s.get_or_insert(f64::INFINITY);
                if at_peg && t_release.is_infinite() {
                    release_at_s = Some(t + 1.0);
                }
                let value = if t >= release_at_s.unwrap_or(f64::INFINITY) {
                    -1.0
                } else {
                    1.0
                };
                ev.push(Event::Gripper {
                    time_s: t,
                    source: Source::Operator,
                    value,
                });
            }
            ev
        })
        .expect("ends");
    assert_eq!(report.outcome, Outcome::TampFailure, "{}", report.message);
    let t_release = release_at_s.expect("the operator reached the peg");
    let end = h
        .segments
        .iter()
        .find_map(|c| match c {
            Command::SegmentEnd {
                kind: SegmentKind::Human,
                time_s,
                completed,
                ..
            } => Some((*time_s, *completed)),
            _ => None,
        })
        .expect("a human segment ended");
    assert!(end.1, "the attach is complete");
    assert!(
        end.0 >= t_release,
        "the segment ended at {} s, before the operator let go at {t_release} s",
        end.0
    );
    assert!(end.0 < t_release + 0.2, "ended late: {} s", end.0);
    assert_eq!(h.queue.release_demos, vec![true]);
    assert_eq!(
        report.stats.plans_requested, 2,
        "replanned after the attach"
    );
}

#[test]
fn an_operator_gripper_command_left_from_the_previous_robot_is_not_applied() {
    // The operator just let go on another robot: its device still says "open" when this
    // robot, holding the nut since its pick, is granted. Soft take-over: ignored until the
    // operator's command agrees (closed); then followed.
    let mut h = attach_then_more();
    let mut granted_at_s = None;
    let report = h
        .run(30.0, &mut |t, r, p| {
            if p != Phase::Human {
                return Vec::new();
            }
            let t0 = *granted_at_s.get_or_insert(t);
            let value = match t - t0 {
                dt if dt < 0.3 => -1.0, // left over from the previous robot
                dt if dt < 0.6 => 1.0,  // the operator takes over
                _ => -1.0,              // and lets go
            };
            let _ = r;
            vec![Event::Gripper {
                time_s: t,
                source: Source::Operator,
                value,
            }]
        })
        .expect("ends");
    let t0 = granted_at_s.expect("granted");
    let after_grant: Vec<(f64, f64)> = grippers(&h).into_iter().filter(|(t, _)| *t >= t0).collect();
    let first = after_grant
        .first()
        .copied()
        .expect("commands were forwarded");
    assert_eq!(
        first.1, 1.0,
        "the left-over open was applied: {after_grant:?}"
    );
    assert!(first.0 >= t0 + 0.29, "{after_grant:?}");
    assert!(
        after_grant
            .iter()
            .any(|(t, g)| *g == -1.0 && *t >= t0 + 0.6),
        "the operator's later open was not followed: {after_grant:?}"
    );
    assert!(report.stats.dropped_commands >= 5, "{:?}", report.stats);
    // Nut never dropped on the way in: no open command between the pick and the take-over.
    let pick_close = grippers(&h)
        .iter()
        .position(|(_, g)| *g == 1.0)
        .expect("the pick closed the gripper");
    assert!(grippers(&h)[pick_close..]
        .iter()
        .take_while(|(t, _)| *t < t0 + 0.6)
        .all(|(_, g)| *g == 1.0));
}

#[test]
fn a_policy_is_not_subject_to_the_operator_take_over() {
    let mut h = attach_then_more();
    h.episode = Episode::new(
        EpisodeGoal {
            task: "square".into(),
            mode: Mode::Policy,
            time_limit_s: 60.0,
        },
        config(),
        0.0,
    )
    .expect("valid goal");
    let mut policy_at_s = None;
    h.run(30.0, &mut |t, _, p| {
        if p != Phase::Policy {
            return Vec::new();
        }
        policy_at_s.get_or_insert(t);
        vec![Event::Gripper {
            time_s: t,
            source: Source::Policy,
            value: -1.0,
        }]
    })
    .expect("ends");
    let t0 = policy_at_s.expect("the policy ran");
    let first = grippers(&h).into_iter().find(|(t, _)| *t >= t0);
    assert_eq!(first.map(|(_, g)| g), Some(-1.0));
}
