//! Issue 13 through the whole system: a policy trained by `policy_runner train` acts inside the
//! TAMP-gated loop. A tiny BC-RNN is trained on synthetic Square demos whose every action lifts
//! the hand (+z) with the gripper closed; the harness runs one POLICY episode with a
//! `policy_runner` in the robot's namespace and no operator. A peer node records the gate's
//! `segment` events, the runner's `policy/delta_twist_cmds` and what the gate commands the
//! simulator (`osc_controller/delta_twist_cmds`), and the test asserts that the POLICY segment
//! starts the runner's twist stream, that the gate forwards it (the arm is commanded upwards),
//! and that the stream stops when the segment ends.
//!
//! The test moves its thread into a private network namespace (root, as `scripts/netns-run`).
//! Needs every node built beside the harness, `policy_runner` included. Run:
//! `scripts/netns-run cargo nextest run -p tests --test harness_policy`.

use std::path::{Path, PathBuf};
use std::pin::pin;
use std::sync::mpsc;
use std::thread;
use std::time::{Duration, Instant};

use bags::npz::NpzWriter;
use futures::{select, StreamExt};
use hitl_ros::config::{init_from, NodeSpec, Startup};
use hitl_ros::qos;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::geometry_msgs::msg::TwistStamped;
use hitl_tamp_msgs::{msg, RosMessage};
use ros2_client::MessageTypeName;
use tests::process::NodeProcess;

/// The longest the whole run may take (it takes about 30 s).
const RUN: Duration = Duration::from_secs(150);
/// Square's observation: hand pose, fingers, three objects.
const OBS: [(&str, usize); 4] = [
    ("robot0_eef_pos", 3),
    ("robot0_eef_quat", 4),
    ("robot0_gripper_qpos", 2),
    ("object", 21),
];
/// Every synthetic action: lift at 0.3 of the OSC's step (0.3 m/s at 20 Hz), gripper closed
/// (an open gripper lets the nut go, which ends Square's human step at once).
const LIFT: [f32; 7] = [0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0];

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
            "policy_runner",
        ],
    )
}

/// Synthetic demos in the exporter's format: `demos` demos of `steps` steps, observations
/// drifting a little, every action [`LIFT`].
fn write_demos(path: &Path, demos: usize, steps: usize) {
    let mut w = NpzWriter::create(path).expect("create the .npz");
    let mut names = Vec::new();
    let mut attrs = serde_json::Map::new();
    for d in 0..demos {
        let g = format!("data/demo_{d}");
        for (key, dim) in OBS {
            let vals: Vec<f64> = (0..steps * dim)
                .map(|i| 0.1 * ((i * 7 + d * 13) % 17) as f64 / 17.0 + 0.3)
                .collect();
            for part in ["obs", "next_obs"] {
                w.add_f64(&format!("{g}/{part}/{key}"), &[steps, dim], &vals)
                    .expect("add obs");
            }
        }
        let acts: Vec<f32> = (0..steps).flat_map(|_| LIFT).collect();
        w.add_f32(&format!("{g}/actions"), &[steps, 7], &acts)
            .expect("add actions");
        attrs.insert(g, serde_json::json!({ "num_samples": steps }));
        names.push(format!("demo_{d}"));
    }
    let split = demos - 2;
    w.add_strings("mask/train", &names[..split]).expect("mask");
    w.add_strings("mask/valid", &names[split..]).expect("mask");
    attrs.insert(
        "data".into(),
        serde_json::json!({ "total": demos * steps, "env_args": bags::export::env_args("square") }),
    );
    w.add_file(
        "attributes.json",
        &serde_json::to_vec(&serde_json::Value::Object(attrs)).expect("JSON"),
    )
    .expect("attributes");
    w.finish().expect("finish the .npz");
}

