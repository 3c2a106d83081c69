//! `recorder_driver`: drives `recorder` nodes over DDS, for tests and the load benchmark.
//! Refuses to run outside a loopback-only network namespace (`scripts/netns-run`).
//!
//! - `recorder_driver demo --ns /robot_0 --episode-id ID [--messages N]`: publishes a short
//!   scripted episode (see `bags::driver::demo_episode`) to a recorder already running in that
//!   namespace; prints `{"episode_id": ..., "sent": {topic: count}}`.
//! - `recorder_driver bench --recorder BIN --out DIR [--robots 6] [--seconds 10]`: starts one
//!   recorder per robot, publishes the fleet load of issue 6 in real time, waits for the bags,
//!   and prints what was sent, written and dropped (MB/s, messages/s); the last line is JSON.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use serde_json::json;

#[derive(Parser)]
#[command(
    name = "recorder_driver",
    about = "Drive recorder nodes over DDS (tests, benchmark)"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Publish one short scripted episode to a running recorder.
    Demo {
        /// The recorder's namespace.
        #[arg(long, default_value = "/robot_0")]
        ns: String,
        /// Episode id.
        #[arg(long, default_value = "robot_0/0001")]
        episode_id: String,
        /// Messages per stream topic.
        #[arg(long, default_value_t = 20)]
        messages: u64,
        /// Longest wait for matching and acknowledgements, s.
        #[arg(long, default_value_t = 20.0)]
        timeout_s: f64,
        /// Stay until this bag directory has its metadata.yaml (the recorder closed it).
        #[arg(long)]
        wait_bag: Option<PathBuf>,
    },
    /// Start recorders and measure them under the sustained fleet load.
    Bench {
        /// The recorder executable.
        #[arg(long)]
        recorder: PathBuf,
        /// Where the recorders write (must not hold earlier load bags).
        #[arg(long)]
        out: PathBuf,
        /// Robots (one recorder each).
        #[arg(long, default_value_t = 6)]
        robots: usize,
        /// Seconds of load.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Longest wait for matching, acknowledgements and bags, s.
        #[arg(long, default_value_t = 60.0)]
        timeout_s: f64,
    },
}

fn driver_node() -> Result<hitl_ros::node::RosNode> {
    use hitl_ros::config::{init_from, NodeSpec, Startup};
    let spec = NodeSpec::new("recorder_driver", "drives recorders");
    let Startup::Run(config) =
        init_from(&spec, ["--ros-args"], None, |p| std::fs::read_to_string(p))?
    else {
        bail!("unexpected --help")
    };
    Ok(hitl_ros::testing::create_isolated_node(&config)?)
}

fn demo(
    ns: &str,
    episode_id: &str,
    messages: u64,
    timeout: Duration,
    wait_bag: Option<&Path>,
) -> Result<()> {
    let node = driver_node()?;
    let report = bags::driver::demo_episode(&node, ns, episode_id, messages, true, timeout)?;
    if let Some(dir) = wait_bag {
        wait_for_file(&dir.join("metadata.yaml"), Instant::now() + timeout)?;
    }
    let sent: BTreeMap<&String, usize> =
        report.messages.iter().map(|(k, v)| (k, v.len())).collect();
    println!("{}", json!({"episode_id": report.episode_id, "sent": sent}));
    Ok(())
}

