//! Parser tests: the paper's files parse; bad input is reported with file, line and column.

use std::path::Path;

use tamp_symbolic::{
    load_domain, load_problem, load_streams, parse_domain, parse_problem, parse_streams, Domain,
    Literal, LoadError, ParseError,
};

const DOMAIN: &str = "(define (domain t)
  (:requirements :strips :typing :negative-preconditions :equality :action-costs)
  (:types block - object)
  (:predicates (on ?a ?b - block) (clear ?a - block) (static ?a - block) (ok ?a))
  (:functions (total-cost) - number)
  (:action move
    :parameters (?a ?b - block)
    :precondition (and (clear ?a) (not (on ?a ?b)) (not (= ?a ?b)))
    :effect (and (on ?a ?b) (not (clear ?b)) (increase (total-cost) 3))))";

fn domain() -> Domain {
    parse_domain("t.pddl", DOMAIN).unwrap()
}

fn at(e: &ParseError) -> (&str, u32, u32) {
    (&e.location.file, e.location.line, e.location.column)
}

#[test]
fn good_domain() {
    let d = domain();
    let a = &d.actions[0];
    assert_eq!(a.cost, 3);
    assert_eq!(
        a.params,
        [
            ("?a".to_string(), "block".to_string()),
            ("?b".to_string(), "block".to_string())
        ]
    );
    assert!(matches!(a.precondition[1], Literal::Neg(_)));
    assert!(matches!(a.precondition[2], Literal::NotEq(..)));
    assert!(!a.human);
    assert_eq!(a.delete.len(), 1);
}

#[test]
fn paper_files_parse() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("pddl");
    let d = load_domain(&dir.join("domain.pddl")).unwrap();
    let human: Vec<&str> = d
        .actions
        .iter()
        .filter(|a| a.human)
        .map(|a| a.name.as_str())
        .collect();
    assert_eq!(human, ["attach"]);
    let attach = d.actions.iter().find(|a| a.name == "attach").unwrap();
    assert_eq!(attach.params.len(), 7, "attach(o, g, p, q, p^, q^, o')");
    for p in ["atpose", "atgrasp", "atconf", "empty", "attached"] {
        assert!(d.fluent_predicates().contains(p), "{p}");
    }
    for c in [
        "grasp",
        "pose",
        "kin",
        "motion",
        "attachgrasp",
        "preattach",
        "goodattach",
        "humanattach",
    ] {
        assert!(
            d.predicate(c).is_some() && !d.fluent_predicates().contains(c),
            "{c}"
        );
    }
    let s = load_streams(&dir.join("stream.pddl"), &d).unwrap();
    assert!(s.iter().any(|s| s.is_test()));
    let outcome: Vec<&str> = s
        .iter()
        .filter(|s| s.human_outcome)
        .map(|s| s.name.as_str())
        .collect();
    assert_eq!(outcome, ["human-attach"]);
    for f in ["square.pddl", "tool_hang.pddl"] {
        load_problem(&dir.join(f), &d).unwrap();
    }
}

#[test]
fn missing_file_names_the_path() {
    let e = load_domain(Path::new("/nonexistent/d.pddl")).unwrap_err();
    assert!(matches!(e, LoadError::Io { .. }));
    assert!(e.to_string().contains("/nonexistent/d.pddl"), "{e}");
}

fn bad_domain(text: &str) -> ParseError {
    parse_domain("bad.pddl", text).unwrap_err()
}

#[test]
fn domain_errors_have_locations() {
    // Unknown predicate in a precondition: points at the atom.
    let e = bad_domain("(define (domain t) (:predicates (p))\n (:action a :parameters ()\n   :precondition (q) :effect (p)))");
    assert_eq!(at(&e), ("bad.pddl", 3, 18), "{e}");
    assert!(e.message.contains("unknown predicate 'q'"));
    assert!(e.to_string().starts_with("bad.pddl:3:18: "), "{e}");
    // Wrong arity.
    let e = bad_domain("(define (domain t) (:predicates (p ?x))\n (:action a :parameters (?x) :precondition (p) :effect (p ?x)))");
    assert_eq!(at(&e).1, 2);
    assert!(e.message.contains("takes 1 argument"), "{e}");
    // Undeclared variable.
    let e = bad_domain(
        "(define (domain t) (:predicates (p ?x))\n (:action a :parameters () :effect (p ?y)))",
    );
    assert!(e.message.contains("undeclared variable '?y'"), "{e}");
    assert_eq!(at(&e), ("bad.pddl", 2, 36));
    // Unbalanced parentheses.
    let e = bad_domain("(define (domain t)\n  (:predicates (p)");
    assert_eq!(at(&e), ("bad.pddl", 2, 3), "the innermost unclosed list");
    assert!(e.message.contains("never closed"));
    // Disjunction is not STRIPS.
    let e = bad_domain("(define (domain t) (:predicates (p))\n (:action a :parameters () :precondition (or (p) (p)) :effect (p)))");
    assert_eq!(at(&e), ("bad.pddl", 2, 43));
    assert!(e.message.contains("'or' is not supported"));
    // Non-integer cost.
    let e = bad_domain("(define (domain t) (:requirements :action-costs) (:predicates (p))\n (:action a :parameters () :effect (and (p) (increase (total-cost) 1.5))))");
    assert_eq!(at(&e), ("bad.pddl", 2, 68), "{e}");
    // A cost without :action-costs.
    let e = bad_domain("(define (domain t) (:predicates (p))\n (:action a :parameters () :effect (increase (total-cost) 1)))");
    assert!(e.message.contains(":action-costs"), "{e}");
    // :human takes no value.
    let e = bad_domain(
        "(define (domain t) (:predicates (p))\n (:action a :human yes :parameters () :effect (p)))",
    );
    assert_eq!(at(&e), ("bad.pddl", 2, 13));
    // Unknown requirement and type errors.
    let e = bad_domain("(define (domain t) (:requirements :fluents))");
    assert!(e.message.contains("unsupported requirement ':fluents'"));
    let e = bad_domain("(define (domain t) (:types a - b))");
    assert!(e.message.contains("undeclared parent 'b'"), "{e}");
    let e = bad_domain("(define (domain t) (:types a b) (:predicates (p ?x - a))\n (:action m :parameters (?y - b) :effect (p ?y)))");
    assert!(e.message.contains("has type 'b', expected 'a'"), "{e}");
    // Not a domain.
    let e = bad_domain("(define (problem t))");
    assert!(e.message.contains("expected (domain name)"), "{e}");
}

