//! Motion planning benchmark on `mbm-panda-problems/v1` files: the Panda alone, fingers fixed
//! open (0.065 m in all), nothing held, every obstacle a fixture in the base frame.
//!
//! ```text
//! cargo run --release -p tamp_planner --bin motion_bench -- <problems.json>
//!     [--seed N] [--timeout-ms MS] [--resolution-rad R] [--range-rad R] [--clearance-m M]
//!     [--shortcut-attempts N] [--shortcut-failures N] [--first-pass greedy|reduce|none]
//!     [--repeat N]
//!     [--verify-rad R] [--joint-limits urdf|mbm] [--set NAME]... [--emit-paths]
//! ```
//!
//! Prints one JSON line per problem and a summary JSON object as the last line. Each problem
//! is planned on one thread, with a fresh planner, from the same seed. With `--repeat N` each
//! problem is planned N times (identical work) and the fastest run is reported, which filters
//! out time lost to other processes on a shared machine. Times are wall clock (`*_us`) and the
//! planning thread's CPU time (`*_cpu_us`, which excludes time spent waiting for a core). A returned path is
//! re-checked at `--verify-rad` (default 1/64 rad); the exit status is 3 if any fails.

use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use cpu_time::ThreadTime;
use serde_json::{json, Map, Value};
use tamp_planner::motion::problems::{build_world, parse_problems, Problem};
use tamp_planner::motion::simplify::FirstPass;
use tamp_planner::motion::space::{path_length, path_valid};
use tamp_planner::motion::{
    simplify_path, ArmCollisionChecker, JointBounds, PandaMotion, PlanError, RrtConnect,
    RrtConnectParams, SimplifiedPlan, SimplifyParams, BENCH_FINGER_OPENING_M,
};

/// MotionBenchMaker / VAMP planning limits (`panda_facts.json`, `joint_limits.vamp_mbm_planning`),
/// wider than the datasheet limits of the URDF; MBM start and goal states may lie outside the
/// datasheet range.
// The facts file gives joint 4's lower limit as −3.1416 (four decimals), not π.
#[allow(clippy::approx_constant)]
const MBM_LOWER: [f64; 7] = [
    -2.9671, -1.8326, -2.9671, -3.1416, -2.9671, -0.0873, -2.9671,
];
const MBM_UPPER: [f64; 7] = [2.9671, 1.8326, 2.9671, 0.0873, 2.9671, 3.8223, 2.9671];

struct Options {
    file: String,
    seed: u64,
    timeout_ms: f64,
    resolution_rad: f64,
    range_rad: f64,
    clearance_m: f64,
    shortcut_attempts: usize,
    shortcut_failures: usize,
    first_pass: FirstPass,
    repeat: usize,
    verify_rad: f64,
    mbm_limits: bool,
    sets: Vec<String>,
    emit_paths: bool,
}

const USAGE: &str = "usage: motion_bench <problems.json> [--seed N] [--timeout-ms MS] \
[--resolution-rad R] [--range-rad R] [--clearance-m M] [--shortcut-attempts N] \
[--shortcut-failures N] [--first-pass greedy|reduce|none] [--repeat N] [--verify-rad R] [--joint-limits urdf|mbm] [--set NAME]... \
[--emit-paths]";

