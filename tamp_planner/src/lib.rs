//! PDDLStream-style task and motion planning with human actions.
//!
//! Not implemented yet (issue 4): the PDDL and stream parsers, the adaptive planner, the Rust
//! streams and the `tamp_planner` node will live here.
