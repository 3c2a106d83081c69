//! The adaptive (focused) stream algorithm, in the spirit of PDDLStream's, with optimistic human
//! actions and deferred planning.
//!
//! One iteration: (1) instantiate streams optimistically from the known facts, each instance
//! getting fresh optimistic output objects, up to the complexity bound; (2) ground and search;
//! (3) from the plan, take the stream instances whose optimistic facts it uses (the *stream
//! plan*) and evaluate them in order through a [`StreamEvaluator`], binding optimistic outputs
//! to real values. A failed instance is disabled and the loop replans; when search finds nothing
//! the complexity bound rises and disabled instances come back (each call made raises an
//! instance's complexity, so new samples are drawn lazily). Outputs of `:human-outcome` streams
//! are never evaluated, and instances that depend on them are deferred: the plan marks the
//! actions that wait for replanning.

use crate::fxhash::{FxMap, FxSet};
use std::fmt;
use std::time::Instant;

use crate::error::PlanError;
use crate::ground::ground_keys;
use crate::pddl::{Domain, GroundAtom, Literal, Problem, Stream, Term};
use crate::search::{search, SearchConfig, SearchOutcome};

/// An input of a stream call: a problem object (by name) or a value a stream produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ObjRef<'a, V> {
    /// An object of the problem or domain, e.g. `nut`, `q0`; the evaluator maps names to the
    /// observed state.
    Named(&'a str),
    /// A value an earlier stream call returned.
    Value(&'a V),
}

/// One call of a stream on real inputs.
#[derive(Debug, Clone)]
pub struct StreamCall<'a, V> {
    /// Stream name as declared in the stream file.
    pub stream: &'a str,
    /// Inputs, in the declared order.
    pub inputs: Vec<ObjRef<'a, V>>,
    /// How many times this stream was called before on these inputs (0 for the first call):
    /// generators should return a new sample each call.
    pub call_index: u32,
    /// A seed for this call, derived from the planner's seed, the stream, the inputs and the
    /// call index: use it to seed the sampler so results are reproducible.
    pub seed: u64,
}

/// What a stream call produced.
#[derive(Debug, Clone, PartialEq)]
pub enum StreamResult<V> {
    /// One output tuple (as many values as the stream declares outputs; none for a test that
    /// passed). The certified facts then hold for the inputs and these outputs.
    Success(Vec<V>),
    /// No output this time (a sampler failure or a failed test).
    Failure,
}

/// The continuous half of the planner: evaluates streams on real values.
pub trait StreamEvaluator {
    /// A continuous value (pose, grasp, configuration, trajectory…).
    type Value: Clone + fmt::Debug;
    /// Evaluates one stream call.
    fn evaluate(&mut self, call: &StreamCall<'_, Self::Value>) -> StreamResult<Self::Value>;
    /// A typical duration of one call of `stream`, seconds, used to balance sampling against
    /// search deterministically (default 100 µs).
    fn expected_time_s(&self, stream: &str) -> f64 {
        let _ = stream;
        1e-4
    }
}

/// Planner parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannerConfig {
    /// Wall-clock budget for the whole request, seconds.
    pub time_budget_s: f64,
    /// Seed from which every stream call's seed derives.
    pub seed: u64,
    /// First complexity bound (0 = only facts known initially).
    pub initial_complexity: u32,
    /// Give up when the bound would exceed this.
    pub max_complexity: u32,
    /// Symbolic search settings.
    pub search: SearchConfig,
    /// Sampling/search time balance: when search fails and the sampling effort is below
    /// `balance` × the search effort, disabled instances are re-sampled eagerly before
    /// the bound rises (PDDLStream's adaptive time split).
    /// Efforts are estimates, so that a seed gives the same plan on any machine: a stream call
    /// costs [`StreamEvaluator::expected_time_s`], a search costs `search_unit_s` per ground
    /// action and per expanded state.
    pub balance: f64,
    /// Estimated search cost per ground action and per expanded state, seconds.
    pub search_unit_s: f64,
    /// How many times a generator that fails on a plan skeleton is called again at once (each
    /// call with the next call index and seed) before its instance is disabled; 0 disables at
    /// the first failure (PDDLStream's plain adaptive behaviour).
    pub retries: u32,
    /// Most optimistic stream instances per iteration (a guard against blow-up).
    pub max_optimistic_instances: usize,
}

impl Default for PlannerConfig {
    /// 2 s budget, seed 0, complexity 0…12, GBFS + h_FF, balance 1 with 1 µs search units,
    /// 2 retries, 20 000 instances.
    fn default() -> Self {
        Self {
            time_budget_s: 2.0,
            seed: 0,
            initial_complexity: 0,
            max_complexity: 12,
            search: SearchConfig::default(),
            balance: 1.0,
            search_unit_s: 1e-6,
            retries: 2,
            max_optimistic_instances: 20_000,
        }
    }
}

