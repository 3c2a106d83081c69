//! TAMP-gated teleoperation: the paper's Algorithm 1 as a sans-I/O state machine.
//!
//! - [`episode`]: the executor ([`Episode`]): events in, commands out, no clock, no I/O.
//! - [`safety`]: the filter for streamed operator and policy commands.
//! - [`sides`]: traits for the robot, planner, fleet queue and policy sides, and [`sides::dispatch`]
//!   that routes an episode's commands to them.
//! - [`testing`]: test doubles of those sides and a fixed-step loop that runs whole episodes.
//! - [`types`]: the plain value types (plans, actions, literals, twists, observations).
//!
//! The crate has no ROS or DDS dependency; the `teleop_gate` node converts messages at its edge.

pub mod episode;
pub mod safety;
pub mod sides;
pub mod testing;
pub mod types;

pub use episode::{
    Command, Episode, EpisodeConfig, EpisodeGoal, EpisodeReport, EpisodeStats, Event, Feedback,
    GoalError, Source,
};
pub use safety::{Rejection, SafetyConfig, SafetyConfigError, SafetyFilter, WorkspaceBox};
pub use types::{
    Action, ActionBody, Controller, Literal, Mode, Observation, Outcome, Phase, Plan, SegmentKind,
    TrajectoryPoint, Twist,
};
