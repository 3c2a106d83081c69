//! The gate's safety filter for streamed end-effector commands: finite values, speed limits,
//! workspace box, and staleness of the input stream.

use crate::types::Twist;
use thiserror::Error;

/// An axis-aligned box the end effector must stay in, base frame, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorkspaceBox {
    /// Lower corner (x, y, z) in metres.
    pub min_m: [f64; 3],
    /// Upper corner (x, y, z) in metres.
    pub max_m: [f64; 3],
}

/// Parameters of the safety filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyConfig {
    /// Largest linear speed forwarded, m/s; faster twists are scaled down (direction kept).
    pub max_linear_speed_m_per_s: f64,
    /// Largest angular speed forwarded, rad/s; faster twists are scaled down.
    pub max_angular_speed_rad_per_s: f64,
    /// Workspace box for the end effector.
    pub workspace: WorkspaceBox,
    /// Look-ahead for the workspace check, s: a component is limited so that moving for this long
    /// does not leave the box, and zeroed at or beyond the boundary when it points outward.
    pub workspace_lookahead_s: f64,
    /// Input older than this (by event time) is stale: forwarding stops and the arm is halted, s.
    pub stale_after_s: f64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            max_linear_speed_m_per_s: 0.25,
            max_angular_speed_rad_per_s: 1.0,
            workspace: WorkspaceBox {
                min_m: [-0.2, -0.5, 0.75],
                max_m: [0.5, 0.5, 1.4],
            },
            workspace_lookahead_s: 0.05,
            stale_after_s: 0.1,
        }
    }
}

/// Errors in a [`SafetyConfig`].
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SafetyConfigError {
    /// A limit is not a finite positive number.
    #[error("safety parameter {name} must be finite and > 0, got {value}")]
    NotPositive {
        /// Parameter name.
        name: &'static str,
        /// The value given.
        value: f64,
    },
    /// The workspace box is empty or not finite on an axis.
    #[error("workspace box axis {axis}: min {min_m} m must be finite and below max {max_m} m")]
    EmptyWorkspace {
        /// Axis index (0 = x, 1 = y, 2 = z).
        axis: usize,
        /// Lower bound, m.
        min_m: f64,
        /// Upper bound, m.
        max_m: f64,
    },
}

impl SafetyConfig {
    /// Checks that every limit is usable.
    pub fn validate(&self) -> Result<(), SafetyConfigError> {
        for (name, value) in [
            ("max_linear_speed_m_per_s", self.max_linear_speed_m_per_s),
            (
                "max_angular_speed_rad_per_s",
                self.max_angular_speed_rad_per_s,
            ),
            ("workspace_lookahead_s", self.workspace_lookahead_s),
            ("stale_after_s", self.stale_after_s),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(SafetyConfigError::NotPositive { name, value });
            }
        }
        for axis in 0..3 {
            let (min_m, max_m) = (self.workspace.min_m[axis], self.workspace.max_m[axis]);
            if !(min_m.is_finite() && max_m.is_finite() && min_m < max_m) {
                return Err(SafetyConfigError::EmptyWorkspace { axis, min_m, max_m });
            }
        }
        Ok(())
    }
}

/// Why a streamed command was not forwarded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum Rejection {
    /// A component was NaN or infinite.
    #[error("command has a non-finite value")]
    NonFinite,
    /// The command came from a source that does not control the robot now.
    #[error("command source does not control the robot in this mode and phase")]
    WrongSource,
}

/// Stateless-per-command checks plus the staleness clock of one input stream.
#[derive(Debug, Clone)]
pub struct SafetyFilter {
    config: SafetyConfig,
    last_input_s: Option<f64>,
    halted: bool,
}

impl SafetyFilter {
    /// A filter with a validated configuration.
    pub fn new(config: SafetyConfig) -> Result<Self, SafetyConfigError> {
        config.validate()?;
        Ok(Self {
            config,
            last_input_s: None,
            halted: true,
        })
    }

    /// The configuration in use.
    pub fn config(&self) -> &SafetyConfig {
        &self.config
    }

    /// Forgets the input stream (at the start of a segment): nothing is fresh until input comes.
    pub fn reset(&mut self) {
        self.last_input_s = None;
        self.halted = true;
    }

