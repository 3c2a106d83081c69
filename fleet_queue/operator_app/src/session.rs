//! One page connection on `/ws`: parsing, the clock offset, the age and rate filters, the
//! mapping to a twist. What passes becomes a [`control::Input`](crate::control::Input).

use std::collections::VecDeque;

use crate::clock::{check_age, OffsetEstimator, Stale};
use crate::control::Input;
use crate::limits::RateLimiter;
use crate::lock::SessionId;
use crate::mapping::MappingConfig;
use crate::protocol::{parse_page, PageMsg, ServerMsg};

/// The per-connection limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SessionConfig {
    /// Older `move`s are dropped (s, offset-corrected).
    pub max_input_age_s: f64,
    /// `move`s above this rate are dropped (Hz).
    pub max_input_rate_hz: f64,
    /// Other messages above this rate are dropped (Hz).
    pub max_other_rate_hz: f64,
    /// The input mapping.
    pub mapping: MappingConfig,
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self {
            max_input_age_s: 0.1,
            max_input_rate_hz: 100.0,
            max_other_rate_hz: 30.0,
            mapping: MappingConfig::default(),
        }
    }
}

/// What became of one message.
#[derive(Debug, Clone, PartialEq)]
pub enum Handled {
    /// An input for the state machine.
    Input(Input),
    /// A pong (the clock offset was updated); the state machine hears of it as
    /// [`Input::LinkOk`].
    Clock(Input),
    /// Dropped: not a page message, or too long.
    Malformed,
    /// Dropped: over the rate.
    RateLimited,
    /// Dropped: too old or of unknown age.
    Stale(Stale),
}

/// Counts of what a session dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Drops {
    /// Malformed or too long.
    pub malformed: u64,
    /// Over the rate.
    pub rate: u64,
    /// Too old.
    pub stale: u64,
    /// Before the first pong.
    pub no_offset: u64,
}

/// One page connection.
#[derive(Debug, Clone)]
pub struct PageSession {
    id: SessionId,
    config: SessionConfig,
    clock: OffsetEstimator,
    moves: RateLimiter,
    others: RateLimiter,
    pings: VecDeque<(u64, f64)>,
    next_ping: u64,
    drops: Drops,
}

impl PageSession {
    /// A session for page `id`.
    pub fn new(id: SessionId, config: SessionConfig) -> Self {
        Self {
            id,
            config,
            clock: OffsetEstimator::default(),
            moves: RateLimiter::new(config.max_input_rate_hz, 10),
            others: RateLimiter::new(config.max_other_rate_hz, 10),
            pings: VecDeque::new(),
            next_ping: 1,
            drops: Drops::default(),
        }
    }

    /// The page's id.
    pub fn id(&self) -> SessionId {
        self.id
    }

    /// What was dropped so far.
    pub fn drops(&self) -> Drops {
        self.drops
    }

    /// The clock estimator.
    pub fn clock(&self) -> &OffsetEstimator {
        &self.clock
    }

    /// A ping to send at `now_s` (remembered to match its pong; the last 16 are kept).
    pub fn ping(&mut self, now_s: f64) -> ServerMsg {
        let s = self.next_ping;
        self.next_ping += 1;
        self.pings.push_back((s, now_s));
        while self.pings.len() > 16 {
            self.pings.pop_front();
        }
        ServerMsg::Ping { s }
    }

