//! PDDL domain and problem files and PDDLStream stream files: syntax trees and parsers.
//!
//! Supported: STRIPS with `:typing`, `:negative-preconditions`, `:equality` and `:action-costs`
//! (constant `(increase (total-cost) n)` effects, `n` a non-negative integer), plus the `:human`
//! action flag (see the crate README). Every error names the file, line and column.

use std::collections::{HashMap, HashSet};
use std::path::Path;

use crate::error::{LoadError, ParseError};
use crate::sexpr::{parse_all, Location, SExpr};

/// The root type every object belongs to.
pub const OBJECT_TYPE: &str = "object";

/// An argument of an atom in a schema: a `?variable` or a constant.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Term {
    /// A variable, stored with its leading `?`.
    Var(String),
    /// A constant (object) name.
    Const(String),
}

impl Term {
    fn from_atom(s: &str) -> Term {
        if s.starts_with('?') {
            Term::Var(s.to_string())
        } else {
            Term::Const(s.to_string())
        }
    }
}

/// A predicate applied to terms.
#[derive(Debug, Clone, PartialEq)]
pub struct Atom {
    /// Predicate name (lower case).
    pub predicate: String,
    /// Arguments.
    pub args: Vec<Term>,
    /// Where the atom is written.
    pub location: Location,
}

/// One precondition or goal literal.
#[derive(Debug, Clone, PartialEq)]
pub enum Literal {
    /// The atom must hold.
    Pos(Atom),
    /// The atom must not hold (`:negative-preconditions`).
    Neg(Atom),
    /// `(= a b)`: the two terms denote the same object (`:equality`).
    Eq(Term, Term),
    /// `(not (= a b))`.
    NotEq(Term, Term),
}

/// A declared predicate.
#[derive(Debug, Clone, PartialEq)]
pub struct PredicateDecl {
    /// Name.
    pub name: String,
    /// Parameter types, one per argument.
    pub param_types: Vec<String>,
    /// Where it is declared.
    pub location: Location,
}

/// An action schema.
#[derive(Debug, Clone, PartialEq)]
pub struct Action {
    /// Name.
    pub name: String,
    /// Parameters with their types.
    pub params: Vec<(String, String)>,
    /// Precondition literals (a conjunction).
    pub precondition: Vec<Literal>,
    /// Add effects.
    pub add: Vec<Atom>,
    /// Delete effects.
    pub delete: Vec<Atom>,
    /// Cost from `(increase (total-cost) n)`; 1 when the domain has no `:action-costs`, else 0
    /// unless stated.
    pub cost: u32,
    /// Whether a human performs this action (`:human` flag).
    pub human: bool,
    /// Where the action is written.
    pub location: Location,
}

/// A parsed domain file.
#[derive(Debug, Clone, PartialEq)]
pub struct Domain {
    /// Domain name.
    pub name: String,
    /// Requirement flags as written (e.g. `:typing`).
    pub requirements: Vec<String>,
    /// Types with their parent type (`object` for roots).
    pub types: Vec<(String, String)>,
    /// Domain constants with types.
    pub constants: Vec<(String, String)>,
    /// Declared predicates.
    pub predicates: Vec<PredicateDecl>,
    /// Action schemas.
    pub actions: Vec<Action>,
}

impl Domain {
    /// The declared predicate called `name`.
    pub fn predicate(&self, name: &str) -> Option<&PredicateDecl> {
        self.predicates.iter().find(|p| p.name == name)
    }
    /// Whether `ty` equals `ancestor` or descends from it.
    pub fn is_subtype(&self, ty: &str, ancestor: &str) -> bool {
        let mut t = ty;
        for _ in 0..=self.types.len() + 1 {
            if t == ancestor {
                return true;
            }
            match self.types.iter().find(|(n, _)| n == t) {
                Some((_, parent)) if parent != t => t = parent,
                _ => return ancestor == OBJECT_TYPE,
            }
        }
        false
    }
    /// Predicates that some action adds or deletes (fluents); all others are static.
    pub fn fluent_predicates(&self) -> HashSet<String> {
        self.actions
            .iter()
            .flat_map(|a| a.add.iter().chain(a.delete.iter()))
            .map(|a| a.predicate.clone())
            .collect()
    }
}

