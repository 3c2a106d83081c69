//! Records a simulated episode as the recorder would, and replays exported actions through the
//! simulator's OSC (the check of `export_robomimic.py`'s action scaling; issue 6).
//!
//! ```text
//! cargo run -p bags --example osc_replay -- record DIR [--task square] [--seed 3] [--max-steps 600] [--images]
//! cargo run -p bags --example osc_replay -- replay INPUT.json
//! ```
//!
//! `record` runs `sim_robot`'s library in-process (no DDS): a [`Simulator`] of the task reset
//! with the seed, the OSC active, and the scripted operator doing the whole task
//! (`full_teleop`, the conventional baseline) until it says done. Every control step it writes
//! what the `sim_robot` node publishes (`joint_states`, `ee_pose`, `objects/ground_truth`,
//! `task_state`, and with `--images` the two cameras) and what the gate forwards to the robot
//! (`osc_controller/delta_twist_cmds`, `gripper_controller/commands`), framed by the gate's
//! `episode` START/END and one HUMAN `segment`; topics, types, QoS and `custom_data` are the
//! recorder's (`bags::recorder::recorded_topics`), in `/robot_0`. Log times are simulated time.
//!
//! `replay` reads a JSON object `{task, seed, q0 (7 arm joints, rad), finger_m, actions (N × 7,
//! robomimic OSC_POSE: delta position / max_delta_pos_m, delta axis-angle / max_delta_rot_rad,
//! gripper ±1), max_delta_pos_m, max_delta_rot_rad}`, builds the simulator of `task` reset with
//! `seed`, puts the arm at `q0`, activates the OSC and, per action, commands the twist
//! `delta / control period` and the gripper value for one control step. It prints one JSON
//! line: `ee_pos` and `ee_quat` (x, y, z, w) after each action, base frame; `success` and
//! `holding` (the task's goal literals that hold at the end).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use bags::constraints::pose_msg;
use bags::encoder::{EncoderOptions, Topic};
use bags::recorder::{recorded_topics, TopicSelection};
use bags::{cdr, msgdef, BagWriter};
use clap::{Parser, Subcommand};
use hitl_core::se3::pose_to_xyz_quat_xyzw;
use hitl_tamp_msgs::msg::{
    EpisodeEvent, Literal, ObjectState, ObjectStateArray, Segment, TaskState,
};
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::builtin_interfaces::msg::Time;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::geometry_msgs::msg::{
    PoseStamped, Twist, TwistStamped, Vector3 as Vector3Msg,
};
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::sensor_msgs::msg::{Image, JointState};
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::std_msgs::msg::{Float64MultiArray, Header};
use serde::Deserialize;
use sim_robot::operator::model::HumanModel;
use sim_robot::operator::trial::{observe, use_osc};
use sim_robot::operator::{NeededAction, ScriptedOperator};
use sim_robot::sim::JOINT_NAMES;
use sim_robot::{NoiseLevel, SimConfig, Simulator};

#[derive(Parser)]
#[command(about = "Record a simulated episode as a bag; replay exported actions through the OSC")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Record one full-teleop episode of the scripted operator as a bag directory.
    Record {
        /// The bag directory to create (must not exist).
        dir: PathBuf,
        /// Task.
        #[arg(long, default_value = "square")]
        task: String,
        /// Scene and operator seed.
        #[arg(long, default_value_t = 3)]
        seed: u64,
        /// Longest episode, control steps.
        #[arg(long, default_value_t = 600)]
        max_steps: u64,
        /// Also render and record the two 84×84 cameras every step.
        #[arg(long)]
        images: bool,
    },
    /// Replay actions through the OSC; prints the end-effector path as JSON.
    Replay {
        /// The input JSON (see the module documentation).
        input: PathBuf,
    },
}

const ROBOT: &str = "robot_0";
const EPISODE_ID: &str = "robot_0/0000";
/// Log time of the first step, ns (any fixed origin: the bag's times are simulated time).
const T0_NS: u64 = 1_000_000_000_000;

fn stamp(ns: u64) -> Time {
    Time {
        sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
        nanosec: u32::try_from(ns % 1_000_000_000).unwrap_or(0),
    }
}

fn header(ns: u64, frame: &str) -> Header {
    Header {
        stamp: stamp(ns),
        frame_id: frame.into(),
    }
}

/// `Attached(a, b)` → the message literal.
fn literal(text: &str) -> Option<Literal> {
    let (pred, rest) = text.split_once('(')?;
    let args = rest.strip_suffix(')')?;
    Some(Literal {
        predicate: pred.trim().into(),
        args: args.split(',').map(|a| a.trim().to_string()).collect(),
        negated: false,
    })
}

