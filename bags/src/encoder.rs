//! The sans-I/O rosbag2 MCAP encoder: message bytes in, file bytes and metadata out.
//!
//! [`McapEncoder`] never touches a file. The caller hands it CDR messages exactly as they came
//! off the wire and drains the finished bytes with [`McapEncoder::take_output`]; bytes only
//! become available in whole MCAP records (complete chunks followed by their message indexes),
//! so a file that holds every drained byte is a readable, if unfinished, MCAP at all times.
//! Chunks are closed when they reach [`EncoderOptions::chunk_size_bytes`] or when their first
//! message is [`EncoderOptions::flush_interval_ns`] old (see [`McapEncoder::poll`]), which bounds
//! what a killed writer loses. [`crate::writer::BagWriter`] is the file driver.

use std::collections::{BTreeMap, HashMap};
use std::io::{self, Write};
use std::sync::{Arc, Mutex, PoisonError};

use mcap::write::NoSeek;

use crate::metadata::{BagMetadata, TimePoint, TopicMetadata, TopicWithCount};
use crate::msgdef::MessageDefinition;
use crate::qos::{self, Qos};

/// MCAP profile of rosbag2 files.
pub const PROFILE: &str = "ros2";
/// Schema encoding of `.msg` definitions.
pub const SCHEMA_ENCODING: &str = "ros2msg";
/// Channel message encoding.
pub const MESSAGE_ENCODING: &str = "cdr";
/// Channel metadata key of the offered QoS profiles (YAML text).
pub const QOS_KEY: &str = "offered_qos_profiles";
/// Channel metadata key of the RIHS01 type hash.
pub const TYPE_HASH_KEY: &str = "topic_type_hash";
/// Name of the MCAP metadata record rosbag2 writes.
pub const METADATA_RECORD: &str = "rosbag2";
/// Key of the bag metadata YAML in the [`METADATA_RECORD`].
pub const SERIALIZED_METADATA_KEY: &str = "serialized_metadata";
/// Name of the MCAP metadata record holding `custom_data` as soon as it is set (this crate's
/// own; other readers ignore it).
pub const CUSTOM_DATA_RECORD: &str = "hitl_custom_data";

/// Errors of the encoder.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    /// The MCAP library refused a record.
    #[error("mcap: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A topic was added twice with different types.
    #[error("topic {topic} already has type {existing}, not {requested}")]
    TopicTypeConflict {
        /// The topic.
        topic: String,
        /// Its type in this bag.
        existing: String,
        /// The type asked for.
        requested: String,
    },
    /// A definition was given for another type than the topic's.
    #[error("definition of {definition} given for topic {topic} of type {type_name}")]
    DefinitionMismatch {
        /// The topic.
        topic: String,
        /// The topic's type.
        type_name: String,
        /// The definition's type.
        definition: String,
    },
    /// A [`TopicId`] that this encoder did not hand out.
    #[error("unknown topic id {0}")]
    UnknownTopic(usize),
    /// The encoder was used after [`McapEncoder::finish`].
    #[error("the encoder is finished")]
    Finished,
}

/// Tuning of the encoder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EncoderOptions {
    /// Close a chunk once its records reach this size.
    pub chunk_size_bytes: u64,
    /// Close a chunk once its first message is this old (log-time clock).
    pub flush_interval_ns: u64,
    /// The library string in the MCAP header.
    pub library: String,
}

impl Default for EncoderOptions {
    fn default() -> Self {
        Self {
            chunk_size_bytes: 768 * 1024,
            flush_interval_ns: 1_000_000_000,
            library: format!("hitl bags {}", env!("CARGO_PKG_VERSION")),
        }
    }
}

/// A topic to record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topic {
    /// Fully qualified topic name.
    pub name: String,
    /// Type name, `pkg/msg/Type`.
    pub type_name: String,
    /// QoS profiles its publishers offer.
    pub offered_qos_profiles: Vec<Qos>,
}

impl Topic {
    /// A topic with the default (reliable, depth 10) QoS.
    pub fn new(name: impl Into<String>, type_name: impl Into<String>) -> Self {
        Self {
            name: name.into(),
            type_name: type_name.into(),
            offered_qos_profiles: vec![Qos::default()],
        }
    }
}

/// Handle of a topic added to an encoder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct TopicId(usize);

/// A write-only byte sink whose contents the encoder drains. It is shared with the MCAP writer,
/// which owns its end.
#[derive(Debug, Clone, Default)]
struct Spool(Arc<Mutex<Vec<u8>>>);

impl Spool {
    fn take(&self) -> Vec<u8> {
        std::mem::take(&mut *self.0.lock().unwrap_or_else(PoisonError::into_inner))
    }
}