/// A ground atom (all arguments are object names).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct GroundAtom {
    /// Predicate name.
    pub predicate: String,
    /// Object names.
    pub args: Vec<String>,
}

impl std::fmt::Display for GroundAtom {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "({}", self.predicate)?;
        for a in &self.args {
            write!(f, " {a}")?;
        }
        write!(f, ")")
    }
}

/// A parsed problem file.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    /// Problem name.
    pub name: String,
    /// The `(:domain ...)` it names.
    pub domain_name: String,
    /// Objects with types.
    pub objects: Vec<(String, String)>,
    /// Initial atoms (the closed-world initial state; `(= (total-cost) 0)` is accepted and
    /// ignored).
    pub init: Vec<GroundAtom>,
    /// Goal literals (a conjunction of ground literals).
    pub goal: Vec<Literal>,
}

/// A stream declaration in PDDLStream's format.
#[derive(Debug, Clone, PartialEq)]
pub struct Stream {
    /// Name.
    pub name: String,
    /// Input parameters.
    pub inputs: Vec<String>,
    /// Facts the inputs must satisfy (static atoms).
    pub domain: Vec<Atom>,
    /// Output parameters (empty for a test stream).
    pub outputs: Vec<String>,
    /// Facts certified for inputs and outputs.
    pub certified: Vec<Atom>,
    /// `:human-outcome`: the outputs are chosen by a human during a human action; the stream is
    /// never evaluated and what depends on its outputs is deferred to replanning.
    pub human_outcome: bool,
    /// Where the stream is written.
    pub location: Location,
}

impl Stream {
    /// A test stream has no outputs.
    pub fn is_test(&self) -> bool {
        self.outputs.is_empty()
    }
}

fn err(loc: &Location, msg: impl Into<String>) -> ParseError {
    ParseError::new(loc.clone(), msg)
}

fn atom_of<'a>(e: &'a SExpr, what: &str) -> Result<&'a str, ParseError> {
    e.as_atom()
        .ok_or_else(|| err(e.location(), format!("expected {what}, found a list")))
}

fn list_of<'a>(e: &'a SExpr, what: &str) -> Result<&'a [SExpr], ParseError> {
    e.as_list().ok_or_else(|| {
        err(
            e.location(),
            format!("expected {what} (a list), found an atom"),
        )
    })
}

/// Splits `(define (kind name) sections...)`.
fn define<'a>(
    top: &'a [SExpr],
    file_loc: Location,
    kind: &str,
) -> Result<(&'a str, &'a [SExpr]), ParseError> {
    let first = top.first().ok_or_else(|| {
        err(
            &file_loc,
            format!("empty file: expected (define ({kind} ...)"),
        )
    })?;
    if let Some(extra) = top.get(1) {
        return Err(err(extra.location(), "text after the (define ...) form"));
    }
    let items = list_of(first, "(define ...)")?;
    match items.first().and_then(SExpr::as_atom) {
        Some("define") => {}
        _ => return Err(err(first.location(), "expected (define ...)")),
    }
    let head = items
        .get(1)
        .ok_or_else(|| err(first.location(), format!("expected ({kind} name)")))?;
    let h = list_of(head, &format!("({kind} name)"))?;
    if h.len() != 2 || h[0].as_atom() != Some(kind) {
        return Err(err(head.location(), format!("expected ({kind} name)")));
    }
    Ok((atom_of(&h[1], "a name")?, &items[2..]))
}

