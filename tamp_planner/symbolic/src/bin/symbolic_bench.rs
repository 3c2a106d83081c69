//! Median planning time of the Square and Tool Hang skeletons with the fake evaluator.
//!
//! `cargo run --release -p tamp_symbolic --bin symbolic_bench -- [--trials N] [--seed S]
//! [--failure-rate R] [--retries N] [--weight W]`: one line per task, then a JSON summary as the
//! last line. `--weight 0` is greedy best-first search, `W ≥ 1` weighted A*.

use std::path::{Path, PathBuf};
use std::time::Instant;

use tamp_symbolic::fake::FakeEvaluator;
use tamp_symbolic::{
    load_domain, load_problem, load_streams, solve, Algorithm, PlannerConfig, TampProblem,
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut trials = 50usize;
    let mut seed = 0u64;
    let mut failure_rate = 0.0f64;
    let mut retries = PlannerConfig::default().retries;
    let mut weight: Option<u32> = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().ok_or_else(|| format!("{a} needs a value"));
        match a.as_str() {
            "--trials" => trials = val()?.parse()?,
            "--seed" => seed = val()?.parse()?,
            "--failure-rate" => failure_rate = val()?.parse()?,
            "--retries" => retries = val()?.parse()?,
            "--weight" => weight = Some(val()?.parse()?),
            _ => {
                return Err(format!(
                    "unknown argument '{a}' (use --trials, --seed, --failure-rate, --retries, --weight)"
                )
                .into())
            }
        }
    }
    let dir: PathBuf = Path::new(env!("CARGO_MANIFEST_DIR")).join("pddl");
    let domain = load_domain(&dir.join("domain.pddl"))?;
    let streams = load_streams(&dir.join("stream.pddl"), &domain)?;
    let mut json = Vec::new();
    for (task, file) in [("square", "square.pddl"), ("tool_hang", "tool_hang.pddl")] {
        let problem = load_problem(&dir.join(file), &domain)?;
        let tp = TampProblem {
            domain: &domain,
            streams: &streams,
            problem: &problem,
        };
        let mut times_ms = Vec::with_capacity(trials);
        let mut solved = 0;
        let mut calls = 0;
        let mut lens = 0;
        for t in 0..trials {
            let mut cfg = PlannerConfig {
                seed: seed.wrapping_add(t as u64),
                retries,
                ..PlannerConfig::default()
            };
            if let Some(w) = weight {
                cfg.search.algorithm = if w == 0 {
                    Algorithm::Gbfs
                } else {
                    Algorithm::WeightedAstar { weight: w }
                };
            }
            let mut ev = FakeEvaluator::new(&streams);
            ev.failure_rate = failure_rate;
            let t0 = Instant::now();
            let r = solve(tp, &mut ev, &cfg);
            times_ms.push(t0.elapsed().as_secs_f64() * 1e3);
            if let Ok(sol) = r {
                solved += 1;
                calls += sol.stats.stream_calls;
                lens += sol.actions.len();
                if t == 0 {
                    eprintln!("{task} trial 0: {:?}", sol.stats);
                }
            }
        }
        times_ms.sort_by(f64::total_cmp);
        let q = |p: f64| times_ms[((times_ms.len() - 1) as f64 * p).round() as usize];
        let (median, p95, max) = (q(0.5), q(0.95), times_ms[times_ms.len() - 1]);
        let mean_len = lens as f64 / solved.max(1) as f64;
        println!("{task}: {solved}/{trials} solved, {mean_len:.2} actions/plan, median {median:.3} ms, p95 {p95:.3} ms, max {max:.3} ms, {:.1} stream calls/plan", calls as f64 / solved.max(1) as f64);
        json.push(format!(
            "\"{task}\": {{\"trials\": {trials}, \"solved\": {solved}, \"mean_actions\": {mean_len:.3}, \"median_ms\": {median:.4}, \"p95_ms\": {p95:.4}, \"max_ms\": {max:.4}}}"
        ));
    }
    println!(
        "{{\"seed\": {seed}, \"failure_rate\": {failure_rate}, {}}}",
        json.join(", ")
    );
    Ok(())
}
