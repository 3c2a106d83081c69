//! Heuristic forward search over a grounded [`Task`]: greedy best-first, weighted A* and A*,
//! with the h_add, h_FF, h_max and blind heuristics. Deterministic: ties break by generation
//! order.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use crate::fxhash::FxMap;
use std::time::Instant;

use crate::ground::Task;

/// Which heuristic guides the search.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Heuristic {
    /// 0 everywhere (uniform-cost search under A*).
    Blind,
    /// h_max over action costs: admissible, for optimal A*.
    Max,
    /// h_add with cost + 1 per action (Fast Downward's "plus one"): informative, inadmissible.
    Add,
    /// h_FF: cost + 1 of each action of the relaxed plan extracted from h_add's best supporters.
    FF,
}

/// Which search algorithm orders the open list.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Algorithm {
    /// Greedy best-first: order by h (ties by g).
    Gbfs,
    /// Weighted A*: order by g + w·h.
    WeightedAstar {
        /// The weight w ≥ 1.
        weight: u32,
    },
    /// A*: order by g + h; optimal with [`Heuristic::Max`] or [`Heuristic::Blind`].
    Astar,
}

/// Search settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SearchConfig {
    /// Algorithm.
    pub algorithm: Algorithm,
    /// Heuristic.
    pub heuristic: Heuristic,
    /// Stop after this many expansions.
    pub max_expansions: usize,
}

impl Default for SearchConfig {
    /// Greedy best-first search with h_FF, at most 1 000 000 expansions.
    fn default() -> Self {
        Self {
            algorithm: Algorithm::Gbfs,
            heuristic: Heuristic::FF,
            max_expansions: 1_000_000,
        }
    }
}

/// How a search ended.
#[derive(Debug, Clone, PartialEq)]
pub enum SearchOutcome {
    /// A plan: ground action indices in order, and its total cost.
    Plan {
        /// Indices into [`Task::actions`].
        actions: Vec<usize>,
        /// Sum of the actions' costs.
        cost: u64,
    },
    /// The whole reachable space was searched (or the goal is unreachable in the relaxation).
    Unsolvable,
    /// The deadline or the expansion limit was hit.
    Limit,
}

/// Search statistics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SearchStats {
    /// States expanded.
    pub expanded: usize,
    /// States generated (successors, duplicates included).
    pub generated: usize,
}

/// Relaxed-planning-graph data for the heuristics.
struct Relaxed<'a> {
    task: &'a Task,
    /// Actions that have fact f as a precondition.
    consumers: Vec<Vec<u32>>,
    /// Actions without preconditions.
    no_pre: Vec<u32>,
}

const INF: u64 = u64::MAX / 4;

impl<'a> Relaxed<'a> {
    fn new(task: &'a Task) -> Self {
        let mut consumers = vec![Vec::new(); task.facts.len()];
        let mut no_pre = Vec::new();
        for (i, a) in task.actions.iter().enumerate() {
            if a.pre.is_empty() {
                no_pre.push(i as u32);
            }
            for &f in &a.pre {
                consumers[f as usize].push(i as u32);
            }
        }
        Self {
            task,
            consumers,
            no_pre,
        }
    }

