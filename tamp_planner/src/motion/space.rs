//! The planning space: 7-DoF arm configurations, their joint bounds, configuration validity
//! (collision checks through `hitl_core`) and straight-line edge checks at a fixed resolution.

use hitl_core::collision::{CollisionScratch, CollisionWorld};
use hitl_core::KinematicChain;

/// Number of arm joints planned for (the Panda's 7; the fingers are held fixed).
pub const ARM_DOF: usize = 7;

/// An arm configuration, radians, in chain order (`panda_joint1` … `panda_joint7`).
pub type ArmConfig = [f64; ARM_DOF];

/// Euclidean distance between two configurations, radians.
#[inline]
pub fn distance(a: &ArmConfig, b: &ArmConfig) -> f64 {
    let mut s = 0.0;
    for i in 0..ARM_DOF {
        let d = b[i] - a[i];
        s += d * d;
    }
    s.sqrt()
}

/// `a + t (b − a)`.
#[inline]
pub fn interpolate(a: &ArmConfig, b: &ArmConfig, t: f64) -> ArmConfig {
    let mut q = [0.0; ARM_DOF];
    for i in 0..ARM_DOF {
        q[i] = a[i] + (b[i] - a[i]) * t;
    }
    q
}

/// Total length of a path (sum of Euclidean segment lengths), radians.
pub fn path_length(path: &[ArmConfig]) -> f64 {
    path.windows(2).map(|w| distance(&w[0], &w[1])).sum()
}

/// Why a configuration is not acceptable as a start or goal.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// A joint value is NaN or infinite.
    #[error("joint {joint} is not finite ({value})")]
    NonFinite {
        /// Joint index (0-based, chain order).
        joint: usize,
        /// The value.
        value: f64,
    },
    /// A joint value lies outside the planning bounds.
    #[error("joint {joint} = {value} rad is outside its bounds [{lower}, {upper}] rad")]
    OutOfBounds {
        /// Joint index (0-based, chain order).
        joint: usize,
        /// The value, radians.
        value: f64,
        /// Lower bound, radians.
        lower: f64,
        /// Upper bound, radians.
        upper: f64,
    },
    /// The configuration collides (with the environment or itself).
    #[error("the configuration is in collision")]
    InCollision,
}

/// Errors building bounds or a checker.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpaceError {
    /// A bound is not finite or `lower > upper`.
    #[error("joint {joint}: bounds [{lower}, {upper}] are not finite or not ordered")]
    BadBounds {
        /// Joint index.
        joint: usize,
        /// Lower bound.
        lower: f64,
        /// Upper bound.
        upper: f64,
    },
    /// The chain does not have [`ARM_DOF`] variables.
    #[error("the arm chain has {got} variables; the planner needs {ARM_DOF}")]
    ChainDof {
        /// Variables of the chain given.
        got: usize,
    },
    /// The fixed configuration of the other joints has the wrong length or is not finite.
    #[error("the base robot configuration is invalid: {0}")]
    BaseConfig(String),
}

/// Box bounds of the planning space, radians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointBounds {
    /// Lower bounds.
    pub lower: ArmConfig,
    /// Upper bounds.
    pub upper: ArmConfig,
}

impl JointBounds {
    /// Validated bounds.
    pub fn new(lower: ArmConfig, upper: ArmConfig) -> Result<Self, SpaceError> {
        for j in 0..ARM_DOF {
            if !(lower[j].is_finite() && upper[j].is_finite() && lower[j] <= upper[j]) {
                return Err(SpaceError::BadBounds {
                    joint: j,
                    lower: lower[j],
                    upper: upper[j],
                });
            }
        }
        Ok(Self { lower, upper })
    }

    /// The position limits of an arm chain (for the Panda: the datasheet limits of its URDF).
    pub fn from_chain(chain: &KinematicChain) -> Result<Self, SpaceError> {
        if chain.dof() != ARM_DOF {
            return Err(SpaceError::ChainDof { got: chain.dof() });
        }
        let mut lower = [0.0; ARM_DOF];
        let mut upper = [0.0; ARM_DOF];
        lower.copy_from_slice(chain.lower_limits());
        upper.copy_from_slice(chain.upper_limits());
        Self::new(lower, upper)
    }

    /// Checks finiteness and bounds (not collisions).
    pub fn check(&self, q: &ArmConfig) -> Result<(), ConfigError> {
        for (joint, &value) in q.iter().enumerate() {
            if !value.is_finite() {
                return Err(ConfigError::NonFinite { joint, value });
            }
            if value < self.lower[joint] || value > self.upper[joint] {
                return Err(ConfigError::OutOfBounds {
                    joint,
                    value,
                    lower: self.lower[joint],
                    upper: self.upper[joint],
                });
            }
        }
        Ok(())
    }
}

