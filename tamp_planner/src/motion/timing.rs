//! Time parameterization of a piecewise-linear joint path within velocity and acceleration
//! limits, sampled at a control rate into a plain trajectory type (the node converts it to
//! `trajectory_msgs/JointTrajectory`).
//!
//! Each segment `q(s) = q_a + s (q_b − q_a)`, `s ∈ [0, 1]`, gets a trapezoidal (or, when it is
//! too short to reach cruise speed, triangular) profile in `s` that starts and ends at rest.
//! All joints move in sync on the straight line, so the trajectory follows the planned
//! (collision-checked) path exactly. With `Δ_i = |q_b,i − q_a,i|` the path-speed limits are
//! `ṡ_max = min_i v_i / Δ_i` and `s̈_max = min_i a_i / Δ_i`, so every joint stays within its own
//! limit `|q̇_i| = ṡ Δ_i ≤ v_i`, `|q̈_i| = |s̈| Δ_i ≤ a_i` at every instant, hence at every
//! sample. Stopping at each waypoint costs time compared with blending, but after
//! shortcutting paths have few waypoints.
//!
//! Samples are taken every `1 / control_rate_hz` seconds from 0, plus one at the exact end
//! time; the first and last samples are the path's first and last waypoints exactly, at rest.

/// Joint limits for time parameterization.
#[derive(Debug, Clone, PartialEq)]
pub struct TimingLimits {
    /// Velocity limits, rad/s (> 0).
    pub velocity_rad_per_s: Vec<f64>,
    /// Acceleration limits, rad/s² (> 0).
    pub acceleration_rad_per_s2: Vec<f64>,
}

impl TimingLimits {
    /// The Panda's published limits for the 7 arm joints (velocity from the URDF /
    /// datasheet, acceleration from libfranka; see `hitl_core::panda`), scaled by
    /// `velocity_scaling` and `acceleration_scaling` (each in (0, 1]).
    pub fn panda(
        arm: &hitl_core::KinematicChain,
        velocity_scaling: f64,
        acceleration_scaling: f64,
    ) -> Result<Self, TimingError> {
        for (name, v) in [
            ("velocity_scaling", velocity_scaling),
            ("acceleration_scaling", acceleration_scaling),
        ] {
            if !(v > 0.0 && v <= 1.0) {
                return Err(TimingError::BadScaling { name, value: v });
            }
        }
        Ok(Self {
            velocity_rad_per_s: arm
                .velocity_limits()
                .iter()
                .map(|v| v * velocity_scaling)
                .collect(),
            acceleration_rad_per_s2: hitl_core::panda::ACCELERATION_LIMITS_RAD_PER_S2
                .iter()
                .map(|a| a * acceleration_scaling)
                .collect(),
        })
    }
}

/// Why a path could not be timed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TimingError {
    /// No waypoints.
    #[error("the path is empty")]
    EmptyPath,
    /// Waypoints and limits disagree on the number of joints.
    #[error("waypoint {index} has {got} joints, expected {expected}")]
    Dimension {
        /// Waypoint index (or `usize::MAX` for the limits).
        index: usize,
        /// Joints found.
        got: usize,
        /// Joints expected.
        expected: usize,
    },
    /// A waypoint value is not finite.
    #[error("waypoint {index}, joint {joint} is not finite")]
    NonFinite {
        /// Waypoint.
        index: usize,
        /// Joint.
        joint: usize,
    },
    /// A limit is not a positive finite number.
    #[error("joint {joint}: {name} limit {value} must be finite and > 0")]
    BadLimit {
        /// Joint.
        joint: usize,
        /// Which limit.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// A scaling factor outside (0, 1].
    #[error("{name} = {value} must be in (0, 1]")]
    BadScaling {
        /// Which factor.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// The control rate is not a positive finite number.
    #[error("control rate {0} Hz must be finite and > 0")]
    BadRate(f64),
}

/// One sample of a joint trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryPoint {
    /// Joint positions, radians.
    pub positions: Vec<f64>,
    /// Joint velocities, rad/s.
    pub velocities: Vec<f64>,
    /// Joint accelerations, rad/s² (of the profile phase the sample lies in).
    pub accelerations: Vec<f64>,
    /// Time since the start of the trajectory, seconds.
    pub time_from_start_s: f64,
}