    /// Filters one twist received at `time_s` with the end effector at `ee_position_m`.
    /// Returns the twist to forward, or why it must be dropped. A finite twist refreshes the
    /// staleness clock.
    pub fn filter_twist(
        &mut self,
        twist: &Twist,
        time_s: f64,
        ee_position_m: [f64; 3],
    ) -> Result<Twist, Rejection> {
        if !twist.is_finite() || !time_s.is_finite() {
            return Err(Rejection::NonFinite);
        }
        self.last_input_s = Some(time_s);
        self.halted = false;
        Ok(self.limit(twist, ee_position_m))
    }

    /// Filters a gripper command (−1 open … +1 closed): finite, clamped to [−1, 1].
    pub fn filter_gripper(&self, value: f64) -> Result<f64, Rejection> {
        if value.is_finite() {
            Ok(value.clamp(-1.0, 1.0))
        } else {
            Err(Rejection::NonFinite)
        }
    }

    /// Speed and workspace limits of a finite twist.
    pub fn limit(&self, twist: &Twist, ee_position_m: [f64; 3]) -> Twist {
        let mut out = *twist;
        scale_to_norm(
            &mut out.linear_m_per_s,
            self.config.max_linear_speed_m_per_s,
        );
        scale_to_norm(
            &mut out.angular_rad_per_s,
            self.config.max_angular_speed_rad_per_s,
        );
        let ws = &self.config.workspace;
        let dt = self.config.workspace_lookahead_s;
        for (axis, &p) in ee_position_m.iter().enumerate() {
            let v = &mut out.linear_m_per_s[axis];
            if !p.is_finite() {
                *v = 0.0;
                continue;
            }
            if *v > 0.0 {
                let room = ws.max_m[axis] - p;
                *v = if room <= 0.0 { 0.0 } else { v.min(room / dt) };
            } else if *v < 0.0 {
                let room = p - ws.min_m[axis];
                *v = if room <= 0.0 { 0.0 } else { v.max(-room / dt) };
            }
        }
        out
    }

    /// Checks the input stream at `time_s`. Returns `true` exactly once when it has just gone
    /// stale (no input for more than `stale_after_s`, or never any): the caller then commands a
    /// zero twist so the arm halts, and forwards nothing until input resumes.
    pub fn check_stale(&mut self, time_s: f64) -> bool {
        if self.halted {
            return false;
        }
        let fresh = self
            .last_input_s
            .is_some_and(|t| time_s - t <= self.config.stale_after_s);
        if fresh {
            false
        } else {
            self.halted = true;
            true
        }
    }

    /// True while forwarding is stopped (no fresh input).
    pub fn is_halted(&self) -> bool {
        self.halted
    }
}

