//! The deadman / grant state machine: what reaches `/operator/*`.
//!
//! Rules (issue 14, "Safety on a real network"):
//! - only the controlling page's input counts, and only while a robot is granted;
//! - a twist is published only for a press of the deadman that is still on: every `move`
//!   carries its press number; a `stop` ends that press, and **a change of the granted robot
//!   ends the current press too**, so after a grant change nothing moves until the deadman is
//!   pressed again (the page forces it up as well);
//! - one zero twist, once, on: `stop`, the watchdog (no fresh twist for `watchdog_timeout_s`
//!   while moving), the controlling page's socket closing or being taken over, a grant change,
//!   and shutdown. "Moving" means a twist was published since the last zero;
//! - after a watchdog stop the link is suspect: twists are ignored until the page has answered a
//!   ping sent after the stop. A link that comes back delivers the input it queued in a burst,
//!   and the ping's answer queues behind it, so the whole burst is dropped, even its last
//!   100 ms that the age filter would pass; a healthy link resumes within one ping period
//!   (0.25 s), with no re-press.
//!
//! Input ages and rates are filtered before this, per connection ([`crate::session`]).

use crate::lock::SessionId;
use crate::mapping::Twist;

/// An input from a page, already parsed, mapped and filtered by its [`crate::session`].
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// A fresh twist for press `press`.
    Move {
        /// The page.
        session: SessionId,
        /// The deadman press it belongs to.
        press: u64,
        /// The mapped, limited twist.
        twist: Twist,
    },
    /// The deadman was released.
    Stop {
        /// The page.
        session: SessionId,
        /// The press that ended.
        press: u64,
    },
    /// A gripper level (+1 close, −1 open).
    Gripper {
        /// The page.
        session: SessionId,
        /// The level.
        v: f64,
    },
    /// "Done" (long press).
    Done {
        /// The page.
        session: SessionId,
    },
    /// The page's socket closed.
    Closed {
        /// The page.
        session: SessionId,
    },
    /// The page answered a ping that the node sent at `ping_sent_s` (node time).
    LinkOk {
        /// The page.
        session: SessionId,
        /// When the answered ping was sent.
        ping_sent_s: f64,
    },
}

/// What to publish.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    /// On `/operator/delta_twist_cmds`.
    Twist(Twist),
    /// On `/operator/gripper` (`[v]`, v = ±1).
    Gripper(f64),
    /// On `/operator/segment_done`.
    Done,
}

/// Why the last zero twist was sent (for logs and tests).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ZeroCause {
    /// The deadman was released.
    Stop,
    /// No fresh twist within the watchdog timeout.
    Watchdog,
    /// The controlling page closed or was replaced.
    Closed,
    /// The granted robot changed.
    GrantChange,
    /// The node is stopping.
    Shutdown,
}

/// The state machine.
#[derive(Debug, Clone)]
pub struct Control {
    watchdog_timeout_s: f64,
    min_done_interval_s: f64,
    controller: Option<SessionId>,
    grant: Option<String>,
    /// Presses up to this one are over (stopped, or cut by a grant change).
    floor: u64,
    /// The newest press seen from the controller.
    last_press: u64,
    moving: bool,
    last_move_s: f64,
    last_done_s: f64,
    last_zero: Option<ZeroCause>,
    /// Since when the link is suspect (a watchdog stop), until a later ping is answered.
    suspect_since_s: Option<f64>,
}

impl Control {
    /// A state machine with the given watchdog timeout (s).
    pub fn new(watchdog_timeout_s: f64) -> Self {
        Self {
            watchdog_timeout_s,
            min_done_interval_s: 0.5,
            controller: None,
            grant: None,
            floor: 0,
            last_press: 0,
            moving: false,
            last_move_s: f64::NEG_INFINITY,
            last_done_s: f64::NEG_INFINITY,
            last_zero: None,
            suspect_since_s: None,
        }
    }

    /// Whether twists wait for a ping answer after a watchdog stop.
    pub fn link_suspect(&self) -> bool {
        self.suspect_since_s.is_some()
    }

    /// The controlling page.
    pub fn controller(&self) -> Option<SessionId> {
        self.controller
    }

    /// The granted robot.
    pub fn grant(&self) -> Option<&str> {
        self.grant.as_deref()
    }

    /// Whether a twist was published since the last zero.
    pub fn moving(&self) -> bool {
        self.moving
    }

    /// Why the last zero twist was sent.
    pub fn last_zero(&self) -> Option<ZeroCause> {
        self.last_zero
    }

    fn zero(&mut self, cause: ZeroCause) -> Option<Output> {
        if !self.moving {
            return None;
        }
        self.moving = false;
        self.last_zero = Some(cause);
        Some(Output::Twist(Twist::ZERO))
    }