    /// Evaluates heuristic `h` in `state`; `None` if the goal is relaxed-unreachable.
    fn eval(&self, h: Heuristic, state: &[u64]) -> Option<u64> {
        let t = self.task;
        if h == Heuristic::Blind {
            return Some(0);
        }
        let max = h == Heuristic::Max;
        let plus = if max { 0 } else { 1 };
        let nf = t.facts.len();
        let mut cost = vec![INF; nf];
        let mut support = vec![u32::MAX; nf];
        let mut unsat: Vec<u32> = t.actions.iter().map(|a| a.pre.len() as u32).collect();
        let mut acc: Vec<u64> = vec![0; t.actions.len()];
        let mut heap = BinaryHeap::new();
        for (f, c) in cost.iter_mut().enumerate() {
            if bit(state, f as u32) {
                *c = 0;
                heap.push(Reverse((0u64, f as u32)));
            }
        }
        let mut fire = |ai: u32,
                        heap: &mut BinaryHeap<Reverse<(u64, u32)>>,
                        cost: &mut Vec<u64>,
                        acc: &[u64]| {
            let a = &t.actions[ai as usize];
            let c = acc[ai as usize] + a.cost as u64 + plus;
            for &e in &a.add {
                if c < cost[e as usize] {
                    cost[e as usize] = c;
                    support[e as usize] = ai;
                    heap.push(Reverse((c, e)));
                }
            }
        };
        for &ai in &self.no_pre {
            fire(ai, &mut heap, &mut cost, &acc);
        }
        let mut goals_left = t.goal.len();
        let mut done = vec![false; nf];
        while let Some(Reverse((c, f))) = heap.pop() {
            if done[f as usize] || c > cost[f as usize] {
                continue;
            }
            done[f as usize] = true;
            if t.goal.binary_search(&f).is_ok() || t.goal.contains(&f) {
                goals_left -= 1;
                if goals_left == 0 && h != Heuristic::FF {
                    break;
                }
            }
            for &ai in &self.consumers[f as usize] {
                let i = ai as usize;
                acc[i] = if max { acc[i].max(c) } else { acc[i] + c };
                unsat[i] -= 1;
                if unsat[i] == 0 {
                    fire(ai, &mut heap, &mut cost, &acc);
                }
            }
            if goals_left == 0 {
                break;
            }
        }
        if t.goal.iter().any(|&g| cost[g as usize] >= INF) {
            return None;
        }
        Some(match h {
            Heuristic::Max => t.goal.iter().map(|&g| cost[g as usize]).max().unwrap_or(0),
            Heuristic::Add => t.goal.iter().map(|&g| cost[g as usize]).sum(),
            _ => {
                // Relaxed plan extraction from best supporters.
                let mut in_plan = vec![false; t.actions.len()];
                let mut marked = vec![false; nf];
                let mut stack: Vec<u32> = t.goal.clone();
                let mut total = 0u64;
                while let Some(f) = stack.pop() {
                    if marked[f as usize] || cost[f as usize] == 0 {
                        continue;
                    }
                    marked[f as usize] = true;
                    let ai = support[f as usize];
                    if !in_plan[ai as usize] {
                        in_plan[ai as usize] = true;
                        let a = &t.actions[ai as usize];
                        total += a.cost as u64 + 1;
                        stack.extend(&a.pre);
                    }
                }
                total
            }
        })
    }
}

fn bit(s: &[u64], f: u32) -> bool {
    s[(f / 64) as usize] >> (f % 64) & 1 == 1
}

fn applicable(task: &Task, a: usize, s: &[u64]) -> bool {
    let a = &task.actions[a];
    a.pre.iter().all(|&f| bit(s, f)) && a.pre_neg.iter().all(|&f| !bit(s, f))
}

/// The state after applying action `a` in `s`.
fn apply(task: &Task, a: usize, s: &[u64]) -> Vec<u64> {
    let a = &task.actions[a];
    let mut n = s.to_vec();
    for &f in &a.del {
        n[(f / 64) as usize] &= !(1 << (f % 64));
    }
    for &f in &a.add {
        n[(f / 64) as usize] |= 1 << (f % 64);
    }
    n
}

fn is_goal(task: &Task, s: &[u64]) -> bool {
    task.goal.iter().all(|&f| bit(s, f)) && task.goal_neg.iter().all(|&f| !bit(s, f))
}

