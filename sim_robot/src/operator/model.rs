//! The human-time model: how fast, how precisely and after what delays the scripted human moves
//! the end effector.
//!
//! The human drives the TCP towards a goal pose that its skill chooses. Each control period it
//! asks for a velocity that
//! - points at the goal, with a speed bounded by [`HumanModel::max_linear_speed_m_per_s`] and
//!   by a braking profile `sqrt(2 · a · d)` (it decelerates at constant
//!   [`HumanModel::max_linear_accel_m_per_s2`] over the remaining distance `d`), and at most
//!   half the remaining distance per period (a hand does not overshoot a target it sees);
//! - changes by at most the acceleration bound per period (a smooth trapezoidal profile);
//! - carries tremor: an Ornstein–Uhlenbeck velocity noise of standard deviation
//!   [`HumanModel::tremor_m_per_s`] and correlation time [`HumanModel::tremor_time_constant_s`].
//!
//! The same holds for the angular part. Where the human aims (its perceived goal) carries an
//! aim error drawn once per attempt ([`HumanModel::aim_error_m`], [`HumanModel::aim_error_rad`]),
//! and with probability [`HumanModel::fumble_probability`] a first attempt is a fumble: misaligned by
//! [`HumanModel::fumble_offset_m`] (an insertion that lands on the rim) or a grasp that misses
//! the object by [`HumanModel::fumble_grasp_offset_m`]. The human notices (the motion stalls, or
//! the object does not come along), backs off and tries again, carefully (a retry is never a
//! fumble). Delays: a reaction time after each
//! hand-off and a short pause between the steps of a skill.

use hitl_core::se3::Pose;
use nalgebra::Vector3;
use rand::{rngs::ChaCha8Rng, RngExt};

/// Parameters of the scripted human. Defaults give human segment lengths of the order of the
/// paper's (TASKS.md: Square 19.8 steps at 20 Hz); see the README for the measured figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HumanModel {
    /// Mean delay between a hand-off (the operator is given a robot) and the first motion, s.
    pub reaction_time_s: f64,
    /// Spread of the reaction time: uniform in ± this, s.
    pub reaction_jitter_s: f64,
    /// Pause between two steps of a skill (look, decide), s.
    pub pause_s: f64,
    /// Largest commanded TCP speed, m/s.
    pub max_linear_speed_m_per_s: f64,
    /// Largest commanded TCP angular speed, rad/s.
    pub max_angular_speed_rad_per_s: f64,
    /// Largest change of the commanded linear velocity, m/s².
    pub max_linear_accel_m_per_s2: f64,
    /// Largest change of the commanded angular velocity, rad/s².
    pub max_angular_accel_rad_per_s2: f64,
    /// Tremor: standard deviation of the velocity noise, m/s (per axis).
    pub tremor_m_per_s: f64,
    /// Tremor correlation time, s.
    pub tremor_time_constant_s: f64,
    /// Aim error of a precise step (insertion, grasp): standard deviation per horizontal axis, m.
    pub aim_error_m: f64,
    /// Aim error in yaw, rad (standard deviation).
    pub aim_error_rad: f64,
    /// Probability that the first attempt at a precise step (a grasp, an insertion) is a fumble.
    pub fumble_probability: f64,
    /// Misalignment of a fumbled insertion, m (horizontal, random direction).
    pub fumble_offset_m: f64,
    /// Offset of a fumbled grasp along the hand's x axis, m (the fingers miss the object).
    pub fumble_grasp_offset_m: f64,
    /// A goal counts as reached within this distance, m.
    pub position_tolerance_m: f64,
    /// A goal counts as reached within this angle, rad.
    pub angle_tolerance_rad: f64,
    /// The human calls a motion stalled after this long without 1 mm of progress, s.
    pub stall_time_s: f64,
    /// Control period assumed before two observations give one, s.
    pub nominal_period_s: f64,
}

