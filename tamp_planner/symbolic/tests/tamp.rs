//! The adaptive algorithm on the paper's domain (Square, Tool Hang) with fake evaluators.

use std::path::{Path, PathBuf};
use std::time::Instant;

use tamp_symbolic::fake::FakeEvaluator;
use tamp_symbolic::{
    load_domain, load_problem, load_streams, parse_problem, simulate, solve, Arg, Domain,
    PlanError, PlannerConfig, Problem, Solution, Stream, TampProblem,
};

fn pddl_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("pddl")
}

fn load(problem: &str) -> (Domain, Vec<Stream>, Problem) {
    let d = load_domain(&pddl_dir().join("domain.pddl")).unwrap();
    let s = load_streams(&pddl_dir().join("stream.pddl"), &d).unwrap();
    let p = load_problem(&pddl_dir().join(problem), &d).unwrap();
    (d, s, p)
}

fn show<V>(sol: &Solution<V>) -> Vec<String> {
    sol.actions.iter().map(|a| a.to_string()).collect()
}

fn names<V>(sol: &Solution<V>) -> Vec<&str> {
    sol.actions.iter().map(|a| a.name.as_str()).collect()
}

/// The evaluator never sees a human outcome or anything that depends on one.
fn no_deferred_calls(ev: &FakeEvaluator) {
    assert_eq!(ev.calls("human-attach"), 0);
    for (stream, inputs, _, _) in &ev.log {
        assert!(
            inputs
                .iter()
                .all(|i| !i.starts_with('^') && !i.starts_with('~')),
            "{stream} {inputs:?}"
        );
    }
}

#[test]
fn square_skeleton_has_the_human_insert_last() {
    let (d, s, p) = load("square.pddl");
    let tp = TampProblem {
        domain: &d,
        streams: &s,
        problem: &p,
    };
    let mut ev = FakeEvaluator::new(&s);
    let sol = solve(tp, &mut ev, &PlannerConfig::default()).unwrap();
    assert_eq!(
        names(&sol),
        ["move", "pick", "move-holding", "attach"],
        "{:?}",
        show(&sol)
    );
    let human: Vec<bool> = sol.actions.iter().map(|a| a.human).collect();
    assert_eq!(human, [false, false, false, true]);
    assert_eq!(sol.replan_after, Some(3));
    assert_eq!(sol.cost, 4);
    // TAMP's actions are fully planned; the attach carries the human's unknown outcome.
    assert!(sol.actions[..3].iter().all(|a| !a.deferred));
    let attach = &sol.actions[3];
    assert_eq!(attach.args[0], Arg::Named("nut".into()));
    assert_eq!(attach.args[6], Arg::Named("peg".into()));
    for i in [4, 5] {
        assert!(
            matches!(&attach.args[i], Arg::Deferred { stream, .. } if stream == "human-attach"),
            "{attach}"
        );
    }
    // The grasp is a learned attach grasp, picked where the nut is.
    match &sol.actions[1].args[1] {
        Arg::Value { value, .. } => assert_eq!(value.stream, "sample-attach-grasp"),
        other => panic!("grasp not bound: {other:?}"),
    }
    assert_eq!(sol.actions[1].args[2], Arg::Named("p0".into()));
    assert!(
        attach
            .effects
            .iter()
            .any(|e| e.to_string() == "(attached nut peg)"),
        "{:?}",
        attach.effects
    );
    simulate(&d, &p, &sol).unwrap();
    no_deferred_calls(&ev);
}

