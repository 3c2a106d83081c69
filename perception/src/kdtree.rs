//! A static 3-D k-d tree over `f32` points: nearest-neighbour and radius queries.
//!
//! Built once (O(n log n), median splits on the widest axis, leaf buckets), queried many times:
//! ICP builds one per object model at load time and one per cluster for coverage scoring.

const LEAF_SIZE: usize = 8;

#[derive(Debug, Clone, Copy)]
enum Node {
    /// Points `start..end` of the reordered array.
    Leaf { start: u32, end: u32 },
    /// Split on `dim` at `value`; children are the next node and `right`.
    Split { dim: u8, value: f32, right: u32 },
}

/// A k-d tree. Query results are indices into the slice the tree was built from.
#[derive(Debug, Clone)]
pub struct KdTree {
    points: Vec<[f32; 3]>,
    indices: Vec<u32>,
    nodes: Vec<Node>,
}

impl KdTree {
    /// Builds a tree over `points` (non-finite points are skipped).
    pub fn build(points: &[[f32; 3]]) -> Self {
        let mut items: Vec<(u32, [f32; 3])> = points
            .iter()
            .enumerate()
            .filter(|(_, p)| p.iter().all(|v| v.is_finite()))
            .map(|(i, p)| (i as u32, *p))
            .collect();
        let mut nodes = Vec::with_capacity(2 * items.len() / LEAF_SIZE + 1);
        if !items.is_empty() {
            let n = items.len();
            build_rec(&mut items, 0, n, &mut nodes);
        }
        Self {
            points: items.iter().map(|(_, p)| *p).collect(),
            indices: items.iter().map(|(i, _)| *i).collect(),
            nodes,
        }
    }

    /// Number of points in the tree.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the tree is empty.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The nearest point to `q` within `max_dist2` (squared distance, m²): `(index, dist²)`.
    ///
    /// A far child is visited only if the squared distance from `q` to its cell — summed over
    /// the three axes, each axis's offset the one of the last split on it (Arya and Mount's
    /// incremental distance) — is below the best so far: a tighter bound than the distance to
    /// the one splitting plane, which matters when `q` is far from the points (the coarse ICP's
    /// first iterations, 1–3 cm off a dense model).
    pub fn nearest_within(&self, q: [f32; 3], max_dist2: f32) -> Option<(usize, f32)> {
        self.nearest_within_where(q, max_dist2, |_| true)
    }

    /// [`nearest_within`](Self::nearest_within) among the points for which `accept` (given
    /// the index into the slice the tree was built from) is true: ICP's nearest model point
    /// that faces the camera, where the nearest of all may be the back face of a thin wall.
    pub fn nearest_within_where(
        &self,
        q: [f32; 3],
        max_dist2: f32,
        accept: impl Fn(usize) -> bool,
    ) -> Option<(usize, f32)> {
        if self.nodes.is_empty() {
            return None;
        }
        let (mut best_k, mut best_d) = (u32::MAX, max_dist2);
        // Far children still to visit: (node, squared distance to its cell, per-axis squared
        // offsets). The tree is balanced (median splits over at most 2³² points), so its depth
        // is below 33: the stack holds at most one entry per level and never overflows.
        let mut stack = [(0u32, 0f32, [0f32; 3]); 64];
        let mut sp = 0usize;
        let mut node = 0usize;
        let (mut cell_d, mut offsets) = (0f32, [0f32; 3]);
        loop {
            match self.nodes[node] {
                Node::Split { dim, value, right } => {
                    let d = dim as usize;
                    let diff = q[d] - value;
                    let (near, far) = if diff < 0.0 {
                        (node + 1, right)
                    } else {
                        (right as usize, node as u32 + 1)
                    };
                    let far_d = cell_d - offsets[d] + diff * diff;
                    if far_d < best_d && sp < stack.len() {
                        let mut far_offsets = offsets;
                        far_offsets[d] = diff * diff;
                        stack[sp] = (far, far_d, far_offsets);
                        sp += 1;
                    }
                    node = near;
                    continue;
                }
                Node::Leaf { start, end } => {
                    for k in start..end {
                        let d = dist2(self.points[k as usize], q);
                        if d < best_d && accept(self.indices[k as usize] as usize) {
                            best_k = k;
                            best_d = d;
                        }
                    }
                }
            }
            // Pop the next far child that can still hold a closer point.
            loop {
                if sp == 0 {
                    return (best_k != u32::MAX)
                        .then(|| (self.indices[best_k as usize] as usize, best_d));
                }
                sp -= 1;
                let (n, bound, o) = stack[sp];
                if bound < best_d {
                    node = n as usize;
                    cell_d = bound;
                    offsets = o;
                    break;
                }
            }
        }
    }

    /// The nearest point to `q`: `(index, dist²)`; `None` for an empty tree.
    pub fn nearest(&self, q: [f32; 3]) -> Option<(usize, f32)> {
        self.nearest_within(q, f32::INFINITY)
    }