impl Default for HumanModel {
    fn default() -> Self {
        Self {
            reaction_time_s: 0.3,
            reaction_jitter_s: 0.1,
            pause_s: 0.1,
            max_linear_speed_m_per_s: 0.2,
            max_angular_speed_rad_per_s: 1.0,
            max_linear_accel_m_per_s2: 1.0,
            max_angular_accel_rad_per_s2: 4.0,
            tremor_m_per_s: 0.003,
            tremor_time_constant_s: 0.2,
            aim_error_m: 0.0015,
            aim_error_rad: 1f64.to_radians(),
            fumble_probability: 0.1,
            fumble_offset_m: 0.012,
            fumble_grasp_offset_m: 0.035,
            position_tolerance_m: 0.003,
            angle_tolerance_rad: 0.04,
            stall_time_s: 0.3,
            nominal_period_s: 0.05,
        }
    }
}

/// A problem with the model's numbers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("human model: {name} = {value} is out of range ({expected})")]
pub struct ModelError {
    /// The parameter.
    pub name: &'static str,
    /// Its value.
    pub value: f64,
    /// What is allowed.
    pub expected: &'static str,
}

impl HumanModel {
    /// Checks every number.
    pub fn validate(&self) -> Result<(), ModelError> {
        let nonneg = [
            ("reaction_time_s", self.reaction_time_s),
            ("reaction_jitter_s", self.reaction_jitter_s),
            ("pause_s", self.pause_s),
            ("tremor_m_per_s", self.tremor_m_per_s),
            ("aim_error_m", self.aim_error_m),
            ("aim_error_rad", self.aim_error_rad),
            ("fumble_offset_m", self.fumble_offset_m),
            ("fumble_grasp_offset_m", self.fumble_grasp_offset_m),
        ];
        for (name, value) in nonneg {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ModelError {
                    name,
                    value,
                    expected: "finite, >= 0",
                });
            }
        }
        let positive = [
            ("max_linear_speed_m_per_s", self.max_linear_speed_m_per_s),
            (
                "max_angular_speed_rad_per_s",
                self.max_angular_speed_rad_per_s,
            ),
            ("max_linear_accel_m_per_s2", self.max_linear_accel_m_per_s2),
            (
                "max_angular_accel_rad_per_s2",
                self.max_angular_accel_rad_per_s2,
            ),
            ("tremor_time_constant_s", self.tremor_time_constant_s),
            ("position_tolerance_m", self.position_tolerance_m),
            ("angle_tolerance_rad", self.angle_tolerance_rad),
            ("stall_time_s", self.stall_time_s),
            ("nominal_period_s", self.nominal_period_s),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(ModelError {
                    name,
                    value,
                    expected: "finite, > 0",
                });
            }
        }
        if self.reaction_jitter_s > self.reaction_time_s {
            return Err(ModelError {
                name: "reaction_jitter_s",
                value: self.reaction_jitter_s,
                expected: "<= reaction_time_s",
            });
        }
        if !(0.0..=1.0).contains(&self.fumble_probability) {
            return Err(ModelError {
                name: "fumble_probability",
                value: self.fumble_probability,
                expected: "in [0, 1]",
            });
        }
        Ok(())
    }
}

/// A standard normal sample (Box–Muller).
pub(crate) fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The human's hand: the velocity it commands now and its tremor state.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct Hand {
    linear: Vector3<f64>,
    angular: Vector3<f64>,
    tremor: Vector3<f64>,
}

/// How far the TCP is from a goal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct GoalDistance {
    pub position_m: f64,
    pub angle_rad: f64,
}

/// `v` shortened to at most `max` long.
fn clamp_norm(v: Vector3<f64>, max: f64) -> Vector3<f64> {
    let n = v.norm();
    if n > max && n > 0.0 {
        v * (max / n)
    } else {
        v
    }
}

/// The speed towards a goal `d` away: bounded, braking, at most half the way per period.
fn homing_speed(d: f64, v_max: f64, a_max: f64, dt: f64) -> f64 {
    v_max.min((2.0 * a_max * d).sqrt()).min(0.5 * d / dt)
}

