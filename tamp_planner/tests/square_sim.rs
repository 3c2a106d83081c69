//! A Square plan executed open loop on the simulator (sim_robot's library, no DDS), as the
//! teleop gate executes it: each trajectory point sent on the joint position controller once
//! per control step, then the gripper command, then waiting for the fingers. At the human
//! action the nut must be held by the simulated fingers at the planned pre-attach pose above
//! the peg.

use hitl_core::se3::pose_distance;
use sim_robot::{NoiseLevel, SimConfig, Simulator};
use tamp_planner::tamp::validate::validate_plan;
use tamp_planner::tamp::{
    GripperAfter, HeldObject, Observation, PlanOptions, PlanStatus, TampPlanner, Value,
};
use tamp_symbolic::Arg;

/// The observation a gate would send: joint state, ground-truth objects in the base frame.
fn observe(sim: &Simulator) -> Observation {
    let js = sim.joint_state();
    let mut arm_q = [0.0; 7];
    arm_q.copy_from_slice(&js.position[..7]);
    Observation {
        arm_q,
        finger_m: js.position[7],
        objects: sim
            .objects(false)
            .into_iter()
            .map(|o| (o.name, o.pose_in_base))
            .collect(),
        held: None,
        joints: Default::default(),
        attached: Vec::new(),
    }
}

fn run_square(seed: u64) {
    let mut sim = Simulator::builtin(SimConfig::default(), "square", seed, NoiseLevel::None)
        .expect("square loads");
    // Let the scene settle as a gate would before planning.
    for _ in 0..5 {
        sim.step();
    }
    let planner = TampPlanner::new(None).unwrap();
    let task = planner.task("square").unwrap();
    let obs = observe(&sim);
    let plan = planner
        .plan(
            "square",
            &obs,
            &PlanOptions {
                seed,
                time_budget_s: 5.0,
                ..PlanOptions::default()
            },
        )
        .unwrap();
    assert_eq!(plan.status, PlanStatus::Solved, "{}", plan.message);
    assert!(plan.used_default_constraints);
    validate_plan(&planner, &task, &obs, &plan).expect("valid plan");
    let names: Vec<&str> = plan.steps.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["move", "pick", "move-holding", "attach"]);
    let sol = plan.solution.as_ref().unwrap();
    let pre_attach = match &sol.actions[3].args[2] {
        Arg::Value {
            value: Value::Pose(p),
            ..
        } => p.pose,
        other => panic!("pre-attach pose {other:?}"),
    };
    let nut = sim.world().object_index("square_nut").unwrap();
    for step in &plan.steps {
        if step.is_human {
            assert!(step.replan_after);
            assert!(step.trajectory.is_none());
            break;
        }
        if let Some(t) = &step.trajectory {
            assert_eq!(t.joint_names, hitl_core::panda::ARM_JOINTS);
            for p in &t.points {
                sim.command_joint_positions(&p.positions).unwrap();
                let r = sim.step();
                assert!(
                    r.arm_blocked_by.is_none(),
                    "{} blocked by {:?} at t = {:.2} s",
                    step.name,
                    r.arm_blocked_by,
                    p.time_from_start_s
                );
            }
        }
        let command = match step.gripper_after {
            GripperAfter::Unchanged => None,
            GripperAfter::Open => Some(-1.0),
            GripperAfter::Close => Some(1.0),
        };
        if let Some(c) = command {
            sim.command_gripper(&[c]).unwrap();
            // Wait for the fingers to stop (at most 2 s).
            let mut last = sim.joint_state().position[7];
            for _ in 0..40 {
                sim.step();
                let f = sim.joint_state().position[7];
                if (f - last).abs() < 1e-6 {
                    break;
                }
                last = f;
            }
        }
        if step.name == "pick" {
            let g = sim.world().held().expect("the fingers grasp the nut");
            assert_eq!(g.object, nut);
        }
    }
    let g = sim
        .world()
        .held()
        .expect("the nut is still held at the human action");
    assert_eq!(g.object, nut);
    let base_inv = task.robot_base.pose().inverse();
    let nut_in_base = base_inv * sim.world().object_pose(nut);
    let d = pose_distance(&nut_in_base, &pre_attach);
    assert!(
        d.position_m < 0.005 && d.angle_rad < 0.05,
        "nut {:.4} m / {:.3} rad from the planned pre-attach pose",
        d.position_m,
        d.angle_rad
    );
    // Above the peg, aligned within the goal's tolerance in xy, not yet attached.
    let peg = base_inv
        * sim
            .world()
            .object_pose(sim.world().object_index("square_peg").unwrap());
    let dxy = (nut_in_base.translation.vector - peg.translation.vector)
        .xy()
        .norm();
    assert!(dxy < 0.005, "nut {dxy:.4} m off the peg axis");
    assert!(nut_in_base.translation.z > peg.translation.z + 0.1);
    let status = sim.task_status().unwrap();
    assert!(!status.report.success);
    // Replanning from this state (nut held) keeps the human action next.
    let mut obs2 = observe(&sim);
    obs2.held = Some(HeldObject {
        object: "square_nut".into(),
        grasp: sim.ee_pose_in_base().inverse() * nut_in_base,
    });
    obs2.objects.remove("square_nut");
    let replan = planner
        .plan(
            "square",
            &obs2,
            &PlanOptions {
                seed,
                ..PlanOptions::default()
            },
        )
        .unwrap();
    assert_eq!(replan.status, PlanStatus::Solved, "{}", replan.message);
    // The held grasp is an attach grasp: no re-grasp, at most a short carry, then the human.
    let names: Vec<&str> = replan.steps.iter().map(|s| s.name.as_str()).collect();
    assert!(
        names == ["attach"] || names == ["move-holding", "attach"],
        "{names:?}"
    );
}

