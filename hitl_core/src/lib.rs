//! The HITL-TAMP world model shared by every package (no ROS dependency).
//!
//! Not implemented yet (issue 3).
