//! Reading rosbag2 MCAP bag directories (ours, `ros2 bag record`'s and `rosbags`').

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};

use crate::encoder::{QOS_KEY, TYPE_HASH_KEY};
use crate::metadata::BagMetadata;
use crate::qos::{self, Qos};
use crate::writer::METADATA_FILE;

/// Errors of reading a bag.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The path is not a directory.
    #[error("{0}: not a bag directory")]
    NotADirectory(PathBuf),
    /// `metadata.yaml` is missing (a bag whose writer was killed: run `hitl_bags reindex`).
    #[error("{0}: no metadata.yaml (an unfinished bag? `hitl_bags reindex` rebuilds it)")]
    MissingMetadata(PathBuf),
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// `metadata.yaml` does not parse.
    #[error("{path}: invalid metadata: {source}")]
    Metadata {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: serde_yaml::Error,
    },
    /// A storage plugin other than MCAP.
    #[error("{path}: storage {storage} is not supported (only mcap)")]
    UnsupportedStorage {
        /// The bag.
        path: PathBuf,
        /// The storage identifier.
        storage: String,
    },
    /// An MCAP file is corrupt or truncated.
    #[error("{path}: corrupt MCAP: {source}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: mcap::McapError,
    },
    /// A chunk's records do not match the CRC stored in its header: the file was damaged
    /// after it was written. None of the chunk's messages is yielded.
    #[error(
        "{path}: chunk at byte offset {}: CRC mismatch (stored {saved:08x}, computed {calculated:08x}); the file is damaged (`hitl_bags reindex` keeps what precedes the chunk)",
        offset.map_or_else(|| "?".to_owned(), |o| o.to_string())
    )]
    BadChunkCrc {
        /// The file.
        path: PathBuf,
        /// Byte offset of the chunk record in the file (`None` if it could not be located).
        offset: Option<u64>,
        /// The CRC in the chunk header.
        saved: u32,
        /// The CRC of the chunk's records as read.
        calculated: u32,
    },
    /// A channel's QoS metadata does not parse.
    #[error("{path}: topic {topic}: invalid offered_qos_profiles: {source}")]
    Qos {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// The cause.
        source: serde_yaml::Error,
    },
}

/// One message read from a bag.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BagMessage<'a> {
    /// Topic name.
    pub topic: String,
    /// Type name (the channel's schema name).
    pub type_name: String,
    /// Receive time, ns since the epoch.
    pub log_time_ns: u64,
    /// Publish time, ns since the epoch.
    pub publish_time_ns: u64,
    /// The CDR bytes.
    pub data: Cow<'a, [u8]>,
}

/// A topic as its MCAP channel describes it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    /// Topic name.
    pub topic: String,
    /// Type name.
    pub type_name: String,
    /// Schema encoding (`ros2msg`, `ros2idl`).
    pub schema_encoding: String,
    /// Schema data (the concatenated definition).
    pub definition: String,
    /// Message encoding (`cdr`).
    pub message_encoding: String,
    /// Offered QoS from the channel metadata.
    pub offered_qos_profiles: Vec<Qos>,
    /// `topic_type_hash` from the channel metadata ("" when absent).
    pub type_hash: String,
}

impl ChannelInfo {
    /// Describes an MCAP channel.
    pub fn from_channel(path: &Path, ch: &mcap::Channel<'_>) -> Result<Self, ReadError> {
        let offered_qos_profiles = qos::from_yaml(
            ch.metadata.get(QOS_KEY).map_or("", String::as_str),
        )
        .map_err(|source| ReadError::Qos {
            path: path.to_owned(),
            topic: ch.topic.clone(),
            source,
        })?;
        Ok(Self {
            topic: ch.topic.clone(),
            type_name: ch
                .schema
                .as_ref()
                .map_or_else(String::new, |s| s.name.clone()),
            schema_encoding: ch
                .schema
                .as_ref()
                .map_or_else(String::new, |s| s.encoding.clone()),
            definition: ch.schema.as_ref().map_or_else(String::new, |s| {
                String::from_utf8_lossy(&s.data).into_owned()
            }),
            message_encoding: ch.message_encoding.clone(),
            offered_qos_profiles,
            type_hash: ch.metadata.get(TYPE_HASH_KEY).cloned().unwrap_or_default(),
        })
    }
}

/// An opened bag: its metadata and the paths of its storage files, which are read as
/// streams (never whole into memory).
#[derive(Debug)]
pub struct BagReader {
    dir: PathBuf,
    metadata: BagMetadata,
    files: Vec<PathBuf>,
}

