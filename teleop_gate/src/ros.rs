//! The node's edge (feature `node`): conversions between the hitl_tamp_msgs messages and the
//! library's types, and the bookkeeping the node does beside the state machine (the object held
//! in the hand, step counts). Everything here is plain functions over message structs; no DDS.

use hitl_core::panda::ARM_JOINTS;
use hitl_core::se3::Pose;
use hitl_ros::convert::{pose_from_msg, pose_to_msg};
use hitl_tamp_msgs::action::{RunEpisodeFeedback, RunEpisodeResult};
use hitl_tamp_msgs::msg::{self, PlanAction, RobotStatus};
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::geometry_msgs::msg::Pose as PoseMsg;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::trajectory_msgs::msg::JointTrajectory;
use hitl_tamp_msgs::srv::PlanTampResponse;

use crate::episode::{EpisodeReport, FULL_TELEOP_ACTION};
use crate::types::{
    Action, ActionBody, ActionId, Literal, Mode, Outcome, Phase, Plan, TrajectoryPoint,
};

/// The RunEpisode goal's mode constant as a [`Mode`]; `None` for an unknown value.
pub fn mode_from_msg(mode: u8) -> Option<Mode> {
    match mode {
        0 => Some(Mode::Human),
        1 => Some(Mode::Policy),
        2 => Some(Mode::FullTeleop),
        3 => Some(Mode::FullPolicy),
        _ => None,
    }
}

/// A task_state literal as a library literal; negated literals are not facts that hold.
pub fn literal_from_msg(l: &msg::Literal) -> Option<Literal> {
    (!l.negated).then(|| Literal {
        predicate: l.predicate.clone(),
        args: l.args.clone(),
    })
}

/// The library literal as a message.
pub fn literal_to_msg(l: &Literal) -> msg::Literal {
    msg::Literal {
        predicate: l.predicate.clone(),
        args: l.args.clone(),
        negated: false,
    }
}

/// Seconds of a `builtin_interfaces/Duration`.
fn duration_s(sec: i32, nanosec: u32) -> f64 {
    f64::from(sec) + f64::from(nanosec) * 1e-9
}

/// A planned trajectory as library points over the 7 arm joints (in [`ARM_JOINTS`] order).
/// `joint_names` may list more joints (fingers) and any order; empty names mean the points
/// hold the 7 arm joints in order. An empty trajectory becomes one point holding `hold_rad`
/// (the measured arm positions), so an action with only a gripper step still runs.
pub fn trajectory_points(
    trajectory: &JointTrajectory,
    hold_rad: &[f64],
) -> Result<Vec<TrajectoryPoint>, String> {
    if trajectory.points.is_empty() {
        return Ok(vec![TrajectoryPoint {
            time_from_start_s: 0.0,
            positions_rad: hold_rad.to_vec(),
        }]);
    }
    let index: Vec<usize> = if trajectory.joint_names.is_empty() {
        (0..ARM_JOINTS.len()).collect()
    } else {
        ARM_JOINTS
            .iter()
            .map(|j| {
                trajectory
                    .joint_names
                    .iter()
                    .position(|n| n == j)
                    .ok_or_else(|| {
                        format!(
                            "trajectory has no joint {j} (it has {})",
                            trajectory.joint_names.join(", ")
                        )
                    })
            })
            .collect::<Result<_, _>>()?
    };
    trajectory
        .points
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let positions_rad = index
                .iter()
                .map(|&i| {
                    p.positions
                        .get(i)
                        .copied()
                        .ok_or_else(|| format!("trajectory point {k} has too few positions"))
                })
                .collect::<Result<Vec<_>, _>>()?;
            Ok(TrajectoryPoint {
                time_from_start_s: duration_s(p.time_from_start.sec, p.time_from_start.nanosec),
                positions_rad,
            })
        })
        .collect()
}

/// The gripper command after a planned action (−1 open, +1 closed), from `gripper_after`.
pub fn gripper_after(a: &PlanAction) -> Result<Option<f64>, String> {
    match a.gripper_after {
        PlanAction::GRIPPER_UNCHANGED => Ok(None),
        PlanAction::GRIPPER_OPEN => Ok(Some(-1.0)),
        PlanAction::GRIPPER_CLOSE => Ok(Some(1.0)),
        g => Err(format!("{}: unknown gripper_after {g}", a.name)),
    }
}

