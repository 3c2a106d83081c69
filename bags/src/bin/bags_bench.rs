//! Benchmark of the bag writer on the fleet mix: 6 robots × (joint states at 100 Hz, two
//! 84×84 rgb8 images at 20 Hz, a 640×480 x/y/z/rgb cloud at 1 Hz), written as fast as
//! possible. Prints a line per run and, last, one JSON line with MB/s and messages/s written
//! and the real-time factor (seconds of data written per second of wall time).
//!
//! `bags_bench [--seconds S] [--robots N] [--dir DIR]`

use std::time::Instant;

use anyhow::Result;
use bags::encoder::{EncoderOptions, Topic};
use bags::synthetic::{FleetMix, Kind, TICK_NS};
use bags::writer::BagWriter;
use bags::{msgdef, Qos};
use clap::Parser;
use serde_json::json;

#[derive(Parser)]
#[command(about = "Throughput of the rosbag2 MCAP writer on the fleet recording mix")]
struct Cli {
    /// Seconds of data to write.
    #[arg(long, default_value_t = 10)]
    seconds: u64,
    /// Robots.
    #[arg(long, default_value_t = 6)]
    robots: usize,
    /// Directory for the bag (default: a temporary directory, removed afterwards).
    #[arg(long)]
    dir: Option<std::path::PathBuf>,
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    let mix = FleetMix {
        robots: cli.robots,
        ..FleetMix::paper_fleet()
    };
    let tmp = tempdir_for(cli.dir.as_deref())?;
    let dir = tmp.join("bench_bag");
    let t0 = 1_700_000_000_000_000_000u64;
    // Payloads are made once per kind: the benchmark measures the writer, not the generator.
    let payload = |kind| mix.message(kind, t0, 0);
    let payloads = [
        (Kind::JointState, payload(Kind::JointState)),
        (Kind::Image, payload(Kind::Image)),
        (Kind::Cloud, payload(Kind::Cloud)),
    ];
    let mut bag = BagWriter::create(&dir, msgdef::builtin(), EncoderOptions::default())?;
    let mut ids = Vec::new();
    for (name, kind) in mix.topics() {
        let topic = Topic {
            name,
            type_name: kind.type_name().into(),
            offered_qos_profiles: vec![Qos::sensor_data()],
        };
        ids.push((bag.add_topic(&topic)?, kind));
    }
    let start = Instant::now();
    for tick in 0..cli.seconds * 100 {
        let t = t0 + tick * TICK_NS;
        for &(id, kind) in &ids {
            if tick % kind.period_ticks() == 0 {
                let data = &payloads
                    .iter()
                    .find(|(k, _)| *k == kind)
                    .map(|(_, d)| d)
                    .unwrap_or(&payloads[0].1);
                bag.write(id, t, t, data)?;
            }
        }
    }
    let meta = bag.close()?;
    let wall_s = start.elapsed().as_secs_f64();
    let file_bytes = std::fs::metadata(dir.join("bench_bag_0.mcap"))?.len();
    if cli.dir.is_none() {
        std::fs::remove_dir_all(&tmp)?;
    }
    let mb_per_s = file_bytes as f64 / 1e6 / wall_s;
    let msgs_per_s = meta.message_count as f64 / wall_s;
    let needed_mb_per_s = file_bytes as f64 / 1e6 / cli.seconds as f64;
    println!(
        "wrote {} messages, {:.1} MB ({} s of data for {} robots) in {wall_s:.3} s: {mb_per_s:.1} MB/s, {msgs_per_s:.0} msg/s; the live load is {needed_mb_per_s:.1} MB/s",
        meta.message_count,
        file_bytes as f64 / 1e6,
        cli.seconds,
        cli.robots
    );
    println!(
        "{}",
        json!({
            "bench": "bags_writer_fleet_mix",
            "robots": cli.robots,
            "data_s": cli.seconds,
            "messages": meta.message_count,
            "bytes": file_bytes,
            "wall_s": wall_s,
            "mb_per_s": mb_per_s,
            "messages_per_s": msgs_per_s,
            "live_load_mb_per_s": needed_mb_per_s,
            "realtime_factor": cli.seconds as f64 / wall_s,
        })
    );
    Ok(())
}

fn tempdir_for(dir: Option<&std::path::Path>) -> Result<std::path::PathBuf> {
    let base = match dir {
        Some(d) => d.to_owned(),
        None => std::env::temp_dir().join(format!("bags_bench_{}", std::process::id())),
    };
    std::fs::create_dir_all(&base)?;
    Ok(base)
}
