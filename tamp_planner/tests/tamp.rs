//! Whole-task planning from observed states (library, no DDS): plans for several tasks,
//! validated; learned constraints files and their errors; invalid requests; goals that hold.

use hitl_core::se3::Pose;
use nalgebra::Translation3;
use tamp_planner::tamp::constraints::{
    default_constraints, load_constraints, parse_constraints, ConstraintSource, ConstraintsError,
};
use tamp_planner::tamp::validate::validate_plan;
use tamp_planner::tamp::{
    Observation, PlanOptions, PlanStatus, RequestError, TampPlanner, TaskPlan, Value,
};
use tamp_symbolic::Arg;

fn initial(planner: &TampPlanner, task: &str, seed: u64) -> Observation {
    let t = planner.task(task).unwrap();
    Observation::from_initial_state(&t, &t.sample_initial_state(seed).unwrap())
}

fn plan(planner: &TampPlanner, task: &str, obs: &Observation, seed: u64) -> TaskPlan {
    planner
        .plan(
            task,
            obs,
            &PlanOptions {
                seed,
                time_budget_s: 5.0,
                ..PlanOptions::default()
            },
        )
        .unwrap()
}

fn solved_and_valid(task: &str, seed: u64) -> TaskPlan {
    let planner = TampPlanner::new(None).unwrap();
    let obs = initial(&planner, task, seed);
    let p = plan(&planner, task, &obs, seed);
    assert_eq!(
        p.status,
        PlanStatus::Solved,
        "{task} seed {seed}: {}",
        p.message
    );
    let t = planner.task(task).unwrap();
    validate_plan(&planner, &t, &obs, &p).unwrap_or_else(|e| panic!("{task} seed {seed}: {e}"));
    p
}

#[test]
fn square_plans_pick_carry_and_hand_over_at_attach() {
    let p = solved_and_valid("square", 2);
    let names: Vec<&str> = p.steps.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["move", "pick", "move-holding", "attach"]);
    let attach = &p.steps[3];
    assert!(attach.is_human && attach.replan_after && attach.trajectory.is_none());
    assert!(attach.effects.iter().any(|l| l.positive
        && l.predicate == "Attached"
        && l.args == ["square_nut", "square_peg"]));
    // Trajectories: 7 arm joints, 20 Hz, continuous from one action to the next.
    let t1 = p.steps[0].trajectory.as_ref().unwrap();
    let t2 = p.steps[2].trajectory.as_ref().unwrap();
    assert_eq!(t1.joint_names, hitl_core::panda::ARM_JOINTS);
    assert_eq!(t1.points[0].positions, hitl_core::panda::READY);
    assert!((t1.points[1].time_from_start_s - 0.05).abs() < 1e-9);
    assert_eq!(t1.points.last().unwrap().positions, t2.points[0].positions);
}

#[test]
fn the_same_seed_gives_the_same_plan() {
    let planner = TampPlanner::new(None).unwrap();
    let obs = initial(&planner, "square", 4);
    let a = plan(&planner, "square", &obs, 9);
    let b = plan(&planner, "square", &obs, 9);
    assert_eq!(a.steps, b.steps);
}

#[test]
fn stack_three_plans_both_attaches_and_defers_after_the_first() {
    let p = solved_and_valid("stack_three", 1);
    let human: Vec<usize> = (0..p.steps.len())
        .filter(|&i| p.steps[i].is_human)
        .collect();
    assert_eq!(human.len(), 2);
    // The move out of the first human outcome is deferred (not planned).
    let after = &p.steps[human[0] + 1];
    assert!(after.deferred && after.trajectory.is_none(), "{after:?}");
}

/// The pose argument `?p` of the `k`-th attach of `p` (where the hand hands over).
fn attach_pose(p: &TaskPlan, k: usize) -> Pose {
    let sol = p.solution.as_ref().unwrap();
    let a = sol
        .actions
        .iter()
        .filter(|a| a.name == "attach")
        .nth(k)
        .unwrap();
    match &a.args[2] {
        Arg::Value {
            value: Value::Pose(v),
            ..
        } => v.pose,
        other => panic!("attach pose {other:?}"),
    }
}