/// A PlanTamp response as the library's plan (or the planner's failure message), with the
/// actions it kept (same order and indices as the plan's actions, for
/// [`crate::Command::ActionCompleted`]).
///
/// - A motion action without trajectory points (e.g. `pick`, only a gripper step) holds where
///   the previous motion ended, or `hold_rad` (the measured arm) at the start of the plan.
/// - Human actions watch their positive effects whose predicate is in `observable`
///   (the predicates `task_state` reports, e.g. `Attached`); the others cannot be seen.
/// - The plan is cut after the first non-human action with `replan_after`, so that the gate
///   re-observes and replans there (Algorithm 1 always replans after a human action).
pub fn plan_from_response(
    resp: &PlanTampResponse,
    hold_rad: &[f64],
    observable: &[String],
) -> Result<(Plan, Vec<PlanAction>), String> {
    match resp.status {
        PlanTampResponse::SOLVED | PlanTampResponse::GOAL_ALREADY_SATISFIED => {}
        PlanTampResponse::NO_PLAN => return Err(format!("no plan: {}", resp.message)),
        PlanTampResponse::INVALID_REQUEST => {
            return Err(format!("invalid request: {}", resp.message))
        }
        s => return Err(format!("unknown status {s}: {}", resp.message)),
    }
    let mut actions = Vec::new();
    let mut kept = Vec::new();
    let mut last_rad = hold_rad.to_vec();
    for a in &resp.plan {
        let body = if a.is_human {
            ActionBody::Human {
                effects: a
                    .effects
                    .iter()
                    .filter(|e| observable.contains(&e.predicate))
                    .filter_map(literal_from_msg)
                    .collect(),
            }
        } else {
            let points = trajectory_points(&a.trajectory, &last_rad)
                .map_err(|e| format!("{}: {e}", a.name))?;
            if let Some(p) = points.last() {
                last_rad.clone_from(&p.positions_rad);
            }
            ActionBody::Joint {
                points,
                gripper_after: gripper_after(a)?,
            }
        };
        actions.push(Action {
            name: a.name.clone(),
            args: a.args.clone(),
            body,
        });
        kept.push(a.clone());
        if a.replan_after && !a.is_human {
            break;
        }
    }
    Ok((Plan { actions }, kept))
}

/// What the gate knows is in the hand: the object, and its pose in the TCP frame
/// (`panda_hand_tcp`, the frame of `ee_pose`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Held {
    /// `(object, pose of the object in the TCP frame)`, or `None` with the hand empty.
    pub object: Option<(String, Pose)>,
}

impl Held {
    /// An action of the plan is done: `AtGrasp(o, g)` among its effects means `o` is now held
    /// (its grasp is measured from the observed poses), `Empty` that the hand is empty; without
    /// those, a closing gripper step holds the first argument and an opening one empties it.
    pub fn on_completed(
        &mut self,
        action: &PlanAction,
        ee_in_base: Option<&Pose>,
        objects: &[msg::ObjectState],
    ) {
        let positive = |p: &str| {
            action
                .effects
                .iter()
                .find(|e| !e.negated && e.predicate == p)
        };
        let grasped = if let Some(e) = positive("AtGrasp") {
            e.args.first().cloned()
        } else if positive("Empty").is_some() {
            self.object = None;
            return;
        } else {
            match action.gripper_after {
                PlanAction::GRIPPER_CLOSE => action.args.first().cloned(),
                PlanAction::GRIPPER_OPEN => {
                    self.object = None;
                    return;
                }
                _ => return,
            }
        };
        let Some(name) = grasped else { return };
        let object = objects
            .iter()
            .find(|o| o.name == name)
            .and_then(|o| pose_from_msg(&o.pose, "object").ok());
        let grasp = match (ee_in_base, object) {
            (Some(ee), Some(obj)) => ee.inverse() * obj,
            _ => Pose::identity(),
        };
        self.object = Some((name, grasp));
    }

    /// A gripper command went to the robot: opening (≤ 0) releases what is held.
    pub fn on_gripper(&mut self, value: f64) {
        if value <= 0.0 {
            self.object = None;
        }
    }

    /// `held_object` and `grasp` of a PlanTamp request.
    pub fn to_request(&self) -> (String, PoseMsg) {
        match &self.object {
            Some((name, grasp)) => (name.clone(), pose_to_msg(grasp)),
            None => (String::new(), PoseMsg::default()),
        }
    }
}