/// Parses `a b - t c` into (name, type) pairs.
fn typed_list(items: &[SExpr], vars: bool) -> Result<Vec<(String, String)>, ParseError> {
    let mut out = Vec::new();
    let mut pending: Vec<(String, Location)> = Vec::new();
    let mut i = 0;
    while i < items.len() {
        let s = atom_of(&items[i], "a name")?;
        if s == "-" {
            let t = items
                .get(i + 1)
                .ok_or_else(|| err(items[i].location(), "'-' must be followed by a type"))?;
            let ty = atom_of(t, "a type (either-types are not supported)")?;
            if pending.is_empty() {
                return Err(err(items[i].location(), "'-' with no names before it"));
            }
            out.extend(pending.drain(..).map(|(n, _)| (n, ty.to_string())));
            i += 2;
            continue;
        }
        if vars != s.starts_with('?') {
            let want = if vars {
                "a ?variable"
            } else {
                "a name (not a ?variable)"
            };
            return Err(err(
                items[i].location(),
                format!("expected {want}, found '{s}'"),
            ));
        }
        pending.push((s.to_string(), items[i].location().clone()));
        i += 1;
    }
    out.extend(
        pending
            .into_iter()
            .map(|(n, _)| (n, OBJECT_TYPE.to_string())),
    );
    Ok(out)
}

/// Splits `:key value :key value ...`; bare flags (a keyword followed by a keyword or nothing)
/// get `None`.
/// One `:key value` entry: the keyword, its location, and its value (`None` for a bare flag).
type PlistEntry<'a> = (&'a str, &'a Location, Option<&'a SExpr>);

fn plist(items: &[SExpr]) -> Result<Vec<PlistEntry<'_>>, ParseError> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < items.len() {
        let k = atom_of(&items[i], "a :keyword")?;
        if !k.starts_with(':') {
            return Err(err(
                items[i].location(),
                format!("expected a :keyword, found '{k}'"),
            ));
        }
        let v = items
            .get(i + 1)
            .filter(|v| !v.as_atom().is_some_and(|s| s.starts_with(':')));
        out.push((k, items[i].location(), v));
        i += if v.is_some() { 2 } else { 1 };
    }
    Ok(out)
}

fn need<'b>(v: Option<&'b SExpr>, k: &str, kloc: &Location) -> Result<&'b SExpr, ParseError> {
    v.ok_or_else(|| err(kloc, format!("'{k}' needs a value")))
}

fn parse_atom(e: &SExpr) -> Result<Atom, ParseError> {
    let items = list_of(e, "an atom")?;
    let head = items
        .first()
        .ok_or_else(|| err(e.location(), "empty atom '()'"))?;
    let predicate = atom_of(head, "a predicate name")?.to_string();
    if matches!(
        predicate.as_str(),
        "and" | "or" | "not" | "=" | "forall" | "exists" | "when" | "imply"
    ) {
        return Err(err(
            head.location(),
            format!("expected an atom, found '{predicate}'"),
        ));
    }
    let args = items[1..]
        .iter()
        .map(|a| Ok(Term::from_atom(atom_of(a, "a term")?)))
        .collect::<Result<_, ParseError>>()?;
    Ok(Atom {
        predicate,
        args,
        location: e.location().clone(),
    })
}

fn terms2(items: &[SExpr], loc: &Location) -> Result<(Term, Term), ParseError> {
    if items.len() != 3 {
        return Err(err(loc, "(= a b) takes exactly two terms"));
    }
    Ok((
        Term::from_atom(atom_of(&items[1], "a term")?),
        Term::from_atom(atom_of(&items[2], "a term")?),
    ))
}

