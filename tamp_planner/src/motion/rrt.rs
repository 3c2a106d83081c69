//! Bidirectional RRT-Connect (Kuffner & LaValle 2000) in joint space.
//!
//! One tree grows from the start, one from every valid goal at once (each goal is a root of
//! the goal tree, so a path to *any* goal ends the search). Each iteration samples a uniform
//! configuration inside the bounds, *extends* the current tree one step of at most
//! `range_rad` towards it, then *connects* the other tree towards the new node (repeated steps
//! of `range_rad` until it is reached or an edge collides), and swaps the trees. Before the
//! first iteration the straight line from the start to each goal is tried.
//!
//! Edges are checked with an [`EdgeCheck`] at `resolution_rad` (bisection order, with a small
//! safety clearance away from the start and goals); configurations and tree
//! buffers live in the planner and are reused across calls, so the loop allocates only when a
//! tree outgrows its largest previous size. The RNG is re-seeded from `seed` on every call:
//! the same problem and parameters give the same path.

use std::time::{Duration, Instant};

use rand::{rngs::ChaCha8Rng, RngExt, SeedableRng};

use super::nn::NearestNeighbors;
use super::space::{
    distance, interpolate, ArmConfig, ConfigError, EdgeCheck, JointBounds, ValidityChecker, ARM_DOF,
};

/// The finest edge resolution the planner accepts as "coarsest allowed", radians (1/32).
pub const MAX_RESOLUTION_RAD: f64 = 1.0 / 32.0;

/// RRT-Connect parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct RrtConnectParams {
    /// Longest edge added in one extension step, radians (Euclidean in joint space).
    pub range_rad: f64,
    /// Spacing of the configurations checked along an edge, radians; at most
    /// [`MAX_RESOLUTION_RAD`].
    pub resolution_rad: f64,
    /// Most iterations (sample, extend, connect) before giving up.
    pub max_iterations: u64,
    /// Wall-clock budget for one call, seconds.
    pub timeout_s: f64,
    /// RNG seed; the RNG is re-seeded from it on every call.
    pub seed: u64,
    /// Try the straight line from the start to each goal before growing trees.
    pub try_direct: bool,
    /// Clearance required of every configuration the planner creates (tree nodes and edge
    /// points), metres, on top of the checker's margin; see [`EdgeCheck`]. 0 disables it.
    pub clearance_m: f64,
    /// Distance from the start and goals over which the clearance ramps up from 0, radians.
    pub clearance_taper_rad: f64,
}

impl Default for RrtConnectParams {
    fn default() -> Self {
        Self {
            range_rad: 1.0,
            resolution_rad: MAX_RESOLUTION_RAD,
            max_iterations: 1_000_000,
            timeout_s: 1.0,
            seed: 0,
            try_direct: true,
            clearance_m: 0.003,
            clearance_taper_rad: 0.1,
        }
    }
}

/// Why planning did not produce a path.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// A parameter is out of range.
    #[error("invalid planner parameter {name}: {value} ({reason})")]
    InvalidParams {
        /// The parameter.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What is expected.
        reason: &'static str,
    },
    /// The start is not finite, out of bounds or in collision.
    #[error("invalid start configuration: {0}")]
    InvalidStart(ConfigError),
    /// No goal was given.
    #[error("no goal configuration given")]
    NoGoals,
    /// A goal is not finite or out of bounds (a malformed request, not a planning failure).
    #[error("goal {index} is malformed: {error}")]
    MalformedGoal {
        /// Index in the goal list.
        index: usize,
        /// What is wrong.
        error: ConfigError,
    },
    /// Every goal is in collision.
    #[error("all {count} goal configurations are in collision")]
    AllGoalsInCollision {
        /// Number of goals.
        count: usize,
    },
    /// The time or iteration budget ran out before the trees met.
    #[error("no path found within the budget ({reason}; {} iterations, {:.1} ms)",
        stats.iterations, stats.elapsed_s * 1e3)]
    NotSolved {
        /// Which budget ran out.
        reason: BudgetExhausted,
        /// What the search did.
        stats: PlanStats,
    },
}

/// Which budget ended an unsuccessful search.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BudgetExhausted {
    /// `timeout_s` elapsed.
    Time,
    /// `max_iterations` were used.
    Iterations,
}

