//! Faults the whole system must survive (issue 5), through the harness with every node:
//!
//! - a robot's simulator is killed mid-human-segment: the queue drops it within 1 s and serves
//!   the next robot; that episode ends ROBOT_LOST; the others finish;
//! - operator input stops mid-segment (the scripted operator process dies): the arm halts
//!   within 0.2 s; when input resumes (the harness, with `--respawn`, starts a new operator) the
//!   segment continues and the episode succeeds;
//! - reliable camera readers subscribe (the cloud takes 0.2 s to render) and then stop
//!   acknowledging (SIGSTOPped, as a recorder stalled on a busy host): the simulator's
//!   `joint_states` keep their rate and gaps (issue 15; the cameras render and write on their
//!   own threads);
//! - the planner is killed mid-run (`--respawn --respawn-delay-s 2`): the episodes that need a
//!   plan while it is down end TAMP_FAILURE (not lost), and the run carries on once it is back.
//!
//! Each test moves its thread into a private network namespace with only loopback (which needs
//! root, as `scripts/netns-run` does) before it starts the harness, and watches the run with its
//! own peer node in that namespace. Needs every node built beside the harness (`cargo nextest
//! run --workspace` builds them). Run:
//! `scripts/netns-run cargo nextest run -p tests --test harness_faults`.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use hitl_ros::config::{init_from, NodeSpec, Startup};
use hitl_ros::node::RosNode;
use hitl_ros::qos;
use hitl_tamp_msgs::msg;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::geometry_msgs::msg::PoseStamped;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::sensor_msgs::msg::JointState;
use hitl_tamp_msgs::RosMessage;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use ros2_client::{MessageTypeName, Subscription};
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
        ],
    )
}

