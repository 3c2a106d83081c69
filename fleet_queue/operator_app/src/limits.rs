//! Rate limits: a token bucket for input messages, and a per-address counter of bad tokens.

use std::collections::HashMap;
use std::hash::Hash;

/// A token bucket: at most `rate_hz` on average, bursts of `burst`.
#[derive(Debug, Clone)]
pub struct RateLimiter {
    rate_hz: f64,
    burst: f64,
    tokens: f64,
    last_s: Option<f64>,
}

impl RateLimiter {
    /// A limiter of `rate_hz` with bursts of up to `burst` messages.
    pub fn new(rate_hz: f64, burst: u32) -> Self {
        let burst = f64::from(burst.max(1));
        Self {
            rate_hz: rate_hz.max(0.0),
            burst,
            tokens: burst,
            last_s: None,
        }
    }

    /// Whether a message at `now_s` is within the rate (and takes its token if so).
    pub fn allow(&mut self, now_s: f64) -> bool {
        if let Some(last) = self.last_s {
            let dt = (now_s - last).max(0.0);
            self.tokens = (self.tokens + dt * self.rate_hz).min(self.burst);
        }
        self.last_s = Some(now_s);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// Counts failed logins per client address in a sliding window; past `max_failures` the
/// address is refused (HTTP 429) until the window has passed.
#[derive(Debug, Clone)]
pub struct FailureLimiter<K> {
    max_failures: usize,
    window_s: f64,
    failures: HashMap<K, Vec<f64>>,
}

impl<K: Eq + Hash + Clone> FailureLimiter<K> {
    /// At most `max_failures` per `window_s` seconds.
    pub fn new(max_failures: usize, window_s: f64) -> Self {
        Self {
            max_failures,
            window_s,
            failures: HashMap::new(),
        }
    }

    fn prune(&mut self, now_s: f64) {
        let w = self.window_s;
        self.failures.retain(|_, v| {
            v.retain(|t| now_s - t < w);
            !v.is_empty()
        });
    }

    /// Whether `key` is blocked at `now_s`.
    pub fn blocked(&mut self, key: &K, now_s: f64) -> bool {
        self.prune(now_s);
        self.failures
            .get(key)
            .is_some_and(|v| v.len() >= self.max_failures)
    }

    /// Records a failure of `key` at `now_s`.
    pub fn fail(&mut self, key: K, now_s: f64) {
        self.prune(now_s);
        self.failures.entry(key).or_default().push(now_s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bucket_passes_the_rate_and_drops_the_excess() {
        let mut r = RateLimiter::new(100.0, 5);
        // 50 Hz for 2 s: all pass.
        assert!((0..100).all(|i| r.allow(f64::from(i) * 0.02)));
        // 1000 Hz for 1 s: about 100 + burst pass.
        let mut r = RateLimiter::new(100.0, 5);
        let passed = (0..1000).filter(|i| r.allow(f64::from(*i) * 0.001)).count();
        assert!((100..=106).contains(&passed), "{passed}");
    }

    #[test]
    fn failures_block_then_expire() {
        let mut f = FailureLimiter::new(5, 60.0);
        for i in 0..5 {
            assert!(!f.blocked(&"a", f64::from(i)));
            f.fail("a", f64::from(i));
        }
        assert!(f.blocked(&"a", 10.0));
        assert!(!f.blocked(&"b", 10.0));
        assert!(!f.blocked(&"a", 64.5));
    }
}