/// A planning problem: domain, streams and problem, parsed.
#[derive(Debug, Clone, Copy)]
pub struct TampProblem<'a> {
    /// The domain.
    pub domain: &'a Domain,
    /// Stream declarations.
    pub streams: &'a [Stream],
    /// The problem (objects, initial facts, goal).
    pub problem: &'a Problem,
}

/// A plan argument.
#[derive(Debug, Clone, PartialEq)]
pub enum Arg<V> {
    /// A problem object, by name.
    Named(String),
    /// A value a stream produced; `label` is its symbol in the plan (e.g. `#q3`).
    Value {
        /// Symbol.
        label: String,
        /// The value.
        value: V,
    },
    /// A value not planned now: it is a human action's outcome or depends on one (`^` labels,
    /// e.g. `^q2` for the paper's q̂₂). Planned when replanning after the human action.
    Deferred {
        /// Symbol.
        label: String,
        /// The stream that would produce it.
        stream: String,
    },
}

impl<V> Arg<V> {
    /// The argument's symbol.
    pub fn label(&self) -> &str {
        match self {
            Arg::Named(s) => s,
            Arg::Value { label, .. } | Arg::Deferred { label, .. } => label,
        }
    }
}

/// An expected effect of a planned action.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlanLiteral {
    /// `false` for a delete effect.
    pub positive: bool,
    /// Predicate.
    pub predicate: String,
    /// Argument symbols (see [`Arg::label`]).
    pub args: Vec<String>,
}

impl fmt::Display for PlanLiteral {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let a = GroundAtom {
            predicate: self.predicate.clone(),
            args: self.args.clone(),
        };
        if self.positive {
            write!(f, "{a}")
        } else {
            write!(f, "(not {a})")
        }
    }
}

/// One action of a plan.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedAction<V> {
    /// Schema name.
    pub name: String,
    /// Arguments in the schema's parameter order.
    pub args: Vec<Arg<V>>,
    /// Whether a human performs it (the schema's `:human` flag).
    pub human: bool,
    /// Whether some argument is deferred (the action is only a placeholder until replanning).
    pub deferred: bool,
    /// Expected effects.
    pub effects: Vec<PlanLiteral>,
}

impl<V> fmt::Display for PlannedAction<V> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}(", self.name)?;
        for (i, a) in self.args.iter().enumerate() {
            write!(f, "{}{}", if i > 0 { ", " } else { "" }, a.label())?;
        }
        write!(f, ")")?;
        if self.human {
            write!(f, " [human]")?;
        }
        if self.deferred {
            write!(f, " [deferred]")?;
        }
        Ok(())
    }
}

/// Planning statistics.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PlanStats {
    /// Plan-then-evaluate iterations.
    pub iterations: usize,
    /// Searches that found a plan skeleton.
    pub skeletons: usize,
    /// Time spent grounding and searching, seconds.
    pub search_s: f64,
    /// Time spent in the evaluator, seconds.
    pub sampling_s: f64,
    /// Stream calls made.
    pub stream_calls: usize,
    /// Stream calls that failed.
    pub failed_calls: usize,
    /// The complexity bound of the final iteration.
    pub complexity: u32,
    /// Optimistic stream instances of the final iteration.
    pub optimistic_instances: usize,
    /// Ground actions of the final search.
    pub ground_actions: usize,
    /// Stream calls made eagerly to balance sampling against search (part of `stream_calls`).
    pub eager_calls: usize,
}

/// A plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution<V> {
    /// Actions in order (empty when the goal already holds).
    pub actions: Vec<PlannedAction<V>>,
    /// Total action cost.
    pub cost: u64,
    /// Index of the first human action: the executor hands over there and replans after it;
    /// later actions are a provisional continuation.
    pub replan_after: Option<usize>,
    /// Statistics.
    pub stats: PlanStats,
}

#[derive(Debug, Clone)]
enum Obj<V> {
    Named(String),
    Real { label: String, value: V },
    Optimistic { label: String },
    Deferred { label: String, stream: usize },
}

impl<V> Obj<V> {
    fn label(&self) -> &str {
        match self {
            Obj::Named(s) => s,
            Obj::Real { label, .. } | Obj::Optimistic { label } | Obj::Deferred { label, .. } => {
                label
            }
        }
    }
}

#[derive(Debug, Default, Clone)]
struct InstanceState {
    calls: u32,
    disabled: bool,
    test_failed: bool,
    test_passed: bool,
}

/// A fact: (index in [`Domain::predicates`], object ids).
type FactKey = (u32, Vec<usize>);

/// Optimistic facts: complexity and producing optimistic instance.
type OptFacts = FxMap<FactKey, (u32, Option<usize>)>;

struct OptInstance {
    stream: usize,
    inputs: Vec<usize>,
    outputs: Vec<usize>,
    complexity: u32,
    /// Optimistic facts in its domain (their producers come first).
    domain_producers: Vec<usize>,
}

/// splitmix64 step.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn hash_str(h: u64, s: &str) -> u64 {
    s.bytes().fold(mix(h ^ 0x51), |h, b| mix(h ^ b as u64))
}

