//! QoS profiles as rosbag2 writes them (`offered_qos_profiles`).
//!
//! The same list appears twice in a bag: in `metadata.yaml` (a YAML list, bag version 9) and in
//! each MCAP channel's metadata (a YAML string). Readers such as `rosbags` match channels to
//! the topics of `metadata.yaml` by comparing both, and silently yield no messages when they
//! differ, so both are produced from the same [`Qos`] values here.

use serde::{Deserialize, Serialize};

/// A duration as rosbag2 writes it in QoS profiles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct QosDuration {
    /// Seconds.
    pub sec: i64,
    /// Nanoseconds.
    pub nsec: i64,
}

impl QosDuration {
    /// `RMW_DURATION_INFINITE` as rosbag2 writes it: what a default rclcpp publisher offers
    /// for deadline, lifespan and liveliness lease.
    pub const INFINITE: Self = Self {
        sec: 9_223_372_036,
        nsec: 854_775_807,
    };
}

/// One offered QoS profile (the names follow rosbag2's YAML keys and values).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Qos {
    /// `keep_last`, `keep_all`, `system_default` or `unknown`.
    pub history: String,
    /// History depth.
    pub depth: u32,
    /// `reliable`, `best_effort`, `system_default` or `unknown`.
    pub reliability: String,
    /// `volatile`, `transient_local`, `system_default` or `unknown`.
    pub durability: String,
    /// Deadline period.
    pub deadline: QosDuration,
    /// Lifespan.
    pub lifespan: QosDuration,
    /// `automatic`, `manual_by_topic`, `system_default` or `unknown`.
    pub liveliness: String,
    /// Liveliness lease duration.
    pub liveliness_lease_duration: QosDuration,
    /// Whether ROS namespace conventions are bypassed.
    pub avoid_ros_namespace_conventions: bool,
}

impl Qos {
    /// rclcpp's default publisher profile with history depth `depth`: keep last, reliable,
    /// volatile, automatic liveliness, infinite deadline, lifespan and lease.
    pub fn reliable(depth: u32) -> Self {
        Self {
            history: "keep_last".into(),
            depth,
            reliability: "reliable".into(),
            durability: "volatile".into(),
            deadline: QosDuration::INFINITE,
            lifespan: QosDuration::INFINITE,
            liveliness: "automatic".into(),
            liveliness_lease_duration: QosDuration::INFINITE,
            avoid_ros_namespace_conventions: false,
        }
    }

    /// rclcpp's sensor-data profile: keep last 5, best effort, volatile.
    pub fn sensor_data() -> Self {
        Self {
            depth: 5,
            reliability: "best_effort".into(),
            ..Self::reliable(5)
        }
    }

    /// A latched (transient-local) reliable profile of depth 1.
    pub fn transient_local() -> Self {
        Self {
            durability: "transient_local".into(),
            ..Self::reliable(1)
        }
    }
}

impl Default for Qos {
    fn default() -> Self {
        Self::reliable(10)
    }
}

/// Writes `profiles` as a YAML block list whose `- ` items start at column `indent`.
///
/// `indent == 0` gives the text stored in MCAP channel metadata; an empty list is `[]`
/// (the caller puts it after the key on the same line).
pub fn to_yaml_list(profiles: &[Qos], indent: usize) -> String {
    if profiles.is_empty() {
        return "[]".to_owned();
    }
    let pad = " ".repeat(indent);
    let mut out = String::new();
    let dur = |out: &mut String, key: &str, d: &QosDuration| {
        out.push_str(&format!(
            "{pad}  {key}:\n{pad}    sec: {}\n{pad}    nsec: {}\n",
            d.sec, d.nsec
        ));
    };
    for q in profiles {
        out.push_str(&format!("{pad}- history: {}\n", q.history));
        out.push_str(&format!("{pad}  depth: {}\n", q.depth));
        out.push_str(&format!("{pad}  reliability: {}\n", q.reliability));
        out.push_str(&format!("{pad}  durability: {}\n", q.durability));
        dur(&mut out, "deadline", &q.deadline);
        dur(&mut out, "lifespan", &q.lifespan);
        out.push_str(&format!("{pad}  liveliness: {}\n", q.liveliness));
        dur(
            &mut out,
            "liveliness_lease_duration",
            &q.liveliness_lease_duration,
        );
        out.push_str(&format!(
            "{pad}  avoid_ros_namespace_conventions: {}\n",
            q.avoid_ros_namespace_conventions
        ));
    }
    // The channel-metadata form carries no trailing newline, as rosbag2 writes it.
    if indent == 0 {
        out.pop();
    }
    out
}

/// Parses a QoS list from its YAML text (either form). Empty text is an empty list.
pub fn from_yaml(text: &str) -> Result<Vec<Qos>, serde_yaml::Error> {
    if text.trim().is_empty() {
        return Ok(Vec::new());
    }
    serde_yaml::from_str(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaml_round_trip() {
        let list = vec![
            Qos::reliable(10),
            Qos::sensor_data(),
            Qos::transient_local(),
        ];
        for indent in [0, 8] {
            let text = to_yaml_list(&list, indent);
            assert_eq!(from_yaml(&text).unwrap(), list, "{text}");
        }
        assert_eq!(to_yaml_list(&[], 0), "[]");
        assert!(from_yaml("[]").unwrap().is_empty());
        assert!(from_yaml("").unwrap().is_empty());
    }
}
