//! Grounding: from a domain, objects and an initial fact set to a propositional STRIPS task.
//!
//! Grounding is relaxed-reachability driven (as in Fast Downward's translator): an action
//! instance is made only when its positive preconditions are reachable in the delete relaxation
//! from the initial state, found by joining the precondition atoms against the reachable facts,
//! so large object sets with few applicable combinations stay cheap. Static predicates (that no
//! action changes) are evaluated here and vanish from the task.

use crate::fxhash::{FxMap, FxSet};

use crate::pddl::{Action, Domain, GroundAtom, Literal, Term};

/// A ground action of a [`Task`].
#[derive(Debug, Clone, PartialEq)]
pub struct GroundAction {
    /// Index of the schema in [`Domain::actions`].
    pub schema: usize,
    /// Object ids bound to the schema's parameters, in order.
    pub args: Vec<u32>,
    /// Fluent facts that must hold.
    pub pre: Vec<u32>,
    /// Fluent facts that must not hold.
    pub pre_neg: Vec<u32>,
    /// Facts made true.
    pub add: Vec<u32>,
    /// Facts made false (applied before the adds, so an action that adds and deletes a fact
    /// leaves it true).
    pub del: Vec<u32>,
    /// Action cost.
    pub cost: u32,
}

/// A propositional planning task over fluent facts.
#[derive(Debug, Clone)]
pub struct Task {
    /// Object names by id.
    pub objects: Vec<String>,
    /// Fluent facts by id: (predicate, object ids).
    pub facts: Vec<(String, Vec<u32>)>,
    /// Ground actions.
    pub actions: Vec<GroundAction>,
    /// Facts true initially.
    pub init: Vec<u32>,
    /// Facts the goal requires.
    pub goal: Vec<u32>,
    /// Facts the goal forbids.
    pub goal_neg: Vec<u32>,
    /// False when a positive goal fact is unreachable even in the delete relaxation (then the
    /// task has no solution and `goal` may be incomplete).
    pub goal_reachable: bool,
}

impl Task {
    /// Renders fact `f` as `(pred a b)`.
    pub fn fact_name(&self, f: u32) -> String {
        let (p, args) = &self.facts[f as usize];
        let a: Vec<&str> = args
            .iter()
            .map(|&o| self.objects[o as usize].as_str())
            .collect();
        GroundAtom {
            predicate: p.clone(),
            args: a.iter().map(|s| s.to_string()).collect(),
        }
        .to_string()
    }
}

/// Error: the goal or initial state names an object not in the object list.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("unknown object '{0}' in the initial state or goal")]
pub struct UnknownObject(pub String);

type Key = (u32, Vec<u32>);

struct Schema<'a> {
    action: &'a Action,
    /// Positive preconditions as (predicate id, per-arg: Ok(param index) / Err(object id)).
    pos: Vec<(u32, Vec<Result<usize, u32>>)>,
    /// Parameters that no positive precondition binds.
    free: Vec<usize>,
}

/// Grounds `domain` over `objects` (name, type) from the initial atoms `init` (static and
/// fluent together) towards the ground goal `goal`.
pub fn ground(
    domain: &Domain,
    objects: &[(String, String)],
    init: &[GroundAtom],
    goal: &[Literal],
) -> Result<Task, UnknownObject> {
    let mut obj_id: FxMap<&str, u32> = FxMap::default();
    let mut obj_names = Vec::new();
    let mut obj_types = Vec::new();
    for (n, t) in domain.constants.iter().chain(objects) {
        if !obj_id.contains_key(n.as_str()) {
            obj_id.insert(n, obj_names.len() as u32);
            obj_names.push(n.clone());
            obj_types.push(t.as_str());
        }
    }
    let pred_id: FxMap<&str, u32> = domain
        .predicates
        .iter()
        .enumerate()
        .map(|(i, p)| (p.name.as_str(), i as u32))
        .collect();
    let mut init_keys = Vec::with_capacity(init.len());
    for a in init {
        let Some(&p) = pred_id.get(a.predicate.as_str()) else {
            continue;
        };
        let args = a
            .args
            .iter()
            .map(|s| {
                obj_id
                    .get(s.as_str())
                    .copied()
                    .ok_or_else(|| UnknownObject(s.to_string()))
            })
            .collect::<Result<Vec<_>, _>>()?;
        init_keys.push((p, args));
    }
    ground_keys(domain, obj_names, &obj_types, init_keys, goal)
}

