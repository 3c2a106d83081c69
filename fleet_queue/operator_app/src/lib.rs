//! `operator_app`: the operator's phone page (issue 14).
//!
//! This library is the I/O-free half of the node: it opens no socket and knows nothing of DDS,
//! so every rule that keeps the robot safe is unit-tested here.
//!
//! - [`protocol`]: the messages between the page and the node (JSON over the `/ws` WebSocket).
//! - [`mapping`]: pad / tilt / key input → a twist, with speed limits and the fine scale.
//! - [`clock`]: the page's clock offset (min-RTT of ping/pong) and the input-age filter.
//! - [`limits`]: the rate limiter of input messages and of bad tokens.
//! - [`lock`]: one controlling page at a time, with an explicit take-over.
//! - [`control`]: the deadman / grant state machine (re-press after a grant change, watchdog,
//!   one zero twist on stop, close, grant change and shutdown).
//! - [`session`]: one page connection: size limit, parsing, offset, age and rate filters.
//! - [`auth`]: constant-time token comparison, cookie and Origin checks, base64 for the CSP.
//!
//! The node (`src/bin/operator_app`, feature `node`) wires these to axum, rustls and DDS.

pub mod auth;
pub mod clock;
pub mod control;
pub mod limits;
pub mod lock;
pub mod mapping;
pub mod protocol;
pub mod session;
