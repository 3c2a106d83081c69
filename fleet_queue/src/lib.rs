//! The fleet queue: one operator, many robots (paper Sec. 4 "Queueing System" and Appendix
//! "Queueing System Analysis").
//!
//! This library has no ROS or DDS dependency; the `fleet_queue` node (feature `node`) converts messages at
//! its edge and calls it.
//!
//! - [`queue`]: the queue as a sans-I/O state machine ([`FleetQueue`]): enqueue and release, a
//!   swappable [`QueuePolicy`] (FIFO now) behind a single-operator lock, routing of operator input
//!   to the active robot only, dropping of robots that disappear (heartbeat timeout by event time or
//!   explicit drop), operator metrics and a deterministic [`FleetStatus`] snapshot.
//! - [`fleet_size`]: the paper's rule `N_robot ≥ 1 + (R_H/R_T)·(X/100)` from measured rates, with
//!   its derivation.
//! - [`sim`]: a seeded discrete-event simulation of `N` robots and one operator that predicts
//!   utilisation and throughput, checked against the rule and closed-form cases.
//!
//! The `fleet_sim` binary prints the simulation's table for `N = 1..8`.

pub mod fleet_size;
pub mod queue;
pub mod sim;

pub use fleet_size::{
    min_fleet_size, min_fleet_size_from_counts, min_fleet_size_from_durations, FleetSize,
    FleetSizeError,
};
pub use queue::{
    DropNotice, DropReason, EnqueueOutcome, FifoPolicy, FleetQueue, FleetStatus, Metrics,
    QueueEntry, QueueError, QueuePolicy, ReleaseEffect, ReleaseOutcome, RobotPhase, Route,
};
pub use sim::{simulate, sweep, DurationDist, SimConfig, SimError, SimResult};