/// [`ground`] on interned input: object names and types by id (domain constants first, names
/// unique) and initial atoms as (index in [`Domain::predicates`], object ids).
pub(crate) fn ground_keys(
    domain: &Domain,
    obj_names: Vec<String>,
    obj_types: &[&str],
    init_keys: Vec<(u32, Vec<u32>)>,
    goal: &[Literal],
) -> Result<Task, UnknownObject> {
    let obj_id: FxMap<&str, u32> = obj_names
        .iter()
        .enumerate()
        .rev()
        .map(|(i, n)| (n.as_str(), i as u32))
        .collect();
    let pred_names: Vec<&str> = domain.predicates.iter().map(|p| p.name.as_str()).collect();
    let pred_id: FxMap<&str, u32> = pred_names
        .iter()
        .enumerate()
        .map(|(i, p)| (*p, i as u32))
        .collect();
    let fluent = domain.fluent_predicates();
    let is_fluent: Vec<bool> = pred_names.iter().map(|p| fluent.contains(*p)).collect();
    let resolve = |name: &str| {
        obj_id
            .get(name)
            .copied()
            .ok_or_else(|| UnknownObject(name.to_string()))
    };

    // Reachable atoms per predicate.
    let mut rel: Vec<Vec<Vec<u32>>> = vec![Vec::new(); pred_names.len()];
    let mut known: FxSet<Key> = FxSet::default();
    for (p, args) in &init_keys {
        if known.insert((*p, args.clone())) {
            rel[*p as usize].push(args.clone());
        }
    }
    let static_true: FxSet<Key> = known
        .iter()
        .filter(|(p, _)| !is_fluent[*p as usize])
        .cloned()
        .collect();

    let schemas: Vec<Schema> = domain
        .actions
        .iter()
        .map(|action| {
            let pidx = |v: &str| action.params.iter().position(|(n, _)| n == v);
            let mut pos = Vec::new();
            let mut bound = vec![false; action.params.len()];
            for l in &action.precondition {
                if let Literal::Pos(a) = l {
                    let args = a
                        .args
                        .iter()
                        .map(|t| match t {
                            Term::Var(v) => Ok(pidx(v).expect("checked by the parser")),
                            Term::Const(c) => {
                                Err(obj_id.get(c.as_str()).copied().unwrap_or(u32::MAX))
                            }
                        })
                        .collect::<Vec<_>>();
                    for i in args.iter().flatten() {
                        bound[*i] = true;
                    }
                    pos.push((pred_id[a.predicate.as_str()], args));
                }
            }
            // Static atoms first (their relations are final), then larger arity first.
            pos.sort_by_key(|(p, a)| (is_fluent[*p as usize], std::cmp::Reverse(a.len())));
            let free = (0..action.params.len()).filter(|&i| !bound[i]).collect();
            Schema { action, pos, free }
        })
        .collect();

    let type_ok = |o: u32, t: &str| domain.is_subtype(obj_types[o as usize], t);
    let term_obj = |t: &Term, binding: &[u32], a: &Action| -> u32 {
        match t {
            Term::Var(v) => binding[a.params.iter().position(|(n, _)| n == v).expect("checked")],
            Term::Const(c) => obj_id.get(c.as_str()).copied().unwrap_or(u32::MAX),
        }
    };

    let mut instances: Vec<(usize, Vec<u32>)> = Vec::new();
    let mut seen: FxSet<(usize, Vec<u32>)> = FxSet::default();
    loop {
        let mut new_atoms: Vec<Key> = Vec::new();
        // Index of this pass: (predicate, position, object) → tuples.
        let mut index: FxMap<(u32, usize, u32), Vec<u32>> = FxMap::default();
        for (p, tuples) in rel.iter().enumerate() {
            for (ti, t) in tuples.iter().enumerate() {
                for (pos, &o) in t.iter().enumerate() {
                    index.entry((p as u32, pos, o)).or_default().push(ti as u32);
                }
            }
        }
        let idx = Index {
            rel: &rel,
            index: &index,
        };
        for (si, s) in schemas.iter().enumerate() {
            let mut bindings = Vec::new();
            let mut b = vec![u32::MAX; s.action.params.len()];
            join(&s.pos, 0, &idx, &mut b, &mut bindings);
            for b in bindings {
                // Enumerate free parameters over typed objects.
                let mut full = vec![b];
                for &fi in &s.free {
                    let ty = &s.action.params[fi].1;
                    let mut next = Vec::new();
                    for partial in &full {
                        for o in 0..obj_names.len() as u32 {
                            if type_ok(o, ty) {
                                let mut p = partial.clone();
                                p[fi] = o;
                                next.push(p);
                            }
                        }
                    }
                    full = next;
                }
                for binding in full {
                    let ok = s
                        .action
                        .params
                        .iter()
                        .enumerate()
                        .all(|(i, (_, t))| type_ok(binding[i], t))
                        && s.action.precondition.iter().all(|l| match l {
                            Literal::Eq(x, y) => {
                                term_obj(x, &binding, s.action) == term_obj(y, &binding, s.action)
                            }
                            Literal::NotEq(x, y) => {
                                term_obj(x, &binding, s.action) != term_obj(y, &binding, s.action)
                            }
                            Literal::Neg(a)
                                if !is_fluent[pred_id[a.predicate.as_str()] as usize] =>
                            {
                                let args = a
                                    .args
                                    .iter()
                                    .map(|t| term_obj(t, &binding, s.action))
                                    .collect();
                                !static_true.contains(&(pred_id[a.predicate.as_str()], args))
                            }
                            _ => true,
                        });
                    if !ok || !seen.insert((si, binding.clone())) {
                        continue;
                    }
                    for a in &s.action.add {
                        let args: Vec<u32> = a
                            .args
                            .iter()
                            .map(|t| term_obj(t, &binding, s.action))
                            .collect();
                        new_atoms.push((pred_id[a.predicate.as_str()], args));
                    }
                    instances.push((si, binding));
                }
            }
        }
        let mut changed = false;
        for k in new_atoms {
            if known.insert(k.clone()) {
                rel[k.0 as usize].push(k.1);
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }

    // Fluent fact ids: every reachable fluent atom.
    let mut fact_id: FxMap<Key, u32> = FxMap::default();
    let mut facts = Vec::new();
    let mut id_of = |k: Key, facts: &mut Vec<(String, Vec<u32>)>| -> u32 {
        *fact_id.entry(k.clone()).or_insert_with(|| {
            facts.push((pred_names[k.0 as usize].to_string(), k.1));
            facts.len() as u32 - 1
        })
    };
    let mut init_ids: Vec<u32> = init_keys
        .into_iter()
        .filter(|(p, _)| is_fluent[*p as usize])
        .map(|k| id_of(k, &mut facts))
        .collect();
    init_ids.sort_unstable();
    init_ids.dedup();
    let mut actions = Vec::with_capacity(instances.len());
    for (si, binding) in instances {
        let a = schemas[si].action;
        let key = |x: &crate::pddl::Atom| -> Key {
            (
                pred_id[x.predicate.as_str()],
                x.args.iter().map(|t| term_obj(t, &binding, a)).collect(),
            )
        };
        let mut g = GroundAction {
            schema: si,
            args: binding.clone(),
            pre: Vec::new(),
            pre_neg: Vec::new(),
            add: Vec::new(),
            del: Vec::new(),
            cost: a.cost,
        };
        for l in &a.precondition {
            match l {
                Literal::Pos(x) if is_fluent[pred_id[x.predicate.as_str()] as usize] => {
                    g.pre.push(id_of(key(x), &mut facts))
                }
                Literal::Neg(x) if is_fluent[pred_id[x.predicate.as_str()] as usize] => {
                    let k = key(x);
                    if known.contains(&k) {
                        g.pre_neg.push(id_of(k, &mut facts));
                    }
                }
                _ => {}
            }
        }
        for x in &a.add {
            g.add.push(id_of(key(x), &mut facts));
        }
        for x in &a.delete {
            let k = key(x);
            if known.contains(&k) {
                g.del.push(id_of(k, &mut facts));
            }
        }
        for v in [&mut g.pre, &mut g.pre_neg, &mut g.add, &mut g.del] {
            v.sort_unstable();
            v.dedup();
        }
        actions.push(g);
    }
    let mut goal_pos = Vec::new();
    let mut goal_neg = Vec::new();
    let mut goal_reachable = true;
    for l in goal {
        let gkey = |a: &crate::pddl::Atom| -> Result<Key, UnknownObject> {
            Ok((
                pred_id[a.predicate.as_str()],
                a.args
                    .iter()
                    .map(|t| match t {
                        Term::Const(c) | Term::Var(c) => resolve(c),
                    })
                    .collect::<Result<_, _>>()?,
            ))
        };
        match l {
            Literal::Pos(a) => {
                let k = gkey(a)?;
                if !is_fluent[k.0 as usize] {
                    goal_reachable &= static_true.contains(&k);
                } else if known.contains(&k) {
                    goal_pos.push(id_of(k, &mut facts));
                } else {
                    goal_reachable = false;
                }
            }
            Literal::Neg(a) => {
                let k = gkey(a)?;
                if !is_fluent[k.0 as usize] {
                    goal_reachable &= !static_true.contains(&k);
                } else if known.contains(&k) {
                    goal_neg.push(id_of(k, &mut facts));
                }
            }
            Literal::Eq(x, y) | Literal::NotEq(x, y) => {
                let name = |t: &Term| match t {
                    Term::Const(c) | Term::Var(c) => c.clone(),
                };
                let same = name(x) == name(y);
                goal_reachable &= same == matches!(l, Literal::Eq(..));
            }
        }
    }
    Ok(Task {
        objects: obj_names,
        facts,
        actions,
        init: init_ids,
        goal: goal_pos,
        goal_neg,
        goal_reachable,
    })
}

/// Reachable atoms of one pass with a (predicate, position, object) index.
struct Index<'a> {
    rel: &'a [Vec<Vec<u32>>],
    index: &'a FxMap<(u32, usize, u32), Vec<u32>>,
}

/// Index-nested-loop join of the precondition atoms `pos[i..]` against the reachable atoms:
/// an atom with a bound argument only visits the tuples that have that object there.
fn join(
    pos: &[(u32, Vec<Result<usize, u32>>)],
    i: usize,
    idx: &Index<'_>,
    binding: &mut Vec<u32>,
    out: &mut Vec<Vec<u32>>,
) {
    let Some((p, args)) = pos.get(i) else {
        out.push(binding.clone());
        return;
    };
    let all = &idx.rel[*p as usize];
    let key = args.iter().enumerate().find_map(|(k, a)| match *a {
        Err(c) => Some((k, c)),
        Ok(v) if binding[v] != u32::MAX => Some((k, binding[v])),
        Ok(_) => None,
    });
    let candidates: Box<dyn Iterator<Item = &Vec<u32>>> = match key {
        Some((k, o)) => match idx.index.get(&(*p, k, o)) {
            Some(list) => Box::new(list.iter().map(|&t| &all[t as usize])),
            None => return,
        },
        None => Box::new(all.iter()),
    };
    'tuples: for tuple in candidates {
        let mut set: Vec<usize> = Vec::new();
        for (a, &o) in args.iter().zip(tuple) {
            let ok = match *a {
                Err(c) => c == o,
                Ok(v) if binding[v] == u32::MAX => {
                    binding[v] = o;
                    set.push(v);
                    true
                }
                Ok(v) => binding[v] == o,
            };
            if !ok {
                for &s in &set {
                    binding[s] = u32::MAX;
                }
                continue 'tuples;
            }
        }
        join(pos, i + 1, idx, binding, out);
        for &s in &set {
            binding[s] = u32::MAX;
        }
    }
}
