//! Issue 15, "bad input cannot hurt": every node refuses at start-up a name, topic, path or
//! enumeration that cannot work, with a message that names the parameter (and lists the valid
//! values of an enumeration), instead of starting and failing later or never.
//!
//! The nodes exit before they open DDS; the test still moves into a private network namespace
//! first (root, as `scripts/netns-run`), so that a node that did start would stay off the host
//! network. Needs the node binaries built beside this package's (`cargo build -p sim_robot -p
//! teleop_gate -p tamp_planner -p perception -p bags -p tests`).
//! Run: `scripts/netns-run cargo nextest run -p tests --test node_params`.

use std::path::PathBuf;
use std::time::Duration;

use tests::process::NodeProcess;

/// The longest a refused node may take to exit.
const EXIT_WITHIN: Duration = Duration::from_secs(20);

fn bin(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_BIN_EXE_harness"))
        .parent()
        .expect("target/<profile>")
        .to_path_buf();
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} not found: build the nodes first",
        path.display()
    );
    path
}

#[test]
fn bad_names_topics_paths_and_enumerations_are_refused_at_start_up() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let cases: [(&str, &str, &[&str]); 6] = [
        (
            "sim_robot",
            "task:=nosuch",
            &["parameter `task`", "square", "tool_hang"],
        ),
        (
            "perception",
            "task:=nosuch",
            &["parameter `task`", "stack_three"],
        ),
        (
            "teleop_gate",
            "robot_name:='robot 0'",
            &["parameter `robot_name`", "' '"],
        ),
        (
            "scripted_operator",
            "objects_topic:='bad topic!'",
            &["parameter `objects_topic`", "topic name"],
        ),
        (
            "tamp_planner",
            "constraints_dir:=/nonexistent",
            &["parameter `constraints_dir`", "/nonexistent"],
        ),
        (
            "recorder",
            "out_dir:=/proc/nosuch",
            &["parameter `out_dir`", "/proc/nosuch"],
        ),
    ];
    for (node, param, needles) in cases {
        let exe = bin(node);
        let p = NodeProcess::spawn(
            node,
            &exe,
            &["--ros-args", "-r", "__ns:=/robot_0", "-p", param],
            &[],
        );
        let done = p.finish(EXIT_WITHIN);
        assert!(
            !done.status.success(),
            "{node} -p {param} started: {}",
            done.stderr
        );
        for needle in needles {
            assert!(
                done.stderr.contains(needle),
                "{node} -p {param}: {needle:?} missing from:\n{}",
                done.stderr
            );
        }
    }
}
