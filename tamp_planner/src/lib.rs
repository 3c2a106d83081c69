//! PDDLStream-style task and motion planning with human actions (issue 4).
//!
//! - [`motion`]: the motion planner (RRT-Connect in joint space over the `hitl_core`
//!   collision world, shortcutting, time parameterization) and its benchmark problem format.
//! - [`tamp`]: whole-task planning from an observed state: the PDDL problem from the
//!   `hitl_core` task definition, the Rust streams bound to the symbolic planner
//!   (`tamp_symbolic`), learned constraints (decision 0006), plans with trajectories, and
//!   their validation.

pub mod motion;
pub mod tamp;
