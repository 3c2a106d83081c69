//! Pad / tilt input → a twist in the robot's base frame (`panda_link0`: x forward, y left,
//! z up), with the speed limits and the fine scale.
//!
//! | input | axis | sign |
//! |---|---|---|
//! | left pad up / down | linear x | up = +x (away from the base) |
//! | left pad right / left | linear y | right = −y (the robot's right) |
//! | right pad up / down | linear z | up = +z |
//! | right pad right / left | angular z (yaw) | right = −z (clockwise seen from above) |
//! | tilt pitch (top edge away) | angular y | +pitch = +y |
//! | tilt roll (right edge down) | angular x | +roll = +x |
//!
//! A full deflection (pad edge, or a tilt of [`MappingConfig::tilt_full_deg`]) is the maximum
//! speed; each axis is clamped to it and the linear vector's length too, so a diagonal is no
//! faster than a straight drag. The fine toggle multiplies everything by
//! [`MappingConfig::precision_scale`].

use crate::protocol::MoveInput;

/// A twist: linear (m/s) and angular (rad/s) velocity in the base frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Twist {
    /// Linear velocity (m/s).
    pub linear: [f64; 3],
    /// Angular velocity (rad/s).
    pub angular: [f64; 3],
}

impl Twist {
    /// The zero twist (stop).
    pub const ZERO: Twist = Twist {
        linear: [0.0; 3],
        angular: [0.0; 3],
    };

    /// Whether every component is zero.
    pub fn is_zero(&self) -> bool {
        self.linear.iter().chain(&self.angular).all(|v| *v == 0.0)
    }
}

/// The mapping's limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MappingConfig {
    /// Full deflection, linear (m/s).
    pub max_linear_speed_m_per_s: f64,
    /// Full deflection, angular (rad/s).
    pub max_angular_speed_rad_per_s: f64,
    /// The fine toggle's scale (0 … 1].
    pub precision_scale: f64,
    /// The tilt that gives full deflection (degrees).
    pub tilt_full_deg: f64,
    /// Pad deflections below this (fraction of full) count as zero.
    pub dead_zone: f64,
}

impl Default for MappingConfig {
    fn default() -> Self {
        Self {
            max_linear_speed_m_per_s: 0.25,
            max_angular_speed_rad_per_s: 1.0,
            precision_scale: 0.25,
            tilt_full_deg: 30.0,
            dead_zone: 0.05,
        }
    }
}

/// A pad or tilt value as a fraction of full deflection: NaN is 0, clamped to −1 … 1.
fn unit(v: f64) -> f64 {
    if v.is_finite() {
        v.clamp(-1.0, 1.0)
    } else {
        0.0
    }
}

impl MappingConfig {
    fn pad(&self, v: f64) -> f64 {
        let v = unit(v);
        if v.abs() < self.dead_zone {
            0.0
        } else {
            v
        }
    }

    /// The twist for one input message.
    pub fn twist(&self, input: &MoveInput) -> Twist {
        let scale = if input.fine {
            self.precision_scale
        } else {
            1.0
        };
        let vmax = self.max_linear_speed_m_per_s * scale;
        let wmax = self.max_angular_speed_rad_per_s * scale;
        let [lx, ly] = input.left;
        let [rx, ry] = input.right;
        let mut linear = [self.pad(ly), -self.pad(lx), self.pad(ry)];
        let norm = linear.iter().map(|v| v * v).sum::<f64>().sqrt();
        if norm > 1.0 {
            linear.iter_mut().for_each(|v| *v /= norm);
        }
        let (roll, pitch) = match input.tilt {
            Some([roll, pitch]) if self.tilt_full_deg > 0.0 => (
                unit(roll / self.tilt_full_deg),
                unit(pitch / self.tilt_full_deg),
            ),
            _ => (0.0, 0.0),
        };
        Twist {
            linear: linear.map(|v| v * vmax),
            angular: [roll * wmax, pitch * wmax, -self.pad(rx) * wmax],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input(left: [f64; 2], right: [f64; 2], tilt: Option<[f64; 2]>, fine: bool) -> MoveInput {
        MoveInput {
            seq: 1,
            ms: 0.0,
            press: 1,
            left,
            right,
            tilt,
            fine,
        }
    }

    #[test]
    fn pad_axes_and_signs() {
        let m = MappingConfig::default();
        let t = m.twist(&input([0.0, 1.0], [0.0, 0.0], None, false));
        assert_eq!(t.linear, [0.25, 0.0, 0.0]);
        let t = m.twist(&input([1.0, 0.0], [0.0, 0.0], None, false));
        assert_eq!(t.linear, [0.0, -0.25, 0.0]);
        let t = m.twist(&input([0.0, 0.0], [0.0, -1.0], None, false));
        assert_eq!(t.linear, [0.0, 0.0, -0.25]);
        let t = m.twist(&input([0.0, 0.0], [1.0, 0.0], None, false));
        assert_eq!(t.angular, [0.0, 0.0, -1.0]);
        assert!(m
            .twist(&input([0.0, 0.0], [0.0, 0.0], None, false))
            .is_zero());
    }

    #[test]
    fn tilt_is_proportional_up_to_full() {
        let m = MappingConfig::default();
        let t = m.twist(&input([0.0; 2], [0.0; 2], Some([0.0, 15.0]), false));
        assert!((t.angular[1] - 0.5).abs() < 1e-12, "{t:?}");
        let t = m.twist(&input([0.0; 2], [0.0; 2], Some([-90.0, 0.0]), false));
        assert_eq!(t.angular, [-1.0, 0.0, 0.0]);
    }

    #[test]
    fn limits_clamp_diagonals_dead_zone_and_garbage() {
        let m = MappingConfig::default();
        let t = m.twist(&input([5.0, 5.0], [0.0, 5.0], None, false));
        let speed = t.linear.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!((speed - 0.25).abs() < 1e-12);
        assert!(m
            .twist(&input([0.04, -0.04], [0.01, 0.0], None, false))
            .is_zero());
        assert!(m
            .twist(&input([f64::NAN, f64::INFINITY], [0.0, 0.0], None, false))
            .is_zero());
    }

    #[test]
    fn fine_scales_everything() {
        let m = MappingConfig::default();
        let t = m.twist(&input([0.0, 1.0], [1.0, 0.0], Some([30.0, 0.0]), true));
        assert_eq!(t.linear, [0.0625, 0.0, 0.0]);
        assert_eq!(t.angular, [0.25, 0.0, -0.25]);
    }
}
