//! Rebuilding `metadata.yaml` and the MCAP summary of a bag whose writer died
//! (what `ros2 bag reindex` does for rosbag2).
//!
//! Each storage file is scanned from the start; every message up to the first damaged or
//! missing record is kept. A file without a valid summary and footer is rewritten (to a
//! temporary file, then renamed over the original) with the recovered schemas, channels and
//! messages and a fresh summary; a complete file is left untouched. `metadata.yaml` is then
//! written from what the files hold. Its `custom_data` is that of an existing `metadata.yaml`,
//! else the last one the files recorded (see [`McapEncoder::write_custom_data`]).
//!
//! Chunk CRCs are checked: a chunk whose records fail their CRC ends the scan, so the file
//! keeps exactly the messages that precede that chunk (a complete file with a damaged chunk is
//! rewritten too). A bag that lost messages this way (or whose file was unfinished) says so in
//! its `custom_data`: [`REPAIRED_KEY`] and [`REPAIR_NOTE_KEY`]; and when its messages no longer
//! hold the episode's END event, the outcome an older `metadata.yaml` (or a record) claimed is
//! removed ([`END_KEYS`]) and named in [`OUTCOME_DROPPED_KEY`]: a repaired half bag never claims
//! a SUCCESS it cannot show.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use mcap::read::Options;

use crate::encoder::{
    EncodeError, EncoderOptions, McapEncoder, Topic, TopicId, CUSTOM_DATA_RECORD, METADATA_RECORD,
    SERIALIZED_METADATA_KEY,
};
use crate::metadata::{BagMetadata, FileInfo, Nanoseconds, TimePoint, TopicWithCount};
use crate::msgdef::MessageDefinition;
use crate::reader::{self, ChannelInfo, ReadError};
use crate::writer::{self, WriteError};
use hitl_tamp_msgs::msg::EpisodeEvent;

/// `custom_data` key set by a reindex that rewrote a file (unfinished or damaged): `reindex`.
pub const REPAIRED_KEY: &str = "repaired";
/// `custom_data` key: what the repair found, per rewritten file (messages kept, why the scan
/// stopped).
pub const REPAIR_NOTE_KEY: &str = "repair_note";
/// `custom_data` key: the outcome removed because the bag no longer holds its END event.
pub const OUTCOME_DROPPED_KEY: &str = "outcome_dropped";
/// The `custom_data` keys the recorder writes from an episode's END (removed with it).
pub const END_KEYS: [&str; 4] = ["outcome", "outcome_code", "outcome_message", "end_stamp_ns"];