/// Parses a conjunction of literals (used for preconditions and goals).
fn parse_condition(e: &SExpr, out: &mut Vec<Literal>) -> Result<(), ParseError> {
    let items = list_of(e, "a condition")?;
    match items.first().map(|h| (h.as_atom(), h.location())) {
        None => Ok(()),
        Some((Some("and"), _)) => items[1..].iter().try_for_each(|c| parse_condition(c, out)),
        Some((Some("="), _)) => {
            let (a, b) = terms2(items, e.location())?;
            out.push(Literal::Eq(a, b));
            Ok(())
        }
        Some((Some("not"), loc)) => {
            if items.len() != 2 {
                return Err(err(loc, "(not ...) takes exactly one literal"));
            }
            let inner = list_of(&items[1], "a literal")?;
            if inner.first().and_then(SExpr::as_atom) == Some("=") {
                let (a, b) = terms2(inner, items[1].location())?;
                out.push(Literal::NotEq(a, b));
            } else {
                out.push(Literal::Neg(parse_atom(&items[1])?));
            }
            Ok(())
        }
        Some((Some(k @ ("or" | "forall" | "exists" | "imply" | "when")), loc)) => Err(err(
            loc,
            format!("'{k}' is not supported (STRIPS conjunctions only)"),
        )),
        _ => {
            out.push(Literal::Pos(parse_atom(e)?));
            Ok(())
        }
    }
}

fn parse_effect(e: &SExpr, act: &mut Action, has_cost: &mut bool) -> Result<(), ParseError> {
    let items = list_of(e, "an effect")?;
    match items.first().and_then(SExpr::as_atom) {
        None if items.is_empty() => Ok(()),
        Some("and") => items[1..]
            .iter()
            .try_for_each(|c| parse_effect(c, act, has_cost)),
        Some("not") => {
            if items.len() != 2 {
                return Err(err(e.location(), "(not ...) takes exactly one atom"));
            }
            act.delete.push(parse_atom(&items[1])?);
            Ok(())
        }
        Some("increase") => {
            let ok_fn = items
                .get(1)
                .and_then(SExpr::as_list)
                .is_some_and(|l| l.len() == 1 && l[0].as_atom() == Some("total-cost"));
            if items.len() != 3 || !ok_fn {
                return Err(err(e.location(), "expected (increase (total-cost) n)"));
            }
            let n = atom_of(&items[2], "a number")?;
            act.cost = n.parse::<u32>().map_err(|_| {
                err(
                    items[2].location(),
                    format!("action cost must be a non-negative integer, found '{n}'"),
                )
            })?;
            *has_cost = true;
            Ok(())
        }
        Some(k @ ("forall" | "when" | "decrease" | "assign")) => Err(err(
            e.location(),
            format!("'{k}' effects are not supported"),
        )),
        _ => {
            act.add.push(parse_atom(e)?);
            Ok(())
        }
    }
}

struct Scope<'a> {
    domain: &'a Domain,
    objects: &'a HashMap<String, String>,
}

impl Scope<'_> {
    fn check_atom(&self, a: &Atom, vars: &HashMap<String, String>) -> Result<(), ParseError> {
        let decl = self
            .domain
            .predicate(&a.predicate)
            .ok_or_else(|| err(&a.location, format!("unknown predicate '{}'", a.predicate)))?;
        if decl.param_types.len() != a.args.len() {
            return Err(err(
                &a.location,
                format!(
                    "predicate '{}' takes {} argument(s), found {}",
                    a.predicate,
                    decl.param_types.len(),
                    a.args.len()
                ),
            ));
        }
        for (t, want) in a.args.iter().zip(&decl.param_types) {
            let ty = self.term_type(t, vars, &a.location)?;
            // Untyped (object) terms are checked at grounding time instead.
            if ty != OBJECT_TYPE && !self.domain.is_subtype(&ty, want) {
                return Err(err(
                    &a.location,
                    format!(
                        "argument {} of '{}' has type '{ty}', expected '{want}'",
                        show(t),
                        a.predicate
                    ),
                ));
            }
        }
        Ok(())
    }
    fn term_type(
        &self,
        t: &Term,
        vars: &HashMap<String, String>,
        loc: &Location,
    ) -> Result<String, ParseError> {
        match t {
            Term::Var(v) => vars
                .get(v)
                .cloned()
                .ok_or_else(|| err(loc, format!("undeclared variable '{v}'"))),
            Term::Const(c) => self
                .objects
                .get(c)
                .cloned()
                .ok_or_else(|| err(loc, format!("unknown object '{c}'"))),
        }
    }
    fn check_literals(
        &self,
        lits: &[Literal],
        vars: &HashMap<String, String>,
        loc: &Location,
    ) -> Result<(), ParseError> {
        for l in lits {
            match l {
                Literal::Pos(a) | Literal::Neg(a) => self.check_atom(a, vars)?,
                Literal::Eq(a, b) | Literal::NotEq(a, b) => {
                    self.term_type(a, vars, loc)?;
                    self.term_type(b, vars, loc)?;
                }
            }
        }
        Ok(())
    }
}

