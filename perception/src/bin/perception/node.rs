//! `perception`: object poses from the robot's depth camera, as a ROS 2 node in a robot's
//! namespace (DESIGN.md's ROS graph, decision 0005).
//!
//! - subscribes `camera/front/points` (sensor_msgs/PointCloud2: x, y, z + rgb, points in the
//!   robot base frame, as the simulator publishes them);
//! - publishes `objects/estimated` (hitl_tamp_msgs/ObjectStateArray) for every usable cloud:
//!   the task's objects (VISIBLE, OCCLUDED with the last pose, MISSING), then UNMATCHED
//!   clusters, poses in the cloud's frame, with confidence, ICP fitness and inlier RMSE;
//! - serves `estimate_objects` (hitl_tamp_msgs/srv/EstimateObjects): a one-shot estimate from
//!   the next cloud received after the request, without remembered poses.
//!
//! Clouds that cannot be used (empty, all NaN, a wrong layout, no table plane, another frame)
//! are logged and skipped. Run with `--help` for the parameters. Everything that opens DDS in
//! tests runs inside `scripts/netns-run`.

use std::collections::BTreeMap;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use hitl_ros::config::NodeSpec;
use hitl_ros::convert::{object_state_to_msg, pose_to_msg};
use hitl_ros::isolation::Isolation;
use hitl_ros::node::create_node;
use hitl_ros::params::{ParamDecl, Params};
use hitl_ros::qos;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::std_msgs::msg::Header;
use hitl_tamp_msgs::std_ext::sensor_msgs::msg::PointCloud2;
use hitl_tamp_msgs::{msg, srv, RosMessage, RosService, Validate};
use nalgebra::Vector3;
use perception::cloud::{CloudLayout, PointField};
use perception::pipeline::{Estimate, Pipeline, PipelineParams};
use perception::report::{ReportStatus, ReportedObject, Reporter};
use perception::task::default_task_models;
use ros2_client::{MessageTypeName, Publisher, Server, Subscription};

/// The simulator's front camera in the task's world frame (sim_robot's `default_front_pose`).
const SIM_FRONT_CAMERA_WORLD_M: [f64; 3] = [1.0, 0.0, 1.45];
/// The longest a service request may wait for a cloud, s.
const MAX_SERVICE_TIMEOUT_S: f64 = 60.0;
/// Repeated identical warnings about skipped clouds are logged at most this often.
const WARN_EVERY: Duration = Duration::from_secs(5);

fn spec() -> NodeSpec {
    NodeSpec::new(
        "perception",
        "Object poses from the depth camera's coloured point cloud (RANSAC table plane, DBSCAN, colour association, ICP).",
    )
    .usage("perception [--ros-args ...]")
    .params([
        ParamDecl::string("task", "square").one_of(&hitl_core::task::builtin_names()).describe(
            "task whose objects to estimate (a task file shipped with hitl_core); can be set while running",
        ),
        ParamDecl::double_array("camera_position_world_m", &SIM_FRONT_CAMERA_WORLD_M)
            .units("m")
            .length(3)
            .describe("where the depth camera is, in the task's world frame (default: the simulator's front camera); the pose stage needs the viewpoint"),
        ParamDecl::string("base_frame_id", "panda_link0").describe(
            "the robot base frame: clouds must be in it (an empty frame_id is taken as it); estimates are published in it",
        ),
        ParamDecl::double("occluded_hold_s", 5.0)
            .units("s")
            .range_f64(0.0, 3600.0)
            .describe("an object not seen is reported OCCLUDED with its last pose for this long (cloud time), then MISSING"),
        ParamDecl::bool("publish_unmatched", true)
            .describe("also publish clusters no model matched, as UNMATCHED"),
    ])
}

/// A task's models with a pipeline and a reporter.
struct TaskPipeline {
    pipeline: Pipeline,
    reporter: Reporter,
}

impl TaskPipeline {
    fn new(task_name: &str, hold_s: f64) -> Result<Self> {
        let task = hitl_core::task::builtin(task_name)
            .with_context(|| format!("no task {task_name:?} is shipped with hitl_core"))??;
        let models = default_task_models(&task)?;
        Ok(Self {
            pipeline: Pipeline::new(models.models(), PipelineParams::default())
                .with_priors(models.priors()),
            reporter: Reporter::new(models, hold_s),
        })
    }

