//! The `policy_runner` node: a trained BC-RNN policy inside the TAMP-gated loop (decision 0005,
//! amended for issue 13), in the robot's namespace (`/robot_<i>`).
//!
//! - loads `checkpoint` (a `.safetensors` written by `policy_runner train`, with its JSON
//!   sidecar) at start-up and refuses one whose task is not `task` (when set);
//! - subscribes to `ee_pose`, `joint_states` and `objects/ground_truth` (`objects_topic`) and
//!   builds from them exactly the observation the exporter wrote into the training data
//!   (`bags::export::ObservationBuilder`: one step per objects message, i.e. per control step);
//! - follows `segment` (hitl_tamp_msgs/Segment, the gate's events, reliable transient local):
//!   a POLICY segment's START starts a rollout (the LSTM state reset), its END (or the START of
//!   any other segment) stops it;
//! - while a POLICY segment runs, publishes for every step `policy/delta_twist_cmds`
//!   (geometry_msgs/TwistStamped, base frame: the action's OSC delta divided by the control
//!   period, as the exporter scaled it) and `policy/gripper` (std_msgs/Float64MultiArray,
//!   +1 close / −1 open); outside them it publishes nothing but one zero twist when a segment
//!   ends. The gate forwards `policy/*` only in POLICY segments and filters it as it filters
//!   the operator.
//!
//! Run with `--help` for the parameters. Everything that opens DDS in tests runs inside
//! `scripts/netns-run`.

use std::path::PathBuf;
use std::pin::pin;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use bags::export::ObservationBuilder;
use futures::{select, FutureExt, StreamExt};
use hitl_ros::config::NodeSpec;
use hitl_ros::convert::{twist_to_msg, TwistCmd};
use hitl_ros::isolation::Isolation;
use hitl_ros::node::create_node;
use hitl_ros::params::{ParamDecl, ParamType};
use hitl_ros::qos;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::{
    geometry_msgs::msg as geometry_msgs, sensor_msgs::msg as sensor_msgs, std_msgs::msg as std_msgs,
};
use hitl_tamp_msgs::{msg, RosMessage};
use policy_runner::{flatten_obs, CheckpointMeta, Policy};
use ros2_client::MessageTypeName;

fn spec() -> NodeSpec {
    NodeSpec::new(
        "policy_runner",
        "A trained BC-RNN policy in the TAMP-gated loop: acts in the gate's POLICY segments through policy/*.",
    )
    .usage("policy_runner [--ros-args ...]   (training: policy_runner train --help)")
    .params([
        ParamDecl::required("checkpoint", ParamType::String)
            .read_only()
            .describe("the policy: a .safetensors checkpoint of `policy_runner train` (its .json sidecar beside it)"),
        ParamDecl::string("task", "")
            .read_only()
            .describe("the robot's task; the checkpoint must have been trained on it (\"\": take the checkpoint's)"),
        ParamDecl::integer("seed", 0)
            .range_i64(0, i64::from(u32::MAX))
            .read_only()
            .describe("seed of the mixture-component sampling (robomimic samples the GMM's component at deployment)"),
        ParamDecl::string("component", "sample")
            .read_only()
            .describe("which GMM component acts: sample (robomimic's deployment: drawn by the mixture weights, scale 1e-4) or most_likely (the heaviest component's mean)"),
        ParamDecl::string("gripper_from", "mixture")
            .one_of(&["mixture", "component"])
            .read_only()
            .describe("the gripper command: mixture (the sign of the gripper's expectation over all components: the likelier of open and closed) or component (the acting component's, robomimic's; one draw of a light component opens the hand for a step, and the binary gripper here lets go)"),
        ParamDecl::double("control_rate_hz", 20.0)
            .units("Hz")
            .range_f64(1.0, 1000.0)
            .read_only()
            .describe("the robot's control rate: an action's OSC delta is commanded over 1/this"),
        ParamDecl::string("objects_topic", "objects/ground_truth")
            .read_only()
            .describe("the object poses the policy observes (what the recorder recorded and the exporter read)"),
        ParamDecl::string("base_frame_id", "panda_link0")
            .describe("frame_id of the twists (the robot base frame)"),
    ])
}

/// What one action commands.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Command {
    twist: TwistCmd,
    /// +1 close, −1 open.
    gripper: f64,
}

/// The inverse of the exporter's action scaling: an action of 1 is a step of `max_delta_pos_m`
/// (`max_delta_rot_rad`), commanded as a velocity over one control period.
#[derive(Debug, Clone, Copy)]
struct Scaling {
    linear_m_per_s: f64,
    angular_rad_per_s: f64,
}