/// Decides whether a configuration is valid (collision-free). The planner calls it on
/// configurations inside the bounds only. Implementations count their calls.
pub trait ValidityChecker {
    /// Whether `q` is collision-free with at least `clearance_m` to spare: every checked pair
    /// is at least `clearance_m` farther apart than the checker's own collision margin.
    /// Checkers without a metric (tests in joint space) may ignore `clearance_m`.
    fn is_clear(&mut self, q: &ArmConfig, clearance_m: f64) -> bool;

    /// Whether `q` is collision-free.
    fn is_valid(&mut self, q: &ArmConfig) -> bool {
        self.is_clear(q, 0.0)
    }

    /// How many configurations have been checked since creation.
    fn checks(&self) -> u64;
}

/// Whether the straight segment `a → b` is valid at `resolution_rad`: the segment is split
/// into `n = ⌈|b − a| / resolution_rad⌉` equal steps (each at most `resolution_rad` long,
/// Euclidean in joint space) and the `n − 1` interior points are checked in bisection
/// (van der Corput) order, midpoint first, so that a colliding segment is usually rejected
/// after a few checks. `a` is assumed valid; `b` is checked first when `check_end` is set.
/// Allocates nothing. This is the plain check (no clearance), used to verify paths.
pub fn segment_valid<C: ValidityChecker + ?Sized>(
    checker: &mut C,
    a: &ArmConfig,
    b: &ArmConfig,
    resolution_rad: f64,
    check_end: bool,
) -> bool {
    segment_valid_with(a, b, resolution_rad, check_end, |q| checker.is_valid(q))
}

/// The discretisation and order of [`segment_valid`] with any per-configuration test.
#[inline]
fn segment_valid_with(
    a: &ArmConfig,
    b: &ArmConfig,
    resolution_rad: f64,
    check_end: bool,
    mut ok: impl FnMut(&ArmConfig) -> bool,
) -> bool {
    if check_end && !ok(b) {
        return false;
    }
    let n = (distance(a, b) / resolution_rad).ceil() as usize;
    if n < 2 {
        return true;
    }
    let inv_n = 1.0 / n as f64;
    // Level by level: the indices k < n whose lowest set bit is `step / 2`.
    let mut step = n.next_power_of_two();
    while step > 1 {
        let half = step / 2;
        let mut k = half;
        while k < n {
            if !ok(&interpolate(a, b, k as f64 * inv_n)) {
                return false;
            }
            k += step;
        }
        step = half;
    }
    true
}

/// Whether every segment of `path` is valid at `resolution_rad` (and every waypoint too),
/// with the plain check of [`segment_valid`].
pub fn path_valid<C: ValidityChecker + ?Sized>(
    checker: &mut C,
    path: &[ArmConfig],
    resolution_rad: f64,
) -> bool {
    match path.first() {
        None => true,
        Some(first) => {
            checker.is_valid(first)
                && path
                    .windows(2)
                    .all(|w| segment_valid(checker, &w[0], &w[1], resolution_rad, true))
        }
    }
}

/// How the planner and the shortcutter check configurations and edges: at `resolution_rad`
/// along edges, and with a safety clearance on every configuration they create.
///
/// A discretely checked edge can still graze an obstacle *between* its checked points; the
/// clearance makes that unlikely (a pair must lose `clearance_m` between two checks) without
/// changing what counts as a collision. Near the problem's own start and goals (its
/// *terminals*, which only need to be collision-free) the required clearance ramps up
/// linearly from 0 at the terminal to `clearance_m` at `taper_rad` away, so that a start or
/// goal in near-contact (a pre-grasp) can still be left and reached. Each check measures the
/// distance to every terminal, so its cost grows (slightly) with the number of goals.
#[derive(Debug, Clone, PartialEq)]
pub struct EdgeCheck {
    /// Spacing of checked configurations along an edge, radians.
    pub resolution_rad: f64,
    /// Clearance required of created configurations away from the terminals, metres.
    pub clearance_m: f64,
    /// Distance from a terminal over which the clearance ramps up, radians (> 0).
    pub taper_rad: f64,
    terminals: Vec<ArmConfig>,
}

impl EdgeCheck {
    /// An edge check with a clearance (no terminals yet).
    pub fn new(resolution_rad: f64, clearance_m: f64, taper_rad: f64) -> Self {
        Self {
            resolution_rad,
            clearance_m,
            taper_rad,
            terminals: Vec::new(),
        }
    }

    /// The plain check: no clearance.
    pub fn exact(resolution_rad: f64) -> Self {
        Self::new(resolution_rad, 0.0, 1.0)
    }