fn show(t: &Term) -> &str {
    match t {
        Term::Var(s) | Term::Const(s) => s,
    }
}

/// Reads and parses a domain file.
pub fn load_domain(path: &Path) -> Result<Domain, LoadError> {
    let text = std::fs::read_to_string(path).map_err(|source| LoadError::Io {
        path: path.into(),
        source,
    })?;
    Ok(parse_domain(&path.display().to_string(), &text)?)
}

/// Parses a domain from `text`; `file` names it in errors.
pub fn parse_domain(file: &str, text: &str) -> Result<Domain, ParseError> {
    let top = parse_all(file, text)?;
    let file_loc = Location {
        file: file.into(),
        line: 1,
        column: 1,
    };
    let (name, sections) = define(&top, file_loc, "domain")?;
    let mut d = Domain {
        name: name.to_string(),
        requirements: Vec::new(),
        types: Vec::new(),
        constants: Vec::new(),
        predicates: Vec::new(),
        actions: Vec::new(),
    };
    let mut raw_actions = Vec::new();
    for s in sections {
        let items = list_of(s, "a domain section")?;
        let key = items
            .first()
            .map(|k| atom_of(k, "a section keyword"))
            .transpose()?
            .unwrap_or("");
        match key {
            ":requirements" => {
                for r in &items[1..] {
                    let r = atom_of(r, "a requirement")?;
                    const OK: [&str; 6] = [
                        ":strips",
                        ":typing",
                        ":negative-preconditions",
                        ":equality",
                        ":action-costs",
                        ":human-actions",
                    ];
                    if !OK.contains(&r) {
                        return Err(err(s.location(), format!("unsupported requirement '{r}'")));
                    }
                    d.requirements.push(r.to_string());
                }
            }
            ":types" => d.types = typed_list(&items[1..], false)?,
            ":constants" => d.constants = typed_list(&items[1..], false)?,
            ":predicates" => {
                for p in &items[1..] {
                    let pl = list_of(p, "a predicate declaration")?;
                    let name = atom_of(
                        pl.first()
                            .ok_or_else(|| err(p.location(), "empty predicate"))?,
                        "a name",
                    )?;
                    let params = typed_list(&pl[1..], true)?;
                    if d.predicate(name).is_some() {
                        return Err(err(
                            p.location(),
                            format!("predicate '{name}' declared twice"),
                        ));
                    }
                    d.predicates.push(PredicateDecl {
                        name: name.to_string(),
                        param_types: params.into_iter().map(|(_, t)| t).collect(),
                        location: p.location().clone(),
                    });
                }
            }
            ":functions" => {
                let ok = items.len() >= 2
                    && items[1]
                        .as_list()
                        .is_some_and(|l| l.len() == 1 && l[0].as_atom() == Some("total-cost"));
                if !ok {
                    return Err(err(
                        s.location(),
                        "only (:functions (total-cost) - number) is supported",
                    ));
                }
            }
            ":action" => raw_actions.push(s),
            other => {
                return Err(err(
                    s.location(),
                    format!("unknown domain section '{other}'"),
                ))
            }
        }
    }
    let costs = d.requirements.iter().any(|r| r == ":action-costs");
    for t in &d.types {
        if t.1 != OBJECT_TYPE && !d.types.iter().any(|(n, _)| *n == t.1) {
            return Err(err(
                top[0].location(),
                format!("type '{}' has undeclared parent '{}'", t.0, t.1),
            ));
        }
    }
    let consts: HashMap<String, String> = d.constants.iter().cloned().collect();
    for s in raw_actions {
        let items = s.as_list().unwrap_or_default();
        let name_e = items
            .get(1)
            .ok_or_else(|| err(s.location(), "action without a name"))?;
        let name = atom_of(name_e, "an action name")?;
        if d.actions.iter().any(|a| a.name == name) {
            return Err(err(
                name_e.location(),
                format!("action '{name}' defined twice"),
            ));
        }
        let mut act = Action {
            name: name.to_string(),
            params: Vec::new(),
            precondition: Vec::new(),
            add: Vec::new(),
            delete: Vec::new(),
            cost: if costs { 0 } else { 1 },
            human: false,
            location: s.location().clone(),
        };
        let mut has_cost = false;
        for (k, kloc, v) in plist(&items[2..])? {
            match k {
                ":parameters" => {
                    act.params = typed_list(list_of(need(v, k, kloc)?, "a parameter list")?, true)?
                }
                ":precondition" => parse_condition(need(v, k, kloc)?, &mut act.precondition)?,
                ":effect" => parse_effect(need(v, k, kloc)?, &mut act, &mut has_cost)?,
                ":human" => {
                    if v.is_some() {
                        return Err(err(kloc, "':human' is a bare flag and takes no value"));
                    }
                    act.human = true;
                }
                _ => return Err(err(kloc, format!("unknown action keyword '{k}'"))),
            }
        }
        if has_cost && !costs {
            return Err(err(
                s.location(),
                "(increase (total-cost) n) needs the :action-costs requirement",
            ));
        }
        let vars: HashMap<String, String> = act.params.iter().cloned().collect();
        for (v, t) in &act.params {
            if t != OBJECT_TYPE && !d.types.iter().any(|(n, _)| n == t) {
                return Err(err(
                    s.location(),
                    format!("parameter '{v}' has unknown type '{t}'"),
                ));
            }
        }
        let scope = Scope {
            domain: &d,
            objects: &consts,
        };
        scope.check_literals(&act.precondition, &vars, &act.location)?;
        for a in act.add.iter().chain(&act.delete) {
            scope.check_atom(a, &vars)?;
        }
        d.actions.push(act);
    }
    Ok(d)
}