fn image_msg(ns: u64, frame: &str, img: &sim_robot::render::RgbImage) -> Image {
    Image {
        header: header(ns, frame),
        height: img.height,
        width: img.width,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: img.width * 3,
        data: img.data.clone(),
    }
}

fn record(dir: &Path, task: &str, seed: u64, max_steps: u64, images: bool) -> Result<u64> {
    let mut sim = Simulator::builtin(SimConfig::default(), task, seed, NoiseLevel::None)
        .with_context(|| format!("simulator of task {task}"))?;
    let mut human = ScriptedOperator::new(sim.task().clone(), HumanModel::default(), seed)?;
    if !human.supports(NeededAction::FullTeleop) {
        bail!("the scripted operator cannot do all of task {task}");
    }
    let period_ns = (sim.config().control_period_s() * 1e9).round() as u64;
    let selection = TopicSelection {
        images,
        points: false,
        estimated_objects: false,
    };
    let mut w = BagWriter::create(dir, msgdef::builtin(), EncoderOptions::default())?;
    let mut ids = std::collections::BTreeMap::new();
    for t in recorded_topics(selection) {
        let topic = Topic {
            name: format!("/{ROBOT}/{}", t.name),
            type_name: t.type_name.into(),
            offered_qos_profiles: vec![t.qos.offered()],
        };
        ids.insert(t.name, w.add_topic(&topic)?);
    }
    let id = |name: &str| ids[name];
    for (k, v) in [
        ("episode_id", EPISODE_ID.to_string()),
        ("robot", ROBOT.into()),
        ("task", task.into()),
        ("seed", seed.to_string()),
        ("mode", "FULL_TELEOP".into()),
        ("operator", "scripted".into()),
        ("start_stamp_ns", T0_NS.to_string()),
    ] {
        w.set_custom_data(k, &v)?;
    }
    let event = |kind: u8, ns: u64, outcome: u8, message: &str| EpisodeEvent {
        header: header(ns, ""),
        event: kind,
        episode_id: EPISODE_ID.into(),
        robot: ROBOT.into(),
        task: task.into(),
        seed: u32::try_from(seed).unwrap_or(u32::MAX),
        mode: 2,
        operator: "scripted".into(),
        outcome,
        message: message.into(),
    };
    let segment = |kind: u8, ns: u64, success: bool| Segment {
        header: header(ns, ""),
        episode_id: EPISODE_ID.into(),
        segment_index: 0,
        kind: Segment::HUMAN,
        event: kind,
        action: "full_teleop".into(),
        action_args: Vec::new(),
        success,
    };
    let start = T0_NS - 2;
    w.write(
        id("episode"),
        start,
        start,
        &cdr::encode(&event(EpisodeEvent::START, start, 0, ""))?,
    )?;
    w.write(
        id("segment"),
        start + 1,
        start + 1,
        &cdr::encode(&segment(Segment::START, start + 1, false))?,
    )?;
    use_osc(&mut sim).map_err(|e| anyhow::anyhow!("{e}"))?;
    human.hand_off(NeededAction::FullTeleop, sim.time_s());
    let base = "panda_link0";
    let mut done = false;
    let mut step = 0u64;
    // One state per control step, then the human's command for the next period.
    while step < max_steps {
        let t = T0_NS + step * period_ns;
        // What the sim node publishes after a control step, in its order.
        let js = sim.joint_state();
        let joints = JointState {
            header: header(t, ""),
            name: JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
            position: js.position.to_vec(),
            velocity: js.velocity.to_vec(),
            effort: Vec::new(),
        };
        w.write(id("joint_states"), t, t, &cdr::encode(&joints)?)?;
        let ee = PoseStamped {
            header: header(t, base),
            pose: pose_msg(&sim.ee_pose_in_base()),
        };
        w.write(id("ee_pose"), t + 1, t, &cdr::encode(&ee)?)?;
        let status = sim.task_status()?;
        let state = TaskState {
            header: header(t, ""),
            task: task.into(),
            seed: u32::try_from(seed).unwrap_or(u32::MAX),
            holding: status.holding().into_iter().filter_map(literal).collect(),
            success: status.report.success,
            step: sim.step_count(),
        };
        w.write(id("task_state"), t + 2, t, &cdr::encode(&state)?)?;
        if images {
            let front = image_msg(t, "front_camera", &sim.render_front_image());
            w.write(
                id("camera/front/image_raw"),
                t + 3,
                t,
                &cdr::encode(&front)?,
            )?;
            let wrist = image_msg(t, "wrist_camera", &sim.render_wrist_image());
            w.write(
                id("camera/wrist/image_raw"),
                t + 4,
                t,
                &cdr::encode(&wrist)?,
            )?;
        }
        let objects = ObjectStateArray {
            header: header(t, base),
            objects: sim
                .objects(false)
                .into_iter()
                .map(|o| ObjectState {
                    name: o.name.clone(),
                    kind: o.name,
                    pose: pose_msg(&o.pose_in_base),
                    ..ObjectState::default()
                })
                .collect(),
        };
        w.write(
            id("objects/ground_truth"),
            t + 5,
            t,
            &cdr::encode(&objects)?,
        )?;
        // The human sees this state and commands the next period; the gate forwards it. A
        // segment ends when the human says done (the gate then stops forwarding).
        let cmd = human.step(&observe(&sim)?);
        if cmd.segment_done {
            done = true;
            break;
        }
        let c = t + period_ns / 2;
        let twist = TwistStamped {
            header: header(c, base),
            twist: Twist {
                linear: Vector3Msg {
                    x: cmd.twist[0],
                    y: cmd.twist[1],
                    z: cmd.twist[2],
                },
                angular: Vector3Msg {
                    x: cmd.twist[3],
                    y: cmd.twist[4],
                    z: cmd.twist[5],
                },
            },
        };
        w.write(
            id("osc_controller/delta_twist_cmds"),
            c,
            c,
            &cdr::encode(&twist)?,
        )?;
        let grip = Float64MultiArray {
            data: vec![cmd.gripper],
            ..Float64MultiArray::default()
        };
        w.write(
            id("gripper_controller/commands"),
            c + 1,
            c + 1,
            &cdr::encode(&grip)?,
        )?;
        let now = sim.time_s();
        sim.command_twist(&cmd.twist, now)?;
        sim.command_gripper(&[cmd.gripper])?;
        sim.step();
        step += 1;
    }
    let success = done && sim.task_status()?.report.success;
    let end = T0_NS + step * period_ns + period_ns / 2 + 10;
    w.write(
        id("segment"),
        end,
        end,
        &cdr::encode(&segment(Segment::END, end, success))?,
    )?;
    let (outcome, name, message) = if success {
        (0u8, "SUCCESS", "goal satisfied")
    } else {
        (3u8, "HUMAN_FAILURE", "the operator did not finish")
    };
    w.write(
        id("episode"),
        end + 1,
        end + 1,
        &cdr::encode(&event(EpisodeEvent::END, end + 1, outcome, message))?,
    )?;
    for (k, v) in [
        ("outcome", name.to_string()),
        ("outcome_code", outcome.to_string()),
        ("outcome_message", message.into()),
        ("end_stamp_ns", (end + 1).to_string()),
    ] {
        w.set_custom_data(k, &v)?;
    }
    w.close()?;
    if !success {
        bail!("the scripted operator did not solve {task} (seed {seed}) in {max_steps} steps");
    }
    Ok(step)
}

