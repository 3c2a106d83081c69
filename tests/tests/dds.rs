//! DDS integration tests: real node processes (`hitl_topic`, `dds_fixture`) talking over
//! rustdds.
//!
//! Every test first moves its thread into a private network namespace with only loopback
//! (`netns::enter_private_namespace`), so the processes it starts see nothing but each other:
//! tests run in parallel without crosstalk and never touch a real network. Every wait has a
//! deadline ([`STEP`]); nextest's slow-timeout (`.config/nextest.toml`) bounds each test too.
//! Run them with `scripts/netns-run cargo nextest run -p tests` (after
//! `cargo build -p hitl_ros`, which builds `hitl_topic`); since every test makes its own
//! namespace they stay isolated even when started without `scripts/netns-run` (as root).

use std::{path::PathBuf, time::Duration};

use serde_json::Value;
use tests::{
    binaries, netns,
    process::{Finished, NodeProcess},
};

/// The longest any single wait may take (discovery on loopback takes milliseconds; the nodes'
/// own `timeout_s` are shorter, 20 s, so that they report what they were waiting for first).
const STEP: Duration = Duration::from_secs(30);

fn isolate() {
    netns::enter_private_namespace().expect("a private network namespace for this test");
}

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_dds_fixture"))
}

fn topic_tool(name: &str, args: &[&str], envs: &[(&str, &str)]) -> NodeProcess {
    NodeProcess::spawn(name, &binaries::hitl_topic(), args, envs)
}

fn json_lines(finished: &Finished) -> Vec<Value> {
    finished
        .stdout
        .iter()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("stdout line {l:?}: {e}")))
        .collect()
}

#[track_caller]
fn assert_success(what: &str, finished: &Finished) {
    assert!(
        finished.status.success(),
        "{what} exited with {:?}; stdout: {:?}\nstderr:\n{}",
        finished.status,
        finished.stdout,
        finished.stderr
    );
}

#[test]
fn pub_sub_between_processes_is_reliable_and_loses_no_first_sample() {
    isolate();
    const N: usize = 20;
    let count = N.to_string();
    let qos = [
        "-p",
        "qos_reliability:=reliable",
        "-p",
        "qos_depth:=50",
        "-p",
        "timeout_s:=20",
    ];
    let mut echo_args = vec![
        "echo",
        "/t/cmd",
        "geometry_msgs/msg/TwistStamped",
        "--count",
        &count,
        "--ros-args",
    ];
    echo_args.extend(qos);
    let echo = topic_tool("echo", &echo_args, &[]);
    let twist = r#"{"header": {"frame_id": "base"}, "twist": {"linear": {"x": 0.125, "y": -2.5}, "angular": {"z": 1e-3}}}"#;
    let mut pub_args = vec![
        "pub",
        "/t/cmd",
        "geometry_msgs/msg/TwistStamped",
        twist,
        "--count",
        &count,
        "--rate-hz",
        "500",
        "--ros-args",
        "-p",
        "wait_subscribers:=1",
        "-p",
        "stamp_now:=true",
        "-p",
        "linger_s:=10",
    ];
    pub_args.extend(qos);
    let publisher = topic_tool("pub", &pub_args, &[]);

    let echoed = echo.finish(STEP);
    assert_success("echo", &echoed);
    let published = publisher.finish(STEP);
    assert_success("pub", &published);

    let messages = json_lines(&echoed);
    assert_eq!(
        messages.len(),
        N,
        "every sample arrives, the first included: {messages:?}"
    );
    let mut last_stamp = (i64::MIN, i64::MIN);
    for m in &messages {
        assert_eq!(m["header"]["frame_id"], "base");
        assert_eq!(m["twist"]["linear"]["x"], 0.125);
        assert_eq!(m["twist"]["linear"]["y"], -2.5);
        assert_eq!(m["twist"]["angular"]["z"], 1e-3);
        assert_eq!(m["twist"]["angular"]["x"], 0.0);
        let stamp = (
            m["header"]["stamp"]["sec"].as_i64().expect("sec"),
            m["header"]["stamp"]["nanosec"].as_i64().expect("nanosec"),
        );
        assert!(
            stamp > last_stamp,
            "in publishing order: {stamp:?} after {last_stamp:?}"
        );
        last_stamp = stamp;
    }
}