/// Plans `tp` with the adaptive algorithm, calling `evaluator` for stream outputs.
pub fn solve<E: StreamEvaluator>(
    tp: TampProblem<'_>,
    evaluator: &mut E,
    cfg: &PlannerConfig,
) -> Result<Solution<E::Value>, PlanError> {
    Planner::new(tp, cfg)?.run(evaluator)
}

struct Planner<'a, V> {
    tp: TampProblem<'a>,
    cfg: &'a PlannerConfig,
    start: Instant,
    objs: Vec<Obj<V>>,
    obj_type: Vec<String>,
    by_name: FxMap<String, usize>,
    /// Real facts (initial and certified) with their complexity.
    facts: FxMap<FactKey, u32>,
    fact_order: Vec<FactKey>,
    instances: FxMap<(usize, Vec<usize>), InstanceState>,
    stats: PlanStats,
    /// Serial number for object labels.
    serial: u64,
    /// Estimated search effort so far, seconds (deterministic; see [`PlannerConfig::balance`]).
    search_effort_s: f64,
    /// Estimated sampling effort so far, seconds.
    sampling_effort_s: f64,
    stream_preds: FxSet<String>,
    /// Predicate name → index in [`Domain::predicates`].
    pred_ids: FxMap<String, u32>,
}

impl<'a, V: Clone + fmt::Debug> Planner<'a, V> {
    fn new(tp: TampProblem<'a>, cfg: &'a PlannerConfig) -> Result<Self, PlanError> {
        let mut p = Planner {
            tp,
            cfg,
            start: Instant::now(),
            objs: Vec::new(),
            obj_type: Vec::new(),
            by_name: FxMap::default(),
            facts: FxMap::default(),
            fact_order: Vec::new(),
            instances: FxMap::default(),
            stats: PlanStats::default(),
            pred_ids: tp
                .domain
                .predicates
                .iter()
                .enumerate()
                .map(|(i, p)| (p.name.clone(), i as u32))
                .collect(),
            serial: 0,
            search_effort_s: 0.0,
            sampling_effort_s: 0.0,
            stream_preds: tp
                .streams
                .iter()
                .flat_map(|s| s.certified.iter().map(|a| a.predicate.clone()))
                .collect(),
        };
        for (n, t) in tp.domain.constants.iter().chain(&tp.problem.objects) {
            if !p.by_name.contains_key(n) {
                p.by_name.insert(n.clone(), p.objs.len());
                p.objs.push(Obj::Named(n.clone()));
                p.obj_type.push(t.clone());
            }
        }
        for a in &tp.problem.init {
            let args =
                a.args
                    .iter()
                    .map(|n| {
                        p.by_name.get(n).copied().ok_or_else(|| {
                            PlanError::Invalid(format!("unknown object '{n}' in {a}"))
                        })
                    })
                    .collect::<Result<Vec<_>, _>>()?;
            let pid = p.pred_ids[&a.predicate];
            p.add_fact((pid, args), 0);
        }
        let fluent = tp.domain.fluent_predicates();
        for s in tp.streams {
            for a in s.domain.iter().chain(&s.certified) {
                if fluent.contains(&a.predicate) || tp.domain.predicate(&a.predicate).is_none() {
                    return Err(PlanError::Invalid(format!(
                        "stream '{}' uses '{}', which is not a static predicate of the domain",
                        s.name, a.predicate
                    )));
                }
            }
        }
        Ok(p)
    }

    fn add_fact(&mut self, k: FactKey, c: u32) {
        if let Some(old) = self.facts.get_mut(&k) {
            *old = (*old).min(c);
        } else {
            self.facts.insert(k.clone(), c);
            self.fact_order.push(k);
        }
    }

    /// A successful stream call on `inputs`: checks that it returned one value per declared
    /// output, makes a real object of each value, and adds the stream's certified facts at
    /// `complexity`. Returns the new objects in `:outputs` order.
    fn bind_stream_outputs(
        &mut self,
        stream: &'a Stream,
        inputs: &[usize],
        values: Vec<V>,
        complexity: u32,
    ) -> Result<Vec<usize>, PlanError> {
        if values.len() != stream.outputs.len() {
            return Err(PlanError::Invalid(format!(
                "stream '{}' returned {} value(s), it declares {} output(s)",
                stream.name,
                values.len(),
                stream.outputs.len()
            )));
        }
        let mut full: FxMap<&str, usize> = stream
            .inputs
            .iter()
            .map(String::as_str)
            .zip(inputs.iter().copied())
            .collect();
        let mut outs = Vec::with_capacity(values.len());
        for (output, value) in stream.outputs.iter().zip(values) {
            let var = output.trim_start_matches('?');
            self.serial += 1;
            let label = format!("#{var}{}", self.serial);
            let r = self.new_obj(Obj::Real { label, value });
            full.insert(output, r);
            outs.push(r);
        }
        for a in &stream.certified {
            let args = a
                .args
                .iter()
                .map(|t| match t {
                    Term::Var(v) => full[v.as_str()],
                    Term::Const(c) => self.by_name[c],
                })
                .collect();
            self.add_fact((self.pred_ids[&a.predicate], args), complexity);
        }
        Ok(outs)
    }