    /// One text message received at `now_s`.
    pub fn handle(&mut self, now_s: f64, text: &str) -> Handled {
        let Some(msg) = parse_page(text) else {
            self.drops.malformed += 1;
            return Handled::Malformed;
        };
        // The age first: a burst of stale moves after a link drop must not use up the rate.
        if let PageMsg::Move(m) = &msg {
            if let Err(e) = check_age(&self.clock, now_s, m.ms, self.config.max_input_age_s) {
                match e {
                    Stale::NoOffset => self.drops.no_offset += 1,
                    Stale::TooOld(_) => self.drops.stale += 1,
                }
                return Handled::Stale(e);
            }
        }
        let limiter = if matches!(msg, PageMsg::Move(_)) {
            &mut self.moves
        } else {
            &mut self.others
        };
        if !limiter.allow(now_s) {
            self.drops.rate += 1;
            return Handled::RateLimited;
        }
        let session = self.id;
        match msg {
            PageMsg::Move(m) => Handled::Input(Input::Move {
                session,
                press: m.press,
                twist: self.config.mapping.twist(&m),
            }),
            PageMsg::Stop { press } => Handled::Input(Input::Stop { session, press }),
            PageMsg::Gripper { v } => Handled::Input(Input::Gripper { session, v }),
            PageMsg::Done => Handled::Input(Input::Done { session }),
            PageMsg::Pong { s, ms } => {
                let Some(pos) = self.pings.iter().position(|(seq, _)| *seq == s) else {
                    self.drops.malformed += 1;
                    return Handled::Malformed;
                };
                let (_, sent) = self.pings[pos];
                self.pings.drain(..=pos);
                self.clock.add(sent, now_s, ms);
                Handled::Clock(Input::LinkOk {
                    session,
                    ping_sent_s: sent,
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapping::Twist;

    fn move_text(seq: u64, page_ms: f64, press: u64) -> String {
        format!(r#"{{"t":"move","seq":{seq},"ms":{page_ms},"press":{press},"left":[0,1]}}"#)
    }

    /// Page clock: node seconds − 100, in ms.
    fn pms(node_s: f64) -> f64 {
        (node_s - 100.0) * 1000.0
    }

    fn synced() -> PageSession {
        let mut s = PageSession::new(7, SessionConfig::default());
        let ServerMsg::Ping { s: seq } = s.ping(1.0) else {
            panic!()
        };
        let pong = format!(r#"{{"t":"pong","s":{seq},"ms":{}}}"#, pms(1.001));
        assert_eq!(
            s.handle(1.002, &pong),
            Handled::Clock(Input::LinkOk {
                session: 7,
                ping_sent_s: 1.0
            })
        );
        s
    }

    #[test]
    fn moves_need_a_clock_then_pass_when_fresh() {
        let mut s = PageSession::new(7, SessionConfig::default());
        assert_eq!(
            s.handle(1.0, &move_text(1, pms(1.0), 1)),
            Handled::Stale(Stale::NoOffset)
        );
        let mut s = synced();
        let h = s.handle(2.0, &move_text(2, pms(1.98), 1));
        assert_eq!(
            h,
            Handled::Input(Input::Move {
                session: 7,
                press: 1,
                twist: Twist {
                    linear: [0.25, 0.0, 0.0],
                    angular: [0.0; 3]
                }
            })
        );
    }

    #[test]
    fn a_burst_after_a_link_drop_is_dropped() {
        let mut s = synced();
        // 1.5 s offline at 50 Hz: 75 moves arrive at once when the link returns at t = 4.5.
        let dropped = (0..75)
            .map(|i| s.handle(4.5, &move_text(i, pms(3.0 + f64::from(i as u32) * 0.02), 1)))
            .filter(|h| matches!(h, Handled::Stale(Stale::TooOld(_))))
            .count();
        // Only those sent within the last 100 ms pass (the last ~4); rate limit aside.
        assert!(dropped >= 70, "{dropped}");
        assert!(s.drops().stale >= 70);
    }

    #[test]
    fn rate_and_garbage() {
        let mut s = synced();
        let passed = (0..200)
            .filter(|i| {
                let t = 2.0 + f64::from(*i) * 0.001;
                matches!(
                    s.handle(t, &move_text(*i as u64, pms(t), 1)),
                    Handled::Input(_)
                )
            })
            .count();
        assert!(passed < 40, "200 moves in 0.2 s: {passed} passed");
        assert_eq!(s.handle(3.0, "not json"), Handled::Malformed);
        assert_eq!(s.drops().malformed, 1);
        // Pongs for unknown pings change nothing.
        let before = s.clock().offset();
        assert_eq!(
            s.handle(3.0, r#"{"t":"pong","s":999,"ms":0}"#),
            Handled::Malformed
        );
        assert_eq!(s.clock().offset(), before);
        assert_eq!(
            s.handle(3.0, r#"{"t":"stop","press":1}"#),
            Handled::Input(Input::Stop {
                session: 7,
                press: 1
            })
        );
    }
}
