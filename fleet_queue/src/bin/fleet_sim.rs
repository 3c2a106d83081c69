//! `fleet_sim`: prints the discrete-event simulation's operator utilisation and throughput for
//! fleets of 1..N robots beside the paper's fleet-size rule, then one JSON object as the last line.
//!
//! Run `fleet_sim --help` for the options.

use anyhow::{bail, Context, Result};
use fleet_queue::sim::{sweep, DurationDist, Shift, SimConfig};

const HELP: &str = "\
fleet_sim: simulate one operator serving N robots through the FIFO fleet queue

Options (defaults in brackets):
  --tamp-mean-s S        mean TAMP segment duration per human segment [16]
  --human-mean-s S       mean human segment duration [4.05]
  --handoff-s S          fixed operator hand-off time per segment [0]
  --reset-s S            fixed robot reset time after each demo [0]
  --segments-per-demo K  human segments per demo [1]
  --dist D               fixed | uniform | exponential | lognormal [lognormal]
  --cv C                 coefficient of variation for uniform/lognormal [0.3]
  --horizon-s S          simulated time per fleet size [36000]
  --seed N               generator seed [0]
  --on-s S --off-s S     operator works S s then rests S s, repeatedly [always present]
  --max-robots N         largest fleet simulated [8]
  --help                 this text
";

#[derive(Debug, Clone, PartialEq)]
struct Args {
    tamp_mean_s: f64,
    human_mean_s: f64,
    handoff_s: f64,
    reset_s: f64,
    segments_per_demo: u32,
    dist: String,
    cv: f64,
    horizon_s: f64,
    seed: u64,
    max_robots: u32,
    on_s: Option<f64>,
    off_s: Option<f64>,
}

impl Default for Args {
    fn default() -> Self {
        Self {
            tamp_mean_s: 16.0,
            human_mean_s: 4.05,
            handoff_s: 0.0,
            reset_s: 0.0,
            segments_per_demo: 1,
            dist: "lognormal".into(),
            cv: 0.3,
            horizon_s: 36_000.0,
            seed: 0,
            max_robots: 8,
            on_s: None,
            off_s: None,
        }
    }
}

/// Parses the options; `Ok(None)` means `--help`.
fn parse(argv: &[String]) -> Result<Option<Args>> {
    let mut a = Args::default();
    let mut it = argv.iter();
    while let Some(flag) = it.next() {
        if flag == "--help" || flag == "-h" {
            return Ok(None);
        }
        let value = it.next().with_context(|| format!("{flag} needs a value"))?;
        let f = || -> Result<f64> {
            value
                .parse::<f64>()
                .with_context(|| format!("{flag}: `{value}` is not a number"))
        };
        match flag.as_str() {
            "--tamp-mean-s" => a.tamp_mean_s = f()?,
            "--human-mean-s" => a.human_mean_s = f()?,
            "--handoff-s" => a.handoff_s = f()?,
            "--reset-s" => a.reset_s = f()?,
            "--cv" => a.cv = f()?,
            "--horizon-s" => a.horizon_s = f()?,
            "--segments-per-demo" => {
                a.segments_per_demo = value.parse().context("--segments-per-demo")?
            }
            "--seed" => a.seed = value.parse().context("--seed")?,
            "--max-robots" => a.max_robots = value.parse().context("--max-robots")?,
            "--dist" => a.dist = value.clone(),
            "--on-s" => a.on_s = Some(f()?),
            "--off-s" => a.off_s = Some(f()?),
            other => bail!("unknown option `{other}` (see --help)"),
        }
    }
    if a.on_s.is_some() != a.off_s.is_some() {
        bail!("--on-s and --off-s go together");
    }
    if a.max_robots == 0 {
        bail!("--max-robots must be at least 1");
    }
    Ok(Some(a))
}

/// A distribution with the given mean and the chosen shape.
fn dist(kind: &str, mean_s: f64, cv: f64) -> Result<DurationDist> {
    Ok(match kind {
        "fixed" => DurationDist::Fixed { s: mean_s },
        // A uniform with standard deviation cv·mean has half-width √3·cv·mean.
        "uniform" => {
            let half = 3f64.sqrt() * cv * mean_s;
            DurationDist::Uniform {
                min_s: mean_s - half,
                max_s: mean_s + half,
            }
        }
        "exponential" => DurationDist::Exponential { mean_s },
        "lognormal" => DurationDist::LogNormal { mean_s, cv },
        other => bail!("unknown --dist `{other}` (fixed, uniform, exponential, lognormal)"),
    })
}

fn config(a: &Args) -> Result<SimConfig> {
    Ok(SimConfig {
        robots: 1,
        tamp_segment: dist(&a.dist, a.tamp_mean_s, a.cv)?,
        human_segment: dist(&a.dist, a.human_mean_s, a.cv)?,
        handoff: DurationDist::Fixed { s: a.handoff_s },
        reset: DurationDist::Fixed { s: a.reset_s },
        human_segments_per_demo: a.segments_per_demo,
        horizon_s: a.horizon_s,
        seed: a.seed,
        shift: a
            .on_s
            .zip(a.off_s)
            .map(|(on_s, off_s)| Shift { on_s, off_s }),
    })
}

