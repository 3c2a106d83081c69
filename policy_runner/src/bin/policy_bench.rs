//! `policy_bench`: training throughput (sequences per second, batch 100, length 10, the
//! full-size robomimic model) and inference latency per step (batch 1) on synthetic data.
//! Prints the figures, then one JSON line. `--threads 1` (default) gives per-core figures.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Parser;

use policy_runner::data::{ActionScaling, Dataset, Demo};
use policy_runner::model::ModelConfig;
use policy_runner::rng::Rng;
use policy_runner::train::{TrainConfig, Trainer};
use policy_runner::{ObsKey, Policy};

#[derive(Parser)]
#[command(name = "policy_bench", about = "BC-RNN training and inference figures")]
struct Args {
    /// Threads for candle and rayon (training; inference is always one thread).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Timed training steps (after 2 warm-up steps); the median is reported.
    #[arg(long, default_value_t = 15)]
    train_steps: usize,
    /// Timed inference steps (after 200 warm-up steps).
    #[arg(long, default_value_t = 5000)]
    infer_steps: usize,
    /// Observation dimension (30: the 2,004,475-parameter model of the design notes).
    #[arg(long, default_value_t = 30)]
    obs_dim: usize,
    /// Windows per batch.
    #[arg(long, default_value_t = 100)]
    batch: usize,
    /// LSTM hidden size.
    #[arg(long, default_value_t = 400)]
    hidden: usize,
}

/// CPU seconds this process has used (utime + stime of /proc/self/stat, 100 Hz ticks).
fn cpu_s() -> f64 {
    std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|s| {
            let rest = &s[s.rfind(')')? + 2..];
            let f: Vec<&str> = rest.split_whitespace().collect();
            Some((f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?) / 100.0)
        })
        .unwrap_or(f64::NAN)
}

