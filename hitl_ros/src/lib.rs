//! Shared ROS 2 node glue for the HITL-TAMP nodes: the one place for what every node needs, so
//! that no node copies it.
//!
//! Pure parts (no DDS, always built):
//! - [`args`]: the `--ros-args` syntax (`-r`, `-p`, `--params-file`, `--log-level`, ...);
//! - [`names`]: name validation and expansion (namespace, `~`, substitutions);
//! - [`params`]: parameter declarations with type, default, units, range and description;
//!   checked values from `-p` and params files;
//! - [`config`]: a node's whole start-up configuration ([`config::init`]), `--help`;
//! - [`domain`]: the domain id from `ROS_DOMAIN_ID`;
//! - [`isolation`]: the guard that keeps test and demo participants off real networks;
//! - [`watchdog`]: a process whose DDS participant died exits (status 75) instead of living on
//!   deaf;
//! - [`convert`]: message ↔ `hitl_core` conversions (poses, twists, joint states, objects), with
//!   the validation every node needs at its edge.
//!
//! DDS parts (feature `ros2-client`, on by default): `qos` presets, `node` (context and node
//! creation from a [`config::NodeConfig`], logging set-up) and `testing` (the same behind the
//! isolation guard, for tests and demos).
//!
//! See the crate's README for the conventions every node follows.
//!
//! The `node` module's docs show a node's `main` from start to finish.

pub mod args;
pub mod config;
pub mod convert;
pub mod domain;
pub mod isolation;
pub mod names;
pub mod params;

#[cfg(feature = "ros2-client")]
pub mod node;
#[cfg(feature = "ros2-client")]
pub mod qos;
#[cfg(feature = "ros2-client")]
pub mod testing;
pub mod watchdog;
