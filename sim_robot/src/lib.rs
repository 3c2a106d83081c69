//! Simulated Franka Panda with the HITL-TAMP task scenes.
//!
//! Not implemented yet (issue 3): physics, controllers, sensors and the `sim_robot` and
//! `scripted_operator` nodes will live here. The crate exists so the workspace and the ROS
//! package layout are complete.
