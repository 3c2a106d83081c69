//! `hitl_bags`: inspect and repair rosbag2 MCAP bags.
//!
//! - `hitl_bags info DIR... [--json]`: topics, types, counts, duration and custom_data per bag;
//! - `hitl_bags reindex DIR`: rebuild `metadata.yaml` and the MCAP summary of a bag whose
//!   writer was killed;
//! - `hitl_bags learn-constraints --task T BAGS... -o FILE [--delta-m D]`: the constraints file
//!   of decision 0006 from the human segments of recorded demos;
//! - `hitl_bags export BAGS... -o FILE.npz [--task T] [--valid F]`: the human segments as
//!   training data, the arrays of `scripts/export_robomimic.py` in a NumPy `.npz`.
//!
//! Exits non-zero (with the reason on stderr) when a bag is missing or corrupt.

use std::path::PathBuf;

use anyhow::{Context, Result};
use bags::{cdr, reindex, BagReader};
use clap::{Parser, Subcommand};
use hitl_tamp_msgs::msg::Segment;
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
    /// Learn PreAttach / AttachGrasp constraints from the human segments of recorded demos
    /// (decision 0006's file). Bags lacking the needed topics or segments are reported and
    /// skipped.
    LearnConstraints {
        /// Task id, e.g. square.
        #[arg(long)]
        task: String,
        /// Bag directories.
        #[arg(required = true)]
        bags: Vec<PathBuf>,
        /// Output file.
        #[arg(short, long)]
        output: PathBuf,
        /// Clearance at the pre-contact state: the smallest distance between the two objects'
        /// shapes, m. Default 0.01: the planner's own default hand-off is already at 5 cm
        /// clearance, so only a smaller δ can learn a pose nearer the contact (bags/README.md).
        #[arg(long, default_value_t = 0.01)]
        delta_m: f64,
    },
    /// Export the human segments as training data: robomimic's arrays (as
    /// scripts/export_robomimic.py writes them to HDF5) in a NumPy .npz; HDF5 attributes in
    /// its member attributes.json. Exits 1 when no demo was exported.
    Export {
        /// Bag directories.
        #[arg(required = true)]
        bags: Vec<PathBuf>,
        /// Output file (.npz).
        #[arg(short, long)]
        output: PathBuf,
        /// Task id (env_args.env_name); must be the bags' task (custom_data.task). Default:
        /// the bags' task, `square` if no bag names one.
        #[arg(long)]
        task: Option<String>,
        /// Fraction of the demos in mask/valid (the last ones; at least one of two or more),
        /// strictly between 0 and 1.
        #[arg(long, default_value_t = 0.1, allow_negative_numbers = true)]
        valid: f64,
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
    let segments = segments(&bag).with_context(|| format!("cannot read bag {}", dir.display()))?;
    Ok(json!({
        "path": dir.display().to_string(),
        "segments": segments,
        "outcome": m.custom_data.get("outcome"),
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

/// The segments of a bag (from its `segment` topic): index, kind, action, times, success.
fn segments(bag: &BagReader) -> Result<Vec<serde_json::Value>> {
    let start = bag.metadata().starting_time.nanoseconds_since_epoch;
    let mut by_index: std::collections::BTreeMap<u32, serde_json::Value> = Default::default();
    for m in bag.messages() {
        let m = m?;
        if !m.topic.ends_with("/segment") {
            continue;
        }
        let Ok(s) = cdr::decode::<Segment>(&m.data) else {
            continue;
        };
        let t = m.log_time_ns.saturating_sub(start) as f64 * 1e-9;
        let kind = match s.kind {
            Segment::TAMP => "TAMP",
            Segment::HUMAN => "HUMAN",
            Segment::POLICY => "POLICY",
            _ => "UNKNOWN",
        };
        let e = by_index.entry(s.segment_index).or_insert_with(|| {
            json!({"index": s.segment_index, "kind": kind, "action": s.action,
                   "args": s.action_args, "start_s": null, "end_s": null, "success": null})
        });
        if s.event == Segment::END {
            e["end_s"] = json!(t);
            e["success"] = json!(s.success);
        } else {
            e["start_s"] = json!(t);
        }
    }
    Ok(by_index.into_values().collect())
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
    if let Some(outcome) = v["outcome"].as_str() {
        println!("Outcome:      {outcome}");
    }
    let segs = v["segments"].as_array().cloned().unwrap_or_default();
    if !segs.is_empty() {
        println!("Segments:");
        for s in segs {
            println!(
                "  {} {} {}: {} .. {} s, success {}",
                s["index"],
                s["kind"].as_str().unwrap_or(""),
                s["action"].as_str().unwrap_or(""),
                s["start_s"]
                    .as_f64()
                    .map_or("?".into(), |t| format!("{t:.3}")),
                s["end_s"]
                    .as_f64()
                    .map_or("?".into(), |t| format!("{t:.3}")),
                s["success"]
            );
        }
    }
    if let Some(custom) = v["custom_data"].as_object().filter(|c| !c.is_empty()) {
        println!("Custom data:");
        for (k, val) in custom {
            println!("  {k}: {}", val.as_str().unwrap_or(""));
        }
    }
}

/// The export's checks before anything is written: `--valid` in (0, 1); the task known and
/// the bags' own (`custom_data.task`; default: theirs); every bag that opens reads completely
/// (chunk CRCs, channels, counts: no damaged data goes into training). Bags that do not open
/// (missing, unfinished) are left to the export, which names and skips them. A bag that
/// `reindex` repaired (its recorder died: `custom_data.repaired`) holds part of an episode and
/// is skipped, named on stderr (decision 0010). Returns the task and the bags to export.
fn check_export(
    bags: &[PathBuf],
    task: Option<&str>,
    valid: f64,
) -> Result<(String, Vec<PathBuf>)> {
    // NaN fails both comparisons.
    anyhow::ensure!(
        valid > 0.0 && valid < 1.0,
        "--valid {valid}: must be a fraction strictly between 0 and 1 (the share of the demos \
         put in mask/valid)"
    );
    let known: Vec<&str> = hitl_core::task::BUILTIN_TASK_FILES
        .iter()
        .map(|(f, _)| f.trim_end_matches(".toml"))
        .collect();
    let mut recorded: std::collections::BTreeMap<String, Vec<String>> = Default::default();
    let mut kept = Vec::new();
    for dir in bags {
        let Ok(bag) = BagReader::open(dir) else {
            kept.push(dir.clone());
            continue;
        };
        if let Some(note) = bag.metadata().custom_data.get(reindex::REPAIRED_KEY) {
            eprintln!(
                "{}: skipped: repaired by {note} after its recording was cut ({}); its episode \
                 is incomplete",
                dir.display(),
                bag.metadata()
                    .custom_data
                    .get(reindex::REPAIR_NOTE_KEY)
                    .map_or("", String::as_str)
            );
            continue;
        }
        kept.push(dir.clone());
        if let Some(t) = bag.metadata().custom_data.get("task") {
            recorded
                .entry(t.clone())
                .or_default()
                .push(dir.display().to_string());
        }
        let problems = bag
            .check()
            .with_context(|| format!("refusing to export the damaged bag {}", dir.display()))?;
        if !problems.is_empty() {
            let list: Vec<String> = problems.iter().map(ToString::to_string).collect();
            anyhow::bail!(
                "refusing to export the inconsistent bag {}:\n  {}",
                dir.display(),
                list.join("\n  ")
            );
        }
    }
    let task = match task {
        Some(t) => t.to_owned(),
        None if recorded.len() > 1 => anyhow::bail!(
            "the bags are of several tasks ({}); export one task at a time",
            recorded.keys().cloned().collect::<Vec<_>>().join(", ")
        ),
        None => recorded
            .keys()
            .next()
            .cloned()
            .unwrap_or_else(|| "square".into()),
    };
    anyhow::ensure!(
        known.contains(&task.as_str()),
        "--task {task:?}: unknown task (valid: {})",
        known.join(", ")
    );
    if let Some((other, dirs)) = recorded.iter().find(|(t, _)| **t != task) {
        anyhow::bail!(
            "--task {task}: {} recorded task {other}, not {task} (omit --task to use the bags' \
             own)",
            dirs.join(", ")
        );
    }
    Ok((task, kept))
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
        Cmd::LearnConstraints {
            task,
            bags,
            output,
            delta_m,
        } => {
            let learned = bags::constraints::learn(&task, &bags, delta_m)?;
            for skip in &learned.skipped {
                eprintln!("{skip}");
            }
            if learned.file.actions.is_empty() {
                anyhow::bail!(
                    "no constraints learned from {} bag(s); nothing written",
                    bags.len()
                );
            }
            let text = serde_json::to_string_pretty(&learned.file)?;
            std::fs::write(&output, text + "\n")
                .with_context(|| format!("cannot write {}", output.display()))?;
            for a in &learned.file.actions {
                println!(
                    "{}({}, {}): {} demo(s)",
                    a.action,
                    a.object,
                    a.target,
                    a.demos.len()
                );
            }
            println!("{} written", output.display());
        }
        Cmd::Export {
            bags,
            output,
            task,
            valid,
        } => {
            let (task, bags) = check_export(&bags, task.as_deref(), valid)?;
            let summary = bags::export::export_npz(&bags, &output, &task, valid)
                .with_context(|| format!("cannot write {}", output.display()))?;
            for s in &summary.skipped {
                eprintln!("{s}");
            }
            println!(
                "{}",
                json!({ "demos": summary.demos, "samples": summary.samples })
            );
            if summary.demos == 0 {
                std::process::exit(1);
            }
        }
    }
    Ok(())
}