#[test]
fn tool_hang_has_two_attaches_and_defers_the_motion_after_the_first() {
    let (d, s, p) = load("tool_hang.pddl");
    let tp = TampProblem {
        domain: &d,
        streams: &s,
        problem: &p,
    };
    let mut ev = FakeEvaluator::new(&s);
    let sol = solve(tp, &mut ev, &PlannerConfig::default()).unwrap();
    assert_eq!(
        names(&sol),
        [
            "move",
            "pick",
            "move-holding",
            "attach",
            "move",
            "pick",
            "move-holding",
            "attach"
        ],
        "{:?}",
        show(&sol)
    );
    let a = &sol.actions;
    assert_eq!(a[1].args[0].label(), "frame");
    assert_eq!(
        (a[3].args[0].label(), a[3].args[6].label()),
        ("frame", "stand")
    );
    assert_eq!(a[5].args[0].label(), "tool");
    assert_eq!(
        (a[7].args[0].label(), a[7].args[6].label()),
        ("tool", "frame")
    );
    assert!(a[3].human && a[7].human);
    assert_eq!(sol.replan_after, Some(3));
    // As in the paper's example plan: the move from q^2 (and its trajectory) is deferred, the
    // tool's grasp, its IK and the carry motion are planned.
    assert!(a[4].deferred);
    assert_eq!(
        a[4].args[0], a[3].args[5],
        "the move starts where the human leaves the arm"
    );
    assert!(matches!(a[4].args[1], Arg::Deferred { .. }));
    assert!(matches!(a[4].args[2], Arg::Value { .. }));
    assert!(!a[5].deferred && !a[6].deferred);
    assert!(a[7].deferred, "its outcome is the human's");
    assert!(a[..3].iter().all(|x| !x.deferred));
    simulate(&d, &p, &sol).unwrap();
    no_deferred_calls(&ev);
}

#[test]
fn failing_first_samples_raise_the_complexity_and_still_solve() {
    let (d, s, p) = load("square.pddl");
    let tp = TampProblem {
        domain: &d,
        streams: &s,
        problem: &p,
    };
    // No in-place retries: each failure disables the instance and forces a replan.
    let cfg = PlannerConfig {
        retries: 0,
        ..PlannerConfig::default()
    };
    let base = solve(tp, &mut FakeEvaluator::new(&s), &cfg).unwrap();
    for stream in [
        "pre-attach-kinematics",
        "plan-holding-motion",
        "sample-attach-grasp",
    ] {
        let mut ev = FakeEvaluator::new(&s);
        ev.fail_first.insert(stream.into(), 3);
        let sol = solve(tp, &mut ev, &cfg).unwrap();
        let last = sol.actions.last().unwrap();
        assert!(
            last.human && last.name == "attach",
            "{stream}: {:?}",
            show(&sol)
        );
        assert_eq!(sol.actions.iter().filter(|a| a.human).count(), 1);
        assert_eq!(sol.stats.failed_calls, 3, "{stream}: {:?}", sol.stats);
        assert!(
            sol.stats.complexity > base.stats.complexity,
            "{stream}: {:?} vs {:?}",
            sol.stats,
            base.stats
        );
        assert!(sol.stats.iterations > base.stats.iterations);
        // A failed instance is disabled: at the same bound, the same inputs are not called again.
        let calls: Vec<_> = ev.log.iter().filter(|c| c.0 == stream).collect();
        assert!(
            calls.len() >= 4 && calls.last().unwrap().3,
            "{stream}: {calls:?}"
        );
        for (i, c) in calls.iter().enumerate() {
            if !c.3 {
                let again = calls[i + 1..].iter().find(|x| x.1 == c.1);
                assert!(again.is_none_or(|x| x.2 > c.2), "{stream}: {calls:?}");
            }
        }
        simulate(&d, &p, &sol).unwrap();
    }
}

#[test]
fn retries_resample_on_the_same_skeleton() {
    let (d, s, p) = load("square.pddl");
    let tp = TampProblem {
        domain: &d,
        streams: &s,
        problem: &p,
    };
    let cfg = PlannerConfig {
        retries: 2,
        ..PlannerConfig::default()
    };
    let base = solve(tp, &mut FakeEvaluator::new(&s), &cfg).unwrap();
    let mut ev = FakeEvaluator::new(&s);
    ev.fail_first.insert("plan-holding-motion".into(), 2);
    let sol = solve(tp, &mut ev, &cfg).unwrap();
    assert_eq!(names(&sol), names(&base));
    assert_eq!(
        sol.stats.iterations, base.stats.iterations,
        "no replanning needed"
    );
    assert_eq!(sol.stats.failed_calls, 2);
    let calls: Vec<u32> = ev
        .log
        .iter()
        .filter(|c| c.0 == "plan-holding-motion")
        .map(|c| c.2)
        .collect();
    assert_eq!(
        calls,
        [0, 1, 2],
        "the same instance, called again with the next call index"
    );
}

