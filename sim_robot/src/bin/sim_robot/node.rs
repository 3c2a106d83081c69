//! `sim_robot`: the simulated Panda as a ROS 2 node, with the interface of a ros2_control
//! Franka Panda with a camera (DESIGN.md's ROS graph table), in its namespace:
//!
//! publishes `joint_states`, `ee_pose`, `objects/ground_truth`, `task_state` (latched) every
//! control step, `objects/operator_view` (the true poses, for the scripted operator only:
//! decision 0007) every control step while someone subscribes, `camera/front/points`,
//! `camera/front/image_raw` and `camera/wrist/image_raw` at their rates while someone
//! subscribes, and `/clock`; subscribes to
//! `joint_position_controller/commands`, `osc_controller/delta_twist_cmds` and
//! `gripper_controller/commands`; serves `controller_manager/switch_controller` and `reset`.
//!
//! Run with `--help` for the parameters. Everything that opens DDS in tests runs inside
//! `scripts/netns-run`.

use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use hitl_ros::config::NodeSpec;
use hitl_ros::convert::twist_from_msg;
use hitl_ros::isolation::Isolation;
use hitl_ros::node::{create_node, RosNode};
use hitl_ros::params::{ParamDecl, Params};
use hitl_ros::qos;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::{
    builtin_interfaces::msg::Time, geometry_msgs::msg as geometry_msgs, rosgraph_msgs::msg::Clock,
    sensor_msgs::msg as sensor_msgs, std_msgs::msg as std_msgs,
};
use hitl_tamp_msgs::std_ext::controller_manager_msgs::srv::{
    SwitchController, SwitchControllerRequest, SwitchControllerResponse,
};
use hitl_tamp_msgs::std_ext::sensor_msgs::msg::{Image, PointCloud2};
use hitl_tamp_msgs::{msg, srv, RosMessage, RosService};
use ros2_client::{MessageTypeName, Publisher, Server, Subscription};
use sim_robot::ros::{self as conv, time_from_s};
use sim_robot::sim::load_task;
use sim_robot::{CommandError, NoiseLevel, SimConfig, Simulator, Strictness};

fn spec() -> NodeSpec {
    NodeSpec::new(
        "sim_robot",
        "Simulated Franka Panda with a task scene, behaving like a ros2_control robot with a camera.",
    )
    .usage("sim_robot [--ros-args ...]")
    .params([
        ParamDecl::string("task", "square")
            .one_of(&hitl_core::task::builtin_names())
            .describe("task of the first episode (a task file shipped with hitl_core)"),
        ParamDecl::integer("seed", 0)
            .range_i64(0, i64::from(u32::MAX))
            .describe("seed of the first episode's initial state"),
        ParamDecl::integer("noise_level", 0)
            .range_i64(0, 2)
            .describe("pose noise of objects/ground_truth: 0 none, 1 L1 (5 mm / 5 deg), 2 L2 (10 mm / 10 deg)"),
        ParamDecl::double("control_rate_hz", 20.0)
            .units("Hz")
            .range_f64(1.0, 1000.0)
            .read_only()
            .describe("control rate; one simulation step and one state publication per period"),
        ParamDecl::integer("physics_substeps", 10)
            .range_i64(1, 100)
            .read_only()
            .describe("physics steps per control period"),
        ParamDecl::double("time_scale", 1.0)
            .range_f64(0.0, 1000.0)
            .describe("simulated seconds per wall-clock second; 0 runs as fast as possible"),
        ParamDecl::bool("publish_clock", true)
            .describe("publish the simulation time on /clock (for nodes with use_sim_time)"),
        ParamDecl::double("stale_timeout_s", 0.1)
            .units("s")
            .range_f64(0.01, 10.0)
            .read_only()
            .describe("an OSC twist older than this (from its reception) halts the arm"),
        ParamDecl::double("front_points_rate_hz", 2.0)
            .units("Hz")
            .range_f64(0.0, 30.0)
            .describe("camera/front/points rate in simulated time (0 off; rendered only while subscribed)"),
        ParamDecl::double("front_image_rate_hz", 20.0)
            .units("Hz")
            .range_f64(0.0, 100.0)
            .describe("camera/front/image_raw rate in simulated time (0 off; rendered only while subscribed)"),
        ParamDecl::double("wrist_image_rate_hz", 20.0)
            .units("Hz")
            .range_f64(0.0, 100.0)
            .describe("camera/wrist/image_raw rate in simulated time (0 off; rendered only while subscribed)"),
        ParamDecl::integer("cloud_width", 640)
            .units("px")
            .range_i64(8, 4096)
            .read_only()
            .describe("point cloud columns"),
        ParamDecl::integer("cloud_height", 480)
            .units("px")
            .range_i64(8, 4096)
            .read_only()
            .describe("point cloud rows"),
        ParamDecl::integer("image_size", 84)
            .units("px")
            .range_i64(8, 1024)
            .read_only()
            .describe("width and height of the RGB images"),
        ParamDecl::bool("depth_noise", true).describe("add depth noise to the point cloud"),
        ParamDecl::string("base_frame_id", "panda_link0")
            .describe("frame of ee_pose, objects/ground_truth and camera/front/points"),
    ])
}

