//! Test doubles for the robot, planner, fleet queue and policy sides, a scripted operator, and
//! a fixed-step [`Harness`] that runs whole episodes in memory (no DDS, no clock).
//!
//! The doubles are deliberately simple: [`FakeRobot`] is kinematic (joints slew towards the
//! set-point at a bounded speed; in OSC mode the end effector integrates the commanded twist,
//! decoupled from the joints), and applies exactly what it is sent, with no staleness guard of
//! its own, so tests see what the gate commands.

use crate::episode::{Command, Episode, EpisodeReport, Event, Source};
use crate::sides::{dispatch, OperatorQueue, Planner, PolicyRunner, Robot};
use crate::types::{
    Action, ActionBody, ActionId, Controller, Literal, Observation, Phase, Plan, TrajectoryPoint,
    Twist,
};
use std::collections::VecDeque;

/// A call the fake robot received, with the harness time.
#[derive(Debug, Clone, PartialEq)]
pub enum RobotCall {
    /// `switch_controller`.
    Switch(Controller),
    /// `send_joint_positions`.
    Joints(Vec<f64>),
    /// `send_twist`.
    Twist(Twist),
    /// `send_gripper`.
    Gripper(f64),
}

/// A sphere that makes a literal true (latched) once the end effector enters it.
#[derive(Debug, Clone, PartialEq)]
pub struct EffectRegion {
    /// The literal it makes true.
    pub literal: Literal,
    /// Centre, base frame, m.
    pub center_m: [f64; 3],
    /// Radius, m.
    pub radius_m: f64,
}

/// A kinematic robot and task double.
#[derive(Debug, Clone)]
pub struct FakeRobot {
    /// Joint positions, rad.
    pub joints_rad: Vec<f64>,
    /// Joint slew speed, rad/s.
    pub joint_speed_rad_per_s: f64,
    /// Joints ignore set-points when true (to provoke tracking failures).
    pub frozen_joints: bool,
    /// End-effector position, m.
    pub ee_position_m: [f64; 3],
    /// Last gripper command.
    pub gripper: f64,
    /// The active controller.
    pub active: Option<Controller>,
    /// Regions that make literals true.
    pub regions: Vec<EffectRegion>,
    /// Goal literals; the goal holds when all of them hold (and there is at least one).
    pub goal: Vec<Literal>,
    /// Literals that hold now.
    pub literals: Vec<Literal>,
    /// When false the robot reports nothing (its process is gone).
    pub alive: bool,
    /// Every call received, with the harness time.
    pub log: Vec<(f64, RobotCall)>,
    /// Harness time, set before each dispatch, s.
    pub now_s: f64,
    joint_target: Option<Vec<f64>>,
    twist: Twist,
}

impl FakeRobot {
    /// A robot with `joints` joints at zero, the end effector at `ee_position_m`.
    pub fn new(joints: usize, ee_position_m: [f64; 3]) -> Self {
        Self {
            joints_rad: vec![0.0; joints],
            joint_speed_rad_per_s: 2.0,
            frozen_joints: false,
            ee_position_m,
            gripper: -1.0,
            active: None,
            regions: Vec::new(),
            goal: Vec::new(),
            literals: Vec::new(),
            alive: true,
            log: Vec::new(),
            now_s: 0.0,
            joint_target: None,
            twist: Twist::ZERO,
        }
    }

    /// The twist the OSC controller is applying now.
    pub fn current_twist(&self) -> Twist {
        self.twist
    }

    /// True when the goal holds.
    pub fn goal_satisfied(&self) -> bool {
        !self.goal.is_empty() && self.goal.iter().all(|g| self.literals.contains(g))
    }

    /// Advances the double by `dt_s`.
    pub fn step(&mut self, dt_s: f64) {
        if !self.alive {
            return;
        }
        match self.active {
            Some(Controller::JointPosition) => {
                if let (Some(target), false) = (&self.joint_target, self.frozen_joints) {
                    let max = self.joint_speed_rad_per_s * dt_s;
                    for (q, t) in self.joints_rad.iter_mut().zip(target) {
                        *q += (t - *q).clamp(-max, max);
                    }
                }
            }
            Some(Controller::Osc) => {
                for (p, v) in self.ee_position_m.iter_mut().zip(self.twist.linear_m_per_s) {
                    *p += v * dt_s;
                }
            }
            None => {}
        }
        for region in &self.regions {
            let d2: f64 = region
                .center_m
                .iter()
                .zip(self.ee_position_m)
                .map(|(c, p)| (c - p).powi(2))
                .sum();
            if d2.sqrt() <= region.radius_m && !self.literals.contains(&region.literal) {
                self.literals.push(region.literal.clone());
            }
        }
    }