/// Executes the plan of `task` up to its first human action; returns the simulator, the
/// held object's index and its planned pre-attach pose (base frame).
fn execute_until_human(task: &str, seed: u64) -> (Simulator, usize, hitl_core::se3::Pose) {
    let mut sim = Simulator::builtin(SimConfig::default(), task, seed, NoiseLevel::None).unwrap();
    for _ in 0..5 {
        sim.step();
    }
    let planner = TampPlanner::new(None).unwrap();
    let t = planner.task(task).unwrap();
    let obs = observe(&sim);
    let plan = planner
        .plan(
            task,
            &obs,
            &PlanOptions {
                seed,
                time_budget_s: 5.0,
                ..PlanOptions::default()
            },
        )
        .unwrap();
    assert_eq!(plan.status, PlanStatus::Solved, "{}", plan.message);
    validate_plan(&planner, &t, &obs, &plan).expect("valid plan");
    let sol = plan.solution.as_ref().unwrap();
    let human = sol
        .actions
        .iter()
        .position(|a| a.human)
        .expect("a human action");
    let (object, pre_attach) = match (&sol.actions[human].args[0], &sol.actions[human].args[2]) {
        (
            Arg::Named(o),
            Arg::Value {
                value: Value::Pose(p),
                ..
            },
        ) => (o.clone(), p.pose),
        other => panic!("attach args {other:?}"),
    };
    execute_plan_until_human(&mut sim, &plan, task, GripperWait::FingersSettle);
    let i = sim.world().object_index(&object).unwrap();
    (sim, i, pre_attach)
}

fn held_at_pre_attach(task: &str, seed: u64) {
    let (sim, object, pre_attach) = execute_until_human(task, seed);
    assert_eq!(
        sim.world().held().map(|g| g.object),
        Some(object),
        "{task}: held"
    );
    let base_inv = sim.task().robot_base.pose().inverse();
    let d = pose_distance(&(base_inv * sim.world().object_pose(object)), &pre_attach);
    assert!(d.position_m < 0.005 && d.angle_rad < 0.05, "{task}: {d:?}");
    assert!(!sim.task_status().unwrap().report.success);
}