#[test]
fn human_flag_is_read() {
    let d = parse_domain(
        "h.pddl",
        "(define (domain h) (:predicates (p))\n (:action help :human :parameters () :effect (p)))",
    )
    .unwrap();
    assert!(d.actions[0].human);
}

#[test]
fn problem_good_and_bad() {
    let d = domain();
    let p = parse_problem(
        "p.pddl",
        "(define (problem p) (:domain t) (:objects a b - block)
           (:init (clear a) (clear b) (= (total-cost) 0))
           (:goal (and (on a b) (not (on b a))))
           (:metric minimize (total-cost)))",
        &d,
    )
    .unwrap();
    assert_eq!(p.init.len(), 2);
    assert_eq!(p.goal.len(), 2);
    let bad = |t: &str| parse_problem("p.pddl", t, &d).unwrap_err();
    let e = bad("(define (problem p) (:domain t) (:objects a - block)\n (:init (clear c)) (:goal (clear a)))");
    assert_eq!(at(&e), ("p.pddl", 2, 9));
    assert!(e.message.contains("unknown object 'c'"), "{e}");
    let e = bad("(define (problem p) (:domain other) (:goal (clear a)))");
    assert_eq!(at(&e), ("p.pddl", 1, 21));
    let e = bad("(define (problem p) (:domain t) (:objects a - block) (:init (clear ?x)) (:goal (clear a)))");
    assert!(e.message.contains("variable '?x' in :init"), "{e}");
    let e = bad("(define (problem p) (:domain t) (:objects a - block) (:init))");
    assert!(e.message.contains("no (:goal"), "{e}");
    let e = bad("(define (problem p) (:domain t)\n (:objects a - crate) (:goal (and)))");
    assert!(e.message.contains("unknown type 'crate'"), "{e}");
    assert_eq!(at(&e), ("p.pddl", 2, 2));
}

#[test]
fn streams_good_and_bad() {
    let d = domain();
    let s = parse_streams(
        "s.pddl",
        "(define (stream t)
           (:stream pick-ok :inputs (?a) :domain (static ?a) :certified (ok ?a))
           (:stream gen :inputs (?a) :domain (static ?a) :outputs (?b) :certified (and (ok ?b) (static ?b))))",
        &d,
    )
    .unwrap();
    assert!(s[0].is_test() && !s[1].is_test());
    assert_eq!(s[1].outputs, ["?b"]);
    let bad = |t: &str| parse_streams("s.pddl", t, &d).unwrap_err();
    // Certifying a fluent.
    let e = bad("(define (stream t)\n (:stream g :inputs (?a) :domain (static ?a) :outputs (?b) :certified (on ?a ?b)))");
    assert_eq!(at(&e), ("s.pddl", 2, 71));
    assert!(e.message.contains("'on' is a fluent"), "{e}");
    // An output in the domain.
    let e = bad("(define (stream t)\n (:stream g :inputs (?a) :domain (and (static ?a) (ok ?b)) :outputs (?b) :certified (ok ?b)))");
    assert!(e.message.contains("output '?b' used in :domain"), "{e}");
    assert_eq!(at(&e).1, 2);
    // An input without a domain fact.
    let e = bad("(define (stream t)\n (:stream g :inputs (?a ?c) :domain (static ?a) :outputs (?b) :certified (ok ?b)))");
    assert!(
        e.message.contains("input '?c' appears in no :domain fact"),
        "{e}"
    );
    assert_eq!(at(&e), ("s.pddl", 2, 2));
    // Unknown keyword, undeclared variable, missing value.
    let e = bad("(define (stream t)\n (:stream g :inputs (?a) :domain (static ?a) :fluents (?x) :certified (ok ?a)))");
    assert_eq!(at(&e), ("s.pddl", 2, 46));
    let e = bad(
        "(define (stream t)\n (:stream g :inputs (?a) :domain (static ?a) :certified (ok ?z)))",
    );
    assert!(e.message.contains("undeclared variable '?z'"), "{e}");
    let e = bad("(define (stream t)\n (:stream g :inputs :domain (static ?a) :certified (ok ?a)))");
    assert!(e.message.contains("':inputs' needs a value"), "{e}");
    // A human-outcome stream must certify a human action's precondition.
    let e = bad("(define (stream t)\n (:stream g :inputs (?a) :domain (static ?a) :outputs (?b) :human-outcome :certified (ok ?b)))");
    assert!(e.message.contains("human action"), "{e}");
    // Duplicate stream.
    let e = bad("(define (stream t)\n (:stream g :inputs (?a) :domain (static ?a) :certified (ok ?a))\n (:stream g :inputs (?a) :domain (static ?a) :certified (ok ?a)))");
    assert_eq!(at(&e), ("s.pddl", 3, 11));
}