impl std::fmt::Display for BudgetExhausted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            BudgetExhausted::Time => "time budget",
            BudgetExhausted::Iterations => "iteration budget",
        })
    }
}

/// Statistics of one planning call.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlanStats {
    /// Iterations of sample–extend–connect (0 when the direct line succeeded).
    pub iterations: u64,
    /// Nodes in the start tree at the end.
    pub start_tree_nodes: usize,
    /// Nodes in the goal tree at the end (goal roots included).
    pub goal_tree_nodes: usize,
    /// Configuration validity checks (edges and endpoints).
    pub collision_checks: u64,
    /// Goals dropped because they are in collision.
    pub goals_in_collision: usize,
    /// Whether the direct start–goal line was the answer.
    pub direct: bool,
    /// Wall-clock time of the call, seconds.
    pub elapsed_s: f64,
}

/// A collision-free path from the start to one of the goals.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionPlan {
    /// Waypoints; the first is the start and the last is `goals[goal_index]`, both exactly.
    pub path: Vec<ArmConfig>,
    /// Which goal was reached (index in the list given).
    pub goal_index: usize,
    /// What the search did.
    pub stats: PlanStats,
}

const NO_PARENT: u32 = u32::MAX;

#[derive(Debug, Clone, Default)]
struct Tree {
    nodes: Vec<ArmConfig>,
    parents: Vec<u32>,
    nn: NearestNeighbors,
}

impl Tree {
    fn clear(&mut self) {
        self.nodes.clear();
        self.parents.clear();
        self.nn.clear();
    }

    fn add(&mut self, q: ArmConfig, parent: u32) -> u32 {
        let i = self.nodes.len() as u32;
        self.nodes.push(q);
        self.parents.push(parent);
        self.nn.push(&q);
        i
    }

    /// Appends the configurations from node `i` up to its root.
    fn trace(&self, mut i: u32, out: &mut Vec<ArmConfig>) -> u32 {
        loop {
            out.push(self.nodes[i as usize]);
            let p = self.parents[i as usize];
            if p == NO_PARENT {
                return i;
            }
            i = p;
        }
    }
}

enum Grow {
    Trapped,
    /// Added a node (its index).
    Advanced(u32),
}

/// A reusable RRT-Connect planner (trees and RNG are kept between calls).
#[derive(Debug)]
pub struct RrtConnect {
    bounds: JointBounds,
    params: RrtConnectParams,
    edge: EdgeCheck,
    trees: [Tree; 2],
    /// For each root of the goal tree, the index of its goal in the caller's list.
    goal_of_root: Vec<usize>,
    rng: ChaCha8Rng,
}

impl RrtConnect {
    /// A planner sampling inside `bounds`.
    pub fn new(bounds: JointBounds, params: RrtConnectParams) -> Result<Self, PlanError> {
        check_params(&params)?;
        Ok(Self {
            bounds,
            rng: ChaCha8Rng::seed_from_u64(params.seed),
            edge: edge_check(&params),
            params,
            trees: Default::default(),
            goal_of_root: Vec::new(),
        })
    }

    /// The parameters.
    pub fn params(&self) -> &RrtConnectParams {
        &self.params
    }

    /// Replaces the parameters (e.g. a new seed or budget per request).
    pub fn set_params(&mut self, params: RrtConnectParams) -> Result<(), PlanError> {
        check_params(&params)?;
        self.edge = edge_check(&params);
        self.params = params;
        Ok(())
    }

    /// The edge check of the last call (its terminals are that call's start and valid goals):
    /// what a shortcutter must use to keep the path's guarantees.
    pub fn edge_check(&self) -> &EdgeCheck {
        &self.edge
    }

    /// The sampling bounds.
    pub fn bounds(&self) -> &JointBounds {
        &self.bounds
    }

