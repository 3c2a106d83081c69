//! The node's state between the messages and the library, without any DDS: what a heartbeat,
//! an enqueue or a release request does to the [`FleetQueue`], the answers, and the
//! `/fleet/status` message. `node.rs` only moves messages in and out and reads the clock.

use std::collections::{BTreeMap, BTreeSet};

use fleet_queue::{
    DropNotice, DropReason, EnqueueOutcome, FleetQueue, QueueError, ReleaseEffect, ReleaseOutcome,
    RobotPhase,
};
use hitl_ros::names::validate_namespace;
use hitl_tamp_msgs::msg;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::builtin_interfaces::msg::Time;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::std_msgs::msg::Header;
use hitl_tamp_msgs::srv;

/// The longest robot name the interfaces carry (`string<=64`).
pub const MAX_ROBOT_NAME_BYTES: usize = 64;

/// Why a robot name cannot be used.
pub fn check_robot_name(robot: &str) -> Result<(), String> {
    if robot.trim().is_empty() {
        return Err("robot name is empty".to_owned());
    }
    if robot.len() > MAX_ROBOT_NAME_BYTES {
        return Err(format!(
            "robot name `{robot}` is longer than {MAX_ROBOT_NAME_BYTES} bytes"
        ));
    }
    validate_namespace(&format!("/{robot}")).map_err(|e| {
        format!(
            "robot name `{robot}` is not a namespace without its leading slash (as robot_0): {e}"
        )
    })
}

/// The fleet as the node sees it.
pub struct Fleet {
    queue: FleetQueue,
    /// The last heartbeat of every robot (the gate's own view of its phase and counts).
    gates: BTreeMap<String, msg::RobotStatus>,
    /// Every drop of the run, as text for `FleetStatus.dropped_robots`.
    dropped: Vec<String>,
    /// Robots never seen before the last [`Fleet::take_new_robots`].
    new_robots: BTreeSet<String>,
    /// Whether something a status reader cares about changed since [`Fleet::take_changed`].
    changed: bool,
}

fn phase_name(phase: RobotPhase) -> &'static str {
    match phase {
        RobotPhase::Autonomous => "autonomous",
        RobotPhase::Waiting => "waiting",
        RobotPhase::Active => "active",
        RobotPhase::Lost => "lost",
    }
}

impl Fleet {
    /// An empty fleet at `start_s` on the node's monotonic clock.
    pub fn new(start_s: f64, heartbeat_timeout_s: f64) -> Result<Self, QueueError> {
        Ok(Self {
            queue: FleetQueue::new(start_s, heartbeat_timeout_s)?,
            gates: BTreeMap::new(),
            dropped: Vec::new(),
            new_robots: BTreeSet::new(),
            changed: true,
        })
    }

    fn note_robot(&mut self, robot: &str) {
        if self.queue.phase(robot).is_none() {
            self.new_robots.insert(robot.to_owned());
            self.changed = true;
        }
    }

    fn note_drop(&mut self, notice: &DropNotice) {
        let reason = match &notice.reason {
            DropReason::HeartbeatTimeout => {
                format!("no heartbeat for {:.1} s", self.queue.heartbeat_timeout_s())
            }
            DropReason::Explicit(why) => why.clone(),
        };
        let moved = match (&notice.phase_before, &notice.operator_moved_to) {
            (_, Some(next)) => format!("; the operator moved to {next}"),
            (RobotPhase::Active, None) => "; the operator is idle".to_owned(),
            _ => String::new(),
        };
        let text = format!(
            "{}: {reason} (was {} at {:.1} s{moved})",
            notice.robot,
            phase_name(notice.phase_before),
            notice.at_s
        );
        log::warn!("dropped {text}");
        self.dropped.push(text);
        self.changed = true;
    }

    /// A heartbeat from a gate. Phase `LOST` drops the robot at once (the gate saw its robot's
    /// state stop); any other phase keeps it alive (and revives a dropped robot).
    pub fn heartbeat(&mut self, status: msg::RobotStatus, now_s: f64) -> Result<(), String> {
        check_robot_name(&status.robot).map_err(|e| format!("heartbeat ignored: {e}"))?;
        let robot = status.robot.clone();
        if self.gates.get(&robot).is_none_or(|old| {
            old.phase != status.phase
                || old.needed_action != status.needed_action
                || old.demos_completed != status.demos_completed
                || old.episodes_completed != status.episodes_completed
        }) {
            self.changed = true;
        }
        self.note_robot(&robot);
        let lost = status.phase == msg::RobotStatus::LOST;
        self.gates.insert(robot.clone(), status);
        if lost {
            match self.queue.phase(&robot) {
                Some(RobotPhase::Lost) => Ok(()),
                known => {
                    if known.is_none() {
                        self.queue
                            .heartbeat(&robot, now_s)
                            .map_err(|e| e.to_string())?;
                    }
                    let notice = self
                        .queue
                        .drop_robot(
                            &robot,
                            "its gate reports the robot lost (joint_states stopped)",
                            now_s,
                        )
                        .map_err(|e| e.to_string())?;
                    self.note_drop(&notice);
                    Ok(())
                }
            }
        } else {
            if self.queue.phase(&robot) == Some(RobotPhase::Lost) {
                log::info!("{robot} is back");
                self.changed = true;
            }
            self.queue
                .heartbeat(&robot, now_s)
                .map_err(|e| e.to_string())
        }
    }

