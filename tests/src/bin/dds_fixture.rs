//! DDS peers for the integration tests, built on hitl_ros like every node, and always behind
//! the isolation guard (`hitl_ros::testing`).
//!
//! ```text
//! dds_fixture reset-server    serves hitl_tamp_msgs/srv/ResetScene on `reset` until SIGTERM
//! dds_fixture reset-client    calls `reset` once, prints the response as JSON
//! dds_fixture episode-server  serves hitl_tamp_msgs/action/RunEpisode on `run_episode`
//! dds_fixture episode-client  sends one goal, prints feedback and result as JSON lines
//! dds_fixture discover        prints the DDS topic names seen once `expect` is among them
//! dds_fixture param-client    sets one parameter of another node (`ros2 param set`), then
//!                             reads it back; prints both answers as JSON
//! dds_fixture camera-reader   reads images or clouds on `topic` with a reliable reader until
//!                             SIGTERM (a test SIGSTOPs it: a reader that stops acknowledging)
//! ```
//!
//! Every mode takes `--ros-args` (namespace, remaps, parameters; see `--help` per mode).
//! stdout carries JSON lines only; stderr carries `ready: ...` lines and logs. Exit status: 0
//! done, 1 error, 3 timed out (`timeout_s`).

use std::{process::ExitCode, time::Duration};

use anyhow::{anyhow, bail, Context as _, Result};
use futures::{FutureExt as _, StreamExt as _};
use hitl_ros::{
    config::{NodeConfig, NodeSpec},
    node::{from_ros_value, recheck_until, to_ros_value, RosNode, DISCOVERY_RECHECK},
    params::{ParamDecl, ParamValue},
    qos, testing,
};
use hitl_tamp_msgs::{
    action::{RunEpisode, RunEpisodeFeedback, RunEpisodeGoal, RunEpisodeResult},
    srv::{ResetScene, ResetSceneRequest, ResetSceneResponse},
    RosAction as _, RosService as _,
};
use ros2_client::{
    action::{AsyncActionServer, GoalEndStatus},
    rcl_interfaces::{
        GetParametersRequest, GetParametersResponse, SetParametersRequest, SetParametersResponse,
    },
    Parameter, ServiceTypeName,
};
use serde_json::json;
use smol::channel::Receiver;

/// How a mode ended.
enum Done {
    Ok,
    TimedOut(String),
}

fn timeout_param() -> ParamDecl {
    ParamDecl::double("timeout_s", 20.0)
        .units("s")
        .range_f64(0.1, 3600.0)
        .describe("Give up (exit 3) after this long.")
}

