//! The queue as a sans-I/O state machine.
//!
//! [`FleetQueue`] holds the single-operator lock, the waiting robots (in the order a
//! [`QueuePolicy`] decides), each robot's phase, and the operator metrics. It never reads a clock:
//! every event carries its time (`now_s`, seconds on any monotonic clock the caller chooses), and
//! times must not go backwards. A node feeds it service calls and heartbeats and publishes
//! [`FleetQueue::status`]; the discrete-event simulation in [`crate::sim`] drives the same type.

use std::collections::{BTreeMap, VecDeque};

use thiserror::Error;

/// How many drop notices [`FleetStatus::recent_drops`] keeps (the oldest are forgotten first).
pub const RECENT_DROPS_KEPT: usize = 16;
/// How many latency samples [`LatencyStats`] keeps for its percentiles (the most recent ones).
pub const LATENCY_SAMPLES_KEPT: usize = 4096;

/// Bad input to the queue. Every error leaves the queue unchanged.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum QueueError {
    /// A robot name was empty or only whitespace.
    #[error("robot name is empty")]
    EmptyRobotName,
    /// The action a robot needs the human for was empty or only whitespace.
    #[error("robot `{robot}` enqueued with an empty action name")]
    EmptyActionName {
        /// The robot.
        robot: String,
    },
    /// An event time was NaN or infinite.
    #[error("event time {now_s} s is not finite")]
    NonFiniteTime {
        /// The time given.
        now_s: f64,
    },
    /// An event time was earlier than the previous event's.
    #[error("event time {now_s} s is earlier than the last event at {last_s} s")]
    TimeWentBackwards {
        /// The time given.
        now_s: f64,
        /// The time of the last event accepted.
        last_s: f64,
    },
    /// The heartbeat timeout given to [`FleetQueue::new`] was not finite and positive.
    #[error("heartbeat timeout {timeout_s} s must be finite and > 0")]
    BadHeartbeatTimeout {
        /// The timeout given.
        timeout_s: f64,
    },
    /// The robot is already waiting in the queue.
    #[error("robot `{robot}` is already queued")]
    AlreadyQueued {
        /// The robot.
        robot: String,
    },
    /// The robot already holds the operator.
    #[error("robot `{robot}` already holds the operator")]
    AlreadyActive {
        /// The robot.
        robot: String,
    },
    /// The queue has never heard of this robot (or it was forgotten).
    #[error("robot `{robot}` is unknown to the queue")]
    UnknownRobot {
        /// The robot.
        robot: String,
    },
    /// The robot is known but neither holds the operator nor waits for it.
    #[error("robot `{robot}` is neither active nor queued ({phase:?})")]
    NotQueued {
        /// The robot.
        robot: String,
        /// Its phase.
        phase: RobotPhase,
    },
}

/// What a robot is doing, as far as the queue knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum RobotPhase {
    /// Alive and not asking for the operator (planning, running TAMP, resetting).
    Autonomous,
    /// Waiting in the queue for the operator.
    Waiting,
    /// Holding the operator: operator input is routed to it.
    Active,
    /// Disappeared (heartbeat timeout or explicit drop); a later event from it revives it.
    Lost,
}

/// How a human segment ended, given on [`FleetQueue::release`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ReleaseOutcome {
    /// The segment's effects hold; the episode needs more segments (human or TAMP) before the demo
    /// is done.
    SegmentCompleted,
    /// The segment's effects hold and it was the episode's last human segment: one demo done.
    DemoCompleted,
    /// The segment did not succeed (operator gave up, time limit, goal cancelled).
    Aborted,
}

/// Why a robot was dropped.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum DropReason {
    /// No event from the robot for longer than the heartbeat timeout.
    HeartbeatTimeout,
    /// The caller dropped it explicitly (node gone, goal cancelled); free text for the status.
    Explicit(String),
}

/// A record that a robot was dropped, kept in [`FleetStatus::recent_drops`].
#[derive(Debug, Clone, PartialEq)]
pub struct DropNotice {
    /// The robot.
    pub robot: String,
    /// When it was dropped (event time, s).
    pub at_s: f64,
    /// Why.
    pub reason: DropReason,
    /// The phase it had when dropped.
    pub phase_before: RobotPhase,
    /// The robot that the operator moved on to, if the dropped robot held the operator and
    /// another was waiting.
    pub operator_moved_to: Option<String>,
}

/// One robot waiting for (or holding) the operator.
#[derive(Debug, Clone, PartialEq)]
pub struct QueueEntry {
    /// The robot.
    pub robot: String,
    /// The human action it needs (e.g. `attach nut peg`).
    pub action: String,
    /// When it was enqueued (event time, s).
    pub enqueued_s: f64,
    /// Enqueue sequence number: strictly increasing over the queue's life; breaks ties.
    pub seq: u64,
}

/// The order in which waiting robots get the operator. The single-operator lock is not the
/// policy's business: [`FleetQueue`] asks for the next entry only when the operator is free.
pub trait QueuePolicy {
    /// Adds a waiting robot (the queue guarantees it is not already present).
    fn push(&mut self, entry: QueueEntry);
    /// Takes out the robot that gets the operator next, if any.
    fn pop_next(&mut self, now_s: f64) -> Option<QueueEntry>;
    /// Takes out a given robot (withdrawn or lost), if present.
    fn remove(&mut self, robot: &str) -> Option<QueueEntry>;
    /// The waiting robots in the order they would be served now.
    fn entries(&self) -> Vec<&QueueEntry>;
    /// How many robots wait.
    fn len(&self) -> usize;
    /// Whether no robot waits.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// First in, first out: the robot that asked first is served first (ties by enqueue order).
#[derive(Debug, Clone, Default)]
pub struct FifoPolicy {
    entries: VecDeque<QueueEntry>,
}

impl QueuePolicy for FifoPolicy {
    fn push(&mut self, entry: QueueEntry) {
        self.entries.push_back(entry);
    }