    fn new_obj(&mut self, o: Obj<V>) -> usize {
        self.objs.push(o);
        self.obj_type.push(crate::pddl::OBJECT_TYPE.to_string());
        self.objs.len() - 1
    }

    fn timeout(&self, k: u32) -> PlanError {
        PlanError::Timeout {
            budget_s: self.cfg.time_budget_s,
            iterations: self.stats.iterations,
            complexity: k,
        }
    }

    fn run<E: StreamEvaluator<Value = V>>(mut self, ev: &mut E) -> Result<Solution<V>, PlanError> {
        let deadline =
            self.start + std::time::Duration::from_secs_f64(self.cfg.time_budget_s.max(0.0));
        let mut k = self.cfg.initial_complexity;
        loop {
            if Instant::now() > deadline {
                return Err(self.timeout(k));
            }
            self.stats.iterations += 1;
            self.stats.complexity = k;
            let t0 = Instant::now();
            let n_real_objs = self.objs.len();
            let (opt, opt_facts, opt_order) = self.instantiate(k);
            self.stats.optimistic_instances = opt.len();
            // Ground over named, real and optimistic objects.
            let names: Vec<String> = self.objs.iter().map(|o| o.label().to_string()).collect();
            let types: Vec<&str> = self.obj_type.iter().map(String::as_str).collect();
            let init: Vec<(u32, Vec<u32>)> = self
                .fact_order
                .iter()
                .chain(&opt_order)
                .map(|(p, args)| (*p, args.iter().map(|&o| o as u32).collect()))
                .collect();
            let task = ground_keys(self.tp.domain, names, &types, init, &self.tp.problem.goal)
                .map_err(|e| PlanError::Invalid(e.to_string()))?;
            self.stats.ground_actions = task.actions.len();
            let (outcome, sstats) = search(&task, &self.cfg.search, Some(deadline));
            self.search_effort_s +=
                (task.actions.len() + sstats.expanded) as f64 * self.cfg.search_unit_s;
            self.stats.search_s += t0.elapsed().as_secs_f64();
            let (plan, cost) = match outcome {
                SearchOutcome::Plan { actions, cost } => (actions, cost),
                SearchOutcome::Limit => {
                    self.truncate_objs(n_real_objs);
                    return Err(self.timeout(k));
                }
                SearchOutcome::Unsolvable => {
                    self.truncate_objs(n_real_objs);
                    if k >= self.cfg.max_complexity {
                        return Err(PlanError::ComplexityExhausted {
                            max_complexity: self.cfg.max_complexity,
                            iterations: self.stats.iterations,
                        });
                    }
                    self.eager_sampling(ev, deadline, k)?;
                    k += 1;
                    for st in self.instances.values_mut() {
                        st.disabled = false;
                    }
                    continue;
                }
            };
            self.stats.skeletons += 1;
            // Task object ids equal planner object ids (domain constants come first in both, in
            // the same order, and ground() keeps first occurrences).
            let domain = self.tp.domain;
            // Stream plan: the producers of every optimistic static fact the plan relies on.
            let mut needed: Vec<usize> = Vec::new();
            let mut mark = vec![false; opt.len()];
            for &ai in &plan {
                let ga = &task.actions[ai];
                let schema = &domain.actions[ga.schema];
                for l in &schema.precondition {
                    let Literal::Pos(a) = l else { continue };
                    if !self.stream_preds.contains(&a.predicate) {
                        continue;
                    }
                    let args: Vec<usize> = a
                        .args
                        .iter()
                        .map(|t| match t {
                            Term::Var(v) => {
                                ga.args[schema
                                    .params
                                    .iter()
                                    .position(|(n, _)| n == v)
                                    .expect("checked")] as usize
                            }
                            Term::Const(c) => self.by_name[c],
                        })
                        .collect();
                    if let Some(&(_, Some(prod))) =
                        opt_facts.get(&(self.pred_ids[&a.predicate], args))
                    {
                        collect(prod, &opt, &mut mark, &mut needed);
                    }
                }
            }
            needed.sort_unstable();
            // Evaluate along the skeleton.
            let mut bind: FxMap<usize, usize> = FxMap::default();
            let mut failed = false;
            for &ii in &needed {
                let inst = &opt[ii];
                let stream = &self.tp.streams[inst.stream];
                let inputs: Vec<usize> = inst
                    .inputs
                    .iter()
                    .map(|o| *bind.get(o).unwrap_or(o))
                    .collect();
                let deferred = stream.human_outcome
                    || inputs.iter().any(|&o| {
                        matches!(self.objs[o], Obj::Deferred { .. } | Obj::Optimistic { .. })
                    });
                if deferred {
                    for (j, &out) in inst.outputs.iter().enumerate() {
                        let var = stream.outputs[j].trim_start_matches('?');
                        self.serial += 1;
                        let label = format!("^{var}{}", self.serial);
                        let d = self.new_obj(Obj::Deferred {
                            label,
                            stream: inst.stream,
                        });
                        bind.insert(out, d);
                    }
                    continue;
                }
                if Instant::now() > deadline {
                    return Err(self.timeout(k));
                }
                let key = (inst.stream, inputs.clone());
                let st = self.instances.entry(key.clone()).or_default().clone();
                if st.test_passed {
                    continue;
                }
                if st.disabled || st.test_failed {
                    failed = true;
                    break;
                }
                // Call the stream; a failed generator is re-sampled up to `retries` times
                // before its instance is disabled.
                let mut attempt = 0;
                let result = loop {
                    let calls = self.instances[&key].calls;
                    let mut seed = mix(self.cfg.seed ^ mix(inst.stream as u64 + 1));
                    for &o in &inputs {
                        seed = hash_str(seed, self.objs[o].label());
                    }
                    seed = mix(seed ^ calls as u64);
                    let call = StreamCall {
                        stream: &stream.name,
                        inputs: inputs
                            .iter()
                            .map(|&o| match &self.objs[o] {
                                Obj::Real { value, .. } => ObjRef::Value(value),
                                other => ObjRef::Named(other.label()),
                            })
                            .collect(),
                        call_index: calls,
                        seed,
                    };
                    let ts = Instant::now();
                    let result = ev.evaluate(&call);
                    self.sampling_effort_s += ev.expected_time_s(&stream.name);
                    self.stats.sampling_s += ts.elapsed().as_secs_f64();
                    self.stats.stream_calls += 1;
                    self.instances.get_mut(&key).expect("inserted above").calls += 1;
                    match result {
                        StreamResult::Failure
                            if !stream.is_test()
                                && attempt < self.cfg.retries
                                && Instant::now() <= deadline =>
                        {
                            self.stats.failed_calls += 1;
                            attempt += 1;
                        }
                        r => break r,
                    }
                };
                let complexity = inst.complexity;
                let st = self.instances.get_mut(&key).expect("inserted above");
                match result {
                    StreamResult::Success(values) => {
                        if stream.is_test() {
                            st.test_passed = true;
                        }
                        let outs = self.bind_stream_outputs(stream, &inputs, values, complexity)?;
                        for (&out, r) in inst.outputs.iter().zip(outs) {
                            bind.insert(out, r);
                        }
                    }
                    StreamResult::Failure => {
                        self.stats.failed_calls += 1;
                        if stream.is_test() {
                            st.test_failed = true;
                        } else {
                            st.disabled = true;
                        }
                        failed = true;
                        break;
                    }
                }
            }
            if failed {
                // Drop optimistic objects (they are renumbered each iteration), keep real ones.
                self.compact_optimistic(n_real_objs);
                continue;
            }
            // Build the solution with bound arguments.
            let mut actions = Vec::with_capacity(plan.len());
            for &ai in &plan {
                let ga = &task.actions[ai];
                let schema = &domain.actions[ga.schema];
                let ids: Vec<usize> = ga
                    .args
                    .iter()
                    .map(|&o| *bind.get(&(o as usize)).unwrap_or(&(o as usize)))
                    .collect();
                let args: Vec<Arg<V>> = ids.iter().map(|&o| self.arg(o)).collect();
                let deferred = args.iter().any(|a| matches!(a, Arg::Deferred { .. }));
                let label_of = |t: &Term| -> String {
                    match t {
                        Term::Var(v) => args[schema
                            .params
                            .iter()
                            .position(|(n, _)| n == v)
                            .expect("checked")]
                        .label()
                        .to_string(),
                        Term::Const(c) => c.clone(),
                    }
                };
                let effects = schema
                    .add
                    .iter()
                    .map(|a| (true, a))
                    .chain(schema.delete.iter().map(|a| (false, a)))
                    .map(|(positive, a)| PlanLiteral {
                        positive,
                        predicate: a.predicate.clone(),
                        args: a.args.iter().map(label_of).collect(),
                    })
                    .collect();
                actions.push(PlannedAction {
                    name: schema.name.clone(),
                    args,
                    human: schema.human,
                    deferred,
                    effects,
                });
            }
            let replan_after = actions.iter().position(|a| a.human);
            return Ok(Solution {
                actions,
                cost,
                replan_after,
                stats: self.stats,
            });
        }
    }