    fn task(&self) -> &str {
        &self.reporter.models().task
    }

    /// Runs the pipeline on a cloud in the robot base frame.
    fn estimate(
        &self,
        layout: &CloudLayout,
        data: &[u8],
        camera_world_m: &Vector3<f64>,
    ) -> Result<Estimate, perception::PerceptionError> {
        let m = self.reporter.models();
        self.pipeline.estimate_pointcloud2_from(
            layout,
            data,
            &m.world_from_base,
            camera_world_m,
            &m.table,
        )
    }
}

/// The cloud's layout, checked against the message's own sizes.
fn layout_from_msg(m: &PointCloud2) -> CloudLayout {
    CloudLayout {
        width: m.width,
        height: m.height,
        fields: m
            .fields
            .iter()
            .map(|f| PointField {
                name: f.name.clone(),
                offset: f.offset,
                datatype: f.datatype,
                count: f.count,
            })
            .collect(),
        is_bigendian: m.is_bigendian,
        point_step: m.point_step,
        row_step: m.row_step,
    }
}

fn stamp_s(h: &Header) -> f64 {
    f64::from(h.stamp.sec) + f64::from(h.stamp.nanosec) * 1e-9
}

fn status_to_msg(s: ReportStatus) -> u8 {
    match s {
        ReportStatus::Visible => msg::ObjectState::VISIBLE,
        ReportStatus::Occluded => msg::ObjectState::OCCLUDED,
        ReportStatus::Missing => msg::ObjectState::MISSING,
        ReportStatus::Unmatched => msg::ObjectState::UNMATCHED,
    }
}

/// The message for reported objects.
fn objects_msg(objects: &[ReportedObject], header: Header) -> msg::ObjectStateArray {
    msg::ObjectStateArray {
        header,
        objects: objects
            .iter()
            .map(|o| msg::ObjectState {
                pose: pose_to_msg(&o.pose),
                status: status_to_msg(o.status),
                confidence: o.confidence as f32,
                fitness: o.fitness as f32,
                inlier_rmse_m: o.inlier_rmse_m as f32,
                mean_rgb: o.mean_rgb,
                ..object_state_to_msg(&o.name, &o.kind, &o.pose)
            })
            .collect(),
    }
}

/// A one-line summary of a report.
fn summary(objects: &[ReportedObject], estimate: &Estimate) -> String {
    let count = |s| objects.iter().filter(|o| o.status == s).count();
    format!(
        "{} visible, {} occluded, {} missing, {} unmatched; pipeline {:.1} ms",
        count(ReportStatus::Visible),
        count(ReportStatus::Occluded),
        count(ReportStatus::Missing),
        count(ReportStatus::Unmatched),
        estimate.timings.wall.total_ms
    )
}

/// A service request waiting for a cloud.
struct Pending {
    id: ros2_client::RmwRequestId,
    task: String,
    received: Instant,
    deadline: Instant,
}

/// Logs a skipped cloud, at most every [`WARN_EVERY`] for the same reason.
#[derive(Default)]
struct SkipLog {
    last: Option<(String, Instant)>,
    suppressed: usize,
}

impl SkipLog {
    fn skip(&mut self, reason: String) {
        let now = Instant::now();
        match &self.last {
            Some((r, t)) if *r == reason && now - *t < WARN_EVERY => self.suppressed += 1,
            _ => {
                let more = if self.suppressed > 0 {
                    format!(" ({} more skipped before)", self.suppressed)
                } else {
                    String::new()
                };
                log::warn!("camera/front/points: cloud skipped: {reason}{more}");
                self.last = Some((reason, now));
                self.suppressed = 0;
            }
        }
    }
}

struct Io {
    points: Subscription<PointCloud2>,
    estimated: Publisher<msg::ObjectStateArray>,
    service: Server<srv::EstimateObjectsRequest, srv::EstimateObjectsResponse>,
}

