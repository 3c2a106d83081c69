//! `scripted_operator`: a synthetic human operator for simulation (decision 0005), in the
//! global namespace, over the library's `sim_robot::operator::ScriptedOperator`.
//!
//! It watches `/fleet/status` (the grant: `active_robot`, and that robot's `needed_action`,
//! `attach` or `full_teleop`). For every robot the status lists it subscribes to
//! `/<robot>/ee_pose`, `/<robot>/joint_states`, `/<robot>/objects/operator_view` (the true
//! poses, what a person sees; decision 0007; parameter `objects_topic`) and
//! `/<robot>/task_state`; robots that vanish from the status (or turn `LOST`) are forgotten.
//! For the active robot it runs the human once per control step of that robot (each new
//! `task_state.step`; the human's clock is `step / robot_control_rate_hz`, so it follows the
//! simulator at any `time_scale`) and publishes `/operator/delta_twist_cmds`
//! (geometry_msgs/TwistStamped, base frame), `/operator/gripper` (std_msgs/Float64MultiArray,
//! one value, −1 open … +1 closed) and, once when it thinks the step is done,
//! `/operator/segment_done` (std_msgs/Empty). A new grant (another robot, another action, or
//! the same robot again after a completed segment or episode) is a hand-off: the human reacts
//! anew. Run with `--help` for the parameters.

use std::collections::BTreeMap;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use hitl_core::se3::Pose;
use hitl_ros::config::NodeSpec;
use hitl_ros::convert::{object_poses_from_msg, pose_from_msg, twist_to_msg, TwistCmd};
use hitl_ros::isolation::Isolation;
use hitl_ros::node::{create_node, RosNode};
use hitl_ros::params::{ParamDecl, Params, StringFormat};
use hitl_ros::qos;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::{
    builtin_interfaces::msg::Time, geometry_msgs::msg as geometry_msgs,
    sensor_msgs::msg as sensor_msgs, std_msgs::msg as std_msgs,
};
use hitl_tamp_msgs::{msg, RosMessage};
use ros2_client::{MessageTypeName, Publisher, Subscription};
use sim_robot::operator::{HumanModel, NeededAction, Observation, ScriptedOperator};
use sim_robot::sim::load_task;

/// Where a human-model parameter goes in [`HumanModel`].
type ModelField = fn(&mut HumanModel) -> &mut f64;

/// One human-model parameter: name, units, range, description, field.
struct ModelParam {
    name: &'static str,
    units: &'static str,
    min: f64,
    max: f64,
    what: &'static str,
    field: ModelField,
}

impl ModelParam {
    fn default_value(&self) -> f64 {
        let mut m = HumanModel::default();
        *(self.field)(&mut m)
    }
}