/// The host's 1-minute load average (/proc/loadavg): the figures' context on a shared machine.
fn loadavg() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(f64::NAN)
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn main() -> anyhow::Result<()> {
    let a = Args::parse();
    std::env::set_var("RAYON_NUM_THREADS", a.threads.to_string());
    rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads)
        .build_global()
        .ok();
    let mut rng = Rng::new(0, 77);
    let demos: Vec<Demo> = (0..20)
        .map(|i| {
            let len = 100;
            Demo {
                name: format!("demo_{i}"),
                len,
                obs: (0..len * a.obs_dim)
                    .map(|_| rng.uniform_f32() - 0.5)
                    .collect(),
                actions: (0..len * 7)
                    .map(|_| rng.uniform_f32() * 1.8 - 0.9)
                    .collect(),
            }
        })
        .collect();
    let data = Dataset {
        path: PathBuf::from("synthetic"),
        sha256: String::new(),
        task: "bench".into(),
        obs_keys: vec![
            ObsKey::new("robot0_eef_pos", 3),
            ObsKey::new("object", a.obs_dim - 3),
        ],
        scaling: ActionScaling {
            max_delta_pos_m: 0.05,
            max_delta_rot_rad: 0.5,
        },
        valid: demos[18..].to_vec(),
        train: demos[..18].to_vec(),
    };
    let model = ModelConfig {
        hidden: a.hidden,
        ..ModelConfig::robomimic(a.obs_dim)
    };
    let params = model.param_count();
    let tc = TrainConfig {
        batch: a.batch,
        threads: a.threads,
        ..TrainConfig::new(1)
    };
    let mut t = Trainer::new(data, model.clone(), tc, "bench".into())?;
    for _ in 0..2 {
        t.train_step()?;
    }
    let mut times = Vec::with_capacity(a.train_steps);
    let mut phases = [0.0f64; 3];
    let cpu0 = cpu_s();
    for _ in 0..a.train_steps {
        let s = Instant::now();
        t.train_step()?;
        times.push(s.elapsed().as_secs_f64());
        for (p, x) in phases.iter_mut().zip(t.last_step_phases_s) {
            *p += x / a.train_steps as f64;
        }
    }
    let cpu_step_s = (cpu_s() - cpu0) / a.train_steps as f64;
    times.sort_by(f64::total_cmp);
    let step_s = quantile(&times, 0.5);
    let seq_per_s = a.batch as f64 / step_s;
    println!(
        "train phases (mean wall): forward {:.1} ms, backward {:.1} ms, Adam {:.1} ms; CPU time per step {:.1} ms = {:.0} seq per CPU-second",
        phases[0] * 1e3,
        phases[1] * 1e3,
        phases[2] * 1e3,
        cpu_step_s * 1e3,
        a.batch as f64 / cpu_step_s
    );
    println!(
        "train: {params} parameters, batch {}, T {}, {} threads: median step {:.1} ms (min {:.1}, max {:.1}) = {:.0} seq/s ({:.0} seq/s per core)",
        a.batch,
        model.seq_len,
        a.threads,
        step_s * 1e3,
        times[0] * 1e3,
        times[times.len() - 1] * 1e3,
        seq_per_s,
        seq_per_s / a.threads as f64
    );

    let dir = std::env::temp_dir().join(format!("policy_bench_{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let ck = dir.join("bench.safetensors");
    t.save(&ck)?;
    let mut p = Policy::load(&ck).context("loading the benchmark checkpoint")?;
    std::fs::remove_dir_all(&dir).ok();
    let obs: Vec<Vec<f32>> = (0..64)
        .map(|_| (0..a.obs_dim).map(|_| rng.uniform_f32() - 0.5).collect())
        .collect();
    for i in 0..200 {
        p.act(&obs[i % 64])?;
    }
    let mut lat = Vec::with_capacity(a.infer_steps);
    let mut sink = 0.0f32;
    let cpu1 = cpu_s();
    for i in 0..a.infer_steps {
        let s = Instant::now();
        let act = p.act(&obs[i % 64])?;
        lat.push(s.elapsed().as_secs_f64() * 1e6);
        sink += act[0];
    }
    let infer_cpu_us = (cpu_s() - cpu1) / a.infer_steps as f64 * 1e6;
    lat.sort_by(f64::total_cmp);
    let (p50, p90, p99) = (
        quantile(&lat, 0.5),
        quantile(&lat, 0.9),
        quantile(&lat, 0.99),
    );
    let over_1ms = lat.iter().filter(|&&x| x > 1000.0).count() as f64 / lat.len() as f64;
    println!(
        "inference: batch 1, one thread, {} steps: p50 {p50:.0} µs, p90 {p90:.0} µs, p99 {p99:.0} µs, max {:.0} µs, {:.2} % over 1 ms, mean CPU {infer_cpu_us:.0} µs (checksum {sink:.3})",
        a.infer_steps,
        lat[lat.len() - 1],
        over_1ms * 100.0
    );
    println!(
        "{}",
        serde_json::json!({
            "params": params,
            "obs_dim": a.obs_dim,
            "batch": a.batch,
            "seq_len": model.seq_len,
            "hidden": a.hidden,
            "threads": a.threads,
            "train_step_ms_median": step_s * 1e3,
            "train_seq_per_s": seq_per_s,
            "train_seq_per_s_per_core": seq_per_s / a.threads as f64,
            "train_cpu_ms_per_step": cpu_step_s * 1e3,
            "train_seq_per_cpu_s": a.batch as f64 / cpu_step_s,
            "train_phases_ms": phases.map(|p| p * 1e3),
            "infer_us_p50": p50,
            "infer_us_p90": p90,
            "infer_us_p99": p99,
            "infer_frac_over_1ms": over_1ms,
            "infer_us_max": lat[lat.len() - 1],
            "infer_cpu_us_mean": infer_cpu_us,
            "loadavg_1m": loadavg(),
        })
    );
    Ok(())
}
