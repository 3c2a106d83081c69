//! `metadata.yaml` of a rosbag2 bag directory (bag format version 9, as ROS 2 Jazzy writes it).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::qos::{self, Qos};

/// The bag format version this crate writes.
pub const BAG_VERSION: u32 = 9;

/// The ROS distribution written in `ros_distro`.
pub const ROS_DISTRO: &str = "jazzy";

/// A duration in nanoseconds, `{nanoseconds: N}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Nanoseconds {
    /// Nanoseconds.
    pub nanoseconds: u64,
}

/// A time point, `{nanoseconds_since_epoch: N}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TimePoint {
    /// Nanoseconds since the Unix epoch.
    pub nanoseconds_since_epoch: u64,
}

/// One topic's description in `metadata.yaml`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TopicMetadata {
    /// Topic name, e.g. `/robot_0/joint_states`.
    pub name: String,
    /// Type name, e.g. `sensor_msgs/msg/JointState`.
    #[serde(rename = "type")]
    pub type_name: String,
    /// Always `cdr` for bags written here.
    pub serialization_format: String,
    /// QoS profiles the publishers offered. Older bags store these as a YAML string.
    #[serde(default, deserialize_with = "de_qos")]
    pub offered_qos_profiles: Vec<Qos>,
    /// RIHS01 type description hash (may be empty).
    #[serde(default, deserialize_with = "de_opt_string")]
    pub type_description_hash: String,
}

/// A topic with its message count.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TopicWithCount {
    /// The topic.
    pub topic_metadata: TopicMetadata,
    /// Messages on the topic.
    pub message_count: u64,
}

/// One storage file of the bag.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileInfo {
    /// Path relative to the bag directory.
    pub path: String,
    /// Log time of the file's first message.
    pub starting_time: TimePoint,
    /// Last minus first log time.
    pub duration: Nanoseconds,
    /// Messages in the file.
    pub message_count: u64,
}

/// The contents of `metadata.yaml` (the `rosbag2_bagfile_information` mapping).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BagMetadata {
    /// Bag format version (9 here).
    pub version: u32,
    /// Storage plugin, `mcap`.
    pub storage_identifier: String,
    /// Last minus first message log time over the whole bag.
    pub duration: Nanoseconds,
    /// Log time of the first message.
    pub starting_time: TimePoint,
    /// Messages in the bag.
    pub message_count: u64,
    /// Topics with their counts.
    #[serde(default)]
    pub topics_with_message_count: Vec<TopicWithCount>,
    /// File compression format ("" for none).
    #[serde(default, deserialize_with = "de_opt_string")]
    pub compression_format: String,
    /// File compression mode ("" for none).
    #[serde(default, deserialize_with = "de_opt_string")]
    pub compression_mode: String,
    /// Storage files relative to the bag directory.
    #[serde(default)]
    pub relative_file_paths: Vec<String>,
    /// Per-file details.
    #[serde(default)]
    pub files: Vec<FileInfo>,
    /// Free key/value annotations (`ros2 bag record --custom-data`).
    #[serde(default, deserialize_with = "de_opt_map")]
    pub custom_data: BTreeMap<String, String>,
    /// ROS distribution that wrote the bag.
    #[serde(default, deserialize_with = "de_opt_string")]
    pub ros_distro: String,
}

#[derive(Deserialize)]
struct Document {
    rosbag2_bagfile_information: BagMetadata,
}

fn de_opt_string<'de, D: serde::Deserializer<'de>>(d: D) -> Result<String, D::Error> {
    Ok(Option::<String>::deserialize(d)?.unwrap_or_default())
}

fn de_opt_map<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<BTreeMap<String, String>, D::Error> {
    Ok(Option::<BTreeMap<String, String>>::deserialize(d)?.unwrap_or_default())
}

fn de_qos<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<Qos>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Form {
        List(Vec<Qos>),
        Text(String),
    }
    match Option::<Form>::deserialize(d)? {
        None => Ok(Vec::new()),
        Some(Form::List(list)) => Ok(list),
        Some(Form::Text(text)) => qos::from_yaml(&text).map_err(serde::de::Error::custom),
    }
}

/// Quotes a YAML scalar when a plain scalar would not read back as the same string.
fn scalar(s: &str) -> String {
    let plain = !s.is_empty()
        && !s.starts_with(|c: char| " -?:,[]{}#&*!|>'\"%@`~".contains(c))
        && !s.ends_with(' ')
        && !s.contains(": ")
        && !s.contains(" #")
        && !s.contains(['\n', '\t', '\r'])
        && serde_yaml::from_str::<serde_yaml::Value>(s).ok()
            == Some(serde_yaml::Value::String(s.into()));
    if plain {
        s.to_owned()
    } else {
        serde_json::to_string(s).unwrap_or_else(|_| "\"\"".to_owned())
    }
}

impl BagMetadata {
    /// An empty bag's metadata with one storage file.
    pub fn new(file_name: &str) -> Self {
        Self {
            version: BAG_VERSION,
            storage_identifier: "mcap".into(),
            duration: Nanoseconds::default(),
            starting_time: TimePoint::default(),
            message_count: 0,
            topics_with_message_count: Vec::new(),
            compression_format: String::new(),
            compression_mode: String::new(),
            relative_file_paths: vec![file_name.to_owned()],
            files: vec![FileInfo {
                path: file_name.to_owned(),
                starting_time: TimePoint::default(),
                duration: Nanoseconds::default(),
                message_count: 0,
            }],
            custom_data: BTreeMap::new(),
            ros_distro: ROS_DISTRO.into(),
        }
    }

    /// Parses a `metadata.yaml` document.
    pub fn from_yaml(text: &str) -> Result<Self, serde_yaml::Error> {
        Ok(serde_yaml::from_str::<Document>(text)?.rosbag2_bagfile_information)
    }