fn spec(mode: &str) -> Result<NodeSpec> {
    let usage = format!("dds_fixture {mode}");
    Ok(match mode {
        "reset-server" => NodeSpec::new("reset_scene_server", "Serves ResetScene on `reset` until SIGTERM; prints each request as JSON.")
            .usage(&usage)
            .param(timeout_param()),
        "reset-client" => NodeSpec::new("reset_scene_client", "Calls ResetScene on `reset` once and prints the response as JSON.")
            .usage(&usage)
            .params([
                timeout_param(),
                ParamDecl::string("task", "square").describe("ResetScene.task"),
                ParamDecl::integer("seed", 0).range_i64(0, i64::from(u32::MAX)).describe("ResetScene.seed"),
                ParamDecl::integer("noise_level", 0).range_i64(0, 255).describe("ResetScene.noise_level"),
            ]),
        "episode-server" => NodeSpec::new("episode_server", "Serves RunEpisode on `run_episode` until SIGTERM: per goal, `feedback_count` feedback messages then a SUCCESS result; goals with time_limit_s <= 0 are rejected.")
            .usage(&usage)
            .params([
                timeout_param(),
                ParamDecl::integer("feedback_count", 3).range_i64(0, 1000).describe("Feedback messages per goal."),
            ]),
        "episode-client" => NodeSpec::new("episode_client", "Sends one RunEpisode goal on `run_episode`; prints the acceptance, `expect_feedback` feedback messages and the result as JSON lines.")
            .usage(&usage)
            .params([
                timeout_param(),
                ParamDecl::string("task", "square").describe("RunEpisode goal task"),
                ParamDecl::integer("seed", 0).range_i64(0, i64::from(u32::MAX)).describe("RunEpisode goal seed"),
                ParamDecl::double("time_limit_s", 600.0).units("s").describe("RunEpisode goal time limit"),
                ParamDecl::integer("expect_feedback", 0).range_i64(0, 1000).describe("Feedback messages to wait for (besides the result)."),
            ]),
        "discover" => NodeSpec::new("discover", "Prints the DDS topic names discovered, once `expect` is among them, as a JSON array.")
            .usage(&usage)
            .params([
                timeout_param(),
                ParamDecl::string("expect", "rt/chatter").describe("A DDS topic name to wait for, e.g. rt/robot_0/cmd."),
            ]),
        "param-client" => NodeSpec::new("param_client", "Sets parameter `name` of node `target` to `value` (YAML) through its set_parameters service, then reads it back.")
            .usage(&usage)
            .params([
                timeout_param(),
                ParamDecl::string("target", "/hitl_topic").describe("Fully qualified name of the node."),
                ParamDecl::string("name", "rate_hz").describe("Parameter to set."),
                ParamDecl::string("value", "1.0").describe("The value, in YAML."),
            ]),
        "camera-reader" => NodeSpec::new("camera_reader", "Reads sensor_msgs/Image or PointCloud2 on `topic` with a reliable reader (sensor QoS) until SIGTERM; `ready: received` on stderr after the first message.")
            .usage(&usage)
            .params([
                timeout_param(),
                ParamDecl::string("topic", "camera/front/image_raw").describe("The topic."),
                ParamDecl::string("type", "Image").one_of(&["Image", "PointCloud2"]).describe("Its sensor_msgs type."),
            ]),
        other => bail!("unknown mode `{other}`; modes: reset-server, reset-client, episode-server, episode-client, discover, param-client, camera-reader"),
    })
}

fn deadline(config: &NodeConfig) -> Result<futures::future::Fuse<smol::Timer>> {
    let timeout_s = config.params().f64("timeout_s")?;
    Ok(futures::FutureExt::fuse(smol::Timer::after(
        Duration::from_secs_f64(timeout_s),
    )))
}

fn print(value: &serde_json::Value) {
    println!("{value}");
}

fn reset_server(mut node: RosNode, stop: &Receiver<()>) -> Result<Done> {
    let server = node.create_server::<ResetSceneRequest, ResetSceneResponse>(
        "reset",
        &ResetScene::service_type_name(),
        &qos::service(),
    )?;
    eprintln!("ready: serving {}", node.resolve("reset")?);
    let mut timer = deadline(node.config())?;
    smol::block_on(async {
        let mut requests = server.receive_request_stream();
        let mut stop = std::pin::pin!(stop.recv().fuse());
        loop {
            futures::select! {
                request = requests.select_next_some() => {
                    let (id, request) = request.context("receiving a request")?;
                    let ok = !request.task.is_empty() && request.noise_level <= 2;
                    let response = ResetSceneResponse {
                        success: ok,
                        message: format!("{} seed {} noise {}", request.task, request.seed, request.noise_level),
                    };
                    server.async_send_response(id, response).await.map_err(|e| anyhow!("sending the response: {e}"))?;
                    print(&json!({ "request": request }));
                }
                _ = stop => return Ok(Done::Ok),
                _ = timer => return Ok(Done::TimedOut("no SIGTERM within timeout_s".into())),
            }
        }
    })
}

fn reset_client(mut node: RosNode) -> Result<Done> {
    let params = node.params();
    let request = ResetSceneRequest {
        task: params.str("task")?.to_owned(),
        seed: u32::try_from(params.i64("seed")?)?,
        noise_level: u8::try_from(params.i64("noise_level")?)?,
    };
    let client = node.create_client::<ResetSceneRequest, ResetSceneResponse>(
        "reset",
        &ResetScene::service_type_name(),
        &qos::service(),
    )?;
    let mut timer = deadline(node.config())?;
    smol::block_on(async {
        futures::select! {
            () = recheck_until(|| client.wait_for_service(node.node()), DISCOVERY_RECHECK).fuse() => {}
            _ = timer => return Ok(Done::TimedOut("the service did not appear".into())),
        }
        futures::select! {
            response = client.async_call_service(request).fuse() => {
                let response = response.map_err(|e| anyhow!("calling reset: {e:?}"))?;
                print(&json!({ "response": response }));
                Ok(Done::Ok)
            }
            _ = timer => Ok(Done::TimedOut("no response".into())),
        }
    })
}