fn sim_config(p: &Params) -> Result<SimConfig> {
    let mut c = SimConfig {
        control_rate_hz: p.f64("control_rate_hz")?,
        substeps: u32::try_from(p.i64("physics_substeps")?)?,
        ..SimConfig::default()
    };
    c.osc.stale_timeout_s = p.f64("stale_timeout_s")?;
    c.osc.halt_time_s = c.osc.halt_time_s.min(c.osc.stale_timeout_s);
    c.front_cloud_camera.width = u32::try_from(p.i64("cloud_width")?)?;
    c.front_cloud_camera.height = u32::try_from(p.i64("cloud_height")?)?;
    let size = u32::try_from(p.i64("image_size")?)?;
    for cam in [&mut c.front_image_camera, &mut c.wrist_image_camera] {
        cam.width = size;
        cam.height = size;
    }
    c.depth_noise.enabled = p.bool("depth_noise")?;
    Ok(c)
}

fn type_name(package: &str, name: &str) -> MessageTypeName {
    MessageTypeName::new(package, name)
}

/// A camera topic published at a rate in simulated time while it has subscribers.
struct CameraTopic<M: serde::Serialize> {
    /// Shared with the camera's thread, which publishes; the control loop only asks it for
    /// its subscribers.
    publisher: Arc<Publisher<M>>,
    rate_hz: f64,
    next_s: f64,
}

impl<M: serde::Serialize> CameraTopic<M> {
    /// Whether to render now (due, and somebody listens).
    fn due(&mut self, node: &RosNode, now_s: f64) -> bool {
        if self.rate_hz <= 0.0 || now_s + 1e-9 < self.next_s {
            return false;
        }
        self.next_s = self.next_s.max(now_s - 1.0 / self.rate_hz) + 1.0 / self.rate_hz;
        self.publisher.get_subscription_count(node.node()) > 0
    }
}

/// A camera rendered and published on its own thread (issue 15): the control loop hands it a
/// copy of the scene at the step the camera is due; `joint_states` never waits for a render nor
/// for a 4.9 MB cloud's write (a reliable writer whose send window is full waits up to
/// `qos::WHEN_FULL`). A frame that falls due while the previous one is still being rendered or
/// written is skipped (counted), never queued.
struct CameraWorker {
    jobs: std::sync::mpsc::Sender<(sim_robot::sim::CameraJob, Time)>,
    done: std::sync::mpsc::Receiver<()>,
    busy: bool,
    skipped: u64,
}