impl Write for Spool {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.0
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

#[derive(Debug)]
struct TopicState {
    meta: TopicMetadata,
    channel_id: u16,
    count: u64,
}

/// Counters of what an encoder has written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct EncoderStats {
    /// Messages written.
    pub messages: u64,
    /// Message payload bytes written.
    pub payload_bytes: u64,
    /// Chunks closed.
    pub chunks: u64,
    /// Bytes handed out by [`McapEncoder::take_output`] and [`McapEncoder::finish`].
    pub output_bytes: u64,
}

/// Encodes one rosbag2 MCAP storage file in memory.
pub struct McapEncoder {
    writer: Option<mcap::Writer<NoSeek<Spool>>>,
    spool: Spool,
    options: EncoderOptions,
    topics: Vec<TopicState>,
    by_name: HashMap<String, TopicId>,
    first_log_ns: Option<u64>,
    last_log_ns: u64,
    chunk_first_log_ns: Option<u64>,
    chunk_bytes: u64,
    stats: EncoderStats,
}

impl std::fmt::Debug for McapEncoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapEncoder")
            .field("topics", &self.topics)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

/// Bytes a message record takes besides its payload (opcode, length, header).
const MESSAGE_RECORD_OVERHEAD: u64 = 1 + 8 + 2 + 4 + 8 + 8;

impl McapEncoder {
    /// Starts a file: the MCAP magic and header are available from [`Self::take_output`] at once.
    pub fn new(options: EncoderOptions) -> Result<Self, EncodeError> {
        let spool = Spool::default();
        let writer = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(options.library.clone())
            .compression(None)
            .use_chunks(true)
            // Chunks are closed by this encoder (size and age), never by the library.
            .chunk_size(None)
            .disable_seeking(true)
            .create(NoSeek::new(spool.clone()))?;
        Ok(Self {
            writer: Some(writer),
            spool,
            options,
            topics: Vec::new(),
            by_name: HashMap::new(),
            first_log_ns: None,
            last_log_ns: 0,
            chunk_first_log_ns: None,
            chunk_bytes: 0,
            stats: EncoderStats::default(),
        })
    }

    fn writer(&mut self) -> Result<&mut mcap::Writer<NoSeek<Spool>>, EncodeError> {
        self.writer.as_mut().ok_or(EncodeError::Finished)
    }

    /// Adds a topic (schema and channel records); adding the same topic again returns its id.
    pub fn add_topic(
        &mut self,
        topic: &Topic,
        definition: &MessageDefinition,
    ) -> Result<TopicId, EncodeError> {
        if let Some(&id) = self.by_name.get(&topic.name) {
            let existing = &self.topics[id.0].meta.type_name;
            if *existing != topic.type_name {
                return Err(EncodeError::TopicTypeConflict {
                    topic: topic.name.clone(),
                    existing: existing.clone(),
                    requested: topic.type_name.clone(),
                });
            }
            return Ok(id);
        }
        if definition.type_name != topic.type_name {
            return Err(EncodeError::DefinitionMismatch {
                topic: topic.name.clone(),
                type_name: topic.type_name.clone(),
                definition: definition.type_name.clone(),
            });
        }
        let mut metadata = BTreeMap::new();
        metadata.insert(
            QOS_KEY.to_owned(),
            qos::to_yaml_list(&topic.offered_qos_profiles, 0),
        );
        metadata.insert(TYPE_HASH_KEY.to_owned(), definition.type_hash.clone());
        let writer = self.writer()?;
        let schema_id = writer.add_schema(
            &topic.type_name,
            SCHEMA_ENCODING,
            definition.text.as_bytes(),
        )?;
        let channel_id = writer.add_channel(schema_id, &topic.name, MESSAGE_ENCODING, &metadata)?;
        let id = TopicId(self.topics.len());
        self.topics.push(TopicState {
            meta: TopicMetadata {
                name: topic.name.clone(),
                type_name: topic.type_name.clone(),
                serialization_format: MESSAGE_ENCODING.into(),
                offered_qos_profiles: topic.offered_qos_profiles.clone(),
                type_description_hash: definition.type_hash.clone(),
            },
            channel_id,
            count: 0,
        });
        self.by_name.insert(topic.name.clone(), id);
        Ok(id)
    }

    /// The id of an added topic.
    pub fn topic_id(&self, name: &str) -> Option<TopicId> {
        self.by_name.get(name).copied()
    }