/// Errors of reindexing.
#[derive(Debug, thiserror::Error)]
pub enum ReindexError {
    /// The path is not a directory.
    #[error("{0}: not a directory")]
    NotADirectory(PathBuf),
    /// No `.mcap` file in the directory.
    #[error("{0}: no .mcap file to reindex")]
    NoStorageFile(PathBuf),
    /// A file operation failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file does not start with the MCAP magic and header (it is left untouched).
    #[error("{path}: not an MCAP file: {reason}")]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Reading channel details failed.
    #[error(transparent)]
    Read(#[from] ReadError),
    /// Re-encoding failed.
    #[error(transparent)]
    Encode(#[from] EncodeError),
    /// Writing metadata failed.
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// What reindexing did to one storage file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileReport {
    /// The file.
    pub path: PathBuf,
    /// Whether the file already had a valid summary (then it was left as it was).
    pub was_complete: bool,
    /// Messages found.
    pub messages: u64,
    /// Why the scan stopped early, for a damaged file.
    pub stopped_at: Option<String>,
}

/// What reindexing did to a bag.
#[derive(Debug, Clone, PartialEq)]
pub struct ReindexReport {
    /// Per storage file.
    pub files: Vec<FileReport>,
    /// The metadata written.
    pub metadata: BagMetadata,
}

struct Scan {
    channels: Vec<ChannelInfo>,
    messages: Vec<(usize, u64, u64, Vec<u8>)>,
    stopped_at: Option<String>,
}

fn scan(path: &Path, bytes: &[u8]) -> Result<Scan, ReindexError> {
    let not_mcap = |reason: String| ReindexError::NotMcap {
        path: path.to_owned(),
        reason,
    };
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(not_mcap("no MCAP magic at the start".into()));
    }
    // The header record must be intact, or this is not a file we can trust to rewrite.
    match mcap::read::LinearReader::new_with_options(bytes, Options::IgnoreEndMagic.into())
        .map(|mut r| r.next())
    {
        Ok(Some(Ok(mcap::records::Record::Header(_)))) => {}
        Ok(Some(Err(e))) | Err(e) => return Err(not_mcap(e.to_string())),
        _ => return Err(not_mcap("no header record".into())),
    }
    let stream = mcap::MessageStream::new_with_options(bytes, Options::IgnoreEndMagic.into())
        .map_err(|e| not_mcap(e.to_string()))?;
    let mut channel_index: BTreeMap<u16, usize> = BTreeMap::new();
    let mut out = Scan {
        channels: Vec::new(),
        messages: Vec::new(),
        stopped_at: None,
    };
    for msg in stream {
        let msg = match msg {
            Ok(m) => m,
            Err(e) => {
                out.stopped_at = Some(e.to_string());
                break;
            }
        };
        let idx = match channel_index.get(&msg.channel.id) {
            Some(&i) => i,
            None => {
                out.channels
                    .push(ChannelInfo::from_channel(path, &msg.channel)?);
                channel_index.insert(msg.channel.id, out.channels.len() - 1);
                out.channels.len() - 1
            }
        };
        out.messages
            .push((idx, msg.log_time, msg.publish_time, msg.data.into_owned()));
    }
    Ok(out)
}

/// The last `custom_data` a file records: from its `rosbag2` record (a finished file), else
/// from its last [`CUSTOM_DATA_RECORD`]. Scans top-level records up to the first damaged one.
fn recorded_custom_data(bytes: &[u8]) -> Option<BTreeMap<String, String>> {
    let reader =
        mcap::read::LinearReader::new_with_options(bytes, Options::IgnoreEndMagic.into()).ok()?;
    let (mut final_data, mut latest) = (None, None);
    for record in reader {
        let Ok(mcap::records::Record::Metadata(m)) = record else {
            if record.is_err() {
                break;
            }
            continue;
        };
        if m.name == CUSTOM_DATA_RECORD {
            latest = Some(m.metadata);
        } else if m.name == METADATA_RECORD {
            if let Some(bag) = m
                .metadata
                .get(SERIALIZED_METADATA_KEY)
                .and_then(|t| BagMetadata::from_yaml_inner(t).ok())
            {
                final_data = Some(bag.custom_data);
            }
        }
    }
    final_data.or(latest)
}

fn is_complete(bytes: &[u8]) -> bool {
    bytes.ends_with(mcap::MAGIC) && matches!(mcap::Summary::read(bytes), Ok(Some(_)))
}

/// Re-encodes recovered messages into a fresh MCAP file; returns its bytes and metadata.
fn rewrite(
    scan: &Scan,
    file_name: &str,
    custom_data: Option<BTreeMap<String, String>>,
) -> Result<(Vec<u8>, BagMetadata), ReindexError> {
    let mut enc = McapEncoder::new(EncoderOptions {
        flush_interval_ns: u64::MAX,
        ..EncoderOptions::default()
    })?;
    let mut out = enc.take_output();
    let mut ids: Vec<TopicId> = Vec::new();
    for ch in &scan.channels {
        let topic = Topic {
            name: ch.topic.clone(),
            type_name: ch.type_name.clone(),
            offered_qos_profiles: ch.offered_qos_profiles.clone(),
        };
        let def = MessageDefinition {
            type_name: ch.type_name.clone(),
            text: ch.definition.clone(),
            type_hash: ch.type_hash.clone(),
        };
        ids.push(enc.add_topic(&topic, &def)?);
    }
    for (idx, log, publish, data) in &scan.messages {
        enc.write(ids[*idx], *log, *publish, data)?;
        out.extend(enc.take_output());
    }
    let custom = custom_data.unwrap_or_default();
    let (rest, meta) = enc.finish(file_name, &custom)?;
    out.extend(rest);
    Ok((out, meta))
}

/// Metadata of one file's scan, without rewriting it.
fn describe(scan: &Scan, file_name: &str) -> BagMetadata {
    let mut m = BagMetadata::new(file_name);
    let mut counts = vec![0u64; scan.channels.len()];
    let (mut first, mut last) = (u64::MAX, 0u64);
    for (idx, log, _, _) in &scan.messages {
        counts[*idx] += 1;
        first = first.min(*log);
        last = last.max(*log);
    }
    if scan.messages.is_empty() {
        first = 0;
    }
    m.message_count = scan.messages.len() as u64;
    m.starting_time = TimePoint {
        nanoseconds_since_epoch: first,
    };
    m.duration = Nanoseconds {
        nanoseconds: last.saturating_sub(first),
    };
    m.files[0] = FileInfo {
        path: file_name.into(),
        starting_time: m.starting_time,
        duration: m.duration,
        message_count: m.message_count,
    };
    m.topics_with_message_count = scan
        .channels
        .iter()
        .zip(counts)
        .map(|(ch, message_count)| TopicWithCount {
            topic_metadata: crate::metadata::TopicMetadata {
                name: ch.topic.clone(),
                type_name: ch.type_name.clone(),
                serialization_format: ch.message_encoding.clone(),
                offered_qos_profiles: ch.offered_qos_profiles.clone(),
                type_description_hash: ch.type_hash.clone(),
            },
            message_count,
        })
        .collect();
    m
}

/// Merges per-file metadata into the bag's.
fn merge(parts: Vec<BagMetadata>) -> BagMetadata {
    let mut bag = BagMetadata::new("");
    bag.relative_file_paths.clear();
    bag.files.clear();
    let (mut first, mut last) = (u64::MAX, 0u64);
    for part in parts {
        if part.message_count > 0 {
            first = first.min(part.starting_time.nanoseconds_since_epoch);
            last = last.max(part.starting_time.nanoseconds_since_epoch + part.duration.nanoseconds);
        }
        bag.message_count += part.message_count;
        bag.relative_file_paths.extend(part.relative_file_paths);
        bag.files.extend(part.files);
        for t in part.topics_with_message_count {
            match bag.topics_with_message_count.iter_mut().find(|b| {
                b.topic_metadata.name == t.topic_metadata.name
                    && b.topic_metadata.type_name == t.topic_metadata.type_name
            }) {
                Some(b) => b.message_count += t.message_count,
                None => bag.topics_with_message_count.push(t),
            }
        }
    }
    if first == u64::MAX {
        first = 0;
    }
    bag.starting_time = TimePoint {
        nanoseconds_since_epoch: first,
    };
    bag.duration = Nanoseconds {
        nanoseconds: last.saturating_sub(first),
    };
    bag
}

/// The episode ids of the END events among the scanned messages.
fn episode_ends(scan: &Scan) -> Vec<String> {
    scan.messages
        .iter()
        .filter(|(idx, ..)| scan.channels[*idx].type_name == "hitl_tamp_msgs/msg/EpisodeEvent")
        .filter_map(|(_, _, _, data)| crate::cdr::decode::<EpisodeEvent>(data).ok())
        .filter(|e| e.event == EpisodeEvent::END)
        .map(|e| e.episode_id)
        .collect()
}

/// Records a repair in `custom_data` (when a file was rewritten: `notes` not empty) and drops
/// an END outcome that no END event among the messages backs (`ends`: their episode ids).
fn mark_repair(custom: &mut BTreeMap<String, String>, notes: &[String], ends: &[String]) {
    if !notes.is_empty() {
        custom.insert(REPAIRED_KEY.into(), "reindex".into());
        custom.insert(REPAIR_NOTE_KEY.into(), notes.join("; "));
    }
    // Only outcomes taken from an END carry `outcome_code`; the recorder's own closes
    // (SUPERSEDED, RECORDER_STOPPED) never had an END to show.
    if !custom.contains_key("outcome_code") {
        return;
    }
    let backed = match custom.get("episode_id") {
        Some(id) => ends.iter().any(|e| e == id),
        None => !ends.is_empty(),
    };
    if !backed {
        let outcome = custom.get("outcome").cloned().unwrap_or_default();
        for key in END_KEYS {
            custom.remove(key);
        }
        custom.insert(
            OUTCOME_DROPPED_KEY.into(),
            format!("{outcome}: the bag no longer holds the episode's END event"),
        );
    }
}

/// Reindexes the bag directory `dir` (see the module docs).
pub fn reindex(dir: impl AsRef<Path>) -> Result<ReindexReport, ReindexError> {
    let dir = dir.as_ref();
    if !dir.is_dir() {
        return Err(ReindexError::NotADirectory(dir.to_owned()));
    }
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| ReindexError::Io { path, source }
    };
    let mut paths: Vec<PathBuf> = fs::read_dir(dir)
        .map_err(io(dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    if paths.is_empty() {
        return Err(ReindexError::NoStorageFile(dir.to_owned()));
    }
    // rosbag2 numbers split files `<name>_<n>.mcap`; order them by that number.
    paths.sort_by_key(|p| {
        let stem = p
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let n = stem
            .rsplit_once('_')
            .and_then(|(_, n)| n.parse::<u64>().ok())
            .unwrap_or(0);
        (n, stem)
    });
    let mut reports = Vec::new();
    let mut recorded = BTreeMap::new();
    let mut parts = Vec::new();
    let mut notes = Vec::new();
    let mut has_end = Vec::new();
    for path in paths {
        let bytes = fs::read(&path).map_err(io(&path))?;
        let file_name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        // Everything from a chunk that fails its CRC on is dropped.
        let bad = reader::first_bad_chunk(std::io::Cursor::new(&bytes)).map_err(io(&path))?;
        let kept = match bad {
            Some(b) => &bytes[..usize::try_from(b.offset).unwrap_or(bytes.len())],
            None => &bytes[..],
        };
        let complete = bad.is_none() && is_complete(&bytes);
        if let Some(data) = recorded_custom_data(kept) {
            recorded.extend(data);
        }
        let mut found = scan(&path, kept)?;
        if let Some(b) = bad {
            found.stopped_at = Some(format!(
                "chunk at byte offset {} fails its CRC (stored {:08x}, computed {:08x}); it and \
                 everything after it dropped",
                b.offset, b.saved, b.calculated
            ));
        }
        has_end.extend(episode_ends(&found));
        if !complete {
            notes.push(format!(
                "{file_name}: {} messages kept{}",
                found.messages.len(),
                found
                    .stopped_at
                    .as_deref()
                    .map_or_else(String::new, |w| format!(", scan stopped: {w}"))
            ));
        }
        let meta = if complete {
            describe(&found, &file_name)
        } else {
            let (new_bytes, meta) = rewrite(&found, &file_name, recorded_custom_data(kept))?;
            let tmp = path.with_extension("mcap.reindex.tmp");
            fs::write(&tmp, new_bytes).map_err(io(&tmp))?;
            fs::rename(&tmp, &path).map_err(io(&path))?;
            meta
        };
        reports.push(FileReport {
            path: path.clone(),
            was_complete: complete,
            messages: found.messages.len() as u64,
            stopped_at: found.stopped_at,
        });
        parts.push(meta);
    }
    let mut metadata = merge(parts);
    metadata.custom_data = match reader::read_metadata(dir) {
        Ok(old) => old.custom_data,
        Err(_) => recorded,
    };
    mark_repair(&mut metadata.custom_data, &notes, &has_end);
    writer::write_metadata(dir, &metadata)?;
    Ok(ReindexReport {
        files: reports,
        metadata,
    })
}