/// CPU seconds (user + system) a process has used, from /proc (100 ticks per second).
fn cpu_s(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = rest.split(' ').collect();
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

fn wait_for_file(path: &Path, deadline: Instant) -> Result<()> {
    while !path.exists() {
        if Instant::now() > deadline {
            bail!("{} did not appear in time", path.display());
        }
        // The bag is written by another process; re-check every 50 ms.
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(())
}

fn stop(children: &mut [Child]) {
    for c in children.iter() {
        if let Ok(pid) = i32::try_from(c.id()) {
            let _ = nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(pid),
                nix::sys::signal::Signal::SIGTERM,
            );
        }
    }
    for c in children.iter_mut() {
        let _ = c.wait();
    }
}

fn bench(
    recorder: &Path,
    out: &Path,
    robots: usize,
    seconds: f64,
    timeout: Duration,
) -> Result<()> {
    let mut children = Vec::new();
    for r in 0..robots {
        let ns = format!("__ns:=/robot_{r}");
        let out_param = format!("out_dir:={}", out.display());
        let child = Command::new(recorder)
            .args(["--ros-args", "-r", &ns, "-p", &out_param])
            .envs(hitl_ros::testing::ISOLATED_ENV.iter().copied())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("starting {}", recorder.display()))?;
        children.push(child);
    }
    let result = (|| -> Result<serde_json::Value> {
        let node = driver_node()?;
        let mix = bags::synthetic::FleetMix {
            robots,
            ..bags::synthetic::FleetMix::paper_fleet()
        };
        let report = bags::driver::fleet_load(&node, mix, seconds, timeout)?;
        let deadline = Instant::now() + timeout;
        let mut written: BTreeMap<String, u64> = BTreeMap::new();
        let mut bag_bytes = 0u64;
        for r in 0..robots {
            let dir = out.join(format!("square/robot_{r}/load-{r}"));
            wait_for_file(&dir.join("metadata.yaml"), deadline)?;
            let bag = bags::BagReader::open(&dir)?;
            for (topic, n) in bag.count_messages()? {
                written.insert(topic, n);
            }
            for f in bag.files() {
                bag_bytes += std::fs::metadata(f)?.len();
            }
        }
        let cpu: Vec<f64> = children.iter().filter_map(|c| cpu_s(c.id())).collect();
        let sent_msgs: u64 = report.sent.values().sum();
        let sent_bytes: u64 = report.bytes.values().sum();
        let mut written_msgs = 0;
        let mut dropped = 0;
        for (topic, n) in &report.sent {
            let w = written.get(topic).copied().unwrap_or(0);
            written_msgs += w;
            dropped += n.saturating_sub(w);
        }
        let t = report.elapsed_s;
        Ok(json!({
            "robots": robots,
            "seconds": t,
            "sent_messages": sent_msgs,
            "written_messages": written_msgs,
            "dropped_messages": dropped,
            "sent_mb_per_s": sent_bytes as f64 / t / 1e6,
            "written_mb_per_s": bag_bytes as f64 / t / 1e6,
            "written_messages_per_s": written_msgs as f64 / t,
            "dropped_messages_per_s": dropped as f64 / t,
            "publisher_late_ticks": report.late_ticks,
            "all_acknowledged": report.acknowledged,
            "recorder_cpu_s": cpu,
        }))
    })();
    stop(&mut children);
    let v = result?;
    println!(
        "sent {} msgs ({:.1} MB/s), written {} ({:.1} MB/s, {:.0} msg/s), dropped {} over {:.1} s",
        v["sent_messages"],
        v["sent_mb_per_s"].as_f64().unwrap_or(0.0),
        v["written_messages"],
        v["written_mb_per_s"].as_f64().unwrap_or(0.0),
        v["written_messages_per_s"].as_f64().unwrap_or(0.0),
        v["dropped_messages"],
        v["seconds"].as_f64().unwrap_or(0.0)
    );
    println!("{v}");
    Ok(())
}

/// The tool's entry point (called by `main.rs`).
pub fn main() -> ExitCode {
    let result = match Cli::parse().cmd {
        Cmd::Demo {
            ns,
            episode_id,
            messages,
            timeout_s,
            wait_bag,
        } => demo(
            &ns,
            &episode_id,
            messages,
            Duration::from_secs_f64(timeout_s),
            wait_bag.as_deref(),
        ),
        Cmd::Bench {
            recorder,
            out,
            robots,
            seconds,
            timeout_s,
        } => bench(
            &recorder,
            &out,
            robots,
            seconds,
            Duration::from_secs_f64(timeout_s),
        ),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("recorder_driver: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