    /// Writes one message: `cdr` is the serialized message as received (encapsulation header
    /// included), `log_time_ns` the receive time, `publish_time_ns` the send time (both since
    /// the Unix epoch). Closes the open chunk first when it is full or older than the interval.
    pub fn write(
        &mut self,
        topic: TopicId,
        log_time_ns: u64,
        publish_time_ns: u64,
        cdr: &[u8],
    ) -> Result<(), EncodeError> {
        let state = self
            .topics
            .get(topic.0)
            .ok_or(EncodeError::UnknownTopic(topic.0))?;
        let channel_id = state.channel_id;
        let sequence = u32::try_from(state.count + 1).unwrap_or(u32::MAX);
        self.poll(log_time_ns)?;
        if self.chunk_bytes > 0
            && self.chunk_bytes + cdr.len() as u64 > self.options.chunk_size_bytes
        {
            self.flush()?;
        }
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        self.writer()?.write_to_known_channel(&header, cdr)?;
        self.topics[topic.0].count += 1;
        self.chunk_first_log_ns.get_or_insert(log_time_ns);
        self.chunk_bytes += cdr.len() as u64 + MESSAGE_RECORD_OVERHEAD;
        self.first_log_ns = Some(
            self.first_log_ns
                .map_or(log_time_ns, |t| t.min(log_time_ns)),
        );
        self.last_log_ns = self.last_log_ns.max(log_time_ns);
        self.stats.messages += 1;
        self.stats.payload_bytes += cdr.len() as u64;
        Ok(())
    }

    /// Closes the open chunk if its first message is at least the flush interval older than
    /// `now_ns` (same clock as the log times). Call it from a timer so a quiet bag still gets
    /// its last messages out. Returns whether a chunk was closed.
    pub fn poll(&mut self, now_ns: u64) -> Result<bool, EncodeError> {
        match self.chunk_first_log_ns {
            Some(first) if now_ns.saturating_sub(first) >= self.options.flush_interval_ns => {
                self.flush()?;
                Ok(true)
            }
            _ => Ok(false),
        }
    }

    /// Closes the open chunk (if any), making all messages so far available as output.
    pub fn flush(&mut self) -> Result<(), EncodeError> {
        if self.chunk_first_log_ns.is_some() || self.chunk_bytes > 0 {
            self.writer()?.flush()?;
            self.stats.chunks += 1;
        }
        self.chunk_first_log_ns = None;
        self.chunk_bytes = 0;
        Ok(())
    }

    /// Drains the bytes finished so far (append them to the file in order).
    pub fn take_output(&mut self) -> Vec<u8> {
        let out = self.spool.take();
        self.stats.output_bytes += out.len() as u64;
        out
    }

    /// Counters so far.
    pub fn stats(&self) -> EncoderStats {
        self.stats
    }

    /// The bag metadata of what was written so far, for a storage file named `file_name`.
    pub fn metadata(&self, file_name: &str, custom_data: &BTreeMap<String, String>) -> BagMetadata {
        let mut m = BagMetadata::new(file_name);
        let start = self.first_log_ns.unwrap_or(0);
        let duration = self.last_log_ns.saturating_sub(start);
        m.starting_time = TimePoint {
            nanoseconds_since_epoch: start,
        };
        m.duration.nanoseconds = duration;
        m.message_count = self.stats.messages;
        m.files[0].starting_time = m.starting_time;
        m.files[0].duration = m.duration;
        m.files[0].message_count = self.stats.messages;
        m.topics_with_message_count = self
            .topics
            .iter()
            .map(|t| TopicWithCount {
                topic_metadata: t.meta.clone(),
                message_count: t.count,
            })
            .collect();
        m.custom_data = custom_data.clone();
        m
    }

    /// Records `custom_data` at once in an MCAP metadata record named
    /// [`CUSTOM_DATA_RECORD`] (closing the open chunk first), so a bag whose writer is killed
    /// keeps it: [`crate::reindex::reindex`] restores the last one into `metadata.yaml`.
    pub fn write_custom_data(
        &mut self,
        custom_data: &BTreeMap<String, String>,
    ) -> Result<(), EncodeError> {
        self.flush()?;
        let record = mcap::records::Metadata {
            name: CUSTOM_DATA_RECORD.into(),
            metadata: custom_data.clone(),
        };
        self.writer()?.write_metadata(&record)?;
        Ok(())
    }