#[test]
fn coffee_and_stack_three_plans_carry_the_object_to_its_pre_attach_pose_on_the_simulator() {
    held_at_pre_attach("coffee", 2);
    held_at_pre_attach("stack_three", 1);
}

#[test]
fn three_piece_and_tool_hang_plans_carry_the_object_to_its_pre_attach_pose_on_the_simulator() {
    held_at_pre_attach("three_piece_assembly", 1);
    held_at_pre_attach("tool_hang", 1);
}

#[test]
fn square_plan_executes_on_the_simulator_seed_0() {
    run_square(0);
}

#[test]
fn square_plan_executes_on_the_simulator_seed_7() {
    run_square(7);
}

/// The scripted operator's `attach` from where the plan hands over (the planner's pre-attach
/// pose with the planner's grasp), as the fleet harness runs it.
fn operator_after_handoff(
    task: &str,
    seed: u64,
    max_steps: u64,
) -> (sim_robot::operator::trial::TrialResult, [f64; 7]) {
    use sim_robot::operator::trial::run_trial;
    use sim_robot::operator::{HumanModel, NeededAction, ScriptedOperator};
    let (mut sim, _, _) = execute_until_human(task, seed);
    let mut q = [0.0; 7];
    q.copy_from_slice(&sim.joint_state().position[..7]);
    let def = sim.task().clone();
    let goal = def
        .attachments()
        .into_iter()
        .next()
        .expect("an attach goal");
    let mut human = ScriptedOperator::new(def, HumanModel::default(), seed).unwrap();
    let r = run_trial(
        &mut sim,
        &mut human,
        NeededAction::Attach,
        Some((goal.0.as_str(), goal.1.as_str())),
        max_steps,
    )
    .unwrap();
    (r, q)
}

/// Regression: Square hand-offs whose IK put joint 2 within 0.003-0.12 rad of its limit (seeds
/// 200 and 203) blocked the operator's descent onto the peg on every try (the OSC cannot move
/// the hand through a joint limit), so the fleet harness saw 120 s human timeouts. The hand-off
/// configuration now keeps `HANDOFF_LIMIT_MARGIN_RAD` from every limit, and the scripted
/// operator inserts the nut in a human-sized number of steps.
#[test]
fn square_handoffs_keep_off_joint_limits_and_the_operator_inserts_the_nut() {
    let sim = Simulator::builtin(SimConfig::default(), "square", 0, NoiseLevel::None).unwrap();
    let bounds =
        tamp_planner::motion::space::JointBounds::from_chain(&sim.world().panda().arm).unwrap();
    let margin = tamp_planner::tamp::streams::HANDOFF_LIMIT_MARGIN_RAD;
    for seed in [200, 203] {
        let (r, q) = operator_after_handoff("square", seed, 400);
        for (j, v) in q.iter().enumerate() {
            assert!(
                *v >= bounds.lower[j] + margin - 1e-3 && *v <= bounds.upper[j] - margin + 1e-3,
                "seed {seed}: joint {} at {v} rad is within {margin} rad of a limit",
                j + 1
            );
        }
        assert!(r.success, "seed {seed}: {r:?}");
        let steps = r.effect_steps.unwrap();
        assert!(steps < 150, "seed {seed}: {steps} steps to insert");
    }
}

/// Regression (fleet harness, Tool Hang Broad seed 400): the scripted operator inserted the
/// frame a quarter turn away from the hand-off's turn (it preferred a less cramped wrist), so
/// the replan after the insertion found no tool hand-off within 2 s (seeds 400, 403: TAMP had
/// handed the frame over at the one turn from which the tool's is reachable). In `attach` the
/// operator now keeps TAMP's turn; the replan solves.
#[test]
fn tool_hang_broad_operator_inserts_the_frame_at_the_handed_over_turn() {
    for seed in [400u64, 403] {
        let (inserted, plan) = tool_hang_replan_after_frame("tool_hang_broad", seed);
        assert!(inserted.is_some(), "seed {seed}: frame not inserted");
        let plan = plan.unwrap_or_else(|e| panic!("seed {seed}: replan refused: {e}"));
        assert_eq!(
            plan.status,
            PlanStatus::Solved,
            "seed {seed}: {}",
            plan.message
        );
    }
}