/// Reads and parses a problem file for `domain`.
pub fn load_problem(path: &Path, domain: &Domain) -> Result<Problem, LoadError> {
    let text = std::fs::read_to_string(path).map_err(|source| LoadError::Io {
        path: path.into(),
        source,
    })?;
    Ok(parse_problem(&path.display().to_string(), &text, domain)?)
}

/// Parses a problem for `domain` from `text`; `file` names it in errors.
pub fn parse_problem(file: &str, text: &str, domain: &Domain) -> Result<Problem, ParseError> {
    let top = parse_all(file, text)?;
    let file_loc = Location {
        file: file.into(),
        line: 1,
        column: 1,
    };
    let (name, sections) = define(&top, file_loc, "problem")?;
    let mut p = Problem {
        name: name.to_string(),
        domain_name: String::new(),
        objects: Vec::new(),
        init: Vec::new(),
        goal: Vec::new(),
    };
    let mut init_e = None;
    let mut goal_e = None;
    let mut objects_loc = top[0].location().clone();
    for s in sections {
        let items = list_of(s, "a problem section")?;
        let key = items
            .first()
            .map(|k| atom_of(k, "a section keyword"))
            .transpose()?
            .unwrap_or("");
        match key {
            ":domain" => {
                let n = items
                    .get(1)
                    .ok_or_else(|| err(s.location(), "(:domain name)"))?;
                let n = atom_of(n, "a domain name")?;
                if n != domain.name {
                    return Err(err(
                        s.location(),
                        format!("problem is for domain '{n}', not '{}'", domain.name),
                    ));
                }
                p.domain_name = n.to_string();
            }
            ":objects" => {
                p.objects = typed_list(&items[1..], false)?;
                objects_loc = s.location().clone();
            }
            ":init" => init_e = Some(&items[1..]),
            ":goal" => {
                if items.len() != 2 {
                    return Err(err(s.location(), "(:goal condition) takes one condition"));
                }
                goal_e = Some(&items[1]);
            }
            ":metric" => {
                let ok = items.len() == 3
                    && items[1].as_atom() == Some("minimize")
                    && items[2]
                        .as_list()
                        .is_some_and(|l| l.len() == 1 && l[0].as_atom() == Some("total-cost"));
                if !ok {
                    return Err(err(
                        s.location(),
                        "only (:metric minimize (total-cost)) is supported",
                    ));
                }
            }
            other => {
                return Err(err(
                    s.location(),
                    format!("unknown problem section '{other}'"),
                ))
            }
        }
    }
    let mut objects: HashMap<String, String> = domain.constants.iter().cloned().collect();
    for (o, t) in &p.objects {
        if t != OBJECT_TYPE && !domain.types.iter().any(|(n, _)| n == t) {
            return Err(err(
                &objects_loc,
                format!("object '{o}' has unknown type '{t}'"),
            ));
        }
        objects.insert(o.clone(), t.clone());
    }
    let scope = Scope {
        domain,
        objects: &objects,
    };
    let no_vars = HashMap::new();
    for e in init_e.unwrap_or_default() {
        let l = list_of(e, "an initial atom")?;
        if l.first().and_then(SExpr::as_atom) == Some("=") {
            // (= (total-cost) 0) is the only numeric fluent supported.
            let ok = l.len() == 3
                && l[1]
                    .as_list()
                    .is_some_and(|f| f.len() == 1 && f[0].as_atom() == Some("total-cost"))
                && l[2].as_atom() == Some("0");
            if !ok {
                return Err(err(
                    e.location(),
                    "only (= (total-cost) 0) is supported in :init",
                ));
            }
            continue;
        }
        let a = parse_atom(e)?;
        if let Some(Term::Var(v)) = a.args.iter().find(|t| matches!(t, Term::Var(_))) {
            return Err(err(&a.location, format!("variable '{v}' in :init")));
        }
        scope.check_atom(&a, &no_vars)?;
        p.init.push(GroundAtom {
            predicate: a.predicate,
            args: a.args.iter().map(|t| show(t).to_string()).collect(),
        });
    }
    let goal_e = goal_e.ok_or_else(|| err(top[0].location(), "problem has no (:goal ...)"))?;
    parse_condition(goal_e, &mut p.goal)?;
    scope.check_literals(&p.goal, &no_vars, goal_e.location())?;
    Ok(p)
}

