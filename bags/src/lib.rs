//! Demonstrations as rosbag2: recording, constraint learning and export.
//!
//! Not implemented yet (issue 6): the rosbag2 MCAP writer/reader, the `recorder` node and the
//! `hitl_bags` CLI will live here.