/// The human-model parameters (defaults from [`HumanModel::default`]).
fn model_params() -> Vec<ModelParam> {
    type Row = (
        &'static str,
        &'static str,
        f64,
        f64,
        &'static str,
        ModelField,
    );
    let rows: [Row; 17] = [
        (
            "reaction_time_s",
            "s",
            0.0,
            10.0,
            "mean delay from a hand-off to the first motion",
            |m| &mut m.reaction_time_s,
        ),
        (
            "reaction_jitter_s",
            "s",
            0.0,
            10.0,
            "reaction time spread (uniform, +-); at most reaction_time_s",
            |m| &mut m.reaction_jitter_s,
        ),
        (
            "pause_s",
            "s",
            0.0,
            10.0,
            "pause between the steps of a skill",
            |m| &mut m.pause_s,
        ),
        (
            "max_linear_speed_m_per_s",
            "m/s",
            0.001,
            2.0,
            "largest commanded TCP speed",
            |m| &mut m.max_linear_speed_m_per_s,
        ),
        (
            "max_angular_speed_rad_per_s",
            "rad/s",
            0.001,
            10.0,
            "largest commanded TCP angular speed",
            |m| &mut m.max_angular_speed_rad_per_s,
        ),
        (
            "max_linear_accel_m_per_s2",
            "m/s^2",
            0.001,
            50.0,
            "largest change of the commanded linear velocity",
            |m| &mut m.max_linear_accel_m_per_s2,
        ),
        (
            "max_angular_accel_rad_per_s2",
            "rad/s^2",
            0.001,
            100.0,
            "largest change of the commanded angular velocity",
            |m| &mut m.max_angular_accel_rad_per_s2,
        ),
        (
            "tremor_m_per_s",
            "m/s",
            0.0,
            1.0,
            "tremor: standard deviation of the velocity noise per axis",
            |m| &mut m.tremor_m_per_s,
        ),
        (
            "tremor_time_constant_s",
            "s",
            0.001,
            10.0,
            "tremor correlation time",
            |m| &mut m.tremor_time_constant_s,
        ),
        (
            "aim_error_m",
            "m",
            0.0,
            0.1,
            "aim error of a grasp or insertion (standard deviation per horizontal axis)",
            |m| &mut m.aim_error_m,
        ),
        (
            "aim_error_rad",
            "rad",
            0.0,
            1.0,
            "aim error in yaw (standard deviation)",
            |m| &mut m.aim_error_rad,
        ),
        (
            "fumble_probability",
            "",
            0.0,
            1.0,
            "probability that a first try at a grasp or insertion is a fumble",
            |m| &mut m.fumble_probability,
        ),
        (
            "fumble_offset_m",
            "m",
            0.0,
            0.1,
            "misalignment of a fumbled insertion",
            |m| &mut m.fumble_offset_m,
        ),
        (
            "fumble_grasp_offset_m",
            "m",
            0.0,
            0.2,
            "offset of a fumbled grasp along the hand's x axis",
            |m| &mut m.fumble_grasp_offset_m,
        ),
        (
            "position_tolerance_m",
            "m",
            0.0001,
            0.1,
            "a goal counts as reached within this distance",
            |m| &mut m.position_tolerance_m,
        ),
        (
            "angle_tolerance_rad",
            "rad",
            0.0001,
            1.0,
            "a goal counts as reached within this angle",
            |m| &mut m.angle_tolerance_rad,
        ),
        (
            "stall_time_s",
            "s",
            0.01,
            10.0,
            "no 1 mm of progress for this long is a stall (blocked)",
            |m| &mut m.stall_time_s,
        ),
    ];
    rows.into_iter()
        .map(|(name, units, min, max, what, field)| ModelParam {
            name,
            units,
            min,
            max,
            what,
            field,
        })
        .collect()
}

fn spec() -> NodeSpec {
    let mut decls = vec![
        ParamDecl::integer("seed", 0)
            .range_i64(0, i64::from(u32::MAX))
            .describe("seed of the human's randomness (each hand-off draws from it in turn)"),
        ParamDecl::double("robot_control_rate_hz", 20.0)
            .units("Hz")
            .range_f64(1.0, 1000.0)
            .read_only()
            .describe("the robots' control rate: the human's clock is task_state.step / this"),
        ParamDecl::string("base_frame_id", "panda_link0")
            .describe("frame_id of the twists (the robot base frame)"),
        ParamDecl::string("objects_topic", "objects/operator_view")
            .format(StringFormat::Topic)
            .read_only()
            .describe("the robots' object-pose topic the human looks at (under /<robot>/): the sim's true poses; objects/ground_truth gives it the planner's noisy view"),
        ParamDecl::double("poll_period_s", 0.02)
            .units("s")
            .range_f64(0.0001, 0.05)
            .read_only()
            .describe("the longest wait for new messages (wall clock); the node wakes as soon as /fleet/status or a robot's task_state arrives"),
    ];
    for m in model_params() {
        let mut p = ParamDecl::double(m.name, m.default_value())
            .range_f64(m.min, m.max)
            .read_only()
            .describe(m.what);
        if !m.units.is_empty() {
            p = p.units(m.units);
        }
        decls.push(p);
    }
    NodeSpec::new(
        "scripted_operator",
        "A synthetic human operator for simulation: drives the fleet's active robot through /operator/* as a person would.",
    )
    .usage("scripted_operator [--ros-args ...]")
    .params(decls)
}