impl Scaling {
    fn new(meta: &CheckpointMeta, control_rate_hz: f64) -> Self {
        Self {
            linear_m_per_s: meta.max_delta_pos_m * control_rate_hz,
            angular_rad_per_s: meta.max_delta_rot_rad * control_rate_hz,
        }
    }
}

/// What `action` commands under `scale`.
fn command_of(action: &[f32; 7], scale: Scaling) -> Command {
    // A non-finite output commands nothing on its axis.
    let a = action.map(|v| {
        let v = f64::from(v);
        if v.is_finite() {
            v.clamp(-1.0, 1.0)
        } else {
            0.0
        }
    });
    let (lin, ang) = (scale.linear_m_per_s, scale.angular_rad_per_s);
    Command {
        twist: TwistCmd {
            linear_m_per_s: [a[0] * lin, a[1] * lin, a[2] * lin],
            angular_rad_per_s: [a[3] * ang, a[4] * ang, a[5] * ang],
        },
        gripper: if a[6] > 0.0 { 1.0 } else { -1.0 },
    }
}

/// Which POLICY segment runs, from the gate's `segment` events.
#[derive(Debug, Default, Clone, PartialEq)]
struct Segments {
    active: Option<(String, u32)>,
}

/// What a `segment` event changes.
#[derive(Debug, Clone, PartialEq)]
enum Change {
    Start,
    Stop,
    None,
}

impl Segments {
    fn on_event(&mut self, s: &msg::Segment) -> Change {
        let key = (s.episode_id.clone(), s.segment_index);
        match (s.kind, s.event) {
            (msg::Segment::POLICY, msg::Segment::START) => {
                self.active = Some(key);
                Change::Start
            }
            (msg::Segment::POLICY, msg::Segment::END) if self.active.as_ref() == Some(&key) => {
                self.active = None;
                Change::Stop
            }
            // Any other segment starting means the policy's is over, whatever was missed.
            (_, msg::Segment::START) if self.active.is_some() => {
                self.active = None;
                Change::Stop
            }
            _ => Change::None,
        }
    }
}

/// Per-step compute times of one rollout, for the log.
#[derive(Debug, Default)]
struct Timing {
    samples_us: Vec<f64>,
}

impl Timing {
    fn summary(&mut self) -> String {
        if self.samples_us.is_empty() {
            return "no steps".into();
        }
        self.samples_us.sort_by(f64::total_cmp);
        let at =
            |q: f64| self.samples_us[((self.samples_us.len() - 1) as f64 * q).round() as usize];
        let s = format!(
            "{} steps, observation → publish p50 {:.0} µs, p99 {:.0} µs",
            self.samples_us.len(),
            at(0.5),
            at(0.99)
        );
        self.samples_us.clear();
        s
    }
}

fn ty(package: &str, name: &str) -> MessageTypeName {
    MessageTypeName::new(package, name)
}