    /// Sets the configurations near which the clearance is relaxed.
    pub fn set_terminals<'a>(&mut self, terminals: impl IntoIterator<Item = &'a ArmConfig>) {
        self.terminals.clear();
        self.terminals.extend(terminals);
    }

    /// The terminals.
    pub fn terminals(&self) -> &[ArmConfig] {
        &self.terminals
    }

    /// The clearance required at `q`, metres.
    #[inline]
    pub fn required_clearance_m(&self, q: &ArmConfig) -> f64 {
        if self.clearance_m <= 0.0 {
            return 0.0;
        }
        let d = self
            .terminals
            .iter()
            .map(|t| distance(t, q))
            .fold(f64::INFINITY, f64::min);
        self.clearance_m * (d / self.taper_rad).min(1.0)
    }

    /// Whether `q` is valid with its required clearance.
    #[inline]
    pub fn config_valid<C: ValidityChecker + ?Sized>(
        &self,
        checker: &mut C,
        q: &ArmConfig,
    ) -> bool {
        checker.is_clear(q, self.required_clearance_m(q))
    }

    /// [`segment_valid`]'s discretisation and order, each point with its required clearance.
    pub fn segment_valid<C: ValidityChecker + ?Sized>(
        &self,
        checker: &mut C,
        a: &ArmConfig,
        b: &ArmConfig,
        check_end: bool,
    ) -> bool {
        segment_valid_with(a, b, self.resolution_rad, check_end, |q| {
            self.config_valid(checker, q)
        })
    }
}

/// Configuration validity for a 7-joint arm chain in a `hitl_core` [`CollisionWorld`]: the
/// arm's values are written into a full robot configuration whose other joints (e.g. the
/// fingers) stay at fixed values, then [`CollisionWorld::in_collision`] is asked with
/// `margin_m`. One checker per thread (it owns its [`CollisionScratch`]).
#[derive(Debug, Clone)]
pub struct ArmCollisionChecker<'w> {
    world: &'w CollisionWorld,
    scratch: CollisionScratch,
    full: Vec<f64>,
    arm_dofs: [usize; ARM_DOF],
    margin_m: f64,
    checks: u64,
}

impl<'w> ArmCollisionChecker<'w> {
    /// A checker for `arm` (whose variables are robot configuration entries of `world`'s
    /// robot) with the remaining joints fixed at `base_config` (a full robot configuration;
    /// its arm entries are overwritten on every check). Pairs closer than `margin_m` count as
    /// colliding (0: touching is free).
    pub fn new(
        world: &'w CollisionWorld,
        arm: &KinematicChain,
        base_config: Vec<f64>,
        margin_m: f64,
    ) -> Result<Self, SpaceError> {
        if arm.dof() != ARM_DOF {
            return Err(SpaceError::ChainDof { got: arm.dof() });
        }
        let model = world.robot().model();
        model
            .check_config(&base_config)
            .map_err(|e| SpaceError::BaseConfig(e.to_string()))?;
        if !margin_m.is_finite() {
            return Err(SpaceError::BaseConfig(format!(
                "margin {margin_m} m is not finite"
            )));
        }
        let mut arm_dofs = [0; ARM_DOF];
        arm_dofs.copy_from_slice(arm.robot_dofs());
        if let Some(&d) = arm_dofs.iter().find(|&&d| d >= base_config.len()) {
            return Err(SpaceError::BaseConfig(format!(
                "arm variable {d} is not in the robot configuration"
            )));
        }
        Ok(Self {
            world,
            scratch: world.scratch(),
            full: base_config,
            arm_dofs,
            margin_m,
            checks: 0,
        })
    }

    /// The world checked against.
    pub fn world(&self) -> &'w CollisionWorld {
        self.world
    }

    /// The full robot configuration for arm configuration `q` (other joints fixed).
    pub fn robot_config(&self, q: &ArmConfig) -> Vec<f64> {
        let mut full = self.full.clone();
        for (&d, &v) in self.arm_dofs.iter().zip(q) {
            full[d] = v;
        }
        full
    }
}