impl CameraWorker {
    fn spawn<M: serde::Serialize + 'static>(
        name: &str,
        publisher: Arc<Publisher<M>>,
        render: impl Fn(&sim_robot::sim::CameraJob, Time) -> M + Send + 'static,
    ) -> Result<Self>
    where
        Publisher<M>: Send + Sync,
    {
        let (jobs, job_rx) = std::sync::mpsc::channel::<(sim_robot::sim::CameraJob, Time)>();
        let (done_tx, done) = std::sync::mpsc::channel();
        let thread = name.to_owned();
        std::thread::Builder::new()
            .name(name.to_owned())
            .spawn(move || {
                for (job, stamp) in job_rx {
                    if publisher.publish(render(&job, stamp)).is_err() {
                        log::debug!("{thread}: a frame was not written (send window full)");
                    }
                    if done_tx.send(()).is_err() {
                        break;
                    }
                }
            })
            .with_context(|| format!("starting the {name} thread"))?;
        Ok(Self {
            jobs,
            done,
            busy: false,
            skipped: 0,
        })
    }

    /// Hands a due frame to the thread, or skips it while the previous one renders.
    fn submit(&mut self, job: impl FnOnce() -> sim_robot::sim::CameraJob, stamp: &Time) {
        if self.busy {
            self.skipped += 1;
        } else if self.jobs.send((job(), stamp.clone())).is_ok() {
            self.busy = true;
        }
    }

    /// Notes a frame the thread has finished writing, if any.
    fn poll(&mut self) {
        if self.done.try_recv().is_ok() {
            self.busy = false;
        }
    }
}

struct Io {
    joint_states: Publisher<sensor_msgs::JointState>,
    ee_pose: Publisher<geometry_msgs::PoseStamped>,
    objects: Publisher<msg::ObjectStateArray>,
    /// The true poses, what a person watching the robot sees (decision 0007): for the scripted
    /// operator, never for the planner.
    operator_view: Publisher<msg::ObjectStateArray>,
    task_state: Publisher<msg::TaskState>,
    clock: Option<Publisher<Clock>>,
    points: CameraTopic<PointCloud2>,
    front_image: CameraTopic<Image>,
    wrist_image: CameraTopic<Image>,
    joint_cmd: Subscription<std_msgs::Float64MultiArray>,
    twist_cmd: Subscription<geometry_msgs::TwistStamped>,
    gripper_cmd: Subscription<std_msgs::Float64MultiArray>,
    switch: Server<SwitchControllerRequest, SwitchControllerResponse>,
    reset: Server<srv::ResetSceneRequest, srv::ResetSceneResponse>,
}