    /// The mapping inside `rosbag2_bagfile_information`, as stored in the MCAP `rosbag2`
    /// metadata record.
    pub fn to_yaml_inner(&self) -> String {
        self.to_yaml()
            .lines()
            .skip(1)
            .map(|l| format!("{}\n", l.strip_prefix("  ").unwrap_or(l)))
            .collect()
    }

    /// Parses the mapping of [`Self::to_yaml_inner`] (the MCAP `rosbag2` record).
    pub fn from_yaml_inner(text: &str) -> Result<Self, serde_yaml::Error> {
        serde_yaml::from_str(text)
    }

    /// Writes the document in the key order and layout of rosbag2 (Jazzy, version 9).
    pub fn to_yaml(&self) -> String {
        let mut y = String::from("rosbag2_bagfile_information:\n");
        y += &format!("  version: {}\n", self.version);
        y += &format!(
            "  storage_identifier: {}\n",
            scalar(&self.storage_identifier)
        );
        y += &format!(
            "  duration:\n    nanoseconds: {}\n",
            self.duration.nanoseconds
        );
        y += &format!(
            "  starting_time:\n    nanoseconds_since_epoch: {}\n",
            self.starting_time.nanoseconds_since_epoch
        );
        y += &format!("  message_count: {}\n", self.message_count);
        if self.topics_with_message_count.is_empty() {
            y += "  topics_with_message_count: []\n";
        } else {
            y += "  topics_with_message_count:\n";
        }
        for t in &self.topics_with_message_count {
            let m = &t.topic_metadata;
            y += "    - topic_metadata:\n";
            y += &format!("        name: {}\n", scalar(&m.name));
            y += &format!("        type: {}\n", scalar(&m.type_name));
            y += &format!(
                "        serialization_format: {}\n",
                scalar(&m.serialization_format)
            );
            if m.offered_qos_profiles.is_empty() {
                y += "        offered_qos_profiles: []\n";
            } else {
                y += "        offered_qos_profiles:\n";
                y += &qos::to_yaml_list(&m.offered_qos_profiles, 10);
            }
            y += &format!(
                "        type_description_hash: {}\n",
                scalar_or_empty(&m.type_description_hash)
            );
            y += &format!("      message_count: {}\n", t.message_count);
        }
        y += &format!(
            "  compression_format: {}\n",
            scalar_or_empty(&self.compression_format)
        );
        y += &format!(
            "  compression_mode: {}\n",
            scalar_or_empty(&self.compression_mode)
        );
        y += "  relative_file_paths:\n";
        for p in &self.relative_file_paths {
            y += &format!("    - {}\n", scalar(p));
        }
        y += "  files:\n";
        for f in &self.files {
            y += &format!("    - path: {}\n", scalar(&f.path));
            y += &format!(
                "      starting_time:\n        nanoseconds_since_epoch: {}\n",
                f.starting_time.nanoseconds_since_epoch
            );
            y += &format!(
                "      duration:\n        nanoseconds: {}\n",
                f.duration.nanoseconds
            );
            y += &format!("      message_count: {}\n", f.message_count);
        }
        if self.custom_data.is_empty() {
            y += "  custom_data: ~\n";
        } else {
            y += "  custom_data:\n";
            for (k, v) in &self.custom_data {
                y += &format!("    {}: {}\n", scalar(k), scalar_or_empty(v));
            }
        }
        y += &format!("  ros_distro: {}\n", scalar_or_empty(&self.ros_distro));
        y
    }
}

fn scalar_or_empty(s: &str) -> String {
    if s.is_empty() {
        "\"\"".to_owned()
    } else {
        scalar(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaml_round_trip_with_awkward_strings() {
        let mut m = BagMetadata::new("ep_0.mcap");
        m.message_count = 3;
        m.topics_with_message_count.push(TopicWithCount {
            topic_metadata: TopicMetadata {
                name: "/robot_0/joint_states".into(),
                type_name: "sensor_msgs/msg/JointState".into(),
                serialization_format: "cdr".into(),
                offered_qos_profiles: vec![Qos::default()],
                type_description_hash: "RIHS01_00".into(),
            },
            message_count: 3,
        });
        for (k, v) in [
            ("task", "square"),
            ("note", "a: b # c"),
            ("seed", "42"),
            ("yes", "true"),
            ("empty", ""),
        ] {
            m.custom_data.insert(k.into(), v.into());
        }
        let text = m.to_yaml();
        assert_eq!(BagMetadata::from_yaml(&text).unwrap(), m, "{text}");
        let inner = m.to_yaml_inner();
        assert!(inner.starts_with("version: 9\n"));
        assert_eq!(BagMetadata::from_yaml_inner(&inner).unwrap(), m, "{inner}");
    }

    #[test]
    fn reads_rosbags_style_document() {
        let text = "rosbag2_bagfile_information:\n  compression_format: ''\n  compression_mode: ''\n  custom_data:\n    task: square\n  duration:\n    nanoseconds: 5\n  files: []\n  message_count: 0\n  relative_file_paths: []\n  ros_distro: rosbags\n  starting_time:\n    nanoseconds_since_epoch: 1\n  storage_identifier: mcap\n  topics_with_message_count:\n  - message_count: 0\n    topic_metadata:\n      name: /a\n      offered_qos_profiles: ''\n      serialization_format: cdr\n      type: std_msgs/msg/String\n      type_description_hash: ''\n  version: 9\n";
        let m = BagMetadata::from_yaml(text).unwrap();
        assert_eq!(m.custom_data["task"], "square");
        assert!(m.topics_with_message_count[0]
            .topic_metadata
            .offered_qos_profiles
            .is_empty());
    }
}