    fn pop_next(&mut self, _now_s: f64) -> Option<QueueEntry> {
        self.entries.pop_front()
    }

    fn remove(&mut self, robot: &str) -> Option<QueueEntry> {
        let index = self.entries.iter().position(|e| e.robot == robot)?;
        self.entries.remove(index)
    }

    fn entries(&self) -> Vec<&QueueEntry> {
        self.entries.iter().collect()
    }

    fn len(&self) -> usize {
        self.entries.len()
    }
}

/// Where operator input goes now.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Route {
    /// To this robot's `teleop/*` topics, and to no other robot.
    To(String),
    /// Nowhere: no robot holds the operator, so input is discarded.
    Nowhere,
}

/// What [`FleetQueue::enqueue`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum EnqueueOutcome {
    /// The operator was free: the robot holds it now.
    Activated,
    /// The robot waits; `position` 0 is next in line.
    Queued {
        /// Place in the service order.
        position: usize,
    },
}

/// What [`FleetQueue::release`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ReleaseEffect {
    /// The robot held the operator; it was released and the operator moved to `next` (or is idle).
    Released {
        /// The robot that holds the operator now, if any.
        next: Option<String>,
    },
    /// The robot was only waiting; it left the queue (it no longer needs the operator).
    Withdrawn,
}

/// Summary of a latency sample set (seconds).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LatencyStats {
    /// Samples recorded over the queue's life.
    pub count: u64,
    /// Mean over all samples.
    pub mean_s: f64,
    /// Median over the kept samples ([`LATENCY_SAMPLES_KEPT`] most recent); 0 when none.
    pub p50_s: f64,
    /// 99th percentile (nearest rank) over the kept samples; 0 when none.
    pub p99_s: f64,
    /// Maximum over all samples; 0 when none.
    pub max_s: f64,
}

#[derive(Debug, Clone, Default)]
struct LatencyRecorder {
    count: u64,
    sum_s: f64,
    max_s: f64,
    recent: VecDeque<f64>,
}

impl LatencyRecorder {
    fn record(&mut self, latency_s: f64) {
        self.count += 1;
        self.sum_s += latency_s;
        self.max_s = self.max_s.max(latency_s);
        if self.recent.len() == LATENCY_SAMPLES_KEPT {
            self.recent.pop_front();
        }
        self.recent.push_back(latency_s);
    }

    fn stats(&self) -> LatencyStats {
        if self.count == 0 {
            return LatencyStats::default();
        }
        let mut sorted: Vec<f64> = self.recent.iter().copied().collect();
        sorted.sort_by(f64::total_cmp);
        LatencyStats {
            count: self.count,
            mean_s: self.sum_s / self.count as f64,
            p50_s: nearest_rank(&sorted, 0.50),
            p99_s: nearest_rank(&sorted, 0.99),
            max_s: self.max_s,
        }
    }
}

/// Nearest-rank percentile of sorted, non-empty samples.
fn nearest_rank(sorted: &[f64], q: f64) -> f64 {
    let rank = (q * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// Operator metrics, as of the snapshot's time.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Metrics {
    /// Time some robot held the operator since the queue started (s).
    pub operator_busy_s: f64,
    /// Time no robot held the operator while the operator was present (s).
    pub operator_idle_s: f64,
    /// Time no robot held the operator while the operator was away (s); see
    /// [`FleetQueue::set_operator_present`].
    pub operator_away_s: f64,
    /// `busy / (busy + idle)`: the fraction of the operator's present time spent on robots; 0
    /// before any time has passed.
    pub busy_fraction: f64,
    /// Releases with [`ReleaseOutcome::DemoCompleted`].
    pub demos_completed: u64,
    /// Human segments that succeeded (both completed outcomes).
    pub segments_completed: u64,
    /// Releases with [`ReleaseOutcome::Aborted`].
    pub segments_aborted: u64,
    /// Robots dropped (timeouts and explicit drops).
    pub robots_dropped: u64,
    /// Hand-off latency: from the operator being freed (release or drop of the active robot) to
    /// the next waiting robot holding it. Zero in event time when a robot waits, since the queue
    /// hands over in the same event; a node measures its own delivery delay on top.
    pub handoff: LatencyStats,
    /// Queue wait: from a robot's enqueue to it holding the operator.
    pub queue_wait: LatencyStats,
}

/// Per-robot line of the status.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotStatus {
    /// The robot.
    pub robot: String,
    /// Its phase.
    pub phase: RobotPhase,
    /// Time of its last event (s).
    pub last_seen_s: f64,
    /// The action it waits for or is served for, if waiting or active.
    pub action: Option<String>,
}

/// The robot holding the operator.
#[derive(Debug, Clone, PartialEq)]
pub struct ActiveStatus {
    /// The robot.
    pub robot: String,
    /// The human action being done.
    pub action: String,
    /// When it got the operator (s).
    pub since_s: f64,
}

/// A snapshot for `/fleet/status`. Deterministic: `queue` is in service order, `robots` sorted by
/// name, `recent_drops` oldest first.
#[derive(Debug, Clone, PartialEq)]
pub struct FleetStatus {
    /// The snapshot's time (s).
    pub now_s: f64,
    /// The robot holding the operator, if any.
    pub active: Option<ActiveStatus>,
    /// Whether the operator is present (takes new robots).
    pub operator_present: bool,
    /// Waiting robots in service order.
    pub queue: Vec<QueueEntry>,
    /// Every robot the queue knows, sorted by name.
    pub robots: Vec<RobotStatus>,
    /// Operator metrics up to `now_s`.
    pub metrics: Metrics,
    /// The last [`RECENT_DROPS_KEPT`] drops, oldest first.
    pub recent_drops: Vec<DropNotice>,
}

#[derive(Debug, Clone)]
struct RobotEntry {
    phase: RobotPhase,
    last_seen_s: f64,
}