fn episode_server(mut node: RosNode, stop: &Receiver<()>) -> Result<Done> {
    let feedback_count = u32::try_from(node.params().i64("feedback_count")?)?;
    let mut server = node
        .create_action_server::<RunEpisodeGoal, RunEpisodeResult, RunEpisodeFeedback>(
            "run_episode",
            &RunEpisode::action_type_name(),
            qos::action_server(),
        )?;
    let mut timer = deadline(node.config())?;
    let mut stop = std::pin::pin!(stop.recv().fuse());
    eprintln!("ready: serving {}", node.resolve("run_episode")?);
    // Feedback is volatile: take goals only once a client's feedback subscription has matched,
    // so the first feedback message has a reader.
    let feedback = &*server.feedback_publisher();
    let matched = smol::block_on(async {
        futures::select! {
            () = recheck_until(|| feedback.wait_for_subscription(node.node()), DISCOVERY_RECHECK).fuse() => true,
            _ = timer => false,
            _ = stop => false,
        }
    });
    if !matched {
        return Ok(Done::TimedOut(
            "no client's feedback subscription matched".into(),
        ));
    }
    let server = AsyncActionServer::new(server);
    smol::block_on(async {
        loop {
            let handle = futures::select! {
                handle = server.receive_new_goal().fuse() => handle.map_err(|e| anyhow!("receiving a goal: {e:?}"))?,
                _ = stop => return Ok(Done::Ok),
                _ = timer => return Ok(Done::TimedOut("no SIGTERM within timeout_s".into())),
            };
            let goal = server
                .get_new_goal(handle.clone())
                .context("the new goal's data")?;
            print(&json!({ "goal": goal }));
            if goal.time_limit_s <= 0.0 {
                server
                    .reject_goal(handle)
                    .await
                    .map_err(|e| anyhow!("rejecting: {e:?}"))?;
                continue;
            }
            let accepted = server
                .accept_goal(handle)
                .await
                .map_err(|e| anyhow!("accepting: {e:?}"))?;
            let executing = server
                .start_executing_goal(accepted)
                .await
                .map_err(|e| anyhow!("executing: {e:?}"))?;
            for i in 0..feedback_count {
                let feedback = RunEpisodeFeedback {
                    phase: RunEpisodeFeedback::TAMP,
                    current_action: "move".into(),
                    segment_index: i,
                    elapsed_s: 0.5 * f64::from(i),
                    tamp_s: 0.5 * f64::from(i),
                    ..RunEpisodeFeedback::default()
                };
                server
                    .publish_feedback(executing.clone(), feedback)
                    .await
                    .map_err(|e| anyhow!("feedback: {e:?}"))?;
            }
            let result = RunEpisodeResult {
                outcome: RunEpisodeResult::SUCCESS,
                message: format!("{} seed {}", goal.task, goal.seed),
                episode_id: format!("ep-{}", goal.seed),
                tamp_segments: feedback_count,
                ..RunEpisodeResult::default()
            };
            server
                .send_result_response(executing, GoalEndStatus::Succeeded, result)
                .await
                .map_err(|e| anyhow!("sending the result: {e:?}"))?;
        }
    })
}

