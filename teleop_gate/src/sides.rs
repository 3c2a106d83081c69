//! The sides an episode talks to, as traits, and [`dispatch`], which routes an episode's
//! commands to them. The [`crate::testing`] module ships in-memory doubles; the `teleop_gate`
//! node carries the same commands out in one `match` over ROS topics, services and actions
//! (its sides share the node's state: the latest observation, the plan, the held object).
//!
//! The calls are fire-and-forget: answers (plans, grants, observations) come back to the episode
//! as [`crate::Event`]s, so no side blocks the state machine.

use crate::episode::{Command, EpisodeReport};
use crate::types::{ActionId, Controller, Literal, Twist};

/// The robot: controller switching and command topics.
pub trait Robot {
    /// Activates `controller` (`controller_manager/switch_controller`).
    fn switch_controller(&mut self, controller: Controller);
    /// Sends a joint position set-point (`joint_position_controller/commands`), rad.
    fn send_joint_positions(&mut self, positions_rad: &[f64]);
    /// Sends an end-effector twist (`osc_controller/delta_twist_cmds`).
    fn send_twist(&mut self, twist: &Twist);
    /// Sends a gripper command, −1 open … +1 closed (`gripper_controller/commands`).
    fn send_gripper(&mut self, value: f64);
}

/// The TAMP planner (`/plan_tamp`).
pub trait Planner {
    /// Starts a plan request; the answer comes back as [`crate::Event::PlanResult`] with the
    /// same `request_id`.
    fn request_plan(&mut self, request_id: u64, task: &str, literals: &[Literal]);
}

/// The fleet queue (one operator for many robots).
pub trait OperatorQueue {
    /// Queues this robot for `action`; the grant comes back as
    /// [`crate::Event::OperatorGranted`].
    fn enqueue(&mut self, action: &ActionId);
    /// Releases the operator, or leaves the queue if not yet granted; `demo_completed` when the
    /// human segment achieved its effects.
    fn release(&mut self, demo_completed: bool);
}

/// The policy runner that replaces the human in POLICY mode.
pub trait PolicyRunner {
    /// Starts running the policy for `action`.
    fn start(&mut self, action: &ActionId);
    /// Stops the policy.
    fn stop(&mut self);
}

/// What [`dispatch`] did not route to a side.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Unrouted {
    /// Segment start and end commands, in order, for the recorder.
    pub segments: Vec<Command>,
    /// Plan actions completed (`Command::ActionCompleted`), in order: plan index and action.
    pub completed: Vec<(usize, ActionId)>,
    /// The report, if the episode finished.
    pub report: Option<EpisodeReport>,
}

/// Carries out `commands` in order on the sides; returns the segment events and the report.
pub fn dispatch(
    commands: Vec<Command>,
    robot: &mut dyn Robot,
    planner: &mut dyn Planner,
    queue: &mut dyn OperatorQueue,
    policy: &mut dyn PolicyRunner,
) -> Unrouted {
    let mut unrouted = Unrouted::default();
    for command in commands {
        match command {
            Command::SwitchController(c) => robot.switch_controller(c),
            Command::SendJointPositions(q) => robot.send_joint_positions(&q),
            Command::SendTwist(t) => robot.send_twist(&t),
            Command::SendGripper(g) => robot.send_gripper(g),
            Command::RequestPlan {
                request_id,
                task,
                literals,
            } => planner.request_plan(request_id, &task, &literals),
            Command::Enqueue { id, .. } => queue.enqueue(&id),
            Command::Release { demo_completed } => queue.release(demo_completed),
            Command::StartPolicy { id, .. } => policy.start(&id),
            Command::ActionCompleted { plan_index, id } => {
                unrouted.completed.push((plan_index, id))
            }
            Command::StopPolicy => policy.stop(),
            c @ (Command::SegmentStart { .. } | Command::SegmentEnd { .. }) => {
                unrouted.segments.push(c)
            }
            Command::Finished(r) => unrouted.report = Some(r),
        }
    }
    unrouted
}