/// What the peer saw, each with its arrival time.
#[derive(Debug, Default)]
struct Seen {
    /// POLICY segment events: (time, START/END).
    policy_segments: Vec<(Instant, u8)>,
    /// `policy/delta_twist_cmds`: (time, linear z).
    policy_twists: Vec<(Instant, f64)>,
    /// `osc_controller/delta_twist_cmds`: (time, linear z).
    osc_twists: Vec<(Instant, f64)>,
}

/// Records until `stop` says so, then sends what it saw.
fn record(stop: mpsc::Receiver<()>, ready: mpsc::Sender<()>) -> Seen {
    let spec = NodeSpec::new("policy_test_peer", "test peer");
    let Startup::Run(config) = init_from(&spec, ["--ros-args"], None, |_| unreachable!()).unwrap()
    else {
        unreachable!("no --help")
    };
    let mut node = hitl_ros::testing::create_isolated_node(&config).expect("a peer node");
    let twist = MessageTypeName::new("geometry_msgs", "TwistStamped");
    let segment = node
        .create_subscription::<msg::Segment>(
            "/robot_0/segment",
            msg::Segment::message_type_name(),
            &qos::event(),
        )
        .expect("segment");
    let policy = node
        .create_subscription::<TwistStamped>(
            "/robot_0/policy/delta_twist_cmds",
            twist.clone(),
            &qos::command(),
        )
        .expect("policy twists");
    let osc = node
        .create_subscription::<TwistStamped>(
            "/robot_0/osc_controller/delta_twist_cmds",
            twist,
            &qos::command(),
        )
        .expect("osc twists");
    let _ = ready.send(());
    let mut seen = Seen::default();
    smol::block_on(async {
        let mut segs = pin!(segment.async_stream());
        let mut pol = pin!(policy.async_stream());
        let mut oscs = pin!(osc.async_stream());
        let mut tick = StreamExt::fuse(smol::Timer::interval(Duration::from_millis(100)));
        loop {
            select! {
                m = segs.next() => if let Some(Ok((m, _))) = m {
                    if m.kind == msg::Segment::POLICY {
                        seen.policy_segments.push((Instant::now(), m.event));
                    }
                },
                m = pol.next() => if let Some(Ok((m, _))) = m {
                    seen.policy_twists.push((Instant::now(), m.twist.linear.z));
                },
                m = oscs.next() => if let Some(Ok((m, _))) = m {
                    seen.osc_twists.push((Instant::now(), m.twist.linear.z));
                },
                _ = tick.next() => if stop.try_recv().is_ok() { break },
            }
        }
    });
    seen
}