#[derive(Debug, Clone)]
struct ActiveSession {
    entry: QueueEntry,
    since_s: f64,
}

/// The fleet queue: one operator, many robots. See the module docs.
#[derive(Debug, Clone)]
pub struct FleetQueue<P: QueuePolicy = FifoPolicy> {
    policy: P,
    robots: BTreeMap<String, RobotEntry>,
    active: Option<ActiveSession>,
    heartbeat_timeout_s: f64,
    last_s: f64,
    next_seq: u64,
    operator_present: bool,
    busy_s: f64,
    idle_s: f64,
    away_s: f64,
    demos_completed: u64,
    segments_completed: u64,
    segments_aborted: u64,
    robots_dropped: u64,
    handoff: LatencyRecorder,
    queue_wait: LatencyRecorder,
    drops: VecDeque<DropNotice>,
}

impl FleetQueue<FifoPolicy> {
    /// A FIFO queue starting at `start_s`; robots silent for more than `heartbeat_timeout_s` are
    /// dropped by [`FleetQueue::expire`].
    pub fn new(start_s: f64, heartbeat_timeout_s: f64) -> Result<Self, QueueError> {
        Self::with_policy(FifoPolicy::default(), start_s, heartbeat_timeout_s)
    }
}

impl<P: QueuePolicy> FleetQueue<P> {
    /// A queue with the given policy, starting at `start_s`.
    pub fn with_policy(
        policy: P,
        start_s: f64,
        heartbeat_timeout_s: f64,
    ) -> Result<Self, QueueError> {
        if !start_s.is_finite() {
            return Err(QueueError::NonFiniteTime { now_s: start_s });
        }
        if !(heartbeat_timeout_s.is_finite() && heartbeat_timeout_s > 0.0) {
            return Err(QueueError::BadHeartbeatTimeout {
                timeout_s: heartbeat_timeout_s,
            });
        }
        Ok(Self {
            policy,
            robots: BTreeMap::new(),
            active: None,
            heartbeat_timeout_s,
            last_s: start_s,
            next_seq: 0,
            operator_present: true,
            busy_s: 0.0,
            idle_s: 0.0,
            away_s: 0.0,
            demos_completed: 0,
            segments_completed: 0,
            segments_aborted: 0,
            robots_dropped: 0,
            handoff: LatencyRecorder::default(),
            queue_wait: LatencyRecorder::default(),
            drops: VecDeque::new(),
        })
    }

    /// The heartbeat timeout (s).
    pub fn heartbeat_timeout_s(&self) -> f64 {
        self.heartbeat_timeout_s
    }

    /// Time of the last accepted event (s).
    pub fn last_event_s(&self) -> f64 {
        self.last_s
    }

    /// Checks `now_s` without changing anything.
    fn check_time(&self, now_s: f64) -> Result<(), QueueError> {
        if !now_s.is_finite() {
            return Err(QueueError::NonFiniteTime { now_s });
        }
        if now_s < self.last_s {
            return Err(QueueError::TimeWentBackwards {
                now_s,
                last_s: self.last_s,
            });
        }
        Ok(())
    }

    /// Moves the clock to `now_s` (already checked), integrating busy or idle time.
    fn advance_to(&mut self, now_s: f64) {
        let dt = now_s - self.last_s;
        if self.active.is_some() {
            self.busy_s += dt;
        } else if self.operator_present {
            self.idle_s += dt;
        } else {
            self.away_s += dt;
        }
        self.last_s = now_s;
    }

    /// Moves the clock to `now_s` with no other event (e.g. before reading metrics at the end of a
    /// run). Does not expire robots; see [`FleetQueue::expire`].
    pub fn advance(&mut self, now_s: f64) -> Result<(), QueueError> {
        self.check_time(now_s)?;
        self.advance_to(now_s);
        Ok(())
    }

    fn check_name(robot: &str) -> Result<(), QueueError> {
        if robot.trim().is_empty() {
            Err(QueueError::EmptyRobotName)
        } else {
            Ok(())
        }
    }

    /// Records that `robot` is alive at `now_s` (registering it if new, reviving it if lost).
    pub fn heartbeat(&mut self, robot: &str, now_s: f64) -> Result<(), QueueError> {
        Self::check_name(robot)?;
        self.check_time(now_s)?;
        self.advance_to(now_s);
        self.touch(robot, now_s);
        Ok(())
    }

    fn touch(&mut self, robot: &str, now_s: f64) -> &mut RobotEntry {
        let entry = self.robots.entry(robot.to_owned()).or_insert(RobotEntry {
            phase: RobotPhase::Autonomous,
            last_seen_s: now_s,
        });
        entry.last_seen_s = now_s;
        if entry.phase == RobotPhase::Lost {
            entry.phase = RobotPhase::Autonomous;
        }
        entry
    }

    /// `robot` needs the operator for `action`. If the operator is free it gets it at once.
    pub fn enqueue(
        &mut self,
        robot: &str,
        action: &str,
        now_s: f64,
    ) -> Result<EnqueueOutcome, QueueError> {
        Self::check_name(robot)?;
        if action.trim().is_empty() {
            return Err(QueueError::EmptyActionName {
                robot: robot.to_owned(),
            });
        }
        self.check_time(now_s)?;
        match self.robots.get(robot).map(|r| r.phase) {
            Some(RobotPhase::Waiting) => {
                return Err(QueueError::AlreadyQueued {
                    robot: robot.to_owned(),
                });
            }
            Some(RobotPhase::Active) => {
                return Err(QueueError::AlreadyActive {
                    robot: robot.to_owned(),
                });
            }
            _ => {}
        }
        self.advance_to(now_s);
        self.touch(robot, now_s).phase = RobotPhase::Waiting;
        let seq = self.next_seq;
        self.next_seq += 1;
        self.policy.push(QueueEntry {
            robot: robot.to_owned(),
            action: action.to_owned(),
            enqueued_s: now_s,
            seq,
        });
        if self.active.is_none() {
            // The operator was idle: no hand-off from a previous robot, so only the wait counts.
            self.activate_next(now_s, None);
        }
        if self.active.as_ref().is_some_and(|a| a.entry.robot == robot) {
            Ok(EnqueueOutcome::Activated)
        } else {
            let position = self
                .policy
                .entries()
                .iter()
                .position(|e| e.robot == robot)
                .unwrap_or(self.policy.len());
            Ok(EnqueueOutcome::Queued { position })
        }
    }