fn human_model(p: &Params) -> Result<HumanModel> {
    let mut m = HumanModel::default();
    for mp in model_params() {
        *(mp.field)(&mut m) = p.f64(mp.name)?;
    }
    m.validate()?;
    Ok(m)
}

fn ty(package: &str, name: &str) -> MessageTypeName {
    MessageTypeName::new(package, name)
}

/// One robot's state topics and the newest of each.
struct RobotIo {
    ee_pose: Subscription<geometry_msgs::PoseStamped>,
    joint_states: Subscription<sensor_msgs::JointState>,
    objects: Subscription<msg::ObjectStateArray>,
    task_state: Subscription<msg::TaskState>,
    last_ee: Option<Pose>,
    last_opening_m: Option<f64>,
    last_objects: Option<BTreeMap<String, Pose>>,
    last_task: Option<msg::TaskState>,
}

impl RobotIo {
    /// The robot's topics; its `task_state` (a new control step) wakes the loop's `poll`.
    fn open(
        node: &mut RosNode,
        robot: &str,
        objects_topic: &str,
        poll: &mio::Poll,
        token: mio::Token,
    ) -> Result<Self> {
        let sensor = qos::sensor();
        let topic = |name: &str| format!("/{robot}/{name}");
        let mut io = Self {
            ee_pose: node.create_subscription(
                &topic("ee_pose"),
                ty("geometry_msgs", "PoseStamped"),
                &sensor,
            )?,
            joint_states: node.create_subscription(
                &topic("joint_states"),
                ty("sensor_msgs", "JointState"),
                &sensor,
            )?,
            objects: node.create_subscription(
                &topic(objects_topic),
                msg::ObjectStateArray::message_type_name(),
                &sensor,
            )?,
            task_state: node.create_subscription(
                &topic("task_state"),
                msg::TaskState::message_type_name(),
                &qos::latched(),
            )?,
            last_ee: None,
            last_opening_m: None,
            last_objects: None,
            last_task: None,
        };
        poll.registry()
            .register(&mut io.task_state, token, mio::Interest::READABLE)
            .with_context(|| format!("registering {robot}'s task_state with the loop's poll"))?;
        Ok(io)
    }

    /// Takes what arrived; returns whether a new control step was seen on `task_state`.
    fn drain(&mut self, robot: &str) -> bool {
        while let Ok(Some((m, _))) = self.ee_pose.take() {
            match pose_from_msg(&m.pose, "ee_pose.pose") {
                Ok(p) => self.last_ee = Some(p),
                Err(e) => log::warn!("{robot}: ee_pose: {e}"),
            }
        }
        while let Ok(Some((m, _))) = self.joint_states.take() {
            let opening: f64 = m
                .name
                .iter()
                .zip(&m.position)
                .filter(|(n, _)| n.contains("finger_joint"))
                .map(|(_, q)| *q)
                .sum();
            if opening.is_finite() {
                self.last_opening_m = Some(opening);
            }
        }
        while let Ok(Some((m, _))) = self.objects.take() {
            match object_poses_from_msg(&m) {
                Ok(o) => self.last_objects = Some(o),
                Err(e) => log::warn!("{robot}: objects: {e}"),
            }
        }
        let before = self.last_task.as_ref().map(|t| (t.step, t.seed));
        while let Ok(Some((m, _))) = self.task_state.take() {
            self.last_task = Some(m);
        }
        let after = self.last_task.as_ref().map(|t| (t.step, t.seed));
        after.is_some() && after != before
    }

