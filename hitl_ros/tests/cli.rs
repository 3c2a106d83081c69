//! `hitl_topic` as a user meets it, without DDS: `--help`, `types`, and the errors that must
//! come before any participant is opened (each case exits 1 with a message, never a panic).

use std::process::{Command, Output};

fn hitl_topic(args: &[&str], envs: &[(&str, &str)]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_hitl_topic"))
        .args(args)
        .envs(envs.iter().copied())
        // Should a case wrongly get as far as DDS, the guard stops it outside a namespace.
        .env("HITL_REQUIRE_ISOLATION", "1")
        .output()
        .expect("hitl_topic runs")
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn help_lists_every_parameter_with_type_default_units_and_range() {
    let out = hitl_topic(&["--help"], &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    for needle in [
        "Usage: hitl_topic echo <topic> <type>",
        "use_sim_time (bool), default false",
        "qos_reliability (string), default 'reliable', valid one of reliable, best_effort",
        "qos_depth (integer), default 10, valid [1, 10000]",
        "rate_hz (double), default 1.0, units Hz, valid [0.001, 100000.0]",
        "timeout_s (double), default 0.0, units s",
        "ROS_DOMAIN_ID",
    ] {
        assert!(text.contains(needle), "--help lacks `{needle}`:\n{text}");
    }
}

#[test]
fn types_lists_the_registry() {
    let out = hitl_topic(&["types"], &[]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for t in [
        "geometry_msgs/msg/TwistStamped",
        "std_msgs/msg/Float64MultiArray",
        "sensor_msgs/msg/JointState",
        "hitl_tamp_msgs/msg/ObjectStateArray",
        "hitl_tamp_msgs/msg/TaskState",
    ] {
        assert!(text.lines().any(|l| l == t), "missing {t}:\n{text}");
    }
}

/// Arguments, environment, and a text the error message must contain.
type Case<'a> = (&'a [&'a str], &'a [(&'a str, &'a str)], &'a str);

#[test]
fn errors_exit_1_with_a_message_before_any_dds() {
    let cases: &[Case] = &[
        (
            &["pub", "/t", "std_msgs/msg/String", "not json"],
            &[],
            "malformed JSON",
        ),
        (
            &[
                "pub",
                "/t",
                "sensor_msgs/msg/JointState",
                r#"{"name": "j1"}"#,
            ],
            &[],
            "`name` must be an array",
        ),
        (
            &["pub", "/t", "nope/msg/X", "{}"],
            &[],
            "unknown message type `nope/msg/X`",
        ),
        (
            &[
                "echo",
                "/t",
                "std_msgs/msg/String",
                "--ros-args",
                "-p",
                "rate_hz:=0.0",
            ],
            &[],
            "out of range",
        ),
        (
            &[
                "echo",
                "/t",
                "std_msgs/msg/String",
                "--ros-args",
                "--params-file",
                "/nonexistent.yaml",
            ],
            &[],
            "params file /nonexistent.yaml",
        ),
        (
            &[
                "echo",
                "/t",
                "std_msgs/msg/String",
                "--ros-args",
                "-r",
                "__ns:=robot_0",
            ],
            &[],
            "must be absolute",
        ),
        (
            &["echo", "/t", "std_msgs/msg/String", "--ros-args", "-p"],
            &[],
            "needs a value",
        ),
        (
            &["echo", "/t", "std_msgs/msg/String", "--bogus"],
            &[],
            "unknown option `--bogus`",
        ),
        (
            &["echo", "/t", "std_msgs/msg/String"],
            &[("ROS_DOMAIN_ID", "abc")],
            "ROS_DOMAIN_ID=`abc` is not a number",
        ),
        (&["pub"], &[], "Usage"),
    ];
    for (args, envs, needle) in cases {
        let out = hitl_topic(args, envs);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(
            err.contains(needle),
            "{args:?}: expected `{needle}` in: {err}"
        );
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}