    /// The observation at `time_s`, or `None` when the robot is gone.
    pub fn observe(&self, time_s: f64) -> Option<Observation> {
        self.alive.then(|| Observation {
            time_s,
            joint_positions_rad: self.joints_rad.clone(),
            ee_position_m: self.ee_position_m,
            literals: self.literals.clone(),
            goal_satisfied: self.goal_satisfied(),
            // The double's fingers move at once: fully open (0.08 m) or closed on something.
            gripper_opening_m: Some(if self.gripper <= 0.0 { 0.08 } else { 0.03 }),
        })
    }

    /// The twists received, with times.
    pub fn twists(&self) -> Vec<(f64, Twist)> {
        self.log
            .iter()
            .filter_map(|(t, c)| match c {
                RobotCall::Twist(tw) => Some((*t, *tw)),
                _ => None,
            })
            .collect()
    }
}

impl Robot for FakeRobot {
    fn switch_controller(&mut self, controller: Controller) {
        self.log.push((self.now_s, RobotCall::Switch(controller)));
        self.active = Some(controller);
        self.twist = Twist::ZERO;
        self.joint_target = None;
    }

    fn send_joint_positions(&mut self, positions_rad: &[f64]) {
        self.log
            .push((self.now_s, RobotCall::Joints(positions_rad.to_vec())));
        // Commands to an inactive controller are ignored, as on ros2_control; so are
        // wrong-size ones.
        if self.active == Some(Controller::JointPosition)
            && positions_rad.len() == self.joints_rad.len()
        {
            self.joint_target = Some(positions_rad.to_vec());
        }
    }

    fn send_twist(&mut self, twist: &Twist) {
        self.log.push((self.now_s, RobotCall::Twist(*twist)));
        if self.active == Some(Controller::Osc) {
            self.twist = *twist;
        }
    }

    fn send_gripper(&mut self, value: f64) {
        self.log.push((self.now_s, RobotCall::Gripper(value)));
        self.gripper = value;
    }
}

/// A scripted planner answer.
#[derive(Debug, Clone, PartialEq)]
pub enum PlanResponse {
    /// Answer with this plan.
    Plan(Plan),
    /// Answer with this failure.
    Fail(String),
    /// Never answer (planner gone).
    Silent,
}

/// A planner double that answers requests from a script, after a latency.
#[derive(Debug, Clone, Default)]
pub struct FakePlanner {
    /// Answers, in order; when empty, requests fail with "no scripted plan".
    pub responses: VecDeque<PlanResponse>,
    /// Delay before an answer, s.
    pub latency_s: f64,
    /// Requests seen: id, task, literals.
    pub requests: Vec<(u64, String, Vec<Literal>)>,
    /// Harness time, s.
    pub now_s: f64,
    pending: Option<(u64, f64, PlanResponse)>,
}

impl FakePlanner {
    /// A planner answering with `responses` in order.
    pub fn new(responses: Vec<PlanResponse>) -> Self {
        Self {
            responses: responses.into(),
            ..Self::default()
        }
    }

    /// The answer due at `now_s`, if any.
    pub fn poll(&mut self, now_s: f64) -> Option<Event> {
        let (id, due_s, _) = self.pending.as_ref()?;
        if now_s < *due_s {
            return None;
        }
        let request_id = *id;
        let (_, _, response) = self.pending.take()?;
        let result = match response {
            PlanResponse::Plan(p) => Ok(p),
            PlanResponse::Fail(m) => Err(m),
            PlanResponse::Silent => return None,
        };
        Some(Event::PlanResult {
            time_s: now_s,
            request_id,
            result,
        })
    }
}

impl Planner for FakePlanner {
    fn request_plan(&mut self, request_id: u64, task: &str, literals: &[Literal]) {
        self.requests
            .push((request_id, task.to_owned(), literals.to_vec()));
        let response = self
            .responses
            .pop_front()
            .unwrap_or_else(|| PlanResponse::Fail("no scripted plan".into()));
        self.pending = Some((request_id, self.now_s + self.latency_s, response));
    }
}

/// A fleet-queue double: grants the operator a fixed delay after each enqueue.
#[derive(Debug, Clone, Default)]
pub struct FakeQueue {
    /// Delay from enqueue to grant, s.
    pub grant_delay_s: f64,
    /// Enqueues seen: time, action.
    pub enqueues: Vec<(f64, String)>,
    /// Release times.
    pub releases: Vec<f64>,
    /// `demo_completed` of each release, in order.
    pub release_demos: Vec<bool>,
    /// True while this robot holds the operator.
    pub granted: bool,
    /// Harness time, s.
    pub now_s: f64,
    waiting_since_s: Option<f64>,
}