    /// What the human sees, once every topic has been heard.
    fn observation(&self, rate_hz: f64) -> Option<Observation> {
        let task = self.last_task.as_ref()?;
        Some(Observation {
            time_s: task.step as f64 / rate_hz,
            ee_pose: self.last_ee?,
            gripper_opening_m: self.last_opening_m?,
            objects: self.last_objects.clone()?,
            holding: task
                .holding
                .iter()
                .filter(|l| !l.negated)
                .map(|l| format!("{}({})", l.predicate, l.args.join(", ")))
                .collect(),
            success: task.success,
        })
    }
}

/// What makes a grant: a change of any of these is a hand-off.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Grant {
    robot: String,
    action: String,
    demos_completed: u32,
    episodes_completed: u32,
}

fn grant_of(status: &msg::FleetStatus) -> Option<Grant> {
    if status.active_robot.is_empty() {
        return None;
    }
    let r = status
        .robots
        .iter()
        .find(|r| r.robot == status.active_robot);
    Some(Grant {
        robot: status.active_robot.clone(),
        action: r.map(|r| r.needed_action.clone()).unwrap_or_default(),
        demos_completed: r.map_or(0, |r| r.demos_completed),
        episodes_completed: r.map_or(0, |r| r.episodes_completed),
    })
}

/// The human at work on one grant.
struct Session {
    grant: Grant,
    human: Option<ScriptedOperator>,
    last_time_s: f64,
}