#[test]
fn tool_hang_stands_the_frame_up_and_defers_after_its_insertion() {
    let p = solved_and_valid("tool_hang", 1);
    let human: Vec<usize> = (0..p.steps.len())
        .filter(|&i| p.steps[i].is_human)
        .collect();
    assert_eq!(human.len(), 2);
    assert_eq!(p.steps[human[0]].args.first().unwrap(), "frame");
    assert_eq!(p.steps[human[0]].args.last().unwrap(), "stand");
    assert_eq!(p.steps[human[1]].args.first().unwrap(), "tool");
    // The frame was picked lying flat and is handed over upright (rod down) over the column.
    let rod = attach_pose(&p, 0).rotation * nalgebra::Vector3::z();
    assert!(rod.z > 1.0 - 1e-9, "frame axis {rod:?}");
    // As in the paper's example plan: the move out of the first human outcome is deferred,
    // the tool's pick and carry are planned.
    let after = &p.steps[human[0] + 1];
    assert!(after.deferred && after.trajectory.is_none(), "{after:?}");
    assert!(p.steps[human[0] + 2..human[1]]
        .iter()
        .any(|s| s.name == "move-holding" && s.trajectory.is_some()));
}

#[test]
fn tool_hang_replanned_after_the_frame_is_in_hangs_the_tool_on_it() {
    let planner = TampPlanner::new(None).unwrap();
    let t = planner.task("tool_hang").unwrap();
    let mut obs = initial(&planner, "tool_hang", 2);
    let stand = obs.objects["stand"];
    let placed = t.attach_placements("frame", "stand").unwrap();
    obs.objects
        .insert("frame".into(), stand * placed[1].attached);
    obs.attached = vec![("frame".into(), "stand".into())];
    let p = plan(&planner, "tool_hang", &obs, 2);
    assert_eq!(p.status, PlanStatus::Solved, "{}", p.message);
    validate_plan(&planner, &t, &obs, &p).unwrap();
    let human: Vec<_> = p.steps.iter().filter(|s| s.is_human).collect();
    assert_eq!(human.len(), 1);
    assert_eq!(human[0].args.first().unwrap(), "tool");
    // Nothing but the human's own outcome is deferred.
    assert!(p.steps.iter().all(|s| s.is_human || !s.deferred));
    // Handed over beyond the observed frame's arm: hole 1 within 10 cm of its end.
    let hang = obs.objects["frame"] * Translation3::new(0.09125, 0.0, 0.0);
    let hole = attach_pose(&p, 0) * Translation3::new(0.094, 0.0, 0.0);
    let d = (hole.translation.vector - hang.translation.vector).norm();
    assert!(d < 0.1, "{d}");
}

/// Plans `task` (a Tool Hang variant) from seed `seed`'s initial state, validates it, then
/// inserts the frame as the human does from the planned hand-off (the placement whose stand
/// pose, implied by the hand-off, is the observed one) and replans from there (the gate's
/// replan after `Attached(frame, stand)`). Returns the two plans.
fn tool_hang_plan_and_replan(planner: &TampPlanner, task: &str, seed: u64) -> (TaskPlan, TaskPlan) {
    let t = planner.task(task).unwrap();
    let placements = t.attach_placements("frame", "stand").unwrap();
    let mut obs = initial(planner, task, seed);
    let p = plan(planner, task, &obs, seed);
    assert_eq!(
        p.status,
        PlanStatus::Solved,
        "{task} seed {seed}: {}",
        p.message
    );
    validate_plan(planner, &t, &obs, &p).unwrap();
    let handoff = attach_pose(&p, 0);
    let stand = obs.objects["stand"];
    let pl = placements
        .iter()
        .min_by(|a, b| {
            let d = |x: &hitl_core::task::AttachPlacement| {
                let s = handoff * x.pre_attach.inverse();
                let d = hitl_core::se3::pose_distance(&s, &stand);
                d.position_m + 0.1 * d.angle_rad
            };
            d(a).total_cmp(&d(b))
        })
        .unwrap();
    obs.objects.insert(
        "frame".into(),
        handoff * pl.pre_attach.inverse() * pl.attached,
    );
    obs.attached = vec![("frame".into(), "stand".into())];
    let r = plan(planner, task, &obs, seed);
    if r.status == PlanStatus::Solved {
        validate_plan(planner, &t, &obs, &r).unwrap();
    }
    (p, r)
}