/// The RunEpisode result outcome for a library outcome; `phase` is the phase the episode was
/// in when it ended (RunEpisode has no TIME_LIMIT or QUEUE_FAILURE: a time limit in a human
/// phase is HUMAN_TIMEOUT, in a policy phase POLICY_FAILURE, else TAMP_FAILURE; the queue
/// dropping the robot is HUMAN_FAILURE).
pub fn outcome_code(outcome: Outcome, phase: Phase) -> u8 {
    match outcome {
        Outcome::Success => RunEpisodeResult::SUCCESS,
        Outcome::TampFailure => RunEpisodeResult::TAMP_FAILURE,
        Outcome::HumanTimeout => RunEpisodeResult::HUMAN_TIMEOUT,
        Outcome::HumanFailure | Outcome::QueueFailure => RunEpisodeResult::HUMAN_FAILURE,
        Outcome::PolicyFailure => RunEpisodeResult::POLICY_FAILURE,
        Outcome::TimeLimit => match phase {
            Phase::Human | Phase::WaitingForOperator => RunEpisodeResult::HUMAN_TIMEOUT,
            Phase::Policy => RunEpisodeResult::POLICY_FAILURE,
            _ => RunEpisodeResult::TAMP_FAILURE,
        },
        Outcome::Cancelled => RunEpisodeResult::CANCELLED,
        Outcome::RobotLost => RunEpisodeResult::ROBOT_LOST,
        Outcome::InvalidGoal => RunEpisodeResult::INVALID_GOAL,
    }
}

/// The feedback phase constant; `None` once the episode is done.
pub fn feedback_phase(phase: Phase) -> Option<u8> {
    Some(match phase {
        Phase::Planning => RunEpisodeFeedback::PLANNING,
        Phase::Tamp => RunEpisodeFeedback::TAMP,
        Phase::WaitingForOperator => RunEpisodeFeedback::WAITING_FOR_OPERATOR,
        Phase::Human => RunEpisodeFeedback::HUMAN,
        Phase::Policy => RunEpisodeFeedback::POLICY,
        Phase::Done => return None,
    })
}

/// The heartbeat phase constant (`None`: no episode running).
pub fn status_phase(phase: Option<Phase>) -> u8 {
    match phase {
        None | Some(Phase::Done) => RobotStatus::IDLE,
        Some(Phase::Planning) => RobotStatus::PLANNING,
        Some(Phase::Tamp) => RobotStatus::TAMP,
        Some(Phase::WaitingForOperator) => RobotStatus::WAITING_FOR_OPERATOR,
        Some(Phase::Human) => RobotStatus::HUMAN,
        Some(Phase::Policy) => RobotStatus::POLICY,
    }
}

/// The needed action for the heartbeat: the human action's name while waiting for the operator
/// or under operator control (`full_teleop` in FULL_TELEOP), else "".
pub fn needed_action(phase: Phase, action: Option<&ActionId>) -> String {
    match (phase, action) {
        (Phase::WaitingForOperator | Phase::Human, Some(id)) => id.name.clone(),
        (Phase::WaitingForOperator | Phase::Human, None) => FULL_TELEOP_ACTION.to_string(),
        _ => String::new(),
    }
}

/// Durations and counts of a finished episode, as the RunEpisode result.
pub fn result_msg(
    report: &EpisodeReport,
    outcome: u8,
    episode_id: &str,
    episode_steps: u64,
    human_steps: u64,
    bag_path: String,
) -> RunEpisodeResult {
    let s = &report.stats;
    RunEpisodeResult {
        outcome,
        message: report.message.clone(),
        episode_id: episode_id.to_string(),
        tamp_segments: s.tamp_segments,
        human_segments: s.human_segments + s.policy_segments,
        tamp_duration_s: s.tamp_time_s,
        human_duration_s: s.human_time_s + s.policy_time_s,
        waiting_duration_s: s.waiting_time_s,
        handoffs: s.handoffs,
        episode_steps,
        human_steps,
        bag_path,
    }
}

/// The bag directory of an episode: `<bag_root>/<task>/<robot>/<robot>-<sequence>`, the episode
/// id `<robot>/<sequence>` made one path component, as the recorder writes it.
pub fn bag_path(bag_root: &str, task: &str, robot: &str, sequence: u32) -> String {
    let root = bag_root.trim_end_matches('/');
    // The recorder's layout (bags::recorder::path_component): the episode id `robot_0/0003` as one
    // path component, `robot_0-0003`.
    let episode = episode_id(robot, sequence).replace('/', "-");
    format!("{root}/{task}/{robot}/{episode}")
}