impl Hand {
    /// Stops at once (a held pause: the human lets go of the device).
    pub fn stop(&mut self) {
        self.linear = Vector3::zeros();
        self.angular = Vector3::zeros();
    }

    /// The twist (linear m/s, angular rad/s, base frame) moving `tcp` towards `goal` for one
    /// period `dt_s`, and how far the goal is.
    pub fn drive(
        &mut self,
        model: &HumanModel,
        tcp: &Pose,
        goal: &Pose,
        dt_s: f64,
        rng: &mut ChaCha8Rng,
    ) -> ([f64; 6], GoalDistance) {
        let dp = goal.translation.vector - tcp.translation.vector;
        let dr = (goal.rotation * tcp.rotation.inverse()).scaled_axis();
        let (d, a) = (dp.norm(), dr.norm());
        let lin_want = if d > 1e-9 {
            dp * (homing_speed(
                d,
                model.max_linear_speed_m_per_s,
                model.max_linear_accel_m_per_s2,
                dt_s,
            ) / d)
        } else {
            Vector3::zeros()
        };
        let ang_want = if a > 1e-9 {
            dr * (homing_speed(
                a,
                model.max_angular_speed_rad_per_s,
                model.max_angular_accel_rad_per_s2,
                dt_s,
            ) / a)
        } else {
            Vector3::zeros()
        };
        self.linear += clamp_norm(
            lin_want - self.linear,
            model.max_linear_accel_m_per_s2 * dt_s,
        );
        self.angular += clamp_norm(
            ang_want - self.angular,
            model.max_angular_accel_rad_per_s2 * dt_s,
        );
        // Tremor: Ornstein–Uhlenbeck, exact discretisation.
        let tau = model.tremor_time_constant_s;
        let keep = (-dt_s / tau).exp();
        let kick = model.tremor_m_per_s * (1.0 - keep * keep).sqrt();
        for i in 0..3 {
            self.tremor[i] = keep * self.tremor[i] + kick * normal(rng);
        }
        let v = clamp_norm(self.linear + self.tremor, model.max_linear_speed_m_per_s);
        let w = self.angular;
        (
            [v.x, v.y, v.z, w.x, w.y, w.z],
            GoalDistance {
                position_m: d,
                angle_rad: a,
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn defaults_validate_and_bad_numbers_do_not() {
        HumanModel::default().validate().unwrap();
        let bad = HumanModel {
            max_linear_speed_m_per_s: 0.0,
            ..HumanModel::default()
        };
        assert_eq!(bad.validate().unwrap_err().name, "max_linear_speed_m_per_s");
        let bad = HumanModel {
            fumble_probability: 1.5,
            ..HumanModel::default()
        };
        assert_eq!(bad.validate().unwrap_err().name, "fumble_probability");
        let bad = HumanModel {
            reaction_jitter_s: 1.0,
            ..HumanModel::default()
        };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn the_hand_reaches_a_goal_within_the_speed_and_acceleration_bounds() {
        // Integrate the commanded twist as an ideal arm would.
        let model = HumanModel {
            tremor_m_per_s: 0.0,
            ..HumanModel::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut hand = Hand::default();
        let mut tcp = Pose::identity();
        let goal = Pose::translation(0.3, -0.1, 0.05);
        let dt = 0.05;
        let mut prev = Vector3::zeros();
        let mut steps = 0;
        loop {
            let (t, d) = hand.drive(&model, &tcp, &goal, dt, &mut rng);
            let v = Vector3::new(t[0], t[1], t[2]);
            assert!(v.norm() <= model.max_linear_speed_m_per_s + 1e-12);
            assert!((v - prev).norm() <= model.max_linear_accel_m_per_s2 * dt + 1e-12);
            prev = v;
            if d.position_m < 1e-4 {
                break;
            }
            tcp.translation.vector += v * dt;
            steps += 1;
            assert!(steps < 200, "no convergence: {d:?}");
        }
        // 0.32 m at 0.2 m/s with 1 m/s² ramps: about 1.8 s plus the homing tail.
        assert!((30..80).contains(&steps), "{steps} steps");
    }
}