#[test]
fn tool_hang_broad_hands_the_frame_over_where_the_tool_can_follow() {
    // Seeds 0 and 15 (stand moved and turned): the turns at which a tool hand-off is
    // reachable had no reachable frame hand-off among the first entries, and the plan ran out
    // of complexity (0) or of time (15). The frame is now handed over at a turn where both
    // are found, and the replan after its insertion there hangs the tool (inserted at the
    // other two turns, neither seed's replan finds a tool hand-off).
    let planner = TampPlanner::new(None).unwrap();
    for seed in [0, 15] {
        let (_, r) = tool_hang_plan_and_replan(&planner, "tool_hang_broad", seed);
        assert_eq!(
            r.status,
            PlanStatus::Solved,
            "seed {seed} replan: {}",
            r.message
        );
    }
}

/// Sweep of [`tool_hang_plan_and_replan`] over `TAMP_SWEEP_SEEDS` seeds (default 100) from
/// `TAMP_SWEEP_FIRST` (default 0) for Tool Hang and Tool Hang Broad; prints the replans that
/// fail and the counts.
#[test]
#[ignore = "a sweep: run with --run-ignored all and look at the printed figures"]
fn sweep_tool_hang_replans_after_the_frame_insertion() {
    let var = |k: &str, d: u64| {
        std::env::var(k)
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(d)
    };
    let (first, n) = (var("TAMP_SWEEP_FIRST", 0), var("TAMP_SWEEP_SEEDS", 100));
    let planner = TampPlanner::new(None).unwrap();
    for task in ["tool_hang", "tool_hang_broad"] {
        let mut solved = 0;
        for seed in first..first + n {
            let (p, r) = tool_hang_plan_and_replan(&planner, task, seed);
            if r.status == PlanStatus::Solved {
                solved += 1;
            } else {
                eprintln!(
                    "{task} seed {seed}: plan {:?}; replan {:?} {}",
                    p.message, r.status, r.message
                );
                eprintln!("  replan stream calls and failures: {:?}", r.stream_counts);
            }
        }
        eprintln!("{task}: {solved} of {n} replans after the frame's insertion solved");
    }
}

#[test]
fn three_piece_assembly_plans_both_insertions() {
    let p = solved_and_valid("three_piece_assembly", 1);
    let human: Vec<&str> = p
        .steps
        .iter()
        .filter(|s| s.is_human)
        .map(|s| s.args[0].as_str())
        .collect();
    assert_eq!(human, ["piece_1", "piece_2"]);
}

#[test]
fn an_observed_lid_angle_is_the_scenes_and_bad_joints_are_rejected() {
    let planner = TampPlanner::new(None).unwrap();
    let t = planner.task("coffee").unwrap();
    let mut obs = initial(&planner, "coffee", 0);
    assert_eq!(obs.joints.len(), 1, "the initial state carries the lid");
    obs.joints.insert("lid_hinge".into(), 1.2);
    let scene = planner.scene(&t, &obs).unwrap();
    assert_eq!(scene.joints["lid_hinge"], 1.2);
    let p = plan(&planner, "coffee", &obs, 0);
    assert_eq!(p.status, PlanStatus::Solved, "{}", p.message);
    validate_plan(&planner, &t, &obs, &p).unwrap();
    let opts = PlanOptions::default();
    let mut bad = obs.clone();
    bad.joints.insert("lid_hinge".into(), 3.0);
    let e = planner.plan("coffee", &bad, &opts).unwrap_err().to_string();
    assert!(
        e.contains("joint lid_hinge = 3 is outside its limits"),
        "{e}"
    );
    let mut bad = obs.clone();
    bad.joints.insert("door".into(), 0.0);
    let e = planner.plan("coffee", &bad, &opts).unwrap_err().to_string();
    assert!(
        e.contains("no articulated joint \"door\" (joints: lid_hinge)"),
        "{e}"
    );
    let mut bad = initial(&planner, "square", 0);
    bad.joints.insert("lid_hinge".into(), 0.0);
    let e = planner.plan("square", &bad, &opts).unwrap_err().to_string();
    assert!(e.contains("(joints: none)"), "{e}");
}

