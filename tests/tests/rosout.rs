//! Every node's log records also go to `/rosout` (rcl_interfaces/msg/Log), as rcl's do, so
//! `ros2 topic echo /rosout` and Foxglove's log panel show them (issue 17); not with
//! `--disable-rosout-logs`. Run: `scripts/netns-run cargo nextest run -p tests --test rosout`.

use std::time::{Duration, Instant};

use hitl_ros::config::{init_from, NodeSpec, Startup};
use hitl_ros::qos;
use ros2_client::{Log, MessageTypeName, Subscription};
use tests::process::NodeProcess;

const STEP: Duration = Duration::from_secs(30);

/// The `/rosout` records of a `hitl_topic echo` node named `name` (with `extra` ROS args),
/// read for 3 s by a transient-local reader (ros2-client's `/rosout` writer keeps the last
/// record for late readers, as rcl's does with its history).
fn records_of(name: &str, extra: &[&str]) -> Vec<Log> {
    let spec = NodeSpec::new("rosout_watcher", "test peer");
    let Startup::Run(config) = init_from(&spec, ["--ros-args"], None, |_| unreachable!()).unwrap()
    else {
        unreachable!("no --help")
    };
    let mut node = hitl_ros::testing::create_isolated_node(&config).expect("a peer node");
    let sub: Subscription<Log> = node
        .create_subscription(
            "/rosout",
            MessageTypeName::new("rcl_interfaces", "Log"),
            &qos::profile("reliable", "transient_local", 100).unwrap(),
        )
        .unwrap();
    let remap = format!("__node:={name}");
    let mut args = vec![
        "echo",
        "/rosout_test",
        "std_msgs/msg/Bool",
        "--ros-args",
        "-r",
        &remap,
    ];
    args.extend_from_slice(extra);
    let mut listener = NodeProcess::spawn("hitl_topic", &tests::binaries::hitl_topic(), &args, &[]);
    listener.wait_for_stderr("echo: subscribed to /rosout_test", STEP);
    let mut logs = Vec::new();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(3) {
        while let Ok(Some((m, _))) = sub.take() {
            if m.name == name {
                logs.push(m);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    listener.terminate();
    logs
}

#[test]
fn a_nodes_log_records_reach_rosout_unless_disabled() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let logs = records_of("rosout_talker", &[]);
    let done = logs
        .iter()
        .find(|l| l.msg.contains("echo: subscribed to /rosout_test"))
        .unwrap_or_else(|| panic!("no record of the end on /rosout: {logs:?}"));
    // rcl_interfaces/Log: INFO is 20; the source file of the record.
    assert_eq!(done.level, 20, "{done:?}");
    assert!(done.file.ends_with(".rs"), "{done:?}");
    let quiet = records_of("rosout_quiet", &["--disable-rosout-logs"]);
    assert!(quiet.is_empty(), "{quiet:?}");
}