    /// Gives the operator to the next waiting robot, if any. `freed_s` is when the operator was
    /// freed by a previous robot (for the hand-off latency).
    fn activate_next(&mut self, now_s: f64, freed_s: Option<f64>) -> Option<String> {
        debug_assert!(self.active.is_none());
        if !self.operator_present {
            return None;
        }
        let entry = self.policy.pop_next(now_s)?;
        if let Some(freed_s) = freed_s {
            self.handoff.record(now_s - freed_s);
        }
        self.queue_wait.record(now_s - entry.enqueued_s);
        if let Some(r) = self.robots.get_mut(&entry.robot) {
            r.phase = RobotPhase::Active;
        }
        let robot = entry.robot.clone();
        self.active = Some(ActiveSession {
            entry,
            since_s: now_s,
        });
        Some(robot)
    }

    /// `robot` no longer needs the operator. If it held the operator, the segment ended with
    /// `outcome` and the operator moves to the next waiting robot; if it was only waiting, it leaves
    /// the queue (`outcome` is ignored).
    pub fn release(
        &mut self,
        robot: &str,
        outcome: ReleaseOutcome,
        now_s: f64,
    ) -> Result<ReleaseEffect, QueueError> {
        Self::check_name(robot)?;
        self.check_time(now_s)?;
        let phase = match self.robots.get(robot) {
            None => {
                return Err(QueueError::UnknownRobot {
                    robot: robot.to_owned(),
                })
            }
            Some(r) => r.phase,
        };
        match phase {
            RobotPhase::Active => {
                self.advance_to(now_s);
                self.touch(robot, now_s).phase = RobotPhase::Autonomous;
                self.active = None;
                match outcome {
                    ReleaseOutcome::SegmentCompleted => self.segments_completed += 1,
                    ReleaseOutcome::DemoCompleted => {
                        self.segments_completed += 1;
                        self.demos_completed += 1;
                    }
                    ReleaseOutcome::Aborted => self.segments_aborted += 1,
                }
                let next = self.activate_next(now_s, Some(now_s));
                Ok(ReleaseEffect::Released { next })
            }
            RobotPhase::Waiting => {
                self.advance_to(now_s);
                self.policy.remove(robot);
                self.touch(robot, now_s).phase = RobotPhase::Autonomous;
                Ok(ReleaseEffect::Withdrawn)
            }
            RobotPhase::Autonomous | RobotPhase::Lost => Err(QueueError::NotQueued {
                robot: robot.to_owned(),
                phase,
            }),
        }
    }

    /// Drops `robot` (node gone, goal cancelled): it leaves the queue, and if it held the operator
    /// the operator moves on. Returns the notice (also kept in the status).
    pub fn drop_robot(
        &mut self,
        robot: &str,
        reason: &str,
        now_s: f64,
    ) -> Result<DropNotice, QueueError> {
        Self::check_name(robot)?;
        self.check_time(now_s)?;
        match self.robots.get(robot).map(|r| r.phase) {
            None => Err(QueueError::UnknownRobot {
                robot: robot.to_owned(),
            }),
            Some(RobotPhase::Lost) => Err(QueueError::NotQueued {
                robot: robot.to_owned(),
                phase: RobotPhase::Lost,
            }),
            Some(_) => {
                self.advance_to(now_s);
                Ok(self.drop_known(robot, DropReason::Explicit(reason.to_owned()), now_s))
            }
        }
    }

    fn drop_known(&mut self, robot: &str, reason: DropReason, now_s: f64) -> DropNotice {
        let entry = self
            .robots
            .get_mut(robot)
            .expect("drop_known on a known robot");
        let phase_before = entry.phase;
        entry.phase = RobotPhase::Lost;
        self.robots_dropped += 1;
        let mut operator_moved_to = None;
        match phase_before {
            RobotPhase::Waiting => {
                self.policy.remove(robot);
            }
            RobotPhase::Active => {
                self.active = None;
                // A lost robot's segment did not succeed.
                self.segments_aborted += 1;
                operator_moved_to = self.activate_next(now_s, Some(now_s));
            }
            RobotPhase::Autonomous | RobotPhase::Lost => {}
        }
        let notice = DropNotice {
            robot: robot.to_owned(),
            at_s: now_s,
            reason,
            phase_before,
            operator_moved_to,
        };
        if self.drops.len() == RECENT_DROPS_KEPT {
            self.drops.pop_front();
        }
        self.drops.push_back(notice.clone());
        notice
    }

    /// Drops every robot whose last event is more than the heartbeat timeout before `now_s`, in
    /// name order except that the active robot goes last, so the operator moves on only to a robot
    /// that is still alive. Returns the notices.
    pub fn expire(&mut self, now_s: f64) -> Result<Vec<DropNotice>, QueueError> {
        self.check_time(now_s)?;
        self.advance_to(now_s);
        let mut stale: Vec<String> = self
            .robots
            .iter()
            .filter(|(_, r)| {
                r.phase != RobotPhase::Lost && now_s - r.last_seen_s > self.heartbeat_timeout_s
            })
            .map(|(name, _)| name.clone())
            .collect();
        // Stable sort: name order kept, the active robot moved last.
        stale.sort_by_key(|name| self.routes_to(name));
        Ok(stale
            .iter()
            .map(|robot| self.drop_known(robot, DropReason::HeartbeatTimeout, now_s))
            .collect())
    }