fn episode_client(mut node: RosNode) -> Result<Done> {
    let params = node.params();
    let goal = RunEpisodeGoal {
        task: params.str("task")?.to_owned(),
        seed: u32::try_from(params.i64("seed")?)?,
        mode: RunEpisodeGoal::HUMAN,
        time_limit_s: params.f64("time_limit_s")?,
        record: false,
    };
    let expect_feedback = usize::try_from(params.i64("expect_feedback")?)?;
    let client = node
        .create_action_client::<RunEpisodeGoal, RunEpisodeResult, RunEpisodeFeedback>(
            "run_episode",
            &RunEpisode::action_type_name(),
            qos::action_client(),
        )?;
    let mut timer = deadline(node.config())?;
    let n = node.node();
    smol::block_on(async {
        let ready = async {
            futures::join!(
                recheck_until(
                    || client.goal_client().wait_for_service(n),
                    DISCOVERY_RECHECK
                ),
                recheck_until(
                    || client.result_client().wait_for_service(n),
                    DISCOVERY_RECHECK
                ),
                recheck_until(
                    || client.feedback_subscription().wait_for_publisher(n),
                    DISCOVERY_RECHECK
                ),
            )
        };
        futures::select! {
            _ = ready.fuse() => {}
            _ = timer => return Ok(Done::TimedOut("the action server did not appear".into())),
        }
        eprintln!("progress: action server found; sending the goal");
        let (goal_id, response) = futures::select! {
            sent = client.async_send_goal(goal).fuse() => sent.map_err(|e| anyhow!("sending the goal: {e:?}"))?,
            _ = timer => return Ok(Done::TimedOut("no goal response".into())),
        };
        print(&json!({ "accepted": response.accepted }));
        eprintln!(
            "progress: goal answered (accepted: {}); waiting for feedback and result",
            response.accepted
        );
        if !response.accepted {
            return Ok(Done::Ok);
        }
        let mut feedback = std::pin::pin!(client.feedback_stream(goal_id));
        let mut result = std::pin::pin!(client.async_request_result(goal_id).fuse());
        let mut feedback_seen = 0;
        let mut result_seen = false;
        while !result_seen || feedback_seen < expect_feedback {
            futures::select! {
                item = feedback.select_next_some() => {
                    let item = item.map_err(|e| anyhow!("receiving feedback: {e:?}"))?;
                    print(&json!({ "feedback": item }));
                    feedback_seen += 1;
                }
                outcome = result => {
                    let (status, result) = outcome.map_err(|e| anyhow!("getting the result: {e:?}"))?;
                    print(&json!({ "status": format!("{status:?}"), "result": result }));
                    result_seen = true;
                }
                _ = timer => return Ok(Done::TimedOut(format!(
                    "result {}, {feedback_seen} of {expect_feedback} feedback messages",
                    if result_seen { "received" } else { "missing" }
                ))),
            }
        }
        Ok(Done::Ok)
    })
}

fn camera_reader(mut node: RosNode, stop: &Receiver<()>) -> Result<Done> {
    use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::sensor_msgs::msg::{Image, PointCloud2};
    let topic = node.params().str("topic")?.to_owned();
    let ty = node.params().str("type")?.to_owned();
    let type_name = ros2_client::MessageTypeName::new("sensor_msgs", &ty);
    if ty == "Image" {
        let sub = node.create_subscription::<Image>(&topic, type_name, &qos::sensor())?;
        read_until_stopped(&node, sub, stop)
    } else {
        let sub = node.create_subscription::<PointCloud2>(&topic, type_name, &qos::sensor())?;
        read_until_stopped(&node, sub, stop)
    }
}

fn read_until_stopped<M: 'static + serde::de::DeserializeOwned>(
    node: &RosNode,
    sub: ros2_client::Subscription<M>,
    stop: &Receiver<()>,
) -> Result<Done> {
    let mut timer = deadline(node.config())?;
    smol::block_on(async {
        let mut stream = std::pin::pin!(sub.async_stream());
        let mut stop = std::pin::pin!(stop.recv().fuse());
        let mut first = true;
        loop {
            futures::select! {
                m = stream.select_next_some() => {
                    m.context("reading a message")?;
                    if std::mem::take(&mut first) {
                        eprintln!("ready: received");
                    }
                }
                _ = stop => return Ok(Done::Ok),
                _ = timer => return Ok(Done::TimedOut("no SIGTERM within timeout_s".into())),
            }
        }
    })
}

fn discover(node: RosNode) -> Result<Done> {
    let expect = node.params().str("expect")?.to_owned();
    let mut timer = deadline(node.config())?;
    let names = || {
        let mut names: Vec<String> = node
            .context()
            .discovered_topics_raw()
            .iter()
            .map(|t| t.topic_name().clone())
            .collect();
        names.sort();
        names.dedup();
        names
    };
    smol::block_on(async {
        // Discovery has no "done" event; re-check on a short tick, bounded by timeout_s.
        let mut tick = futures::StreamExt::fuse(smol::Timer::interval(Duration::from_millis(20)));
        loop {
            let seen = names();
            if seen.contains(&expect) {
                print(&json!(seen));
                return Ok(Done::Ok);
            }
            futures::select! {
                _ = tick.next() => {}
                _ = timer => return Ok(Done::TimedOut(format!("{expect} not discovered; seen: {seen:?}"))),
            }
        }
    })
}

