//! Helpers for tests, benchmarks and demos that open DDS: they always run behind the isolation
//! guard ([`Isolation::Required`]), whatever the environment says.
//!
//! A test that starts node processes passes [`ISOLATED_ENV`] to them (so the nodes' own
//! [`Isolation::FromEnv`] guard applies too) and calls [`require_isolated`] first, so that a
//! test run outside `scripts/netns-run` fails at once with a message saying how to run it.

use crate::{
    config::NodeConfig,
    isolation::{self, Isolation, IsolationError},
    node::{create_node, NodeError, RosNode},
};

/// Environment to set on every node process a test or demo starts.
pub const ISOLATED_ENV: [(&str, &str); 1] = [(isolation::REQUIRE_ISOLATION_ENV, "1")];

/// Ok inside a loopback-only network namespace; otherwise the error explains how to run the
/// test (`scripts/netns-run cargo nextest run ...`).
pub fn require_isolated() -> Result<(), IsolationError> {
    isolation::enforce(Isolation::Required)
}

/// [`create_node`] with the isolation guard always on.
pub fn create_isolated_node(config: &NodeConfig) -> Result<RosNode, NodeError> {
    create_node(config, Isolation::Required)
}