    fn arg(&self, o: usize) -> Arg<V> {
        match &self.objs[o] {
            Obj::Named(n) => Arg::Named(n.clone()),
            Obj::Real { label, value } => Arg::Value {
                label: label.clone(),
                value: value.clone(),
            },
            Obj::Deferred { label, stream } => Arg::Deferred {
                label: label.clone(),
                stream: self.tp.streams[*stream].name.clone(),
            },
            Obj::Optimistic { label } => Arg::Deferred {
                label: label.clone(),
                stream: String::new(),
            },
        }
    }

    /// Removes objects from `n` on (only optimistic ones exist there when nothing was bound).
    fn truncate_objs(&mut self, n: usize) {
        self.objs.truncate(n);
        self.obj_type.truncate(n);
    }

    /// Removes the optimistic and deferred objects created after index `n`, keeping real ones
    /// (facts refer to real objects by index, so those must not move: real objects made in
    /// this iteration are moved down and their facts renumbered).
    fn compact_optimistic(&mut self, n: usize) {
        let mut remap: FxMap<usize, usize> = FxMap::default();
        let mut kept = Vec::new();
        for (i, o) in self.objs.drain(n..).enumerate() {
            if let Obj::Real { .. } = o {
                remap.insert(n + i, n + kept.len());
                kept.push(o);
            }
        }
        self.obj_type.truncate(n);
        for o in kept {
            self.objs.push(o);
            self.obj_type.push(crate::pddl::OBJECT_TYPE.to_string());
        }
        if remap.iter().all(|(a, b)| a == b) {
            return;
        }
        let re = |v: &mut Vec<usize>| {
            for o in v.iter_mut() {
                if let Some(&m) = remap.get(o) {
                    *o = m;
                }
            }
        };
        let old: Vec<(FactKey, u32)> = self
            .fact_order
            .drain(..)
            .map(|k| {
                let c = self.facts[&k];
                (k, c)
            })
            .collect();
        self.facts.clear();
        for ((p, mut args), c) in old {
            re(&mut args);
            self.add_fact((p, args), c);
        }
        let insts: Vec<_> = self.instances.drain().collect();
        for ((s, mut inputs), st) in insts {
            re(&mut inputs);
            self.instances.insert((s, inputs), st);
        }
    }