#[test]
fn transient_local_status_reaches_a_late_subscriber() {
    isolate();
    let latched = [
        "-p",
        "qos_durability:=transient_local",
        "-p",
        "qos_depth:=1",
    ];
    let state = r#"{"task": "square", "seed": 42, "holding": [{"predicate": "Attached", "args": ["nut", "peg"], "negated": false}], "success": true, "step": 581}"#;
    let mut pub_args = vec![
        "pub",
        "task_state",
        "hitl_tamp_msgs/msg/TaskState",
        state,
        "--count",
        "1",
        "--ros-args",
        "-r",
        "__ns:=/robot_0",
        "-p",
        "linger_s:=10",
    ];
    pub_args.extend(latched);
    let mut publisher = topic_tool("pub", &pub_args, &[]);
    // The subscriber starts only after the message is out: it can only get it from the
    // publisher's transient-local history.
    publisher.wait_for_stderr("published 1 message", STEP);
    let mut echo_args = vec![
        "echo",
        "/robot_0/task_state",
        "hitl_tamp_msgs/msg/TaskState",
        "--count",
        "1",
        "--ros-args",
        "-p",
        "timeout_s:=20",
    ];
    echo_args.extend(latched);
    let echoed = topic_tool("echo", &echo_args, &[]).finish(STEP);
    assert_success("echo", &echoed);
    assert_success("pub", &publisher.finish(STEP));
    let messages = json_lines(&echoed);
    assert_eq!(messages.len(), 1);
    let m = &messages[0];
    assert_eq!(m["task"], "square");
    assert_eq!(m["seed"], 42);
    assert_eq!(m["holding"][0]["predicate"], "Attached");
    assert_eq!(m["holding"][0]["args"], serde_json::json!(["nut", "peg"]));
    assert_eq!(m["holding"][0]["negated"], false);
    assert_eq!(m["success"], true);
    assert_eq!(m["step"], 581);
}

/// The DDS topic names a probe discovers once `expect` is among them.
fn discovered_with(expect: &str) -> Vec<String> {
    let arg = format!("expect:={expect}");
    let probe = NodeProcess::spawn(
        "discover",
        &fixture(),
        &["discover", "--ros-args", "-p", &arg],
        &[],
    );
    let finished = probe.finish(STEP);
    assert_success("discover", &finished);
    let lines = json_lines(&finished);
    serde_json::from_value(lines[0].clone()).expect("a JSON array of names")
}

#[test]
fn namespace_node_name_and_remaps_change_the_dds_topic() {
    isolate();
    let msg = r#"{"data": [1.0, 2.0]}"#;
    let ty = "std_msgs/msg/Float64MultiArray";
    // A relative name under -r __ns, a remapped name, and a private name under a renamed node.
    let relative = topic_tool(
        "pub cmd",
        &[
            "pub",
            "cmd",
            ty,
            msg,
            "--count",
            "1",
            "--ros-args",
            "-r",
            "__ns:=/robot_0",
            "-p",
            "wait_subscribers:=1",
            "-p",
            "timeout_s:=20",
        ],
        &[],
    );
    let remapped = topic_tool(
        "pub chatter",
        &[
            "pub",
            "chatter",
            ty,
            msg,
            "--count",
            "1",
            "--ros-args",
            "-r",
            "chatter:=/remapped/chatter",
            "-p",
            "wait_subscribers:=1",
            "-p",
            "timeout_s:=20",
        ],
        &[],
    );
    let private = topic_tool(
        "pub ~/status",
        &[
            "pub",
            "~/status",
            ty,
            msg,
            "--count",
            "1",
            "--ros-args",
            "-r",
            "__ns:=/robot_1",
            "-r",
            "__node:=talker",
            "-p",
            "wait_subscribers:=1",
            "-p",
            "timeout_s:=20",
        ],
        &[],
    );

    for (expect, not_expected) in [
        ("rt/robot_0/cmd", "rt/cmd"),
        ("rt/remapped/chatter", "rt/chatter"),
        ("rt/robot_1/talker/status", "rt/status"),
    ] {
        let names = discovered_with(expect);
        assert!(
            !names.iter().any(|n| n == not_expected),
            "{not_expected} must not exist: {names:?}"
        );
    }

    // Subscribers reach them by the resolved names (absolute, or remapped on their side too).
    let echoes = [
        topic_tool(
            "echo cmd",
            &["echo", "/robot_0/cmd", ty, "--count", "1"],
            &[],
        ),
        topic_tool(
            "echo chatter",
            &[
                "echo",
                "listener",
                ty,
                "--count",
                "1",
                "--ros-args",
                "-r",
                "listener:=/remapped/chatter",
            ],
            &[],
        ),
        topic_tool(
            "echo status",
            &[
                "echo",
                "status",
                ty,
                "--count",
                "1",
                "--ros-args",
                "-r",
                "__ns:=/robot_1/talker",
            ],
            &[],
        ),
    ];
    for echo in echoes {
        let finished = echo.finish(STEP);
        assert_success("echo", &finished);
        assert_eq!(
            json_lines(&finished)[0]["data"],
            serde_json::json!([1.0, 2.0])
        );
    }
    for publisher in [relative, remapped, private] {
        assert_success("pub", &publisher.finish(STEP));
    }
}

