//! `harness`: the project's main job, without a launch system. It starts, as separate
//! processes with `--ros-args` exactly as `ros2 run` would, the planner (`tamp_planner`), the
//! fleet queue (`fleet_queue`), N simulated robots (`sim_robot` in `/robot_i`, seeds S + i) each
//! with its gate (`teleop_gate` in `/robot_i`) and, with `--record`, its recorder (`bags`
//! `recorder`), and the scripted operator (`sim_robot` `scripted_operator`); waits until every
//! node is up; sends `run_episode` goals (hitl_tamp_msgs/action/RunEpisode) until each robot has
//! done E episodes, with a live progress line; prints a readable summary (with the paper's
//! fleet-size rule and the fleet_sim DES prediction beside what was measured) and, as the last
//! stdout line, one JSON object; and stops every node cleanly.
//!
//! Supervision: every node runs in its own process group with a parent-death signal
//! (`setpriv --pdeathsig KILL`), so nothing outlives the harness, even when it is killed; on
//! Ctrl-C/SIGTERM the running goals are cancelled and the nodes are stopped with SIGINT, then
//! SIGTERM, then SIGKILL; a node that exits during the run is reported with the end of its log
//! (`--respawn` restarts it; otherwise a robot whose simulator or gate died is retired and a
//! shared node's death ends the run).
//!
//! It opens DDS, so it refuses to run outside a loopback-only network namespace: run it with
//! `tests/harness` (which uses `scripts/netns-run`). See `tests/README.md` and `--help`.

mod hosts;
mod options;
mod procstat;
mod report;
mod supervisor;

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::pin::pin;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result};
use futures::{FutureExt, StreamExt};
use hitl_ros::config::{init_from, NodeSpec, Startup};
use hitl_ros::node::RosNode;
use hitl_ros::qos;
use hitl_tamp_msgs::action::{RunEpisode, RunEpisodeFeedback, RunEpisodeGoal, RunEpisodeResult};
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::{
    geometry_msgs::msg::TwistStamped, sensor_msgs::msg::JointState,
};
use hitl_tamp_msgs::{msg, srv, RosAction, RosMessage, RosService};
use nix::sys::signal::{SigSet, Signal};
use ros2_client::action::ActionClient;
use ros2_client::{Client, MessageTypeName, Subscription};

use options::{Binaries, Command, Mode, Options, ROLES};
use report::{EpisodeRecord, Outcome};
use supervisor::{describe_status, log_tail, NodeCommand, Supervisor};

type EpisodeClient = ActionClient<RunEpisodeGoal, RunEpisodeResult, RunEpisodeFeedback>;

/// Exit statuses.
const EXIT_FAILED: u8 = 1;
const EXIT_USAGE: u8 = 2;
const EXIT_INTERRUPTED: u8 = 130;

/// A node that keeps dying is not restarted more often than this.
const MAX_RESTARTS: u32 = 5;
/// How long a sent goal may wait for the gate's answer.
const GOAL_ANSWER_TIMEOUT: Duration = Duration::from_secs(30);
/// How long after an episode's result its recorder may take to close the bag.
const BAG_CLOSE_TIMEOUT: Duration = Duration::from_secs(15);
/// How long a goal waits for its robot's (restarted) recorder to be up before it is not sent.
const RECORDER_READY_TIMEOUT: Duration = Duration::from_secs(30);
/// Grace period of each shutdown step (SIGINT, SIGTERM).
const SHUTDOWN_GRACE: Duration = Duration::from_secs(5);

/// The package and executable of a role, as `ros2 run <package> <executable>` names them.
fn package_of(role: &str) -> (&'static str, &'static str) {
    match role {
        "tamp_planner" => ("tamp_planner", "tamp_planner"),
        "fleet_queue" => ("fleet_queue", "fleet_queue"),
        "sim_robot" => ("sim_robot", "sim_robot"),
        "perception" => ("perception", "perception"),
        "teleop_gate" => ("teleop_gate", "teleop_gate"),
        "recorder" => ("bags", "recorder"),
        "hitl_bags" => ("bags", "hitl_bags"),
        "scripted_operator" => ("sim_robot", "scripted_operator"),
        "operator_app" => ("operator_app", "operator_app"),
        "policy_runner" => ("policy_runner", "policy_runner"),
        other => unreachable!("no role {other}"),
    }
}

fn executable(binaries: &Binaries, role: &str) -> PathBuf {
    let (package, exe) = package_of(role);
    match binaries {
        Binaries::Dir(dir) => dir.join(exe),
        Binaries::Install(prefix) => prefix.join(package).join("lib").join(package).join(exe),
    }
}

fn default_binaries() -> Result<Binaries> {
    let me = std::env::current_exe().context("the harness's own path")?;
    Ok(Binaries::Dir(
        me.parent()
            .context("the harness's directory")?
            .to_path_buf(),
    ))
}

/// Why the run stops early.
#[derive(Debug, Clone, PartialEq)]
enum Stop {
    Interrupted,
    Fatal(String),
}

/// What the concurrent parts of the run share (one thread: a RefCell).
struct State {
    stop: Option<Stop>,
    /// Per robot: no more goals (its simulator or gate died and is not restarted).
    retired: Vec<bool>,
    /// Per robot: how often its gate died (a goal in flight when it changes is abandoned).
    gate_deaths: Vec<u32>,
    /// Per robot, with `--record`: how often its recorder died (a goal in flight when it
    /// changes is cancelled and counted RECORDING_FAILED: decision 0010).
    recorder_deaths: Vec<u32>,
    /// Per robot, with `--record`: its recorder process runs and has opened its readers
    /// (`… up:` in its log); no goal is sent while it is not.
    recorder_ready: Vec<bool>,
    records: Vec<EpisodeRecord>,
    /// Goals in flight, for the progress line.
    in_flight: usize,
    status: Option<msg::FleetStatus>,
    status_at: Option<Instant>,
    first_goal: Option<(Instant, f64)>,
    /// When the nodes were up and the goals began (the soak's clock).
    t_start: Instant,
    last_result: Option<Instant>,
    notes: Vec<String>,
}

impl State {
    /// Episodes that ended with an outcome of the gate other than a TAMP failure or a loss to
    /// the system: the rollouts the paper's policy success rate counts.
    fn valid_episodes(&self) -> usize {
        self.records
            .iter()
            .filter(|r| r.outcome.is_valid_rollout())
            .count()
    }
}

