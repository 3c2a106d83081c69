//! PDDLStream-style task and motion planning with human actions (issue 4).
//!
//! Done so far: [`motion`], the motion planner (RRT-Connect in joint space over the
//! `hitl_core` collision world, shortcutting, time parameterization) and its benchmark
//! problem format. Still to come: the PDDL and stream parsers, the adaptive planner, the Rust
//! streams and the `tamp_planner` node.

pub mod motion;