fn open(node: &mut RosNode, p: &Params) -> Result<Io> {
    let sensor = qos::sensor();
    let command = qos::command();
    let service = qos::service();
    fn camera<M: serde::Serialize>(
        node: &mut RosNode,
        topic: &str,
        ty: MessageTypeName,
        rate_hz: f64,
    ) -> Result<CameraTopic<M>> {
        let publisher = Arc::new(node.create_publisher(topic, ty, &qos::sensor())?);
        Ok(CameraTopic {
            publisher,
            rate_hz,
            next_s: 0.0,
        })
    }
    Ok(Io {
        joint_states: node.create_publisher(
            "joint_states",
            type_name("sensor_msgs", "JointState"),
            &sensor,
        )?,
        ee_pose: node.create_publisher(
            "ee_pose",
            type_name("geometry_msgs", "PoseStamped"),
            &sensor,
        )?,
        objects: node.create_publisher(
            "objects/ground_truth",
            msg::ObjectStateArray::message_type_name(),
            &sensor,
        )?,
        operator_view: node.create_publisher(
            "objects/operator_view",
            msg::ObjectStateArray::message_type_name(),
            &sensor,
        )?,
        task_state: node.create_publisher(
            "task_state",
            msg::TaskState::message_type_name(),
            &qos::latched(),
        )?,
        clock: if p.bool("publish_clock")? {
            Some(node.create_publisher("/clock", type_name("rosgraph_msgs", "Clock"), &sensor)?)
        } else {
            None
        },
        points: camera(
            node,
            "camera/front/points",
            type_name("sensor_msgs", "PointCloud2"),
            p.f64("front_points_rate_hz")?,
        )?,
        front_image: camera(
            node,
            "camera/front/image_raw",
            type_name("sensor_msgs", "Image"),
            p.f64("front_image_rate_hz")?,
        )?,
        wrist_image: camera(
            node,
            "camera/wrist/image_raw",
            type_name("sensor_msgs", "Image"),
            p.f64("wrist_image_rate_hz")?,
        )?,
        joint_cmd: node.create_subscription(
            "joint_position_controller/commands",
            type_name("std_msgs", "Float64MultiArray"),
            &command,
        )?,
        twist_cmd: node.create_subscription(
            "osc_controller/delta_twist_cmds",
            type_name("geometry_msgs", "TwistStamped"),
            &command,
        )?,
        gripper_cmd: node.create_subscription(
            "gripper_controller/commands",
            type_name("std_msgs", "Float64MultiArray"),
            &command,
        )?,
        switch: node.create_server(
            "controller_manager/switch_controller",
            &SwitchController::service_type_name(),
            &service,
        )?,
        reset: node.create_server("reset", &srv::ResetScene::service_type_name(), &service)?,
    })
}

fn log_drop(result: Result<(), CommandError>) {
    match result {
        Ok(()) => {}
        // As on a ros2_control robot, an inactive controller does not act on its commands.
        Err(e @ CommandError::Inactive { .. }) => log::debug!("{e}"),
        Err(e) => log::warn!("{e}"),
    }
}

fn handle_reset(sim: &mut Simulator, req: &srv::ResetSceneRequest) -> srv::ResetSceneResponse {
    let fail = |message: String| srv::ResetSceneResponse {
        success: false,
        message,
    };
    let Some(noise) = NoiseLevel::from_msg(req.noise_level) else {
        return fail(format!(
            "noise_level {} is not NONE, L1 or L2",
            req.noise_level
        ));
    };
    let name = if req.task.is_empty() {
        sim.task().name.clone()
    } else {
        req.task.clone()
    };
    let task = match load_task(&name) {
        Ok(t) => t,
        Err(e) => return fail(e.to_string()),
    };
    match sim.reset(task, u64::from(req.seed), noise) {
        Ok(()) => srv::ResetSceneResponse {
            success: true,
            message: format!(
                "task {name}, seed {}, noise {:?}: {} objects",
                req.seed,
                noise,
                sim.world().objects().len()
            ),
        },
        Err(e) => fail(e.to_string()),
    }
}

