//! The page ⇄ node protocol on `/ws`: JSON text messages, one object each, tagged by `t`.
//!
//! Page → node ([`PageMsg`]): `move` at `send_rate_hz` while the deadman is held (and at once on
//! a press), `stop` on release, `gripper` (a level, re-sent at 5 Hz), `done`, `pong`.
//! Node → page ([`ServerMsg`]): `hello` once, `status` at `status_rate_hz` and on every change,
//! `ping` at 4 Hz, `kicked` when another page took over.
//!
//! `/video` carries binary JPEG frames only, latest frame first, one in flight.

use serde::{Deserialize, Serialize};

/// The largest message the node accepts on `/ws` (bytes); a longer one closes the socket.
pub const MAX_MESSAGE_BYTES: usize = 4096;

/// A message from the page.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(tag = "t", rename_all = "snake_case", deny_unknown_fields)]
pub enum PageMsg {
    /// The operator's input while the deadman is held.
    Move(MoveInput),
    /// The deadman was released (press `press` is over).
    Stop {
        /// The press that ended.
        press: u64,
    },
    /// The gripper level: +1 close, −1 open.
    Gripper {
        /// The level (its sign counts).
        v: f64,
    },
    /// The operator says the current human step is done (long press).
    Done,
    /// The answer to a [`ServerMsg::Ping`].
    Pong {
        /// The ping's sequence number.
        s: u64,
        /// The page's clock when it answered (ms, `performance.timeOrigin + performance.now()`).
        ms: f64,
    },
}

/// What the page sends while the deadman is held: raw pad deflections and the tilt, mapped to
/// a twist by [`crate::mapping`].
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MoveInput {
    /// Per-page sequence number (increasing).
    pub seq: u64,
    /// The page's clock when it sent the message (ms).
    pub ms: f64,
    /// Which press of the deadman this belongs to (1, 2, …, per page).
    pub press: u64,
    /// Left pad (translation in the horizontal plane): `[right, up]`, each −1 … 1, screen up = +1.
    #[serde(default)]
    pub left: [f64; 2],
    /// Right pad (height and yaw): `[right, up]`, each −1 … 1.
    #[serde(default)]
    pub right: [f64; 2],
    /// Tilt relative to the pose at deadman-down, `[roll, pitch]` in degrees (tilt mode only).
    #[serde(default)]
    pub tilt: Option<[f64; 2]>,
    /// The fine-speed toggle (contact steps).
    #[serde(default)]
    pub fine: bool,
}

/// Whether this page holds the controls.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// This page's commands are published.
    Control,
    /// Another page controls; this one only watches.
    View,
}

/// A robot as the status bar shows it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct RobotView {
    /// The robot's name (`robot_0`).
    pub robot: String,
    /// Its gate's phase (as in `RobotStatus.phase`).
    pub phase: String,
    /// What the operator is needed for (`attach`, `full_teleop`, or empty).
    pub needed_action: String,
}

/// The fleet as the page shows it (from `/fleet/status`, plus the active robot's gripper).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct FleetView {
    /// Whether a `/fleet/status` has been heard at all.
    pub heard: bool,
    /// The granted robot, empty when none.
    pub active_robot: String,
    /// The robots waiting for the operator, in order.
    pub queue: Vec<String>,
    /// The active robot's needed action.
    pub needed_action: String,
    /// Every robot the queue knows.
    pub robots: Vec<RobotView>,
    /// The active robot's finger opening (m, sum of both fingers) from its `joint_states`.
    pub gripper_opening_m: Option<f64>,
}

/// A message from the node.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "t", rename_all = "snake_case")]
pub enum ServerMsg {
    /// Sent once at connection: the rates and limits the page should use.
    Hello {
        /// How often to send `move` while held (Hz).
        send_rate_hz: f64,
        /// Full deflection, linear (m/s).
        max_linear_speed_m_per_s: f64,
        /// Full deflection, angular (rad/s).
        max_angular_speed_rad_per_s: f64,
        /// The fine toggle's scale.
        precision_scale: f64,
        /// Full tilt deflection (degrees).
        tilt_full_deg: f64,
        /// Which camera is shown (`none`: no video socket).
        camera: String,
    },
    /// The fleet and this page's role.
    Status {
        /// The fleet.
        #[serde(flatten)]
        fleet: FleetView,
        /// This page's role.
        you: Role,
        /// Counts grant changes (a change forces the deadman up on the page).
        grant: u64,
        /// The last round-trip time of ping/pong (ms).
        rtt_ms: Option<f64>,
    },
    /// Clock probe: answer with `pong` at once.
    Ping {
        /// Sequence number to echo.
        s: u64,
    },
    /// Another page took over the controls; this socket closes.
    Kicked,
}

/// Parses one page message; `None` for anything malformed or too long.
pub fn parse_page(text: &str) -> Option<PageMsg> {
    if text.len() > MAX_MESSAGE_BYTES {
        return None;
    }
    serde_json::from_str(text).ok()
}

/// One server message as JSON text.
pub fn to_text(msg: &ServerMsg) -> String {
    serde_json::to_string(msg).expect("server messages always serialize")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn page_messages_parse() {
        let m = parse_page(
            r#"{"t":"move","seq":3,"ms":12.5,"press":1,"left":[0,1],"right":[0.5,0],"fine":true}"#,
        )
        .unwrap();
        let PageMsg::Move(m) = m else { panic!() };
        assert_eq!(m.left, [0.0, 1.0]);
        assert!(m.fine && m.tilt.is_none());
        assert_eq!(
            parse_page(r#"{"t":"stop","press":2}"#),
            Some(PageMsg::Stop { press: 2 })
        );
        assert_eq!(parse_page(r#"{"t":"done"}"#), Some(PageMsg::Done));
        assert_eq!(
            parse_page(r#"{"t":"gripper","v":-1}"#),
            Some(PageMsg::Gripper { v: -1.0 })
        );
        assert_eq!(
            parse_page(r#"{"t":"pong","s":4,"ms":1000.25}"#),
            Some(PageMsg::Pong { s: 4, ms: 1000.25 })
        );
    }

    #[test]
    fn malformed_unknown_and_long_messages_are_refused() {
        assert!(parse_page("{").is_none());
        assert!(parse_page(r#"{"t":"fly"}"#).is_none());
        assert!(parse_page(r#"{"t":"move","seq":1,"ms":1,"press":1,"left":[1]}"#).is_none());
        let long = format!(
            r#"{{"t":"move","seq":1,"ms":1,"press":1,"pad":"{}"}}"#,
            "x".repeat(MAX_MESSAGE_BYTES)
        );
        assert!(parse_page(&long).is_none());
    }

    #[test]
    fn status_is_flat_json() {
        let text = to_text(&ServerMsg::Status {
            fleet: FleetView {
                heard: true,
                active_robot: "robot_0".into(),
                queue: vec!["robot_1".into()],
                ..FleetView::default()
            },
            you: Role::Control,
            grant: 2,
            rtt_ms: Some(1.5),
        });
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["t"], "status");
        assert_eq!(v["active_robot"], "robot_0");
        assert_eq!(v["queue"][0], "robot_1");
        assert_eq!(v["you"], "control");
        assert_eq!(v["grant"], 2);
    }
}