fn ty(package: &str, name: &str) -> MessageTypeName {
    MessageTypeName::new(package, name)
}

fn harness_node() -> Result<RosNode> {
    let spec = NodeSpec::new(
        "harness",
        "The HITL-TAMP harness (action client, supervisor).",
    );
    let domain = std::env::var("ROS_DOMAIN_ID").ok();
    let Startup::Run(config) = init_from(&spec, ["--ros-args"], domain.as_deref(), |p| {
        std::fs::read_to_string(p)
    })?
    else {
        unreachable!("no --help");
    };
    Ok(hitl_ros::testing::create_isolated_node(&config)?)
}

fn node_commands(o: &Options, binaries: &Binaries, out: &Path, record: bool) -> Vec<NodeCommand> {
    let bags = out.join("bags").display().to_string();
    let mut list = Vec::new();
    let mut add = |role: &'static str, robot: Option<u32>, mut args: Vec<String>| {
        if !o.starts(role) {
            return;
        }
        args.extend(o.extra_args(role));
        let mut all = vec!["--ros-args".to_owned()];
        all.extend(args);
        list.push(NodeCommand {
            role,
            robot,
            program: executable(binaries, role),
            args: all,
            host: o.hosts.then(|| hosts::host_of(role, robot)),
        });
    };
    let s = |v: &str| v.to_owned();
    add(
        "tamp_planner",
        None,
        vec![s("-r"), s("__node:=tamp_planner")],
    );
    add("fleet_queue", None, vec![s("-r"), s("__node:=fleet_queue")]);
    for i in 0..o.robots {
        let ns = format!("__ns:=/robot_{i}");
        add(
            "sim_robot",
            Some(i),
            vec![
                s("-r"),
                ns.clone(),
                s("-p"),
                format!("task:={}", o.task),
                s("-p"),
                format!("seed:={}", u64::from(o.seed) + u64::from(i)),
                s("-p"),
                format!("time_scale:={:?}", o.time_scale),
                // Decision 0005: with a time scale only one simulator publishes /clock.
                s("-p"),
                format!("publish_clock:={}", i == 0),
                s("-p"),
                format!("noise_level:={}", o.noise_level),
            ],
        );
        // Issue 7: pose estimates from the simulator's front camera (`camera/front/points`);
        // its default camera position is sim_robot's front camera.
        add(
            "perception",
            Some(i),
            vec![s("-r"), ns.clone(), s("-p"), format!("task:={}", o.task)],
        );
        add(
            "teleop_gate",
            Some(i),
            vec![
                s("-r"),
                ns.clone(),
                s("-p"),
                format!("bag_root:={bags}"),
                s("-p"),
                format!("observation_source:={}", o.observation.name()),
                s("-p"),
                format!("noise_level:={}", o.noise_level),
            ],
        );
        if let (true, Some(ckpt)) = (o.starts("policy_runner"), &o.policy) {
            // Its sampling seed differs per robot, as the simulators' seeds do.
            add(
                "policy_runner",
                Some(i),
                vec![
                    s("-r"),
                    ns.clone(),
                    s("-p"),
                    format!("checkpoint:={}", absolute(ckpt).display()),
                    s("-p"),
                    format!("task:={}", o.task),
                    s("-p"),
                    format!("seed:={}", u64::from(o.seed) + u64::from(i)),
                ],
            );
        }
        if record {
            add(
                "recorder",
                Some(i),
                vec![s("-r"), ns, s("-p"), format!("out_dir:={bags}")],
            );
        }
    }
    add(
        "scripted_operator",
        None,
        vec![
            s("-r"),
            s("__node:=scripted_operator"),
            s("-p"),
            format!("seed:={}", o.seed),
        ],
    );
    // `--operator app`: a person on the phone page instead (issue 14).
    add(
        "operator_app",
        None,
        vec![s("-r"), s("__node:=operator_app")],
    );
    list
}

/// Shows the phone page's URL and QR code, which operator_app printed at start-up (its stdout,
/// in its log), on the harness's stderr.
fn print_operator_url(log: &Path) {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<&str> = text
        .lines()
        .skip_while(|l| !l.starts_with("operator_app: open "))
        .collect();
    let end = lines
        .iter()
        .position(|l| l.starts_with("operator_app: certificate"))
        .map_or(lines.len(), |i| i + 1);
    if lines.is_empty() {
        eprintln!(
            "harness: operator_app is up; its URL is in {}",
            log.display()
        );
        return;
    }
    eprintln!("harness: the operator's phone page (scan the code, or open the URL):");
    for l in &lines[..end] {
        eprintln!("{l}");
    }
}

/// `path` made absolute against the working directory (nodes get paths that do not depend on
/// where they run).
fn absolute(path: &Path) -> PathBuf {
    std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf())
}

/// What the startup wait watches.
struct Probes {
    status: Subscription<msg::FleetStatus>,
    heartbeat: Subscription<msg::RobotStatus>,
    joint_states: Vec<Subscription<JointState>>,
    estimated: Vec<Subscription<msg::ObjectStateArray>>,
    operator: Subscription<TwistStamped>,
    policy: Vec<Subscription<TwistStamped>>,
    planner: Client<srv::PlanTampRequest, srv::PlanTampResponse>,
    /// Per recorded robot: a writer on its `episode` topic (never written), matched once the
    /// recorder's episode reader exists.
    episode: Vec<(u32, ros2_client::Publisher<msg::EpisodeEvent>)>,
}

fn action_ready(client: &EpisodeClient, node: &RosNode) -> bool {
    let n = node.node();
    client
        .goal_client()
        .wait_for_service(n)
        .now_or_never()
        .is_some()
        && client
            .result_client()
            .wait_for_service(n)
            .now_or_never()
            .is_some()
        && client
            .cancel_client()
            .wait_for_service(n)
            .now_or_never()
            .is_some()
}

