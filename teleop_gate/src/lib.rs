//! TAMP-gated teleoperation: the paper's Algorithm 1 as a state machine.
//!
//! Not implemented yet (issue 5): the episode state machine, command mux, safety filter and
//! the `teleop_gate` action server will live here.
