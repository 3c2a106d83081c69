//! Whole-task planning benchmark: plans a task from seeded random initial states, validates
//! every plan (symbolic replay, human actions, dense collision re-check) and prints one JSON
//! line per trial, then the summary
//! `{"task", "trials", "solved", "median_ms", "p95_ms", "max_ms", ...}` as the last line.
//!
//! ```sh
//! cargo run --release -p tamp_planner --bin plan_bench -- --task square --trials 100 --seed 0
//! ```

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use serde_json::json;
use tamp_planner::tamp::validate::validate_plan;
use tamp_planner::tamp::{Observation, PlanOptions, PlanStatus, TampPlanner};

struct Args {
    task: String,
    trials: u64,
    seed: u64,
    budget_s: f64,
    constraints_dir: Option<PathBuf>,
    quiet: bool,
    failures: bool,
}

fn parse_args() -> Result<Args> {
    let mut a = Args {
        task: "square".into(),
        trials: 20,
        seed: 0,
        budget_s: 2.0,
        constraints_dir: None,
        quiet: false,
        failures: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut val = || it.next().with_context(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--task" => a.task = val()?,
            "--trials" => a.trials = val()?.parse().context("--trials")?,
            "--seed" => a.seed = val()?.parse().context("--seed")?,
            "--budget-s" => a.budget_s = val()?.parse().context("--budget-s")?,
            "--constraints-dir" => a.constraints_dir = Some(val()?.into()),
            "--quiet" => a.quiet = true,
            "--failures" => a.failures = true,
            "-h" | "--help" => {
                println!(
                    "plan_bench --task <task> --trials <n> --seed <s> [--budget-s 2] \
                     [--constraints-dir DIR] [--quiet] [--failures]\n\
                     --quiet: only the summary; --failures: also the line of every trial that \
                     is not a valid solved plan (with --quiet)"
                );
                std::process::exit(0);
            }
            other => bail!("unknown argument {other:?} (see --help)"),
        }
    }
    Ok(a)
}

fn nearest_rank(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let k = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[k - 1]
}

fn main() -> Result<()> {
    let args = parse_args()?;
    let planner = TampPlanner::new(args.constraints_dir.clone())?;
    let task = planner.task(&args.task)?;
    let mut times_ms = Vec::new();
    let (mut solved, mut invalid, mut actions) = (0u64, 0u64, 0usize);
    for k in 0..args.trials {
        let seed = args.seed + k;
        let state = task.sample_initial_state(seed)?;
        let obs = Observation::from_initial_state(&task, &state);
        let opts = PlanOptions {
            time_budget_s: args.budget_s,
            seed,
            ..PlanOptions::default()
        };
        let plan = planner.plan(&args.task, &obs, &opts)?;
        let ms = plan.planning_time_s * 1e3;
        let ok = plan.status == PlanStatus::Solved;
        let verdict = if ok {
            validate_plan(&planner, &task, &obs, &plan).map_err(|e| e.to_string())
        } else {
            Err("not solved".into())
        };
        if ok {
            if verdict.is_ok() {
                solved += 1;
                times_ms.push(ms);
                actions += plan.steps.len();
            } else {
                invalid += 1;
            }
        }
        if !args.quiet || (args.failures && verdict.is_err()) {
            let names: Vec<String> = plan
                .steps
                .iter()
                .map(|s| format!("{}({})", s.name, s.args.join(", ")))
                .collect();
            println!(
                "{}",
                json!({
                    "seed": seed,
                    "status": format!("{:?}", plan.status),
                    "valid": verdict.is_ok(),
                    "error": verdict.err(),
                    "ms": ms,
                    "iterations": plan.iterations,
                    "stream_evaluations": plan.stream_evaluations,
                    "search_ms": plan.search_time_s * 1e3,
                    "stream_ms": plan.stream_time_s * 1e3,
                    "message": plan.message,
                    "streams": plan.stream_counts.iter().map(|(k, (c, f))| (k.clone(), json!([c, f]))).collect::<serde_json::Map<_, _>>(),
                    "plan": names,
                })
            );
        }
    }
    let mut sorted = times_ms.clone();
    sorted.sort_by(f64::total_cmp);
    println!(
        "{}",
        json!({
            "task": args.task,
            "trials": args.trials,
            "solved": solved,
            "invalid": invalid,
            "median_ms": nearest_rank(&sorted, 0.5),
            "p95_ms": nearest_rank(&sorted, 0.95),
            "max_ms": sorted.last().copied().unwrap_or(f64::NAN),
            "mean_actions": if solved > 0 { actions as f64 / solved as f64 } else { 0.0 },
            "budget_s": args.budget_s,
        })
    );
    Ok(())
}