/// Reads and parses `dir/metadata.yaml`.
pub fn read_metadata(dir: &Path) -> Result<BagMetadata, ReadError> {
    if !dir.is_dir() {
        return Err(ReadError::NotADirectory(dir.to_owned()));
    }
    let path = dir.join(METADATA_FILE);
    if !path.is_file() {
        return Err(ReadError::MissingMetadata(dir.to_owned()));
    }
    let text = fs::read_to_string(&path).map_err(|source| ReadError::Io {
        path: path.clone(),
        source,
    })?;
    BagMetadata::from_yaml(&text).map_err(|source| ReadError::Metadata { path, source })
}

/// One record of interest met while streaming an MCAP file.
enum Item {
    Channel(ChannelInfo),
    Message(BagMessage<'static>),
}

/// Streams the records of one MCAP file (chunks decompressed), keeping the schemas and
/// channels seen so far.
struct RecordStream {
    path: PathBuf,
    file: fs::File,
    reader: mcap::sans_io::linear_reader::LinearReader,
    schemas: HashMap<u16, (String, String, String)>,
    channels: HashMap<u16, (String, String)>,
    done: bool,
}

impl RecordStream {
    fn open(path: &Path) -> Result<Self, ReadError> {
        let file = fs::File::open(path).map_err(|source| ReadError::Io {
            path: path.to_owned(),
            source,
        })?;
        let len = file
            .metadata()
            .map_err(|source| ReadError::Io {
                path: path.to_owned(),
                source,
            })?
            .len();
        // No record is longer than the file: this turns a corrupt length into an error (the
        // reader would otherwise overflow on it).
        // Chunk CRCs are checked before any record of the chunk is yielded, so a damaged chunk
        // gives an error and none of its (possibly damaged) messages.
        let options = mcap::sans_io::linear_reader::LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(usize::try_from(len).unwrap_or(usize::MAX));
        Ok(Self {
            path: path.to_owned(),
            file,
            reader: mcap::sans_io::linear_reader::LinearReader::new_with_options(options),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            done: false,
        })
    }

    fn mcap_err(&self, source: mcap::McapError) -> ReadError {
        match source {
            mcap::McapError::BadChunkCrc { saved, calculated } => ReadError::BadChunkCrc {
                path: self.path.clone(),
                offset: fs::File::open(&self.path)
                    .ok()
                    .and_then(|f| first_bad_chunk(std::io::BufReader::new(f)).ok().flatten())
                    .map(|b| b.offset),
                saved,
                calculated,
            },
            source => ReadError::Mcap {
                path: self.path.clone(),
                source,
            },
        }
    }

    fn next_item(&mut self) -> Result<Option<Item>, ReadError> {
        use mcap::records::Record;
        use mcap::sans_io::linear_reader::LinearReadEvent;
        while !self.done {
            let Some(event) = self.reader.next_event() else {
                self.done = true;
                break;
            };
            let record = match event {
                Err(e) => {
                    self.done = true;
                    return Err(self.mcap_err(e));
                }
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    let read = self.file.read(self.reader.insert(need));
                    match read {
                        Ok(n) => self.reader.notify_read(n),
                        Err(source) => {
                            self.done = true;
                            return Err(ReadError::Io {
                                path: self.path.clone(),
                                source,
                            });
                        }
                    }
                    continue;
                }
                Ok(LinearReadEvent::Record { opcode, data }) => {
                    match mcap::parse_record(opcode, data) {
                        Ok(r) => r.into_owned(),
                        Err(e) => {
                            self.done = true;
                            return Err(self.mcap_err(e));
                        }
                    }
                }
            };
            match record {
                Record::Schema { header, data } => {
                    let text = String::from_utf8_lossy(&data).into_owned();
                    self.schemas
                        .insert(header.id, (header.name, header.encoding, text));
                }
                Record::Channel(ch) => {
                    let (type_name, encoding, text) =
                        self.schemas.get(&ch.schema_id).cloned().unwrap_or_default();
                    self.channels
                        .insert(ch.id, (ch.topic.clone(), type_name.clone()));
                    let offered_qos_profiles =
                        qos::from_yaml(ch.metadata.get(QOS_KEY).map_or("", String::as_str))
                            .map_err(|source| ReadError::Qos {
                                path: self.path.clone(),
                                topic: ch.topic.clone(),
                                source,
                            })?;
                    return Ok(Some(Item::Channel(ChannelInfo {
                        topic: ch.topic,
                        type_name,
                        schema_encoding: encoding,
                        definition: text,
                        message_encoding: ch.message_encoding,
                        offered_qos_profiles,
                        type_hash: ch.metadata.get(TYPE_HASH_KEY).cloned().unwrap_or_default(),
                    })));
                }
                Record::Message { header, data } => {
                    let Some((topic, type_name)) = self.channels.get(&header.channel_id).cloned()
                    else {
                        self.done = true;
                        return Err(self.mcap_err(mcap::McapError::UnknownChannel(
                            header.sequence,
                            header.channel_id,
                        )));
                    };
                    return Ok(Some(Item::Message(BagMessage {
                        topic,
                        type_name,
                        log_time_ns: header.log_time,
                        publish_time_ns: header.publish_time,
                        data: Cow::Owned(data.into_owned()),
                    })));
                }
                _ => {}
            }
        }
        Ok(None)
    }
}