impl FakeQueue {
    /// A queue granting `grant_delay_s` after each enqueue.
    pub fn new(grant_delay_s: f64) -> Self {
        Self {
            grant_delay_s,
            ..Self::default()
        }
    }

    /// The grant due at `now_s`, if any.
    pub fn poll(&mut self, now_s: f64) -> Option<Event> {
        let since = self.waiting_since_s?;
        if now_s - since < self.grant_delay_s {
            return None;
        }
        self.waiting_since_s = None;
        self.granted = true;
        Some(Event::OperatorGranted { time_s: now_s })
    }
}

impl OperatorQueue for FakeQueue {
    fn enqueue(&mut self, action: &ActionId) {
        self.enqueues.push((self.now_s, action.label()));
        self.waiting_since_s = Some(self.now_s);
    }

    fn release(&mut self, demo_completed: bool) {
        self.releases.push(self.now_s);
        self.release_demos.push(demo_completed);
        self.waiting_since_s = None;
        self.granted = false;
    }
}

/// A policy-runner double that records starts and stops.
#[derive(Debug, Clone, Default)]
pub struct FakePolicy {
    /// Actions it was started for.
    pub started: Vec<String>,
    /// Times it was stopped.
    pub stops: u32,
    /// True while running.
    pub running: bool,
}

impl PolicyRunner for FakePolicy {
    fn start(&mut self, action: &ActionId) {
        self.started.push(action.label());
        self.running = true;
    }

    fn stop(&mut self) {
        self.stops += 1;
        self.running = false;
    }
}

/// An operator (or policy) that steers the end effector towards a target with a proportional
/// law while it controls the robot, optionally going quiet in given time windows.
#[derive(Debug, Clone)]
pub struct ScriptedOperator {
    /// Target positions, visited in order; the next is taken once within 5 mm.
    pub targets_m: Vec<[f64; 3]>,
    /// Proportional gain, 1/s.
    pub gain_per_s: f64,
    /// Who it speaks as.
    pub source: Source,
    /// Windows `[from, to)` in which it sends nothing, s.
    pub quiet_s: Vec<(f64, f64)>,
    /// Say "segment done" on reaching the last target instead of relying on the effects.
    pub say_done: bool,
    next: usize,
}

impl ScriptedOperator {
    /// An operator steering to `targets_m` as `source`.
    pub fn new(targets_m: Vec<[f64; 3]>, source: Source) -> Self {
        Self {
            targets_m,
            gain_per_s: 4.0,
            source,
            quiet_s: Vec::new(),
            say_done: false,
            next: 0,
        }
    }

    /// Input for one step at `time_s`, given the robot and the gate's phase.
    pub fn input(&mut self, time_s: f64, robot: &FakeRobot, phase: Phase) -> Vec<Event> {
        let controlling = matches!(
            (phase, self.source),
            (Phase::Human, Source::Operator) | (Phase::Policy, Source::Policy)
        );
        if !controlling
            || self
                .quiet_s
                .iter()
                .any(|(a, b)| time_s >= *a && time_s < *b)
        {
            return Vec::new();
        }
        let Some(target) = self.targets_m.get(self.next) else {
            return Vec::new();
        };
        let d: Vec<f64> = (0..3).map(|i| target[i] - robot.ee_position_m[i]).collect();
        if d.iter().map(|x| x * x).sum::<f64>().sqrt() < 0.005 {
            self.next += 1;
            if self.next == self.targets_m.len() && self.say_done {
                return vec![Event::SegmentDone {
                    time_s,
                    source: self.source,
                }];
            }
        }
        let v = [
            d[0] * self.gain_per_s,
            d[1] * self.gain_per_s,
            d[2] * self.gain_per_s,
        ];
        vec![Event::Twist {
            time_s,
            source: self.source,
            twist: Twist::new(v, [0.0; 3]),
        }]
    }
}

/// Runs an episode against the doubles with a fixed time step.
#[derive(Debug, Clone)]
pub struct Harness {
    /// The episode under test.
    pub episode: Episode,
    /// Robot double.
    pub robot: FakeRobot,
    /// Planner double.
    pub planner: FakePlanner,
    /// Queue double.
    pub queue: FakeQueue,
    /// Policy double.
    pub policy: FakePolicy,
    /// Current time, s.
    pub time_s: f64,
    /// Step, s.
    pub dt_s: f64,
    /// Segment commands seen, in order.
    pub segments: Vec<Command>,
    /// Plan actions completed, in order: plan index and action.
    pub completed: Vec<(usize, ActionId)>,
    /// The report, once finished.
    pub report: Option<EpisodeReport>,
    /// Phase after each step, with time (for assertions on phase sequences).
    pub phases: Vec<(f64, Phase)>,
}

