//! PlanTamp request → library observation, library plan → PlanTamp response.

use hitl_core::panda::ARM_JOINTS;
use hitl_ros::convert::{joint_positions_from_msg, object_poses_from_msg, pose_from_msg};
use hitl_tamp_msgs::msg::{self, PlanAction};
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::{
    builtin_interfaces::msg::Duration, trajectory_msgs::msg as trajectory_msgs,
};
use hitl_tamp_msgs::srv::{PlanTampRequest, PlanTampResponse};
use tamp_planner::motion::JointTrajectory;
use tamp_planner::tamp::grasps::OPEN_FINGER_M;
use tamp_planner::tamp::{
    GripperAfter, HeldObject, Observation, PlanOptions, PlanStatus, RequestError, TaskPlan,
};

/// Planning options the node fixes (parameters), per request.
#[derive(Debug, Clone)]
pub struct NodeOptions {
    /// Budget when a request asks for 0 s.
    pub default_time_budget_s: f64,
    /// Largest budget a request may ask for.
    pub max_time_budget_s: f64,
    /// Trajectory sampling rate.
    pub control_rate_hz: f64,
    /// Velocity scaling of trajectories.
    pub velocity_scaling: f64,
    /// Acceleration scaling of trajectories.
    pub acceleration_scaling: f64,
}

/// An invalid request, with its message.
pub fn invalid(message: String) -> PlanTampResponse {
    PlanTampResponse {
        status: PlanTampResponse::INVALID_REQUEST,
        message,
        ..PlanTampResponse::default()
    }
}

/// The library's observation and options from a request.
pub fn request(
    req: &PlanTampRequest,
    o: &NodeOptions,
) -> Result<(Observation, PlanOptions), String> {
    let arm =
        joint_positions_from_msg(&req.robot, &ARM_JOINTS).map_err(|e| format!("robot: {e}"))?;
    let mut arm_q = [0.0; 7];
    arm_q.copy_from_slice(&arm);
    let finger_m = match req
        .robot
        .name
        .iter()
        .position(|n| n == "panda_finger_joint1")
    {
        Some(i) => *req
            .robot
            .position
            .get(i)
            .ok_or("robot: panda_finger_joint1 has no position")?,
        None => OPEN_FINGER_M,
    };
    let array = msg::ObjectStateArray {
        objects: req.objects.clone(),
        ..msg::ObjectStateArray::default()
    };
    let objects = object_poses_from_msg(&array).map_err(|e| format!("objects: {e}"))?;
    let held = if req.held_object.is_empty() {
        None
    } else {
        Some(HeldObject {
            object: req.held_object.clone(),
            grasp: pose_from_msg(&req.grasp, "grasp").map_err(|e| e.to_string())?,
        })
    };
    let mut attached = Vec::new();
    for (i, l) in req.attached.iter().enumerate() {
        if l.predicate != "Attached" || l.negated || l.args.len() != 2 {
            return Err(format!(
                "attached[{i}]: expected a positive Attached(object, target) literal, got {}{}({})",
                if l.negated { "not " } else { "" },
                l.predicate,
                l.args.join(", ")
            ));
        }
        attached.push((l.args[0].clone(), l.args[1].clone()));
    }
    let budget = req.time_budget_s;
    if !budget.is_finite() || budget < 0.0 {
        return Err(format!("time_budget_s = {budget} must be a finite number of seconds >= 0 (0: the node's default)"));
    }
    let time_budget_s = if budget == 0.0 {
        o.default_time_budget_s
    } else {
        budget.min(o.max_time_budget_s)
    };
    // Positions of other joints in `robot` (not the Panda's): the task's articulated joints,
    // e.g. the Coffee lid's `lid_hinge` (the planner rejects names the task does not have).
    let mut joints = std::collections::BTreeMap::new();
    for (i, n) in req.robot.name.iter().enumerate() {
        if ARM_JOINTS.contains(&n.as_str()) || n.starts_with("panda_finger_joint") {
            continue;
        }
        let v = *req
            .robot
            .position
            .get(i)
            .ok_or_else(|| format!("robot: {n} has no position"))?;
        joints.insert(n.clone(), v);
    }
    Ok((
        Observation {
            arm_q,
            finger_m,
            objects,
            held,
            attached,
            joints,
        },
        PlanOptions {
            time_budget_s,
            seed: u64::from(req.seed),
            control_rate_hz: o.control_rate_hz,
            velocity_scaling: o.velocity_scaling,
            acceleration_scaling: o.acceleration_scaling,
        },
    ))
}

fn trajectory(t: &JointTrajectory) -> trajectory_msgs::JointTrajectory {
    trajectory_msgs::JointTrajectory {
        joint_names: t.joint_names.clone(),
        points: t
            .points
            .iter()
            .map(|p| {
                let ns = (p.time_from_start_s * 1e9).round() as i64;
                trajectory_msgs::JointTrajectoryPoint {
                    positions: p.positions.clone(),
                    velocities: p.velocities.clone(),
                    accelerations: p.accelerations.clone(),
                    effort: Vec::new(),
                    time_from_start: Duration {
                        sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
                        nanosec: u32::try_from(ns % 1_000_000_000).unwrap_or(0),
                    },
                }
            })
            .collect(),
        ..trajectory_msgs::JointTrajectory::default()
    }
}

/// The response for a planning outcome.
pub fn response(result: Result<TaskPlan, RequestError>) -> PlanTampResponse {
    let plan = match result {
        Ok(p) => p,
        Err(e @ RequestError::Setup { .. }) => {
            return PlanTampResponse {
                status: PlanTampResponse::NO_PLAN,
                message: format!("planner error: {e}"),
                ..PlanTampResponse::default()
            }
        }
        Err(e) => return invalid(e.to_string()),
    };
    let status = match plan.status {
        PlanStatus::Solved => PlanTampResponse::SOLVED,
        PlanStatus::GoalAlreadySatisfied => PlanTampResponse::GOAL_ALREADY_SATISFIED,
        PlanStatus::NoPlan => PlanTampResponse::NO_PLAN,
    };
    PlanTampResponse {
        status,
        message: plan.message.clone(),
        plan: plan
            .steps
            .iter()
            .map(|s| PlanAction {
                name: s.name.clone(),
                args: s.args.clone(),
                is_human: s.is_human,
                trajectory: s.trajectory.as_ref().map(trajectory).unwrap_or_default(),
                gripper_after: match s.gripper_after {
                    GripperAfter::Unchanged => PlanAction::GRIPPER_UNCHANGED,
                    GripperAfter::Open => PlanAction::GRIPPER_OPEN,
                    GripperAfter::Close => PlanAction::GRIPPER_CLOSE,
                },
                effects: s
                    .effects
                    .iter()
                    .map(|l| msg::Literal {
                        predicate: l.predicate.clone(),
                        args: l.args.clone(),
                        negated: !l.positive,
                    })
                    .collect(),
                replan_after: s.replan_after,
            })
            .collect(),
        planning_time_s: plan.planning_time_s,
        search_time_s: plan.search_time_s,
        stream_time_s: plan.stream_time_s,
        iterations: plan.iterations,
        stream_evaluations: plan.stream_evaluations,
        used_default_constraints: plan.used_default_constraints,
    }
}