impl BagReader {
    /// Opens a bag directory: parses `metadata.yaml` and checks that every file it lists exists.
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, ReadError> {
        let dir = dir.as_ref().to_owned();
        let metadata = read_metadata(&dir)?;
        if metadata.storage_identifier != "mcap" {
            return Err(ReadError::UnsupportedStorage {
                path: dir,
                storage: metadata.storage_identifier,
            });
        }
        let mut files = Vec::new();
        for rel in &metadata.relative_file_paths {
            // rosbag2 resolves the listed paths by file name inside the bag directory.
            let name = Path::new(rel)
                .file_name()
                .map_or_else(|| rel.into(), PathBuf::from);
            let path = dir.join(name);
            if let Err(source) = fs::metadata(&path) {
                return Err(ReadError::Io { path, source });
            }
            files.push(path);
        }
        Ok(Self {
            dir,
            metadata,
            files,
        })
    }

    /// The bag directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The parsed `metadata.yaml`.
    pub fn metadata(&self) -> &BagMetadata {
        &self.metadata
    }

    /// The storage files.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    /// The channels of every storage file (one per topic and type), by reading the files.
    pub fn channels(&self) -> Result<Vec<ChannelInfo>, ReadError> {
        let mut out: BTreeMap<(String, String), ChannelInfo> = BTreeMap::new();
        for path in &self.files {
            let mut stream = RecordStream::open(path)?;
            while let Some(item) = stream.next_item()? {
                if let Item::Channel(info) = item {
                    out.entry((info.topic.clone(), info.type_name.clone()))
                        .or_insert(info);
                }
            }
        }
        Ok(out.into_values().collect())
    }

    /// Every message, file by file in file order (log-time order within our files), streamed.
    /// After an error the iterator ends.
    pub fn messages(&self) -> impl Iterator<Item = Result<BagMessage<'static>, ReadError>> + '_ {
        let mut files = self.files.iter();
        let mut current: Option<RecordStream> = None;
        let mut failed = false;
        std::iter::from_fn(move || loop {
            if failed {
                return None;
            }
            if current.is_none() {
                match RecordStream::open(files.next()?) {
                    Ok(s) => current = Some(s),
                    Err(e) => {
                        failed = true;
                        return Some(Err(e));
                    }
                }
            }
            let stream = current.as_mut()?;
            match stream.next_item() {
                Ok(Some(Item::Message(m))) => return Some(Ok(m)),
                Ok(Some(Item::Channel(_))) => {}
                Ok(None) => current = None,
                Err(e) => {
                    failed = true;
                    return Some(Err(e));
                }
            }
        })
    }

    /// Messages per topic, counted by reading every message.
    pub fn count_messages(&self) -> Result<BTreeMap<String, u64>, ReadError> {
        let mut counts = BTreeMap::new();
        for m in self.messages() {
            *counts.entry(m?.topic).or_insert(0) += 1;
        }
        Ok(counts)
    }
}

/// A chunk whose records do not match the CRC in its header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BadChunk {
    /// Byte offset of the chunk record (its opcode) in the file.
    pub offset: u64,
    /// The CRC stored in the chunk header.
    pub saved: u32,
    /// The CRC of the records as read.
    pub calculated: u32,
}

/// MCAP opcode of a chunk record.
const OP_CHUNK: u8 = 0x06;

