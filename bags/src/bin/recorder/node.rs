//! `recorder`: records one robot's episodes as rosbag2 (MCAP) bags, one per episode.
//!
//! Runs in the robot's namespace (`-r __ns:=/robot_0`). Subscribes to `episode`, `segment`,
//! `joint_states`, `ee_pose`, `objects/ground_truth`, `objects/estimated`, `task_state`, the
//! commands the gate sends (`joint_position_controller/commands`,
//! `osc_controller/delta_twist_cmds`, `gripper_controller/commands`), `camera/front/image_raw`,
//! `camera/wrist/image_raw` and `camera/front/points` (see `bags::recorder::recorded_topics`),
//! and writes every sample as the CDR bytes received. An `episode` START opens
//! `<out_dir>/<task>/<robot>/<episode id>/`, END closes it; task, seed, mode, operator and
//! outcome go to `custom_data`. Chunks reach the file at least every `flush_interval_s`, so a
//! killed recorder loses at most that much; at start-up it reindexes the unfinished bags a
//! killed predecessor left (parameter `reindex_unfinished`).
//!
//! Run with `--help` for the parameters. Everything that opens DDS in tests runs inside
//! `scripts/netns-run`.

use std::path::PathBuf;
use std::pin::Pin;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use bags::dds::{self, RawSample};
use bags::recorder::{
    check_out_dir, recorded_topics, unfinished_bags, EpisodeRecorder, QosClass, RecorderEvent,
    ResolvedTopic, TopicSelection, EPISODE_TOPIC,
};
use bags::writer::now_ns;
use bags::EncoderOptions;
use futures::stream::{self, Stream, StreamExt};
use hitl_ros::config::NodeSpec;
use hitl_ros::isolation::Isolation;
use hitl_ros::node::create_node;
use hitl_ros::params::{ParamDecl, StringFormat};
use hitl_ros::qos;
use ros2_client::dds::rustdds::dds::ReadError;
use ros2_client::dds::rustdds::no_key::DeserializedCacheChange;

fn spec() -> NodeSpec {
    NodeSpec::new(
        "recorder",
        "Records one robot's episodes as rosbag2 (MCAP) bags, one per episode.",
    )
    .usage("recorder [--ros-args -r __ns:=/robot_0 -p out_dir:=DIR ...]")
    .params([
        ParamDecl::string("out_dir", "bags_out")
            .describe("root of the bags: <out_dir>/<task>/<robot>/<episode id>/"),
        ParamDecl::string("robot_name", "")
            .format(StringFormat::NameOrEmpty)
            .describe("robot name in the bag path (default: the namespace without its leading slash)"),
        ParamDecl::bool("record_images", true)
            .describe("record camera/front/image_raw and camera/wrist/image_raw"),
        ParamDecl::bool("record_points", true)
            .describe("record camera/front/points (about 4.9 MB per 640x480 cloud)"),
        ParamDecl::bool("record_estimated_objects", true)
            .describe("record objects/estimated (perception's output)"),
        ParamDecl::integer("queue_depth", 100)
            .range_i64(1, 10_000)
            .read_only()
            .describe("history depth of the stream and command subscriptions (samples held while the writer is busy)"),
        ParamDecl::string("camera_reliability", "best_effort")
            .one_of(&["best_effort", "reliable"])
            .read_only()
            .describe("how images and clouds are read: best_effort drops frames the recorder cannot take in time; reliable makes the robot's camera writer wait for the recorder (the robot's other topics are always read reliably)"),
        ParamDecl::integer("camera_queue_depth", 4)
            .range_i64(1, 100)
            .read_only()
            .describe("history depth of the image and cloud subscriptions (a 640x480 cloud is 4.9 MB)"),
        ParamDecl::double("flush_interval_s", 1.0)
            .units("s")
            .range_f64(0.05, 10.0)
            .read_only()
            .describe("longest time a message waits in memory before its chunk reaches the file (what a killed recorder can lose)"),
        ParamDecl::integer("chunk_size_kib", 768)
            .units("KiB")
            .range_i64(16, 65_536)
            .read_only()
            .describe("MCAP chunk size at which a chunk is written out"),
        ParamDecl::bool("reindex_unfinished", true)
            .describe("at start-up, repair the bags of this robot under out_dir that a killed recorder left without metadata.yaml"),
    ])
}

fn ticks_to_ns(ticks: u64) -> u64 {
    // RTPS time: 32-bit seconds and a 32-bit binary fraction.
    let secs = ticks >> 32;
    let frac = ticks & 0xFFFF_FFFF;
    secs * 1_000_000_000 + ((frac * 1_000_000_000) >> 32)
}

/// A received sample with its receive (log) and source (publish) times.
struct Timed {
    log_time_ns: u64,
    /// The writer's source timestamp; rustdds gives none for some samples (those it received
    /// in fragments).
    source_time_ns: Option<u64>,
    data: Vec<u8>,
}

