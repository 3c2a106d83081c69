//! The symbolic half of the TAMP planner: PDDL domains and problems, PDDLStream stream files,
//! grounding, heuristic search, and the adaptive (focused) stream algorithm with optimistic
//! human actions and deferred planning (paper Sec. 2–3 and its appendix on TAMP-gated
//! teleoperation).
//!
//! Pure Rust, no ROS. Continuous values come from a [`StreamEvaluator`] that the caller
//! implements (samplers, inverse kinematics, motion planning). See `README.md` for the file
//! formats, the human-action annotation and the algorithm.
//!
//! ```
//! use tamp_symbolic::{parse_domain, parse_problem, ground, search, SearchConfig, SearchOutcome};
//! let d = parse_domain("d.pddl", "(define (domain d) (:predicates (a) (b))
//!     (:action go :parameters () :precondition (a) :effect (and (b) (not (a)))))").unwrap();
//! let p = parse_problem("p.pddl", "(define (problem p) (:domain d) (:init (a)) (:goal (b)))", &d).unwrap();
//! let task = ground(&d, &p.objects, &p.init, &p.goal).unwrap();
//! let (outcome, _) = search(&task, &SearchConfig::default(), None);
//! assert!(matches!(outcome, SearchOutcome::Plan { cost: 1, .. }));
//! ```

pub mod error;
pub mod fake;
pub mod focused;
mod fxhash;
pub mod ground;
pub mod pddl;
pub mod search;
pub mod sexpr;

pub use error::{LoadError, ParseError, PlanError};
pub use focused::{
    simulate, solve, Arg, ObjRef, PlanLiteral, PlanStats, PlannedAction, PlannerConfig,
    SimulationError, Solution, StreamCall, StreamEvaluator, StreamResult, TampProblem,
};
pub use ground::{ground, GroundAction, Task};
pub use pddl::{
    load_domain, load_problem, load_streams, parse_domain, parse_problem, parse_streams, Action,
    Atom, Domain, GroundAtom, Literal, Problem, Stream, Term,
};
pub use search::{
    search, validate, Algorithm, Heuristic, SearchConfig, SearchOutcome, SearchStats,
};
pub use sexpr::Location;