    /// A new controlling page (after the lock changed hands); the old one's motion stops.
    pub fn set_controller(&mut self, id: Option<SessionId>) -> Option<Output> {
        if id == self.controller {
            return None;
        }
        self.controller = id;
        self.floor = 0;
        self.last_press = 0;
        self.suspect_since_s = None;
        self.zero(ZeroCause::Closed)
    }

    /// The granted robot from `/fleet/status` (`None`: nobody). A change ends the current press.
    pub fn set_grant(&mut self, robot: Option<&str>) -> Option<Output> {
        let robot = robot.filter(|r| !r.is_empty());
        if robot == self.grant.as_deref() {
            return None;
        }
        self.grant = robot.map(str::to_string);
        self.floor = self.floor.max(self.last_press);
        self.zero(ZeroCause::GrantChange)
    }

    fn is_controller(&self, session: SessionId) -> bool {
        self.controller == Some(session)
    }

    /// One input at node time `now_s`.
    pub fn input(&mut self, input: Input, now_s: f64) -> Option<Output> {
        match input {
            Input::Move {
                session,
                press,
                twist,
            } => {
                if !self.is_controller(session) {
                    return None;
                }
                self.last_press = self.last_press.max(press);
                if press <= self.floor || self.grant.is_none() || self.suspect_since_s.is_some() {
                    return None;
                }
                self.moving = true;
                self.last_move_s = now_s;
                Some(Output::Twist(twist))
            }
            Input::Stop { session, press } => {
                if !self.is_controller(session) {
                    return None;
                }
                self.last_press = self.last_press.max(press);
                self.floor = self.floor.max(press);
                self.zero(ZeroCause::Stop)
            }
            Input::Gripper { session, v } => {
                if !self.is_controller(session) || self.grant.is_none() || !v.is_finite() {
                    return None;
                }
                Some(Output::Gripper(if v > 0.0 { 1.0 } else { -1.0 }))
            }
            Input::Done { session } => {
                if !self.is_controller(session)
                    || self.grant.is_none()
                    || now_s - self.last_done_s < self.min_done_interval_s
                {
                    return None;
                }
                self.last_done_s = now_s;
                Some(Output::Done)
            }
            Input::Closed { session } => {
                if !self.is_controller(session) {
                    return None;
                }
                self.set_controller(None)
            }
            Input::LinkOk {
                session,
                ping_sent_s,
            } => {
                if self.is_controller(session)
                    && self.suspect_since_s.is_some_and(|t| ping_sent_s >= t)
                {
                    self.suspect_since_s = None;
                }
                None
            }
        }
    }

    /// The watchdog, called often (every few ms) with node time `now_s`.
    pub fn tick(&mut self, now_s: f64) -> Option<Output> {
        if self.moving && now_s - self.last_move_s > self.watchdog_timeout_s {
            self.suspect_since_s = Some(now_s);
            return self.zero(ZeroCause::Watchdog);
        }
        None
    }