fn start(test: &str, args: &[&str]) -> (NodeProcess, PathBuf) {
    let out = std::env::temp_dir().join(format!("harness-fault-{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let out_s = out.display().to_string();
    let bins_s = bin_dir().display().to_string();
    let mut all: Vec<&str> = args.to_vec();
    all.extend_from_slice(&["--out", &out_s, "--bin-dir", &bins_s]);
    (NodeProcess::spawn("harness", &harness(), &all, &[]), out)
}

fn peer() -> RosNode {
    let spec = NodeSpec::new("fault_watcher", "test peer");
    let Startup::Run(config) = init_from(&spec, ["--ros-args"], None, |_| unreachable!()).unwrap()
    else {
        unreachable!("no --help")
    };
    hitl_ros::testing::create_isolated_node(&config).expect("an isolated peer node")
}

/// `/fleet/status` for the peer `node` (latched: the current one at once).
fn fleet_status(node: &mut RosNode) -> Subscription<msg::FleetStatus> {
    node.create_subscription(
        "/fleet/status",
        msg::FleetStatus::message_type_name(),
        &qos::latched(),
    )
    .unwrap()
}

/// The pid the harness printed for `node` (the first start).
fn pid_of(stderr: &str, node: &str) -> Pid {
    started_nodes(stderr)
        .into_iter()
        .find_map(|(name, pid)| (name == node).then_some(pid))
        .unwrap_or_else(|| panic!("no pid for {node} in:\n{stderr}"))
}

fn status_where(
    sub: &Subscription<msg::FleetStatus>,
    what: &str,
    timeout: Duration,
    mut pred: impl FnMut(&msg::FleetStatus) -> bool,
) -> msg::FleetStatus {
    let t0 = Instant::now();
    let mut last = None;
    while t0.elapsed() < timeout {
        while let Ok(Some((s, _))) = sub.take() {
            if pred(&s) {
                return s;
            }
            last = Some(s);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    panic!("no /fleet/status with {what} within {timeout:?}; last: {last:#?}");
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
fn a_robot_killed_mid_human_segment_is_dropped_within_1_s_and_the_others_finish() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let mut node = peer();
    let status = fleet_status(&mut node);
    let (h, out) = start(
        "robot-lost",
        &["--robots", "2", "--episodes", "1", "--time-scale", "2"],
    );
    // The first robot to get the operator loses its simulator in the middle of the segment.
    let s = status_where(&status, "a robot holding the operator", STEP, |s| {
        !s.active_robot.is_empty()
    });
    let victim = s.active_robot.clone();
    let other = if victim == "robot_0" {
        "robot_1"
    } else {
        "robot_0"
    };
    std::thread::sleep(Duration::from_millis(300));
    let sim = pid_of(&h.stderr(), &format!("{victim}/sim_robot"));
    kill(sim, Signal::SIGKILL).unwrap();
    let killed = Instant::now();
    let s = status_where(&status, "the victim dropped", STEP, |s| {
        s.active_robot != victim
            && s.dropped_robots
                .iter()
                .any(|d| d.starts_with(&format!("{victim}:")))
    });
    let dropped_after = killed.elapsed();
    assert!(
        dropped_after < Duration::from_secs(1),
        "{victim} dropped only {dropped_after:?} after its simulator died: {s:#?}"
    );
    // The other robot gets the operator and finishes.
    status_where(&status, "the other robot served", STEP, |s| {
        s.active_robot == other
    });
    let f = h.finish(STEP * 2);
    // An episode was lost to the system: status 1, with the summary and final line all the same.
    assert_eq!(f.status.code(), Some(1), "{}", f.stderr);
    assert!(
        f.stderr.contains(&format!(
            "{victim}/sim_robot exited during the run (killed by SIGKILL)"
        )),
        "{}",
        f.stderr
    );
    let line = last_json(&f.stdout);
    assert_eq!(line["episodes"], 2, "{line}");
    assert_eq!(line["successes"], 1, "{line}");
    let eps = episodes(&out);
    let outcome = |robot: &str| {
        eps.iter()
            .find(|e| e["robot"] == robot)
            .map(|e| e["outcome"].as_str().unwrap_or("").to_owned())
    };
    assert_eq!(outcome(&victim).as_deref(), Some("ROBOT_LOST"), "{eps:?}");
    assert_eq!(outcome(other).as_deref(), Some("SUCCESS"), "{eps:?}");
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn the_arm_halts_within_0_2_s_when_operator_input_stops_and_the_segment_resumes_with_it() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let mut node = peer();
    let status = fleet_status(&mut node);
    let ee: Subscription<PoseStamped> = node
        .create_subscription(
            "/robot_0/ee_pose",
            MessageTypeName::new("geometry_msgs", "PoseStamped"),
            &qos::sensor(),
        )
        .unwrap();
    let (h, out) = start(
        "operator-stops",
        &[
            "--robots",
            "1",
            "--episodes",
            "1",
            "--respawn",
            // Not under test here: a loaded CI host must not lose the robot to a stall.
            "--node-arg",
            "teleop_gate:-p",
            "--node-arg",
            "teleop_gate:robot_lost_timeout_s:=2.0",
        ],
    );
    status_where(&status, "robot_0 holding the operator", STEP, |s| {
        s.active_robot == "robot_0"
    });
    // Cut the operator's input mid-segment: as soon as it is moving the arm (the TCP has left
    // its hand-off pose by 5 mm; a whole Square insertion takes about 1.5 s, so a fixed wait
    // could miss the segment), the operator process dies (its input stops at once) and the
    // harness starts a new one (the input comes back).
    let operator = pid_of(&h.stderr(), "scripted_operator");
    let position = |p: &PoseStamped| [p.pose.position.x, p.pose.position.y, p.pose.position.z];
    // Poses queued during the TAMP motion before the grant are not the hand-off pose.
    while ee.take().ok().flatten().is_some() {}
    let t0 = Instant::now();
    let mut handoff: Option<[f64; 3]> = None;
    loop {
        assert!(
            t0.elapsed() < STEP,
            "the operator never moved the arm after the grant"
        );
        let Ok(Some((p, _))) = ee.take() else {
            std::thread::sleep(Duration::from_millis(1));
            continue;
        };
        let q = position(&p);
        let start = *handoff.get_or_insert(q);
        if (0..3)
            .map(|k| (q[k] - start[k]).powi(2))
            .sum::<f64>()
            .sqrt()
            > 5e-3
        {
            break;
        }
    }
    kill(operator, Signal::SIGKILL).unwrap();
    while ee.take().ok().flatten().is_some() {}
    let stopped = Instant::now();
    // Poses for 0.6 s: (time since the input stopped, position).
    let mut poses = Vec::new();
    while stopped.elapsed() < Duration::from_millis(600) {
        if let Ok(Some((p, _))) = ee.take() {
            poses.push((stopped.elapsed(), position(&p)));
        } else {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    assert!(poses.len() > 5, "too few ee_pose samples: {}", poses.len());
    let moved = |a: &[f64; 3], b: &[f64; 3]| {
        (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt() > 1e-4
    };
    // The first sample from which the arm stands still for two control steps.
    let halted_at = poses
        .windows(3)
        .find(|w| !moved(&w[0].1, &w[1].1) && !moved(&w[1].1, &w[2].1))
        .map(|w| w[0].0)
        .unwrap_or_else(|| panic!("the arm never stood still after the input stopped: {poses:?}"));
    eprintln!(
        "the arm stood still {halted_at:?} after operator input stopped ({} samples)",
        poses.len()
    );
    assert!(
        halted_at <= Duration::from_millis(200),
        "the arm still moved {halted_at:?} after operator input stopped"
    );
    // The input comes back (a new operator): the segment continues and the episode succeeds.
    let f = h.finish(STEP * 2);
    assert!(
        f.stderr.contains("restarted scripted_operator (pid"),
        "{}",
        f.stderr
    );
    assert!(f.status.success(), "{}: {}", f.status, f.stderr);
    let line = last_json(&f.stdout);
    assert_eq!(line["successes"], 1, "{line}");
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn a_killed_planner_gives_tamp_failures_until_it_is_back_and_the_run_carries_on() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let mut node = peer();
    let status = fleet_status(&mut node);
    // The planner is restarted 2 s after it dies; meanwhile a gate's plan request goes
    // unanswered for plan_timeout_s (1 s) and the episode is a TAMP_FAILURE.
    let (h, out) = start(
        "planner-restart",
        &[
            "--robots",
            "1",
            "--episodes",
            "5",
            "--respawn",
            "--respawn-delay-s",
            "2",
            "--time-scale",
            "3",
            "--node-arg",
            "teleop_gate:-p",
            "--node-arg",
            "teleop_gate:plan_timeout_s:=1.0",
            // Not under test here: a loaded CI host must not lose the robot to a stall.
            "--node-arg",
            "teleop_gate:-p",
            "--node-arg",
            "teleop_gate:robot_lost_timeout_s:=2.0",
        ],
    );
    // The first episode's human segment ends (the operator is released): the planner dies
    // before the next episode (reset, then plan) asks it for a plan.
    status_where(&status, "robot_0 holding the operator", STEP, |s| {
        s.active_robot == "robot_0"
    });
    status_where(&status, "robot_0 released", STEP, |s| {
        s.active_robot.is_empty()
    });
    let planner = pid_of(&h.stderr(), "tamp_planner");
    kill(planner, Signal::SIGKILL).unwrap();
    let f = h.finish(STEP * 2);
    assert!(
        f.stderr
            .contains("tamp_planner exited during the run (killed by SIGKILL)")
            && f.stderr.contains("restarted tamp_planner (pid"),
        "{}",
        f.stderr
    );
    // Every episode ended with an outcome from the gate: the first (planned before the kill)
    // and the last (after the restart) succeeded, the next ones (each ends after the 1 s plan
    // timeout: two or three fall in the 2 s the planner is down) were TAMP_FAILUREs, and none
    // was lost to the system.
    let line = last_json(&f.stdout);
    assert_eq!(line["episodes"], 5, "{line}");
    let eps = episodes(&out);
    let outcomes: Vec<&str> = eps
        .iter()
        .map(|e| e["outcome"].as_str().unwrap_or(""))
        .collect();
    assert!(
        outcomes
            .iter()
            .all(|o| *o == "SUCCESS" || *o == "TAMP_FAILURE"),
        "{outcomes:?}"
    );
    assert_eq!(outcomes[0], "SUCCESS", "{outcomes:?}");
    eprintln!("outcomes: {outcomes:?}");
    assert_eq!(outcomes[4], "SUCCESS", "{outcomes:?}");
    assert!(outcomes.contains(&"TAMP_FAILURE"), "{outcomes:?}");
    assert!(f.status.success(), "{}: {}", f.status, f.stderr);
    let _ = std::fs::remove_dir_all(out);
}

/// `joint_states` received within `window`: the count and the longest gap between two.
fn joint_states_for(sub: &Subscription<JointState>, window: Duration) -> (usize, Duration) {
    while sub.take().ok().flatten().is_some() {}
    let t0 = Instant::now();
    let (mut n, mut last, mut gap) = (0, t0, Duration::ZERO);
    while t0.elapsed() < window {
        match sub.take() {
            Ok(Some(_)) => {
                let now = Instant::now();
                gap = gap.max(now - last);
                last = now;
                n += 1;
            }
            _ => std::thread::sleep(Duration::from_millis(1)),
        }
    }
    (n, gap.max(last.elapsed()))
}

/// Issue 15: `joint_states` and the control loop never wait behind the cameras. Rendering a
/// 640×480 cloud takes the simulator about 0.2 s; with the render and write on the control
/// thread (the state before the fix, re-created to check this test: it fails with a 335 ms
/// gap against 60 ms without readers) `joint_states` stalls whenever a cloud falls due. A
/// reliable reader that stops acknowledging (a recorder stalled on a busy host, SIGSTOPped
/// here) may make a write wait up to `qos::WHEN_FULL` (100 ms); measured, rustdds' writers did
/// not block on it, and the test keeps it so. With the cameras on their own threads, the
/// longest gap with reliable readers of the cloud and both images, reading and then stopped,
/// stays within 100 ms of the gap without any camera reader, and the rate holds.
#[test]
fn joint_states_keep_their_rate_while_camera_readers_read_and_stall() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let mut node = peer();
    let js: Subscription<JointState> = node
        .create_subscription(
            "/robot_0/joint_states",
            MessageTypeName::new("sensor_msgs", "JointState"),
            &qos::sensor(),
        )
        .unwrap();
    let bins = tests::binaries::beside_harness(&harness(), &["sim_robot"]);
    let ns = ["--ros-args", "-r", "__ns:=/robot_0"];
    let sim = NodeProcess::spawn(
        "sim_robot",
        &bins.join("sim_robot"),
        &[&ns[..], &["-p", "task:=square"]].concat(),
        &[],
    );
    let t0 = Instant::now();
    while js.take().ok().flatten().is_none() {
        assert!(
            t0.elapsed() < STEP,
            "no joint_states; sim_robot:\n{}",
            sim.stderr()
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let window = Duration::from_secs(3);
    let (alone, gap_alone) = joint_states_for(&js, window);
    let mut readers: Vec<NodeProcess> = [
        ("camera/front/points", "PointCloud2"),
        ("camera/front/image_raw", "Image"),
        ("camera/wrist/image_raw", "Image"),
    ]
    .iter()
    .map(|(topic, ty)| {
        let (topic, ty) = (format!("topic:={topic}"), format!("type:={ty}"));
        NodeProcess::spawn(
            "camera_reader",
            Path::new(env!("CARGO_BIN_EXE_dds_fixture")),
            &[
                "camera-reader",
                ns[0],
                ns[1],
                ns[2],
                "-p",
                &topic,
                "-p",
                &ty,
            ],
            &[],
        )
    })
    .collect();
    for r in &mut readers {
        r.wait_for_stderr("ready: received", STEP);
    }
    let (reading, gap_reading) = joint_states_for(&js, window);
    for r in &readers {
        kill(r.pid(), Signal::SIGSTOP).unwrap();
    }
    let (stopped, gap_stopped) = joint_states_for(&js, window);
    for r in &readers {
        kill(r.pid(), Signal::SIGCONT).unwrap();
    }
    eprintln!(
        "joint_states in {window:?}: {alone} (longest gap {gap_alone:?}) without camera readers, \
         {reading} ({gap_reading:?}) with them reading, {stopped} ({gap_stopped:?}) with them stopped"
    );
    let limit = gap_alone + Duration::from_millis(100);
    for (what, n, gap) in [
        ("reading", reading, gap_reading),
        ("stopped", stopped, gap_stopped),
    ] {
        assert!(
            gap < limit,
            "a {gap:?} gap in joint_states with the camera readers {what} ({gap_alone:?} without)"
        );
        assert!(
            n * 10 >= alone * 7,
            "joint_states fell from {alone} to {n} in {window:?} with the camera readers {what}"
        );
    }
    for r in &readers {
        r.terminate();
    }
    sim.terminate();
}

/// Every node the harness started (`harness: started NAME (pid N): ...`), with its pid.
fn started_nodes(stderr: &str) -> Vec<(String, Pid)> {
    stderr
        .lines()
        .filter_map(|l| {
            let rest = l.strip_prefix("harness: started ")?;
            let (name, rest) = rest.split_once(" (pid ")?;
            let pid = rest.split(')').next()?.parse::<i32>().ok()?;
            Some((name.to_owned(), Pid::from_raw(pid)))
        })
        .collect()
}

/// A node that is stopped and continued (SIGSTOP, SIGCONT: a debugger, `kill -STOP`, a laptop
/// lid, a host under memory pressure) still receives and publishes: rustdds 0.15 ended its
/// participant's event loop on the EINTR this gives `epoll_wait`, and the node lived on deaf
/// (the queue never answered an enqueue, the episode ended HUMAN_TIMEOUT); patched in
/// `vendor/rustdds` (issue 18). Every kind of node of a recorded HITL-TAMP run (planner, queue,
/// operator, simulator, gate, recorder) is stopped and continued in turn after the first
/// episode's human segment; the next two episodes need each of them and must succeed, their
/// bags verified by the harness, and no node may have logged a failed poll.
#[test]
fn every_node_stopped_and_continued_still_receives_and_publishes() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let mut node = peer();
    let status = fleet_status(&mut node);
    tests::binaries::beside_harness(&harness(), &["recorder"]);
    let (h, out) = start(
        "stop-continue",
        &[
            "--robots",
            "1",
            "--episodes",
            "3",
            "--record",
            "--time-scale",
            "3",
            // Not under test here: a loaded CI host must not lose the robot to a stall.
            "--node-arg",
            "teleop_gate:-p",
            "--node-arg",
            "teleop_gate:robot_lost_timeout_s:=2.0",
        ],
    );
    status_where(&status, "robot_0 holding the operator", STEP, |s| {
        s.active_robot == "robot_0"
    });
    status_where(&status, "robot_0 released", STEP, |s| {
        s.active_robot.is_empty()
    });
    let nodes = started_nodes(&h.stderr());
    let kinds: Vec<&str> = nodes
        .iter()
        .map(|(n, _)| n.rsplit('/').next().unwrap_or(n))
        .collect();
    for kind in [
        "tamp_planner",
        "fleet_queue",
        "scripted_operator",
        "sim_robot",
        "teleop_gate",
        "recorder",
    ] {
        assert!(kinds.contains(&kind), "{kind} not among {nodes:?}");
    }
    for (name, pid) in &nodes {
        kill(*pid, Signal::SIGSTOP).unwrap_or_else(|e| panic!("SIGSTOP {name}: {e}"));
        std::thread::sleep(Duration::from_millis(100));
        kill(*pid, Signal::SIGCONT).unwrap_or_else(|e| panic!("SIGCONT {name}: {e}"));
    }
    let f = h.finish(STEP * 2);
    let outcomes: Vec<String> = episodes(&out)
        .iter()
        .map(|e| e["outcome"].as_str().unwrap_or("").to_owned())
        .collect();
    assert_eq!(outcomes, ["SUCCESS"; 3], "{}", f.stderr);
    assert!(f.status.success(), "{}: {}", f.status, f.stderr);
    tests::logs::assert_none_contains(&out, &["poll failed", "Failed in waiting of poll"]);
    let _ = std::fs::remove_dir_all(out);
}