#[test]
fn a_failed_test_stream_is_never_retried_on_the_same_inputs() {
    let (d, s, p) = load("square.pddl");
    let tp = TampProblem {
        domain: &d,
        streams: &s,
        problem: &p,
    };
    let mut ev = FakeEvaluator::new(&s);
    ev.fail_first.insert("test-safe".into(), 2);
    let sol = solve(tp, &mut ev, &PlannerConfig::default()).unwrap();
    assert_eq!(
        sol.actions.last().map(|a| (a.name.as_str(), a.human)),
        Some(("attach", true)),
        "{:?}",
        show(&sol)
    );
    simulate(&d, &p, &sol).unwrap();
    let failed: Vec<_> = ev
        .log
        .iter()
        .filter(|c| c.0 == "test-safe" && !c.3)
        .map(|c| c.1.clone())
        .collect();
    assert_eq!(failed.len(), 2);
    for f in &failed {
        let retried = ev
            .log
            .iter()
            .filter(|c| c.0 == "test-safe" && &c.1 == f)
            .count();
        assert_eq!(retried, 1, "{f:?}");
    }
}

#[test]
fn an_impossible_stream_gives_no_plan_within_the_budget() {
    let (d, s, p) = load("square.pddl");
    let tp = TampProblem {
        domain: &d,
        streams: &s,
        problem: &p,
    };
    let mut ev = FakeEvaluator::new(&s);
    ev.always_fail.push("plan-holding-motion".into());
    let cfg = PlannerConfig {
        time_budget_s: 0.5,
        ..PlannerConfig::default()
    };
    let t0 = Instant::now();
    let r = solve(tp, &mut ev, &cfg);
    assert!(t0.elapsed().as_secs_f64() < 1.5, "{:?}", t0.elapsed());
    assert!(
        matches!(
            r,
            Err(PlanError::Timeout { .. } | PlanError::ComplexityExhausted { .. })
        ),
        "{r:?}"
    );
    assert!(ev.calls("plan-holding-motion") > 1);
}

#[test]
fn same_seed_same_plan_and_calls() {
    let (d, s, p) = load("tool_hang.pddl");
    let tp = TampProblem {
        domain: &d,
        streams: &s,
        problem: &p,
    };
    let run = |seed| {
        let mut ev = FakeEvaluator::new(&s);
        ev.failure_rate = 0.3;
        let cfg = PlannerConfig {
            seed,
            time_budget_s: 10.0,
            ..PlannerConfig::default()
        };
        let sol = solve(tp, &mut ev, &cfg).unwrap();
        (show(&sol), ev.log)
    };
    let a = run(7);
    assert_eq!(a, run(7));
    assert!(
        a.1.iter().any(|c| !c.3),
        "a 30% failure rate should fail some call"
    );
}

#[test]
fn goal_already_satisfied_gives_an_empty_plan() {
    let (d, s, _) = load("square.pddl");
    let p = parse_problem(
        "done.pddl",
        "(define (problem done) (:domain hitl-tamp) (:objects nut - movable peg - fixture q0 p1)
           (:init (AtConf q0) (Empty) (Attached nut peg) (AtPose nut p1))
           (:goal (and (Attached nut peg) (Empty))))",
        &d,
    )
    .unwrap();
    let mut ev = FakeEvaluator::new(&s);
    let sol = solve(
        TampProblem {
            domain: &d,
            streams: &s,
            problem: &p,
        },
        &mut ev,
        &PlannerConfig::default(),
    )
    .unwrap();
    assert!(sol.actions.is_empty());
    assert_eq!(sol.replan_after, None);
    assert!(ev.log.is_empty());
}