#[test]
fn ros_domain_id_separates_participants() {
    isolate();
    let ty = "std_msgs/msg/String";
    let mut echo = topic_tool(
        "echo d7",
        &[
            "echo",
            "/t/chatter",
            ty,
            "--count",
            "1",
            "--ros-args",
            "-p",
            "timeout_s:=20",
        ],
        &[("ROS_DOMAIN_ID", "7")],
    );
    echo.wait_for_stderr("subscribed to /t/chatter", STEP);

    // Another domain: the publisher never sees the subscriber (bounded wait, exit 3).
    let other = topic_tool(
        "pub d8",
        &[
            "pub",
            "/t/chatter",
            ty,
            r#"{"data": "wrong domain"}"#,
            "--ros-args",
            "-p",
            "wait_subscribers:=1",
            "-p",
            "timeout_s:=2",
        ],
        &[("ROS_DOMAIN_ID", "8")],
    )
    .finish(STEP);
    assert_eq!(
        other.status.code(),
        Some(3),
        "domain 8 must not match domain 7; stderr:\n{}",
        other.stderr
    );
    assert!(
        other.stderr.contains("0 of 1 subscriptions matched"),
        "{}",
        other.stderr
    );

    // The same domain: delivered.
    let same = topic_tool(
        "pub d7",
        &[
            "pub",
            "/t/chatter",
            ty,
            r#"{"data": "right domain"}"#,
            "--count",
            "1",
            "--ros-args",
            "-p",
            "wait_subscribers:=1",
            "-p",
            "timeout_s:=20",
        ],
        &[("ROS_DOMAIN_ID", "7")],
    );
    let echoed = echo.finish(STEP);
    assert_success("echo", &echoed);
    assert_eq!(
        json_lines(&echoed),
        [serde_json::json!({"data": "right domain"})]
    );
    assert_success("pub d7", &same.finish(STEP));

    // An invalid id is refused before any DDS, with the valid range in the message.
    let bad = topic_tool(
        "pub d233",
        &["pub", "/t/chatter", ty, "{}"],
        &[("ROS_DOMAIN_ID", "233")],
    )
    .finish(STEP);
    assert_eq!(bad.status.code(), Some(1));
    assert!(
        bad.stderr.contains("ROS_DOMAIN_ID=233") && bad.stderr.contains("0..=232"),
        "{}",
        bad.stderr
    );
}

#[test]
fn service_call_between_processes() {
    isolate();
    let mut server = NodeProcess::spawn(
        "reset-server",
        &fixture(),
        &["reset-server", "--ros-args", "-r", "__ns:=/robot_0"],
        &[],
    );
    server.wait_for_stderr("ready: serving /robot_0/reset", STEP);
    let client = NodeProcess::spawn(
        "reset-client",
        &fixture(),
        &[
            "reset-client",
            "--ros-args",
            "-r",
            "__ns:=/robot_0",
            "-p",
            "task:=coffee",
            "-p",
            "seed:=17",
            "-p",
            "noise_level:=2",
        ],
        &[],
    )
    .finish(STEP);
    assert_success("reset-client", &client);
    assert_eq!(
        json_lines(&client),
        [serde_json::json!({"response": {"success": true, "message": "coffee seed 17 noise 2"}})]
    );
    server.terminate();
    let served = server.finish(STEP);
    assert_success("reset-server", &served);
    assert_eq!(
        json_lines(&served),
        [serde_json::json!({"request": {"task": "coffee", "seed": 17, "noise_level": 2}})]
    );
}