#[test]
fn stack_three_plans_cube_c_past_cube_a_which_the_first_attach_moves() {
    // Seed 47: cube C starts 2 cm from cube A, every grasp of C at its start meets A's open
    // finger clearance; A is on B by the time C is picked, so the provisional pick of C
    // leaves A out (and only there: validation replays the part before the human action).
    let p = solved_and_valid("stack_three", 47);
    let first_human = p.steps.iter().position(|s| s.is_human).unwrap();
    let pick_c = p
        .steps
        .iter()
        .position(|s| s.name == "pick" && s.args[0] == "cube_c")
        .unwrap();
    assert!(
        pick_c > first_human,
        "{:?}",
        p.steps.iter().map(|s| &s.name).collect::<Vec<_>>()
    );
}

#[test]
fn coffee_and_square_broad_plans_are_valid() {
    solved_and_valid("coffee", 1);
    solved_and_valid("square_broad", 1);
}

#[test]
fn a_goal_that_holds_needs_no_plan() {
    let planner = TampPlanner::new(None).unwrap();
    let mut obs = initial(&planner, "square", 0);
    obs.attached = vec![("square_nut".into(), "square_peg".into())];
    let p = plan(&planner, "square", &obs, 0);
    assert_eq!(p.status, PlanStatus::GoalAlreadySatisfied, "{}", p.message);
    assert!(p.steps.is_empty());
}

#[test]
fn invalid_requests_say_what_is_wrong() {
    let planner = TampPlanner::new(None).unwrap();
    let good = initial(&planner, "square", 0);
    let opts = PlanOptions::default();
    let err = |task: &str, obs: &Observation| -> RequestError {
        planner.plan(task, obs, &opts).expect_err("rejected")
    };
    assert!(matches!(
        err("nope", &good),
        RequestError::UnknownTask { .. }
    ));
    let mut o = good.clone();
    o.arm_q[1] = f64::NAN;
    assert!(err("square", &o)
        .to_string()
        .contains("panda_joint2 is not finite"));
    let mut o = good.clone();
    o.arm_q[3] = 0.3;
    assert!(matches!(
        err("square", &o),
        RequestError::OutOfLimits { .. }
    ));
    // Issue 15: an object at x = 1e300 spent the whole budget and answered "retry with a
    // larger budget"; it is refused at once.
    for x in [1e300, -11.0] {
        let mut o = good.clone();
        o.objects
            .get_mut("square_nut")
            .expect("square has a nut")
            .translation
            .vector
            .x = x;
        let e = err("square", &o);
        assert!(matches!(e, RequestError::OutOfLimits { .. }), "{e}");
        assert!(e.to_string().contains("square_nut"), "{e}");
    }
    let mut o = good.clone();
    o.objects.insert("ghost".into(), Pose::identity());
    assert!(err("square", &o)
        .to_string()
        .contains("no object \"ghost\""));
    let mut o = good.clone();
    o.objects.remove("square_nut");
    assert!(matches!(
        err("square", &o),
        RequestError::MissingObject { .. }
    ));
    let mut o = good.clone();
    o.attached = vec![("square_nut".into(), "round_peg".into())];
    assert!(matches!(
        err("square", &o),
        RequestError::BadAttached { .. }
    ));
    // The nut where the hand is: the state is in collision, named.
    let mut o = good.clone();
    let tcp = planner.motion().panda.arm.forward(&o.arm_q).unwrap();
    o.objects.insert(
        "square_nut".into(),
        tcp * Translation3::new(0.0, 0.0, -0.05),
    );
    let e = err("square", &o);
    assert!(matches!(e, RequestError::InCollision { .. }), "{e}");
    assert!(e.to_string().contains("square_nut"), "{e}");
    // Bad options.
    let bad = PlanOptions {
        time_budget_s: -1.0,
        ..PlanOptions::default()
    };
    assert!(matches!(
        planner.plan("square", &good, &bad),
        Err(RequestError::BadOption { .. })
    ));
}