/// The episode id: `<robot>/<sequence>`, e.g. `robot_0/0003`.
pub fn episode_id(robot: &str, sequence: u32) -> String {
    format!("{robot}/{sequence:04}")
}

#[cfg(test)]
mod tests {
    use super::*;
    use hitl_core::se3::pose_from_xyz_rpy;
    use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::builtin_interfaces::msg::Duration;
    use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::trajectory_msgs::msg::JointTrajectoryPoint;

    fn point(t_s: f64, q: Vec<f64>) -> JointTrajectoryPoint {
        JointTrajectoryPoint {
            positions: q,
            time_from_start: Duration {
                sec: t_s.floor() as i32,
                nanosec: ((t_s - t_s.floor()) * 1e9).round() as u32,
            },
            ..Default::default()
        }
    }

    fn lit(p: &str, args: &[&str], negated: bool) -> msg::Literal {
        msg::Literal {
            predicate: p.into(),
            args: args.iter().map(|a| (*a).into()).collect(),
            negated,
        }
    }

    #[test]
    fn trajectories_are_reordered_to_the_arm_joints() {
        let mut names: Vec<String> = ARM_JOINTS.iter().rev().map(|s| (*s).into()).collect();
        names.push("panda_finger_joint1".into());
        let traj = JointTrajectory {
            joint_names: names,
            points: vec![
                point(0.0, vec![7., 6., 5., 4., 3., 2., 1., 0.04]),
                point(1.5, vec![0.; 8]),
            ],
            ..Default::default()
        };
        let pts = trajectory_points(&traj, &[]).unwrap();
        assert_eq!(pts[0].positions_rad, vec![1., 2., 3., 4., 5., 6., 7.]);
        assert!((pts[1].time_from_start_s - 1.5).abs() < 1e-9);
        // A missing arm joint is an error naming it.
        let bad = JointTrajectory {
            joint_names: vec!["panda_joint1".into()],
            points: vec![point(0.0, vec![0.0])],
            ..Default::default()
        };
        assert!(trajectory_points(&bad, &[])
            .unwrap_err()
            .contains("panda_joint2"));
        // Empty: hold the measured positions.
        let hold = trajectory_points(&JointTrajectory::default(), &[0.5; 7]).unwrap();
        assert_eq!(hold.len(), 1);
        assert_eq!(hold[0].positions_rad, vec![0.5; 7]);
    }

    #[test]
    fn responses_become_plans_with_observable_effects_and_replan_cuts() {
        let human = PlanAction {
            name: "attach".into(),
            args: vec!["nut".into(), "peg".into()],
            is_human: true,
            effects: vec![
                lit("Attached", &["nut", "peg"], false),
                lit("AtGrasp", &["nut", "g"], true),
                lit("Empty", &[], false),
            ],
            ..Default::default()
        };
        let mv = PlanAction {
            name: "move".into(),
            trajectory: JointTrajectory {
                points: vec![point(0.0, vec![0.0; 7]), point(1.0, vec![0.1; 7])],
                ..Default::default()
            },
            gripper_after: PlanAction::GRIPPER_CLOSE,
            ..Default::default()
        };
        let pick = PlanAction {
            name: "pick".into(),
            gripper_after: PlanAction::GRIPPER_CLOSE,
            ..Default::default()
        };
        let resp = PlanTampResponse {
            status: PlanTampResponse::SOLVED,
            plan: vec![mv.clone(), pick, human.clone()],
            ..Default::default()
        };
        let observable = vec!["Attached".to_string()];
        let (mut plan, kept) = plan_from_response(&resp, &[0.0; 7], &observable).unwrap();
        assert_eq!(kept.len(), 3);
        // The pick (no trajectory) holds where the move ended, not where the arm was.
        assert_eq!(
            plan.actions.remove(1).body,
            ActionBody::Joint {
                points: vec![TrajectoryPoint {
                    time_from_start_s: 0.0,
                    positions_rad: vec![0.1; 7]
                }],
                gripper_after: Some(1.0)
            }
        );
        assert!(matches!(
            &plan.actions[0].body,
            ActionBody::Joint { gripper_after: Some(g), points } if *g == 1.0 && points.len() == 2
        ));
        assert_eq!(
            plan.actions[1].body,
            ActionBody::Human {
                effects: vec![Literal::new("Attached", &["nut", "peg"])]
            }
        );
        // replan_after on a motion cuts the plan there.
        let mut cut = mv.clone();
        cut.replan_after = true;
        let resp2 = PlanTampResponse {
            plan: vec![cut, human],
            ..resp.clone()
        };
        let (plan, _) = plan_from_response(&resp2, &[0.0; 7], &observable).unwrap();
        assert_eq!(plan.actions.len(), 1);
        // Failures keep the planner's message.
        let fail = PlanTampResponse {
            status: PlanTampResponse::NO_PLAN,
            message: "budget spent".into(),
            ..Default::default()
        };
        assert!(plan_from_response(&fail, &[], &observable)
            .unwrap_err()
            .contains("budget spent"));
        let mut bad = mv;
        bad.gripper_after = 9;
        let resp3 = PlanTampResponse {
            plan: vec![bad],
            ..resp
        };
        assert!(plan_from_response(&resp3, &[0.0; 7], &observable).is_err());
    }