    /// The node is stopping.
    pub fn shutdown(&mut self) -> Option<Output> {
        self.zero(ZeroCause::Shutdown)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const X: Twist = Twist {
        linear: [0.25, 0.0, 0.0],
        angular: [0.0; 3],
    };
    const ZERO: Option<Output> = Some(Output::Twist(Twist::ZERO));

    fn mv(session: SessionId, press: u64) -> Input {
        Input::Move {
            session,
            press,
            twist: X,
        }
    }

    fn granted() -> Control {
        let mut c = Control::new(0.1);
        assert_eq!(c.set_controller(Some(1)), None);
        assert_eq!(c.set_grant(Some("robot_0")), None);
        c
    }

    #[test]
    fn stop_gives_one_zero_then_silence() {
        let mut c = granted();
        assert_eq!(c.input(mv(1, 1), 0.0), Some(Output::Twist(X)));
        assert_eq!(c.input(mv(1, 1), 0.02), Some(Output::Twist(X)));
        assert_eq!(
            c.input(
                Input::Stop {
                    session: 1,
                    press: 1
                },
                0.03
            ),
            ZERO
        );
        assert_eq!(c.last_zero(), Some(ZeroCause::Stop));
        assert_eq!(
            c.input(
                Input::Stop {
                    session: 1,
                    press: 1
                },
                0.04
            ),
            None
        );
        // A late move of the ended press (reordered) does nothing.
        assert_eq!(c.input(mv(1, 1), 0.05), None);
        assert_eq!(c.tick(1.0), None);
        // The next press moves again.
        assert_eq!(c.input(mv(1, 2), 1.0), Some(Output::Twist(X)));
    }

    #[test]
    fn watchdog_zeroes_once_and_fresh_input_resumes() {
        let mut c = granted();
        c.input(mv(1, 1), 0.0);
        assert_eq!(c.tick(0.09), None);
        assert_eq!(c.tick(0.11), ZERO);
        assert_eq!(c.last_zero(), Some(ZeroCause::Watchdog));
        assert_eq!(c.tick(0.2), None);
        // The link is suspect: the burst that arrives when it returns is dropped...
        assert!(c.link_suspect());
        assert_eq!(c.input(mv(1, 1), 1.5), None);
        // ...until a ping sent after the stop is answered (an older one does not count).
        let ok = |t| Input::LinkOk {
            session: 1,
            ping_sent_s: t,
        };
        assert_eq!(c.input(ok(0.05), 1.5), None);
        assert_eq!(c.input(mv(1, 1), 1.5), None);
        assert_eq!(c.input(ok(0.3), 1.51), None);
        assert!(!c.link_suspect());
        assert_eq!(c.input(mv(1, 1), 1.52), Some(Output::Twist(X)));
    }

    #[test]
    fn grant_change_zeroes_and_needs_a_re_press() {
        let mut c = granted();
        c.input(mv(1, 3), 0.0);
        assert_eq!(c.set_grant(Some("robot_1")), ZERO);
        assert_eq!(c.last_zero(), Some(ZeroCause::GrantChange));
        assert_eq!(c.input(mv(1, 3), 0.02), None, "still the old press");
        assert_eq!(c.tick(1.0), None);
        assert_eq!(
            c.input(
                Input::Stop {
                    session: 1,
                    press: 3
                },
                1.0
            ),
            None
        );
        assert_eq!(c.input(mv(1, 4), 1.1), Some(Output::Twist(X)));
        // A grant while held with no robot before: the press that was on is over too.
        let mut c = Control::new(0.1);
        c.set_controller(Some(1));
        assert_eq!(c.input(mv(1, 1), 0.0), None, "nothing granted");
        c.set_grant(Some("robot_0"));
        assert_eq!(c.input(mv(1, 1), 0.02), None);
        assert_eq!(c.input(mv(1, 2), 0.04), Some(Output::Twist(X)));
        // Losing the grant stops.
        assert_eq!(c.set_grant(None), ZERO);
        assert_eq!(c.input(mv(1, 3), 0.06), None);
    }

    #[test]
    fn only_the_controller_counts_and_close_or_take_over_stops() {
        let mut c = granted();
        assert_eq!(c.input(mv(2, 1), 0.0), None);
        assert_eq!(c.input(Input::Gripper { session: 2, v: 1.0 }, 0.0), None);
        assert_eq!(c.input(Input::Done { session: 2 }, 0.0), None);
        c.input(mv(1, 1), 0.0);
        assert_eq!(c.input(Input::Closed { session: 2 }, 0.01), None);
        assert_eq!(c.input(Input::Closed { session: 1 }, 0.01), ZERO);
        assert_eq!(c.last_zero(), Some(ZeroCause::Closed));
        assert_eq!(c.controller(), None);
        // Take-over: the new page starts at press 1; the old page's motion stopped.
        c.set_controller(Some(1));
        c.input(mv(1, 5), 0.1);
        assert_eq!(c.set_controller(Some(2)), ZERO);
        assert_eq!(c.input(mv(1, 5), 0.11), None);
        assert_eq!(c.input(mv(2, 1), 0.12), Some(Output::Twist(X)));
        assert_eq!(c.shutdown(), ZERO);
        assert_eq!(c.last_zero(), Some(ZeroCause::Shutdown));
    }

    #[test]
    fn gripper_and_done() {
        let mut c = granted();
        assert_eq!(
            c.input(Input::Gripper { session: 1, v: 0.3 }, 0.0),
            Some(Output::Gripper(1.0))
        );
        assert_eq!(
            c.input(
                Input::Gripper {
                    session: 1,
                    v: -1.0
                },
                0.0
            ),
            Some(Output::Gripper(-1.0))
        );
        assert_eq!(
            c.input(
                Input::Gripper {
                    session: 1,
                    v: f64::NAN
                },
                0.0
            ),
            None
        );
        assert_eq!(c.input(Input::Done { session: 1 }, 1.0), Some(Output::Done));
        assert_eq!(c.input(Input::Done { session: 1 }, 1.2), None, "debounced");
        assert_eq!(c.input(Input::Done { session: 1 }, 1.6), Some(Output::Done));
        c.set_grant(None);
        assert_eq!(c.input(Input::Done { session: 1 }, 3.0), None);
    }
}