/// A sampled joint trajectory (the fields of `trajectory_msgs/JointTrajectory` that a planner
/// fills; the header is the node's business).
#[derive(Debug, Clone, PartialEq)]
pub struct JointTrajectory {
    /// Joint names, in the order of every point's vectors.
    pub joint_names: Vec<String>,
    /// Samples, in time order; the first at 0 s.
    pub points: Vec<TrajectoryPoint>,
}

impl JointTrajectory {
    /// Duration (time of the last point), seconds.
    pub fn duration_s(&self) -> f64 {
        self.points.last().map_or(0.0, |p| p.time_from_start_s)
    }
}

/// One segment's rest-to-rest profile in the path parameter `s ∈ [0, 1]`.
#[derive(Debug, Clone, Copy)]
struct Profile {
    /// Acceleration of `s`, 1/s².
    acc: f64,
    /// Peak speed of `s`, 1/s.
    peak: f64,
    /// Duration of the acceleration (and deceleration) phase, s.
    t_acc: f64,
    /// Duration of the cruise phase, s.
    t_cruise: f64,
}

impl Profile {
    fn new(delta: &[f64], limits: &TimingLimits) -> Self {
        let mut v = f64::INFINITY;
        let mut a = f64::INFINITY;
        for (i, &d) in delta.iter().enumerate() {
            let d = d.abs();
            if d > 0.0 {
                v = v.min(limits.velocity_rad_per_s[i] / d);
                a = a.min(limits.acceleration_rad_per_s2[i] / d);
            }
        }
        if !v.is_finite() {
            // A zero-length segment takes no time.
            return Self {
                acc: 0.0,
                peak: 0.0,
                t_acc: 0.0,
                t_cruise: 0.0,
            };
        }
        if v * v / a >= 1.0 {
            // Triangular: accelerate over s ∈ [0, ½], decelerate over [½, 1].
            let t_acc = (1.0 / a).sqrt();
            Self {
                acc: a,
                peak: a * t_acc,
                t_acc,
                t_cruise: 0.0,
            }
        } else {
            let t_acc = v / a;
            Self {
                acc: a,
                peak: v,
                t_acc,
                t_cruise: (1.0 - v * t_acc) / v,
            }
        }
    }

    fn duration(&self) -> f64 {
        2.0 * self.t_acc + self.t_cruise
    }

    /// (s, ṡ, s̈) at time `t` into the segment.
    fn eval(&self, t: f64) -> (f64, f64, f64) {
        let total = self.duration();
        if total == 0.0 {
            return (1.0, 0.0, 0.0);
        }
        let t = t.clamp(0.0, total);
        let d_acc = 0.5 * self.acc * self.t_acc * self.t_acc;
        if t < self.t_acc {
            (0.5 * self.acc * t * t, self.acc * t, self.acc)
        } else if t < self.t_acc + self.t_cruise {
            (d_acc + self.peak * (t - self.t_acc), self.peak, 0.0)
        } else {
            let r = total - t; // time left
            (
                (1.0 - 0.5 * self.acc * r * r).clamp(0.0, 1.0),
                self.acc * r,
                -self.acc,
            )
        }
    }
}