#[test]
fn a_held_object_is_attached_without_picking() {
    // Observed state: the nut is already in the hand with a known attach grasp.
    let (d, s, _) = load("square.pddl");
    let p = parse_problem(
        "held.pddl",
        "(define (problem held) (:domain hitl-tamp) (:objects nut - movable peg table - fixture q0 g0)
           (:init (Graspable nut) (Attachable nut peg) (Anchored peg) (Conf q0) (AtConf q0)
                  (Grasp nut g0) (AttachGrasp nut g0) (AtGrasp nut g0) (CanMove))
           (:goal (Attached nut peg)))",
        &d,
    )
    .unwrap();
    let mut ev = FakeEvaluator::new(&s);
    let sol = solve(
        TampProblem {
            domain: &d,
            streams: &s,
            problem: &p,
        },
        &mut ev,
        &PlannerConfig::default(),
    )
    .unwrap();
    assert_eq!(names(&sol), ["move-holding", "attach"], "{:?}", show(&sol));
    assert_eq!(sol.actions[1].args[1], Arg::Named("g0".into()));
    simulate(&d, &p, &sol).unwrap();
}

#[test]
fn balance_controls_eager_sampling() {
    let (d, s, p) = load("square.pddl");
    let tp = TampProblem {
        domain: &d,
        streams: &s,
        problem: &p,
    };
    let run = |balance: f64| {
        let mut ev = FakeEvaluator::new(&s);
        ev.fail_first.insert("pre-attach-kinematics".into(), 4);
        let cfg = PlannerConfig {
            balance,
            ..PlannerConfig::default()
        };
        let sol = solve(tp, &mut ev, &cfg).unwrap();
        simulate(&d, &p, &sol).unwrap();
        sol.stats
    };
    let lazy = run(0.0);
    assert_eq!(lazy.eager_calls, 0, "{lazy:?}");
    let eager = run(1e9);
    assert!(eager.eager_calls > 0, "{eager:?}");
    assert!(eager.stream_calls > eager.eager_calls);
}

/// Returns one value too many from every generator.
struct WrongArity;

impl tamp_symbolic::StreamEvaluator for WrongArity {
    type Value = u32;
    fn evaluate(
        &mut self,
        _call: &tamp_symbolic::StreamCall<'_, u32>,
    ) -> tamp_symbolic::StreamResult<u32> {
        tamp_symbolic::StreamResult::Success(vec![1, 2, 3])
    }
}

#[test]
fn an_evaluator_returning_the_wrong_arity_is_an_invalid_request_not_a_panic() {
    let (d, s, p) = load("square.pddl");
    let r = solve(
        TampProblem {
            domain: &d,
            streams: &s,
            problem: &p,
        },
        &mut WrongArity,
        &PlannerConfig::default(),
    );
    match r {
        Err(PlanError::Invalid(m)) => assert!(m.contains("declares 1 output"), "{m}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_goal_naming_an_unknown_object_is_invalid() {
    let (d, s, _) = load("square.pddl");
    // The parser accepts domain constants and problem objects only; build the goal by hand.
    let mut p = parse_problem(
        "g.pddl",
        "(define (problem g) (:domain hitl-tamp) (:objects nut - movable peg - fixture q0)
           (:init (AtConf q0) (Empty)) (:goal (Attached nut peg)))",
        &d,
    )
    .unwrap();
    p.objects.retain(|(n, _)| n != "peg");
    let r = solve(
        TampProblem {
            domain: &d,
            streams: &s,
            problem: &p,
        },
        &mut FakeEvaluator::new(&s),
        &PlannerConfig::default(),
    );
    assert!(
        matches!(&r, Err(PlanError::Invalid(m)) if m.contains("peg")),
        "{r:?}"
    );
}