/// Walks the top-level records of an MCAP stream (magic, then `opcode u8, length u64, body`)
/// and returns the first chunk whose stored CRC (when not 0, which means "not computed") does
/// not match its records. Stops without an error at the end of the stream or at the first
/// truncated record (what follows cannot be located); only I/O errors are errors. Reads one
/// chunk at a time, never the whole file.
pub fn first_bad_chunk(mut input: impl Read) -> std::io::Result<Option<BadChunk>> {
    let mut magic = [0u8; 8];
    if read_full(&mut input, &mut magic)? < magic.len() || magic != *mcap::MAGIC {
        return Ok(None);
    }
    let mut offset = magic.len() as u64;
    let mut head = [0u8; 9];
    loop {
        if read_full(&mut input, &mut head)? < head.len() {
            return Ok(None);
        }
        let len = u64::from_le_bytes(head[1..].try_into().expect("8 bytes"));
        if head[0] == OP_CHUNK {
            let mut record = head.to_vec();
            let got = (&mut input).take(len).read_to_end(&mut record)?;
            if (got as u64) < len {
                return Ok(None);
            }
            if let Some((saved, calculated)) = chunk_crc_mismatch(&record) {
                return Ok(Some(BadChunk {
                    offset,
                    saved,
                    calculated,
                }));
            }
        } else {
            let skipped = std::io::copy(&mut (&mut input).take(len), &mut std::io::sink())?;
            if skipped < len {
                return Ok(None);
            }
        }
        offset = offset.saturating_add(9).saturating_add(len);
    }
}

/// Reads until `buf` is full or the input ends; returns the bytes read.
fn read_full(input: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match input.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// `(stored, computed)` when the chunk record (opcode, length, body) fails its CRC: the
/// record is fed alone to mcap's reader with chunk CRCs pre-validated, which also handles
/// compressed chunks (with the `zstd`/`lz4` features).
fn chunk_crc_mismatch(record: &[u8]) -> Option<(u32, u32)> {
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let mut input = mcap::MAGIC.to_vec();
    input.extend_from_slice(record);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(input.len()),
    );
    let mut pos = 0;
    while let Some(event) = reader.next_event() {
        match event {
            Err(mcap::McapError::BadChunkCrc { saved, calculated }) => {
                return Some((saved, calculated))
            }
            Err(_) => return None,
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let n = need.min(input.len() - pos);
                if n == 0 {
                    return None;
                }
                reader.insert(n).copy_from_slice(&input[pos..pos + n]);
                reader.notify_read(n);
                pos += n;
            }
            Ok(LinearReadEvent::Record { .. }) => {}
        }
    }
    None
}

/// A disagreement between `metadata.yaml` and the MCAP channels.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Inconsistency {
    /// A topic of `metadata.yaml` has no channel with its name and type.
    MissingChannel {
        /// The topic.
        topic: String,
        /// Its type in `metadata.yaml`.
        type_name: String,
    },
    /// The QoS of `metadata.yaml` and of the channel differ: `rosbags` then reads no message
    /// of the topic, without an error.
    QosMismatch {
        /// The topic.
        topic: String,
    },
    /// The message count of `metadata.yaml` differs from the messages in the files.
    CountMismatch {
        /// The topic.
        topic: String,
        /// Count in `metadata.yaml`.
        metadata: u64,
        /// Messages found.
        found: u64,
    },
}

impl std::fmt::Display for Inconsistency {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::MissingChannel { topic, type_name } => {
                write!(f, "{topic}: no MCAP channel of type {type_name}")
            }
            Self::QosMismatch { topic } => write!(
                f,
                "{topic}: offered_qos_profiles of metadata.yaml and of the MCAP channel differ"
            ),
            Self::CountMismatch {
                topic,
                metadata,
                found,
            } => write!(
                f,
                "{topic}: metadata.yaml counts {metadata} messages, the files hold {found}"
            ),
        }
    }
}

impl BagReader {
    /// Checks `metadata.yaml` against the files: every topic has a channel of the same type
    /// and QoS, and the counts agree (reads every message).
    pub fn check(&self) -> Result<Vec<Inconsistency>, ReadError> {
        let channels = self.channels()?;
        let counts = self.count_messages()?;
        let mut out = Vec::new();
        for t in &self.metadata.topics_with_message_count {
            let m = &t.topic_metadata;
            match channels
                .iter()
                .find(|c| c.topic == m.name && c.type_name == m.type_name)
            {
                None => out.push(Inconsistency::MissingChannel {
                    topic: m.name.clone(),
                    type_name: m.type_name.clone(),
                }),
                Some(c) if c.offered_qos_profiles != m.offered_qos_profiles => {
                    out.push(Inconsistency::QosMismatch {
                        topic: m.name.clone(),
                    });
                }
                Some(_) => {}
            }
            let found = counts.get(&m.name).copied().unwrap_or(0);
            if found != t.message_count {
                out.push(Inconsistency::CountMismatch {
                    topic: m.name.clone(),
                    metadata: t.message_count,
                    found,
                });
            }
        }
        Ok(out)
    }
}