fn handle_switch(sim: &mut Simulator, req: &SwitchControllerRequest) -> SwitchControllerResponse {
    let Some(strictness) = Strictness::from_msg(req.strictness) else {
        return SwitchControllerResponse {
            ok: false,
            message: format!("unknown strictness {}", req.strictness),
        };
    };
    match sim.switch_controllers(
        &req.activate_controllers,
        &req.deactivate_controllers,
        strictness,
    ) {
        Ok(active) => SwitchControllerResponse {
            ok: true,
            message: format!(
                "active: {}",
                active
                    .iter()
                    .map(|c| c.ros_name())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        },
        Err(e) => SwitchControllerResponse {
            ok: false,
            message: e.to_string(),
        },
    }
}

fn wall_stamp(node: &RosNode) -> Time {
    node.stamp_now()
}

fn run() -> Result<ExitCode> {
    let Some(config) = hitl_ros::node::start(&spec())? else {
        return Ok(ExitCode::SUCCESS);
    };
    let p = config.params().clone();
    let noise = NoiseLevel::from_msg(u8::try_from(p.i64("noise_level")?)?)
        .context("noise_level must be 0, 1 or 2")?;
    let seed = u64::try_from(p.i64("seed")?)?;
    let mut sim = Simulator::new(sim_config(&p)?, load_task(p.str("task")?)?, seed, noise)?;
    let base_frame = p.str("base_frame_id")?.to_string();
    let use_sim_time = p.bool("use_sim_time")?;

    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("installing the SIGINT/SIGTERM handler")?;

    let mut node = create_node(&config, Isolation::FromEnv)?;
    let mut io = open(&mut node, &p)?;
    log::info!(
        "{} up: task {}, seed {seed}, {} Hz, {} substeps",
        config.fully_qualified_name(),
        sim.task().name,
        sim.config().control_rate_hz,
        sim.config().substeps
    );

    let cloud_frame = base_frame.clone();
    let mut points_worker = CameraWorker::spawn(
        "camera_points",
        Arc::clone(&io.points.publisher),
        move |job, stamp| conv::cloud_msg(&job.render_cloud(), conv::header(stamp, &cloud_frame)),
    )?;
    let image_worker = |name: &str, topic: &CameraTopic<Image>, frame: &'static str| {
        CameraWorker::spawn(name, Arc::clone(&topic.publisher), move |job, stamp| {
            conv::image_msg(&job.render_rgb(), conv::header(stamp, frame))
        })
    };
    let mut front_worker = image_worker(
        "camera_front",
        &io.front_image,
        "front_camera_optical_frame",
    )?;
    let mut wrist_worker = image_worker(
        "camera_wrist",
        &io.wrist_image,
        "wrist_camera_optical_frame",
    )?;

    let period_s = sim.config().control_period_s();
    // Simulated time since the node started (monotonic across resets; /clock and stamps).
    let mut clock_s = 0.0;
    let mut anchor = (Instant::now(), 0.0_f64);
    while !stop.load(Ordering::SeqCst) {
        // Commands.
        while let Ok(Some((m, _))) = io.joint_cmd.take() {
            log_drop(sim.command_joint_positions(&m.data));
        }
        while let Ok(Some((m, _))) = io.twist_cmd.take() {
            match twist_from_msg(&m.twist) {
                Ok(t) => {
                    let [lx, ly, lz] = t.linear_m_per_s;
                    let [ax, ay, az] = t.angular_rad_per_s;
                    let now = sim.time_s();
                    log_drop(sim.command_twist(&[lx, ly, lz, ax, ay, az], now));
                }
                Err(e) => log::warn!("osc_controller: {e}; command dropped"),
            }
        }
        while let Ok(Some((m, _))) = io.gripper_cmd.take() {
            log_drop(sim.command_gripper(&m.data));
        }
        // Services.
        while let Ok(Some((id, req))) = io.switch.receive_request() {
            let resp = handle_switch(&mut sim, &req);
            log::info!("switch_controller: {}", resp.message);
            if io.switch.send_response(id, resp).is_err() {
                log::warn!("switch_controller: could not send the response");
            }
        }
        while let Ok(Some((id, req))) = io.reset.receive_request() {
            let resp = handle_reset(&mut sim, &req);
            log::info!("reset: {}", resp.message);
            if io.reset.send_response(id, resp).is_err() {
                log::warn!("reset: could not send the response");
            }
        }

        let report = sim.step();
        clock_s += period_s;
        if let Some((a, b)) = report.arm_blocked_by {
            log::debug!("arm stopped by contact: {a:?} against {b:?}");
        }

        // State.
        let stamp = if use_sim_time {
            time_from_s(clock_s)
        } else {
            wall_stamp(&node)
        };
        let hdr = |frame: &str| conv::header(stamp.clone(), frame);
        if let Some(clock) = &io.clock {
            let _ = clock.publish(Clock {
                clock: time_from_s(clock_s),
            });
        }
        let _ = io
            .joint_states
            .publish(conv::joint_state_msg(&sim.joint_state(), hdr("")));
        let _ = io.ee_pose.publish(conv::pose_stamped_msg(
            &sim.ee_pose_in_base(),
            hdr(&base_frame),
        ));
        let _ = io
            .objects
            .publish(conv::objects_msg(&sim.objects(true), hdr(&base_frame)));
        if io.operator_view.get_subscription_count(node.node()) > 0 {
            let _ = io
                .operator_view
                .publish(conv::objects_msg(&sim.objects(false), hdr(&base_frame)));
        }
        match sim.task_status() {
            Ok(status) => {
                let _ = io
                    .task_state
                    .publish(conv::task_state_msg(&status, hdr(&base_frame)));
            }
            Err(e) => log::error!("task state: {e}"),
        }
        // The cameras run on the node's clock, not on the episode's: the episode time restarts
        // at 0 on every reset, and scheduled on it the cameras fell silent after a reset until
        // the new episode was as old as the previous one (regression: dds_node's reset check).
        let t = clock_s;
        points_worker.poll();
        front_worker.poll();
        wrist_worker.poll();
        if io.points.due(&node, t) {
            points_worker.submit(|| sim.front_cloud_job(), &stamp);
        }
        if io.front_image.due(&node, t) {
            front_worker.submit(|| sim.front_image_job(), &stamp);
        }
        if io.wrist_image.due(&node, t) {
            wrist_worker.submit(|| sim.wrist_image_job(), &stamp);
        }

        // Pacing: simulated time runs time_scale times as fast as the wall clock.
        let time_scale = node.params().f64("time_scale").unwrap_or(1.0);
        if time_scale > 0.0 {
            let due = anchor.0 + Duration::from_secs_f64((clock_s - anchor.1) / time_scale);
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            } else if now - due > Duration::from_millis(500) {
                // Far behind (slow machine or a time_scale change): start pacing afresh.
                anchor = (now, clock_s);
            }
        } else {
            anchor = (Instant::now(), clock_s);
        }
    }
    log::info!(
        "{} stopping (camera frames skipped while the previous one rendered: points {}, front {}, wrist {})",
        config.fully_qualified_name(),
        points_worker.skipped,
        front_worker.skipped,
        wrist_worker.skipped
    );
    Ok(ExitCode::SUCCESS)
}