/// A seed for the `n`-th hand-off: SplitMix64 of the node's seed and `n`.
fn handoff_seed(seed: u64, n: u64) -> u64 {
    let mut z = seed ^ n.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

fn stamp(node: &RosNode) -> Time {
    node.stamp_now()
}

struct Outputs {
    twist: Publisher<geometry_msgs::TwistStamped>,
    gripper: Publisher<std_msgs::Float64MultiArray>,
    done: Publisher<std_msgs::Empty>,
}

fn run() -> Result<ExitCode> {
    let Some(config) = hitl_ros::node::start(&spec())? else {
        return Ok(ExitCode::SUCCESS);
    };
    let p = config.params().clone();
    let model = human_model(&p)?;
    let seed = u64::try_from(p.i64("seed")?)?;
    let rate_hz = p.f64("robot_control_rate_hz")?;
    let frame = p.str("base_frame_id")?.to_string();
    let poll_period = Duration::from_secs_f64(p.f64("poll_period_s")?);
    let objects_topic = p.str("objects_topic")?.trim_start_matches('/').to_string();

    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("installing the SIGINT/SIGTERM handler")?;

    let mut node = create_node(&config, Isolation::FromEnv)?;
    let status: Subscription<msg::FleetStatus> = node.create_subscription(
        "/fleet/status",
        msg::FleetStatus::message_type_name(),
        &qos::latched(),
    )?;
    let command = qos::command();
    let out = Outputs {
        twist: node.create_publisher(
            "/operator/delta_twist_cmds",
            ty("geometry_msgs", "TwistStamped"),
            &command,
        )?,
        gripper: node.create_publisher(
            "/operator/gripper",
            ty("std_msgs", "Float64MultiArray"),
            &command,
        )?,
        done: node.create_publisher(
            "/operator/segment_done",
            ty("std_msgs", "Empty"),
            // As the fleet queue subscribes (volatile: a late joiner gets no stale "done").
            &command,
        )?,
    };
    log::info!(
        "{} up: seed {seed}, robots at {rate_hz} Hz, model {model:?}",
        config.fully_qualified_name()
    );

    // The loop waits on /fleet/status and each robot's task_state (issue 15: no busy polling),
    // at most `poll_period_s`; edge-triggered, every reader is drained on each pass.
    let mut poll = mio::Poll::new().context("creating the loop's poll")?;
    let mut events = mio::Events::with_capacity(64);
    let mut status = status;
    poll.registry()
        .register(&mut status, mio::Token(0), mio::Interest::READABLE)
        .context("registering /fleet/status with the loop's poll")?;
    let mut next_token = 1usize;
    let mut robots: BTreeMap<String, RobotIo> = BTreeMap::new();
    let mut session: Option<Session> = None;
    let mut handoffs = 0u64;
    while !stop.load(Ordering::SeqCst) {
        // The grant and the robots.
        let mut newest = None;
        while let Ok(Some((m, _))) = status.take() {
            newest = Some(m);
        }
        if let Some(st) = newest {
            let listed: Vec<String> = st
                .robots
                .iter()
                .filter(|r| r.phase != msg::RobotStatus::LOST)
                .map(|r| r.robot.clone())
                .chain((!st.active_robot.is_empty()).then(|| st.active_robot.clone()))
                .collect();
            robots.retain(|name, _| {
                let keep = listed.contains(name);
                if !keep {
                    log::info!("{name} left the fleet; forgetting it");
                }
                keep
            });
            for name in &listed {
                if !robots.contains_key(name) {
                    if hitl_ros::names::validate_namespace(&format!("/{name}")).is_err() {
                        log::warn!("robot name {name:?} is not a valid namespace; ignored");
                        continue;
                    }
                    let token = mio::Token(next_token);
                    next_token += 1;
                    robots.insert(
                        name.clone(),
                        RobotIo::open(&mut node, name, &objects_topic, &poll, token)?,
                    );
                    log::info!("watching {name}");
                }
            }
            let grant = grant_of(&st).filter(|g| robots.contains_key(&g.robot));
            if session.as_ref().map(|s| &s.grant) != grant.as_ref() {
                if let Some(s) = &session {
                    log::info!("released from {}", s.grant.robot);
                }
                session = grant.map(|grant| {
                    log::info!(
                        "granted {} for {:?}",
                        grant.robot,
                        if grant.action.is_empty() {
                            "attach"
                        } else {
                            &grant.action
                        }
                    );
                    Session {
                        grant,
                        human: None,
                        last_time_s: f64::NEG_INFINITY,
                    }
                });
            }
        }
        // Every robot's state; the active one's drives the human.
        let mut stepped = false;
        for (name, io) in robots.iter_mut() {
            let new_step = io.drain(name);
            if session.as_ref().is_some_and(|s| &s.grant.robot == name) {
                stepped = new_step;
            }
        }
        if let (true, Some(s)) = (stepped, session.as_mut()) {
            let io = &robots[&s.grant.robot];
            if let Some(obs) = io.observation(rate_hz) {
                let task_name = io
                    .last_task
                    .as_ref()
                    .map(|t| t.task.clone())
                    .unwrap_or_default();
                // A reset (the clock went back) or a new task is a new hand-off too.
                let restart = obs.time_s < s.last_time_s
                    || s.human.as_ref().is_some_and(|h| h.task().name != task_name);
                if s.human.is_none() || restart {
                    s.human =
                        start_human(&task_name, &s.grant, model, seed, &mut handoffs, obs.time_s);
                }
                s.last_time_s = obs.time_s;
                if let Some(h) = s.human.as_mut() {
                    let cmd = h.step(&obs);
                    let [lx, ly, lz, ax, ay, az] = cmd.twist;
                    let twist = TwistCmd {
                        linear_m_per_s: [lx, ly, lz],
                        angular_rad_per_s: [ax, ay, az],
                    };
                    let header = std_msgs::Header {
                        stamp: stamp(&node),
                        frame_id: frame.clone(),
                    };
                    let _ = out.twist.publish(geometry_msgs::TwistStamped {
                        header,
                        twist: twist_to_msg(&twist),
                    });
                    let _ = out.gripper.publish(std_msgs::Float64MultiArray {
                        data: vec![cmd.gripper],
                        ..Default::default()
                    });
                    if cmd.segment_done {
                        log::info!(
                            "{}: segment done (step {})",
                            s.grant.robot,
                            obs.time_s * rate_hz
                        );
                        let _ = out.done.publish(std_msgs::Empty::default());
                    }
                }
            }
        }
        if let Err(e) = poll.poll(&mut events, Some(poll_period)) {
            if e.kind() != std::io::ErrorKind::Interrupted {
                log::warn!("the loop's poll failed ({e}); sleeping instead");
                std::thread::sleep(poll_period);
            }
        }
    }
    log::info!("{} stopping", config.fully_qualified_name());
    Ok(ExitCode::SUCCESS)
}

/// A human for the grant's task, handed the robot at `time_s` (`None`, logged, if the task
/// is unknown or the human cannot do it).
fn start_human(
    task_name: &str,
    grant: &Grant,
    model: HumanModel,
    seed: u64,
    handoffs: &mut u64,
    time_s: f64,
) -> Option<ScriptedOperator> {
    let action = match NeededAction::from_name(&grant.action) {
        Some(a) => a,
        None => {
            log::warn!(
                "{}: needed_action {:?} is neither attach nor full_teleop; doing attach",
                grant.robot,
                grant.action
            );
            NeededAction::Attach
        }
    };
    let task = match load_task(task_name) {
        Ok(t) => t,
        Err(e) => {
            log::error!("{}: task {task_name:?}: {e}", grant.robot);
            return None;
        }
    };
    *handoffs += 1;
    match ScriptedOperator::new(task, model, handoff_seed(seed, *handoffs)) {
        Ok(mut h) => {
            if !h.supports(action) {
                log::warn!(
                    "{}: the scripted operator has no skills for {} of {task_name}; it will give up",
                    grant.robot,
                    action.name()
                );
            }
            h.hand_off(action, time_s);
            Some(h)
        }
        Err(e) => {
            log::error!("{}: {e}", grant.robot);
            None
        }
    }
}

/// The node's entry point (called by `main.rs`).
pub fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("scripted_operator: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hitl_ros::config::{self, Startup};

    #[test]
    fn help_lists_the_model_parameters_with_units() {
        let Startup::Help(text) =
            config::init_from(&spec(), ["--help"], None, |_| unreachable!()).unwrap()
        else {
            panic!("--help gives help")
        };
        for name in [
            "seed",
            "reaction_time_s",
            "max_linear_speed_m_per_s",
            "fumble_probability",
        ] {
            assert!(text.contains(name), "{name} missing from:\n{text}");
        }
        assert!(text.contains("m/s"));
    }

    #[test]
    fn parameters_reach_the_human_model() {
        let args = [
            "--ros-args",
            "-p",
            "reaction_time_s:=0.5",
            "-p",
            "fumble_probability:=0.0",
        ];
        let Startup::Run(config) =
            config::init_from(&spec(), args, None, |_| unreachable!()).unwrap()
        else {
            panic!("no --help")
        };
        let m = human_model(config.params()).unwrap();
        assert_eq!(m.reaction_time_s, 0.5);
        assert_eq!(m.fumble_probability, 0.0);
        assert_eq!(m.pause_s, HumanModel::default().pause_s);
        let bad = config::init_from(
            &spec(),
            ["--ros-args", "-p", "fumble_probability:=2.0"],
            None,
            |_| unreachable!(),
        );
        assert!(bad.is_err());
    }

    #[test]
    fn a_grant_changes_with_the_robot_the_action_and_the_counts() {
        let mut st = msg::FleetStatus {
            active_robot: "robot_1".into(),
            ..Default::default()
        };
        st.robots.push(msg::RobotStatus {
            robot: "robot_1".into(),
            needed_action: "attach".into(),
            ..Default::default()
        });
        let g1 = grant_of(&st).unwrap();
        assert_eq!(g1.action, "attach");
        st.robots[0].demos_completed = 1;
        assert_ne!(grant_of(&st).unwrap(), g1);
        st.active_robot.clear();
        assert!(grant_of(&st).is_none());
        assert_ne!(handoff_seed(3, 1), handoff_seed(3, 2));
    }
}