    /// Plans from `start` to any of `goals`. The start must be valid; goals that are in
    /// collision are dropped (counted in the stats) as long as one remains.
    pub fn plan<C: ValidityChecker + ?Sized>(
        &mut self,
        checker: &mut C,
        start: &ArmConfig,
        goals: &[ArmConfig],
    ) -> Result<MotionPlan, PlanError> {
        let t0 = Instant::now();
        let checks0 = checker.checks();
        let budget = Duration::from_secs_f64(self.params.timeout_s);
        self.bounds.check(start).map_err(PlanError::InvalidStart)?;
        if goals.is_empty() {
            return Err(PlanError::NoGoals);
        }
        for (index, g) in goals.iter().enumerate() {
            self.bounds
                .check(g)
                .map_err(|error| PlanError::MalformedGoal { index, error })?;
        }
        if !checker.is_valid(start) {
            return Err(PlanError::InvalidStart(ConfigError::InCollision));
        }
        self.rng = ChaCha8Rng::seed_from_u64(self.params.seed);
        for t in &mut self.trees {
            t.clear();
        }
        self.goal_of_root.clear();
        self.trees[0].add(*start, NO_PARENT);
        for (i, g) in goals.iter().enumerate() {
            if checker.is_valid(g) {
                self.trees[1].add(*g, NO_PARENT);
                self.goal_of_root.push(i);
            }
        }
        let goals_in_collision = goals.len() - self.goal_of_root.len();
        if self.goal_of_root.is_empty() {
            return Err(PlanError::AllGoalsInCollision { count: goals.len() });
        }
        self.edge
            .set_terminals(self.trees[0].nodes.iter().chain(&self.trees[1].nodes));
        let mut stats = PlanStats {
            goals_in_collision,
            ..PlanStats::default()
        };
        let finish = |this: &Self, checker: &C, mut stats: PlanStats| {
            stats.start_tree_nodes = this.trees[0].nodes.len();
            stats.goal_tree_nodes = this.trees[1].nodes.len();
            stats.collision_checks = checker.checks() - checks0;
            stats.elapsed_s = t0.elapsed().as_secs_f64();
            stats
        };

        if self.params.try_direct {
            for r in 0..self.goal_of_root.len() {
                let g = self.trees[1].nodes[r];
                if self.edge.segment_valid(checker, start, &g, false) {
                    stats.direct = true;
                    return Ok(MotionPlan {
                        path: vec![*start, g],
                        goal_index: self.goal_of_root[r],
                        stats: finish(self, checker, stats),
                    });
                }
            }
        }

        let (mut a, mut b) = (0usize, 1usize);
        loop {
            if stats.iterations >= self.params.max_iterations {
                return Err(PlanError::NotSolved {
                    reason: BudgetExhausted::Iterations,
                    stats: finish(self, checker, stats),
                });
            }
            if t0.elapsed() >= budget {
                return Err(PlanError::NotSolved {
                    reason: BudgetExhausted::Time,
                    stats: finish(self, checker, stats),
                });
            }
            stats.iterations += 1;
            let target = self.sample();
            if let Grow::Advanced(new_a) = self.extend(a, checker, &target) {
                let q_new = self.trees[a].nodes[new_a as usize];
                if let Some(last_b) = self.connect(b, checker, &q_new) {
                    let plan = self.assemble(a, new_a, last_b);
                    return Ok(MotionPlan {
                        path: plan.0,
                        goal_index: plan.1,
                        stats: finish(self, checker, stats),
                    });
                }
            }
            std::mem::swap(&mut a, &mut b);
        }
    }

    fn sample(&mut self) -> ArmConfig {
        let mut q = [0.0; ARM_DOF];
        for (j, v) in q.iter_mut().enumerate() {
            let (lo, hi) = (self.bounds.lower[j], self.bounds.upper[j]);
            *v = lo + (hi - lo) * self.rng.random::<f64>();
        }
        q
    }

    /// One step of at most `range_rad` from the nearest node of tree `t` towards `target`.
    fn extend<C: ValidityChecker + ?Sized>(
        &mut self,
        t: usize,
        checker: &mut C,
        target: &ArmConfig,
    ) -> Grow {
        let tree = &mut self.trees[t];
        let near = tree.nn.nearest(target).expect("trees have a root") as u32;
        let q_near = tree.nodes[near as usize];
        let d = distance(&q_near, target);
        if d == 0.0 {
            return Grow::Trapped;
        }
        let q_new = if d > self.params.range_rad {
            interpolate(&q_near, target, self.params.range_rad / d)
        } else {
            *target
        };
        if self.edge.segment_valid(checker, &q_near, &q_new, true) {
            Grow::Advanced(tree.add(q_new, near))
        } else {
            Grow::Trapped
        }
    }

