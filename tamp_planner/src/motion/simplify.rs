//! Path simplification by shortcutting, keeping every segment valid at the planner's
//! resolution.
//!
//! 1. **First pass** ([`FirstPass`], default greedy as in step 3; or *reduce*: one pass
//!    dropping each waypoint whose neighbours can be joined directly). Greedy is cheaper: a
//!    failed long segment is usually rejected after a few checks (bisection order), while
//!    reduce validates many medium segments in full.
//! 2. **Random shortcuts**: pick two points uniformly by arc length on different segments;
//!    if the straight line between them is valid, replace the stretch between them. Stops
//!    after `max_shortcut_attempts` attempts or `max_consecutive_failures` failures in a row.
//! 3. **Greedy**: from the start, jump to the farthest waypoint reachable by a valid straight
//!    line, repeatedly (skipped when the first pass was greedy and no shortcut was applied,
//!    since it would repeat the same checks on the same path).
//!
//! The start and the goal are never moved.
//!
//! **What stays true.** The planner's invariant is: every point of the path lies within
//! `resolution_rad / 2` of a configuration that was checked (with its required clearance),
//! because every segment was checked at points at most `resolution_rad` apart, ends included.
//! Each new segment here is checked the same way, and the two pieces of old segments that a
//! random shortcut keeps (from a waypoint to the shortcut's end on that segment) are parts of
//! checked segments, so they keep the invariant without being checked again. A dense re-check
//! at any resolution therefore only looks at configurations within `resolution_rad / 2` of a
//! checked one, which the clearance protects.

use rand::{rngs::ChaCha8Rng, RngExt, SeedableRng};

use super::space::{distance, interpolate, path_length, ArmConfig, EdgeCheck, ValidityChecker};

/// Shortcutting parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct SimplifyParams {
    /// Most random shortcut attempts.
    pub max_shortcut_attempts: usize,
    /// Stop the random phase after this many failed attempts in a row.
    pub max_consecutive_failures: usize,
    /// Shortcuts that would shorten the path by less than this are not attempted, radians.
    pub min_gain_rad: f64,
    /// RNG seed (re-seeded on every call).
    pub seed: u64,
    /// The pass before the random shortcuts.
    pub first_pass: FirstPass,
}

/// The deterministic pass before the random shortcuts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FirstPass {
    /// The farthest-reach greedy pass (the same as the final pass).
    Greedy,
    /// One pass dropping each waypoint whose neighbours connect.
    Reduce,
    /// None.
    None,
}

impl Default for SimplifyParams {
    fn default() -> Self {
        Self {
            max_shortcut_attempts: 8,
            max_consecutive_failures: 3,
            min_gain_rad: 1e-3,
            seed: 0,
            first_pass: FirstPass::Greedy,
        }
    }
}

/// What simplification did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SimplifyStats {
    /// Waypoints before and after.
    pub waypoints_before: usize,
    /// Waypoints after.
    pub waypoints_after: usize,
    /// Path length before, radians.
    pub length_before_rad: f64,
    /// Path length after, radians.
    pub length_after_rad: f64,
    /// Random shortcut attempts made.
    pub shortcut_attempts: usize,
    /// Random shortcuts applied.
    pub shortcuts_applied: usize,
    /// Configuration validity checks.
    pub collision_checks: u64,
}

/// Shortcuts `path` in place (see the module docs), checking every new configuration and
/// segment with `edge` (use the planner's, [`super::RrtConnect::edge_check`], so that the
/// result keeps the planner's resolution and clearance). The first and last waypoints stay.
pub fn simplify_path<C: ValidityChecker + ?Sized>(
    checker: &mut C,
    path: &mut Vec<ArmConfig>,
    edge: &EdgeCheck,
    params: &SimplifyParams,
) -> SimplifyStats {
    let checks0 = checker.checks();
    let mut stats = SimplifyStats {
        waypoints_before: path.len(),
        length_before_rad: path_length(path),
        ..Default::default()
    };
    match params.first_pass {
        FirstPass::Greedy => greedy(checker, path, edge),
        FirstPass::Reduce => reduce(checker, path, edge),
        FirstPass::None => {}
    }
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    let mut failures = 0;
    // Cumulative arc length at each waypoint (reused buffer).
    let mut cum: Vec<f64> = Vec::with_capacity(path.len() + 2);
    while stats.shortcut_attempts < params.max_shortcut_attempts
        && failures < params.max_consecutive_failures
        && path.len() >= 3
    {
        cum.clear();
        cum.push(0.0);
        for w in path.windows(2) {
            let last = *cum.last().expect("non-empty");
            cum.push(last + distance(&w[0], &w[1]));
        }
        let total = *cum.last().expect("non-empty");
        stats.shortcut_attempts += 1;
        let (mut s1, mut s2) = (rng.random::<f64>() * total, rng.random::<f64>() * total);
        if s1 > s2 {
            std::mem::swap(&mut s1, &mut s2);
        }
        let seg = |s: f64| {
            // Segment i spans cum[i] .. cum[i + 1].
            cum.partition_point(|&c| c <= s).clamp(1, path.len() - 1) - 1
        };
        let (i, j) = (seg(s1), seg(s2));
        if i == j {
            failures += 1;
            continue;
        }
        let point = |k: usize, s: f64| {
            let len = cum[k + 1] - cum[k];
            let t = if len > 0.0 { (s - cum[k]) / len } else { 0.0 };
            interpolate(&path[k], &path[k + 1], t.clamp(0.0, 1.0))
        };
        let p1 = point(i, s1);
        let p2 = point(j, s2);
        let gain = (s2 - s1) - distance(&p1, &p2);
        if gain < params.min_gain_rad {
            failures += 1;
            continue;
        }
        // p1 and p2 lie on checked segments; the pieces path[i]→p1 and p2→path[j+1] are
        // parts of them (see "What stays true").
        let ok = edge.config_valid(checker, &p1) && edge.segment_valid(checker, &p1, &p2, true);
        if !ok {
            failures += 1;
            continue;
        }
        failures = 0;
        stats.shortcuts_applied += 1;
        // Waypoints i+1 ..= j are replaced by p1, p2.
        path.splice(i + 1..=j, [p1, p2]);
    }
    // After a greedy first pass with no shortcut applied, the path is unchanged and a second
    // greedy pass would only repeat the same (failing) checks.
    if stats.shortcuts_applied > 0 || params.first_pass != FirstPass::Greedy {
        greedy(checker, path, edge);
    }
    stats.waypoints_after = path.len();
    stats.length_after_rad = path_length(path);
    stats.collision_checks = checker.checks() - checks0;
    stats
}

