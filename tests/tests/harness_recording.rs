//! Issue 15, "a recording that failed is a failed episode", through the harness with every
//! node and a recorder per robot (`--record`):
//!
//! - a recorded run whose bags are complete exits 0 and names each verified bag;
//! - a recorder that cannot write (`out_dir:=/proc/nosuch`) fails at start-up, and so does the
//!   run (exit 1), before any episode;
//! - a recorder SIGKILLed in the middle of an episode's human segment: that episode is
//!   RECORDING_FAILED (a loss to the system, named in the summary), the robot gets no more
//!   goals, the run exits 1 (decision 0010).
//!
//! Each test moves its thread into a private network namespace (root, as `scripts/netns-run`)
//! before it starts the harness. Needs every node and `hitl_bags` built beside the harness.
//! Run: `scripts/netns-run cargo nextest run -p tests --test harness_recording`.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use hitl_ros::config::{init_from, NodeSpec, Startup};
use hitl_ros::node::RosNode;
use hitl_ros::qos;
use hitl_tamp_msgs::msg;
use hitl_tamp_msgs::RosMessage;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use ros2_client::Subscription;
use tests::process::NodeProcess;

/// The longest any single wait may take.
const STEP: Duration = Duration::from_secs(60);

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
            "teleop_gate",
            "scripted_operator",
            "recorder",
            "hitl_bags",
        ],
    )
}

fn start(test: &str, args: &[&str]) -> (NodeProcess, PathBuf) {
    let out = std::env::temp_dir().join(format!("harness-rec-{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let out_s = out.display().to_string();
    let bins_s = bin_dir().display().to_string();
    let mut all: Vec<&str> = args.to_vec();
    // No clouds: a 4.9 MB cloud at 2 Hz to a reliable recorder keeps the simulator's send
    // windows full and can stall joint_states past the gate's lost-robot timeout on a loaded
    // host (issue 15's load study, tests/README.md); these tests are about the bags.
    all.extend_from_slice(&[
        "--record",
        "--node-arg",
        "recorder:-p",
        "--node-arg",
        "recorder:record_points:=false",
        "--out",
        &out_s,
        "--bin-dir",
        &bins_s,
    ]);
    (NodeProcess::spawn("harness", &harness(), &all, &[]), out)
}

fn peer() -> RosNode {
    let spec = NodeSpec::new("recording_watcher", "test peer");
    let Startup::Run(config) = init_from(&spec, ["--ros-args"], None, |_| unreachable!()).unwrap()
    else {
        unreachable!("no --help")
    };
    hitl_ros::testing::create_isolated_node(&config).expect("an isolated peer node")
}

fn pid_of(stderr: &str, node: &str) -> Pid {
    let pid = stderr
        .lines()
        .find_map(|l| {
            l.strip_prefix(&format!("harness: started {node} (pid "))?
                .split(')')
                .next()?
                .parse::<i32>()
                .ok()
        })
        .unwrap_or_else(|| panic!("no pid for {node} in:\n{stderr}"));
    Pid::from_raw(pid)
}

fn last_json(stdout: &[String]) -> serde_json::Value {
    let line = stdout.last().expect("the harness printed its final line");
    serde_json::from_str(line).unwrap_or_else(|e| panic!("final line {line:?}: {e}"))
}

fn episodes(out: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(out.join("episodes.jsonl"))
        .expect("episodes.jsonl")
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect()
}

#[test]
fn a_recorded_run_with_complete_bags_succeeds() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let (h, out) = start(
        "ok",
        &["--robots", "1", "--episodes", "1", "--time-scale", "2"],
    );
    let f = h.finish(STEP * 2);
    assert_eq!(f.status.code(), Some(0), "{}", f.stderr);
    let eps = episodes(&out);
    assert_eq!(eps.len(), 1, "{eps:?}");
    assert_eq!(eps[0]["outcome"], "SUCCESS", "{eps:?}");
    let bag = PathBuf::from(eps[0]["bag_path"].as_str().unwrap());
    assert!(bag.join("metadata.yaml").is_file(), "{}", bag.display());
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn a_recorder_that_cannot_write_fails_the_start() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let (h, out) = start(
        "nowrite",
        &[
            "--robots",
            "1",
            "--episodes",
            "1",
            "--startup-timeout-s",
            "30",
            "--node-arg",
            "recorder:-p",
            "--node-arg",
            "recorder:out_dir:=/proc/nosuch",
        ],
    );
    let f = h.finish(STEP);
    assert_eq!(f.status.code(), Some(1), "{}", f.stderr);
    assert!(
        f.stderr.contains("robot_0/recorder exited during startup")
            && f.stderr.contains("out_dir")
            && f.stderr.contains("/proc/nosuch"),
        "{}",
        f.stderr
    );
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn a_recorder_killed_mid_episode_fails_that_episode_and_the_run() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let mut node = peer();
    let status: Subscription<msg::FleetStatus> = node
        .create_subscription(
            "/fleet/status",
            msg::FleetStatus::message_type_name(),
            &qos::latched(),
        )
        .unwrap();
    let (h, out) = start(
        "killed",
        &["--robots", "1", "--episodes", "3", "--time-scale", "2"],
    );
    // In the human segment (the demo itself) the recorder dies.
    let t0 = Instant::now();
    loop {
        assert!(t0.elapsed() < STEP, "robot_0 never got the operator");
        if let Ok(Some((s, _))) = status.take() {
            if s.active_robot == "robot_0" {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    kill(pid_of(&h.stderr(), "robot_0/recorder"), Signal::SIGKILL).unwrap();
    let f = h.finish(STEP * 2);
    assert_eq!(f.status.code(), Some(1), "{}", f.stderr);
    let eps = episodes(&out);
    assert_eq!(
        eps.len(),
        1,
        "no more goals after the recorder died: {eps:?}"
    );
    assert_eq!(eps[0]["outcome"], "RECORDING_FAILED", "{eps:?}");
    assert!(
        eps[0]["message"]
            .as_str()
            .is_some_and(|m| m.contains("recorder died")),
        "{eps:?}"
    );
    let line = last_json(&f.stdout);
    assert_eq!(line["successes"], 0, "{line}");
    let text = f.stdout.join("\n");
    assert!(
        text.contains("robot_0 episode 0"),
        "named in the summary:\n{text}"
    );
    let _ = std::fs::remove_dir_all(out);
}