/// The node's entry point (called by `main.rs`).
pub fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("sim_robot: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hitl_ros::config::{self, Startup};

    #[test]
    fn help_lists_every_parameter_with_units() {
        let Startup::Help(text) =
            config::init_from(&spec(), ["--help"], None, |_| unreachable!()).unwrap()
        else {
            panic!("--help gives help")
        };
        for name in [
            "task",
            "seed",
            "noise_level",
            "time_scale",
            "front_points_rate_hz",
        ] {
            assert!(text.contains(name), "{name} missing from:\n{text}");
        }
        assert!(text.contains("Hz"));
    }

    #[test]
    fn parameters_reach_the_simulator_configuration() {
        let args = [
            "--ros-args",
            "-p",
            "cloud_width:=320",
            "-p",
            "image_size:=64",
            "-p",
            "stale_timeout_s:=0.2",
            "-p",
            "physics_substeps:=20",
        ];
        let Startup::Run(config) =
            config::init_from(&spec(), args, None, |_| unreachable!()).unwrap()
        else {
            panic!("no --help")
        };
        let c = sim_config(config.params()).unwrap();
        assert_eq!(c.front_cloud_camera.width, 320);
        assert_eq!(c.wrist_image_camera.height, 64);
        assert_eq!(c.osc.stale_timeout_s, 0.2);
        assert_eq!(c.substeps, 20);
        // Out of range is refused at start-up.
        let bad = config::init_from(
            &spec(),
            ["--ros-args", "-p", "noise_level:=3"],
            None,
            |_| unreachable!(),
        );
        assert!(bad.is_err());
    }
}