fn run() -> Result<ExitCode> {
    let Some(config) = hitl_ros::node::start(&spec())? else {
        return Ok(ExitCode::SUCCESS);
    };
    let p = config.params().clone();
    let checkpoint = PathBuf::from(p.str("checkpoint")?);
    let task = p.str("task")?.to_string();
    let seed = u64::try_from(p.i64("seed")?)?;
    let rate_hz = p.f64("control_rate_hz")?;
    let most_likely = match p.str("component")? {
        "sample" => false,
        "most_likely" => true,
        other => bail!("parameter component = {other:?}: one of sample, most_likely"),
    };
    let gripper_from_mixture = p.str("gripper_from")? == "mixture";
    let frame = p.str("base_frame_id")?.to_string();
    let objects_topic = p.str("objects_topic")?.trim_start_matches('/').to_string();

    let mut policy = Policy::load(&checkpoint)
        .with_context(|| format!("parameter checkpoint: {}", checkpoint.display()))?;
    let meta = policy.meta().clone();
    if !task.is_empty() {
        meta.check_task(&task).with_context(|| {
            format!(
                "parameter checkpoint: {} does not fit parameter task",
                checkpoint.display()
            )
        })?;
    }
    policy.set_seed(seed);
    let scale = Scaling::new(&meta, rate_hz);

    let (stop_tx, stop_rx) = smol::channel::bounded::<()>(1);
    ctrlc::set_handler(move || {
        let _ = stop_tx.try_send(());
    })
    .context("installing the SIGINT/SIGTERM handler")?;

    let mut node = create_node(&config, Isolation::FromEnv)?;
    let sensor = qos::sensor();
    let command = qos::command();
    let ee_pose = node.create_subscription::<geometry_msgs::PoseStamped>(
        "ee_pose",
        ty("geometry_msgs", "PoseStamped"),
        &sensor,
    )?;
    let joint_states = node.create_subscription::<sensor_msgs::JointState>(
        "joint_states",
        ty("sensor_msgs", "JointState"),
        &sensor,
    )?;
    let objects = node
        .create_subscription::<msg::ObjectStateArray>(
            &objects_topic,
            msg::ObjectStateArray::message_type_name(),
            &sensor,
        )
        .with_context(|| format!("parameter objects_topic {objects_topic:?}"))?;
    let segment = node.create_subscription::<msg::Segment>(
        "segment",
        msg::Segment::message_type_name(),
        &qos::event(),
    )?;
    let twist_pub = node.create_publisher::<geometry_msgs::TwistStamped>(
        "policy/delta_twist_cmds",
        ty("geometry_msgs", "TwistStamped"),
        &command,
    )?;
    let gripper_pub = node.create_publisher::<std_msgs::Float64MultiArray>(
        "policy/gripper",
        ty("std_msgs", "Float64MultiArray"),
        &command,
    )?;
    log::info!(
        "{} up: {} (task {}, step {}, {} observation dims: {}), actions at {rate_hz} Hz",
        config.fully_qualified_name(),
        checkpoint.display(),
        meta.task,
        meta.step,
        policy.obs_dim(),
        meta.obs_keys
            .iter()
            .map(|k| format!("{} {}", k.name, k.dim))
            .collect::<Vec<_>>()
            .join(", ")
    );

    let publish = |cmd: &Command, node: &hitl_ros::node::RosNode| {
        let header = std_msgs::Header {
            stamp: node.stamp_now(),
            frame_id: frame.clone(),
        };
        let _ = twist_pub.publish(geometry_msgs::TwistStamped {
            header,
            twist: twist_to_msg(&cmd.twist),
        });
        let _ = gripper_pub.publish(std_msgs::Float64MultiArray {
            data: vec![cmd.gripper],
            ..Default::default()
        });
    };
    let zero = Command {
        twist: TwistCmd {
            linear_m_per_s: [0.0; 3],
            angular_rad_per_s: [0.0; 3],
        },
        gripper: 0.0,
    };

    let mut obs = ObservationBuilder::new();
    let mut segments = Segments::default();
    let mut timing = Timing::default();
    let mut steps = 0_u64;
    let mut last_error: Option<String> = None;
    // The first objects message (the simulator publishes one every control step, long before
    // a POLICY segment) checks that the robot gives every observation key the checkpoint
    // needs, with its dimension; a checkpoint that does not fit is refused then.
    let mut checked = false;
    let result: Result<()> = smol::block_on(async {
        let mut poses = pin!(ee_pose.async_stream());
        let mut joints = pin!(joint_states.async_stream());
        let mut objs = pin!(objects.async_stream());
        let mut segs = pin!(segment.async_stream());
        let mut stop = pin!(stop_rx.recv().fuse());
        loop {
            select! {
                _ = stop => break,
                m = poses.next() => if let Some(Ok((m, _))) = m { obs.ee_pose(&m) },
                m = joints.next() => if let Some(Ok((m, _))) = m { obs.joint_states(&m) },
                m = segs.next() => if let Some(Ok((m, _))) = m {
                    match segments.on_event(&m) {
                        Change::Start => {
                            policy.reset();
                            steps = 0;
                            last_error = None;
                            log::info!("{} segment {} ({}): policy acting", m.episode_id, m.segment_index, m.action);
                        }
                        Change::Stop => {
                            // One zero twist, as the operator's devices send on release.
                            let stopped = Command { gripper: obs.gripper(), ..zero };
                            publish(&stopped, &node);
                            log::info!("{} segment {} over: {}", m.episode_id, m.segment_index, timing.summary());
                        }
                        Change::None => {}
                    }
                },
                m = objs.next() => if let Some(Ok((m, _))) = m {
                    if !checked {
                        if let Some(step) = obs.low_dim_step(&m) {
                            if let Err(e) = flatten_obs(&meta.obs_keys, &step) {
                                bail!(
                                    "parameter checkpoint: {} does not fit this robot's observation: {e}",
                                    checkpoint.display()
                                );
                            }
                            checked = true;
                            log::info!("the robot's observation fits the checkpoint");
                        }
                    }
                    if segments.active.is_none() {
                        continue;
                    }
                    let t0 = Instant::now();
                    let Some(step) = obs.low_dim_step(&m) else { continue };
                    let action = flatten_obs(&meta.obs_keys, &step)
                        .map_err(anyhow::Error::from)
                        .and_then(|x| act(&mut policy, &x, most_likely, gripper_from_mixture));
                    match action {
                        Ok(a) => {
                            let cmd = command_of(&a, scale);
                            publish(&cmd, &node);
                            timing.samples_us.push(t0.elapsed().as_secs_f64() * 1e6);
                            steps += 1;
                        }
                        Err(e) => {
                            let e = format!("{e:#}");
                            if last_error.as_ref() != Some(&e) {
                                log::error!("step {steps}: cannot act: {e}");
                                last_error = Some(e);
                            }
                        }
                    }
                },
            }
        }
        Ok(())
    });
    result?;
    log::info!("{} stopping", config.fully_qualified_name());
    Ok(ExitCode::SUCCESS)
}

