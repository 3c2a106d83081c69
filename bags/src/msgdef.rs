//! Message definitions for MCAP `ros2msg` schemas and their RIHS01 type hashes.
//!
//! rosbag2 stores, per topic type, the `.msg` text of the type followed by the text of every
//! type it depends on, each introduced by a line of 80 `=` and `MSG: pkg/Type`. The writer takes
//! these texts as input ([`MessageDefinition`]); [`builtin`] provides them for the project's
//! types and the standard ones it records, generated once by `bags/scripts/gen_msgdefs.py`.

use std::collections::BTreeMap;

include!("msgdef_table.rs");

const HASHES: &str = include_str!("../msgdefs/hashes.txt");

/// The separator rosbag2 puts before each dependency in a concatenated definition.
pub const DEPENDENCY_SEPARATOR: &str =
    "================================================================================\nMSG: ";

/// What a bag needs to know about one message type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MessageDefinition {
    /// Full type name, `pkg/msg/Type`.
    pub type_name: String,
    /// The definition with its dependencies concatenated (schema data, encoding `ros2msg`).
    pub text: String,
    /// The RIHS01 type description hash (`RIHS01_<64 hex>`), or "" when unknown.
    pub type_hash: String,
}

impl MessageDefinition {
    /// The names (`pkg/Type`) of the dependencies listed in the concatenated text.
    pub fn dependencies(&self) -> Vec<&str> {
        self.text
            .split(DEPENDENCY_SEPARATOR)
            .skip(1)
            .filter_map(|part| part.lines().next())
            .collect()
    }
}

/// The definitions embedded in this crate, keyed by type name (`pkg/msg/Type`).
///
/// Covers the project's `hitl_tamp_msgs` messages and the standard types the system records
/// (sensor_msgs/JointState, Image, PointCloud2, geometry_msgs/PoseStamped, TwistStamped,
/// std_msgs/Float64MultiArray, String, rosgraph_msgs/Clock, tf2_msgs/TFMessage,
/// action_msgs/GoalStatusArray).
pub fn builtin() -> BTreeMap<String, MessageDefinition> {
    let hashes: BTreeMap<&str, &str> = HASHES
        .lines()
        .filter_map(|line| line.split_once(' '))
        .collect();
    DEFINITIONS
        .iter()
        .map(|(name, text)| {
            let def = MessageDefinition {
                type_name: (*name).to_owned(),
                text: (*text).to_owned(),
                type_hash: hashes.get(name).copied().unwrap_or_default().to_owned(),
            };
            ((*name).to_owned(), def)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_has_hashes_and_dependencies() {
        let defs = builtin();
        let pose = &defs["geometry_msgs/msg/PoseStamped"];
        assert!(pose.type_hash.starts_with("RIHS01_"));
        assert_eq!(pose.type_hash.len(), 7 + 64);
        assert!(pose.text.starts_with("std_msgs/Header header\n"));
        assert!(pose.dependencies().contains(&"std_msgs/Header"));
        assert!(pose.dependencies().contains(&"geometry_msgs/Quaternion"));
        for name in ["hitl_tamp_msgs/msg/Segment", "sensor_msgs/msg/PointCloud2"] {
            assert!(!defs[name].type_hash.is_empty(), "{name}");
        }
    }
}
