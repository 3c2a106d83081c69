//! HITL-TAMP ROS 2 interfaces.