fn param_client(mut node: RosNode) -> Result<Done> {
    let params = node.params();
    let target = params.str("target")?.to_owned();
    let name = params.str("name")?.to_owned();
    let value = ParamValue::parse_yaml(params.str("value")?).map_err(|e| anyhow!("value: {e}"))?;
    // ros2-client's parameter services: reliable, volatile.
    let service_qos = qos::service();
    let set = node.create_client::<SetParametersRequest, SetParametersResponse>(
        &format!("{target}/set_parameters"),
        &ServiceTypeName::new("rcl_interfaces", "SetParameters"),
        &service_qos,
    )?;
    let get = node.create_client::<GetParametersRequest, GetParametersResponse>(
        &format!("{target}/get_parameters"),
        &ServiceTypeName::new("rcl_interfaces", "GetParameters"),
        &service_qos,
    )?;
    let mut timer = deadline(node.config())?;
    let n = node.node();
    smol::block_on(async {
        let ready = async {
            futures::join!(
                recheck_until(|| set.wait_for_service(n), DISCOVERY_RECHECK),
                recheck_until(|| get.wait_for_service(n), DISCOVERY_RECHECK),
            )
        };
        futures::select! {
            _ = ready.fuse() => {}
            _ = timer => return Ok(Done::TimedOut(format!("{target}'s parameter services did not appear"))),
        }
        let request = SetParametersRequest {
            parameter: vec![Parameter {
                name: name.clone(),
                value: to_ros_value(&value),
            }
            .into()],
        };
        let response = futures::select! {
            r = set.async_call_service(request).fuse() => r.map_err(|e| anyhow!("set_parameters: {e:?}"))?,
            _ = timer => return Ok(Done::TimedOut("no set_parameters response".into())),
        };
        for result in &response.results {
            print(&json!({ "successful": result.successful, "reason": result.reason }));
        }
        let response = futures::select! {
            r = get.async_call_service(GetParametersRequest { names: vec![name] }).fuse() => r.map_err(|e| anyhow!("get_parameters: {e:?}"))?,
            _ = timer => return Ok(Done::TimedOut("no get_parameters response".into())),
        };
        for raw in response.values {
            let value = from_ros_value(&ros2_client::ParameterValue::from(raw));
            print(&json!({ "value": value.map(|v| v.to_string()) }));
        }
        Ok(Done::Ok)
    })
}

fn run() -> Result<Done> {
    let mode = std::env::args().nth(1).unwrap_or_default();
    if mode.is_empty() || mode == "--help" || mode == "-h" {
        println!("Usage: dds_fixture MODE [--ros-args ...]; MODE is reset-server, reset-client, episode-server, episode-client, discover, param-client or camera-reader; dds_fixture MODE --help for its parameters.");
        return Ok(Done::Ok);
    }
    let spec = spec(&mode)?;
    let Some(config) = hitl_ros::node::start(&spec)? else {
        return Ok(Done::Ok);
    };
    if config.user_args().len() != 1 {
        bail!(
            "unexpected arguments {:?}; parameters go after --ros-args",
            &config.user_args()[1..]
        );
    }
    let (stop_tx, stop) = smol::channel::bounded::<()>(1);
    ctrlc::set_handler(move || {
        let _ = stop_tx.try_send(());
    })
    .context("installing the SIGINT/SIGTERM handler")?;
    let node = testing::create_isolated_node(&config)?;
    match mode.as_str() {
        "reset-server" => reset_server(node, &stop),
        "reset-client" => reset_client(node),
        "episode-server" => episode_server(node, &stop),
        "episode-client" => episode_client(node),
        "param-client" => param_client(node),
        "camera-reader" => camera_reader(node, &stop),
        _ => discover(node),
    }
}

fn main() -> ExitCode {
    match run() {
        Ok(Done::Ok) => ExitCode::SUCCESS,
        Ok(Done::TimedOut(what)) => {
            eprintln!("dds_fixture: timed out: {what}");
            ExitCode::from(3)
        }
        Err(e) => {
            eprintln!("dds_fixture: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
