//! Issue 7 through the whole system: the harness with `--observation estimated` starts one
//! `perception` node per robot on the simulator's front camera and the gates plan from
//! `objects/estimated`. Two Square episodes on one robot must both succeed, and each episode's
//! first plan must wait for an estimate of that episode's scene: at the second reset the last
//! estimate shows the first episode's end (the nut on the peg), and planning from it would
//! send the arm to a nut that is not there.
//!
//! The test moves its thread into a private network namespace with only loopback (which needs
//! root, as `scripts/netns-run` does) before it starts the harness. Needs every node built
//! beside the harness, `perception` included (`cargo nextest run --workspace` builds them).
//! Run: `scripts/netns-run cargo nextest run -p tests --test harness_perception`.

use std::path::PathBuf;
use std::time::Duration;

use tests::process::NodeProcess;

/// The longest the whole run may take (it takes about 20 s).
const RUN: Duration = Duration::from_secs(150);

fn harness() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_harness"))
}

fn bin_dir() -> PathBuf {
    tests::binaries::beside_harness(
        &harness(),
        &[
            "tamp_planner",
            "fleet_queue",
            "sim_robot",
            "perception",
            "teleop_gate",
            "scripted_operator",
        ],
    )
}

#[test]
fn square_episodes_planned_from_perception_estimates_succeed() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let out = std::env::temp_dir().join(format!("harness-perception-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let out_s = out.display().to_string();
    let bins_s = bin_dir().display().to_string();
    let args = [
        "--task",
        "square",
        "--robots",
        "1",
        "--episodes",
        "2",
        "--seed",
        "3",
        "--observation",
        "estimated",
        "--noise-level",
        "1",
        "--time-scale",
        "2",
        "--time-limit-s",
        "60",
        // Not under test here: a loaded CI host must not lose the robot to a stall.
        "--node-arg",
        "teleop_gate:-p",
        "--node-arg",
        "teleop_gate:robot_lost_timeout_s:=2.0",
        // sim_robot's cameras stall after a reset until the new episode's simulated time
        // passes the previous episode's length (perception/README.md): the second episode's
        // first estimate comes that late, which must not end it at the default 10 s.
        "--node-arg",
        "teleop_gate:-p",
        "--node-arg",
        "teleop_gate:plan_timeout_s:=60.0",
        "--out",
        &out_s,
        "--bin-dir",
        &bins_s,
    ];
    let f = NodeProcess::spawn("harness", &harness(), &args, &[]).finish(RUN);
    assert!(f.status.success(), "{}: {}", f.status, f.stderr);
    // Started as ros2 run would, in the robot's namespace, with the task.
    assert!(
        f.stderr
            .contains("perception --ros-args -r __ns:=/robot_0 -p task:=square"),
        "{}",
        f.stderr
    );
    assert!(
        f.stderr
            .contains("-p observation_source:=estimated -p noise_level:=1"),
        "{}",
        f.stderr
    );
    let line: serde_json::Value =
        serde_json::from_str(f.stdout.last().expect("the final line")).expect("JSON");
    assert_eq!(line["episodes"], 2, "{line}");
    assert_eq!(line["successes"], 2, "{line}");
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("summary.json")).expect("summary.json"),
    )
    .expect("JSON");
    assert_eq!(summary["observation"], "estimated", "{summary}");
    assert_eq!(summary["noise_level"], 1, "{summary}");
    // Each episode's first plan used all three objects (nut and both pegs). It is asked for
    // at the first state after the reset, before perception can have seen the new scene, so
    // it waits (a heavily loaded host may deschedule the gate long enough for one estimate to
    // be in, hence "at least one").
    let gate = std::fs::read_to_string(out.join("logs/robot_0_teleop_gate.log")).expect("log");
    let waits = gate
        .matches("plan 1: waiting for objects/estimated of this episode's scene")
        .count();
    let plans = gate.matches("plan 1: requesting (3 objects").count();
    assert!(plans == 2 && (1..=2).contains(&waits), "{gate}");
    let perception = std::fs::read_to_string(out.join("logs/robot_0_perception.log")).expect("log");
    assert!(
        perception.contains("up: task square, 3 models"),
        "{perception}"
    );
    let _ = std::fs::remove_dir_all(out);
}