#[test]
fn action_goal_with_feedback_and_result_between_processes() {
    isolate();
    let mut server = NodeProcess::spawn(
        "episode-server",
        &fixture(),
        &[
            "episode-server",
            "--ros-args",
            "-r",
            "__ns:=/robot_0",
            "-p",
            "feedback_count:=3",
        ],
        &[],
    );
    server.wait_for_stderr("ready: serving /robot_0/run_episode", STEP);
    let client = NodeProcess::spawn(
        "episode-client",
        &fixture(),
        &[
            "episode-client",
            "--ros-args",
            "-r",
            "__ns:=/robot_0",
            "-p",
            "task:=square",
            "-p",
            "seed:=5",
            "-p",
            "expect_feedback:=3",
        ],
        &[],
    )
    .finish(STEP);
    assert_success("episode-client", &client);
    let lines = json_lines(&client);
    assert_eq!(lines[0], serde_json::json!({"accepted": true}));
    let feedback: Vec<&Value> = lines.iter().filter_map(|l| l.get("feedback")).collect();
    assert_eq!(feedback.len(), 3, "{lines:?}");
    for (i, f) in feedback.iter().enumerate() {
        assert_eq!(f["segment_index"], i, "feedback in order: {lines:?}");
        assert_eq!(f["phase"], 1, "TAMP phase");
        assert_eq!(f["current_action"], "move");
    }
    let result = lines
        .iter()
        .find(|l| l.get("result").is_some())
        .expect("a result line");
    assert_eq!(result["status"], "Succeeded");
    assert_eq!(result["result"]["outcome"], 0, "SUCCESS");
    assert_eq!(result["result"]["message"], "square seed 5");
    assert_eq!(result["result"]["episode_id"], "ep-5");
    assert_eq!(result["result"]["tamp_segments"], 3);

    // A goal the server rejects.
    let rejected = NodeProcess::spawn(
        "episode-client (rejected)",
        &fixture(),
        &[
            "episode-client",
            "--ros-args",
            "-r",
            "__ns:=/robot_0",
            "-p",
            "time_limit_s:=0.0",
        ],
        &[],
    )
    .finish(STEP);
    assert_success("episode-client (rejected)", &rejected);
    assert_eq!(
        json_lines(&rejected),
        [serde_json::json!({"accepted": false})]
    );

    server.terminate();
    let served = server.finish(STEP);
    assert_success("episode-server", &served);
    assert_eq!(json_lines(&served).len(), 2, "two goals received");
}

#[test]
fn isolation_guard_refuses_outside_a_loopback_only_namespace() {
    isolate();
    // A nested namespace with a second interface (a veth pair, connected to nothing): what a
    // node would see on a real machine. The guard must refuse before any DDS traffic.
    let script =
        r#"ip link add hitl_veth0 type veth peer name hitl_veth1 || exit 97; exec "$0" "$@""#;
    let with_veth = |name: &str, program: &str, args: &[&str], envs: &[(&str, &str)]| {
        let mut all = vec!["-n", "sh", "-c", script, program];
        all.extend(args);
        NodeProcess::spawn(name, std::path::Path::new("unshare"), &all, envs).finish(STEP)
    };
    let topic = binaries::hitl_topic();
    let refused = with_veth(
        "hitl_topic",
        topic.to_str().expect("utf-8 path"),
        &["echo", "/x", "std_msgs/msg/Bool"],
        &[],
    );
    assert_eq!(
        refused.status.code(),
        Some(1),
        "stderr:\n{}",
        refused.stderr
    );
    assert!(
        refused
            .stderr
            .contains("refusing to open a DDS participant")
            && refused.stderr.contains("hitl_veth0"),
        "{}",
        refused.stderr
    );
    // Test fixtures refuse even when the environment does not ask for the check.
    let fixture_path = fixture();
    let refused = with_veth(
        "dds_fixture",
        fixture_path.to_str().expect("utf-8 path"),
        &["discover"],
        &[("HITL_REQUIRE_ISOLATION", "0")],
    );
    assert_eq!(
        refused.status.code(),
        Some(1),
        "stderr:\n{}",
        refused.stderr
    );
    assert!(
        refused
            .stderr
            .contains("refusing to open a DDS participant"),
        "{}",
        refused.stderr
    );
}

