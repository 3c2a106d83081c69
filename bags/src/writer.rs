//! The file driver of [`McapEncoder`]: a bag directory with `<name>_0.mcap` and, when closed,
//! `metadata.yaml`.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use crate::encoder::{EncodeError, EncoderOptions, EncoderStats, McapEncoder, Topic, TopicId};
use crate::metadata::BagMetadata;
use crate::msgdef::MessageDefinition;

/// File name of the bag metadata.
pub const METADATA_FILE: &str = "metadata.yaml";

/// Errors of writing a bag.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// Encoding failed.
    #[error(transparent)]
    Encode(#[from] EncodeError),
    /// A file operation failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The bag directory exists and is not empty.
    #[error("{0}: bag directory exists and is not empty")]
    DirectoryNotEmpty(PathBuf),
    /// No definition for the topic's type.
    #[error("no message definition for type {0}")]
    MissingDefinition(String),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> WriteError + '_ {
    move |source| WriteError::Io {
        path: path.to_owned(),
        source,
    }
}

/// The current time in ns since the Unix epoch (0 before 1970).
pub fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Writes one rosbag2 bag directory.
///
/// Complete chunks go to the file as soon as they close (at least every
/// [`EncoderOptions::flush_interval_ns`] while messages arrive, and on [`Self::tick`]), so a
/// killed writer leaves a bag that `hitl_bags reindex` repairs, missing at most the last
/// interval. `metadata.yaml` is written by [`Self::close`].
#[derive(Debug)]
pub struct BagWriter {
    dir: PathBuf,
    file_name: String,
    file: File,
    encoder: McapEncoder,
    definitions: BTreeMap<String, MessageDefinition>,
    custom_data: BTreeMap<String, String>,
}

impl BagWriter {
    /// Creates the directory `dir` (which must not exist or be empty) and its storage file
    /// `<dir name>_0.mcap`. `definitions` maps type names to their definitions.
    pub fn create(
        dir: impl AsRef<Path>,
        definitions: BTreeMap<String, MessageDefinition>,
        options: EncoderOptions,
    ) -> Result<Self, WriteError> {
        let dir = dir.as_ref().to_owned();
        if dir.exists() {
            let mut entries = fs::read_dir(&dir).map_err(io_err(&dir))?;
            if entries.next().is_some() {
                return Err(WriteError::DirectoryNotEmpty(dir));
            }
        }
        fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        let stem = dir
            .file_name()
            .map_or_else(|| "bag".into(), |n| n.to_string_lossy().into_owned());
        let file_name = format!("{stem}_0.mcap");
        let path = dir.join(&file_name);
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(io_err(&path))?;
        let mut writer = Self {
            dir,
            file_name,
            file,
            encoder: McapEncoder::new(options)?,
            definitions,
            custom_data: BTreeMap::new(),
        };
        writer.drain()?;
        Ok(writer)
    }

    /// The bag directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Path of the storage file.
    pub fn mcap_path(&self) -> PathBuf {
        self.dir.join(&self.file_name)
    }

    fn drain(&mut self) -> Result<(), WriteError> {
        let out = self.encoder.take_output();
        if !out.is_empty() {
            let path = self.dir.join(&self.file_name);
            self.file.write_all(&out).map_err(io_err(&path))?;
        }
        Ok(())
    }

    /// Adds a topic, looking its type's definition up in the writer's definitions.
    pub fn add_topic(&mut self, topic: &Topic) -> Result<TopicId, WriteError> {
        let def = self
            .definitions
            .get(&topic.type_name)
            .ok_or_else(|| WriteError::MissingDefinition(topic.type_name.clone()))?;
        let id = self.encoder.add_topic(topic, def)?;
        Ok(id)
    }

    /// Sets one `custom_data` entry of `metadata.yaml`.
    ///
    /// The whole map is also written to the file at once (see
    /// [`McapEncoder::write_custom_data`]), so it survives a killed writer.
    pub fn set_custom_data(
        &mut self,
        key: impl Into<String>,
        value: impl Into<String>,
    ) -> Result<(), WriteError> {
        self.custom_data.insert(key.into(), value.into());
        self.encoder.write_custom_data(&self.custom_data)?;
        self.drain()
    }

    /// Writes one CDR message (see [`McapEncoder::write`]).
    pub fn write(
        &mut self,
        topic: TopicId,
        log_time_ns: u64,
        publish_time_ns: u64,
        cdr: &[u8],
    ) -> Result<(), WriteError> {
        self.encoder
            .write(topic, log_time_ns, publish_time_ns, cdr)?;
        self.drain()
    }

    /// Closes the open chunk if it is older than the flush interval at `now_ns`; call it
    /// periodically (e.g. every 100 ms) so a quiet bag's last messages reach the file.
    pub fn tick(&mut self, now_ns: u64) -> Result<(), WriteError> {
        self.encoder.poll(now_ns)?;
        self.drain()
    }

    /// Closes the open chunk now and writes it to the file.
    pub fn flush(&mut self) -> Result<(), WriteError> {
        self.encoder.flush()?;
        self.drain()
    }

    /// Counters so far.
    pub fn stats(&self) -> EncoderStats {
        self.encoder.stats()
    }

    /// Finishes the MCAP file (summary, footer) and writes `metadata.yaml`.
    pub fn close(mut self) -> Result<BagMetadata, WriteError> {
        let (rest, metadata) = self.encoder.finish(&self.file_name, &self.custom_data)?;
        let path = self.mcap_path();
        self.file.write_all(&rest).map_err(io_err(&path))?;
        self.file.sync_all().map_err(io_err(&path))?;
        write_metadata(&self.dir, &metadata)?;
        Ok(metadata)
    }
}

/// Writes `metadata.yaml` into `dir` atomically (temporary file, then rename).
pub fn write_metadata(dir: &Path, metadata: &BagMetadata) -> Result<(), WriteError> {
    let tmp = dir.join(".metadata.yaml.tmp");
    fs::write(&tmp, metadata.to_yaml()).map_err(io_err(&tmp))?;
    let path = dir.join(METADATA_FILE);
    fs::rename(&tmp, &path).map_err(io_err(&path))
}
