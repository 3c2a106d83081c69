//! Nearest-neighbour search over a growing set of arm configurations, by brute force over a
//! structure-of-arrays layout that the compiler vectorises.
//!
//! Points are stored as `f32` in blocks of [`LANES`]: block `b` holds, for each joint `j`, the
//! values of points `8b … 8b + 7` contiguously, so one query computes eight squared distances
//! per block with lane-wise subtract/multiply/add and keeps a lane-wise running minimum (no
//! horizontal reduction until the end). Padding lanes of the last block hold a far-away value
//! and never win. RRT-Connect trees on manipulation problems stay in the tens to a few thousand
//! nodes, where this beats a k-d tree (`benches/nn_bench.rs` measures both; figures in the
//! crate README). `f32` only ranks candidates: the planner keeps the `f64` configurations and
//! recomputes the exact distance of the winner. Ties (and near-ties within `f32` rounding) go
//! to the lower index, so results are deterministic.

use super::space::{ArmConfig, ARM_DOF};

/// Points per block (one AVX register of `f32`, two SSE registers).
pub const LANES: usize = 8;

/// A padding coordinate: far from every joint value, finite so that differences stay finite.
const FAR: f32 = 1.0e15;

#[derive(Debug, Clone, Copy)]
#[repr(C, align(32))]
struct Block {
    c: [[f32; LANES]; ARM_DOF],
}

const EMPTY_BLOCK: Block = Block {
    c: [[FAR; LANES]; ARM_DOF],
};

/// Brute-force nearest-neighbour index of arm configurations (indices are insertion order).
#[derive(Debug, Clone, Default)]
pub struct NearestNeighbors {
    blocks: Vec<Block>,
    len: usize,
}

impl NearestNeighbors {
    /// An empty index with room for `capacity` points before it reallocates.
    pub fn with_capacity(capacity: usize) -> Self {
        Self {
            blocks: Vec::with_capacity(capacity.div_ceil(LANES)),
            len: 0,
        }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Removes every point, keeping the allocation.
    pub fn clear(&mut self) {
        self.blocks.clear();
        self.len = 0;
    }

    /// Adds a point; its index is the number of points before it.
    pub fn push(&mut self, q: &ArmConfig) {
        let lane = self.len % LANES;
        if lane == 0 {
            self.blocks.push(EMPTY_BLOCK);
        }
        let b = self.blocks.last_mut().expect("a block was just ensured");
        for (column, &v) in b.c.iter_mut().zip(q) {
            column[lane] = v as f32;
        }
        self.len += 1;
    }

    /// The index of the point nearest to `q` (Euclidean), or `None` when empty.
    pub fn nearest(&self, q: &ArmConfig) -> Option<usize> {
        if self.len == 0 {
            return None;
        }
        let qf = q.map(|v| v as f32);
        let mut best_d = [f32::INFINITY; LANES];
        let mut best_b = [0u32; LANES];
        for (bi, b) in self.blocks.iter().enumerate() {
            let mut d = [0.0f32; LANES];
            for (column, &qj) in b.c.iter().zip(&qf) {
                for (dl, &c) in d.iter_mut().zip(column) {
                    let x = c - qj;
                    *dl += x * x;
                }
            }
            for ((bd, bb), &dl) in best_d.iter_mut().zip(&mut best_b).zip(&d) {
                // Strict `<` keeps the earliest block per lane on ties.
                let better = dl < *bd;
                *bd = if better { dl } else { *bd };
                *bb = if better { bi as u32 } else { *bb };
            }
        }
        let mut best = usize::MAX;
        let mut bd = f32::INFINITY;
        for l in 0..LANES {
            let idx = best_b[l] as usize * LANES + l;
            if idx < self.len && (best_d[l] < bd || (best_d[l] == bd && idx < best)) {
                bd = best_d[l];
                best = idx;
            }
        }
        Some(best)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{rngs::ChaCha8Rng, RngExt, SeedableRng};

    fn random(rng: &mut ChaCha8Rng) -> ArmConfig {
        let mut q = [0.0; ARM_DOF];
        for v in &mut q {
            *v = rng.random_range(-3.0..3.0);
        }
        q
    }

    #[test]
    fn matches_exhaustive_search() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut nn = NearestNeighbors::with_capacity(4);
        let mut pts = Vec::new();
        assert_eq!(nn.nearest(&[0.0; ARM_DOF]), None);
        for n in 1..300 {
            let p = random(&mut rng);
            nn.push(&p);
            pts.push(p);
            assert_eq!(nn.len(), n);
            for _ in 0..5 {
                let q = random(&mut rng);
                let got = nn.nearest(&q).unwrap();
                let d = |p: &ArmConfig| super::super::space::distance(p, &q);
                let best = pts.iter().map(d).fold(f64::INFINITY, f64::min);
                // f32 ranking: the winner is within f32 rounding of the true nearest.
                assert!(d(&pts[got]) <= best + 1e-5, "n = {n}");
            }
        }
        // An exact hit on a stored point returns it.
        assert_eq!(nn.nearest(&pts[123]), Some(123));
        nn.clear();
        assert!(nn.is_empty());
        assert_eq!(nn.nearest(&pts[0]), None);
    }

    #[test]
    fn ties_go_to_the_lowest_index() {
        let mut nn = NearestNeighbors::default();
        for _ in 0..20 {
            nn.push(&[1.0; ARM_DOF]);
        }
        assert_eq!(nn.nearest(&[0.0; ARM_DOF]), Some(0));
    }
}
