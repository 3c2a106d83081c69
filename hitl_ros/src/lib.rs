//! Shared ROS 2 node glue for the HITL-TAMP nodes.