impl ValidityChecker for ArmCollisionChecker<'_> {
    #[inline]
    fn is_clear(&mut self, q: &ArmConfig, clearance_m: f64) -> bool {
        self.checks += 1;
        for (&d, &v) in self.arm_dofs.iter().zip(q) {
            self.full[d] = v;
        }
        // Errors are only possible for wrong lengths or non-finite values, which the
        // constructor and the planner's bounds checks exclude; treat them as invalid.
        !self
            .world
            .in_collision(&self.full, self.margin_m + clearance_m, &mut self.scratch)
            .unwrap_or(true)
    }

    fn checks(&self) -> u64 {
        self.checks
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Records every configuration it is asked about; valid unless joint 0 is in `bad`.
    struct Recorder {
        seen: Vec<ArmConfig>,
        bad: std::ops::Range<f64>,
    }

    impl ValidityChecker for Recorder {
        fn is_clear(&mut self, q: &ArmConfig, _clearance_m: f64) -> bool {
            self.seen.push(*q);
            !self.bad.contains(&q[0])
        }
        fn checks(&self) -> u64 {
            self.seen.len() as u64
        }
    }

    #[test]
    fn segment_checks_every_step_once_in_bisection_order() {
        for n in [1usize, 2, 3, 5, 8, 13, 32, 33, 100] {
            let a = [0.0; ARM_DOF];
            let mut b = [0.0; ARM_DOF];
            // Length n·res − a bit, so ⌈len / res⌉ = n.
            let res = 1.0 / 32.0;
            b[0] = n as f64 * res - 1e-9;
            let mut r = Recorder {
                seen: Vec::new(),
                bad: 10.0..11.0,
            };
            assert!(segment_valid(&mut r, &a, &b, res, true));
            // End first, then n − 1 interior points, each exactly once.
            assert_eq!(r.seen.len(), n, "n = {n}");
            assert_eq!(r.seen[0], b);
            let mut ks: Vec<usize> = r.seen[1..]
                .iter()
                .map(|q| (q[0] / b[0] * n as f64).round() as usize)
                .collect();
            if n >= 3 {
                // The first interior check is the one nearest the middle.
                assert_eq!(ks[0], n.next_power_of_two() / 2, "n = {n}");
            }
            ks.sort_unstable();
            assert_eq!(ks, (1..n).collect::<Vec<_>>(), "n = {n}");
            // Spacing of the checked points is at most the resolution.
            assert!(b[0] / n as f64 <= res);
        }
    }

    #[test]
    fn segment_rejects_a_collision_between_checks_only_at_fine_resolution() {
        let a = [0.0; ARM_DOF];
        let mut b = [0.0; ARM_DOF];
        b[0] = 1.0;
        let bad = 0.40..0.41;
        let mut r = Recorder {
            seen: Vec::new(),
            bad: bad.clone(),
        };
        assert!(!segment_valid(&mut r, &a, &b, 1.0 / 128.0, true));
        let mut r = Recorder {
            seen: Vec::new(),
            bad,
        };
        // At 1/4 rad the steps are 0.25 apart and miss the thin obstacle.
        assert!(segment_valid(&mut r, &a, &b, 0.25, true));
    }

    /// Reports the clearance it was asked for, as joint 0 of the configuration would see it.
    struct Clearance(Vec<f64>);
    impl ValidityChecker for Clearance {
        fn is_clear(&mut self, _q: &ArmConfig, clearance_m: f64) -> bool {
            self.0.push(clearance_m);
            true
        }
        fn checks(&self) -> u64 {
            self.0.len() as u64
        }
    }

    #[test]
    fn clearance_ramps_up_away_from_terminals() {
        let mut e = EdgeCheck::new(1.0 / 32.0, 0.002, 0.1);
        let start = [0.0; ARM_DOF];
        let mut goal = [0.0; ARM_DOF];
        goal[0] = 1.0;
        e.set_terminals([&start, &goal]);
        let at = |x: f64| {
            let mut q = [0.0; ARM_DOF];
            q[0] = x;
            q
        };
        assert_eq!(e.required_clearance_m(&start), 0.0);
        assert!((e.required_clearance_m(&at(0.05)) - 0.001).abs() < 1e-12);
        assert_eq!(e.required_clearance_m(&at(0.5)), 0.002);
        assert!((e.required_clearance_m(&at(0.975)) - 0.0005).abs() < 1e-12);
        let mut c = Clearance(Vec::new());
        assert!(e.segment_valid(&mut c, &start, &goal, true));
        assert_eq!(c.0.len(), 32);
        assert_eq!(c.0[0], 0.0); // the goal itself
        assert_eq!(c.0[1], 0.002); // the midpoint
        assert_eq!(EdgeCheck::exact(0.01).required_clearance_m(&at(0.5)), 0.0);
    }

    #[test]
    fn bounds_report_the_joint() {
        let b = JointBounds::new([-1.0; ARM_DOF], [1.0; ARM_DOF]).unwrap();
        let mut q = [0.0; ARM_DOF];
        q[3] = 1.5;
        assert!(matches!(
            b.check(&q),
            Err(ConfigError::OutOfBounds { joint: 3, .. })
        ));
        q[3] = f64::NAN;
        assert!(matches!(
            b.check(&q),
            Err(ConfigError::NonFinite { joint: 3, .. })
        ));
        assert!(JointBounds::new([1.0; ARM_DOF], [0.0; ARM_DOF]).is_err());
    }
}
