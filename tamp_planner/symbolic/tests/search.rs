//! Grounding and search on classic small domains with known optimal costs.

use tamp_symbolic::{
    ground, parse_domain, parse_problem, search, validate, Algorithm, Heuristic, SearchConfig,
    SearchOutcome, Task,
};

const BLOCKS: &str = "(define (domain blocks)
  (:requirements :strips :typing)
  (:types block)
  (:predicates (on ?x ?y - block) (ontable ?x - block) (clear ?x - block) (handempty) (holding ?x - block))
  (:action pick-up :parameters (?x - block)
    :precondition (and (clear ?x) (ontable ?x) (handempty))
    :effect (and (holding ?x) (not (ontable ?x)) (not (clear ?x)) (not (handempty))))
  (:action put-down :parameters (?x - block)
    :precondition (holding ?x)
    :effect (and (ontable ?x) (clear ?x) (handempty) (not (holding ?x))))
  (:action stack :parameters (?x ?y - block)
    :precondition (and (holding ?x) (clear ?y))
    :effect (and (on ?x ?y) (clear ?x) (handempty) (not (holding ?x)) (not (clear ?y))))
  (:action unstack :parameters (?x ?y - block)
    :precondition (and (on ?x ?y) (clear ?x) (handempty))
    :effect (and (holding ?x) (clear ?y) (not (on ?x ?y)) (not (clear ?x)) (not (handempty)))))";

fn task(domain: &str, problem: &str) -> Task {
    let d = parse_domain("d.pddl", domain).unwrap();
    let p = parse_problem("p.pddl", problem, &d).unwrap();
    ground(&d, &p.objects, &p.init, &p.goal).unwrap()
}

fn plan(t: &Task, algorithm: Algorithm, heuristic: Heuristic) -> (Vec<usize>, u64) {
    let cfg = SearchConfig {
        algorithm,
        heuristic,
        max_expansions: 1_000_000,
    };
    match search(t, &cfg, None).0 {
        SearchOutcome::Plan { actions, cost } => {
            assert_eq!(
                validate(t, &actions),
                Ok(cost),
                "{algorithm:?} {heuristic:?}"
            );
            (actions, cost)
        }
        other => panic!("{algorithm:?} {heuristic:?}: {other:?}"),
    }
}

fn optimal_and_satisficing(t: &Task, optimal: u64) {
    for h in [Heuristic::Blind, Heuristic::Max] {
        assert_eq!(plan(t, Algorithm::Astar, h).1, optimal, "A* {h:?}");
    }
    for h in [Heuristic::Add, Heuristic::FF] {
        for a in [Algorithm::Gbfs, Algorithm::WeightedAstar { weight: 2 }] {
            assert!(plan(t, a, h).1 >= optimal);
        }
    }
}

#[test]
fn sussman_anomaly_costs_six() {
    let t = task(
        BLOCKS,
        "(define (problem sussman) (:domain blocks) (:objects a b c - block)
           (:init (on c a) (ontable a) (ontable b) (clear c) (clear b) (handempty))
           (:goal (and (on a b) (on b c))))",
    );
    optimal_and_satisficing(&t, 6);
}

#[test]
fn reversing_a_tower_of_four_costs_eight() {
    let t = task(
        BLOCKS,
        "(define (problem rev4) (:domain blocks) (:objects a b c d - block)
           (:init (on a b) (on b c) (on c d) (ontable d) (clear a) (handempty))
           (:goal (and (on d c) (on c b) (on b a))))",
    );
    optimal_and_satisficing(&t, 8);
}

#[test]
fn blocks_without_a_solution_is_unsolvable() {
    // (on a a) is reachable in the delete relaxation (pick up a, then stack a on a, since
    // the relaxation keeps (clear a)), but not really: the search must exhaust the space.
    let t = task(
        BLOCKS,
        "(define (problem none) (:domain blocks) (:objects a b - block)
           (:init (ontable a) (ontable b) (clear a) (clear b) (handempty))
           (:goal (on a a)))",
    );
    let cfg = SearchConfig {
        algorithm: Algorithm::Astar,
        heuristic: Heuristic::Blind,
        max_expansions: 100_000,
    };
    assert_eq!(search(&t, &cfg, None).0, SearchOutcome::Unsolvable);
}

