//! TAMP-gated teleoperation: the paper's Algorithm 1 as a sans-I/O state machine.
//!
//! - [`episode`]: the executor ([`Episode`]): events in, commands out, no clock, no I/O.
//! - [`safety`]: the filter for streamed operator and policy commands.
//! - [`sides`]: traits for the robot, planner, fleet queue and policy sides, and [`sides::dispatch`]
//!   that routes an episode's commands to them.
//! - [`testing`]: test doubles of those sides and a fixed-step loop that runs whole episodes.
//! - [`types`]: the plain value types (plans, actions, literals, twists, observations).
//! - `ros` (feature `node`, on by default): the node's message conversions.
//!
//! Without default features the crate has no ROS or DDS dependency; the `teleop_gate` node
//! (`src/bin/teleop_gate`, feature `node`) converts messages at its edge.
//!
//! # Example
//!
//! A Square-like episode against the shipped doubles, with a scripted operator:
//!
//! ```
//! use teleop_gate::testing::{
//!     square_like_plan, EffectRegion, FakePlanner, FakeQueue, FakeRobot, Harness, PlanResponse,
//!     ScriptedOperator,
//! };
//! use teleop_gate::{Episode, EpisodeConfig, EpisodeGoal, Literal, Mode, Outcome, Source};
//!
//! let goal = EpisodeGoal { task: "square".into(), mode: Mode::Human, time_limit_s: 60.0 };
//! let episode = Episode::new(goal, EpisodeConfig::default(), 0.0).unwrap();
//! let attached = Literal::new("Attached", &["nut", "peg"]);
//! let mut robot = FakeRobot::new(7, [0.1, 0.0, 1.0]);
//! robot.regions.push(EffectRegion {
//!     literal: attached.clone(),
//!     center_m: [0.2, 0.1, 0.9],
//!     radius_m: 0.01,
//! });
//! robot.goal = vec![attached];
//! let planner = FakePlanner::new(vec![PlanResponse::Plan(square_like_plan(7))]);
//! let mut h = Harness::new(episode, robot, planner, FakeQueue::new(0.5));
//! let mut operator = ScriptedOperator::new(vec![[0.2, 0.1, 0.9]], Source::Operator);
//! let report = h.run(30.0, &mut |t, r, p| operator.input(t, r, p)).unwrap();
//! assert_eq!(report.outcome, Outcome::Success);
//! assert_eq!(report.stats.handoffs, 1);
//! ```

pub mod episode;
#[cfg(feature = "node")]
pub mod ros;
pub mod safety;
pub mod sides;
pub mod testing;
pub mod types;

pub use episode::{
    Command, Episode, EpisodeConfig, EpisodeGoal, EpisodeReport, EpisodeStats, Event, Feedback,
    GoalError, Source, FULL_TELEOP_ACTION,
};
pub use safety::{Rejection, SafetyConfig, SafetyConfigError, SafetyFilter, WorkspaceBox};
pub use types::{
    Action, ActionBody, ActionId, Controller, Literal, Mode, Observation, Outcome, Phase, Plan,
    SegmentKind, TrajectoryPoint, Twist, EMPTY_PREDICATE,
};