/// One step of the policy: robomimic's draw ([`Policy::sample`]) or the mean of the component
/// with the largest mixture weight; with `gripper_from_mixture`, the gripper is the mixture's
/// expectation instead (its sign is the command: the likelier state of a binary gripper).
fn act(
    policy: &mut Policy,
    obs: &[f32],
    most_likely: bool,
    gripper_from_mixture: bool,
) -> Result<[f32; 7]> {
    let d = policy.distribution(obs)?;
    let mut a = if most_likely {
        d.most_likely()
    } else {
        policy.sample(&d)
    };
    if gripper_from_mixture {
        a[6] = d.expected(6);
    }
    Ok(a)
}

/// The node's entry point (called by `main.rs` for anything but a subcommand).
pub fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("policy_runner: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seg(kind: u8, event: u8, index: u32) -> msg::Segment {
        msg::Segment {
            episode_id: "robot_0/0001".into(),
            segment_index: index,
            kind,
            event,
            ..Default::default()
        }
    }

    #[test]
    fn only_a_policy_segment_starts_the_policy_and_any_other_start_stops_it() {
        let mut s = Segments::default();
        assert_eq!(
            s.on_event(&seg(msg::Segment::TAMP, msg::Segment::START, 0)),
            Change::None
        );
        assert_eq!(
            s.on_event(&seg(msg::Segment::HUMAN, msg::Segment::START, 1)),
            Change::None
        );
        assert_eq!(
            s.on_event(&seg(msg::Segment::POLICY, msg::Segment::START, 2)),
            Change::Start
        );
        // The END of another segment changes nothing.
        assert_eq!(
            s.on_event(&seg(msg::Segment::POLICY, msg::Segment::END, 1)),
            Change::None
        );
        assert!(s.active.is_some());
        assert_eq!(
            s.on_event(&seg(msg::Segment::POLICY, msg::Segment::END, 2)),
            Change::Stop
        );
        assert!(s.active.is_none());
        assert_eq!(
            s.on_event(&seg(msg::Segment::POLICY, msg::Segment::START, 3)),
            Change::Start
        );
        // A missed END: the next TAMP segment stops the policy.
        assert_eq!(
            s.on_event(&seg(msg::Segment::TAMP, msg::Segment::START, 4)),
            Change::Stop
        );
    }

    #[test]
    fn actions_become_the_exporters_velocities() {
        // The exporter's scaling (0.05 m, 0.5 rad per step) at 20 Hz.
        let scale = Scaling {
            linear_m_per_s: 1.0,
            angular_rad_per_s: 10.0,
        };
        let c = command_of(&[1.0, -0.5, 0.0, 0.2, 0.0, -1.0, 0.3], scale);
        assert_eq!(c.twist.linear_m_per_s, [1.0, -0.5, 0.0]);
        let [ax, ay, az] = c.twist.angular_rad_per_s;
        assert!((ax - 2.0).abs() < 1e-6 && ay == 0.0 && az == -10.0);
        assert_eq!(c.gripper, 1.0);
        // Out of range or non-finite actions never command more than the scale.
        let c = command_of(&[5.0, f32::NAN, -9.0, 0.0, 0.0, 0.0, -0.1], scale);
        assert_eq!(c.twist.linear_m_per_s, [1.0, 0.0, -1.0]);
        assert_eq!(c.gripper, -1.0);
    }
}