/// Regression: Coffee's default attach grasps held the pod with the finger tips 29 mm under
/// its top, so the fingers met the holder's rim with the pod only 1.7 cm in; the scripted
/// operator (like a person) lets go with it about 3.4 cm in, took each stop for a blocked
/// insertion and backed off, and every HITL Coffee episode through the fleet harness ended
/// in a 120 s human timeout. Default attach grasps now let the object go furthest into its
/// target (a shallow grip of the pod's upper part).
#[test]
fn coffee_handoffs_let_the_operator_insert_the_pod_and_close_the_lid() {
    for seed in [200, 201] {
        let (r, _) = operator_after_handoff("coffee", seed, 1200);
        assert!(r.success, "seed {seed}: {r:?}");
        assert!(r.stats.blocked <= 2, "seed {seed}: {r:?}");
    }
}

/// Sweep of the operator's `attach` after the planner's hand-off (task `TAMP_SWEEP_TASK`,
/// default square) for `TAMP_SWEEP_SEEDS` seeds (default 20) from seed 200; prints each trial
/// and the mean.
#[test]
#[ignore = "a sweep: run with --run-ignored all and look at the printed figures"]
fn sweep_operator_after_handoff_square() {
    let n: u64 = std::env::var("TAMP_SWEEP_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let task = std::env::var("TAMP_SWEEP_TASK").unwrap_or_else(|_| "square".into());
    let mut steps = Vec::new();
    for seed in 200..200 + n {
        let (r, _) = operator_after_handoff(&task, seed, 2400);
        eprintln!(
            "seed {seed}: success {} effect {:?} done {:?} stats {:?}",
            r.success, r.effect_steps, r.done_steps, r.stats
        );
        steps.extend(r.effect_steps.filter(|_| r.success));
    }
    let mean = steps.iter().sum::<u64>() as f64 / steps.len().max(1) as f64;
    eprintln!(
        "{} of {n} inserted, mean {mean:.1} steps to the effect",
        steps.len()
    );
}

/// Steps `sim` with `human` (already handed the robot, OSC active) until `done` holds for an
/// observation, at most `max_steps`; the control steps taken (`None`: never).
fn run_human_until(
    sim: &mut Simulator,
    human: &mut sim_robot::operator::ScriptedOperator,
    max_steps: u64,
    done: impl Fn(&sim_robot::operator::Observation, &sim_robot::operator::ScriptedOperator) -> bool,
) -> Option<u64> {
    for step in 0..max_steps {
        let o = sim_robot::operator::trial::observe(sim).unwrap();
        if done(&o, human) {
            return Some(step);
        }
        let cmd = human.step(&o);
        let t = sim.time_s();
        sim.command_twist(&cmd.twist, t).unwrap();
        sim.command_gripper(&[cmd.gripper]).unwrap();
        sim.step();
    }
    None
}

/// Tool Hang (`task`: or its Broad variant) through the first human action: the plan of seed
/// `seed` executed, the scripted operator inserting the frame into the stand until
/// `Attached(frame, stand)` holds, while the fingers still hold the frame (where the gate
/// ended the segment before it also waited for `Empty`; still what a replan sees after an
/// operator's `segment_done` with the hand closed), then the replan the gate sends (seed + 1,
/// `Attached(frame, stand)` from the task state).
/// Returns the operator's steps to the insertion (`None`: not inserted in 2400 steps, the
/// gate's 120 s) and the replan.
fn tool_hang_replan_after_frame(
    task: &str,
    seed: u64,
) -> (
    Option<u64>,
    Result<tamp_planner::tamp::TaskPlan, tamp_planner::tamp::RequestError>,
) {
    use sim_robot::operator::trial::use_osc;
    use sim_robot::operator::{HumanModel, NeededAction, ScriptedOperator};
    let (mut sim, _, _) = execute_until_human(task, seed);
    let def = sim.task().clone();
    let mut human = ScriptedOperator::new(def, HumanModel::default(), seed).unwrap();
    use_osc(&mut sim).unwrap();
    human.hand_off(NeededAction::Attach, sim.time_s());
    let inserted = run_human_until(&mut sim, &mut human, 2400, |o, _| {
        o.holding.iter().any(|l| l == "Attached(frame, stand)")
    });
    let mut obs = observe(&sim);
    obs.attached = sim
        .task_status()
        .unwrap()
        .holding()
        .into_iter()
        .filter_map(|l| {
            let (a, b) = l
                .strip_prefix("Attached(")?
                .strip_suffix(')')?
                .split_once(", ")?;
            Some((a.to_string(), b.to_string()))
        })
        .collect();
    let planner = TampPlanner::new(None).unwrap();
    let plan = planner.plan(
        task,
        &obs,
        &PlanOptions {
            seed: seed + 1,
            ..PlanOptions::default()
        },
    );
    if let Ok(p) = &plan {
        execute_plan_until_human(&mut sim, p, &format!("seed {seed}"), GripperWait::Steps40);
    }
    (inserted, plan)
}

/// Regression (fleet harness, Tool Hang seed 200): every replan after the frame's insertion
/// failed (no plan in 2 s: no tool hand-off is reachable with the frame's arm pointing at or
/// away from the robot, and plan 1 handed the frame over that way), and some insertions
/// timed out (hand-offs with the wrist folded, joint 6 at 0.3 rad, blocked the 21 cm
/// descent), and once the replan solved, its first move dragged the frame (still in the
/// fingers: the gate ends the segment at `Attached`, before the human lets go) against the
/// stand. Seed 201: the replan failed; seed 200: the insertion timed out. Both now insert,
/// replan the tool within the gate's 2 s budget (opening the fingers first), and the plan up
/// to the tool's hand-off runs on the simulator unblocked.
#[test]
fn tool_hang_replans_after_the_operator_inserts_the_frame() {
    for seed in [200u64, 201, 10200] {
        let (inserted, plan) = tool_hang_replan_after_frame("tool_hang", seed);
        let steps = inserted.unwrap_or_else(|| panic!("seed {seed}: frame not inserted"));
        assert!(steps < 400, "seed {seed}: {steps} steps to insert");
        let plan = plan.unwrap_or_else(|e| panic!("seed {seed}: replan refused: {e}"));
        assert_eq!(
            plan.status,
            PlanStatus::Solved,
            "seed {seed}: {}",
            plan.message
        );
        let human: Vec<_> = plan.steps.iter().filter(|s| s.is_human).collect();
        assert_eq!(human.len(), 1, "seed {seed}");
        assert_eq!(human[0].args[0], "tool", "seed {seed}");
        // The human step ends here with the frame `Attached` while the fingers still hold it:
        // the plan opens them before it moves.
        assert_eq!(
            plan.steps[0].name,
            tamp_planner::tamp::RELEASE_STEP,
            "seed {seed}"
        );
        assert_eq!(plan.steps[0].gripper_after, GripperAfter::Open);
        assert!(plan.steps[0].trajectory.is_none());
    }
}

/// How long [`execute_plan_until_human`] lets the gripper move after a gripper command.
#[derive(Clone, Copy)]
enum GripperWait {
    /// Until the fingers stop (at most 40 control steps).
    FingersSettle,
    /// 40 control steps.
    Steps40,
}

/// Executes `plan` on `sim` up to its first human action (joint trajectories on the joint
/// position controller, then the gripper commands), asserting that no step is blocked and
/// that every trajectory ends within 0.01 rad of its last point.
fn execute_plan_until_human(
    sim: &mut Simulator,
    plan: &tamp_planner::tamp::TaskPlan,
    what: &str,
    wait: GripperWait,
) {
    sim.switch_controllers(
        &["joint_position_controller".to_string()],
        &["osc_controller".to_string()],
        sim_robot::Strictness::BestEffort,
    )
    .unwrap();
    for step in plan.steps.iter().take_while(|s| !s.is_human) {
        if let Some(tr) = &step.trajectory {
            for pt in &tr.points {
                sim.command_joint_positions(&pt.positions).unwrap();
                let r = sim.step();
                assert!(
                    r.arm_blocked_by.is_none(),
                    "{what}: {} blocked by {:?}",
                    step.name,
                    r.arm_blocked_by
                );
            }
            if let Some(last) = tr.points.last() {
                let err = sim.joint_state().position[..7]
                    .iter()
                    .zip(&last.positions)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max);
                assert!(err < 0.01, "{what}: {} ends {err} rad off", step.name);
            }
        }
        let c = match step.gripper_after {
            GripperAfter::Unchanged => continue,
            GripperAfter::Open => -1.0,
            GripperAfter::Close => 1.0,
        };
        sim.command_gripper(&[c]).unwrap();
        let mut last = sim.joint_state().position[7];
        for _ in 0..40 {
            sim.step();
            let f = sim.joint_state().position[7];
            if matches!(wait, GripperWait::FingersSettle) && (f - last).abs() < 1e-6 {
                break;
            }
            last = f;
        }
    }
}