/// Drops each waypoint whose neighbours are directly connectable (one pass).
fn reduce<C: ValidityChecker + ?Sized>(
    checker: &mut C,
    path: &mut Vec<ArmConfig>,
    edge: &EdgeCheck,
) {
    if path.len() < 3 {
        return;
    }
    let mut out = 0; // path[..=out] is the kept prefix.
    for k in 1..path.len() - 1 {
        if !edge.segment_valid(checker, &path[out], &path[k + 1], false) {
            out += 1;
            path[out] = path[k];
        }
    }
    let last = path.len() - 1;
    out += 1;
    path[out] = path[last];
    path.truncate(out + 1);
}

/// From each kept waypoint, jumps to the farthest waypoint reachable by a valid line.
fn greedy<C: ValidityChecker + ?Sized>(
    checker: &mut C,
    path: &mut Vec<ArmConfig>,
    edge: &EdgeCheck,
) {
    if path.len() < 3 {
        return;
    }
    let mut out = 0;
    let mut i = 0;
    let last = path.len() - 1;
    while i < last {
        let mut j = last;
        while j > i + 1 && !edge.segment_valid(checker, &path[i], &path[j], false) {
            j -= 1;
        }
        out += 1;
        path[out] = path[j];
        i = j;
    }
    path.truncate(out + 1);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::space::{path_valid, ARM_DOF};

    /// Invalid inside the box |q0| < 0.5, |q1| < 0.5.
    struct Square(u64);
    impl ValidityChecker for Square {
        fn is_clear(&mut self, q: &ArmConfig, _clearance_m: f64) -> bool {
            self.0 += 1;
            !(q[0].abs() < 0.5 && q[1].abs() < 0.5)
        }
        fn checks(&self) -> u64 {
            self.0
        }
    }

    fn q(x: f64, y: f64) -> ArmConfig {
        let mut q = [0.0; ARM_DOF];
        q[0] = x;
        q[1] = y;
        q
    }

    #[test]
    fn a_zigzag_around_a_square_gets_shorter_and_stays_valid() {
        // A valid detour with many waypoints around the square.
        let mut path = vec![
            q(-1.0, 0.0),
            q(-1.0, 1.0),
            q(-0.8, 1.2),
            q(-0.2, 0.9),
            q(0.0, 1.5),
            q(0.3, 0.8),
            q(1.0, 1.0),
            q(1.0, 0.2),
            q(1.0, 0.0),
        ];
        let res = 1.0 / 32.0;
        assert!(path_valid(&mut Square(0), &path, res));
        let (start, goal) = (path[0], *path.last().unwrap());
        let stats = simplify_path(
            &mut Square(0),
            &mut path,
            &EdgeCheck::exact(res),
            &SimplifyParams::default(),
        );
        assert!(stats.length_after_rad < stats.length_before_rad);
        assert!(stats.length_after_rad < 3.5, "{stats:?}");
        assert_eq!(path[0], start);
        assert_eq!(*path.last().unwrap(), goal);
        assert!(path_valid(&mut Square(0), &path, 1.0 / 64.0));
    }

    #[test]
    fn a_free_path_collapses_to_one_segment() {
        let mut path = vec![q(1.0, 0.0), q(2.0, 1.0), q(3.0, 0.5), q(2.0, -1.0)];
        simplify_path(
            &mut Square(0),
            &mut path,
            &EdgeCheck::exact(1.0 / 32.0),
            &SimplifyParams::default(),
        );
        assert_eq!(path, vec![q(1.0, 0.0), q(2.0, -1.0)]);
    }
}