fn open(node: &mut hitl_ros::node::RosNode) -> Result<Io> {
    Ok(Io {
        points: node.create_subscription(
            "camera/front/points",
            MessageTypeName::new("sensor_msgs", "PointCloud2"),
            &qos::camera_reader(),
        )?,
        estimated: node.create_publisher(
            "objects/estimated",
            msg::ObjectStateArray::message_type_name(),
            &qos::sensor(),
        )?,
        service: node.create_server(
            "estimate_objects",
            &srv::EstimateObjects::service_type_name(),
            &qos::service(),
        )?,
    })
}

fn camera_position(p: &Params) -> Result<Vector3<f64>> {
    let v = p.f64_array("camera_position_world_m")?;
    if v.len() != 3 || v.iter().any(|x| !x.is_finite()) {
        bail!("camera_position_world_m must be 3 finite numbers, got {v:?}");
    }
    Ok(Vector3::new(v[0], v[1], v[2]))
}

/// The node's state between clouds.
struct State {
    current: TaskPipeline,
    /// Memory-less pipelines for service requests, by task.
    one_shot: BTreeMap<String, TaskPipeline>,
    pending: Vec<Pending>,
    skip_log: SkipLog,
    last_skip: Option<String>,
}

impl State {
    fn one_shot(&mut self, task: &str) -> Result<&mut TaskPipeline> {
        if !self.one_shot.contains_key(task) {
            self.one_shot
                .insert(task.to_string(), TaskPipeline::new(task, 0.0)?);
        }
        Ok(self.one_shot.get_mut(task).expect("inserted above"))
    }
}

fn respond(
    server: &Server<srv::EstimateObjectsRequest, srv::EstimateObjectsResponse>,
    id: ros2_client::RmwRequestId,
    resp: srv::EstimateObjectsResponse,
) {
    log::info!("estimate_objects: {}", resp.message);
    if server.send_response(id, resp).is_err() {
        log::warn!("estimate_objects: could not send the response");
    }
}

fn failure(message: String) -> srv::EstimateObjectsResponse {
    srv::EstimateObjectsResponse {
        success: false,
        message,
        objects: msg::ObjectStateArray::default(),
    }
}

/// Handles one cloud (taken from the subscription at `received`): the topic estimate, then
/// the service requests that arrived before it was taken.
fn on_cloud(
    state: &mut State,
    io: &Io,
    cloud: &PointCloud2,
    received: Instant,
    p: &Params,
) -> Result<()> {
    let base_frame = p.str("base_frame_id")?;
    let frame = if cloud.header.frame_id.is_empty() {
        base_frame
    } else {
        cloud.header.frame_id.as_str()
    };
    if frame != base_frame {
        let reason = format!("frame {frame:?} is not the base frame {base_frame:?} (no TF here)");
        state.skip_log.skip(reason.clone());
        state.last_skip = Some(reason);
        return Ok(());
    }
    let camera = camera_position(p)?;
    let layout = layout_from_msg(cloud);
    let header = Header {
        stamp: cloud.header.stamp.clone(),
        frame_id: frame.to_string(),
    };
    let t = stamp_s(&cloud.header);
    let unmatched = p.bool("publish_unmatched")?;
    match state.current.estimate(&layout, &cloud.data, &camera) {
        Ok(est) => {
            let objects = state.current.reporter.report(
                &est,
                &state.current.reporter.models().world_from_base.clone(),
                t,
                unmatched,
            );
            log::debug!("objects/estimated: {}", summary(&objects, &est));
            let m = objects_msg(&objects, header.clone());
            match m.validate() {
                Ok(()) => {
                    let _ = io.estimated.publish(m);
                }
                Err(e) => log::error!("objects/estimated not published: {e}"),
            }
            // Requests for the current task reuse this estimate.
            let current_task = state.current.task().to_string();
            let answer_now: Vec<Pending> = {
                let (ready, waiting): (Vec<_>, Vec<_>) = state
                    .pending
                    .drain(..)
                    .partition(|r| r.received <= received);
                state.pending = waiting;
                ready
            };
            for r in answer_now {
                let resp = if r.task == current_task {
                    let one = state.one_shot(&r.task)?;
                    let objects = one.reporter.report(
                        &est,
                        &one.reporter.models().world_from_base.clone(),
                        t,
                        unmatched,
                    );
                    (objects, summary_for(&est))
                } else {
                    let one = state.one_shot(&r.task)?;
                    match one.estimate(&layout, &cloud.data, &camera) {
                        Ok(e) => {
                            let w = one.reporter.models().world_from_base;
                            (one.reporter.report(&e, &w, t, unmatched), summary_for(&e))
                        }
                        Err(e) => {
                            respond(
                                &io.service,
                                r.id,
                                failure(format!(
                                    "task {}: the cloud gave no estimate: {e}",
                                    r.task
                                )),
                            );
                            continue;
                        }
                    }
                };
                let (objects, stats) = resp;
                let m = objects_msg(&objects, header.clone());
                let message = format!(
                    "task {}, cloud at {t:.3} s: {}{stats}",
                    r.task,
                    count_line(&objects)
                );
                respond(
                    &io.service,
                    r.id,
                    srv::EstimateObjectsResponse {
                        success: true,
                        message,
                        objects: m,
                    },
                );
            }
            state.last_skip = None;
        }
        Err(e) => {
            state.skip_log.skip(e.to_string());
            state.last_skip = Some(e.to_string());
        }
    }
    Ok(())
}