    /// Appends to `out` the indices of all points within `radius_m` of `q`.
    pub fn within_radius(&self, q: [f32; 3], radius_m: f32, out: &mut Vec<usize>) {
        if !self.nodes.is_empty() {
            self.radius_rec(0, q, radius_m * radius_m, out);
        }
    }

    fn radius_rec(&self, node: usize, q: [f32; 3], r2: f32, out: &mut Vec<usize>) {
        match self.nodes[node] {
            Node::Leaf { start, end } => {
                for k in start..end {
                    if dist2(self.points[k as usize], q) <= r2 {
                        out.push(self.indices[k as usize] as usize);
                    }
                }
            }
            Node::Split { dim, value, right } => {
                let diff = q[dim as usize] - value;
                if diff <= 0.0 || diff * diff <= r2 {
                    self.radius_rec(node + 1, q, r2, out);
                }
                if diff >= 0.0 || diff * diff <= r2 {
                    self.radius_rec(right as usize, q, r2, out);
                }
            }
        }
    }
}

#[inline]
fn dist2(a: [f32; 3], b: [f32; 3]) -> f32 {
    let (dx, dy, dz) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    dx * dx + dy * dy + dz * dz
}

fn build_rec(items: &mut [(u32, [f32; 3])], start: usize, end: usize, nodes: &mut Vec<Node>) {
    let slice = &mut items[start..end];
    if slice.len() <= LEAF_SIZE {
        nodes.push(Node::Leaf {
            start: start as u32,
            end: end as u32,
        });
        return;
    }
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for (_, p) in slice.iter() {
        for d in 0..3 {
            lo[d] = lo[d].min(p[d]);
            hi[d] = hi[d].max(p[d]);
        }
    }
    let dim = (0..3)
        .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])))
        .unwrap_or(0);
    let mid = slice.len() / 2;
    slice.select_nth_unstable_by(mid, |a, b| a.1[dim].total_cmp(&b.1[dim]));
    let value = slice[mid].1[dim];
    let me = nodes.len();
    nodes.push(Node::Split {
        dim: dim as u8,
        value,
        right: 0,
    });
    build_rec(items, start, start + mid, nodes);
    let right = nodes.len() as u32;
    if let Node::Split { right: r, .. } = &mut nodes[me] {
        *r = right;
    }
    build_rec(items, start + mid, end, nodes);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::Rng;

    fn random_points(n: usize, seed: u64) -> Vec<[f32; 3]> {
        let mut rng = Rng::new(seed);
        (0..n)
            .map(|_| {
                [
                    rng.uniform() as f32,
                    rng.uniform() as f32,
                    (0.1 * rng.uniform()) as f32,
                ]
            })
            .collect()
    }

    #[test]
    fn nearest_matches_brute_force() {
        let pts = random_points(2000, 1);
        let tree = KdTree::build(&pts);
        let queries = random_points(300, 2);
        for q in queries {
            let (i, d) = tree.nearest(q).unwrap();
            let (bi, bd) = pts
                .iter()
                .enumerate()
                .map(|(i, p)| (i, dist2(*p, q)))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            assert_eq!(d, bd);
            assert!(i == bi || dist2(pts[i], q) == bd);
        }
    }

    #[test]
    fn filtered_nearest_matches_brute_force_over_the_accepted_points() {
        let pts = random_points(2000, 5);
        let tree = KdTree::build(&pts);
        // Accept one point in three; a bound that some queries cannot meet.
        let accept = |i: usize| i.is_multiple_of(3);
        let (mut found, mut none) = (0, 0);
        for q in random_points(300, 6) {
            let want = pts
                .iter()
                .enumerate()
                .filter(|(i, p)| accept(*i) && dist2(**p, q) < 0.03 * 0.03)
                .map(|(i, p)| (i, dist2(*p, q)))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            let got = tree.nearest_within_where(q, 0.03 * 0.03, accept);
            assert_eq!(got.map(|g| g.1), want.map(|w| w.1));
            if let Some((i, _)) = got {
                assert!(accept(i));
                found += 1;
            } else {
                none += 1;
            }
        }
        assert!(found > 50 && none > 5, "{found} found, {none} none");
    }

    #[test]
    fn radius_matches_brute_force_and_bound_is_respected() {
        let pts = random_points(1500, 3);
        let tree = KdTree::build(&pts);
        for q in random_points(50, 4) {
            let mut got = Vec::new();
            tree.within_radius(q, 0.07, &mut got);
            got.sort_unstable();
            let want: Vec<usize> = (0..pts.len())
                .filter(|&i| dist2(pts[i], q) <= 0.07 * 0.07)
                .collect();
            assert_eq!(got, want);
            if let Some((_, d)) = tree.nearest_within(q, 1e-6) {
                assert!(d < 1e-6);
            }
        }
    }

    #[test]
    fn skips_non_finite_and_handles_empty() {
        let tree = KdTree::build(&[[f32::NAN, 0.0, 0.0], [1.0, 1.0, 1.0]]);
        assert_eq!(tree.len(), 1);
        assert_eq!(tree.nearest([0.0, 0.0, 0.0]).unwrap().0, 1);
        assert!(KdTree::build(&[]).nearest([0.0; 3]).is_none());
    }
}