    /// Ends the file: closes the last chunk, writes the `rosbag2` metadata record (key
    /// `serialized_metadata`: the bag metadata as YAML, without the `rosbag2_bagfile_information`
    /// wrapper, as rosbag2 writes it) and the summary. Returns the remaining
    /// bytes and the metadata to write as `metadata.yaml`.
    pub fn finish(
        &mut self,
        file_name: &str,
        custom_data: &BTreeMap<String, String>,
    ) -> Result<(Vec<u8>, BagMetadata), EncodeError> {
        self.flush()?;
        let metadata = self.metadata(file_name, custom_data);
        let mut record = BTreeMap::new();
        record.insert(SERIALIZED_METADATA_KEY.to_owned(), metadata.to_yaml_inner());
        let mut writer = self.writer.take().ok_or(EncodeError::Finished)?;
        writer.write_metadata(&mcap::records::Metadata {
            name: METADATA_RECORD.into(),
            metadata: record,
        })?;
        writer.finish()?;
        drop(writer);
        Ok((self.take_output(), metadata))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgdef;

    fn encoder_with_topic(options: EncoderOptions) -> (McapEncoder, TopicId) {
        let defs = msgdef::builtin();
        let mut enc = McapEncoder::new(options).unwrap();
        let id = enc
            .add_topic(
                &Topic::new("/s", "std_msgs/msg/String"),
                &defs["std_msgs/msg/String"],
            )
            .unwrap();
        (enc, id)
    }

    #[test]
    fn output_only_in_whole_chunks_and_readable_when_finished() {
        let (mut enc, id) = encoder_with_topic(EncoderOptions::default());
        let mut file = enc.take_output();
        assert!(file.starts_with(mcap::MAGIC));
        let head = file.len();
        enc.write(id, 1_000, 900, &[0, 1, 0, 0, 2, 0, 0, 0, b'a', 0])
            .unwrap();
        assert!(
            enc.take_output().is_empty(),
            "a chunk must not leak before it is closed"
        );
        // A message 1 s later closes the first chunk before it is written.
        enc.write(id, 1_000_001_000, 1, &[0, 1, 0, 0, 1, 0, 0, 0, 0, 0])
            .unwrap();
        let chunk = enc.take_output();
        assert!(!chunk.is_empty());
        file.extend(chunk);
        assert!(file.len() > head);
        let (rest, meta) = enc.finish("b_0.mcap", &BTreeMap::new()).unwrap();
        file.extend(rest);
        assert_eq!(meta.message_count, 2);
        assert_eq!(meta.duration.nanoseconds, 1_000_000_000);
        let msgs: Vec<_> = mcap::MessageStream::new(&file)
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(msgs.len(), 2);
        assert_eq!(msgs[0].publish_time, 900);
        assert_eq!(&msgs[0].data[..], &[0, 1, 0, 0, 2, 0, 0, 0, b'a', 0]);
        let ch = &msgs[0].channel;
        assert_eq!(ch.message_encoding, "cdr");
        assert!(ch.metadata[TYPE_HASH_KEY].starts_with("RIHS01_"));
        assert_eq!(
            qos::from_yaml(&ch.metadata[QOS_KEY]).unwrap(),
            vec![Qos::default()]
        );
        let schema = ch.schema.as_ref().unwrap();
        assert_eq!(
            (schema.name.as_str(), schema.encoding.as_str()),
            ("std_msgs/msg/String", "ros2msg")
        );
        let summary = mcap::Summary::read(&file).unwrap().unwrap();
        assert_eq!(summary.stats.unwrap().message_count, 2);
        assert_eq!(summary.chunk_indexes.len(), 2);
    }

    #[test]
    fn size_limit_closes_chunks_and_poll_flushes_quiet_bags() {
        let options = EncoderOptions {
            chunk_size_bytes: 100,
            ..EncoderOptions::default()
        };
        let (mut enc, id) = encoder_with_topic(options);
        enc.take_output();
        for i in 0..10 {
            enc.write(id, i, i, &[0u8; 60]).unwrap();
        }
        assert!(enc.stats().chunks >= 9);
        enc.flush().unwrap();
        enc.take_output();
        enc.write(id, 20, 20, &[0u8; 4]).unwrap();
        assert!(!enc.poll(20 + 999_999_999).unwrap());
        assert!(enc.poll(20 + 1_000_000_000).unwrap());
        assert!(!enc.take_output().is_empty());
    }

    #[test]
    fn topic_errors() {
        let defs = msgdef::builtin();
        let (mut enc, id) = encoder_with_topic(EncoderOptions::default());
        assert_eq!(
            enc.add_topic(
                &Topic::new("/s", "std_msgs/msg/String"),
                &defs["std_msgs/msg/String"]
            )
            .unwrap(),
            id
        );
        let err = enc.add_topic(
            &Topic::new("/s", "sensor_msgs/msg/Image"),
            &defs["sensor_msgs/msg/Image"],
        );
        assert!(matches!(err, Err(EncodeError::TopicTypeConflict { .. })));
        let err = enc.add_topic(
            &Topic::new("/i", "sensor_msgs/msg/Image"),
            &defs["std_msgs/msg/String"],
        );
        assert!(matches!(err, Err(EncodeError::DefinitionMismatch { .. })));
        assert!(matches!(
            enc.write(TopicId(7), 0, 0, &[]),
            Err(EncodeError::UnknownTopic(7))
        ));
        enc.finish("x_0.mcap", &BTreeMap::new()).unwrap();
        assert!(matches!(
            enc.write(id, 0, 0, &[]),
            Err(EncodeError::Finished)
        ));
    }
}