    /// `/fleet/enqueue`.
    pub fn enqueue(
        &mut self,
        req: &srv::EnqueueRobotRequest,
        now_s: f64,
    ) -> srv::EnqueueRobotResponse {
        let refuse = |message: String| srv::EnqueueRobotResponse {
            accepted: false,
            queue_position: 0,
            message,
        };
        if let Err(e) = check_robot_name(&req.robot) {
            return refuse(e);
        }
        if req.action.trim().is_empty() {
            return refuse(format!("robot {}: action name is empty", req.robot));
        }
        self.note_robot(&req.robot);
        // The queue (and so `needed_action` in the status, which the operator acts on) holds
        // the action's name only, as decision 0005 has it (`attach`, `full_teleop`); the
        // arguments go to the answer's text.
        let action = if req.action_args.is_empty() {
            req.action.clone()
        } else {
            format!("{} {}", req.action, req.action_args.join(" "))
        };
        match self.queue.enqueue(&req.robot, &req.action, now_s) {
            Ok(outcome) => {
                self.changed = true;
                let episode = if req.episode_id.is_empty() {
                    String::new()
                } else {
                    format!(" (episode {})", req.episode_id)
                };
                match outcome {
                    EnqueueOutcome::Activated => srv::EnqueueRobotResponse {
                        accepted: true,
                        queue_position: 0,
                        message: format!("{} has the operator for `{action}`{episode}", req.robot),
                    },
                    EnqueueOutcome::Queued { position } => {
                        let ahead = self.queue.active_robot().unwrap_or("nobody").to_owned();
                        srv::EnqueueRobotResponse {
                            accepted: true,
                            queue_position: u32::try_from(position + 1).unwrap_or(u32::MAX),
                            message: format!(
                                "{} waits for the operator for `{action}`{episode}: position {} (active: {ahead})",
                                req.robot,
                                position + 1
                            ),
                        }
                    }
                }
            }
            Err(e) => refuse(e.to_string()),
        }
    }

    /// `/fleet/release`.
    pub fn release(
        &mut self,
        req: &srv::ReleaseRobotRequest,
        now_s: f64,
    ) -> srv::ReleaseRobotResponse {
        if let Err(e) = check_robot_name(&req.robot) {
            return srv::ReleaseRobotResponse {
                released: false,
                message: e,
            };
        }
        let outcome = if req.demo_completed {
            ReleaseOutcome::DemoCompleted
        } else {
            ReleaseOutcome::Aborted
        };
        match self.queue.release(&req.robot, outcome, now_s) {
            Ok(effect) => {
                self.changed = true;
                let message = match effect {
                    ReleaseEffect::Released { next: Some(next) } => {
                        format!("{} released; {next} has the operator", req.robot)
                    }
                    ReleaseEffect::Released { next: None } => {
                        format!("{} released; the operator is idle", req.robot)
                    }
                    ReleaseEffect::Withdrawn => format!("{} left the queue", req.robot),
                };
                srv::ReleaseRobotResponse {
                    released: true,
                    message,
                }
            }
            Err(e) => srv::ReleaseRobotResponse {
                released: false,
                message: e.to_string(),
            },
        }
    }

    /// Drops robots whose heartbeat stopped.
    pub fn expire(&mut self, now_s: f64) {
        match self.queue.expire(now_s) {
            Ok(notices) => {
                for notice in &notices {
                    self.note_drop(notice);
                }
            }
            Err(e) => log::error!("expire: {e}"),
        }
    }

    /// The robot operator input goes to, if any.
    pub fn active_robot(&self) -> Option<&str> {
        self.queue.active_robot()
    }

    /// Robots seen for the first time since the last call (for their `teleop/*` publishers).
    pub fn take_new_robots(&mut self) -> Vec<String> {
        std::mem::take(&mut self.new_robots).into_iter().collect()
    }

    /// Whether the status changed since the last call.
    pub fn take_changed(&mut self) -> bool {
        std::mem::replace(&mut self.changed, false)
    }