fn file_from_defaults(k: usize) -> String {
    let task = hitl_core::task::builtin("square").unwrap().unwrap();
    let e = &default_constraints(&task).actions[0].entries[k];
    let pose = |p: &Pose| {
        let t = p.translation.vector;
        let q = p.rotation.coords;
        format!(
            "{{\"position\": [{}, {}, {}], \"quaternion_xyzw\": [{}, {}, {}, {}]}}",
            t.x, t.y, t.z, q.x, q.y, q.z, q.w
        )
    };
    format!(
        r#"{{"format": "hitl-tamp-constraints/v1", "task": "square", "delta_m": 0.05,
  "actions": [{{"action": "attach", "object": "square_nut", "target": "square_peg",
    "pre_attach": [{}], "attach_grasp": [{}],
    "demos": [{{"bag": "out/square/robot_0/robot_0-0003", "segment_index": 1, "step": 412}}]}}]}}"#,
        pose(&e.pre_attach),
        pose(&e.attach_grasp)
    )
}

#[test]
fn a_learned_constraints_file_is_used_and_said_so() {
    let dir = std::env::temp_dir().join(format!("tamp_constraints_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let task = hitl_core::task::builtin("square").unwrap().unwrap();
    // No file: the defaults.
    let c = load_constraints(Some(&dir), &task).unwrap();
    assert_eq!(c.source, ConstraintSource::Defaults);
    // One demonstrated entry (a default one that is reachable from seed 0's state).
    let planner0 = TampPlanner::new(None).unwrap();
    let obs = initial(&planner0, "square", 0);
    let reference = plan(&planner0, "square", &obs, 0);
    let sol = reference.solution.as_ref().unwrap();
    let (
        Arg::Value {
            value: Value::Pose(pre),
            ..
        },
        Arg::Value {
            value: Value::Grasp(g),
            ..
        },
    ) = (&sol.actions[3].args[2], &sol.actions[3].args[1])
    else {
        panic!("attach args")
    };
    // The entry whose halves the reference plan used (defaults pair freely, so pick the
    // entry with its grasp and its pre-attach pose).
    let peg = planner0.scene(&task, &obs).unwrap().poses["square_peg"];
    let entries = &default_constraints(&task).actions[0].entries;
    let k = (0..entries.len())
        .find(|&i| {
            let d = hitl_core::se3::pose_distance(&(peg * entries[i].pre_attach), &pre.pose);
            entries[i].attach_grasp == g.tcp_t_obj && d.position_m < 1e-9 && d.angle_rad < 1e-9
        })
        .expect("the reference plan's pre-attach and grasp make a default entry");
    std::fs::write(dir.join("square.json"), file_from_defaults(k)).unwrap();
    let c = load_constraints(Some(&dir), &task).unwrap();
    assert!(matches!(c.source, ConstraintSource::File(_)));
    assert_eq!(c.actions[0].entries.len(), 1);
    assert!((c.actions[0].entries[0].finger_m - 0.01).abs() < 1e-9);
    let planner = TampPlanner::new(Some(dir.clone())).unwrap();
    let p = plan(&planner, "square", &obs, 0);
    std::fs::remove_dir_all(&dir).ok();
    assert!(!p.used_default_constraints);
    assert_eq!(p.status, PlanStatus::Solved, "{}", p.message);
    validate_plan(&planner, &task, &obs, &p).unwrap();
    let sol = p.solution.as_ref().unwrap();
    let Arg::Value {
        value: Value::Pose(pa),
        ..
    } = &sol.actions.last().unwrap().args[2]
    else {
        panic!("pre-attach")
    };
    let d = hitl_core::se3::pose_distance(&(peg * c.actions[0].entries[0].pre_attach), &pa.pose);
    assert!(
        d.position_m < 1e-6 && d.angle_rad < 1e-6,
        "the demonstrated pre-attach pose"
    );
}

#[test]
fn bad_constraints_files_name_the_field() {
    let task = hitl_core::task::builtin("square").unwrap().unwrap();
    let good = file_from_defaults(0);
    assert!(parse_constraints(&good, "c.json", &task).is_ok());
    let cases = [
        (good.replace("constraints/v1", "constraints/v2"), "format"),
        (
            good.replace("\"task\": \"square\"", "\"task\": \"coffee\""),
            "task",
        ),
        (
            good.replace("\"object\": \"square_nut\"", "\"object\": \"bolt\""),
            "actions[0].object",
        ),
        (
            good.replace(
                "\"pre_attach\": [",
                "\"pre_attach\": [{\"position\": [0, 0, 0.1], \"quaternion_xyzw\": [0, 0, 0, 1]}, ",
            ),
            "actions[0].attach_grasp",
        ),
        (
            good.replace(
                "\"attach_grasp\": [{",
                "\"attach_grasp\": [{\"x\": 1}], \"unused\": [{",
            ),
            "actions[0].attach_grasp[0]",
        ),
        (
            good.replace("\"actions\": [{", "\"actions\": [], \"old\": [{"),
            "actions",
        ),
    ];
    for (text, field) in cases {
        match parse_constraints(&text, "c.json", &task) {
            Err(ConstraintsError::Field {
                field: f, origin, ..
            }) => {
                assert_eq!(origin, "c.json");
                assert!(f.starts_with(field), "{f} vs {field}");
            }
            other => panic!("{field}: {other:?}"),
        }
    }
    // A non-unit quaternion.
    let text = r#"{"format": "hitl-tamp-constraints/v1", "task": "square", "delta_m": 0.05, "actions": [
      {"action": "attach", "object": "square_nut", "target": "square_peg",
       "pre_attach": [{"position": [0, 0, 0.2], "quaternion_xyzw": [0, 0, 0, 0.9]}],
       "attach_grasp": [{"position": [0, 0, 0], "quaternion_xyzw": [1, 0, 0, 0]}]}]}"#;
    let e = parse_constraints(text, "c.json", &task).unwrap_err();
    assert!(
        e.to_string().contains("pre_attach[0]") && e.to_string().contains("norm"),
        "{e}"
    );
    // Not JSON: line and column.
    match parse_constraints("{\n  \"format\": ,\n}", "c.json", &task) {
        Err(ConstraintsError::Json { line: 2, .. }) => {}
        other => panic!("{other:?}"),
    }
}