fn main() -> Result<()> {
    let argv: Vec<String> = std::env::args().skip(1).collect();
    let Some(args) = parse(&argv)? else {
        print!("{HELP}");
        return Ok(());
    };
    let cfg = config(&args)?;
    cfg.validate()?;
    let rule = cfg.fleet_rule()?;
    let results = sweep(&cfg, 1..=args.max_robots)?;
    // Deterministic-durations prediction: min(1, N·H/(H+T)) per human segment cycle.
    let h = cfg.mean_operator_s_per_segment();
    let t = cfg.mean_robot_s_per_segment();
    println!(
        "fleet_sim: T = {t:.2} s robot time and H = {h:.2} s operator time per human segment, \
         {} per demo, {} durations (cv {}), {} s simulated, seed {}",
        args.segments_per_demo, args.dist, args.cv, args.horizon_s, args.seed
    );
    let duty = cfg.shift.map_or(100.0, |s| s.duty_percent());
    println!(
        "fleet rule N >= 1 + (R_H/R_T)(X/100) = 1 + (T/H)({duty:.0}/100) = {:.2} -> {} robots{}",
        rule.exact,
        rule.robots,
        if cfg.shift.is_some() {
            " (busy% is of the operator's working time)"
        } else {
            ""
        }
    );
    println!(" N  busy%  fixed%  demos/op-min  demos/robot-h  wait_mean_s  wait_p99_s");
    let mut rows = Vec::new();
    for r in &results {
        let fixed = (f64::from(r.robots) * h / (h + t)).min(1.0);
        let marker = if r.robots == rule.robots {
            "  <- rule"
        } else {
            ""
        };
        println!(
            "{:>2}  {:>5.1}  {:>6.1}  {:>12.2}  {:>13.1}  {:>11.2}  {:>10.2}{marker}",
            r.robots,
            100.0 * r.busy_fraction,
            100.0 * fixed,
            r.demos_per_operator_min,
            r.demos_per_robot_hour,
            r.mean_queue_wait_s,
            r.p99_queue_wait_s
        );
        rows.push(format!(
            "{{\"robots\":{},\"busy_fraction\":{:.6},\"fixed_durations_busy_fraction\":{:.6},\
             \"demos_completed\":{},\"demos_per_operator_min\":{:.6},\"demos_per_robot_hour\":{:.6},\
             \"mean_queue_wait_s\":{:.6},\"p99_queue_wait_s\":{:.6}}}",
            r.robots,
            r.busy_fraction,
            fixed,
            r.demos_completed,
            r.demos_per_operator_min,
            r.demos_per_robot_hour,
            r.mean_queue_wait_s,
            r.p99_queue_wait_s
        ));
    }
    println!(
        "{{\"tamp_s_per_segment\":{t},\"operator_s_per_segment\":{h},\"segments_per_demo\":{},\
         \"dist\":\"{}\",\"cv\":{},\"duty_percent\":{duty},\"horizon_s\":{},\"seed\":{},\"rule_exact\":{:.6},\
         \"rule_robots\":{},\"rows\":[{}]}}",
        args.segments_per_demo,
        args.dist,
        args.cv,
        args.horizon_s,
        args.seed,
        rule.exact,
        rule.robots,
        rows.join(",")
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn argv(s: &str) -> Vec<String> {
        s.split_whitespace().map(String::from).collect()
    }

    #[test]
    fn parses_options_and_rejects_bad_ones() {
        assert_eq!(parse(&[]).unwrap(), Some(Args::default()));
        assert_eq!(parse(&argv("--help")).unwrap(), None);
        let a = parse(&argv(
            "--tamp-mean-s 10 --dist fixed --max-robots 3 --seed 9",
        ))
        .unwrap()
        .unwrap();
        assert_eq!(
            (a.tamp_mean_s, a.dist.as_str(), a.max_robots, a.seed),
            (10.0, "fixed", 3, 9)
        );
        assert!(parse(&argv("--tamp-mean-s")).is_err());
        assert!(parse(&argv("--tamp-mean-s ten")).is_err());
        assert!(parse(&argv("--bogus 1")).is_err());
        assert!(parse(&argv("--max-robots 0")).is_err());
        assert!(parse(&argv("--on-s 60")).is_err());
        let a = parse(&argv("--on-s 60 --off-s 20")).unwrap().unwrap();
        assert_eq!(
            config(&a).unwrap().shift,
            Some(Shift {
                on_s: 60.0,
                off_s: 20.0
            })
        );
        assert!(dist("gamma", 1.0, 0.3).is_err());
        // The uniform stand-in keeps the mean and the requested spread.
        let DurationDist::Uniform { min_s, max_s } = dist("uniform", 10.0, 0.1).unwrap() else {
            panic!("uniform expected");
        };
        assert!((0.5 * (min_s + max_s) - 10.0).abs() < 1e-12);
        assert!(((max_s - min_s) / 12f64.sqrt() - 1.0).abs() < 1e-12);
    }
}