    /// The operator leaves (`false`: a break) or comes back (`true`). While away, a robot that
    /// holds the operator keeps it until it is released (the segment is finished), but no waiting
    /// robot gets the operator; on return the next waiting robot gets it at once, and is returned.
    pub fn set_operator_present(
        &mut self,
        present: bool,
        now_s: f64,
    ) -> Result<Option<String>, QueueError> {
        self.check_time(now_s)?;
        self.advance_to(now_s);
        self.operator_present = present;
        if present && self.active.is_none() {
            Ok(self.activate_next(now_s, None))
        } else {
            Ok(None)
        }
    }

    /// Whether the operator is present.
    pub fn operator_present(&self) -> bool {
        self.operator_present
    }

    /// Where operator input goes: the active robot only, or nowhere.
    pub fn route(&self) -> Route {
        match &self.active {
            Some(a) => Route::To(a.entry.robot.clone()),
            None => Route::Nowhere,
        }
    }

    /// Whether input addressed by the operator should reach `robot` (true only for the active one).
    pub fn routes_to(&self, robot: &str) -> bool {
        self.active.as_ref().is_some_and(|a| a.entry.robot == robot)
    }

    /// The robot holding the operator, if any.
    pub fn active_robot(&self) -> Option<&str> {
        self.active.as_ref().map(|a| a.entry.robot.as_str())
    }

    /// A robot's phase, if known.
    pub fn phase(&self, robot: &str) -> Option<RobotPhase> {
        self.robots.get(robot).map(|r| r.phase)
    }

    /// How many robots wait.
    pub fn queue_len(&self) -> usize {
        self.policy.len()
    }

    /// Metrics up to the last accepted event.
    pub fn metrics(&self) -> Metrics {
        let total = self.busy_s + self.idle_s;
        Metrics {
            operator_busy_s: self.busy_s,
            operator_idle_s: self.idle_s,
            operator_away_s: self.away_s,
            busy_fraction: if total > 0.0 {
                self.busy_s / total
            } else {
                0.0
            },
            demos_completed: self.demos_completed,
            segments_completed: self.segments_completed,
            segments_aborted: self.segments_aborted,
            robots_dropped: self.robots_dropped,
            handoff: self.handoff.stats(),
            queue_wait: self.queue_wait.stats(),
        }
    }