fn parse_args() -> Result<Options> {
    let defaults = RrtConnectParams::default();
    let mut o = Options {
        file: String::new(),
        seed: 0,
        timeout_ms: 1000.0,
        resolution_rad: defaults.resolution_rad,
        range_rad: defaults.range_rad,
        clearance_m: defaults.clearance_m,
        shortcut_attempts: SimplifyParams::default().max_shortcut_attempts,
        shortcut_failures: SimplifyParams::default().max_consecutive_failures,
        first_pass: SimplifyParams::default().first_pass,
        repeat: 1,
        verify_rad: 1.0 / 64.0,
        mbm_limits: false,
        sets: Vec::new(),
        emit_paths: false,
    };
    let mut args = std::env::args().skip(1);
    let mut file = None;
    fn value<T: std::str::FromStr>(args: &mut impl Iterator<Item = String>, flag: &str) -> Result<T>
    where
        T::Err: std::fmt::Display,
    {
        let v = args
            .next()
            .with_context(|| format!("{flag} needs a value\n{USAGE}"))?;
        v.parse::<T>()
            .map_err(|e| anyhow::anyhow!("{flag} {v:?}: {e}\n{USAGE}"))
    }
    while let Some(a) = args.next() {
        match a.as_str() {
            "--seed" => o.seed = value(&mut args, &a)?,
            "--timeout-ms" => o.timeout_ms = value(&mut args, &a)?,
            "--resolution-rad" => o.resolution_rad = value(&mut args, &a)?,
            "--range-rad" => o.range_rad = value(&mut args, &a)?,
            "--clearance-m" => o.clearance_m = value(&mut args, &a)?,
            "--shortcut-attempts" => o.shortcut_attempts = value(&mut args, &a)?,
            "--shortcut-failures" => o.shortcut_failures = value(&mut args, &a)?,
            "--first-pass" => {
                o.first_pass = match value::<String>(&mut args, &a)?.as_str() {
                    "greedy" => FirstPass::Greedy,
                    "reduce" => FirstPass::Reduce,
                    "none" => FirstPass::None,
                    other => bail!("--first-pass {other:?}: expected greedy, reduce or none"),
                }
            }
            "--verify-rad" => o.verify_rad = value(&mut args, &a)?,
            "--joint-limits" => match value::<String>(&mut args, &a)?.as_str() {
                "urdf" => o.mbm_limits = false,
                "mbm" => o.mbm_limits = true,
                other => bail!("--joint-limits {other:?}: expected urdf or mbm\n{USAGE}"),
            },
            "--set" => o.sets.push(value(&mut args, &a)?),
            "--repeat" => o.repeat = value(&mut args, &a)?,
            "--emit-paths" => o.emit_paths = true,
            "--bench" => {} // passed by `cargo bench`; ignored
            "-h" | "--help" => {
                println!("{USAGE}");
                std::process::exit(0);
            }
            s if s.starts_with('-') => bail!("unknown option {s:?}\n{USAGE}"),
            _ if file.is_none() => file = Some(a),
            _ => bail!("more than one problem file given\n{USAGE}"),
        }
    }
    o.file = file.with_context(|| format!("no problem file given\n{USAGE}"))?;
    if !(o.timeout_ms.is_finite() && o.timeout_ms >= 0.0) {
        bail!("--timeout-ms must be finite and >= 0");
    }
    if o.repeat == 0 {
        bail!("--repeat must be >= 1");
    }
    if !(o.verify_rad > 0.0 && o.verify_rad.is_finite()) {
        bail!("--verify-rad must be > 0");
    }
    Ok(o)
}

/// Nearest-rank percentile of sorted values.
fn percentile(sorted: &[f64], p: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let rank = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    Some(sorted[rank - 1])
}

#[derive(Default)]
struct Tally {
    problems: usize,
    valid: usize,
    solved: usize,
    solved_valid: usize,
    invalid_rejected: usize,
    valid_rejected: usize,
    verify_failures: usize,
    times_us: Vec<f64>,
    cpu_us: Vec<f64>,
    lengths: Vec<f64>,
}

impl Tally {
    fn json(&mut self) -> Value {
        self.times_us.sort_by(f64::total_cmp);
        self.cpu_us.sort_by(f64::total_cmp);
        let mean_len = if self.lengths.is_empty() {
            None
        } else {
            Some(self.lengths.iter().sum::<f64>() / self.lengths.len() as f64)
        };
        json!({
            "problems": self.problems,
            "valid": self.valid,
            "solved": self.solved,
            "solved_rate": if self.valid > 0 { Some(self.solved_valid as f64 / self.valid as f64) } else { None },
            "median_us": percentile(&self.times_us, 0.5),
            "p95_us": percentile(&self.times_us, 0.95),
            "max_us": self.times_us.last(),
            "median_cpu_us": percentile(&self.cpu_us, 0.5),
            "p95_cpu_us": percentile(&self.cpu_us, 0.95),
            "mean_path_length": mean_len,
            "invalid_rejected": self.invalid_rejected,
            "valid_rejected": self.valid_rejected,
            "verify_failures": self.verify_failures,
        })
    }
}

fn error_kind(e: &PlanError) -> &'static str {
    match e {
        PlanError::InvalidParams { .. } => "invalid_params",
        PlanError::InvalidStart(tamp_planner::motion::ConfigError::InCollision) => {
            "start_in_collision"
        }
        PlanError::InvalidStart(_) => "start_malformed",
        PlanError::NoGoals => "no_goals",
        PlanError::MalformedGoal { .. } => "goal_malformed",
        PlanError::AllGoalsInCollision { .. } => "goals_in_collision",
        PlanError::NotSolved { .. } => "not_solved",
    }
}

/// Wall-clock and thread CPU time of one plan + simplify, microseconds.
#[derive(Debug, Clone, Copy)]
struct Timing {
    plan_us: f64,
    simplify_us: f64,
    plan_cpu_us: f64,
    simplify_cpu_us: f64,
}

impl Default for Timing {
    fn default() -> Self {
        Self {
            plan_us: f64::INFINITY,
            simplify_us: f64::INFINITY,
            plan_cpu_us: f64::INFINITY,
            simplify_cpu_us: f64::INFINITY,
        }
    }
}

