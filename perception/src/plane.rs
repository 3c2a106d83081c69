//! RANSAC plane fitting with a prior on the plane (the table), least-squares refinement, and
//! removal of the plane's points.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

use crate::util::Rng;
use crate::{Cloud, PerceptionError};

/// A plane `normal · p + offset_m = 0` with a unit normal. Signed distances are positive on the
/// side the normal points to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    /// Unit normal.
    pub normal: Vector3<f64>,
    /// Offset, metres (`-normal · p` for any point `p` on the plane).
    pub offset_m: f64,
}

impl Plane {
    /// The plane through `point` with `normal` (normalised here).
    pub fn from_point_normal(point: Vector3<f64>, normal: Vector3<f64>) -> Self {
        let n = normal.normalize();
        Self {
            normal: n,
            offset_m: -n.dot(&point),
        }
    }

    /// Signed distance of `p`, metres.
    #[inline]
    pub fn signed_distance(&self, p: [f32; 3]) -> f64 {
        self.normal.x * f64::from(p[0])
            + self.normal.y * f64::from(p[1])
            + self.normal.z * f64::from(p[2])
            + self.offset_m
    }
}

/// The prior on the plane: where the table is expected to be.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanePrior {
    /// Expected unit normal (world +z for a table); the fitted normal is oriented along it.
    pub normal: Vector3<f64>,
    /// Largest accepted angle between the fitted and the expected normal, radians.
    pub max_angle_rad: f64,
    /// A point expected on the plane (e.g. the table centre at its top height), if known.
    pub point: Option<Vector3<f64>>,
    /// Largest accepted distance of `point` from a candidate plane, metres.
    pub max_point_distance_m: f64,
}

impl PlanePrior {
    /// A horizontal table with its top at `top_z_m`, accepting ±`max_angle_rad` tilt and
    /// ±`max_height_error_m` height error.
    pub fn horizontal_table(top_z_m: f64, max_angle_rad: f64, max_height_error_m: f64) -> Self {
        Self {
            normal: Vector3::z(),
            max_angle_rad,
            point: Some(Vector3::new(0.0, 0.0, top_z_m)),
            max_point_distance_m: max_height_error_m,
        }
    }
}

/// RANSAC parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneParams {
    /// A point is an inlier within this distance of the plane, metres.
    pub distance_threshold_m: f64,
    /// Most hypotheses drawn.
    pub max_iterations: usize,
    /// Stop early once this probability of having drawn an all-inlier sample is reached.
    pub success_probability: f64,
    /// Hypotheses are scored on this many random points (not the whole cloud).
    pub score_sample_size: usize,
    /// The least-squares refinement uses at most this many inliers (a strided subset).
    pub refine_sample_size: usize,
    /// Refinement rounds (re-select inliers of the refined plane, refit).
    pub refine_rounds: usize,
    /// The best plane must have at least this fraction of the scoring sample as inliers.
    pub min_inlier_fraction: f64,
    /// Optional prior; hypotheses that violate it are discarded before scoring.
    pub prior: Option<PlanePrior>,
    /// RNG seed (the fit is deterministic for a given cloud and seed).
    pub seed: u64,
}

impl Default for PlaneParams {
    fn default() -> Self {
        Self {
            distance_threshold_m: 0.005,
            max_iterations: 200,
            success_probability: 0.999,
            score_sample_size: 2000,
            refine_sample_size: 20_000,
            refine_rounds: 2,
            min_inlier_fraction: 0.2,
            prior: None,
            seed: 7,
        }
    }
}

/// A fitted plane with its quality.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneFit {
    /// The refined plane (normal oriented along the prior's normal when there is one).
    pub plane: Plane,
    /// Fraction of the scoring sample within `distance_threshold_m` of the refined plane.
    pub inlier_fraction: f64,
    /// RMS distance of the refinement inliers, metres.
    pub rmse_m: f64,
    /// Hypotheses drawn.
    pub iterations: usize,
}