    /// The status snapshot as of the last accepted event (call [`FleetQueue::advance`] or
    /// [`FleetQueue::expire`] first to bring it to the present).
    pub fn status(&self) -> FleetStatus {
        let queue: Vec<QueueEntry> = self.policy.entries().into_iter().cloned().collect();
        let action_of = |robot: &str| -> Option<String> {
            match &self.active {
                Some(a) if a.entry.robot == robot => Some(a.entry.action.clone()),
                _ => queue
                    .iter()
                    .find(|e| e.robot == robot)
                    .map(|e| e.action.clone()),
            }
        };
        let robots = self
            .robots
            .iter()
            .map(|(name, r)| RobotStatus {
                robot: name.clone(),
                phase: r.phase,
                last_seen_s: r.last_seen_s,
                action: action_of(name),
            })
            .collect();
        FleetStatus {
            now_s: self.last_s,
            active: self.active.as_ref().map(|a| ActiveStatus {
                robot: a.entry.robot.clone(),
                action: a.entry.action.clone(),
                since_s: a.since_s,
            }),
            operator_present: self.operator_present,
            queue,
            robots,
            metrics: self.metrics(),
            recent_drops: self.drops.iter().cloned().collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn queue() -> FleetQueue {
        FleetQueue::new(0.0, 1.0).unwrap()
    }

    #[test]
    fn first_robot_gets_the_operator_and_others_wait_in_fifo_order() {
        let mut q = queue();
        assert_eq!(q.route(), Route::Nowhere);
        assert_eq!(
            q.enqueue("robot_1", "attach nut peg", 1.0).unwrap(),
            EnqueueOutcome::Activated
        );
        assert_eq!(
            q.enqueue("robot_0", "insert", 1.5).unwrap(),
            EnqueueOutcome::Queued { position: 0 }
        );
        assert_eq!(
            q.enqueue("robot_2", "insert", 1.6).unwrap(),
            EnqueueOutcome::Queued { position: 1 }
        );
        assert_eq!(q.route(), Route::To("robot_1".into()));
        assert!(q.routes_to("robot_1"));
        assert!(!q.routes_to("robot_0") && !q.routes_to("robot_2"));
        assert_eq!(q.phase("robot_0"), Some(RobotPhase::Waiting));

        // FIFO: the operator goes to robot_0, then robot_2, then robot_1 (re-enqueued last).
        let effect = q
            .release("robot_1", ReleaseOutcome::DemoCompleted, 3.0)
            .unwrap();
        assert_eq!(
            effect,
            ReleaseEffect::Released {
                next: Some("robot_0".into())
            }
        );
        assert_eq!(q.phase("robot_1"), Some(RobotPhase::Autonomous));
        assert_eq!(
            q.enqueue("robot_1", "insert", 3.5).unwrap(),
            EnqueueOutcome::Queued { position: 1 }
        );
        let effect = q
            .release("robot_0", ReleaseOutcome::SegmentCompleted, 4.0)
            .unwrap();
        assert_eq!(
            effect,
            ReleaseEffect::Released {
                next: Some("robot_2".into())
            }
        );
        let effect = q.release("robot_2", ReleaseOutcome::Aborted, 5.0).unwrap();
        assert_eq!(
            effect,
            ReleaseEffect::Released {
                next: Some("robot_1".into())
            }
        );
        let effect = q
            .release("robot_1", ReleaseOutcome::DemoCompleted, 6.0)
            .unwrap();
        assert_eq!(effect, ReleaseEffect::Released { next: None });
        assert_eq!(q.route(), Route::Nowhere);

        let m = q.metrics();
        assert_eq!(
            (m.demos_completed, m.segments_completed, m.segments_aborted),
            (2, 3, 1)
        );
        assert!((m.operator_busy_s - 5.0).abs() < 1e-12);
        assert!((m.operator_idle_s - 1.0).abs() < 1e-12);
        assert!((m.busy_fraction - 5.0 / 6.0).abs() < 1e-12);
        // Waits: robot_1 0, robot_0 1.5, robot_2 2.4, robot_1 1.5.
        assert_eq!(m.queue_wait.count, 4);
        assert!((m.queue_wait.mean_s - 5.4 / 4.0).abs() < 1e-12);
        assert!((m.queue_wait.max_s - 2.4).abs() < 1e-12);
        // Three hand-overs happened within the release events.
        assert_eq!(m.handoff.count, 3);
        assert_eq!(m.handoff.max_s, 0.0);
    }

    #[test]
    fn idle_time_accrues_until_the_next_event() {
        let mut q = queue();
        q.advance(2.0).unwrap();
        q.enqueue("a", "insert", 2.0).unwrap();
        q.advance(5.0).unwrap();
        let m = q.metrics();
        assert_eq!((m.operator_idle_s, m.operator_busy_s), (2.0, 3.0));
        assert_eq!(q.status().active.unwrap().since_s, 2.0);
    }

    #[test]
    fn bad_input_is_rejected_and_changes_nothing() {
        let mut q = queue();
        assert_eq!(
            q.enqueue("", "insert", 0.0),
            Err(QueueError::EmptyRobotName)
        );
        assert_eq!(
            q.enqueue("  ", "insert", 0.0),
            Err(QueueError::EmptyRobotName)
        );
        assert_eq!(
            q.enqueue("a", " ", 0.0),
            Err(QueueError::EmptyActionName { robot: "a".into() })
        );
        q.enqueue("a", "insert", 1.0).unwrap();
        q.enqueue("b", "insert", 1.0).unwrap();
        assert_eq!(
            q.enqueue("a", "insert", 1.1),
            Err(QueueError::AlreadyActive { robot: "a".into() })
        );
        assert_eq!(
            q.enqueue("b", "insert", 1.1),
            Err(QueueError::AlreadyQueued { robot: "b".into() })
        );
        assert_eq!(
            q.release("zed", ReleaseOutcome::Aborted, 1.2),
            Err(QueueError::UnknownRobot {
                robot: "zed".into()
            })
        );
        q.heartbeat("c", 1.2).unwrap();
        assert_eq!(
            q.release("c", ReleaseOutcome::Aborted, 1.2),
            Err(QueueError::NotQueued {
                robot: "c".into(),
                phase: RobotPhase::Autonomous
            })
        );
        assert!(matches!(
            q.enqueue("c", "insert", 0.5),
            Err(QueueError::TimeWentBackwards { now_s, last_s }) if now_s == 0.5 && last_s == 1.2
        ));
        assert!(matches!(
            q.heartbeat("c", f64::NAN),
            Err(QueueError::NonFiniteTime { .. })
        ));
        assert_eq!(
            q.drop_robot("zed", "gone", 1.3),
            Err(QueueError::UnknownRobot {
                robot: "zed".into()
            })
        );
        assert!(matches!(
            FleetQueue::new(0.0, 0.0),
            Err(QueueError::BadHeartbeatTimeout { .. })
        ));
        assert!(matches!(
            FleetQueue::new(f64::INFINITY, 1.0),
            Err(QueueError::NonFiniteTime { .. })
        ));
        // Nothing above changed the queue.
        assert_eq!(q.active_robot(), Some("a"));
        assert_eq!(q.queue_len(), 1);
        assert_eq!(q.last_event_s(), 1.2);
        // The errors print something readable.
        assert_eq!(
            QueueError::AlreadyQueued { robot: "b".into() }.to_string(),
            "robot `b` is already queued"
        );
    }

    #[test]
    fn a_waiting_robot_can_withdraw() {
        let mut q = queue();
        q.enqueue("a", "insert", 0.0).unwrap();
        q.enqueue("b", "insert", 0.1).unwrap();
        q.enqueue("c", "insert", 0.2).unwrap();
        assert_eq!(
            q.release("b", ReleaseOutcome::Aborted, 0.3).unwrap(),
            ReleaseEffect::Withdrawn
        );
        assert_eq!(q.phase("b"), Some(RobotPhase::Autonomous));
        // A withdrawal is not a served segment.
        assert_eq!(q.metrics().segments_aborted, 0);
        let next = q
            .release("a", ReleaseOutcome::SegmentCompleted, 0.4)
            .unwrap();
        assert_eq!(
            next,
            ReleaseEffect::Released {
                next: Some("c".into())
            }
        );
    }

    #[test]
    fn active_robot_timing_out_hands_the_operator_on_and_status_says_so() {
        let mut q = FleetQueue::new(0.0, 1.0).unwrap();
        q.enqueue("robot_0", "insert", 0.0).unwrap();
        q.enqueue("robot_1", "insert", 0.2).unwrap();
        q.heartbeat("robot_2", 0.2).unwrap();
        // robot_1 and robot_2 keep beating, robot_0 goes silent after 0.0.
        q.heartbeat("robot_1", 0.9).unwrap();
        q.heartbeat("robot_2", 0.9).unwrap();
        // 1.0 s after its last event robot_0 is not late yet (strictly greater than the timeout).
        assert!(q.expire(1.0).unwrap().is_empty());
        let dropped = q.expire(1.05).unwrap();
        assert_eq!(dropped.len(), 1);
        assert_eq!(dropped[0].robot, "robot_0");
        assert_eq!(dropped[0].reason, DropReason::HeartbeatTimeout);
        assert_eq!(dropped[0].phase_before, RobotPhase::Active);
        assert_eq!(dropped[0].operator_moved_to.as_deref(), Some("robot_1"));
        assert_eq!(q.route(), Route::To("robot_1".into()));
        let s = q.status();
        assert_eq!(s.recent_drops, dropped);
        assert_eq!(
            s.robots
                .iter()
                .find(|r| r.robot == "robot_0")
                .unwrap()
                .phase,
            RobotPhase::Lost
        );
        assert_eq!(s.metrics.robots_dropped, 1);
        assert_eq!(s.metrics.segments_aborted, 1);
        // A lost robot is not dropped twice, and an event from it brings it back.
        assert!(q.expire(5.0).unwrap().iter().all(|d| d.robot != "robot_0"));
        assert_eq!(
            q.enqueue("robot_0", "insert", 5.0).unwrap(),
            EnqueueOutcome::Activated
        );
    }

    #[test]
    fn operator_skips_stale_waiting_robots_when_the_active_one_times_out() {
        let mut q = FleetQueue::new(0.0, 1.0).unwrap();
        q.enqueue("b_active", "insert", 0.0).unwrap();
        q.enqueue("a_stale", "insert", 0.0).unwrap();
        q.enqueue("c_alive", "insert", 0.0).unwrap();
        q.heartbeat("c_alive", 1.5).unwrap();
        let notices = q.expire(1.6).unwrap();
        let dropped: Vec<&str> = notices.iter().map(|n| n.robot.as_str()).collect();
        assert_eq!(dropped, ["a_stale", "b_active"]);
        assert_eq!(notices[1].operator_moved_to.as_deref(), Some("c_alive"));
        assert_eq!(q.route(), Route::To("c_alive".into()));
        // Only the active robot's segment was cut short.
        assert_eq!(q.metrics().segments_aborted, 1);
    }

    #[test]
    fn explicit_drop_of_waiting_and_active_robots() {
        let mut q = queue();
        q.enqueue("a", "insert", 0.0).unwrap();
        q.enqueue("b", "insert", 0.0).unwrap();
        q.enqueue("c", "insert", 0.0).unwrap();
        let n = q.drop_robot("b", "goal cancelled", 0.5).unwrap();
        assert_eq!(n.phase_before, RobotPhase::Waiting);
        assert_eq!(n.operator_moved_to, None);
        assert_eq!(q.route(), Route::To("a".into()));
        let n = q.drop_robot("a", "node gone", 0.6).unwrap();
        assert_eq!(n.reason, DropReason::Explicit("node gone".into()));
        assert_eq!(n.operator_moved_to.as_deref(), Some("c"));
        let n = q.drop_robot("c", "node gone", 0.7).unwrap();
        assert_eq!(n.operator_moved_to, None);
        assert_eq!(q.route(), Route::Nowhere);
        assert!(matches!(
            q.drop_robot("c", "again", 0.8),
            Err(QueueError::NotQueued { .. })
        ));
        assert!(matches!(
            q.release("c", ReleaseOutcome::Aborted, 0.8),
            Err(QueueError::NotQueued {
                phase: RobotPhase::Lost,
                ..
            })
        ));
        assert_eq!(q.metrics().handoff.count, 1);
    }

    #[test]
    fn status_is_sorted_and_complete() {
        let mut q = queue();
        q.heartbeat("robot_9", 0.0).unwrap();
        q.enqueue("robot_3", "attach frame stand", 0.1).unwrap();
        q.enqueue("robot_10", "attach tool frame", 0.2).unwrap();
        q.enqueue("robot_1", "insert", 0.3).unwrap();
        let s = q.status();
        assert_eq!(s.now_s, 0.3);
        let active = s.active.clone().unwrap();
        assert_eq!(
            (active.robot.as_str(), active.action.as_str()),
            ("robot_3", "attach frame stand")
        );
        let queued: Vec<&str> = s.queue.iter().map(|e| e.robot.as_str()).collect();
        assert_eq!(queued, ["robot_10", "robot_1"]);
        assert!(s.queue.windows(2).all(|w| w[0].seq < w[1].seq));
        let names: Vec<&str> = s.robots.iter().map(|r| r.robot.as_str()).collect();
        assert_eq!(names, ["robot_1", "robot_10", "robot_3", "robot_9"]);
        let phases: Vec<RobotPhase> = s.robots.iter().map(|r| r.phase).collect();
        assert_eq!(
            phases,
            [
                RobotPhase::Waiting,
                RobotPhase::Waiting,
                RobotPhase::Active,
                RobotPhase::Autonomous
            ]
        );
        assert_eq!(s.robots[1].action.as_deref(), Some("attach tool frame"));
        assert_eq!(s.robots[3].action, None);
        // Same events, same snapshot.
        let mut q2 = queue();
        q2.heartbeat("robot_9", 0.0).unwrap();
        q2.enqueue("robot_3", "attach frame stand", 0.1).unwrap();
        q2.enqueue("robot_10", "attach tool frame", 0.2).unwrap();
        q2.enqueue("robot_1", "insert", 0.3).unwrap();
        assert_eq!(q2.status(), s);
    }

    #[test]
    fn recent_drops_are_bounded() {
        let mut q = FleetQueue::new(0.0, 1.0).unwrap();
        for i in 0..(RECENT_DROPS_KEPT + 4) {
            q.heartbeat(&format!("r{i:02}"), 0.0).unwrap();
        }
        assert_eq!(q.expire(2.0).unwrap().len(), RECENT_DROPS_KEPT + 4);
        let s = q.status();
        assert_eq!(s.recent_drops.len(), RECENT_DROPS_KEPT);
        assert_eq!(s.recent_drops[0].robot, "r04");
        assert_eq!(s.metrics.robots_dropped, (RECENT_DROPS_KEPT + 4) as u64);
    }

    #[test]
    fn an_absent_operator_takes_no_new_robot() {
        let mut q = queue();
        q.enqueue("a", "insert", 0.0).unwrap();
        q.enqueue("b", "insert", 0.0).unwrap();
        assert_eq!(q.set_operator_present(false, 1.0).unwrap(), None);
        assert!(!q.status().operator_present);
        // The segment under way finishes; then nobody gets the operator.
        let effect = q.release("a", ReleaseOutcome::DemoCompleted, 2.0).unwrap();
        assert_eq!(effect, ReleaseEffect::Released { next: None });
        assert_eq!(q.route(), Route::Nowhere);
        assert_eq!(
            q.enqueue("c", "insert", 3.0).unwrap(),
            EnqueueOutcome::Queued { position: 1 }
        );
        assert_eq!(
            q.set_operator_present(true, 5.0).unwrap().as_deref(),
            Some("b")
        );
        assert_eq!(q.route(), Route::To("b".into()));
        let m = q.metrics();
        assert_eq!(
            (m.operator_busy_s, m.operator_idle_s, m.operator_away_s),
            (2.0, 0.0, 3.0)
        );
        assert_eq!(m.busy_fraction, 1.0);
    }

    #[test]
    fn random_event_sequences_keep_the_invariants() {
        use crate::sim::SplitMix64;
        let names = ["r0", "r1", "r2", "r3", "r4"];
        for seed in 0..50 {
            let mut rng = SplitMix64::new(seed);
            let mut q = FleetQueue::new(0.0, 0.5).unwrap();
            let mut now_s = 0.0;
            let mut served = 0u64;
            for _ in 0..400 {
                now_s += 0.2 * rng.next_f64();
                let robot = names[(rng.next_u64() % names.len() as u64) as usize];
                let before_active = q.active_robot().map(str::to_owned);
                let ok = match rng.next_u64() % 6 {
                    0 => q.enqueue(robot, "insert", now_s).is_ok(),
                    1 => q
                        .release(robot, ReleaseOutcome::DemoCompleted, now_s)
                        .is_ok(),
                    2 => q.heartbeat(robot, now_s).is_ok(),
                    3 => q.drop_robot(robot, "test", now_s).is_ok(),
                    4 => q.expire(now_s).is_ok(),
                    _ => q
                        .set_operator_present(!rng.next_u64().is_multiple_of(4), now_s)
                        .is_ok(),
                };
                // An active robot leaves only by its release or its drop, never to be re-activated in
                // the same event; either ends one served segment.
                if ok && before_active.is_some() && q.active_robot() != before_active.as_deref() {
                    served += 1;
                }
                let s = q.status();
                // At most one robot is active; it is the routed one and is not in the queue.
                let active: Vec<&RobotStatus> = s
                    .robots
                    .iter()
                    .filter(|r| r.phase == RobotPhase::Active)
                    .collect();
                assert!(active.len() <= 1);
                assert_eq!(
                    active.first().map(|r| r.robot.clone()),
                    s.active.as_ref().map(|a| a.robot.clone())
                );
                match q.route() {
                    Route::To(r) => assert_eq!(Some(r.as_str()), q.active_robot()),
                    Route::Nowhere => assert!(q.active_robot().is_none()),
                }
                // The queue holds exactly the waiting robots, once each.
                let mut queued: Vec<&str> = s.queue.iter().map(|e| e.robot.as_str()).collect();
                queued.sort_unstable();
                let waiting: Vec<&str> = s
                    .robots
                    .iter()
                    .filter(|r| r.phase == RobotPhase::Waiting)
                    .map(|r| r.robot.as_str())
                    .collect();
                assert_eq!(queued, waiting);
                // A present operator never idles while robots wait.
                if s.operator_present && s.active.is_none() {
                    assert!(s.queue.is_empty());
                }
                // Time is fully accounted for.
                let m = s.metrics;
                let total = m.operator_busy_s + m.operator_idle_s + m.operator_away_s;
                assert!((total - s.now_s).abs() < 1e-9);
                assert_eq!(m.segments_completed + m.segments_aborted, served);
            }
        }
    }

    /// A policy other than FIFO plugs in: last in, first out.
    #[derive(Default)]
    struct Lifo(Vec<QueueEntry>);

    impl QueuePolicy for Lifo {
        fn push(&mut self, entry: QueueEntry) {
            self.0.push(entry);
        }
        fn pop_next(&mut self, _now_s: f64) -> Option<QueueEntry> {
            self.0.pop()
        }
        fn remove(&mut self, robot: &str) -> Option<QueueEntry> {
            let i = self.0.iter().position(|e| e.robot == robot)?;
            Some(self.0.remove(i))
        }
        fn entries(&self) -> Vec<&QueueEntry> {
            self.0.iter().rev().collect()
        }
        fn len(&self) -> usize {
            self.0.len()
        }
    }

    #[test]
    fn the_policy_is_swappable_and_the_lock_stays() {
        let mut q = FleetQueue::with_policy(Lifo::default(), 0.0, 1.0).unwrap();
        q.enqueue("a", "insert", 0.0).unwrap();
        q.enqueue("b", "insert", 0.1).unwrap();
        assert_eq!(
            q.enqueue("c", "insert", 0.2).unwrap(),
            EnqueueOutcome::Queued { position: 0 }
        );
        // Only one robot holds the operator however many wait.
        assert_eq!(q.active_robot(), Some("a"));
        let next = q
            .release("a", ReleaseOutcome::SegmentCompleted, 0.3)
            .unwrap();
        assert_eq!(
            next,
            ReleaseEffect::Released {
                next: Some("c".into())
            }
        );
    }

    #[test]
    fn latency_percentiles_use_nearest_rank() {
        let mut r = LatencyRecorder::default();
        for i in 1..=100 {
            r.record(f64::from(i) / 1000.0);
        }
        let s = r.stats();
        assert_eq!(s.count, 100);
        assert!((s.p50_s - 0.050).abs() < 1e-12);
        assert!((s.p99_s - 0.099).abs() < 1e-12);
        assert!((s.max_s - 0.100).abs() < 1e-12);
        assert!((s.mean_s - 0.0505).abs() < 1e-12);
        assert_eq!(LatencyRecorder::default().stats(), LatencyStats::default());
    }
}
