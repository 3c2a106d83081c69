//! Test helper: writes synthetic fleet bags, optionally paced in real time (for kill tests).
//!
//! `bags_testbin write DIR [--robots N] [--seconds S] [--cloud WxH] [--realtime] [--custom K=V]...`
//! In `--realtime` mode each message is written at its wall-clock time and a line
//! `wrote <n> <log_time_ns>` is printed (and flushed) after each, so a test can kill the
//! process and know what must have reached the disk.

use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use bags::encoder::{EncoderOptions, Topic};
use bags::synthetic::{FleetMix, TICK_NS};
use bags::writer::{now_ns, BagWriter};
use bags::{msgdef, Qos};
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(about = "Writes synthetic rosbag2 bags for the bags tests")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Write a fleet bag.
    Write {
        /// Bag directory to create.
        dir: std::path::PathBuf,
        /// Robots.
        #[arg(long, default_value_t = 1)]
        robots: usize,
        /// Seconds of data.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
        /// Cloud size WxH.
        #[arg(long, default_value = "64x48")]
        cloud: String,
        /// Pace messages in real time and report each write.
        #[arg(long)]
        realtime: bool,
        /// custom_data entries KEY=VALUE.
        #[arg(long)]
        custom: Vec<String>,
        /// Also record a std_msgs/String topic `/notes` with best-effort QoS.
        #[arg(long)]
        notes: bool,
    },
}

fn main() -> Result<()> {
    let Cmd::Write {
        dir,
        robots,
        seconds,
        cloud,
        realtime,
        custom,
        notes,
    } = Cli::parse().cmd;
    let (w, h) = cloud.split_once('x').context("--cloud is WxH")?;
    let mix = FleetMix {
        robots,
        image_size: (84, 84),
        cloud_size: (w.parse()?, h.parse()?),
    };
    let mut bag = BagWriter::create(&dir, msgdef::builtin(), EncoderOptions::default())?;
    for kv in custom {
        let Some((k, v)) = kv.split_once('=') else {
            bail!("--custom {kv}: expected KEY=VALUE")
        };
        bag.set_custom_data(k, v)?;
    }
    let mut ids = Vec::new();
    for (name, kind) in mix.topics() {
        let qos = if kind == bags::synthetic::Kind::JointState {
            Qos::reliable(10)
        } else {
            Qos::sensor_data()
        };
        let topic = Topic {
            name,
            type_name: kind.type_name().into(),
            offered_qos_profiles: vec![qos],
        };
        ids.push((bag.add_topic(&topic)?, kind));
    }
    let notes_id = if notes {
        let topic = Topic {
            name: "/notes".into(),
            type_name: "std_msgs/msg/String".into(),
            offered_qos_profiles: vec![Qos::sensor_data(), Qos::transient_local()],
        };
        Some(bag.add_topic(&topic)?)
    } else {
        None
    };
    let ticks = (seconds * 1e9 / TICK_NS as f64).round() as u64;
    let start_ns = if realtime {
        now_ns()
    } else {
        1_700_000_000_000_000_000
    };
    let start = Instant::now();
    let mut written = 0u64;
    let stdout = std::io::stdout();
    for tick in 0..ticks {
        if realtime {
            let due = Duration::from_nanos(tick * TICK_NS);
            if let Some(wait) = due.checked_sub(start.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        for &(id, kind) in &ids {
            if tick % kind.period_ticks() != 0 {
                continue;
            }
            let log_ns = if realtime {
                now_ns()
            } else {
                start_ns + tick * TICK_NS
            };
            let msg = mix.message(kind, start_ns + tick * TICK_NS, written);
            bag.write(id, log_ns, start_ns + tick * TICK_NS, &msg)?;
            written += 1;
            if realtime {
                let mut out = stdout.lock();
                writeln!(out, "wrote {written} {log_ns}")?;
                out.flush()?;
            }
        }
        if let Some(id) = notes_id {
            if tick % 50 == 0 {
                let t = start_ns + tick * TICK_NS;
                bag.write(id, t, t, &bags::synthetic::string(&format!("note {tick}")))?;
                written += 1;
            }
        }
    }
    let meta = bag.close()?;
    println!("closed {} messages", meta.message_count);
    Ok(())
}