/// Fits the dominant plane of `cloud` (that satisfies `params.prior`) by RANSAC, then refines it
/// by least squares (total least squares: the smallest eigenvector of the inliers' covariance).
///
/// # Errors
/// [`PerceptionError::TooFewPoints`] for fewer than 3 finite points,
/// [`PerceptionError::NoPlane`] when no hypothesis satisfies the prior with enough inliers,
/// [`PerceptionError::InvalidParameter`] for a non-positive distance threshold.
pub fn fit_plane_ransac(cloud: &Cloud, params: &PlaneParams) -> Result<PlaneFit, PerceptionError> {
    if params.distance_threshold_m.is_nan() || params.distance_threshold_m <= 0.0 {
        return Err(PerceptionError::InvalidParameter {
            name: "distance_threshold_m",
            reason: "must be > 0".into(),
        });
    }
    let finite: Vec<u32> = (0..cloud.len())
        .filter(|&i| cloud.is_finite(i))
        .map(|i| i as u32)
        .collect();
    if finite.len() < 3 {
        return Err(PerceptionError::TooFewPoints {
            stage: "plane fit",
            needed: 3,
            got: finite.len(),
        });
    }
    let mut rng = Rng::new(params.seed);
    let sample: Vec<[f32; 3]> = if finite.len() <= params.score_sample_size {
        finite.iter().map(|&i| cloud.point(i as usize)).collect()
    } else {
        (0..params.score_sample_size)
            .map(|_| cloud.point(finite[rng.below(finite.len())] as usize))
            .collect()
    };
    let thr = params.distance_threshold_m;
    let min_inliers = ((params.min_inlier_fraction * sample.len() as f64).ceil() as usize).max(3);
    let cos_max = params.prior.map(|p| p.max_angle_rad.cos());

    let mut best: Option<(Plane, usize)> = None;
    let mut needed_iterations = params.max_iterations;
    let mut it = 0;
    while it < needed_iterations.min(params.max_iterations) {
        it += 1;
        let a = crate::util::v64(cloud.point(finite[rng.below(finite.len())] as usize));
        let b = crate::util::v64(cloud.point(finite[rng.below(finite.len())] as usize));
        let c = crate::util::v64(cloud.point(finite[rng.below(finite.len())] as usize));
        let n = (b - a).cross(&(c - a));
        let norm = n.norm();
        if norm < 1e-12 {
            continue;
        }
        let mut plane = Plane::from_point_normal(a, n / norm);
        if let Some(prior) = params.prior {
            if plane.normal.dot(&prior.normal) < 0.0 {
                plane = Plane {
                    normal: -plane.normal,
                    offset_m: -plane.offset_m,
                };
            }
            if plane.normal.dot(&prior.normal) < cos_max.unwrap_or(-1.0) {
                continue;
            }
            if let Some(p) = prior.point {
                if (plane.normal.dot(&p) + plane.offset_m).abs() > prior.max_point_distance_m {
                    continue;
                }
            }
        }
        let count = sample
            .iter()
            .filter(|p| plane.signed_distance(**p).abs() <= thr)
            .count();
        if best.is_none_or(|(_, c)| count > c) {
            best = Some((plane, count));
            let w = count as f64 / sample.len() as f64;
            let denom = (1.0 - w.powi(3)).max(1e-12).ln();
            if denom < 0.0 {
                let n_req = ((1.0 - params.success_probability).ln() / denom).ceil();
                needed_iterations = if n_req.is_finite() {
                    n_req.max(1.0) as usize
                } else {
                    params.max_iterations
                };
            }
        }
    }
    let (mut plane, count) = best.ok_or(PerceptionError::NoPlane {
        best_inliers: 0,
        min_inliers,
    })?;
    if count < min_inliers {
        return Err(PerceptionError::NoPlane {
            best_inliers: count,
            min_inliers,
        });
    }

    // Least-squares refinement on a strided subset of the whole cloud.
    let stride = finite
        .len()
        .div_ceil(params.refine_sample_size.max(1))
        .max(1);
    let mut rmse_m = 0.0;
    for _ in 0..params.refine_rounds.max(1) {
        let mut sum = Vector3::zeros();
        let mut n = 0usize;
        let mut pts = Vec::new();
        for &i in finite.iter().step_by(stride) {
            let p = cloud.point(i as usize);
            if plane.signed_distance(p).abs() <= thr {
                let v = crate::util::v64(p);
                sum += v;
                n += 1;
                pts.push(v);
            }
        }
        if n < 3 {
            break;
        }
        let centroid = sum / n as f64;
        let mut cov = Matrix3::zeros();
        for v in &pts {
            let d = v - centroid;
            cov += d * d.transpose();
        }
        let eig = SymmetricEigen::new(cov / n as f64);
        let k = eig.eigenvalues.imin();
        let mut normal: Vector3<f64> = eig.eigenvectors.column(k).into_owned();
        let reference = params.prior.map(|p| p.normal).unwrap_or(plane.normal);
        if normal.dot(&reference) < 0.0 {
            normal = -normal;
        }
        plane = Plane::from_point_normal(centroid, normal);
        rmse_m = eig.eigenvalues[k].max(0.0).sqrt();
    }
    let inliers = sample
        .iter()
        .filter(|p| plane.signed_distance(**p).abs() <= thr)
        .count();
    Ok(PlaneFit {
        plane,
        inlier_fraction: inliers as f64 / sample.len() as f64,
        rmse_m,
        iterations: it,
    })
}