    #[test]
    fn the_held_object_follows_picks_places_and_gripper_opening() {
        let ee = pose_from_xyz_rpy([0.5, 0.0, 0.3], [std::f64::consts::PI, 0.0, 0.0]);
        let nut = pose_from_xyz_rpy([0.5, 0.05, 0.25], [0.0, 0.0, 0.0]);
        let objects = vec![msg::ObjectState {
            name: "nut".into(),
            pose: pose_to_msg(&nut),
            ..Default::default()
        }];
        let pick = PlanAction {
            name: "pick".into(),
            args: vec!["nut".into(), "g1".into()],
            effects: vec![lit("AtGrasp", &["nut", "g1"], false)],
            ..Default::default()
        };
        let mut held = Held::default();
        held.on_completed(&pick, Some(&ee), &objects);
        let (name, grasp) = held.object.clone().expect("nut held");
        assert_eq!(name, "nut");
        // grasp = ee⁻¹ · nut: composing back gives the nut's pose.
        let back = ee * grasp;
        assert!((back.translation.vector - nut.translation.vector).norm() < 1e-12);
        assert_eq!(held.to_request().0, "nut");
        // A place (Empty among its effects) empties the hand.
        let place = PlanAction {
            name: "place".into(),
            effects: vec![lit("Empty", &[], false)],
            ..Default::default()
        };
        held.on_completed(&place, Some(&ee), &objects);
        assert_eq!(held.object, None);
        assert_eq!(held.to_request().0, "");
        // Without effects, the gripper step decides; opening the gripper releases.
        let close = PlanAction {
            name: "grab".into(),
            args: vec!["nut".into()],
            gripper_after: PlanAction::GRIPPER_CLOSE,
            ..Default::default()
        };
        held.on_completed(&close, None, &objects);
        assert_eq!(held.object.as_ref().map(|o| o.0.as_str()), Some("nut"));
        held.on_gripper(0.5);
        assert!(held.object.is_some());
        held.on_gripper(-1.0);
        assert_eq!(held.object, None);
    }

    #[test]
    fn outcomes_phases_and_names() {
        assert_eq!(
            outcome_code(Outcome::TimeLimit, Phase::Human),
            RunEpisodeResult::HUMAN_TIMEOUT
        );
        assert_eq!(
            outcome_code(Outcome::TimeLimit, Phase::Tamp),
            RunEpisodeResult::TAMP_FAILURE
        );
        assert_eq!(
            outcome_code(Outcome::InvalidGoal, Phase::Done),
            RunEpisodeResult::INVALID_GOAL
        );
        assert_eq!(feedback_phase(Phase::Done), None);
        assert_eq!(status_phase(None), RobotStatus::IDLE);
        assert_eq!(
            needed_action(Phase::WaitingForOperator, None),
            FULL_TELEOP_ACTION
        );
        assert_eq!(needed_action(Phase::Tamp, None), "");
        assert_eq!(mode_from_msg(2), Some(Mode::FullTeleop));
        assert_eq!(mode_from_msg(3), Some(Mode::FullPolicy));
        assert_eq!(mode_from_msg(4), None);
        assert_eq!(episode_id("robot_0", 3), "robot_0/0003");
        assert_eq!(
            bag_path("/data/bags/", "square", "robot_0", 3),
            "/data/bags/square/robot_0/robot_0-0003"
        );
        assert_eq!(
            literal_from_msg(&lit("Attached", &["a", "b"], true)),
            None,
            "a negated literal is no fact"
        );
    }
}