/// The scripted operator node's seed for its `n`-th hand-off (n = 1, 2, ...) of an episode
/// of seed `seed` (a copy of the node's private mix).
fn handoff_seed(seed: u64, n: u64) -> u64 {
    let mut z = seed ^ n.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Three Piece Assembly (`task`, seed `seed`) through both human steps as the fleet harness
/// runs it: plan 1 (seed) executed to the hand-off of piece 1, the scripted operator inserting
/// it into the base (until it lets go and says done), the gate's replan (seed + 1, with
/// `Attached(piece_1, base)`) executed to the hand-off of piece 2, the operator putting piece 2
/// on piece 1. Returns the second trial and how far piece 1 moved between the replan and
/// the hand-off of piece 2, m.
fn three_piece_second_step(
    task: &str,
    seed: u64,
    max_steps: u64,
) -> (sim_robot::operator::trial::TrialResult, f64) {
    use sim_robot::operator::trial::{run_trial, use_osc};
    use sim_robot::operator::{HumanModel, NeededAction, Phase, ScriptedOperator};
    let mut sim = Simulator::builtin(SimConfig::default(), task, seed, NoiseLevel::None).unwrap();
    for _ in 0..5 {
        sim.step();
    }
    let planner = TampPlanner::new(None).unwrap();
    let plan = planner
        .plan(
            task,
            &observe(&sim),
            &PlanOptions {
                seed,
                ..PlanOptions::default()
            },
        )
        .unwrap();
    assert_eq!(
        plan.status,
        PlanStatus::Solved,
        "seed {seed}: {}",
        plan.message
    );
    execute_plan_until_human(
        &mut sim,
        &plan,
        &format!("seed {seed} plan 1"),
        GripperWait::Steps40,
    );
    let def = sim.task().clone();
    // As the gate ends the segment: `Attached(piece_1, base)` holds and the human has let go.
    let mut human =
        ScriptedOperator::new(def.clone(), HumanModel::default(), handoff_seed(seed, 1)).unwrap();
    use_osc(&mut sim).unwrap();
    human.hand_off(NeededAction::Attach, sim.time_s());
    let released = run_human_until(&mut sim, &mut human, 2400, |o, h| {
        o.holding.iter().any(|l| l == "Attached(piece_1, base)")
            && matches!(h.phase(), Phase::Retreat | Phase::Check | Phase::Done)
    });
    assert!(released.is_some(), "seed {seed}: piece 1 not inserted");
    let mut obs = observe(&sim);
    obs.attached = vec![("piece_1".to_string(), "base".to_string())];
    let plan2 = planner
        .plan(
            task,
            &obs,
            &PlanOptions {
                seed: seed + 1,
                ..PlanOptions::default()
            },
        )
        .unwrap();
    assert_eq!(
        plan2.status,
        PlanStatus::Solved,
        "seed {seed}: {}",
        plan2.message
    );
    execute_plan_until_human(
        &mut sim,
        &plan2,
        &format!("seed {seed} plan 2"),
        GripperWait::Steps40,
    );
    let mut human =
        ScriptedOperator::new(def, HumanModel::default(), handoff_seed(seed, 2)).unwrap();
    let i1 = sim.world().object_index("piece_1").unwrap();
    let piece_1_now = sim.task().robot_base.pose().inverse() * sim.world().object_pose(i1);
    let knocked_m =
        (piece_1_now.translation.vector - obs.objects["piece_1"].translation.vector).norm();
    let r = run_trial(
        &mut sim,
        &mut human,
        NeededAction::Attach,
        Some(("piece_2", "piece_1")),
        max_steps,
    )
    .unwrap();
    (r, knocked_m)
}

/// Sweep of [`three_piece_second_step`] (task `TAMP_SWEEP_TASK`, default
/// three_piece_assembly_broad) over `TAMP_SWEEP_SEEDS` seeds (default 100) from
/// `TAMP_SWEEP_FIRST` (default 10400); prints the failures and the count.
#[test]
#[ignore = "a sweep: run with --run-ignored all and look at the printed figures"]
fn sweep_three_piece_second_step() {
    let var = |k: &str, d: u64| {
        std::env::var(k)
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(d)
    };
    let (n, first) = (var("TAMP_SWEEP_SEEDS", 100), var("TAMP_SWEEP_FIRST", 10400));
    let task =
        std::env::var("TAMP_SWEEP_TASK").unwrap_or_else(|_| "three_piece_assembly_broad".into());
    let mut ok = 0;
    let mut steps = Vec::new();
    for seed in first..first + n {
        let r = std::panic::catch_unwind(|| three_piece_second_step(&task, seed, 2400));
        match r {
            Ok((r, _)) if r.success => {
                ok += 1;
                steps.extend(r.effect_steps);
            }
            Ok((r, knocked_m)) => {
                eprintln!("seed {seed}: piece 1 moved {knocked_m:.4} m before the hand-off; {r:?}")
            }
            Err(_) => eprintln!("seed {seed}: panicked (before piece 2)"),
        }
    }
    let mean = steps.iter().sum::<u64>() as f64 / steps.len().max(1) as f64;
    eprintln!("{task}: piece 2 on in {ok} of {n}, mean {mean:.1} steps to the effect");
}

/// Regression (fleet harness, Three Piece Assembly Broad seed 10401): piece 2 was handed over
/// aligned with piece 1, but the scripted operator's estimate of its wrist's turn (from the
/// hand's yaw and the arm's heading) put the last joint, really 0.31 rad from its lower limit,
/// at the other end of its travel: staying counted as out of the comfortable range, so the
/// human turned a quarter turn the other way, ran the joint into its limit 0.29 rad in, went
/// down 17 degrees off and was blocked on piece 1's knob until the 120 s timeout. Seed 10512:
/// the hand a hair across the estimate's cut from its goal, the turn to it counted as a full
/// turn, and the human turned the same wrong way. Seed 10309: the same on piece 1's
/// insertion. A small turn from where the hand is now is taken as the small turn it is.
#[test]
fn three_piece_broad_operator_does_not_turn_the_wrist_into_its_limit() {
    for seed in [10401u64, 10512, 10309] {
        let (r, knocked_m) = three_piece_second_step("three_piece_assembly_broad", seed, 600);
        assert!(
            knocked_m < 0.002,
            "seed {seed}: piece 1 moved {knocked_m} m"
        );
        assert!(r.success, "seed {seed}: {r:?}");
        assert_eq!(r.stats.blocked, 0, "seed {seed}: {r:?}");
        let steps = r.effect_steps.unwrap();
        assert!(steps < 100, "seed {seed}: {steps} steps to put piece 2 on");
    }
}