/// Waits until every started node answers. Returns what is still missing on timeout or the
/// report of a node that died meanwhile.
fn wait_until_up(
    o: &Options,
    node: &mut RosNode,
    sup: &mut Supervisor,
    clients: &[EpisodeClient],
    interrupted: &AtomicBool,
) -> Result<(), String> {
    let sensor = qos::sensor();
    let recorded: Vec<u32> = sup
        .nodes
        .iter()
        .filter(|n| n.command.role == "recorder")
        .filter_map(|n| n.command.robot)
        .collect();
    let probes = (|| -> Result<Probes> {
        Ok(Probes {
            status: node.create_subscription(
                "/fleet/status",
                msg::FleetStatus::message_type_name(),
                &qos::latched(),
            )?,
            heartbeat: node.create_subscription(
                "/fleet/heartbeat",
                msg::RobotStatus::message_type_name(),
                &sensor,
            )?,
            joint_states: (0..o.robots)
                .map(|i| {
                    node.create_subscription(
                        &format!("/robot_{i}/joint_states"),
                        ty("sensor_msgs", "JointState"),
                        &sensor,
                    )
                })
                .collect::<Result<_, _>>()?,
            estimated: (0..o.robots)
                .filter(|_| o.starts("perception"))
                .map(|i| {
                    node.create_subscription(
                        &format!("/robot_{i}/objects/estimated"),
                        msg::ObjectStateArray::message_type_name(),
                        &sensor,
                    )
                })
                .collect::<Result<_, _>>()?,
            operator: node.create_subscription(
                "/operator/delta_twist_cmds",
                ty("geometry_msgs", "TwistStamped"),
                &qos::command(),
            )?,
            policy: (0..o.robots)
                .filter(|_| o.starts("policy_runner"))
                .map(|i| {
                    node.create_subscription(
                        &format!("/robot_{i}/policy/delta_twist_cmds"),
                        ty("geometry_msgs", "TwistStamped"),
                        &qos::command(),
                    )
                })
                .collect::<Result<_, _>>()?,
            planner: node.create_client(
                "/plan_tamp",
                &srv::PlanTamp::service_type_name(),
                &qos::service(),
            )?,
            episode: recorded
                .iter()
                .map(|&i| {
                    node.create_publisher(
                        &format!("/robot_{i}/episode"),
                        msg::EpisodeEvent::message_type_name(),
                        &qos::event(),
                    )
                    .map(|p| (i, p))
                })
                .collect::<Result<_, _>>()?,
        })
    })()
    .map_err(|e| format!("cannot open the startup probes: {e:#}"))?;
    // Every item to wait for, by name; removed when seen.
    let mut pending: BTreeMap<String, ()> = BTreeMap::new();
    let mut want = |role: &str, what: String| {
        if o.starts(role) {
            pending.insert(what, ());
        }
    };
    want("fleet_queue", "fleet_queue: /fleet/status".to_owned());
    want("tamp_planner", "tamp_planner: /plan_tamp".to_owned());
    want(
        "scripted_operator",
        "scripted_operator: /operator/delta_twist_cmds".to_owned(),
    );
    want(
        "operator_app",
        "operator_app: /operator/delta_twist_cmds".to_owned(),
    );
    for i in 0..o.robots {
        want("sim_robot", format!("robot_{i}/sim_robot: joint_states"));
        // A first estimate: the simulator's clouds reach perception and it sees the table.
        want(
            "perception",
            format!("robot_{i}/perception: objects/estimated"),
        );
        want(
            "teleop_gate",
            format!("robot_{i}/teleop_gate: /fleet/heartbeat"),
        );
        want(
            "policy_runner",
            format!("robot_{i}/policy_runner: policy/delta_twist_cmds"),
        );
        want("teleop_gate", format!("robot_{i}/teleop_gate: run_episode"));
    }
    // Issue 15: a recorder is up once its `episode` reader is matched (it then receives every
    // START and END, transient-local, from the gate).
    for &i in &recorded {
        pending.insert(format!("robot_{i}/recorder: episode subscription"), ());
    }
    let total = pending.len();
    let t0 = Instant::now();
    let deadline = Duration::from_secs_f64(o.startup_timeout_s);
    let mut last_report = Instant::now();
    while !pending.is_empty() {
        if interrupted.load(Ordering::SeqCst) {
            return Err("interrupted".to_owned());
        }
        if let Some(exit) = sup.poll().into_iter().next() {
            return Err(format!(
                "{} exited during startup ({}); its log ({}) ends:\n{}",
                exit.name,
                describe_status(exit.status),
                exit.log.display(),
                log_tail(&exit.log, 15)
            ));
        }
        if t0.elapsed() > deadline {
            return Err(format!(
                "not up within {:.0} s: {}",
                deadline.as_secs_f64(),
                pending.keys().cloned().collect::<Vec<_>>().join(", ")
            ));
        }
        let n = node.node();
        let mut seen = Vec::new();
        if probes.status.take().ok().flatten().is_some() {
            seen.push("fleet_queue: /fleet/status".to_owned());
        }
        while let Ok(Some((hb, _))) = probes.heartbeat.take() {
            seen.push(format!("{}/teleop_gate: /fleet/heartbeat", hb.robot));
        }
        for (i, js) in probes.joint_states.iter().enumerate() {
            if js.take().ok().flatten().is_some() {
                seen.push(format!("robot_{i}/sim_robot: joint_states"));
            }
        }
        for (i, e) in probes.estimated.iter().enumerate() {
            if e.take().ok().flatten().is_some() {
                seen.push(format!("robot_{i}/perception: objects/estimated"));
            }
        }
        if probes.operator.get_publisher_count(n) > 0 {
            seen.push("scripted_operator: /operator/delta_twist_cmds".to_owned());
            seen.push("operator_app: /operator/delta_twist_cmds".to_owned());
        }
        for (i, p) in probes.policy.iter().enumerate() {
            if p.get_publisher_count(n) > 0 {
                seen.push(format!("robot_{i}/policy_runner: policy/delta_twist_cmds"));
            }
        }
        for (i, w) in &probes.episode {
            if w.get_subscription_count(n) > 0 {
                seen.push(format!("robot_{i}/recorder: episode subscription"));
            }
        }
        if probes.planner.wait_for_service(n).now_or_never().is_some() {
            seen.push("tamp_planner: /plan_tamp".to_owned());
        }
        for (i, c) in clients.iter().enumerate() {
            let key = format!("robot_{i}/teleop_gate: run_episode");
            if pending.contains_key(&key) && action_ready(c, node) {
                seen.push(key);
            }
        }
        for s in seen {
            pending.remove(&s);
        }
        if last_report.elapsed() > Duration::from_secs(10) && !pending.is_empty() {
            eprintln!(
                "harness: waiting for {} of {total}: {}",
                pending.len(),
                pending.keys().cloned().collect::<Vec<_>>().join(", ")
            );
            last_report = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    eprintln!(
        "harness: all {} node(s) up after {:.1} s",
        sup.nodes.len(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Handles nodes that exited: report, restart or retire, or end the run.
fn supervise(o: &Options, sup: &mut Supervisor, state: &RefCell<State>) {
    if state.borrow().stop.is_none() {
        for (name, e) in sup.restart_due() {
            state.borrow_mut().stop = Some(Stop::Fatal(format!("restarting {name} failed: {e}")));
        }
    }
    for exit in sup.poll() {
        let (role, robot, restarts) = {
            let n = &sup.nodes[exit.index];
            (n.command.role, n.command.robot, n.restarts)
        };
        let mut st = state.borrow_mut();
        if st.stop.is_some() {
            continue;
        }
        let report = format!(
            "{} exited during the run ({}) after {:.1} s",
            exit.name,
            describe_status(exit.status),
            exit.uptime.as_secs_f64()
        );
        eprintln!(
            "\nharness: {report}; its log ({}) ends:\n{}",
            exit.log.display(),
            log_tail(&exit.log, 15)
        );
        if let (Some(i), "teleop_gate") = (robot, role) {
            st.gate_deaths[i as usize] += 1;
        }
        if let (Some(i), "recorder") = (robot, role) {
            st.recorder_deaths[i as usize] += 1;
            st.recorder_ready[i as usize] = false;
        }
        if o.respawn && restarts < MAX_RESTARTS {
            st.notes.push(format!("{report}; restarted (--respawn)"));
            if o.respawn_delay_s > 0.0 {
                eprintln!(
                    "harness: restarting {} in {} s (--respawn-delay-s)",
                    exit.name, o.respawn_delay_s
                );
            }
            sup.schedule_restart(
                exit.index,
                Instant::now() + Duration::from_secs_f64(o.respawn_delay_s),
            );
            continue;
        }
        match (robot, role) {
            (Some(i), "recorder") => {
                // Its demos could not be recorded (decision 0010): no more goals.
                st.retired[i as usize] = true;
                st.notes.push(format!(
                    "{report}; robot_{i} gets no more goals (its episodes cannot be recorded)"
                ));
            }
            (Some(i), _) => {
                st.retired[i as usize] = true;
                st.notes
                    .push(format!("{report}; robot_{i} gets no more goals"));
            }
            (None, _) => {
                st.notes.push(report.clone());
                st.stop = Some(Stop::Fatal(format!(
                    "{report}; the run cannot go on without it (use --respawn to restart it)"
                )));
            }
        }
    }
}

/// Robot `i`'s episodes lost to the system since its last other outcome.
fn lost_in_a_row(records: &[EpisodeRecord], i: u32) -> u32 {
    let n = records
        .iter()
        .rev()
        .filter(|r| r.robot == i)
        .take_while(|r| r.outcome.is_system_failure())
        .count();
    u32::try_from(n).unwrap_or(u32::MAX)
}

/// Marks a (re)started recorder ready once its log says it is up (one `… up: robot` line per
/// start).
fn watch_recorders(sup: &Supervisor, state: &RefCell<State>) {
    for n in &sup.nodes {
        let (Some(i), "recorder") = (n.command.robot, n.command.role) else {
            continue;
        };
        if state.borrow().recorder_ready[i as usize] {
            continue;
        }
        let ups = std::fs::read_to_string(&n.log)
            .map(|t| t.matches(" up: robot").count())
            .unwrap_or(0);
        if ups > n.restarts as usize {
            state.borrow_mut().recorder_ready[i as usize] = true;
        }
    }
}

/// The newest of `base` and the `base-N` directories a recorder makes when `base` exists.
fn newest_bag_dir(base: &Path) -> Option<PathBuf> {
    let name = base.file_name()?.to_string_lossy().into_owned();
    let parent = base.parent()?;
    std::fs::read_dir(parent)
        .ok()?
        .flatten()
        .filter(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            n == name
                || n.strip_prefix(&format!("{name}-"))
                    .is_some_and(|k| k.parse::<u32>().is_ok())
        })
        .filter_map(|e| Some((e.metadata().ok()?.modified().ok()?, e.path())))
        .max()
        .map(|(_, p)| p)
}

/// Issue 15: waits for the recorder to close the episode's bag, then verifies it with
/// `hitl_bags info --verify --json` (chunk CRCs, channels, counts against metadata.yaml) and
/// checks that it is this episode's (seed), holds its START and END (`episode` topic) and
/// the gate's outcome, and was not repaired. `Err` says why the demo is not there.
async fn verify_recording(
    hitl_bags: &Path,
    res: &RunEpisodeResult,
    seed: u32,
) -> Result<(), String> {
    let base = PathBuf::from(&res.bag_path);
    let t0 = Instant::now();
    let dir = loop {
        let newest = newest_bag_dir(&base);
        if let Some(d) = newest
            .as_ref()
            .filter(|d| d.join("metadata.yaml").is_file())
        {
            break d.clone();
        }
        if t0.elapsed() > BAG_CLOSE_TIMEOUT {
            return Err(match newest {
                None => format!("no bag at {}", base.display()),
                Some(d) => format!(
                    "bag {} unfinished: no metadata.yaml {} s after the episode ended (its \
                     recorder died or is stuck)",
                    d.display(),
                    BAG_CLOSE_TIMEOUT.as_secs()
                ),
            });
        }
        smol::Timer::after(Duration::from_millis(100)).await;
    };
    let out = smol::process::Command::new(hitl_bags)
        .args(["info", "--verify", "--json"])
        .arg(&dir)
        .output()
        .await
        .map_err(|e| format!("cannot run {}: {e}", hitl_bags.display()))?;
    if !out.status.success() {
        return Err(format!(
            "bag {} fails verification: {}",
            dir.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    let info: serde_json::Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| format!("hitl_bags info gave no JSON: {e}"))?;
    let info = &info[0];
    let custom = &info["custom_data"];
    let text = |k: &str| custom[k].as_str().unwrap_or("").to_owned();
    if !text("repaired").is_empty() {
        return Err(format!(
            "bag {} was repaired ({}): incomplete",
            dir.display(),
            text("repair_note")
        ));
    }
    if text("seed") != seed.to_string() {
        return Err(format!(
            "bag {} is of another episode (seed {:?}, this one {seed})",
            dir.display(),
            text("seed")
        ));
    }
    let gate = Outcome::Gate(res.outcome).name();
    if text("outcome") != gate {
        return Err(format!(
            "bag {} records outcome {:?}, the gate reported {gate}",
            dir.display(),
            text("outcome")
        ));
    }
    let events = info["topics"]
        .as_array()
        .into_iter()
        .flatten()
        .find(|t| t["name"].as_str().is_some_and(|n| n.ends_with("/episode")))
        .and_then(|t| t["message_count"].as_u64())
        .unwrap_or(0);
    if events != 2 {
        return Err(format!(
            "bag {} holds {events} episode events, not its START and END",
            dir.display()
        ));
    }
    Ok(())
}

fn progress_line(o: &Options, state: &State, t0: Instant) -> String {
    let done = state
        .records
        .iter()
        .filter(|r| r.outcome != Outcome::Interrupted)
        .count();
    let count =
        |f: &dyn Fn(&Outcome) -> bool| state.records.iter().filter(|r| f(&r.outcome)).count();
    let ok = count(&|x| *x == Outcome::Gate(RunEpisodeResult::SUCCESS));
    let tamp = count(&|x| *x == Outcome::Gate(RunEpisodeResult::TAMP_FAILURE));
    let human = count(&Outcome::is_human_failure);
    let lost = count(&Outcome::is_system_failure);
    let (active, queue, busy) = match &state.status {
        Some(s) => (
            if s.active_robot.is_empty() {
                "-".to_owned()
            } else {
                s.active_robot.clone()
            },
            s.queue.len(),
            match state.first_goal {
                Some((t, b)) if t.elapsed().as_secs_f64() > 0.5 => {
                    100.0 * (s.operator_busy_s - b) / t.elapsed().as_secs_f64()
                }
                _ => 0.0,
            },
        ),
        None => ("?".to_owned(), 0, 0.0),
    };
    let of = match o.minutes {
        Some(m) => format!(
            " (soak: {:.1} of {m} min)",
            state.t_start.elapsed().as_secs_f64() / 60.0
        ),
        None => format!("/{}", u64::from(o.robots) * u64::from(o.episodes)),
    };
    format!(
        "[{:7.1} s] {done}{of} episodes, {} running: {ok} ok, {tamp} TAMP fail, {human} human fail, {lost} lost | operator on {active}, queue {queue}, busy {busy:.0}%",
        t0.elapsed().as_secs_f64(),
        state.in_flight,
    )
}

/// Runs robot `i`'s episodes.
async fn robot_episodes(
    i: u32,
    o: &Options,
    record: bool,
    node: &RosNode,
    client: &EpisodeClient,
    state: &RefCell<State>,
    episodes_log: &RefCell<File>,
) {
    let stopped = || {
        let st = state.borrow();
        st.stop.is_some() || st.retired[i as usize]
    };
    let mut rejected_in_a_row = 0;
    let mut k = 0;
    let hitl_bags = match &o.binaries {
        Some(b) => executable(b, "hitl_bags"),
        None => default_binaries().map_or_else(
            |_| PathBuf::from("hitl_bags"),
            |b| executable(&b, "hitl_bags"),
        ),
    };
    // `--until-valid N`: goals go out while the valid episodes so far plus those in flight are
    // short of N (so the run ends with N, not more), at most 2 N per robot.
    let soak_end = o
        .minutes
        .map(|m| state.borrow().t_start + Duration::from_secs_f64(m * 60.0));
    let more = |k: u32| match (soak_end, o.until_valid) {
        (Some(end), _) => Instant::now() < end,
        (None, None) => k < o.episodes,
        (None, Some(n)) => {
            let st = state.borrow();
            k < n.saturating_mul(2) && st.valid_episodes() + st.in_flight < n as usize
        }
    };
    while more(k) {
        if stopped() {
            return;
        }
        // Issue 15: after episodes lost to the system (ROBOT_LOST on a starved host), wait
        // before the next goal, 1 s doubling to 16 s, instead of spending the robot's
        // remaining goals in a burst.
        let lost = lost_in_a_row(&state.borrow().records, i);
        if lost > 0 {
            let wait = Instant::now();
            let backoff = Duration::from_secs(1 << (lost - 1).min(4));
            while wait.elapsed() < backoff {
                if stopped() {
                    return;
                }
                smol::Timer::after(Duration::from_millis(100)).await;
            }
        }
        // After a gate restart, wait for its action server again.
        while !action_ready(client, node) {
            if stopped() {
                return;
            }
            smol::Timer::after(Duration::from_millis(100)).await;
        }
        if record {
            // Issue 15: no goal while the robot's recorder is not up (a restarted one: until
            // its log says so).
            let wait = Instant::now();
            while !state.borrow().recorder_ready[i as usize] {
                if stopped() {
                    return;
                }
                if wait.elapsed() > RECORDER_READY_TIMEOUT {
                    let mut st = state.borrow_mut();
                    st.retired[i as usize] = true;
                    st.notes.push(format!(
                        "robot_{i}'s recorder not up {} s after a restart; it gets no more goals",
                        RECORDER_READY_TIMEOUT.as_secs()
                    ));
                    return;
                }
                smol::Timer::after(Duration::from_millis(100)).await;
            }
        }
        let seed = o.seed.wrapping_add(i.wrapping_mul(10_000)).wrapping_add(k);
        let goal = RunEpisodeGoal {
            task: o.task.clone(),
            seed,
            mode: match o.mode {
                Mode::Hitl => RunEpisodeGoal::HUMAN,
                Mode::Conventional => RunEpisodeGoal::FULL_TELEOP,
                Mode::Policy => RunEpisodeGoal::POLICY,
                Mode::FullPolicy => RunEpisodeGoal::FULL_POLICY,
            },
            time_limit_s: o.time_limit_s,
            record,
        };
        let deaths = state.borrow().gate_deaths[i as usize];
        let recorder_deaths = state.borrow().recorder_deaths[i as usize];
        let sent = Instant::now();
        {
            let mut st = state.borrow_mut();
            if st.first_goal.is_none() {
                let busy = st.status.as_ref().map_or(0.0, |s| s.operator_busy_s);
                st.first_goal = Some((sent, busy));
            }
            st.in_flight += 1;
        }
        let finish = |outcome: Outcome, result: RunEpisodeResult| {
            let rec = EpisodeRecord {
                robot: i,
                index: k,
                seed,
                outcome,
                result,
                wall_s: sent.elapsed().as_secs_f64(),
            };
            let line = rec.to_json().to_string();
            let _ = writeln!(episodes_log.borrow_mut(), "{line}");
            let mut st = state.borrow_mut();
            st.in_flight -= 1;
            if rec.outcome != Outcome::Interrupted {
                st.last_result = Some(Instant::now());
            }
            st.records.push(rec);
        };
        let answer = futures::select! {
            a = client.async_send_goal(goal).fuse() => Some(a),
            _ = FutureExt::fuse(smol::Timer::after(GOAL_ANSWER_TIMEOUT)) => None,
        };
        let (goal_id, accepted) = match answer {
            Some(Ok((id, resp))) => (id, resp.accepted),
            Some(Err(e)) => {
                finish(
                    Outcome::Abandoned(format!("sending the goal failed: {e:?}")),
                    RunEpisodeResult::default(),
                );
                k += 1;
                continue;
            }
            None => {
                finish(
                    Outcome::Abandoned(format!(
                        "the gate did not answer the goal within {} s",
                        GOAL_ANSWER_TIMEOUT.as_secs()
                    )),
                    RunEpisodeResult::default(),
                );
                k += 1;
                continue;
            }
        };
        if !accepted {
            finish(Outcome::Rejected, RunEpisodeResult::default());
            rejected_in_a_row += 1;
            if rejected_in_a_row >= 3 {
                let mut st = state.borrow_mut();
                st.retired[i as usize] = true;
                st.notes.push(format!(
                    "robot_{i}'s gate rejected 3 goals in a row; it gets no more goals"
                ));
            }
            k += 1;
            continue;
        }
        rejected_in_a_row = 0;
        let give_up = Duration::from_secs_f64(o.time_limit_s + 120.0);
        let mut result = pin!(client.async_request_result(goal_id).fuse());
        let mut tick = StreamExt::fuse(smol::Timer::interval(Duration::from_millis(200)));
        loop {
            futures::select! {
                r = result => {
                    match r {
                        Ok((_, res)) if record && !res.bag_path.is_empty() => {
                            let outcome = match verify_recording(&hitl_bags, &res, seed).await {
                                Ok(()) => Outcome::Gate(res.outcome),
                                Err(why) => {
                                    let why = format!(
                                        "gate outcome {}, but the recording failed: {why}",
                                        Outcome::Gate(res.outcome).name()
                                    );
                                    state.borrow_mut().notes.push(format!(
                                        "robot_{i} episode {k} (seed {seed}): {why}"
                                    ));
                                    Outcome::RecordingFailed(why)
                                }
                            };
                            finish(outcome, res);
                        }
                        Ok((_, res)) => finish(Outcome::Gate(res.outcome), res),
                        Err(e) => finish(
                            Outcome::Abandoned(format!("getting the result failed: {e:?}")),
                            RunEpisodeResult::default(),
                        ),
                    }
                    break;
                }
                _ = tick.next() => {
                    let (stop, gate_died, recorder_died) = {
                        let st = state.borrow();
                        (
                            st.stop.is_some(),
                            st.gate_deaths[i as usize] != deaths,
                            record && st.recorder_deaths[i as usize] != recorder_deaths,
                        )
                    };
                    if recorder_died && !stop && !gate_died {
                        // Decision 0010: the demo cannot be recorded any more; end the
                        // episode at once (the gate stops the robot and frees the operator).
                        let cancel = client.async_cancel_goal(goal_id, ros2_client::builtin_interfaces::Time::ZERO);
                        futures::select! {
                            _ = cancel.fuse() => {}
                            _ = FutureExt::fuse(smol::Timer::after(Duration::from_secs(2))) => {}
                        }
                        let why = "its recorder died during the episode; the goal was cancelled \
                                   (decision 0010)"
                            .to_owned();
                        state
                            .borrow_mut()
                            .notes
                            .push(format!("robot_{i} episode {k} (seed {seed}): {why}"));
                        finish(Outcome::RecordingFailed(why), RunEpisodeResult::default());
                        break;
                    }
                    if stop {
                        // Cancel so the gate stops the robot and releases the operator.
                        let cancel = client.async_cancel_goal(goal_id, ros2_client::builtin_interfaces::Time::ZERO);
                        futures::select! {
                            _ = cancel.fuse() => {}
                            _ = FutureExt::fuse(smol::Timer::after(Duration::from_secs(2))) => {}
                        }
                        finish(Outcome::Interrupted, RunEpisodeResult::default());
                        return;
                    }
                    if gate_died {
                        finish(
                            Outcome::Abandoned("teleop_gate died during the episode".to_owned()),
                            RunEpisodeResult::default(),
                        );
                        break;
                    }
                    if sent.elapsed() > give_up {
                        let _ = client.cancel_goal(goal_id);
                        finish(
                            Outcome::Abandoned(format!(
                                "no result within the time limit + 120 s ({:.0} s)",
                                give_up.as_secs_f64()
                            )),
                            RunEpisodeResult::default(),
                        );
                        break;
                    }
                }
            }
        }
        k += 1;
    }
}

fn out_dir(o: &Options) -> PathBuf {
    o.out.clone().unwrap_or_else(|| {
        let t = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        PathBuf::from("harness_out").join(format!("{}-{}-{}r-{t}", o.task, o.mode.name(), o.robots))
    })
}

fn run() -> Result<ExitCode> {
    let o = match options::parse(std::env::args().skip(1)) {
        Ok(Command::Help) => {
            print!("{}", options::USAGE);
            return Ok(ExitCode::SUCCESS);
        }
        Ok(Command::Run(o)) => *o,
        Err(e) => {
            eprintln!("harness: {e}");
            return Ok(ExitCode::from(EXIT_USAGE));
        }
    };
    if o.hosts && !hosts::inside() {
        hosts::build(o.robots, o.netem.as_deref())?;
        return Err(hosts::reexec_in_workstation());
    }
    let binaries = match &o.binaries {
        Some(b) => b.clone(),
        None => default_binaries()?,
    };
    let mut notes = Vec::new();
    let recorder_exists = executable(&binaries, "recorder").is_file();
    let record = o.record && recorder_exists && o.starts("recorder");
    if record && !executable(&binaries, "hitl_bags").is_file() {
        eprintln!(
            "harness: --record needs {} to verify each episode's bag; build it (`cargo build -p bags`)",
            executable(&binaries, "hitl_bags").display()
        );
        return Ok(ExitCode::from(EXIT_USAGE));
    }
    if o.record && !recorder_exists {
        notes.push(format!(
            "--record: no recorder at {} (bags has no recorder binary built); not recording",
            executable(&binaries, "recorder").display()
        ));
    }
    let missing: Vec<String> = ROLES
        .iter()
        .filter(|r| **r != "recorder" && o.starts(r))
        .map(|r| executable(&binaries, r))
        .filter(|p| !p.is_file())
        .map(|p| p.display().to_string())
        .collect();
    if !missing.is_empty() {
        eprintln!(
            "harness: missing executables (the harness builds nothing): {}\n  build them first, e.g. \
             `cargo build -p tamp_planner -p fleet_queue -p sim_robot -p teleop_gate -p bags -p tests`, \
             or point --bin-dir / --install at a build",
            missing.join(", ")
        );
        return Ok(ExitCode::from(EXIT_USAGE));
    }
    if let Some(ckpt) = o.policy.as_ref().filter(|p| !p.is_file()) {
        eprintln!(
            "harness: --policy {}: no such checkpoint (train one with `policy_runner train`)",
            ckpt.display()
        );
        return Ok(ExitCode::from(EXIT_USAGE));
    }
    if let Err(e) = hitl_ros::testing::require_isolated() {
        eprintln!(
            "harness: {e}\n  the harness opens DDS and starts nodes: run it through tests/harness, \
             which puts it in a private network namespace (scripts/netns-run)"
        );
        return Ok(ExitCode::from(EXIT_USAGE));
    }
    let out = out_dir(&o);
    let log_dir = out.join("logs");
    std::fs::create_dir_all(&log_dir).with_context(|| format!("creating {}", log_dir.display()))?;
    eprintln!(
        "harness: pid {}, output in {}",
        std::process::id(),
        out.display()
    );

    let interrupted = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&interrupted);
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("installing the SIGINT/SIGTERM handler")?;

    // rustdds (0.15) ends its event loop when a poll is interrupted by a signal (EINTR): a
    // Ctrl-C landing on one of its threads would kill the harness's participant before the goals
    // are cancelled. Its threads are created with the node and inherit the creating thread's
    // signal mask, so SIGINT and SIGTERM are blocked while it is made, then unblocked here (the
    // node processes, started from this thread afterwards, get the normal mask).
    let mut stop_signals = SigSet::empty();
    stop_signals.add(Signal::SIGINT);
    stop_signals.add(Signal::SIGTERM);
    stop_signals
        .thread_block()
        .context("blocking SIGINT/SIGTERM")?;
    let node = harness_node();
    stop_signals
        .thread_unblock()
        .context("unblocking SIGINT/SIGTERM")?;
    let mut node = node?;
    let clients: Vec<EpisodeClient> = if o.starts("teleop_gate") {
        (0..o.robots)
            .map(|i| {
                node.create_action_client(
                    &format!("/robot_{i}/run_episode"),
                    &RunEpisode::action_type_name(),
                    qos::action_client(),
                )
            })
            .collect::<Result<_, _>>()?
    } else {
        Vec::new()
    };
    let mut sup = Supervisor::new(log_dir);
    for cmd in node_commands(&o, &binaries, &out, record) {
        let name = cmd.name();
        if let Err(e) = sup.start(cmd) {
            eprintln!("harness: cannot start {name}: {e}");
            sup.shutdown(SHUTDOWN_GRACE);
            return Ok(ExitCode::from(EXIT_FAILED));
        }
    }

    // Startup, interruptible.
    let up = wait_until_up(&o, &mut node, &mut sup, &clients, &interrupted);
    if interrupted.load(Ordering::SeqCst) {
        eprintln!("harness: interrupted during startup; stopping the nodes");
        sup.shutdown(SHUTDOWN_GRACE);
        return Ok(ExitCode::from(EXIT_INTERRUPTED));
    }
    if let Err(why) = up {
        eprintln!("harness: startup failed: {why}");
        sup.shutdown(SHUTDOWN_GRACE);
        return Ok(ExitCode::from(EXIT_FAILED));
    }
    if o.starts("operator_app") {
        print_operator_url(&out.join("logs").join("operator_app.log"));
    }

    let state = RefCell::new(State {
        stop: None,
        retired: vec![false; o.robots as usize],
        gate_deaths: vec![0; o.robots as usize],
        recorder_deaths: vec![0; o.robots as usize],
        recorder_ready: vec![true; o.robots as usize],
        records: Vec::new(),
        in_flight: 0,
        status: None,
        status_at: None,
        first_goal: None,
        t_start: Instant::now(),
        last_result: None,
        notes,
    });
    let status_sub: Subscription<msg::FleetStatus> = node.create_subscription(
        "/fleet/status",
        msg::FleetStatus::message_type_name(),
        &qos::latched(),
    )?;
    let episodes_path = out.join("episodes.jsonl");
    let episodes_log = RefCell::new(
        File::create(&episodes_path)
            .with_context(|| format!("creating {}", episodes_path.display()))?,
    );
    // The soak: every process's memory and CPU once the first episode has ended (start-up
    // and first-use allocations behind it), and again at the end.
    let tracked: RefCell<Vec<procstat::Tracked>> = RefCell::new(Vec::new());
    let track = |sup: &Supervisor| {
        let now = Instant::now();
        sup.nodes
            .iter()
            .filter_map(|n| Some((n.command.name(), n.pid()?)))
            .chain(std::iter::once(("harness".to_owned(), std::process::id())))
            .filter_map(|(name, pid)| {
                Some(procstat::Tracked {
                    start: procstat::sample(pid)?,
                    name,
                    pid,
                    at: now,
                })
            })
            .collect::<Vec<_>>()
    };
    let sup = RefCell::new(sup);
    let tty = std::io::stderr().is_terminal();
    let t0 = Instant::now();

    // Watches the nodes, reads the status, prints the progress; never ends by itself.
    let background = async {
        let mut tick = StreamExt::fuse(smol::Timer::interval(Duration::from_millis(100)));
        let mut last_progress = Instant::now();
        loop {
            tick.next().await;
            if interrupted.load(Ordering::SeqCst) && state.borrow().stop.is_none() {
                eprintln!("\nharness: interrupted; cancelling the goals and stopping the nodes");
                state.borrow_mut().stop = Some(Stop::Interrupted);
            }
            supervise(&o, &mut sup.borrow_mut(), &state);
            watch_recorders(&sup.borrow(), &state);
            if o.minutes.is_some()
                && tracked.borrow().is_empty()
                && state.borrow().last_result.is_some()
            {
                *tracked.borrow_mut() = track(&sup.borrow());
            }
            while let Ok(Some((s, _))) = status_sub.take() {
                let mut st = state.borrow_mut();
                st.status = Some(s);
                st.status_at = Some(Instant::now());
            }
            if !o.up {
                let every = if tty { 0.5 } else { 10.0 };
                if last_progress.elapsed().as_secs_f64() >= every {
                    let line = progress_line(&o, &state.borrow(), t0);
                    if tty {
                        eprint!("\r\x1b[2K{line}");
                    } else {
                        eprintln!("{line}");
                    }
                    last_progress = Instant::now();
                }
            }
        }
    };
    let work = async {
        if o.up {
            eprintln!("harness: supervising (--up); Ctrl-C stops every node");
            while state.borrow().stop.is_none() {
                smol::Timer::after(Duration::from_millis(100)).await;
            }
            return;
        }
        let runs = clients.iter().enumerate().map(|(i, c)| {
            robot_episodes(
                u32::try_from(i).unwrap_or(u32::MAX),
                &o,
                record,
                &node,
                c,
                &state,
                &episodes_log,
            )
        });
        futures::future::join_all(runs).await;
        // A status newer than the last result, for the operator's busy time at the end.
        let end = state.borrow().last_result;
        if let Some(end) = end {
            let wait = Instant::now();
            while state.borrow().status_at.is_none_or(|t| t < end)
                && wait.elapsed() < Duration::from_secs(1)
            {
                smol::Timer::after(Duration::from_millis(20)).await;
            }
        }
    };
    smol::block_on(async {
        futures::future::select(pin!(work), pin!(background)).await;
    });
    if tty && !o.up {
        eprintln!();
    }
    let stop = state.borrow().stop.clone();
    let processes: Vec<serde_json::Value> = tracked
        .borrow()
        .iter()
        .map(|t| {
            let end_pid = if t.name == "harness" {
                Some(t.pid)
            } else {
                sup.borrow()
                    .nodes
                    .iter()
                    .find(|n| n.command.name() == t.name)
                    .and_then(|n| n.pid())
            };
            t.report(end_pid)
        })
        .collect();
    for p in &processes {
        eprintln!(
            "harness: soak: {:<28} RSS {:>7} → {:>7} kB ({:+.0} kB/h), CPU {:.1} %{}",
            p["name"].as_str().unwrap_or(""),
            p["rss_start_kb"],
            p["rss_end_kb"],
            p["rss_growth_kb_per_h"].as_f64().unwrap_or(f64::NAN),
            p["cpu_percent"].as_f64().unwrap_or(f64::NAN),
            if p["restarted"] == true {
                " (restarted)"
            } else {
                ""
            }
        );
    }
    eprintln!("harness: stopping {} node(s)", sup.borrow().nodes.len());
    let ended = sup.borrow_mut().shutdown(SHUTDOWN_GRACE);
    let mut st = state.into_inner();
    for (name, status) in &ended {
        if !status.success() {
            st.notes.push(format!(
                "{name} ended with {} when stopped",
                describe_status(*status)
            ));
        }
    }
    if o.up {
        for n in &st.notes {
            eprintln!("harness: note: {n}");
        }
        return Ok(match stop {
            Some(Stop::Fatal(why)) => {
                eprintln!("harness: {why}");
                ExitCode::from(EXIT_FAILED)
            }
            _ => ExitCode::SUCCESS,
        });
    }

    // The run window: first goal → last result; busy time from /fleet/status over it.
    let (wall_s, busy_s) = match (st.first_goal, st.last_result) {
        (Some((t_start, busy_start)), Some(t_end)) => (
            t_end.duration_since(t_start).as_secs_f64(),
            (st.status.as_ref().map_or(busy_start, |s| s.operator_busy_s) - busy_start).max(0.0),
        ),
        _ => (0.0, 0.0),
    };
    let summary = report::summarize(&st.records, busy_s, wall_s);
    let prediction = report::predict(&o, &summary);
    if let Some(s) = &st.status {
        for d in &s.dropped_robots {
            st.notes.push(format!("fleet queue dropped {d}"));
        }
    }
    let expected = match o.minutes {
        Some(_) => summary.episodes,
        None => u64::from(o.robots) * u64::from(o.episodes),
    };
    if summary.episodes < expected && stop != Some(Stop::Interrupted) {
        st.notes
            .push(format!("{} of {expected} episodes ran", summary.episodes));
    }
    print!(
        "{}",
        report::readable(&o, &summary, prediction.as_ref(), &st.notes)
    );
    let line = report::final_json(&o, &summary);
    let mut full = line.clone();
    full["system_failures"] = summary.system_failures.into();
    full["notes"] = st.notes.clone().into();
    full["time_scale"] = o.time_scale.into();
    full["seed"] = o.seed.into();
    full["episodes_per_robot"] = o.episodes.into();
    full["observation"] = o.observation.name().into();
    full["noise_level"] = o.noise_level.into();
    if let Some(m) = o.minutes {
        full["soak_minutes"] = m.into();
        full["processes"] = processes.into();
    }
    if let Some(p) = &prediction {
        full["fleet_rule_exact"] = p.fleet_rule_exact.into();
        full["fleet_rule_robots"] = p.fleet_rule_robots.into();
        full["des_busy_fraction"] = p.des_busy_fraction.into();
        full["des_demos_per_operator_min"] = p.des_demos_per_operator_min.into();
    }
    let summary_path = out.join("summary.json");
    if let Err(e) = std::fs::write(&summary_path, format!("{full:#}\n")) {
        eprintln!("harness: cannot write {}: {e}", summary_path.display());
    }
    println!("{line}");
    Ok(match stop {
        Some(Stop::Interrupted) => ExitCode::from(EXIT_INTERRUPTED),
        Some(Stop::Fatal(why)) => {
            eprintln!("harness: {why}");
            ExitCode::from(EXIT_FAILED)
        }
        None if summary.episodes < expected || summary.system_failures > 0 => {
            ExitCode::from(EXIT_FAILED)
        }
        None => ExitCode::SUCCESS,
    })
}

fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("harness: error: {e:#}");
            ExitCode::from(EXIT_FAILED)
        }
    }
}