    /// Grows tree `t` from its node nearest `target` in steps of `range_rad` until `target`
    /// is reached (returns the node the last edge to `target` starts from; `target` itself,
    /// already in the other tree, is not added) or an edge collides (`None`).
    fn connect<C: ValidityChecker + ?Sized>(
        &mut self,
        t: usize,
        checker: &mut C,
        target: &ArmConfig,
    ) -> Option<u32> {
        let range = self.params.range_rad;
        let tree = &mut self.trees[t];
        let edge = &self.edge;
        let mut from = tree.nn.nearest(target).expect("trees have a root") as u32;
        loop {
            let q_from = tree.nodes[from as usize];
            let d = distance(&q_from, target);
            if d <= range {
                // `target` is valid (it is a node of the other tree).
                return edge
                    .segment_valid(checker, &q_from, target, false)
                    .then_some(from);
            }
            let q_new = interpolate(&q_from, target, range / d);
            if !edge.segment_valid(checker, &q_from, &q_new, true) {
                return None;
            }
            from = tree.add(q_new, from);
        }
    }

    /// The path through node `na` of tree `a` and node `nb` of the other tree (joined by a
    /// valid edge), start first; and the goal reached.
    fn assemble(&self, a: usize, na: u32, nb: u32) -> (Vec<ArmConfig>, usize) {
        let mut from_a = Vec::new();
        let mut from_b = Vec::new();
        let root_a = self.trees[a].trace(na, &mut from_a);
        let root_b = self.trees[1 - a].trace(nb, &mut from_b);
        if a == 0 {
            // from_a runs node → start; from_b runs node → goal.
            from_a.reverse();
            from_a.extend_from_slice(&from_b);
            (from_a, self.goal_of_root[root_b as usize])
        } else {
            from_b.reverse();
            from_b.extend_from_slice(&from_a);
            (from_b, self.goal_of_root[root_a as usize])
        }
    }
}

fn check_params(p: &RrtConnectParams) -> Result<(), PlanError> {
    let bad = |name, value, reason| {
        Err(PlanError::InvalidParams {
            name,
            value,
            reason,
        })
    };
    if !(p.range_rad.is_finite() && p.range_rad > 0.0) {
        return bad("range_rad", p.range_rad, "must be finite and > 0");
    }
    if !(p.resolution_rad > 0.0 && p.resolution_rad <= MAX_RESOLUTION_RAD) {
        return bad(
            "resolution_rad",
            p.resolution_rad,
            "must be > 0 and at most 1/32 rad",
        );
    }
    if !(p.timeout_s.is_finite() && p.timeout_s >= 0.0) {
        return bad("timeout_s", p.timeout_s, "must be finite and >= 0");
    }
    if !(p.clearance_m.is_finite() && p.clearance_m >= 0.0) {
        return bad("clearance_m", p.clearance_m, "must be finite and >= 0");
    }
    if !(p.clearance_taper_rad.is_finite() && p.clearance_taper_rad > 0.0) {
        return bad(
            "clearance_taper_rad",
            p.clearance_taper_rad,
            "must be finite and > 0",
        );
    }
    Ok(())
}

