//! Our seeded random numbers (candle's CPU generator cannot be seeded): ChaCha8 streams derived
//! from the run's seed, with uniform, normal and permutation draws written out here so that
//! they do not depend on another crate's sampling algorithms.

use rand_chacha::ChaCha8Rng;
use rand_core::{RngCore, SeedableRng};

/// Stream of the weight initialisation.
pub const STREAM_INIT: u64 = 1;
/// Stream of a deployment's component and noise draws.
pub const STREAM_POLICY: u64 = 2;
/// First stream of the training batches: epoch `e` shuffles with stream `STREAM_EPOCH0 + e`.
pub const STREAM_EPOCH0: u64 = 1 << 32;

/// A seeded generator.
#[derive(Debug, Clone)]
pub struct Rng(ChaCha8Rng);

impl Rng {
    /// The generator of `stream` for `seed`.
    pub fn new(seed: u64, stream: u64) -> Rng {
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        r.set_stream(stream);
        Rng(r)
    }

    /// A uniform draw in [0, 1) with 24 random bits.
    pub fn uniform_f32(&mut self) -> f32 {
        (self.0.next_u32() >> 8) as f32 * (1.0 / 16_777_216.0)
    }

    /// A uniform draw in [0, 1) with 53 random bits.
    pub fn uniform_f64(&mut self) -> f64 {
        (self.0.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
    }

    /// A uniform integer in `0..n` (`n` > 0), without modulo bias.
    pub fn below(&mut self, n: u64) -> u64 {
        let zone = u64::MAX - (u64::MAX % n);
        loop {
            let v = self.0.next_u64();
            if v < zone {
                return v % n;
            }
        }
    }

    /// A standard normal draw (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform_f64(); // (0, 1]
        let u2 = self.uniform_f64();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// A uniformly random permutation of `0..n` (Fisher–Yates).
    pub fn permutation(&mut self, n: usize) -> Vec<u32> {
        let mut p: Vec<u32> = (0..n as u32).collect();
        for i in (1..n).rev() {
            let j = self.below(i as u64 + 1) as usize;
            p.swap(i, j);
        }
        p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<f32> = (0..4).map(|_| Rng::new(7, 1).uniform_f32()).collect();
        assert!(a.iter().all(|&x| x == a[0]));
        let mut r1 = Rng::new(7, 1);
        let mut r2 = Rng::new(7, 2);
        assert_ne!(r1.uniform_f64(), r2.uniform_f64());
        let mut p = Rng::new(3, 9).permutation(100);
        assert_eq!(p, Rng::new(3, 9).permutation(100));
        p.sort_unstable();
        assert_eq!(p, (0..100).collect::<Vec<u32>>());
        let mut r = Rng::new(1, 1);
        let m: f64 = (0..20_000).map(|_| r.normal()).sum::<f64>() / 20_000.0;
        assert!(m.abs() < 0.05);
    }
}
