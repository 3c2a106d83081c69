//! Golden CDR vectors: the generated types must encode exactly as an independent serializer
//! (Python `rosbags`' `serialize_cdr` with its ROS 2 Jazzy typestore, see
//! `tests/golden/make_golden.py`) does, and decode its bytes back to the same values.
//!
//! Each sample in `tests/golden/samples.json` gives a ROS type, the generated Rust type and the
//! field values; the values are read with serde_json into the Rust type, serialized with
//! cdr-encoding (little endian) behind the 4-byte CDR_LE encapsulation header, and compared to
//! `tests/golden/<name>.cdr`.

use std::fmt::Debug;
use std::path::PathBuf;

use byteorder::LittleEndian;
use hitl_tamp_msgs::{action, msg, srv, std_ext, RosTypeName, Validate};
use serde::{de::DeserializeOwned, Serialize};

/// The encapsulation header rosbags writes: CDR little endian, no options.
const CDR_LE_HEADER: [u8; 4] = [0, 1, 0, 0];

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

fn samples() -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(golden_dir().join("samples.json"))
        .expect("tests/golden/samples.json is checked in");
    let doc: serde_json::Value = serde_json::from_str(&text).expect("samples.json is JSON");
    doc["samples"].as_array().expect("a samples array").clone()
}

fn hex(bytes: &[u8]) -> String {
    bytes
        .chunks(16)
        .enumerate()
        .map(|(i, c)| {
            let row: Vec<String> = c.iter().map(|b| format!("{b:02x}")).collect();
            format!("{:04x}: {}", i * 16, row.join(" "))
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Checks one sample against the Rust type `T`; returns the sample's name.
fn check<T>(name: &str, rust_type: &str) -> String
where
    T: Serialize + DeserializeOwned + PartialEq + Debug + RosTypeName + Validate,
{
    let all = samples();
    let sample = all
        .iter()
        .find(|s| s["name"] == name)
        .unwrap_or_else(|| panic!("sample {name} is missing from samples.json"));
    assert_eq!(sample["rust_type"], rust_type, "{name}: Rust type");
    assert_eq!(
        sample["ros_type"].as_str(),
        Some(T::ros_type_name().as_str()),
        "{name}: the generated type's ROS name"
    );
    let value: T = serde_json::from_value(sample["value"].clone())
        .unwrap_or_else(|e| panic!("{name}: JSON does not fit {rust_type}: {e}"));
    value
        .validate()
        .unwrap_or_else(|e| panic!("{name}: sample violates a bound: {e}"));

    let golden = std::fs::read(golden_dir().join(format!("{name}.cdr")))
        .unwrap_or_else(|e| panic!("{name}.cdr: {e}"));
    assert_eq!(golden[..4], CDR_LE_HEADER, "{name}: encapsulation header");

    let mut ours = CDR_LE_HEADER.to_vec();
    ours.extend(cdr_encoding::to_vec::<T, LittleEndian>(&value).expect("serialize"));
    assert!(
        ours == golden,
        "{name}: CDR differs from the golden vector\nours ({} bytes):\n{}\ngolden ({} bytes):\n{}",
        ours.len(),
        hex(&ours),
        golden.len(),
        hex(&golden)
    );

    let (decoded, consumed) =
        cdr_encoding::from_bytes::<T, LittleEndian>(&golden[4..]).expect("deserialize golden");
    assert_eq!(
        consumed,
        golden.len() - 4,
        "{name}: all golden bytes consumed"
    );
    assert_eq!(decoded, value, "{name}: decoding the golden bytes");
    name.to_owned()
}

#[test]
fn every_sample_matches_its_golden_vector() {
    let checked = vec![
        check::<msg::ObjectStateArray>("object_state_array", "msg::ObjectStateArray"),
        check::<msg::TaskState>("task_state", "msg::TaskState"),
        check::<msg::PlanAction>("plan_action_pick", "msg::PlanAction"),
        check::<msg::Segment>("segment", "msg::Segment"),
        check::<msg::FleetStatus>("fleet_status", "msg::FleetStatus"),
        check::<srv::PlanTampRequest>("plan_tamp_request", "srv::PlanTampRequest"),
        check::<srv::PlanTampResponse>("plan_tamp_response", "srv::PlanTampResponse"),
        check::<srv::ResetSceneRequest>("reset_scene_request", "srv::ResetSceneRequest"),
        check::<srv::EnqueueRobotResponse>("enqueue_robot_response", "srv::EnqueueRobotResponse"),
        check::<srv::ReleaseRobotRequest>("release_robot_request", "srv::ReleaseRobotRequest"),
        check::<action::RunEpisodeGoal>("run_episode_goal", "action::RunEpisodeGoal"),
        check::<action::RunEpisodeSendGoalRequest>(
            "run_episode_send_goal_request",
            "action::RunEpisodeSendGoalRequest",
        ),
        check::<action::RunEpisodeResult>("run_episode_result", "action::RunEpisodeResult"),
        check::<action::RunEpisodeFeedbackMessage>(
            "run_episode_feedback_message",
            "action::RunEpisodeFeedbackMessage",
        ),
        check::<std_ext::controller_manager_msgs::srv::SwitchControllerRequest>(
            "switch_controller_request",
            "std_ext::controller_manager_msgs::srv::SwitchControllerRequest",
        ),
        check::<std_ext::controller_manager_msgs::srv::SwitchControllerResponse>(
            "switch_controller_response",
            "std_ext::controller_manager_msgs::srv::SwitchControllerResponse",
        ),
        check::<std_ext::sensor_msgs::msg::PointCloud2>(
            "point_cloud2",
            "std_ext::sensor_msgs::msg::PointCloud2",
        ),
        check::<std_ext::sensor_msgs::msg::Image>(
            "image_odd_length",
            "std_ext::sensor_msgs::msg::Image",
        ),
    ];
    // Every sample the script writes is checked here (a new sample needs a line above).
    let mut listed: Vec<String> = samples()
        .iter()
        .map(|s| s["name"].as_str().expect("name").to_owned())
        .collect();
    listed.sort();
    let mut checked_sorted = checked.clone();
    checked_sorted.sort();
    assert_eq!(checked_sorted, listed);
}

#[test]
fn a_corrupted_vector_is_detected() {
    // The comparison is byte-exact: flipping one payload byte must change the decoded value.
    let golden = std::fs::read(golden_dir().join("run_episode_goal.cdr")).expect("golden");
    let (good, _) =
        cdr_encoding::from_bytes::<action::RunEpisodeGoal, LittleEndian>(&golden[4..]).unwrap();
    let mut bad = golden.clone();
    let seed_offset = 4 + 4 + "square\0".len() + 1; // after the string and its padding
    bad[seed_offset] ^= 0xff;
    let (changed, _) =
        cdr_encoding::from_bytes::<action::RunEpisodeGoal, LittleEndian>(&bad[4..]).unwrap();
    assert_ne!(good, changed);
    assert_eq!(good.seed, 42);
}