fn count_line(objects: &[ReportedObject]) -> String {
    let count = |s| objects.iter().filter(|o| o.status == s).count();
    format!(
        "{} visible, {} occluded, {} missing, {} unmatched",
        count(ReportStatus::Visible),
        count(ReportStatus::Occluded),
        count(ReportStatus::Missing),
        count(ReportStatus::Unmatched)
    )
}

fn summary_for(e: &Estimate) -> String {
    format!("; pipeline {:.1} ms", e.timings.wall.total_ms)
}

fn run() -> Result<ExitCode> {
    let Some(config) = hitl_ros::node::start(&spec())? else {
        return Ok(ExitCode::SUCCESS);
    };
    let p = config.params().clone();
    camera_position(&p)?;
    let hold_s = p.f64("occluded_hold_s")?;
    let mut state = State {
        current: TaskPipeline::new(p.str("task")?, hold_s)?,
        one_shot: BTreeMap::new(),
        pending: Vec::new(),
        skip_log: SkipLog::default(),
        last_skip: None,
    };

    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("installing the SIGINT/SIGTERM handler")?;

    let mut node = create_node(&config, Isolation::FromEnv)?;
    let io = open(&mut node)?;
    log::info!(
        "{} up: task {}, {} models",
        config.fully_qualified_name(),
        state.current.task(),
        state.current.reporter.models().objects.len()
    );

    // A task name that failed to load (so the error is logged once, not every loop).
    let mut refused_task: Option<String> = None;
    while !stop.load(Ordering::SeqCst) {
        let mut busy = false;
        let p = node.params();
        // The task can change while running (ros2 param set).
        let wanted = p.str("task")?.to_string();
        let hold_s = p.f64("occluded_hold_s")?;
        if wanted != state.current.task() && refused_task.as_deref() != Some(wanted.as_str()) {
            match TaskPipeline::new(&wanted, hold_s) {
                Ok(tp) => {
                    log::info!("task {} → {wanted}", state.current.task());
                    state.current = tp;
                    refused_task = None;
                }
                Err(e) => {
                    log::error!("task {wanted:?}: {e:#}; keeping {}", state.current.task());
                    refused_task = Some(wanted);
                }
            }
        }
        // The newest cloud; older queued ones are dropped (estimates must be current). It is
        // taken before this round's requests are read, so a request is answered from a cloud
        // taken after it arrived.
        let mut newest = None;
        while let Ok(Some((m, _))) = io.points.take() {
            newest = Some(m);
        }
        let taken = Instant::now();
        // Service requests wait for the next cloud.
        while let Ok(Some((id, req))) = io.service.receive_request() {
            busy = true;
            let task = if req.task.is_empty() {
                state.current.task().to_string()
            } else {
                req.task.clone()
            };
            if let Err(e) = state.one_shot(&task) {
                respond(&io.service, id, failure(format!("{e:#}")));
                continue;
            }
            if !(req.timeout_s.is_finite() && req.timeout_s >= 0.0) {
                respond(
                    &io.service,
                    id,
                    failure(format!(
                        "timeout_s must be finite and >= 0, got {}",
                        req.timeout_s
                    )),
                );
                continue;
            }
            let now = Instant::now();
            state.pending.push(Pending {
                id,
                task,
                received: now,
                deadline: now + Duration::from_secs_f64(req.timeout_s.min(MAX_SERVICE_TIMEOUT_S)),
            });
        }
        if let Some(cloud) = newest {
            busy = true;
            on_cloud(&mut state, &io, &cloud, taken, &p)?;
        }
        // Requests that waited too long.
        let now = Instant::now();
        let (expired, waiting): (Vec<_>, Vec<_>) =
            state.pending.drain(..).partition(|r| r.deadline <= now);
        state.pending = waiting;
        for r in expired {
            let why = state
                .last_skip
                .as_ref()
                .map_or(String::new(), |s| format!(" (last cloud skipped: {s})"));
            respond(
                &io.service,
                r.id,
                failure(format!(
                    "no usable cloud on camera/front/points within the timeout{why}"
                )),
            );
        }
        if !busy {
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    log::info!("{} stopping", config.fully_qualified_name());
    Ok(ExitCode::SUCCESS)
}

/// The node's entry point (called by `main.rs`).
pub fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("perception: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hitl_ros::config::{self, Startup};
    use hitl_tamp_msgs::std_ext::sensor_msgs::msg::PointField as PointFieldMsg;

    #[test]
    fn help_lists_every_parameter() {
        let Startup::Help(text) =
            config::init_from(&spec(), ["--help"], None, |_| unreachable!()).unwrap()
        else {
            panic!("--help gives help")
        };
        for name in [
            "task",
            "camera_position_world_m",
            "base_frame_id",
            "occluded_hold_s",
            "publish_unmatched",
        ] {
            assert!(text.contains(name), "{name} missing from:\n{text}");
        }
        let bad = config::init_from(
            &spec(),
            ["--ros-args", "-p", "camera_position_world_m:=[1.0, 2.0]"],
            None,
            |_| unreachable!(),
        );
        assert!(bad.is_err());
    }

    #[test]
    fn messages_carry_statuses_figures_and_frames() {
        let mut objects = vec![ReportedObject {
            name: "square_nut".into(),
            kind: "square_nut".into(),
            status: ReportStatus::Visible,
            pose: nalgebra::Isometry3::translation(0.5, 0.1, 0.01),
            confidence: 0.75,
            fitness: 0.9,
            inlier_rmse_m: 0.0012,
            mean_rgb: [0.8, 0.6, 0.1],
            observed_s: 3.0,
        }];
        for s in [
            ReportStatus::Occluded,
            ReportStatus::Missing,
            ReportStatus::Unmatched,
        ] {
            objects.push(ReportedObject {
                status: s,
                ..objects[0].clone()
            });
        }
        let m = objects_msg(
            &objects,
            Header {
                frame_id: "panda_link0".into(),
                ..Header::default()
            },
        );
        assert_eq!(m.header.frame_id, "panda_link0");
        let s: Vec<u8> = m.objects.iter().map(|o| o.status).collect();
        assert_eq!(
            s,
            [
                msg::ObjectState::VISIBLE,
                msg::ObjectState::OCCLUDED,
                msg::ObjectState::MISSING,
                msg::ObjectState::UNMATCHED
            ]
        );
        let o = &m.objects[0];
        assert_eq!(
            (o.name.as_str(), o.kind.as_str()),
            ("square_nut", "square_nut")
        );
        assert_eq!((o.confidence, o.fitness), (0.75, 0.9));
        assert!((o.inlier_rmse_m - 0.0012).abs() < 1e-9);
        assert_eq!(o.pose.position.x, 0.5);
        assert_eq!(o.pose.orientation.w, 1.0);
        m.validate().unwrap();
    }

    #[test]
    fn cloud_layouts_come_from_the_message() {
        let m = PointCloud2 {
            width: 4,
            height: 2,
            fields: vec![PointFieldMsg {
                name: "x".into(),
                offset: 0,
                datatype: PointFieldMsg::FLOAT32,
                count: 1,
            }],
            point_step: 16,
            row_step: 64,
            ..PointCloud2::default()
        };
        let l = layout_from_msg(&m);
        assert_eq!(
            (l.width, l.height, l.point_step, l.row_step),
            (4, 2, 16, 64)
        );
        assert_eq!(l.fields[0].name, "x");
        assert!(!l.is_bigendian);
    }
}
