//! Seeded noise: the paper's pose-noise levels for the ground truth TAMP sees, and Gaussian
//! samples for the depth camera.

use hitl_core::se3::Pose;
use nalgebra::{Translation3, Unit, UnitQuaternion, Vector3};
use rand::{rngs::ChaCha8Rng, RngExt, SeedableRng};

/// Pose-noise level of the published object poses (hitl_tamp_msgs/srv/ResetScene).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NoiseLevel {
    /// True poses.
    #[default]
    None,
    /// Up to 5 mm and 5°.
    L1,
    /// Up to 10 mm and 10°.
    L2,
}

impl NoiseLevel {
    /// From the message constant (0 NONE, 1 L1, 2 L2).
    pub fn from_msg(value: u8) -> Option<Self> {
        match value {
            0 => Some(Self::None),
            1 => Some(Self::L1),
            2 => Some(Self::L2),
            _ => None,
        }
    }

    /// The message constant.
    pub fn to_msg(self) -> u8 {
        match self {
            Self::None => 0,
            Self::L1 => 1,
            Self::L2 => 2,
        }
    }

    /// Largest position error, m.
    pub fn position_m(self) -> f64 {
        match self {
            Self::None => 0.0,
            Self::L1 => 0.005,
            Self::L2 => 0.010,
        }
    }

    /// Largest orientation error, rad.
    pub fn angle_rad(self) -> f64 {
        match self {
            Self::None => 0.0,
            Self::L1 => 5f64.to_radians(),
            Self::L2 => 10f64.to_radians(),
        }
    }
}

/// A uniformly random unit vector.
fn unit_vector(rng: &mut ChaCha8Rng) -> Unit<Vector3<f64>> {
    loop {
        let v = Vector3::new(
            rng.random_range(-1.0..=1.0),
            rng.random_range(-1.0..=1.0),
            rng.random_range(-1.0..=1.0),
        );
        let n = v.norm();
        if n > 1e-3 && n <= 1.0 {
            return Unit::new_normalize(v);
        }
    }
}

/// One pose error per object for an episode: a translation of uniformly random direction and
/// a length uniform in [0, `position_m`], and a rotation about a uniformly random axis by an
/// angle uniform in [0, `angle_rad`]. Drawn once per reset from a ChaCha8 stream seeded by the
/// episode seed, so an object's error is constant during the episode (as a perception error
/// of a static scene is) and the same for the same seed.
pub fn pose_errors(level: NoiseLevel, seed: u64, count: usize) -> Vec<Pose> {
    // A stream separate from the initial-state sampler's.
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x05ee_d0f9_053e_7707);
    (0..count)
        .map(|_| {
            if level == NoiseLevel::None {
                return Pose::identity();
            }
            let dir = unit_vector(&mut rng);
            let len = rng.random_range(0.0..=level.position_m());
            let axis = unit_vector(&mut rng);
            let angle = rng.random_range(0.0..=level.angle_rad());
            Pose::from_parts(
                Translation3::from(dir.into_inner() * len),
                UnitQuaternion::from_axis_angle(&axis, angle),
            )
        })
        .collect()
}

/// Applies an error to a pose: the translation is added in the world frame, the rotation is
/// applied about the object's own origin.
pub fn apply_error(pose: &Pose, error: &Pose) -> Pose {
    Pose::from_parts(
        Translation3::from(pose.translation.vector + error.translation.vector),
        error.rotation * pose.rotation,
    )
}

/// Standard normal samples (Box–Muller) from a seeded ChaCha8 stream.
#[derive(Debug)]
pub struct Gaussian {
    rng: ChaCha8Rng,
    spare: Option<f64>,
}

impl Gaussian {
    /// A stream for `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            spare: None,
        }
    }

    /// The next N(0, 1) sample.
    pub fn sample(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let u1: f64 = self.rng.random_range(f64::MIN_POSITIVE..1.0);
        let u2: f64 = self.rng.random_range(0.0..1.0);
        let r = (-2.0 * u1.ln()).sqrt();
        let t = std::f64::consts::TAU * u2;
        self.spare = Some(r * t.sin());
        r * t.cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hitl_core::se3::{pose_distance, pose_from_xyz_rpy};

    #[test]
    fn errors_are_bounded_by_the_level_seeded_and_not_trivial() {
        for level in [NoiseLevel::L1, NoiseLevel::L2] {
            let e = pose_errors(level, 7, 200);
            assert_eq!(e, pose_errors(level, 7, 200));
            assert_ne!(e, pose_errors(level, 8, 200));
            let p = pose_from_xyz_rpy([0.1, 0.2, 0.9], [0.0, 0.0, 1.0]);
            let mut max_pos: f64 = 0.0;
            let mut max_ang: f64 = 0.0;
            for err in &e {
                let d = pose_distance(&p, &apply_error(&p, err));
                assert!(d.position_m <= level.position_m() + 1e-12);
                assert!(d.angle_rad <= level.angle_rad() + 1e-9);
                max_pos = max_pos.max(d.position_m);
                max_ang = max_ang.max(d.angle_rad);
            }
            // Uniform magnitudes: the largest of 200 is near the bound.
            assert!(max_pos > 0.9 * level.position_m() && max_ang > 0.9 * level.angle_rad());
        }
        assert!(pose_errors(NoiseLevel::None, 1, 3)
            .iter()
            .all(|p| *p == Pose::identity()));
    }

    #[test]
    fn gaussian_has_unit_variance() {
        let mut g = Gaussian::new(3);
        let n = 20000;
        let xs: Vec<f64> = (0..n).map(|_| g.sample()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );
    }
}