#[test]
fn bad_input_is_rejected_with_a_clear_message_and_no_panic() {
    isolate();
    let run = |args: &[&str]| topic_tool("hitl_topic", args, &[]).finish(STEP);
    let cases: &[(&[&str], &str)] = &[
        (
            &["pub", "/t", "std_msgs/msg/String", "{\"data\": "],
            "malformed JSON",
        ),
        (
            &["pub", "/t", "std_msgs/msg/String", "{\"dta\": \"x\"}"],
            "unknown field `dta`",
        ),
        (
            &[
                "pub",
                "/t",
                "hitl_tamp_msgs/msg/Literal",
                &format!("{{\"predicate\": \"{}\"}}", "p".repeat(65)),
            ],
            "bound",
        ),
        (
            &["pub", "/t", "geometry_msgs/msg/Nope", "{}"],
            "unknown message type",
        ),
        (
            &[
                "echo",
                "/t",
                "std_msgs/msg/String",
                "--ros-args",
                "-p",
                "count:=many",
            ],
            "parameter `count` has type integer",
        ),
        (
            &[
                "echo",
                "/t",
                "std_msgs/msg/String",
                "--ros-args",
                "-p",
                "qos_reliability:=sometimes",
            ],
            "one of reliable, best_effort",
        ),
        (
            &[
                "echo",
                "/t",
                "std_msgs/msg/String",
                "--ros-args",
                "-p",
                "cuont:=1",
            ],
            "unknown parameter `cuont`",
        ),
        (
            &[
                "echo",
                "/t",
                "std_msgs/msg/String",
                "--ros-args",
                "--enclave",
                "/e",
            ],
            "not supported",
        ),
        (
            &["echo", "bad-name", "std_msgs/msg/String"],
            "contains the character '-'",
        ),
        (&["echo", "/t"], "Usage"),
    ];
    for (args, needle) in cases {
        let finished = run(args);
        assert_eq!(
            finished.status.code(),
            Some(1),
            "{args:?}: stderr:\n{}",
            finished.stderr
        );
        assert!(
            finished.stderr.contains(needle),
            "{args:?}: expected `{needle}` in:\n{}",
            finished.stderr
        );
        assert!(
            !finished.stderr.contains("panicked"),
            "{args:?}:\n{}",
            finished.stderr
        );
    }
    let help = run(&["--help"]);
    assert_success("--help", &help);
    let text = help.stdout.join("\n");
    for needle in [
        "qos_reliability (string), default 'reliable'",
        "rate_hz (double), default 1.0, units Hz",
        "use_sim_time (bool)",
    ] {
        assert!(text.contains(needle), "--help lacks `{needle}`:\n{text}");
    }
}

#[test]
fn parameter_sets_while_running_go_through_the_declared_checks() {
    isolate();
    // A running node (echo, until terminated) named /r/listener.
    let mut node = topic_tool(
        "listener",
        &[
            "echo",
            "/t/x",
            "std_msgs/msg/String",
            "--ros-args",
            "-r",
            "__node:=listener",
            "-r",
            "__ns:=/r",
            "-p",
            "timeout_s:=60",
        ],
        &[],
    );
    node.wait_for_stderr("subscribed to /t/x", STEP);
    let set = |name: &str, yaml: &str| {
        let name = format!("name:={name}");
        // The fixture's own `value` parameter is a string: quote the YAML so it stays one.
        let value = format!("value:='{yaml}'");
        let client = NodeProcess::spawn(
            "param-client",
            &fixture(),
            &[
                "param-client",
                "--ros-args",
                "-p",
                "target:=/r/listener",
                "-p",
                &name,
                "-p",
                &value,
            ],
            &[],
        )
        .finish(STEP);
        assert_success("param-client", &client);
        json_lines(&client)
    };
    let out_of_range = set("rate_hz", "0.0");
    assert_eq!(out_of_range[0]["successful"], false);
    let reason = out_of_range[0]["reason"].as_str().expect("a reason");
    assert!(
        reason.contains("out of range") && reason.contains("[0.001, 100000.0] Hz"),
        "{reason}"
    );
    assert_eq!(out_of_range[1]["value"], "1.0", "unchanged");

    let ok = set("rate_hz", "5.0");
    assert_eq!(ok[0]["successful"], true, "{ok:?}");
    assert_eq!(ok[1]["value"], "5.0");

    let not_a_choice = set("qos_reliability", "sometimes");
    assert_eq!(not_a_choice[0]["successful"], false);
    assert!(not_a_choice[0]["reason"]
        .as_str()
        .unwrap_or_default()
        .contains("one of reliable, best_effort"));

    let unknown = set("rate_hzz", "1.0");
    assert_eq!(unknown[0]["successful"], false);

    node.terminate();
    let finished = node.finish(STEP);
    assert_eq!(
        finished.status.code(),
        Some(130),
        "SIGTERM ends it cleanly; stderr:\n{}",
        finished.stderr
    );
}
