//! `hitl_bags`: inspect and repair rosbag2 MCAP bags.
//!
//! - `hitl_bags info DIR... [--json]`: topics, types, counts, duration and custom_data per bag;
//! - `hitl_bags reindex DIR`: rebuild `metadata.yaml` and the MCAP summary of a bag whose
//!   writer was killed.
//!
//! Exits non-zero (with the reason on stderr) when a bag is missing or corrupt.

use std::path::PathBuf;

use anyhow::{Context, Result};
use bags::{reindex, BagReader};
use clap::{Parser, Subcommand};
use serde_json::json;

#[derive(Parser)]
#[command(name = "hitl_bags", about = "Inspect and repair rosbag2 (MCAP) bags")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Print each bag's topics, types, counts, duration and custom_data.
    Info {
        /// Bag directories.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Print one JSON document (a list, one object per bag) instead of text.
        #[arg(long)]
        json: bool,
        /// Also check metadata.yaml against the files (channels, QoS, message counts).
        #[arg(long)]
        verify: bool,
    },
    /// Rebuild metadata.yaml and the MCAP summary of an unfinished bag.
    Reindex {
        /// Bag directory.
        dir: PathBuf,
    },
}

fn info(dir: &PathBuf, verify: bool) -> Result<serde_json::Value> {
    let bag = BagReader::open(dir).with_context(|| format!("cannot open bag {}", dir.display()))?;
    let m = bag.metadata();
    // Always parse the files' summaries (or scan them), so a corrupt file fails `info` too.
    let channels = bag
        .channels()
        .with_context(|| format!("cannot read bag {}", dir.display()))?;
    let problems = if verify {
        bag.check()
            .with_context(|| format!("cannot read bag {}", dir.display()))?
    } else {
        Vec::new()
    };
    if !problems.is_empty() {
        let list: Vec<String> = problems.iter().map(ToString::to_string).collect();
        anyhow::bail!(
            "{}: inconsistent bag:\n  {}",
            dir.display(),
            list.join("\n  ")
        );
    }
    let topics: Vec<_> = m
        .topics_with_message_count
        .iter()
        .map(|t| {
            json!({
                "name": t.topic_metadata.name,
                "type": t.topic_metadata.type_name,
                "message_count": t.message_count,
            })
        })
        .collect();
    Ok(json!({
        "path": dir.display().to_string(),
        "storage": m.storage_identifier,
        "version": m.version,
        "ros_distro": m.ros_distro,
        "files": m.relative_file_paths,
        "starting_time_ns": m.starting_time.nanoseconds_since_epoch,
        "duration_s": m.duration.nanoseconds as f64 * 1e-9,
        "message_count": m.message_count,
        "topics": topics,
        "channels": channels.len(),
        "custom_data": m.custom_data,
    }))
}

fn print_text(v: &serde_json::Value) {
    println!("Bag:          {}", v["path"].as_str().unwrap_or(""));
    println!(
        "Storage:      {} (version {}, {})",
        v["storage"].as_str().unwrap_or(""),
        v["version"],
        v["ros_distro"].as_str().unwrap_or("")
    );
    println!(
        "Duration:     {:.3} s",
        v["duration_s"].as_f64().unwrap_or(0.0)
    );
    println!("Messages:     {}", v["message_count"]);
    println!("Topics:");
    for t in v["topics"].as_array().into_iter().flatten() {
        println!(
            "  {} ({}): {}",
            t["name"].as_str().unwrap_or(""),
            t["type"].as_str().unwrap_or(""),
            t["message_count"]
        );
    }
    if let Some(custom) = v["custom_data"].as_object().filter(|c| !c.is_empty()) {
        println!("Custom data:");
        for (k, val) in custom {
            println!("  {k}: {}", val.as_str().unwrap_or(""));
        }
    }
}

fn main() -> Result<()> {
    match Cli::parse().cmd {
        Cmd::Info { dirs, json, verify } => {
            let infos = dirs
                .iter()
                .map(|d| info(d, verify))
                .collect::<Result<Vec<_>>>()?;
            if json {
                println!("{}", serde_json::to_string_pretty(&infos)?);
            } else {
                for (i, v) in infos.iter().enumerate() {
                    if i > 0 {
                        println!();
                    }
                    print_text(v);
                }
            }
        }
        Cmd::Reindex { dir } => {
            let report =
                reindex(&dir).with_context(|| format!("cannot reindex {}", dir.display()))?;
            for f in &report.files {
                let state = if f.was_complete {
                    "complete, kept"
                } else {
                    "rewritten"
                };
                println!("{}: {} messages ({state})", f.path.display(), f.messages);
                if let Some(why) = &f.stopped_at {
                    println!("  scan stopped at a damaged record: {why}");
                }
            }
            println!(
                "{}: metadata.yaml written, {} messages",
                dir.display(),
                report.metadata.message_count
            );
        }
    }
    Ok(())
}