impl Harness {
    /// A harness at time `episode`'s start (taken as 0 s) with step `dt_s`.
    pub fn new(episode: Episode, robot: FakeRobot, planner: FakePlanner, queue: FakeQueue) -> Self {
        Self {
            episode,
            robot,
            planner,
            queue,
            policy: FakePolicy::default(),
            time_s: 0.0,
            dt_s: 0.01,
            completed: Vec::new(),
            segments: Vec::new(),
            report: None,
            phases: Vec::new(),
        }
    }

    /// Feeds one event to the episode and carries out its commands.
    pub fn feed(&mut self, event: Event) {
        let commands = self.episode.handle(event);
        self.robot.now_s = self.time_s;
        self.planner.now_s = self.time_s;
        self.queue.now_s = self.time_s;
        let unrouted = dispatch(
            commands,
            &mut self.robot,
            &mut self.planner,
            &mut self.queue,
            &mut self.policy,
        );
        self.segments.extend(unrouted.segments);
        self.completed.extend(unrouted.completed);
        if unrouted.report.is_some() {
            self.report = unrouted.report;
        }
    }

    /// One step: the robot moves, then observation, planner and queue answers, `input` (operator
    /// or policy), and a tick are fed, in that order.
    pub fn step(&mut self, input: &mut dyn FnMut(f64, &FakeRobot, Phase) -> Vec<Event>) {
        self.time_s += self.dt_s;
        let t = self.time_s;
        self.robot.step(self.dt_s);
        if let Some(obs) = self.robot.observe(t) {
            self.feed(Event::Observation(obs));
        }
        if let Some(e) = self.planner.poll(t) {
            self.feed(e);
        }
        if let Some(e) = self.queue.poll(t) {
            self.feed(e);
        }
        for e in input(t, &self.robot, self.episode.phase()) {
            self.feed(e);
        }
        self.feed(Event::Tick { time_s: t });
        self.phases.push((t, self.episode.phase()));
    }

    /// Steps until the episode ends or `max_time_s` passes; returns the report, if any.
    pub fn run(
        &mut self,
        max_time_s: f64,
        input: &mut dyn FnMut(f64, &FakeRobot, Phase) -> Vec<Event>,
    ) -> Option<EpisodeReport> {
        while self.report.is_none() && self.time_s < max_time_s {
            self.step(input);
        }
        self.report.clone()
    }

    /// Steps until `pred` holds or `max_time_s` passes; returns whether it held.
    pub fn run_until(
        &mut self,
        max_time_s: f64,
        input: &mut dyn FnMut(f64, &FakeRobot, Phase) -> Vec<Event>,
        pred: &mut dyn FnMut(&Harness) -> bool,
    ) -> bool {
        while self.time_s < max_time_s {
            if pred(self) {
                return true;
            }
            if self.report.is_some() {
                return false;
            }
            self.step(input);
        }
        pred(self)
    }
}

/// A joint move from `from` to `to` over `duration_s` (two points).
pub fn joint_move(
    name: &str,
    args: &[&str],
    from: &[f64],
    to: &[f64],
    duration_s: f64,
    gripper_after: Option<f64>,
) -> Action {
    Action {
        name: name.into(),
        args: args.iter().map(|a| (*a).to_owned()).collect(),
        body: ActionBody::Joint {
            points: vec![
                TrajectoryPoint {
                    time_from_start_s: 0.0,
                    positions_rad: from.to_vec(),
                },
                TrajectoryPoint {
                    time_from_start_s: duration_s,
                    positions_rad: to.to_vec(),
                },
            ],
            gripper_after,
        },
    }
}

/// A human action with the given effects.
pub fn human_action(name: &str, args: &[&str], effects: Vec<Literal>) -> Action {
    Action {
        name: name.into(),
        args: args.iter().map(|a| (*a).to_owned()).collect(),
        body: ActionBody::Human { effects },
    }
}

/// A Square-like plan for a robot with `joints` joints starting at zero: move to the nut, pick
/// it (close the gripper), move to the pre-attach pose, then the human `attach(nut, peg)` whose
/// effect is `Attached(nut, peg)`.
pub fn square_like_plan(joints: usize) -> Plan {
    let zero = vec![0.0; joints];
    let grasp = vec![0.3; joints];
    let pre_attach = vec![-0.2; joints];
    Plan {
        actions: vec![
            joint_move("move", &["q0", "q_grasp"], &zero, &grasp, 0.5, None),
            joint_move("pick", &["nut"], &grasp, &grasp, 0.1, Some(1.0)),
            joint_move(
                "move",
                &["q_grasp", "q_pre"],
                &grasp,
                &pre_attach,
                0.5,
                None,
            ),
            human_action(
                "attach",
                &["nut", "peg"],
                vec![Literal::new("Attached", &["nut", "peg"])],
            ),
        ],
    }
}