/// Reads and parses a stream file for `domain`.
pub fn load_streams(path: &Path, domain: &Domain) -> Result<Vec<Stream>, LoadError> {
    let text = std::fs::read_to_string(path).map_err(|source| LoadError::Io {
        path: path.into(),
        source,
    })?;
    Ok(parse_streams(&path.display().to_string(), &text, domain)?)
}

/// Parses a PDDLStream stream file `(define (stream name) (:stream ...) ...)` for `domain`.
///
/// Checks: predicates exist with the right arity; every variable is an input or output; outputs
/// are new (not inputs); every input appears in the domain facts; certified predicates are
/// static in `domain` (no action changes them); a `:human-outcome` stream certifies at least one
/// precondition of a human action.
pub fn parse_streams(file: &str, text: &str, domain: &Domain) -> Result<Vec<Stream>, ParseError> {
    let top = parse_all(file, text)?;
    let file_loc = Location {
        file: file.into(),
        line: 1,
        column: 1,
    };
    let (_, sections) = define(&top, file_loc, "stream")?;
    let fluents = domain.fluent_predicates();
    let human_preds: HashSet<&str> = domain
        .actions
        .iter()
        .filter(|a| a.human)
        .flat_map(|a| a.precondition.iter())
        .filter_map(|l| match l {
            Literal::Pos(a) => Some(a.predicate.as_str()),
            _ => None,
        })
        .collect();
    let mut out: Vec<Stream> = Vec::new();
    let consts: HashMap<String, String> = domain.constants.iter().cloned().collect();
    for s in sections {
        let items = list_of(s, "a (:stream ...) form")?;
        if items.first().and_then(SExpr::as_atom) != Some(":stream") {
            return Err(err(s.location(), "expected (:stream name ...)"));
        }
        let name_e = items
            .get(1)
            .ok_or_else(|| err(s.location(), "stream without a name"))?;
        let name = atom_of(name_e, "a stream name")?;
        if out.iter().any(|x| x.name == name) {
            return Err(err(
                name_e.location(),
                format!("stream '{name}' defined twice"),
            ));
        }
        let mut st = Stream {
            name: name.to_string(),
            inputs: Vec::new(),
            domain: Vec::new(),
            outputs: Vec::new(),
            certified: Vec::new(),
            human_outcome: false,
            location: s.location().clone(),
        };
        let atoms = |e: &SExpr, into: &mut Vec<Atom>| -> Result<(), ParseError> {
            let mut lits = Vec::new();
            parse_condition(e, &mut lits)?;
            for l in lits {
                match l {
                    Literal::Pos(a) => into.push(a),
                    _ => return Err(err(e.location(), "stream facts must be positive atoms")),
                }
            }
            Ok(())
        };
        for (k, kloc, v) in plist(&items[2..])? {
            let vars = |v: Option<&SExpr>| -> Result<Vec<String>, ParseError> {
                let l = typed_list(list_of(need(v, k, kloc)?, "a variable list")?, true)?;
                Ok(l.into_iter().map(|(n, _)| n).collect())
            };
            match k {
                ":inputs" => st.inputs = vars(v)?,
                ":outputs" => st.outputs = vars(v)?,
                ":domain" => atoms(need(v, k, kloc)?, &mut st.domain)?,
                ":certified" => atoms(need(v, k, kloc)?, &mut st.certified)?,
                ":human-outcome" => {
                    if v.is_some() {
                        return Err(err(
                            kloc,
                            "':human-outcome' is a bare flag and takes no value",
                        ));
                    }
                    st.human_outcome = true;
                }
                _ => return Err(err(kloc, format!("unknown stream keyword '{k}'"))),
            }
        }
        if let Some(o) = st.outputs.iter().find(|o| st.inputs.contains(o)) {
            return Err(err(s.location(), format!("output '{o}' is also an input")));
        }
        let mut vars: HashMap<String, String> = HashMap::new();
        for v in st.inputs.iter().chain(&st.outputs) {
            vars.insert(v.clone(), OBJECT_TYPE.to_string());
        }
        let scope = Scope {
            domain,
            objects: &consts,
        };
        for a in &st.domain {
            scope.check_atom(a, &vars)?;
            if let Some(Term::Var(o)) = a
                .args
                .iter()
                .find(|t| matches!(t, Term::Var(v) if st.outputs.contains(v)))
            {
                return Err(err(&a.location, format!("output '{o}' used in :domain")));
            }
        }
        for i in &st.inputs {
            if !st
                .domain
                .iter()
                .any(|a| a.args.contains(&Term::Var(i.clone())))
            {
                return Err(err(
                    s.location(),
                    format!("input '{i}' appears in no :domain fact"),
                ));
            }
        }
        if st.certified.is_empty() {
            return Err(err(s.location(), "stream certifies nothing"));
        }
        for a in &st.certified {
            scope.check_atom(a, &vars)?;
            if fluents.contains(&a.predicate) {
                return Err(err(&a.location, format!("'{}' is a fluent (an action changes it); streams certify static facts only", a.predicate)));
            }
        }
        if st.human_outcome
            && !st
                .certified
                .iter()
                .any(|a| human_preds.contains(a.predicate.as_str()))
        {
            return Err(err(
                s.location(),
                "a ':human-outcome' stream must certify a precondition of a human action",
            ));
        }
        out.push(st);
    }
    Ok(out)
}