#[test]
fn a_policy_segment_starts_and_stops_the_policy_runners_twists_through_the_gate() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let bins = bin_dir();
    let dir = std::env::temp_dir().join(format!("harness-policy-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    let data = dir.join("demos.npz");
    write_demos(&data, 10, 30);

    // A tiny model, trained for real by the CLI.
    let ckpt_dir = dir.join("train");
    let (data_s, ckpt_s) = (data.display().to_string(), ckpt_dir.display().to_string());
    let train = NodeProcess::spawn(
        "policy_runner train",
        &bins.join("policy_runner"),
        &[
            "train",
            "--data",
            &data_s,
            "--task",
            "square",
            "--out",
            &ckpt_s,
            "--seed",
            "1",
            "--steps",
            "300",
            "--batch",
            "8",
            "--hidden",
            "16",
            "--layers",
            "1",
            "--modes",
            "2",
            // Every action of these demos is constant: learn them anyway, so that the network,
            // not the held values, produces the twists this test follows.
            "--learn-constant-actions",
            "--ckpt-every",
            "300",
            "--threads",
            "1",
        ],
        &[],
    )
    .finish(Duration::from_secs(120));
    assert!(train.status.success(), "training failed: {}", train.stderr);
    let ckpt = ckpt_dir.join("last.safetensors");
    assert!(ckpt.is_file(), "no {}: {}", ckpt.display(), train.stderr);

    let (stop_tx, stop_rx) = mpsc::channel();
    let (ready_tx, ready_rx) = mpsc::channel();
    let peer = thread::spawn(move || record(stop_rx, ready_tx));
    ready_rx
        .recv_timeout(Duration::from_secs(20))
        .expect("the peer is up");

    let out = dir.join("run");
    let (out_s, bins_s, ckpt_s) = (
        out.display().to_string(),
        bins.display().to_string(),
        ckpt.display().to_string(),
    );
    let args = [
        "--task",
        "square",
        "--robots",
        "1",
        "--episodes",
        "1",
        "--seed",
        "7",
        "--mode",
        "policy",
        "--policy",
        &ckpt_s,
        "--time-scale",
        "2",
        "--time-limit-s",
        "60",
        // The policy only lifts the hand: let its segment end soon.
        "--node-arg",
        "teleop_gate:-p",
        "--node-arg",
        "teleop_gate:policy_timeout_s:=3.0",
        // Not under test here: a loaded CI host must not lose the robot to a stall.
        "--node-arg",
        "teleop_gate:-p",
        "--node-arg",
        "teleop_gate:robot_lost_timeout_s:=2.0",
        "--out",
        &out_s,
        "--bin-dir",
        &bins_s,
    ];
    let f = NodeProcess::spawn("harness", &harness(), &args, &[]).finish(RUN);
    let _ = stop_tx.send(());
    let seen = peer.join().expect("the peer thread");
    assert!(f.status.success(), "{}: {}", f.status, f.stderr);
    assert!(
        f.stderr
            .contains("policy_runner --ros-args -r __ns:=/robot_0 -p checkpoint:="),
        "{}",
        f.stderr
    );
    assert!(
        !f.stderr.contains("scripted_operator --ros-args"),
        "no operator in POLICY mode: {}",
        f.stderr
    );
    let line: serde_json::Value =
        serde_json::from_str(f.stdout.last().expect("the final line")).expect("JSON");
    assert_eq!(line["episodes"], 1, "{line}");
    assert_eq!(line["tamp_failures"], 0, "{line}");
    assert_eq!(line["valid_episodes"], 1, "{line}");

    let runner = std::fs::read_to_string(out.join("logs/robot_0_policy_runner.log"))
        .expect("the runner's log");
    assert!(runner.contains("policy acting"), "{runner}");

    // The segment's START and END, as the peer saw them.
    let start = seen
        .policy_segments
        .iter()
        .find(|(_, e)| *e == msg::Segment::START)
        .map(|(t, _)| *t)
        .unwrap_or_else(|| panic!("no POLICY START seen: {seen:?}\n{runner}"));
    let end = seen
        .policy_segments
        .iter()
        .find(|(_, e)| *e == msg::Segment::END)
        .map(|(t, _)| *t)
        .unwrap_or_else(|| panic!("no POLICY END seen: {seen:?}\n{runner}"));
    let lifts_in = |v: &[(Instant, f64)], a: Instant, b: Instant| {
        v.iter()
            .filter(|(t, z)| *t >= a && *t <= b && *z > 0.1)
            .count()
    };
    // Before the segment: nothing from the runner.
    assert!(
        seen.policy_twists.iter().all(|(t, _)| *t >= start),
        "policy twists before the POLICY segment: {seen:?}"
    );
    // During it: the runner lifts at the control rate (3 s of policy time at time scale 2)...
    let during = lifts_in(&seen.policy_twists, start, end);
    assert!(
        during >= 20,
        "{during} lifting policy twists in the segment: {seen:?}\n{runner}"
    );
    // ... and the gate commands the arm with it.
    let commanded = lifts_in(&seen.osc_twists, start, end + Duration::from_millis(200));
    assert!(
        commanded >= 10,
        "{commanded} lifting OSC commands: {seen:?}"
    );
    // After it (allowing for messages in flight): silence but the one stop.
    let late: Vec<_> = seen
        .policy_twists
        .iter()
        .filter(|(t, z)| *t > end + Duration::from_millis(500) && *z != 0.0)
        .collect();
    assert!(
        late.is_empty(),
        "policy twists after the segment ended: {late:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