impl Timing {
    fn min(&self, o: &Timing) -> Timing {
        Timing {
            plan_us: self.plan_us.min(o.plan_us),
            simplify_us: self.simplify_us.min(o.simplify_us),
            plan_cpu_us: self.plan_cpu_us.min(o.plan_cpu_us),
            simplify_cpu_us: self.simplify_cpu_us.min(o.simplify_cpu_us),
        }
    }
}

/// Plans and simplifies once (what `tamp_planner::motion::plan_and_simplify` does), timing each
/// phase.
fn timed_run(
    planner: &mut RrtConnect,
    checker: &mut ArmCollisionChecker<'_>,
    p: &Problem,
    simplify: &SimplifyParams,
) -> (Result<SimplifiedPlan, PlanError>, Timing) {
    let (c0, t0) = (ThreadTime::now(), Instant::now());
    let plan = planner.plan(checker, &p.start, &p.goals);
    let (c1, t1) = (ThreadTime::now(), Instant::now());
    let mut timing = Timing {
        plan_us: (t1 - t0).as_secs_f64() * 1e6,
        plan_cpu_us: c1.duration_since(c0).as_secs_f64() * 1e6,
        simplify_us: 0.0,
        simplify_cpu_us: 0.0,
    };
    let plan = match plan {
        Ok(plan) => plan,
        Err(e) => return (Err(e), timing),
    };
    let mut path = plan.path;
    let simplify_stats = simplify_path(checker, &mut path, planner.edge_check(), simplify);
    let (c2, t2) = (ThreadTime::now(), Instant::now());
    timing.simplify_us = (t2 - t1).as_secs_f64() * 1e6;
    timing.simplify_cpu_us = c2.duration_since(c1).as_secs_f64() * 1e6;
    let r = SimplifiedPlan {
        path,
        goal_index: plan.goal_index,
        plan_stats: plan.stats,
        simplify_stats,
        plan_s: timing.plan_us / 1e6,
        simplify_s: timing.simplify_us / 1e6,
    };
    (Ok(r), timing)
}

fn run_problem(
    setup: &PandaMotion,
    bounds: JointBounds,
    o: &Options,
    p: &Problem,
    tally: &mut [&mut Tally; 2],
) -> Result<Value> {
    let world = build_world(setup.robot.clone(), &p.obstacles)
        .with_context(|| format!("set {:?} index {}: building the world", p.set, p.index))?;
    let params = RrtConnectParams {
        range_rad: o.range_rad,
        resolution_rad: o.resolution_rad,
        timeout_s: o.timeout_ms / 1e3,
        seed: o.seed,
        clearance_m: o.clearance_m,
        ..RrtConnectParams::default()
    };
    let mut planner = RrtConnect::new(bounds, params)?;
    let mut checker = setup.checker(&world, 0.0)?;
    let simplify = SimplifyParams {
        seed: o.seed,
        max_shortcut_attempts: o.shortcut_attempts,
        max_consecutive_failures: o.shortcut_failures,
        first_pass: o.first_pass,
        ..SimplifyParams::default()
    };
    // Repeats do the same work (same seeds): every figure is the minimum over the runs, the
    // one least disturbed by other processes.
    let mut timing = Timing::default();
    let mut result = None;
    for _ in 0..o.repeat {
        let (r, t) = timed_run(&mut planner, &mut checker, p, &simplify);
        timing = timing.min(&t);
        result = Some(r);
    }
    let result = result.expect("at least one run");
    let mut line = Map::new();
    line.insert("set".into(), json!(p.set));
    line.insert("index".into(), json!(p.index));
    line.insert("valid".into(), json!(p.valid));
    for t in tally.iter_mut() {
        t.problems += 1;
        t.valid += usize::from(p.valid);
    }
    match result {
        Ok(r) => {
            let total_us = timing.plan_us + timing.simplify_us;
            let total_cpu_us = timing.plan_cpu_us + timing.simplify_cpu_us;
            let len = path_length(&r.path);
            let mut verifier = setup.checker(&world, 0.0)?;
            let verified = path_valid(&mut verifier, &r.path, o.verify_rad)
                && r.path.first() == Some(&p.start)
                && r.path.last() == Some(&p.goals[r.goal_index]);
            for t in tally.iter_mut() {
                t.solved += 1;
                t.solved_valid += usize::from(p.valid);
                t.times_us.push(total_us);
                t.cpu_us.push(total_cpu_us);
                t.lengths.push(len);
                t.verify_failures += usize::from(!verified);
            }
            line.insert("solved".into(), json!(true));
            line.insert("plan_us".into(), json!(timing.plan_us));
            line.insert("simplify_us".into(), json!(timing.simplify_us));
            line.insert("total_us".into(), json!(total_us));
            line.insert("plan_cpu_us".into(), json!(timing.plan_cpu_us));
            line.insert("simplify_cpu_us".into(), json!(timing.simplify_cpu_us));
            line.insert("path_length".into(), json!(len));
            line.insert("waypoints".into(), json!(r.path.len()));
            line.insert("goal_index".into(), json!(r.goal_index));
            line.insert("iterations".into(), json!(r.plan_stats.iterations));
            line.insert("direct".into(), json!(r.plan_stats.direct));
            line.insert(
                "tree_nodes".into(),
                json!(r.plan_stats.start_tree_nodes + r.plan_stats.goal_tree_nodes),
            );
            line.insert("plan_checks".into(), json!(r.plan_stats.collision_checks));
            line.insert(
                "simplify_checks".into(),
                json!(r.simplify_stats.collision_checks),
            );
            line.insert(
                "raw_length".into(),
                json!(r.simplify_stats.length_before_rad),
            );
            line.insert("verified".into(), json!(verified));
            if o.emit_paths {
                line.insert("path".into(), json!(r.path));
            }
        }
        Err(e) => {
            let rejected = !matches!(
                e,
                PlanError::NotSolved { .. } | PlanError::InvalidParams { .. }
            );
            for t in tally.iter_mut() {
                if rejected {
                    if p.valid {
                        t.valid_rejected += 1;
                    } else {
                        t.invalid_rejected += 1;
                    }
                }
            }
            line.insert("solved".into(), json!(false));
            line.insert("plan_us".into(), json!(timing.plan_us));
            line.insert("simplify_us".into(), json!(0.0));
            line.insert("plan_cpu_us".into(), json!(timing.plan_cpu_us));
            line.insert("path_length".into(), Value::Null);
            line.insert("error".into(), json!(error_kind(&e)));
            line.insert("message".into(), json!(e.to_string()));
            if let PlanError::NotSolved { stats, .. } = &e {
                line.insert("iterations".into(), json!(stats.iterations));
            }
        }
    }
    Ok(Value::Object(line))
}