/// Scales `v` to at most `max_norm`, keeping its direction. The norm is computed on `v`
/// scaled by its largest component first, so 1e300 (whose square overflows) is limited like 1
/// and subnormals (whose squares underflow) are left as they are. Infinite components give
/// the direction of the infinities (`[inf, 5, 0]` → `[max, 0, 0]`); a NaN anywhere gives the
/// zero vector (no direction to keep).
fn scale_to_norm(v: &mut [f64; 3], max_norm: f64) {
    if v.iter().any(|c| c.is_nan()) {
        *v = [0.0; 3];
        return;
    }
    if v.iter().any(|c| c.is_infinite()) {
        for c in v.iter_mut() {
            *c = if c.is_infinite() { c.signum() } else { 0.0 };
        }
    }
    let largest = v.iter().fold(0.0f64, |m, c| m.max(c.abs()));
    if largest == 0.0 {
        return;
    }
    let unit: [f64; 3] = std::array::from_fn(|i| v[i] / largest);
    // 1 ≤ rel ≤ √3; the true norm is largest · rel, which may itself overflow: compare
    // without forming it.
    let rel = unit.iter().map(|c| c * c).sum::<f64>().sqrt();
    if largest > max_norm / rel {
        let k = max_norm / rel;
        for (c, u) in v.iter_mut().zip(unit) {
            *c = u * k;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn filter() -> SafetyFilter {
        SafetyFilter::new(SafetyConfig::default()).unwrap()
    }

    #[test]
    fn non_finite_twists_are_dropped_and_do_not_refresh() {
        let mut f = filter();
        let bad = Twist::new([f64::NAN, 0.0, 0.0], [0.0; 3]);
        assert_eq!(
            f.filter_twist(&bad, 0.0, [0.1, 0.0, 1.0]),
            Err(Rejection::NonFinite)
        );
        let inf = Twist::new([0.0; 3], [0.0, f64::INFINITY, 0.0]);
        assert_eq!(
            f.filter_twist(&inf, 0.0, [0.1, 0.0, 1.0]),
            Err(Rejection::NonFinite)
        );
        assert!(f.is_halted());
        assert_eq!(f.filter_gripper(f64::NAN), Err(Rejection::NonFinite));
        assert_eq!(f.filter_gripper(3.0), Ok(1.0));
    }

    #[test]
    fn speeds_are_clamped_keeping_direction() {
        let f = filter();
        let t = f.limit(
            &Twist::new([3.0, 4.0, 0.0], [0.0, 0.0, 5.0]),
            [0.1, 0.0, 1.0],
        );
        let n = (t.linear_m_per_s[0].powi(2) + t.linear_m_per_s[1].powi(2)).sqrt();
        assert!((n - 0.25).abs() < 1e-12);
        assert!((t.linear_m_per_s[0] / t.linear_m_per_s[1] - 0.75).abs() < 1e-12);
        assert!((t.angular_rad_per_s[2] - 1.0).abs() < 1e-12);
    }

    /// Issue 15: a 1e300 m/s twist made the norm infinite and forwarded 0 m/s. Every field at
    /// every extreme value: the speeds stay within the limits, at the limit with the direction
    /// kept for values above it, NaN gives zero, subnormals pass unchanged.
    #[test]
    fn extreme_values_of_every_field_keep_the_limit_and_the_direction() {
        let f = filter();
        let c = *f.config();
        let extremes = [
            1e300,
            -1e300,
            f64::MAX,
            f64::MIN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            f64::MIN_POSITIVE / 4.0,
            -5e-324,
        ];
        let norm = |v: &[f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        // The centre of the workspace box, so the box does not limit the linear part.
        let centre: [f64; 3] =
            std::array::from_fn(|i| 0.5 * (c.workspace.min_m[i] + c.workspace.max_m[i]));
        for field in 0..6 {
            for &x in &extremes {
                for other in [0.0, 0.1, -3.0] {
                    let mut parts = [other; 6];
                    parts[field] = x;
                    let tw = Twist::new(
                        [parts[0], parts[1], parts[2]],
                        [parts[3], parts[4], parts[5]],
                    );
                    let out = f.limit(&tw, centre);
                    let (inp, lim, max) = if field < 3 {
                        (
                            tw.linear_m_per_s,
                            out.linear_m_per_s,
                            c.max_linear_speed_m_per_s,
                        )
                    } else {
                        (
                            tw.angular_rad_per_s,
                            out.angular_rad_per_s,
                            c.max_angular_speed_rad_per_s,
                        )
                    };
                    let k = field % 3;
                    let what = format!("field {field} = {x:e}, others {other}: {lim:?}");
                    assert!(lim.iter().all(|v| v.is_finite()), "{what}");
                    assert!(norm(&lim) <= max * (1.0 + 1e-12), "{what}");
                    if x.is_nan() {
                        assert_eq!(lim, [0.0; 3], "{what}");
                    } else if x.abs() > 1.0 {
                        // Above the limit: at the limit, pointing (for the huge component)
                        // along it.
                        assert!((norm(&lim) - max).abs() <= 1e-12 * max, "{what}");
                        assert_eq!(lim[k].signum(), x.signum(), "{what}");
                        assert!(lim[k].abs() >= 0.99 * max, "{what}");
                    } else if other == 0.0 {
                        // Subnormal, nothing else: unchanged.
                        assert_eq!(lim, inp, "{what}");
                    }
                }
            }
        }
        // The direction of two huge components is kept exactly.
        let out = f.limit(&Twist::new([1e300, -1e300, 0.0], [0.0; 3]), centre);
        let m = c.max_linear_speed_m_per_s / 2f64.sqrt();
        assert!((out.linear_m_per_s[0] - m).abs() < 1e-15, "{out:?}");
        assert!((out.linear_m_per_s[1] + m).abs() < 1e-15, "{out:?}");
        // Through the filter (which drops non-finite input) 1e300 m/s is forwarded at the limit.
        let mut f = filter();
        let out = f
            .filter_twist(&Twist::new([1e300, 0.0, 0.0], [0.0; 3]), 0.0, centre)
            .unwrap();
        assert!((out.linear_m_per_s[0] - c.max_linear_speed_m_per_s).abs() < 1e-15);
    }

    #[test]
    fn outward_motion_at_the_boundary_is_zeroed_inward_kept() {
        let f = filter();
        // At the upper x face: +x zeroed, −x kept, y untouched.
        let t = f.limit(&Twist::new([0.1, 0.1, 0.0], [0.0; 3]), [0.5, 0.0, 1.0]);
        assert_eq!(t.linear_m_per_s[0], 0.0);
        assert!((t.linear_m_per_s[1] - 0.1).abs() < 1e-12);
        let t = f.limit(&Twist::new([-0.1, 0.0, 0.0], [0.0; 3]), [0.5, 0.0, 1.0]);
        assert!((t.linear_m_per_s[0] + 0.1).abs() < 1e-12);
        // Below the floor: −z zeroed.
        let t = f.limit(&Twist::new([0.0, 0.0, -0.2], [0.0; 3]), [0.0, 0.0, 0.7]);
        assert_eq!(t.linear_m_per_s[2], 0.0);
        // Near the face: limited so one look-ahead does not cross it.
        let t = f.limit(&Twist::new([0.2, 0.0, 0.0], [0.0; 3]), [0.495, 0.0, 1.0]);
        assert!(0.495 + t.linear_m_per_s[0] * 0.05 <= 0.5 + 1e-12);
        assert!(t.linear_m_per_s[0] > 0.0);
    }

    #[test]
    fn staleness_fires_once_after_the_timeout() {
        let mut f = filter();
        assert!(
            !f.check_stale(0.0),
            "never fed: already halted, nothing to stop"
        );
        f.filter_twist(&Twist::ZERO, 1.0, [0.1, 0.0, 1.0]).unwrap();
        assert!(!f.check_stale(1.09));
        assert!(f.check_stale(1.1001));
        assert!(!f.check_stale(1.2), "fires once");
        assert!(f.is_halted());
        f.filter_twist(&Twist::ZERO, 1.3, [0.1, 0.0, 1.0]).unwrap();
        assert!(!f.is_halted());
    }

    #[test]
    fn random_twists_never_leave_the_box_or_exceed_the_speed() {
        let f = filter();
        let c = *f.config();
        // Deterministic LCG: the same 10 000 cases every run.
        let mut seed: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut next = move || {
            seed = seed
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..10_000 {
            let p: [f64; 3] = std::array::from_fn(|i| {
                c.workspace.min_m[i] + next() * (c.workspace.max_m[i] - c.workspace.min_m[i])
            });
            let tw = Twist::new(
                std::array::from_fn(|_| (next() - 0.5) * 10.0),
                std::array::from_fn(|_| (next() - 0.5) * 10.0),
            );
            let out = f.limit(&tw, p);
            let lin = out.linear_m_per_s.iter().map(|v| v * v).sum::<f64>().sqrt();
            let ang = out
                .angular_rad_per_s
                .iter()
                .map(|v| v * v)
                .sum::<f64>()
                .sqrt();
            assert!(lin <= c.max_linear_speed_m_per_s + 1e-12);
            assert!(ang <= c.max_angular_speed_rad_per_s + 1e-12);
            for (i, &pi) in p.iter().enumerate() {
                let q = pi + out.linear_m_per_s[i] * c.workspace_lookahead_s;
                assert!(q >= c.workspace.min_m[i] - 1e-12 && q <= c.workspace.max_m[i] + 1e-12);
                // Never reverses a component, only shrinks it.
                assert!(out.linear_m_per_s[i] * tw.linear_m_per_s[i] >= 0.0);
            }
        }
    }

    #[test]
    fn bad_configs_are_rejected() {
        let mut c = SafetyConfig {
            max_linear_speed_m_per_s: -1.0,
            ..SafetyConfig::default()
        };
        assert!(matches!(
            c.validate(),
            Err(SafetyConfigError::NotPositive { .. })
        ));
        c.max_linear_speed_m_per_s = 1.0;
        c.workspace.min_m[1] = 1.0;
        assert!(matches!(
            c.validate(),
            Err(SafetyConfigError::EmptyWorkspace { axis: 1, .. })
        ));
    }
}