impl Timed {
    fn new(change: DeserializedCacheChange<RawSample>) -> Self {
        let log_time_ns = now_ns();
        let source_time_ns = change.source_timestamp().map(|t| ticks_to_ns(t.to_ticks()));
        let RawSample(data) = change.into_value();
        Self {
            log_time_ns,
            source_time_ns,
            data,
        }
    }

    /// The publish time written to the bag (the receive time when the source gave none).
    fn publish_time_ns(&self) -> u64 {
        self.source_time_ns.unwrap_or(self.log_time_ns)
    }
}

fn record(recorder: &mut EpisodeRecorder, index: usize, s: Timed) -> Result<()> {
    for e in recorder.handle(index, s.log_time_ns, s.publish_time_ns(), &s.data)? {
        log_event(&e);
    }
    Ok(())
}

/// Handles an episode event: what the other readers hold (and `extra`, a sample already taken)
/// was published before or after it; it is all taken now, so that what was published before END
/// goes into the bag END closes and what was published after START into the bag START opens,
/// whatever order the readers are polled in.
fn on_episode_event(
    recorder: &mut EpisodeRecorder,
    readers: &[dds::RawReader],
    index: usize,
    event: Timed,
    extra: Option<(usize, Timed)>,
) -> Result<()> {
    let mut before = Vec::new();
    let mut after = Vec::new();
    // Samples without a source time were already waiting when the event was handled: they
    // go into the episode (after a START, before an END).
    let is_start = recorder.recording().is_none();
    let event_ns = event.publish_time_ns();
    let mut split = |j: usize, c: Timed| {
        let before_event = match c.source_time_ns {
            Some(t) => t <= event_ns,
            None => !is_start,
        };
        if before_event {
            before.push((j, c));
        } else {
            after.push((j, c));
        }
    };
    if let Some((j, c)) = extra {
        split(j, c);
    }
    for (j, r) in readers.iter().enumerate() {
        if j == index {
            continue;
        }
        while let Ok(Some(c)) = r.try_take_one() {
            split(j, Timed::new(c));
        }
    }
    // Log times follow the same order: what was published before the event is logged no
    // later than it, what came after no earlier.
    let event_log_ns = event.log_time_ns;
    for (j, mut c) in before {
        c.log_time_ns = c.log_time_ns.min(event_log_ns);
        record(recorder, j, c)?;
    }
    record(recorder, index, event)?;
    for (j, mut c) in after {
        c.log_time_ns = c.log_time_ns.max(event_log_ns);
        record(recorder, j, c)?;
    }
    Ok(())
}

enum Wake {
    Sample(usize, Result<DeserializedCacheChange<RawSample>, ReadError>),
    Tick,
}

fn log_event(e: &RecorderEvent) {
    match e {
        RecorderEvent::Opened { dir, episode_id } => {
            log::info!("episode {episode_id}: recording to {}", dir.display());
        }
        RecorderEvent::Closed { dir, metadata } => log::info!(
            "bag closed: {} ({} messages, {:.1} s, outcome {})",
            dir.display(),
            metadata.message_count,
            metadata.duration.nanoseconds as f64 * 1e-9,
            metadata
                .custom_data
                .get("outcome")
                .map_or("-", String::as_str)
        ),
        RecorderEvent::Discarded { dir, episode_id } => log::warn!(
            "episode {episode_id} ended before any data arrived (an old event?); removed {}",
            dir.display()
        ),
        RecorderEvent::Ignored { reason } => log::warn!("episode event ignored: {reason}"),
    }
}