/// Searches `task` for a plan; stops at `deadline` if given.
pub fn search(
    task: &Task,
    cfg: &SearchConfig,
    deadline: Option<Instant>,
) -> (SearchOutcome, SearchStats) {
    let mut stats = SearchStats::default();
    if !task.goal_reachable {
        return (SearchOutcome::Unsolvable, stats);
    }
    let words = task.facts.len().div_ceil(64).max(1);
    let mut init = vec![0u64; words];
    for &f in &task.init {
        init[(f / 64) as usize] |= 1 << (f % 64);
    }
    let mut goal_sorted = task.goal.clone();
    goal_sorted.sort_unstable();
    let sorted_task;
    let task = if goal_sorted != task.goal {
        sorted_task = Task {
            goal: goal_sorted,
            ..task.clone()
        };
        &sorted_task
    } else {
        task
    };
    let relaxed = Relaxed::new(task);
    // Nodes: state, parent, action, g.
    let mut states: Vec<Vec<u64>> = Vec::new();
    let mut parent: Vec<(usize, usize)> = Vec::new();
    let mut g: Vec<u64> = Vec::new();
    let mut closed: Vec<bool> = Vec::new();
    let mut index: FxMap<Vec<u64>, usize> = FxMap::default();
    let Some(h0) = relaxed.eval(cfg.heuristic, &init) else {
        return (SearchOutcome::Unsolvable, stats);
    };
    let key = |g: u64, h: u64| -> (u64, u64) {
        match cfg.algorithm {
            Algorithm::Gbfs => (h, g),
            Algorithm::WeightedAstar { weight } => (g + weight.max(1) as u64 * h, h),
            Algorithm::Astar => (g + h, h),
        }
    };
    let mut open = BinaryHeap::new();
    let mut counter = 0u64;
    index.insert(init.clone(), 0);
    states.push(init);
    parent.push((usize::MAX, usize::MAX));
    g.push(0);
    closed.push(false);
    open.push(Reverse((key(0, h0), counter, 0usize)));
    let mut hcache: FxMap<usize, Option<u64>> = FxMap::default();
    hcache.insert(0, Some(h0));
    while let Some(Reverse((_, _, n))) = open.pop() {
        if closed[n] {
            continue;
        }
        closed[n] = true;
        if is_goal(task, &states[n]) {
            let mut acts = Vec::new();
            let mut c = n;
            while parent[c].0 != usize::MAX {
                acts.push(parent[c].1);
                c = parent[c].0;
            }
            acts.reverse();
            return (
                SearchOutcome::Plan {
                    actions: acts,
                    cost: g[n],
                },
                stats,
            );
        }
        stats.expanded += 1;
        if stats.expanded > cfg.max_expansions
            || deadline.is_some_and(|d| stats.expanded % 64 == 0 && Instant::now() > d)
        {
            return (SearchOutcome::Limit, stats);
        }
        for a in 0..task.actions.len() {
            if !applicable(task, a, &states[n]) {
                continue;
            }
            stats.generated += 1;
            let s2 = apply(task, a, &states[n]);
            let g2 = g[n] + task.actions[a].cost as u64;
            let m = match index.get(&s2) {
                Some(&m) => {
                    if g2 >= g[m] {
                        continue;
                    }
                    g[m] = g2;
                    parent[m] = (n, a);
                    closed[m] = false;
                    m
                }
                None => {
                    let m = states.len();
                    index.insert(s2.clone(), m);
                    states.push(s2);
                    parent.push((n, a));
                    g.push(g2);
                    closed.push(false);
                    m
                }
            };
            let h = *hcache
                .entry(m)
                .or_insert_with(|| relaxed.eval(cfg.heuristic, &states[m]));
            if let Some(h) = h {
                counter += 1;
                open.push(Reverse((key(g2, h), counter, m)));
            }
        }
    }
    (SearchOutcome::Unsolvable, stats)
}

/// Checks that `plan` (indices into `task.actions`) is applicable from the initial state and
/// reaches the goal; returns the index of the first inapplicable action, or `plan.len()` if
/// the goal does not hold at the end, as the error.
pub fn validate(task: &Task, plan: &[usize]) -> Result<u64, usize> {
    let words = task.facts.len().div_ceil(64).max(1);
    let mut s = vec![0u64; words];
    for &f in &task.init {
        s[(f / 64) as usize] |= 1 << (f % 64);
    }
    let mut cost = 0;
    for (i, &a) in plan.iter().enumerate() {
        if !applicable(task, a, &s) {
            return Err(i);
        }
        s = apply(task, a, &s);
        cost += task.actions[a].cost as u64;
    }
    if is_goal(task, &s) {
        Ok(cost)
    } else {
        Err(plan.len())
    }
}