#[derive(Deserialize)]
struct ReplayInput {
    task: String,
    seed: u64,
    q0: [f64; 7],
    finger_m: f64,
    actions: Vec<[f64; 7]>,
    max_delta_pos_m: f64,
    max_delta_rot_rad: f64,
}

fn replay(input: &Path) -> Result<serde_json::Value> {
    let text = std::fs::read_to_string(input).with_context(|| format!("{}", input.display()))?;
    let r: ReplayInput =
        serde_json::from_str(&text).with_context(|| format!("{}", input.display()))?;
    let mut sim = Simulator::builtin(SimConfig::default(), &r.task, r.seed, NoiseLevel::None)?;
    sim.world_mut().teleport_robot(&r.q0, r.finger_m);
    use_osc(&mut sim).map_err(|e| anyhow::anyhow!("{e}"))?;
    let period = sim.config().control_period_s();
    let mut pos = Vec::with_capacity(r.actions.len());
    let mut quat = Vec::with_capacity(r.actions.len());
    for a in &r.actions {
        let mut twist = [0.0; 6];
        for i in 0..3 {
            twist[i] = a[i] * r.max_delta_pos_m / period;
            twist[3 + i] = a[3 + i] * r.max_delta_rot_rad / period;
        }
        let now = sim.time_s();
        sim.command_twist(&twist, now)?;
        sim.command_gripper(&[a[6]])?;
        sim.step();
        let (p, q) = pose_to_xyz_quat_xyzw(&sim.ee_pose_in_base());
        pos.push(p);
        quat.push(q);
    }
    let status = sim.task_status()?;
    Ok(serde_json::json!({
        "ee_pos": pos,
        "ee_quat": quat,
        "success": status.report.success,
        "holding": status.holding(),
    }))
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Cmd::Record {
            dir,
            task,
            seed,
            max_steps,
            images,
        } => {
            let steps = record(&dir, &task, seed, max_steps, images)?;
            println!("{}", serde_json::json!({ "bag": dir, "steps": steps }));
        }
        Cmd::Replay { input } => println!("{}", replay(&input)?),
    }
    Ok(())
}