fn run() -> Result<ExitCode> {
    let Some(config) = hitl_ros::node::start(&spec())? else {
        return Ok(ExitCode::SUCCESS);
    };
    let p = config.params().clone();
    let out_dir = PathBuf::from(p.str("out_dir")?);
    check_out_dir(&out_dir).with_context(|| {
        format!(
            "parameter `out_dir`: cannot write bags under {}",
            out_dir.display()
        )
    })?;
    let robot = match p.str("robot_name")? {
        "" => config.namespace().trim_start_matches('/').to_owned(),
        name => name.to_owned(),
    };
    anyhow::ensure!(
        !robot.is_empty(),
        "no robot name: run in the robot's namespace (-r __ns:=/robot_0) or set robot_name"
    );
    let selection = TopicSelection {
        images: p.bool("record_images")?,
        points: p.bool("record_points")?,
        estimated_objects: p.bool("record_estimated_objects")?,
    };
    let options = EncoderOptions {
        chunk_size_bytes: u64::try_from(p.i64("chunk_size_kib")?)? * 1024,
        flush_interval_ns: (p.f64("flush_interval_s")? * 1e9) as u64,
        ..EncoderOptions::default()
    };
    let depth = p.i64("queue_depth")?;

    if p.bool("reindex_unfinished")? {
        for dir in unfinished_bags(&out_dir, &robot) {
            match bags::reindex(&dir) {
                Ok(r) => log::warn!(
                    "repaired the unfinished bag {} ({} messages)",
                    dir.display(),
                    r.metadata.message_count
                ),
                Err(e) => log::error!("cannot repair the unfinished bag {}: {e}", dir.display()),
            }
        }
    }

    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("installing the SIGINT/SIGTERM handler")?;

    let node = create_node(&config, Isolation::FromEnv)?;
    let subscriber = dds::create_subscriber(&node)?;
    let stream_qos = qos::profile("reliable", "volatile", depth)?;
    let camera_qos = qos::profile(
        p.str("camera_reliability")?,
        "volatile",
        p.i64("camera_queue_depth")?,
    )?;
    let mut readers = Vec::new();
    let mut resolved = Vec::new();
    for t in recorded_topics(selection) {
        let profile = match t.qos {
            QosClass::Sensor | QosClass::Command => stream_qos.clone(),
            QosClass::Camera => camera_qos.clone(),
            QosClass::Latched => qos::latched(),
            QosClass::Event => qos::event(),
        };
        let (full, reader) =
            dds::create_raw_reader(&node, &subscriber, t.name, t.type_name, &profile)?;
        resolved.push(ResolvedTopic {
            name: full,
            type_name: t.type_name.to_owned(),
            qos: t.qos.offered(),
            is_episode: t.name == EPISODE_TOPIC,
        });
        readers.push(reader);
    }
    let episode_index = resolved
        .iter()
        .position(|t| t.is_episode)
        .context("the episode topic is always recorded")?;
    let mut recorder = EpisodeRecorder::new(&out_dir, &robot, resolved, options);
    log::info!(
        "{} up: robot {robot}, {} topics, bags under {}",
        config.fully_qualified_name(),
        readers.len(),
        out_dir.display()
    );

    let mut wakes: Vec<Pin<Box<dyn Stream<Item = Wake> + '_>>> = readers
        .iter()
        .enumerate()
        .map(|(i, r)| {
            Box::pin(r.as_async_stream().map(move |s| Wake::Sample(i, s)))
                as Pin<Box<dyn Stream<Item = Wake> + '_>>
        })
        .collect();
    wakes.push(Box::pin(
        smol::Timer::interval(Duration::from_millis(100)).map(|_| Wake::Tick),
    ));
    let mut wakes = stream::select_all(wakes);
    let result: Result<()> = smol::block_on(async {
        while let Some(wake) = wakes.next().await {
            match wake {
                Wake::Sample(i, Ok(change)) => {
                    let sample = Timed::new(change);
                    if i == episode_index {
                        on_episode_event(&mut recorder, &readers, i, sample, None)?;
                        continue;
                    }
                    // Episode events waiting in their reader come first, so a START already
                    // received opens the bag this sample belongs to.
                    let mut pending = Some((i, sample));
                    while let Ok(Some(c)) = readers[episode_index].try_take_one() {
                        let event = Timed::new(c);
                        on_episode_event(
                            &mut recorder,
                            &readers,
                            episode_index,
                            event,
                            pending.take(),
                        )?;
                    }
                    if let Some((i, sample)) = pending {
                        record(&mut recorder, i, sample)?;
                    }
                }
                Wake::Sample(i, Err(e)) => {
                    log::warn!("{}: read error: {e}", recorder.topics()[i].name);
                }
                Wake::Tick => {
                    recorder.tick(now_ns())?;
                    if stop.load(Ordering::SeqCst) {
                        break;
                    }
                }
            }
        }
        Ok(())
    });
    // Whatever stopped the loop, close the open bag so it is complete.
    let closed = recorder.shutdown();
    result?;
    if let Some(e) = closed? {
        log_event(&e);
    }
    log::info!(
        "{} stopping ({} messages arrived outside episodes)",
        config.fully_qualified_name(),
        recorder.messages_outside_episodes()
    );
    Ok(ExitCode::SUCCESS)
}

/// The node's entry point (called by `main.rs`).
pub fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("recorder: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hitl_ros::config::{self, Startup};

    #[test]
    fn help_lists_every_parameter() {
        let Startup::Help(text) =
            config::init_from(&spec(), ["--help"], None, |_| unreachable!()).unwrap()
        else {
            panic!("--help gives help")
        };
        for name in [
            "out_dir",
            "robot_name",
            "record_points",
            "queue_depth",
            "camera_reliability",
            "camera_queue_depth",
            "flush_interval_s",
            "reindex_unfinished",
        ] {
            assert!(text.contains(name), "{name} missing from:\n{text}");
        }
    }

    #[test]
    fn rtps_time_converts_to_ns() {
        assert_eq!(ticks_to_ns(3 << 32), 3_000_000_000);
        assert_eq!(ticks_to_ns((3 << 32) | 0x8000_0000), 3_500_000_000);
    }
}