fn edge_check(p: &RrtConnectParams) -> EdgeCheck {
    EdgeCheck::new(p.resolution_rad, p.clearance_m, p.clearance_taper_rad)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::space::path_valid;

    /// A slab obstacle in joint space: invalid when |q0| < 0.2 unless |q1| > 2.5 (a wall with
    /// a gap at the top and bottom of joint 1's range).
    struct Wall {
        n: u64,
    }

    impl ValidityChecker for Wall {
        fn is_clear(&mut self, q: &ArmConfig, _clearance_m: f64) -> bool {
            self.n += 1;
            !(q[0].abs() < 0.2 && q[1].abs() < 2.5)
        }
        fn checks(&self) -> u64 {
            self.n
        }
    }

    fn bounds() -> JointBounds {
        JointBounds::new([-3.0; ARM_DOF], [3.0; ARM_DOF]).unwrap()
    }

    #[test]
    fn goes_around_a_wall_and_is_deterministic() {
        let mut start = [0.0; ARM_DOF];
        start[0] = -1.0;
        let mut goal = [0.0; ARM_DOF];
        goal[0] = 1.0;
        let mut p = RrtConnect::new(
            bounds(),
            RrtConnectParams {
                seed: 3,
                ..Default::default()
            },
        )
        .unwrap();
        let plan = p.plan(&mut Wall { n: 0 }, &start, &[goal]).unwrap();
        assert_eq!(plan.path.first(), Some(&start));
        assert_eq!(plan.path.last(), Some(&goal));
        assert!(!plan.stats.direct);
        assert!(path_valid(&mut Wall { n: 0 }, &plan.path, 1.0 / 64.0));
        let again = p.plan(&mut Wall { n: 0 }, &start, &[goal]).unwrap();
        assert_eq!(plan.path, again.path);
    }

    #[test]
    fn reaches_the_only_valid_goal_and_reports_its_index() {
        let mut start = [0.0; ARM_DOF];
        start[0] = -1.0;
        let blocked = [0.0; ARM_DOF]; // inside the wall
        let mut goal = [0.0; ARM_DOF];
        goal[0] = 1.0;
        let mut p = RrtConnect::new(bounds(), RrtConnectParams::default()).unwrap();
        let plan = p
            .plan(&mut Wall { n: 0 }, &start, &[blocked, goal])
            .unwrap();
        assert_eq!(plan.goal_index, 1);
        assert_eq!(plan.stats.goals_in_collision, 1);
        assert_eq!(plan.path.last(), Some(&goal));
    }

    #[test]
    fn bad_inputs_are_reported() {
        let mut p = RrtConnect::new(bounds(), RrtConnectParams::default()).unwrap();
        let ok = [1.0; ARM_DOF];
        let inside = [0.0; ARM_DOF];
        let mut far = [1.0; ARM_DOF];
        far[2] = 4.0;
        let w = &mut Wall { n: 0 };
        assert_eq!(
            p.plan(w, &inside, &[ok]),
            Err(PlanError::InvalidStart(ConfigError::InCollision))
        );
        assert!(matches!(
            p.plan(w, &far, &[ok]),
            Err(PlanError::InvalidStart(ConfigError::OutOfBounds {
                joint: 2,
                ..
            }))
        ));
        assert_eq!(p.plan(w, &ok, &[]), Err(PlanError::NoGoals));
        assert!(matches!(
            p.plan(w, &ok, &[ok, far]),
            Err(PlanError::MalformedGoal { index: 1, .. })
        ));
        assert_eq!(
            p.plan(w, &ok, &[inside, inside]),
            Err(PlanError::AllGoalsInCollision { count: 2 })
        );
        for (range, res) in [(0.0, 0.01), (1.0, 0.05), (1.0, 0.0), (f64::NAN, 0.01)] {
            assert!(matches!(
                RrtConnect::new(
                    bounds(),
                    RrtConnectParams {
                        range_rad: range,
                        resolution_rad: res,
                        ..Default::default()
                    }
                ),
                Err(PlanError::InvalidParams { .. })
            ));
        }
    }

    #[test]
    fn an_unreachable_goal_exhausts_the_iteration_budget() {
        // The wall spans the whole range of joint 1: the two halves are disconnected.
        struct Full;
        impl ValidityChecker for Full {
            fn is_clear(&mut self, q: &ArmConfig, _clearance_m: f64) -> bool {
                q[0].abs() >= 0.2
            }
            fn checks(&self) -> u64 {
                0
            }
        }
        let mut start = [0.0; ARM_DOF];
        start[0] = -1.0;
        let mut goal = [0.0; ARM_DOF];
        goal[0] = 1.0;
        let mut p = RrtConnect::new(
            bounds(),
            RrtConnectParams {
                max_iterations: 500,
                timeout_s: 60.0,
                ..Default::default()
            },
        )
        .unwrap();
        match p.plan(&mut Full, &start, &[goal]) {
            Err(PlanError::NotSolved {
                reason: BudgetExhausted::Iterations,
                stats,
            }) => assert_eq!(stats.iterations, 500),
            other => panic!("expected the iteration budget to run out, got {other:?}"),
        }
    }
}
