//! Demonstrations as rosbag2: writing, reading and repairing ROS 2 Jazzy MCAP bags.
//!
//! A bag is a directory with `metadata.yaml` (rosbag2 format version 9) and `<name>_0.mcap`
//! (profile `ros2`, `ros2msg` schemas, `cdr` channels with `offered_qos_profiles` and
//! `topic_type_hash` metadata, a `rosbag2` metadata record). The layers:
//! - [`encoder::McapEncoder`]: the sans-I/O core, CDR bytes in, file bytes and [`metadata`] out;
//! - [`writer::BagWriter`]: writes a bag directory, flushing whole chunks at least every second;
//! - [`reader::BagReader`]: reads our bags and those of `ros2 bag record` and `rosbags`;
//! - [`reindex::reindex`]: repairs a bag whose writer was killed;
//! - [`msgdef`]: message definitions and type hashes for schemas; [`qos`]: QoS profiles.
//!
//! The crate has no ROS or DDS dependency. The `hitl_bags` binary is the CLI over it.

pub mod cdr;
pub mod clearance;
pub mod constraints;
#[cfg(feature = "node")]
pub mod dds;
#[cfg(feature = "node")]
pub mod driver;
pub mod encoder;
pub mod export;
pub mod metadata;
pub mod msgdef;
pub mod npz;
pub mod qos;
pub mod reader;
pub mod recorder;
pub mod reindex;
pub mod synthetic;
pub mod writer;

pub use encoder::{EncoderOptions, McapEncoder, Topic, TopicId};
pub use metadata::BagMetadata;
pub use msgdef::MessageDefinition;
pub use qos::Qos;
pub use reader::{BagMessage, BagReader};
pub use reindex::reindex;
pub use writer::BagWriter;
