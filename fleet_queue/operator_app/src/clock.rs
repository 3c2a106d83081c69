//! The page's clock offset and the input-age filter.
//!
//! The node pings the page (4 Hz); the page answers with its own clock. With the node's send
//! time `t0`, receive time `t1` (both node-monotonic seconds) and the page's clock `p` (ms),
//! one sample says `node ≈ page + offset` with `offset = (t0 + t1) / 2 − p / 1000`, wrong by at
//! most half the round trip. The estimate is the sample of least round-trip time among those of
//! the last [`OffsetEstimator::window_s`] (NTP's rule: the fastest exchange is the least
//! asymmetric one). An input's age is then `now − (ms / 1000 + offset)`.

use std::collections::VecDeque;

/// One ping/pong exchange.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Sample {
    at_s: f64,
    rtt_s: f64,
    offset_s: f64,
}

/// Min-RTT estimator of the page's clock offset.
#[derive(Debug, Clone)]
pub struct OffsetEstimator {
    /// How long a sample counts (s).
    pub window_s: f64,
    samples: VecDeque<Sample>,
    last_rtt_s: Option<f64>,
}

impl Default for OffsetEstimator {
    fn default() -> Self {
        Self::new(10.0)
    }
}

impl OffsetEstimator {
    /// An estimator keeping samples for `window_s` seconds.
    pub fn new(window_s: f64) -> Self {
        Self {
            window_s,
            samples: VecDeque::new(),
            last_rtt_s: None,
        }
    }

    /// Adds one exchange: ping sent at `sent_s`, pong received at `recv_s` (node seconds),
    /// the page's clock `page_ms` in the pong. Exchanges that go back in time are ignored.
    pub fn add(&mut self, sent_s: f64, recv_s: f64, page_ms: f64) {
        let rtt_s = recv_s - sent_s;
        if !(rtt_s >= 0.0 && page_ms.is_finite() && sent_s.is_finite()) {
            return;
        }
        self.last_rtt_s = Some(rtt_s);
        self.samples.push_back(Sample {
            at_s: recv_s,
            rtt_s,
            offset_s: (sent_s + recv_s) / 2.0 - page_ms / 1000.0,
        });
        self.expire(recv_s);
    }

    fn expire(&mut self, now_s: f64) {
        while self.samples.len() > 1
            && self
                .samples
                .front()
                .is_some_and(|s| now_s - s.at_s > self.window_s)
        {
            self.samples.pop_front();
        }
    }

    /// The best sample's offset (`node_s ≈ page_ms / 1000 + offset`) and its round trip, or
    /// `None` before the first pong. The newest sample stays even when older than the window.
    pub fn offset(&self) -> Option<(f64, f64)> {
        self.samples
            .iter()
            .min_by(|a, b| a.rtt_s.total_cmp(&b.rtt_s))
            .map(|s| (s.offset_s, s.rtt_s))
    }

    /// The round trip of the latest exchange (s).
    pub fn last_rtt_s(&self) -> Option<f64> {
        self.last_rtt_s
    }
}

/// Why an input was not used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Stale {
    /// No clock offset yet (no pong received): the age is unknown.
    NoOffset,
    /// Older than the limit (its age in seconds).
    TooOld(f64),
}

/// The input-age filter: `Ok(age_s)` if an input sent at `page_ms` is at most `max_age_s` old at
/// node time `now_s`. A negative age (the estimate is off by less than half a round trip) counts
/// as fresh.
pub fn check_age(
    estimator: &OffsetEstimator,
    now_s: f64,
    page_ms: f64,
    max_age_s: f64,
) -> Result<f64, Stale> {
    let (offset, _) = estimator.offset().ok_or(Stale::NoOffset)?;
    let age_s = now_s - (page_ms / 1000.0 + offset);
    if age_s <= max_age_s {
        Ok(age_s)
    } else {
        Err(Stale::TooOld(age_s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Page clock = node clock − 500 s, in ms.
    fn page_ms(node_s: f64) -> f64 {
        (node_s - 500.0) * 1000.0
    }

    #[test]
    fn min_rtt_sample_wins() {
        let mut e = OffsetEstimator::default();
        assert!(e.offset().is_none());
        // Asymmetric slow exchange: the pong was answered 5 ms after the ping left, RTT 40 ms.
        e.add(1000.0, 1000.040, page_ms(1000.005));
        // Symmetric fast exchange: RTT 2 ms, answered in the middle.
        e.add(1001.0, 1001.002, page_ms(1001.001));
        let (off, rtt) = e.offset().unwrap();
        assert!((off - 500.0).abs() < 1e-6, "{off}");
        assert!((rtt - 0.002).abs() < 1e-9);
        assert!((e.last_rtt_s().unwrap() - 0.002).abs() < 1e-9);
    }

    #[test]
    fn old_samples_expire_but_the_newest_stays() {
        let mut e = OffsetEstimator::new(10.0);
        e.add(0.0, 0.001, page_ms(0.0005)); // best, but will expire
        e.add(5.0, 5.050, page_ms(5.010));
        e.add(20.0, 20.030, page_ms(20.015));
        let (off, rtt) = e.offset().unwrap();
        assert!((rtt - 0.030).abs() < 1e-9, "the 0 s sample expired");
        assert!((off - 500.0).abs() < 1e-6);
        let mut e = OffsetEstimator::new(10.0);
        e.add(0.0, 0.001, page_ms(0.0005));
        assert!(e.offset().is_some());
        e.add(0.0, -1.0, 0.0); // negative RTT: ignored
        assert_eq!(e.offset().unwrap().1, 0.001);
    }

    #[test]
    fn age_filter_uses_the_offset() {
        let mut e = OffsetEstimator::default();
        assert_eq!(check_age(&e, 10.0, 0.0, 0.1), Err(Stale::NoOffset));
        e.add(10.0, 10.002, page_ms(10.001));
        // Sent 30 ms ago: fresh.
        let age = check_age(&e, 11.0, page_ms(10.970), 0.1).unwrap();
        assert!((age - 0.030).abs() < 1e-6);
        // Sent 1.2 s ago (a burst after a Wi-Fi drop): dropped.
        match check_age(&e, 11.0, page_ms(9.8), 0.1) {
            Err(Stale::TooOld(a)) => assert!((a - 1.2).abs() < 1e-6),
            other => panic!("{other:?}"),
        }
        // From the future by less than the estimate's error: fresh.
        assert!(check_age(&e, 11.0, page_ms(11.0005), 0.1).is_ok());
    }
}