/// An empty hand with closed fingers (the gate ends a human segment once its effect holds,
/// before the human lets go: the Tool Hang frame) gets a plan that opens them first; with the
/// object held, or the fingers open, the plan starts with its first action.
#[test]
fn an_empty_hand_with_closed_fingers_is_opened_first() {
    use tamp_planner::tamp::{GripperAfter, RELEASE_STEP};
    let planner = TampPlanner::new(None).unwrap();
    let mut obs = initial(&planner, "square", 3);
    let open = plan(&planner, "square", &obs, 3);
    assert_eq!(open.status, PlanStatus::Solved, "{}", open.message);
    assert_ne!(open.steps[0].name, RELEASE_STEP);
    obs.finger_m = 0.004;
    let closed = plan(&planner, "square", &obs, 3);
    assert_eq!(closed.status, PlanStatus::Solved, "{}", closed.message);
    let first = &closed.steps[0];
    assert_eq!(first.name, RELEASE_STEP);
    assert_eq!(first.gripper_after, GripperAfter::Open);
    assert!(first.trajectory.is_none() && !first.is_human);
    assert!(first
        .effects
        .iter()
        .any(|l| l.positive && l.predicate == "Empty"));
    // The rest is the plan's own actions.
    assert_eq!(closed.steps.len(), open.steps.len() + 1);
    assert_eq!(closed.steps[1].name, open.steps[0].name);
}