    /// When search failed and sampling has had less than its share of the time, call the
    /// disabled generator instances again (in a fixed order) before the bound rises.
    fn eager_sampling<E: StreamEvaluator<Value = V>>(
        &mut self,
        ev: &mut E,
        deadline: Instant,
        k: u32,
    ) -> Result<(), PlanError> {
        let mut keys: Vec<(usize, Vec<usize>)> = self
            .instances
            .iter()
            .filter(|(_, s)| s.disabled)
            .map(|(k, _)| k.clone())
            .collect();
        keys.sort();
        for key in keys {
            if self.sampling_effort_s >= self.cfg.balance * self.search_effort_s
                || Instant::now() > deadline
            {
                break;
            }
            let stream = &self.tp.streams[key.0];
            let st = self.instances[&key].clone();
            let mut seed = mix(self.cfg.seed ^ mix(key.0 as u64 + 1));
            for &o in &key.1 {
                seed = hash_str(seed, self.objs[o].label());
            }
            seed = mix(seed ^ st.calls as u64);
            let call = StreamCall {
                stream: &stream.name,
                inputs: key
                    .1
                    .iter()
                    .map(|&o| match &self.objs[o] {
                        Obj::Real { value, .. } => ObjRef::Value(value),
                        other => ObjRef::Named(other.label()),
                    })
                    .collect(),
                call_index: st.calls,
                seed,
            };
            let ts = Instant::now();
            let result = ev.evaluate(&call);
            self.sampling_effort_s += ev.expected_time_s(&stream.name);
            self.stats.sampling_s += ts.elapsed().as_secs_f64();
            self.stats.stream_calls += 1;
            self.stats.eager_calls += 1;
            let complexity = self.input_complexity(key.0, &key.1) + 1 + st.calls;
            self.instances.get_mut(&key).expect("listed").calls += 1;
            match result {
                StreamResult::Success(values) => {
                    self.bind_stream_outputs(stream, &key.1, values, complexity)?;
                }
                StreamResult::Failure => self.stats.failed_calls += 1,
            }
        }
        let _ = k;
        Ok(())
    }

    fn input_complexity(&self, stream: usize, inputs: &[usize]) -> u32 {
        let s = &self.tp.streams[stream];
        let map: FxMap<&str, usize> = s
            .inputs
            .iter()
            .map(String::as_str)
            .zip(inputs.iter().copied())
            .collect();
        s.domain
            .iter()
            .map(|a| {
                let args: Vec<usize> = a
                    .args
                    .iter()
                    .map(|t| match t {
                        Term::Var(v) => map[v.as_str()],
                        Term::Const(c) => self.by_name[c],
                    })
                    .collect();
                self.facts
                    .get(&(self.pred_ids[&a.predicate], args))
                    .copied()
                    .unwrap_or(0)
            })
            .max()
            .unwrap_or(0)
    }