/// Times `path` (waypoints of equal length) within `limits` and samples it at
/// `control_rate_hz`. See the module docs for the profile and the guarantees.
pub fn time_parameterize<P: AsRef<[f64]>>(
    path: &[P],
    joint_names: &[String],
    limits: &TimingLimits,
    control_rate_hz: f64,
) -> Result<JointTrajectory, TimingError> {
    let first = path.first().ok_or(TimingError::EmptyPath)?.as_ref();
    let n = first.len();
    for (name, l) in [
        ("velocity", &limits.velocity_rad_per_s),
        ("acceleration", &limits.acceleration_rad_per_s2),
    ] {
        if l.len() != n {
            return Err(TimingError::Dimension {
                index: usize::MAX,
                got: l.len(),
                expected: n,
            });
        }
        if let Some((joint, &value)) = l
            .iter()
            .enumerate()
            .find(|(_, v)| !(v.is_finite() && **v > 0.0))
        {
            return Err(TimingError::BadLimit { joint, name, value });
        }
    }
    if joint_names.len() != n {
        return Err(TimingError::Dimension {
            index: usize::MAX,
            got: joint_names.len(),
            expected: n,
        });
    }
    if !(control_rate_hz.is_finite() && control_rate_hz > 0.0) {
        return Err(TimingError::BadRate(control_rate_hz));
    }
    for (index, w) in path.iter().enumerate() {
        let w = w.as_ref();
        if w.len() != n {
            return Err(TimingError::Dimension {
                index,
                got: w.len(),
                expected: n,
            });
        }
        if let Some(joint) = w.iter().position(|v| !v.is_finite()) {
            return Err(TimingError::NonFinite { index, joint });
        }
    }

    // Profiles and start times of the segments.
    let mut profiles = Vec::with_capacity(path.len().saturating_sub(1));
    let mut starts = Vec::with_capacity(path.len());
    let mut t = 0.0;
    let mut delta = vec![0.0; n];
    for w in path.windows(2) {
        let (a, b) = (w[0].as_ref(), w[1].as_ref());
        for i in 0..n {
            delta[i] = b[i] - a[i];
        }
        let p = Profile::new(&delta, limits);
        starts.push(t);
        t += p.duration();
        profiles.push(p);
    }
    let total = t;
    let dt = 1.0 / control_rate_hz;
    let rest = |q: &[f64], time: f64| TrajectoryPoint {
        positions: q.to_vec(),
        velocities: vec![0.0; n],
        accelerations: vec![0.0; n],
        time_from_start_s: time,
    };
    let mut points = vec![rest(first, 0.0)];
    // Interior samples k·dt < total (with a small guard so the end is not sampled twice).
    let guard = 1e-9 * dt;
    let mut k = 1u64;
    let mut seg = 0;
    loop {
        let time = k as f64 * dt;
        if time >= total - guard {
            break;
        }
        while seg + 1 < profiles.len() && time >= starts[seg + 1] {
            seg += 1;
        }
        let (a, b) = (path[seg].as_ref(), path[seg + 1].as_ref());
        let (s, sd, sdd) = profiles[seg].eval(time - starts[seg]);
        let mut pt = TrajectoryPoint {
            positions: Vec::with_capacity(n),
            velocities: Vec::with_capacity(n),
            accelerations: Vec::with_capacity(n),
            time_from_start_s: time,
        };
        for i in 0..n {
            let d = b[i] - a[i];
            pt.positions.push(a[i] + s * d);
            pt.velocities.push(sd * d);
            pt.accelerations.push(sdd * d);
        }
        points.push(pt);
        k += 1;
    }
    if path.len() > 1 {
        let last = path[path.len() - 1].as_ref();
        points.push(rest(
            last,
            total.max(points.last().map_or(0.0, |p| p.time_from_start_s)),
        ));
    }
    Ok(JointTrajectory {
        joint_names: joint_names.to_vec(),
        points,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> TimingLimits {
        TimingLimits {
            velocity_rad_per_s: vec![2.0, 1.0, 0.5],
            acceleration_rad_per_s2: vec![10.0, 5.0, 2.0],
        }
    }

    fn names() -> Vec<String> {
        ["a", "b", "c"].iter().map(|s| s.to_string()).collect()
    }

    /// Checks limits at every sample, positions on the path, and exact ends.
    fn check(path: &[Vec<f64>], rate: f64) -> JointTrajectory {
        let l = limits();
        let tr = time_parameterize(path, &names(), &l, rate).unwrap();
        let tol = 1e-9;
        assert_eq!(tr.points[0].positions, path[0]);
        assert_eq!(tr.points[0].time_from_start_s, 0.0);
        let last = tr.points.last().unwrap();
        assert_eq!(&last.positions, path.last().unwrap());
        assert!(last.velocities.iter().all(|v| *v == 0.0));
        for w in tr.points.windows(2) {
            let dt = w[1].time_from_start_s - w[0].time_from_start_s;
            assert!(dt > 0.0 && dt <= 1.0 / rate + tol);
            for i in 0..3 {
                // Velocity limits at every sample.
                assert!(w[1].velocities[i].abs() <= l.velocity_rad_per_s[i] * (1.0 + tol));
                assert!(w[1].accelerations[i].abs() <= l.acceleration_rad_per_s2[i] * (1.0 + tol));
                // Acceleration between samples: |Δv| ≤ a·Δt (the profile's acceleration is
                // bounded between samples).
                let dv = (w[1].velocities[i] - w[0].velocities[i]).abs();
                assert!(dv <= l.acceleration_rad_per_s2[i] * dt * (1.0 + 1e-6) + tol);
                // Positions move at most v·Δt.
                let dq = (w[1].positions[i] - w[0].positions[i]).abs();
                assert!(dq <= l.velocity_rad_per_s[i] * dt * (1.0 + 1e-6) + tol);
            }
        }
        tr
    }

    #[test]
    fn limits_hold_and_ends_are_exact() {
        // Long (trapezoidal) and short (triangular) segments, a zero-length one, and a
        // segment that reverses direction.
        let path = vec![
            vec![0.1, 0.2, 0.3],
            vec![2.0, -1.0, 0.3],
            vec![2.0, -1.0, 0.3],
            vec![2.01, -0.99, 0.31],
            vec![-1.0, 0.5, 1.7],
        ];
        for rate in [20.0, 100.0, 7.3] {
            let tr = check(&path, rate);
            assert!(tr.duration_s() > 0.0);
        }
    }

    #[test]
    fn triangular_profile_duration_is_exact() {
        // Joint c limits: v 0.5, a 2 ⇒ d = 0.1 < v²/a = 0.125 is triangular, T = 2·sqrt(d/a).
        let path = vec![vec![0.0, 0.0, 0.0], vec![0.0, 0.0, 0.1]];
        let tr = check(&path, 1000.0);
        assert!((tr.duration_s() - 2.0 * (0.1f64 / 2.0).sqrt()).abs() < 1e-12);
        // Trapezoidal: d = 1 ⇒ T = d/v + v/a = 2 + 0.25.
        let path = vec![vec![0.0, 0.0, 0.0], vec![0.0, 0.0, 1.0]];
        let tr = check(&path, 20.0);
        assert!((tr.duration_s() - 2.25).abs() < 1e-12);
        // The peak velocity is reached mid-segment.
        let peak = tr
            .points
            .iter()
            .map(|p| p.velocities[2])
            .fold(0.0, f64::max);
        assert!((peak - 0.5).abs() < 1e-12);
    }

    #[test]
    fn single_waypoint_and_bad_inputs() {
        let tr = time_parameterize(&[vec![1.0, 2.0, 3.0]], &names(), &limits(), 20.0).unwrap();
        assert_eq!(tr.points.len(), 1);
        let empty: [Vec<f64>; 0] = [];
        assert_eq!(
            time_parameterize(&empty, &names(), &limits(), 20.0),
            Err(TimingError::EmptyPath)
        );
        assert!(matches!(
            time_parameterize(&[vec![1.0, 2.0]], &names(), &limits(), 20.0),
            Err(TimingError::Dimension { .. })
        ));
        assert!(matches!(
            time_parameterize(&[vec![1.0, f64::NAN, 3.0]], &names(), &limits(), 20.0),
            Err(TimingError::NonFinite { index: 0, joint: 1 })
        ));
        assert!(matches!(
            time_parameterize(&[vec![1.0, 2.0, 3.0]], &names(), &limits(), 0.0),
            Err(TimingError::BadRate(_))
        ));
        let mut l = limits();
        l.acceleration_rad_per_s2[1] = 0.0;
        assert!(matches!(
            time_parameterize(&[vec![1.0, 2.0, 3.0]], &names(), &l, 20.0),
            Err(TimingError::BadLimit { joint: 1, .. })
        ));
    }
}