/// Keeps the points whose signed distance to `plane` lies in `(min_height_m, max_height_m]`
/// (metres): e.g. everything more than 6 mm above the table and less than 30 cm over it. This
/// removes the plane, anything under it, and anything too high.
pub fn remove_plane(cloud: &Cloud, plane: &Plane, min_height_m: f64, max_height_m: f64) -> Cloud {
    let mut keep = Vec::new();
    let n = plane.normal.map(|v| v as f32);
    let d = plane.offset_m as f32;
    let (lo, hi) = (min_height_m as f32, max_height_m as f32);
    for i in 0..cloud.len() {
        let h = n.x * cloud.x[i] + n.y * cloud.y[i] + n.z * cloud.z[i] + d;
        if h > lo && h <= hi {
            keep.push(i);
        }
    }
    cloud.select(&keep)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tilted plane with Gaussian noise plus 30 % outliers above it.
    fn noisy_plane(seed: u64) -> (Cloud, Vector3<f64>, f64) {
        let mut rng = Rng::new(seed);
        let normal = Vector3::new(0.05, -0.03, 1.0).normalize();
        let p0 = Vector3::new(0.1, -0.2, 0.8);
        let u = normal.cross(&Vector3::x()).normalize();
        let v = normal.cross(&u);
        let mut c = Cloud::with_capacity(10_000);
        for _ in 0..7000 {
            let p = p0
                + u * rng.range(-0.4, 0.4)
                + v * rng.range(-0.4, 0.4)
                + normal * 0.001 * rng.normal();
            c.push([p.x as f32, p.y as f32, p.z as f32], [200, 200, 200]);
        }
        for _ in 0..3000 {
            let p = p0
                + u * rng.range(-0.1, 0.1)
                + v * rng.range(-0.1, 0.1)
                + normal * rng.range(0.01, 0.2);
            c.push([p.x as f32, p.y as f32, p.z as f32], [255, 0, 0]);
        }
        (c, normal, -normal.dot(&p0))
    }

    #[test]
    fn recovers_normal_and_offset() {
        let (c, normal, offset) = noisy_plane(11);
        let params = PlaneParams {
            prior: Some(PlanePrior::horizontal_table(0.8, 0.2, 0.05)),
            ..PlaneParams::default()
        };
        let fit = fit_plane_ransac(&c, &params).unwrap();
        assert!(
            fit.plane.normal.angle(&normal) < 0.002,
            "angle {}",
            fit.plane.normal.angle(&normal)
        );
        assert!((fit.plane.offset_m - offset).abs() < 0.001);
        assert!(
            (fit.inlier_fraction - 0.7).abs() < 0.05,
            "{}",
            fit.inlier_fraction
        );
        assert!(fit.rmse_m < 0.0015);
    }

    #[test]
    fn prior_rejects_a_dominant_wall() {
        // A big vertical wall (x = 0.3) and a smaller horizontal table: the prior picks the table.
        let mut rng = Rng::new(5);
        let mut c = Cloud::with_capacity(6000);
        for _ in 0..4000 {
            c.push(
                [0.3, rng.range(-0.5, 0.5) as f32, rng.range(0.0, 1.0) as f32],
                [0; 3],
            );
        }
        for _ in 0..2000 {
            c.push(
                [
                    rng.range(-0.5, 0.3) as f32,
                    rng.range(-0.5, 0.5) as f32,
                    0.75,
                ],
                [0; 3],
            );
        }
        let mut params = PlaneParams {
            min_inlier_fraction: 0.1,
            ..PlaneParams::default()
        };
        let free = fit_plane_ransac(&c, &params).unwrap();
        assert!(
            free.plane.normal.x.abs() > 0.99,
            "without a prior the wall wins"
        );
        params.prior = Some(PlanePrior::horizontal_table(0.75, 0.1, 0.05));
        let table = fit_plane_ransac(&c, &params).unwrap();
        assert!(table.plane.normal.z > 0.999);
        assert!((table.plane.offset_m + 0.75).abs() < 1e-4);
    }

    #[test]
    fn no_plane_and_too_few_points() {
        let mut c = Cloud::with_capacity(2);
        c.push([0.0; 3], [0; 3]);
        c.push([1.0; 3], [0; 3]);
        assert!(matches!(
            fit_plane_ransac(&c, &PlaneParams::default()),
            Err(PerceptionError::TooFewPoints { .. })
        ));
        // Points spread in a volume: no plane holds 20 % of them within 5 mm.
        let mut rng = Rng::new(9);
        let mut c = Cloud::with_capacity(3000);
        for _ in 0..3000 {
            c.push(
                [
                    rng.uniform() as f32,
                    rng.uniform() as f32,
                    rng.uniform() as f32,
                ],
                [0; 3],
            );
        }
        assert!(matches!(
            fit_plane_ransac(&c, &PlaneParams::default()),
            Err(PerceptionError::NoPlane { .. })
        ));
        // A perfect plane that violates the prior (5 cm too high).
        let mut c = Cloud::with_capacity(1000);
        for _ in 0..1000 {
            c.push([rng.uniform() as f32, rng.uniform() as f32, 0.85], [0; 3]);
        }
        let params = PlaneParams {
            prior: Some(PlanePrior::horizontal_table(0.8, 0.1, 0.02)),
            ..PlaneParams::default()
        };
        assert!(matches!(
            fit_plane_ransac(&c, &params),
            Err(PerceptionError::NoPlane { .. })
        ));
    }

    #[test]
    fn removal_keeps_only_the_band_above() {
        let (c, _, _) = noisy_plane(3);
        // The prior orients the normal (up); without one its sign is arbitrary.
        let params = PlaneParams {
            prior: Some(PlanePrior::horizontal_table(0.8, 0.2, 0.05)),
            ..PlaneParams::default()
        };
        let fit = fit_plane_ransac(&c, &params).unwrap();
        let above = remove_plane(&c, &fit.plane, 0.006, 0.15);
        // Outliers are uniform in 0.01–0.2 m above: about 3000 × 0.14 / 0.19.
        assert!(
            (above.len() as f64 - 3000.0 * 0.14 / 0.19).abs() < 120.0,
            "{}",
            above.len()
        );
        assert!(above.r.iter().all(|&r| r == 255));
    }
}