const ROADS: &str = "(define (domain roads)
  (:requirements :strips :typing :negative-preconditions :equality :action-costs)
  (:types place)
  (:predicates (at ?p - place) (road ?a ?b - place) (toll ?a ?b - place) (closed ?p - place) (visited ?p - place))
  (:functions (total-cost) - number)
  (:action drive :parameters (?a ?b - place)
    :precondition (and (at ?a) (road ?a ?b) (not (toll ?a ?b)) (not (closed ?b)) (not (= ?a ?b)))
    :effect (and (at ?b) (visited ?b) (not (at ?a)) (increase (total-cost) 2)))
  (:action drive-toll :parameters (?a ?b - place)
    :precondition (and (at ?a) (road ?a ?b) (toll ?a ?b))
    :effect (and (at ?b) (visited ?b) (not (at ?a)) (increase (total-cost) 9)))
  (:action wait :parameters (?a - place)
    :precondition (and (at ?a) (not (visited ?a)))
    :effect (and (visited ?a) (increase (total-cost) 0))))";

#[test]
fn action_costs_negative_preconditions_and_equality() {
    // s → g directly is a toll road (9); s → a → b → g costs 2+2+2 = 6; c is closed, so the
    // cheaper-looking s → c → g (4) is not allowed; a self-loop road s → s is excluded by (= ?a ?b).
    let t = task(
        ROADS,
        "(define (problem r) (:domain roads) (:objects s a b c g - place)
           (:init (at s) (road s s) (road s g) (toll s g) (road s a) (road a b) (road b g)
                  (road s c) (road c g) (closed c) (= (total-cost) 0))
           (:goal (and (at g) (visited s)))
           (:metric minimize (total-cost)))",
    );
    // ... and the goal also needs (visited s): the zero-cost wait at s.
    optimal_and_satisficing(&t, 6);
    let (p, _) = plan(&t, Algorithm::Astar, Heuristic::Max);
    assert_eq!(p.len(), 4);
    // No ground drive into the closed place, and no self-loop.
    let names = |i: usize| {
        t.actions[i]
            .args
            .iter()
            .map(|&o| t.objects[o as usize].as_str())
            .collect::<Vec<_>>()
    };
    for (i, a) in t.actions.iter().enumerate() {
        if a.schema == 0 {
            let n = names(i);
            assert!(n[1] != "c" && n[0] != n[1], "{n:?}");
        }
    }
    // Negative goal literal: end anywhere but g after visiting b.
    let t2 = task(
        ROADS,
        "(define (problem r2) (:domain roads) (:objects s a b g - place)
           (:init (at s) (road s a) (road a b) (road b g) (road g s))
           (:goal (and (visited g) (not (at g)))))",
    );
    optimal_and_satisficing(&t2, 8);
}

#[test]
fn search_is_deterministic() {
    let t = task(
        BLOCKS,
        "(define (problem p) (:domain blocks) (:objects a b c d e - block)
           (:init (ontable a) (on b a) (on c b) (ontable d) (on e d) (clear c) (clear e) (handempty))
           (:goal (and (on a e) (on d c) (on b d))))",
    );
    let first = plan(&t, Algorithm::Gbfs, Heuristic::FF);
    for _ in 0..3 {
        assert_eq!(plan(&t, Algorithm::Gbfs, Heuristic::FF), first);
    }
}

#[test]
fn relaxed_unreachable_goal_is_detected_at_grounding() {
    let t = task(
        BLOCKS,
        "(define (problem p) (:domain blocks) (:objects a b - block)
           (:init (on a b) (ontable b) (clear a))
           (:goal (on b a)))",
    );
    // No handempty: nothing applies.
    assert!(!t.goal_reachable);
    assert_eq!(
        search(&t, &SearchConfig::default(), None).0,
        SearchOutcome::Unsolvable
    );
}

#[test]
fn expansion_limit_is_reported() {
    let t = task(
        BLOCKS,
        "(define (problem rev4) (:domain blocks) (:objects a b c d - block)
           (:init (on a b) (on b c) (on c d) (ontable d) (clear a) (handempty))
           (:goal (and (on d c) (on c b) (on b a))))",
    );
    let cfg = SearchConfig {
        algorithm: Algorithm::Astar,
        heuristic: Heuristic::Blind,
        max_expansions: 3,
    };
    assert_eq!(search(&t, &cfg, None).0, SearchOutcome::Limit);
}