    /// Optimistic instantiation up to complexity `k`: returns the instances and the optimistic
    /// facts (with complexity and producing instance; real facts are not repeated). Creates
    /// optimistic objects at the end of `self.objs`.
    fn instantiate(&mut self, k: u32) -> (Vec<OptInstance>, OptFacts, Vec<FactKey>) {
        let mut all: FxMap<FactKey, (u32, Option<usize>)> = self
            .facts
            .iter()
            .map(|(f, &c)| (f.clone(), (c, None)))
            .collect();
        let mut by_pred: Vec<Vec<Vec<usize>>> = vec![Vec::new(); self.tp.domain.predicates.len()];
        for (p, a) in &self.fact_order {
            by_pred[*p as usize].push(a.clone());
        }
        let mut opt_facts: FxMap<FactKey, (u32, Option<usize>)> = FxMap::default();
        let mut opt_order: Vec<FactKey> = Vec::new();
        let mut opt_serial = 0u64;
        let mut insts: Vec<OptInstance> = Vec::new();
        let mut seen: FxSet<(usize, Vec<usize>)> = FxSet::default();
        loop {
            let mut created = Vec::new();
            for (si, s) in self.tp.streams.iter().enumerate() {
                let mut tuples = Vec::new();
                let mut b: FxMap<&str, usize> = FxMap::default();
                join_stream(
                    s,
                    0,
                    &by_pred,
                    &self.pred_ids,
                    &self.by_name,
                    &mut b,
                    &mut tuples,
                );
                for inputs in tuples {
                    if seen.contains(&(si, inputs.clone())) {
                        continue;
                    }
                    let all_real = inputs
                        .iter()
                        .all(|&o| !matches!(self.objs[o], Obj::Optimistic { .. }));
                    let st = if all_real {
                        self.instances
                            .get(&(si, inputs.clone()))
                            .cloned()
                            .unwrap_or_default()
                    } else {
                        InstanceState::default()
                    };
                    if st.disabled || st.test_failed || st.test_passed {
                        continue;
                    }
                    // Complexity: the highest complexity of the domain facts + 1 + calls so far.
                    let map: FxMap<&str, usize> = s
                        .inputs
                        .iter()
                        .map(String::as_str)
                        .zip(inputs.iter().copied())
                        .collect();
                    let mut c_in = 0;
                    let mut producers = Vec::new();
                    for a in &s.domain {
                        let args: Vec<usize> = a
                            .args
                            .iter()
                            .map(|t| match t {
                                Term::Var(v) => map[v.as_str()],
                                Term::Const(c) => self.by_name[c],
                            })
                            .collect();
                        if let Some(&(c, p)) = all.get(&(self.pred_ids[&a.predicate], args)) {
                            c_in = c_in.max(c);
                            producers.extend(p);
                        }
                    }
                    let c = c_in + 1 + st.calls;
                    // Over the bound now, but a cheaper producer of a domain fact may still
                    // appear in a later round, so the tuple is not marked as seen.
                    if c > k || insts.len() + created.len() >= self.cfg.max_optimistic_instances {
                        continue;
                    }
                    seen.insert((si, inputs.clone()));
                    created.push((si, inputs, c, producers));
                }
            }
            if created.is_empty() {
                break;
            }
            for (si, inputs, c, producers) in created {
                let s = &self.tp.streams[si];
                let id = insts.len();
                let mut full: FxMap<&str, usize> = s
                    .inputs
                    .iter()
                    .map(String::as_str)
                    .zip(inputs.iter().copied())
                    .collect();
                let mut outputs = Vec::new();
                for v in &s.outputs {
                    opt_serial += 1;
                    let label = format!("~{}{}", v.trim_start_matches('?'), opt_serial);
                    let o = self.new_obj(Obj::Optimistic { label });
                    outputs.push(o);
                    full.insert(v, o);
                }
                for a in &s.certified {
                    let args: Vec<usize> = a
                        .args
                        .iter()
                        .map(|t| match t {
                            Term::Var(v) => full[v.as_str()],
                            Term::Const(cn) => self.by_name[cn],
                        })
                        .collect();
                    let key = (self.pred_ids[&a.predicate], args);
                    if all.get(&key).is_some_and(|&(old, _)| old <= c) {
                        continue;
                    }
                    if !all.contains_key(&key) {
                        by_pred[key.0 as usize].push(key.1.clone());
                    }
                    all.insert(key.clone(), (c, Some(id)));
                    if opt_facts.insert(key.clone(), (c, Some(id))).is_none() {
                        opt_order.push(key);
                    }
                }
                insts.push(OptInstance {
                    stream: si,
                    inputs,
                    outputs,
                    complexity: c,
                    domain_producers: producers,
                });
            }
        }
        (insts, opt_facts, opt_order)
    }
}

fn collect(i: usize, opt: &[OptInstance], mark: &mut [bool], out: &mut Vec<usize>) {
    if mark[i] {
        return;
    }
    mark[i] = true;
    for &p in &opt[i].domain_producers {
        collect(p, opt, mark, out);
    }
    out.push(i);
}

