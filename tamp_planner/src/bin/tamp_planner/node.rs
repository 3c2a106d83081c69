//! `tamp_planner`: the TAMP planner as a ROS 2 node. Serves `/plan_tamp`
//! (hitl_tamp_msgs/srv/PlanTamp) for the whole fleet with a pool of `workers` threads: each
//! request is validated, planned within its time budget and answered on its own, so a slow
//! request holds up the others only when every worker is busy. A bad request is answered
//! INVALID_REQUEST with a message; a panic while planning is caught and answered NO_PLAN.
//!
//! Run with `--help` for the parameters. Everything that opens DDS in tests runs inside
//! `scripts/netns-run`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, Result};
use hitl_ros::config::NodeSpec;
use hitl_ros::isolation::Isolation;
use hitl_ros::node::create_node;
use hitl_ros::params::{ParamDecl, StringFormat};
use hitl_ros::qos;
use hitl_tamp_msgs::srv::{self, PlanTampRequest, PlanTampResponse};
use hitl_tamp_msgs::RosService;
use tamp_planner::tamp::TampPlanner;

use crate::convert::{self, NodeOptions};

/// How often the service is polled for requests and the workers for answers.
const POLL: Duration = Duration::from_millis(2);

fn spec() -> NodeSpec {
    NodeSpec::new(
        "tamp_planner",
        "TAMP planner with human actions: serves /plan_tamp for the whole fleet.",
    )
    .usage("tamp_planner [--ros-args ...]")
    .params([
        ParamDecl::integer("workers", 2)
            .range_i64(1, 64)
            .read_only()
            .describe("planning threads: requests planned side by side"),
        ParamDecl::string("constraints_dir", "")
            .format(StringFormat::ExistingDirOrEmpty)
            .read_only()
            .describe("directory of learned constraints files <task>.json (decision 0006); empty or a missing file: the documented defaults"),
        ParamDecl::double("default_time_budget_s", 2.0)
            .units("s")
            .range_f64(0.01, 600.0)
            .describe("budget of a request whose time_budget_s is 0"),
        ParamDecl::double("max_time_budget_s", 30.0)
            .units("s")
            .range_f64(0.01, 600.0)
            .describe("larger requested budgets are cut to this"),
        ParamDecl::double("control_rate_hz", 20.0)
            .units("Hz")
            .range_f64(1.0, 1000.0)
            .describe("sampling rate of the returned trajectories (the gate sends one point per control step)"),
        ParamDecl::double("velocity_scaling", 0.5)
            .range_f64(0.01, 1.0)
            .describe("fraction of the Panda's joint velocity limits used by trajectories"),
        ParamDecl::double("acceleration_scaling", 0.5)
            .range_f64(0.01, 1.0)
            .describe("fraction of the Panda's joint acceleration limits used by trajectories"),
    ])
}

type Job = (ros2_client::RmwRequestId, PlanTampRequest, NodeOptions);

fn run() -> Result<ExitCode> {
    let Some(config) = hitl_ros::node::start(&spec())? else {
        return Ok(ExitCode::SUCCESS);
    };
    let p = config.params().clone();
    let workers = usize::try_from(p.i64("workers")?)?;
    let dir = p.str("constraints_dir")?;
    let constraints_dir = (!dir.is_empty()).then(|| PathBuf::from(dir));
    let planner =
        Arc::new(TampPlanner::new(constraints_dir.clone()).context("setting up the planner")?);

    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("installing the SIGINT/SIGTERM handler")?;

    let mut node = create_node(&config, Isolation::FromEnv)?;
    let server = node.create_server::<PlanTampRequest, PlanTampResponse>(
        "/plan_tamp",
        &srv::PlanTamp::service_type_name(),
        &qos::service(),
    )?;
    let (job_tx, job_rx) = mpsc::channel::<Job>();
    let job_rx = Arc::new(Mutex::new(job_rx));
    let (done_tx, done_rx) = mpsc::channel();
    let mut pool = Vec::new();
    for w in 0..workers {
        let rx = Arc::clone(&job_rx);
        let tx = done_tx.clone();
        let planner = Arc::clone(&planner);
        pool.push(
            std::thread::Builder::new()
                .name(format!("planner-{w}"))
                .spawn(move || loop {
                    let job = rx.lock().map(|r| r.recv());
                    let Ok(Ok((id, req, opts))) = job else { return };
                    let resp = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        handle(&planner, &req, &opts)
                    }))
                    .unwrap_or_else(|_| PlanTampResponse {
                        status: PlanTampResponse::NO_PLAN,
                        message: "internal planner error (a bug: please report the request)".into(),
                        ..PlanTampResponse::default()
                    });
                    if tx.send((id, req.task.clone(), resp)).is_err() {
                        return;
                    }
                })
                .context("starting a planner thread")?,
        );
    }
    log::info!(
        "{} up: serving /plan_tamp with {workers} workers, constraints {}",
        config.fully_qualified_name(),
        constraints_dir.map_or_else(|| "defaults".to_string(), |d| d.display().to_string())
    );
    while !stop.load(Ordering::SeqCst) {
        let mut idle = true;
        while let Ok(Some((id, req))) = server.receive_request() {
            idle = false;
            let opts = NodeOptions {
                default_time_budget_s: node.params().f64("default_time_budget_s").unwrap_or(2.0),
                max_time_budget_s: node.params().f64("max_time_budget_s").unwrap_or(30.0),
                control_rate_hz: node.params().f64("control_rate_hz").unwrap_or(20.0),
                velocity_scaling: node.params().f64("velocity_scaling").unwrap_or(0.5),
                acceleration_scaling: node.params().f64("acceleration_scaling").unwrap_or(0.5),
            };
            log::info!("plan_tamp: request for {:?} (seed {})", req.task, req.seed);
            if job_tx.send((id, req, opts)).is_err() {
                anyhow::bail!("the planner threads stopped");
            }
        }
        while let Ok((id, task, resp)) = done_rx.try_recv() {
            idle = false;
            log::info!(
                "plan_tamp: {task:?}: status {} in {:.3} s, {} actions: {}",
                resp.status,
                resp.planning_time_s,
                resp.plan.len(),
                resp.message
            );
            if server.send_response(id, resp).is_err() {
                log::warn!("plan_tamp: could not send the response");
            }
        }
        if idle {
            std::thread::sleep(POLL);
        }
    }
    log::info!("{} stopping", config.fully_qualified_name());
    Ok(ExitCode::SUCCESS)
}

fn handle(planner: &TampPlanner, req: &PlanTampRequest, opts: &NodeOptions) -> PlanTampResponse {
    match convert::request(req, opts) {
        Err(m) => convert::invalid(m),
        Ok((obs, options)) => convert::response(planner.plan(&req.task, &obs, &options)),
    }
}

/// The node's entry point (called by `main.rs`).
pub fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("tamp_planner: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hitl_ros::config::{self, Startup};

    #[test]
    fn help_lists_every_parameter() {
        let Startup::Help(text) =
            config::init_from(&spec(), ["--help"], None, |_| unreachable!()).unwrap()
        else {
            panic!("--help gives help")
        };
        for name in [
            "workers",
            "constraints_dir",
            "default_time_budget_s",
            "max_time_budget_s",
            "control_rate_hz",
            "velocity_scaling",
            "acceleration_scaling",
        ] {
            assert!(text.contains(name), "{name} missing from --help:\n{text}");
        }
    }
}