    /// The `/fleet/status` message as of `now_s`, stamped `stamp`.
    pub fn status_msg(&mut self, now_s: f64, stamp: Time) -> msg::FleetStatus {
        if let Err(e) = self.queue.advance(now_s) {
            log::error!("status: {e}");
        }
        let status = self.queue.status();
        let robots = status
            .robots
            .iter()
            .map(|r| {
                let mut line =
                    self.gates
                        .get(&r.robot)
                        .cloned()
                        .unwrap_or_else(|| msg::RobotStatus {
                            robot: r.robot.clone(),
                            ..Default::default()
                        });
                line.waiting_s = 0.0;
                match r.phase {
                    RobotPhase::Lost => line.phase = msg::RobotStatus::LOST,
                    RobotPhase::Waiting => {
                        line.phase = msg::RobotStatus::WAITING_FOR_OPERATOR;
                        if let Some(entry) = status.queue.iter().find(|e| e.robot == r.robot) {
                            line.waiting_s = (status.now_s - entry.enqueued_s).max(0.0);
                            line.needed_action = entry.action.clone();
                        }
                    }
                    RobotPhase::Active => {
                        line.phase = msg::RobotStatus::HUMAN;
                        if let Some(action) = &r.action {
                            line.needed_action = action.clone();
                        }
                    }
                    // The gate's own phase (planning, TAMP, idle, policy).
                    RobotPhase::Autonomous => {}
                }
                line
            })
            .collect();
        let m = status.metrics;
        msg::FleetStatus {
            header: Header {
                stamp,
                frame_id: String::new(),
            },
            active_robot: status
                .active
                .as_ref()
                .map(|a| a.robot.clone())
                .unwrap_or_default(),
            queue: status.queue.iter().map(|e| e.robot.clone()).collect(),
            robots,
            operator_busy_s: m.operator_busy_s,
            operator_idle_s: m.operator_idle_s,
            operator_busy_fraction: m.busy_fraction,
            demos_completed: u32::try_from(m.demos_completed).unwrap_or(u32::MAX),
            dropped_robots: self.dropped.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn beat(robot: &str, phase: u8) -> msg::RobotStatus {
        msg::RobotStatus {
            robot: robot.to_owned(),
            phase,
            ..Default::default()
        }
    }

    fn enqueue(robot: &str, action: &str) -> srv::EnqueueRobotRequest {
        srv::EnqueueRobotRequest {
            robot: robot.to_owned(),
            action: action.to_owned(),
            ..Default::default()
        }
    }

    fn release(robot: &str, demo: bool) -> srv::ReleaseRobotRequest {
        srv::ReleaseRobotRequest {
            robot: robot.to_owned(),
            demo_completed: demo,
        }
    }

    #[test]
    fn positions_count_from_one_behind_the_active_robot() {
        let mut f = Fleet::new(0.0, 1.0).unwrap();
        let a = f.enqueue(&enqueue("robot_0", "attach"), 0.1);
        assert!(a.accepted && a.queue_position == 0, "{a:?}");
        let b = f.enqueue(&enqueue("robot_1", "attach"), 0.2);
        assert!(b.accepted && b.queue_position == 1, "{b:?}");
        assert!(b.message.contains("robot_0"), "{}", b.message);
        let c = f.enqueue(&enqueue("robot_1", "attach"), 0.3);
        assert!(!c.accepted && c.message.contains("already queued"), "{c:?}");
        assert_eq!(
            f.take_new_robots(),
            vec!["robot_0".to_owned(), "robot_1".to_owned()]
        );
        let s = f.status_msg(0.5, Time::default());
        assert_eq!(s.active_robot, "robot_0");
        assert_eq!(s.queue, vec!["robot_1".to_owned()]);
        assert_eq!(s.robots[0].phase, msg::RobotStatus::HUMAN);
        assert_eq!(s.robots[1].phase, msg::RobotStatus::WAITING_FOR_OPERATOR);
        assert!((s.robots[1].waiting_s - 0.3).abs() < 1e-9);
        let r = f.release(&release("robot_0", true), 1.0);
        assert!(
            r.released && r.message.contains("robot_1 has the operator"),
            "{r:?}"
        );
        let s = f.status_msg(1.0, Time::default());
        assert_eq!(s.active_robot, "robot_1");
        assert_eq!(s.demos_completed, 1);
        assert!((s.operator_busy_s - 0.9).abs() < 1e-9);
        assert!((s.operator_idle_s - 0.1).abs() < 1e-9);
    }

    #[test]
    fn the_status_names_the_action_without_its_arguments() {
        let mut f = Fleet::new(0.0, 1.0).unwrap();
        let mut req = enqueue("robot_0", "attach");
        req.action_args = vec!["square_nut".into(), "square_peg".into()];
        let a = f.enqueue(&req, 0.1);
        assert!(
            a.message.contains("`attach square_nut square_peg`"),
            "{a:?}"
        );
        f.enqueue(&enqueue("robot_1", "full_teleop"), 0.2);
        let s = f.status_msg(0.3, Time::default());
        assert_eq!(s.robots[0].needed_action, "attach");
        assert_eq!(s.robots[1].needed_action, "full_teleop");
    }

    #[test]
    fn bad_requests_get_clear_answers() {
        let mut f = Fleet::new(0.0, 1.0).unwrap();
        let e = f.enqueue(&enqueue("", "attach"), 0.0);
        assert!(!e.accepted && e.message.contains("empty"), "{e:?}");
        let e = f.enqueue(&enqueue("robot_0", " "), 0.0);
        assert!(
            !e.accepted && e.message.contains("action name is empty"),
            "{e:?}"
        );
        let e = f.enqueue(&enqueue("robot 0", "attach"), 0.0);
        assert!(
            !e.accepted && e.message.contains("not a namespace"),
            "{e:?}"
        );
        let e = f.enqueue(&enqueue(&"r".repeat(65), "attach"), 0.0);
        assert!(!e.accepted && e.message.contains("64 bytes"), "{e:?}");
        let r = f.release(&release("robot_9", true), 0.0);
        assert!(!r.released && r.message.contains("unknown"), "{r:?}");
        let r = f.release(&release("", true), 0.0);
        assert!(!r.released && r.message.contains("empty"), "{r:?}");
        f.heartbeat(beat("robot_0", msg::RobotStatus::TAMP), 0.1)
            .unwrap();
        let r = f.release(&release("robot_0", true), 0.2);
        assert!(
            !r.released && r.message.contains("neither active nor queued"),
            "{r:?}"
        );
        assert!(f.heartbeat(beat("", msg::RobotStatus::TAMP), 0.3).is_err());
        // Nothing of that reached the queue.
        let s = f.status_msg(0.4, Time::default());
        assert_eq!(s.robots.len(), 1);
        assert!(s.active_robot.is_empty() && s.queue.is_empty());
    }

    #[test]
    fn a_lost_heartbeat_drops_the_active_robot_at_once_and_a_silent_one_after_the_timeout() {
        let mut f = Fleet::new(0.0, 1.0).unwrap();
        for r in ["robot_0", "robot_1", "robot_2"] {
            f.enqueue(&enqueue(r, "attach"), 0.1);
        }
        f.heartbeat(beat("robot_0", msg::RobotStatus::LOST), 0.2)
            .unwrap();
        assert_eq!(f.active_robot(), Some("robot_1"));
        // A second LOST heartbeat changes nothing.
        f.heartbeat(beat("robot_0", msg::RobotStatus::LOST), 0.3)
            .unwrap();
        f.heartbeat(beat("robot_2", msg::RobotStatus::WAITING_FOR_OPERATOR), 0.9)
            .unwrap();
        // robot_1's last event was at 0.1 s: silent for more than 1 s at 1.2 s.
        f.expire(1.2);
        assert_eq!(f.active_robot(), Some("robot_2"));
        let s = f.status_msg(1.2, Time::default());
        assert_eq!(s.dropped_robots.len(), 2, "{:?}", s.dropped_robots);
        assert!(s.dropped_robots[0].starts_with("robot_0: its gate reports the robot lost"));
        assert!(s.dropped_robots[0].contains("operator moved to robot_1"));
        assert!(s.dropped_robots[1].starts_with("robot_1: no heartbeat for 1.0 s"));
        assert_eq!(s.robots[0].phase, msg::RobotStatus::LOST);
        assert_eq!(s.robots[1].phase, msg::RobotStatus::LOST);
        // A live heartbeat brings robot_0 back as an autonomous robot with its gate's phase.
        f.heartbeat(beat("robot_0", msg::RobotStatus::PLANNING), 1.3)
            .unwrap();
        let s = f.status_msg(1.3, Time::default());
        assert_eq!(s.robots[0].phase, msg::RobotStatus::PLANNING);
    }

    #[test]
    fn changes_are_flagged_but_repeated_identical_heartbeats_are_not() {
        let mut f = Fleet::new(0.0, 1.0).unwrap();
        assert!(f.take_changed());
        f.heartbeat(beat("robot_0", msg::RobotStatus::TAMP), 0.1)
            .unwrap();
        assert!(f.take_changed());
        f.heartbeat(beat("robot_0", msg::RobotStatus::TAMP), 0.2)
            .unwrap();
        assert!(!f.take_changed());
        f.heartbeat(beat("robot_0", msg::RobotStatus::PLANNING), 0.3)
            .unwrap();
        assert!(f.take_changed());
        f.enqueue(&enqueue("robot_0", "attach"), 0.4);
        assert!(f.take_changed());
    }
}
