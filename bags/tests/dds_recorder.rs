//! The `recorder` node over DDS: a peer publishes an episode (START, messages, END) and the
//! bag holds exactly the bytes sent; a recorder killed mid-episode leaves a bag that the next
//! recorder repairs at start-up.
//!
//! Each test moves its thread into a private network namespace with only loopback (the `tests`
//! package's `netns::enter_private_namespace`, which needs root, as `scripts/netns-run` does)
//! before it starts the node process or opens a participant. Every wait has a deadline.
//! Run: `scripts/netns-run cargo nextest run -p bags`.
#![cfg(feature = "node")]

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use bags::driver::demo_episode;
use bags::BagReader;
use hitl_ros::config::{init_from, NodeSpec, Startup};
use hitl_ros::node::RosNode;
use tests::process::NodeProcess;

/// The longest any single wait may take (discovery on loopback takes well under a second).
const STEP: Duration = Duration::from_secs(20);

fn peer() -> RosNode {
    let spec = NodeSpec::new("recorder_peer", "test peer");
    let Startup::Run(config) = init_from(&spec, ["--ros-args"], None, |_| unreachable!()).unwrap()
    else {
        unreachable!("no --help")
    };
    hitl_ros::testing::create_isolated_node(&config).expect("an isolated peer node")
}

fn recorder(out: &Path) -> NodeProcess {
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_recorder"));
    let out_dir = format!("out_dir:={}", out.display());
    NodeProcess::spawn(
        "recorder",
        &bin,
        &[
            "--ros-args",
            "-r",
            "__ns:=/robot_0",
            "-p",
            &out_dir,
            "-p",
            "flush_interval_s:=0.2",
            // These tests count every message; by default the cameras are read best-effort
            // and a burst of images may lose some (bags/README.md).
            "-p",
            "camera_reliability:=reliable",
        ],
        &[],
    )
}

#[test]
fn an_episode_becomes_one_bag_with_the_bytes_sent_and_its_custom_data() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let out = tempfile::tempdir().unwrap();
    let mut rec = recorder(out.path());
    let node = peer();
    let sent = demo_episode(&node, "/robot_0", "robot_0/0007", 20, true, STEP).unwrap();
    rec.wait_for_stderr("bag closed", STEP);
    rec.terminate();
    let done = rec.finish(STEP);
    assert!(done.status.success(), "{}", done.stderr);

    let dir = out.path().join("square/robot_0/robot_0-0007");
    let bag = BagReader::open(&dir).unwrap();
    assert!(bag.check().unwrap().is_empty());
    let mut got: std::collections::BTreeMap<String, Vec<Vec<u8>>> = Default::default();
    for m in bag.messages() {
        let m = m.unwrap();
        got.entry(m.topic).or_default().push(m.data.into_owned());
    }
    // Every message, byte for byte, in order per topic; nothing else.
    let topics = |m: &std::collections::BTreeMap<String, Vec<Vec<u8>>>| {
        m.iter()
            .map(|(k, v)| (k.clone(), v.len()))
            .collect::<Vec<_>>()
    };
    assert_eq!(topics(&got), topics(&sent.messages));
    for (topic, msgs) in &sent.messages {
        for (k, m) in msgs.iter().enumerate() {
            // RTPS carries payloads in multiples of 4 bytes: the sender pads with zeros (as
            // rmw implementations do; rosbag2 stores the padded bytes too).
            let mut padded = m.clone();
            padded.resize(m.len().div_ceil(4) * 4, 0);
            assert!(got[topic][k] == padded, "{topic} message {k} differs");
        }
    }
    let c = &bag.metadata().custom_data;
    assert_eq!(c["task"], "square");
    assert_eq!(c["seed"], "42");
    assert_eq!(c["mode"], "HUMAN");
    assert_eq!(c["operator"], "scripted");
    assert_eq!(c["outcome"], "SUCCESS");
    assert_eq!(c["episode_id"], "robot_0/0007");
    assert_eq!(c["robot"], "robot_0");
}

#[test]
fn a_killed_recorder_leaves_a_bag_that_the_next_one_repairs() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let out = tempfile::tempdir().unwrap();
    let rec = recorder(out.path());
    let node = peer();
    let sent = demo_episode(&node, "/robot_0", "robot_0/0008", 10, false, STEP).unwrap();
    let dir = out.path().join("square/robot_0/robot_0-0008");
    let mcap = dir.join("robot_0-0008_0.mcap");
    let payload: u64 = sent
        .messages
        .values()
        .flatten()
        .map(|m| m.len() as u64)
        .sum();
    // The chunks holding the data reach the file within the flush interval (0.2 s).
    let t0 = Instant::now();
    while std::fs::metadata(&mcap).map_or(0, |m| m.len()) < payload {
        assert!(
            t0.elapsed() < STEP,
            "the data never reached {}",
            mcap.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    drop(rec); // SIGKILL
    assert!(!dir.join("metadata.yaml").exists());
    let mut next = recorder(out.path());
    next.wait_for_stderr("repaired the unfinished bag", STEP);
    next.terminate();
    next.finish(STEP);
    let bag = BagReader::open(&dir).unwrap();
    let counts = bag.count_messages().unwrap();
    for (topic, msgs) in &sent.messages {
        assert_eq!(counts.get(topic), Some(&(msgs.len() as u64)), "{topic}");
    }
    assert_eq!(bag.metadata().custom_data["task"], "square");
    assert!(!bag.metadata().custom_data.contains_key("outcome"));
}