/// Joins a stream's domain atoms against the fact relations; yields input tuples.
fn join_stream<'s>(
    s: &'s Stream,
    i: usize,
    rel: &[Vec<Vec<usize>>],
    pred_ids: &FxMap<String, u32>,
    names: &FxMap<String, usize>,
    b: &mut FxMap<&'s str, usize>,
    out: &mut Vec<Vec<usize>>,
) {
    let Some(a) = s.domain.get(i) else {
        out.push(s.inputs.iter().map(|v| b[v.as_str()]).collect());
        return;
    };
    let tuples = &rel[pred_ids[&a.predicate] as usize];
    't: for t in tuples {
        let mut set: Vec<&str> = Vec::new();
        for (term, &o) in a.args.iter().zip(t) {
            let ok = match term {
                Term::Const(c) => names.get(c) == Some(&o),
                Term::Var(v) => match b.get(v.as_str()) {
                    Some(&x) => x == o,
                    None => {
                        b.insert(v, o);
                        set.push(v);
                        true
                    }
                },
            };
            if !ok {
                for v in set {
                    b.remove(v);
                }
                continue 't;
            }
        }
        join_stream(s, i + 1, rel, pred_ids, names, b, out);
        for v in set {
            b.remove(v);
        }
    }
}

/// A plan that does not replay symbolically (see [`simulate`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SimulationError {
    /// Action `index` has a fluent precondition that does not hold.
    #[error("action {index} ({action}): precondition {literal} does not hold")]
    Precondition {
        /// Index in the plan.
        index: usize,
        /// The action, rendered.
        action: String,
        /// The failing literal.
        literal: String,
    },
    /// The goal does not hold after the last action.
    #[error("goal literal {0} does not hold at the end of the plan")]
    Goal(String),
}

/// Replays `solution` on the fluent facts of `problem`: every action's fluent preconditions
/// (positive, negative and equalities) must hold in turn, and the goal at the end. Arguments are
/// compared by their labels, so deferred values are consistent symbols.
pub fn simulate<V>(
    domain: &Domain,
    problem: &Problem,
    solution: &Solution<V>,
) -> Result<(), SimulationError> {
    let fluent = domain.fluent_predicates();
    let mut state: FxSet<GroundAtom> = problem
        .init
        .iter()
        .filter(|a| fluent.contains(&a.predicate))
        .cloned()
        .collect();
    for (index, act) in solution.actions.iter().enumerate() {
        let schema = domain
            .actions
            .iter()
            .find(|a| a.name == act.name)
            .ok_or_else(|| SimulationError::Precondition {
                index,
                action: act.to_string(),
                literal: "(unknown action)".into(),
            })?;
        let label = |t: &Term| -> String {
            match t {
                Term::Var(v) => act.args[schema
                    .params
                    .iter()
                    .position(|(n, _)| n == v)
                    .expect("checked")]
                .label()
                .to_string(),
                Term::Const(c) => c.clone(),
            }
        };
        let ground = |a: &crate::pddl::Atom| GroundAtom {
            predicate: a.predicate.clone(),
            args: a.args.iter().map(label).collect(),
        };
        for l in &schema.precondition {
            let (ok, text) = match l {
                Literal::Pos(a) if fluent.contains(&a.predicate) => {
                    (state.contains(&ground(a)), ground(a).to_string())
                }
                Literal::Neg(a) if fluent.contains(&a.predicate) => {
                    (!state.contains(&ground(a)), format!("(not {})", ground(a)))
                }
                Literal::Eq(x, y) => (
                    label(x) == label(y),
                    format!("(= {} {})", label(x), label(y)),
                ),
                Literal::NotEq(x, y) => (
                    label(x) != label(y),
                    format!("(not (= {} {}))", label(x), label(y)),
                ),
                _ => (true, String::new()),
            };
            if !ok {
                return Err(SimulationError::Precondition {
                    index,
                    action: act.to_string(),
                    literal: text,
                });
            }
        }
        for a in &schema.delete {
            state.remove(&ground(a));
        }
        for a in &schema.add {
            state.insert(ground(a));
        }
    }
    let name = |t: &Term| match t {
        Term::Var(s) | Term::Const(s) => s.clone(),
    };
    for l in &problem.goal {
        let (ok, text) = match l {
            Literal::Pos(a) | Literal::Neg(a) => {
                let g = GroundAtom {
                    predicate: a.predicate.clone(),
                    args: a.args.iter().map(name).collect(),
                };
                let holds = if fluent.contains(&a.predicate) {
                    state.contains(&g)
                } else {
                    problem.init.contains(&g)
                };
                (holds == matches!(l, Literal::Pos(_)), g.to_string())
            }
            Literal::Eq(x, y) => (name(x) == name(y), format!("(= {} {})", name(x), name(y))),
            Literal::NotEq(x, y) => (
                name(x) != name(y),
                format!("(not (= {} {}))", name(x), name(y)),
            ),
        };
        if !ok {
            return Err(SimulationError::Goal(text));
        }
    }
    Ok(())
}