fn run() -> Result<bool> {
    let o = parse_args()?;
    let text = std::fs::read_to_string(&o.file).with_context(|| format!("reading {}", o.file))?;
    let file = parse_problems(&text).with_context(|| o.file.clone())?;
    for s in &o.sets {
        if !file.sets.iter().any(|x| &x.name == s) {
            bail!("{}: no problem set named {s:?}", o.file);
        }
    }
    let setup = PandaMotion::new(BENCH_FINGER_OPENING_M)?;
    let bounds = if o.mbm_limits {
        JointBounds::new(MBM_LOWER, MBM_UPPER)?
    } else {
        setup.bounds
    };
    // Fail on bad parameters before printing anything.
    RrtConnect::new(
        bounds,
        RrtConnectParams {
            range_rad: o.range_rad,
            resolution_rad: o.resolution_rad,
            timeout_s: o.timeout_ms / 1e3,
            clearance_m: o.clearance_m,
            ..RrtConnectParams::default()
        },
    )?;
    let mut overall = Tally::default();
    let mut per_set = Map::new();
    for set in &file.sets {
        if !o.sets.is_empty() && !o.sets.contains(&set.name) {
            continue;
        }
        let mut t = Tally::default();
        for p in &set.problems {
            let line = run_problem(&setup, bounds, &o, p, &mut [&mut t, &mut overall])?;
            println!("{line}");
        }
        per_set.insert(set.name.clone(), t.json());
    }
    let verify_failures = overall.verify_failures;
    let summary = json!({
        "summary": true,
        "file": o.file,
        "seed": o.seed,
        "repeat": o.repeat,
        "timeout_ms": o.timeout_ms,
        "resolution_rad": o.resolution_rad,
        "range_rad": o.range_rad,
        "clearance_m": o.clearance_m,
        "shortcut_attempts": o.shortcut_attempts,
        "shortcut_failures": o.shortcut_failures,
        "verify_rad": o.verify_rad,
        "joint_limits": if o.mbm_limits { "mbm" } else { "urdf" },
        "finger_opening_m": BENCH_FINGER_OPENING_M,
        "time": "plan+simplify time of solved problems, microseconds, one thread: *_us wall clock, *_cpu_us thread CPU time; minimum over --repeat runs",
        "sets": per_set,
        "overall": overall.json(),
    });
    println!("{summary}");
    if verify_failures > 0 {
        eprintln!("motion_bench: {verify_failures} returned paths failed the re-check");
    }
    Ok(verify_failures == 0)
}

fn main() -> ExitCode {
    match run() {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(3),
        Err(e) => {
            eprintln!("motion_bench: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
