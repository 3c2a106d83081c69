//! ICP: point-to-point (closed form, Kabsch/SVD) and point-to-plane (Gauss–Newton on the
//! linearised point-to-plane distance), with a k-d tree on the target.
//!
//! Conventions: the result maps *source* points into the *target* frame. The pipeline uses the
//! scene cluster (world frame) as source and the object model (model frame) as target, so the
//! k-d tree is built once per model, not per frame.

use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

use crate::kdtree::KdTree;
use crate::PerceptionError;

/// Which error ICP minimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IcpMethod {
    /// Sum of squared point-to-point distances (closed-form step).
    PointToPoint,
    /// Sum of squared distances to the target points' tangent planes (needs target normals).
    PointToPlane,
}

/// ICP parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpParams {
    /// The error minimised.
    pub method: IcpMethod,
    /// Most iterations.
    pub max_iterations: usize,
    /// Correspondences farther apart than this are rejected in the first iteration, metres.
    pub max_correspondence_distance_m: f64,
    /// The rejection distance shrinks to `adaptive_factor ×` the last RMSE, but not below this,
    /// metres.
    pub min_correspondence_distance_m: f64,
    /// Factor of the adaptive rejection distance (0 disables shrinking).
    pub adaptive_factor: f64,
    /// Stop when a step moves less than this, metres …
    pub convergence_translation_m: f64,
    /// … and rotates less than this, radians.
    pub convergence_rotation_rad: f64,
    /// Source points within this distance of the target count as inliers for `fitness` and
    /// `inlier_rmse_m`, metres.
    pub inlier_distance_m: f64,
    /// Use at most this many source points (a regular stride), for the iterations and for
    /// `fitness`; 0 = all.
    pub max_source_points: usize,
    /// With a viewpoint, when a source point's nearest target point faces away from it: the
    /// pair is made with the nearest target point that faces it if that one is at most this
    /// much farther (metres), else dropped. Near the answer a back face nearest is depth noise
    /// through a thin wall (a 3 mm wall of Tool Hang's stand column: dropping those pairs
    /// keeps only the points measured in front of the wall, which pulls the model toward the
    /// camera); far from it, it means the guess is wrong there and the pair is best left out
    /// (0: always dropped).
    pub back_face_slack_m: f64,
}

impl Default for IcpParams {
    fn default() -> Self {
        Self {
            method: IcpMethod::PointToPlane,
            max_iterations: 30,
            max_correspondence_distance_m: 0.02,
            min_correspondence_distance_m: 0.003,
            adaptive_factor: 3.0,
            convergence_translation_m: 1e-5,
            convergence_rotation_rad: 1e-5,
            inlier_distance_m: 0.004,
            max_source_points: 0,
            back_face_slack_m: 0.004,
        }
    }
}

/// A target: points with a k-d tree and (for point-to-plane) unit normals.
#[derive(Debug, Clone)]
pub struct IcpTarget {
    /// Target points.
    pub points: Vec<[f32; 3]>,
    /// Unit normals, one per point (empty if unknown).
    pub normals: Vec<[f32; 3]>,
    /// The k-d tree over `points`.
    pub tree: KdTree,
}

impl IcpTarget {
    /// Builds the k-d tree. `normals` may be empty (point-to-point only).
    pub fn new(points: Vec<[f32; 3]>, normals: Vec<[f32; 3]>) -> Self {
        let tree = KdTree::build(&points);
        Self {
            points,
            normals,
            tree,
        }
    }
}

/// The outcome of one ICP run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpResult {
    /// Target-from-source transform.
    pub transform: Isometry3<f64>,
    /// Fraction of the (finite, strided) source points within `inlier_distance_m` of the target.
    pub fitness: f64,
    /// RMS distance of those inliers, metres.
    pub inlier_rmse_m: f64,
    /// Iterations run.
    pub iterations: usize,
    /// Whether the last step was below the convergence thresholds.
    pub converged: bool,
}

/// Runs ICP from `init` (target-from-source).
///
/// `viewpoint_source`, when given, is the sensor position in the source frame: a
/// correspondence is used only if the target normal faces the sensor (a visible surface cannot
/// match a back face), which keeps thin parts (the nut's walls) from sliding onto their far side.
///
/// # Errors
/// [`PerceptionError::TooFewPoints`] for fewer than 3 finite source points or an empty target;
/// [`PerceptionError::InvalidParameter`] for point-to-plane without target normals.
pub fn icp(
    source: &[[f32; 3]],
    target: &IcpTarget,
    init: &Isometry3<f64>,
    params: &IcpParams,
    viewpoint_source: Option<Vector3<f64>>,
) -> Result<IcpResult, PerceptionError> {
    let src: Vec<Vector3<f64>> = source
        .iter()
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .map(|p| crate::util::v64(*p))
        .collect();
    if src.len() < 3 || target.tree.is_empty() {
        return Err(PerceptionError::TooFewPoints {
            stage: "ICP",
            needed: 3,
            got: src.len().min(target.tree.len()),
        });
    }
    let use_normals = params.method == IcpMethod::PointToPlane || viewpoint_source.is_some();
    if use_normals && target.normals.len() != target.points.len() {
        return Err(PerceptionError::InvalidParameter {
            name: "target.normals",
            reason: "point-to-plane ICP and viewpoint checks need one normal per target point"
                .into(),
        });
    }
    let stride = if params.max_source_points > 0 {
        src.len().div_ceil(params.max_source_points).max(1)
    } else {
        1
    };
    // The (strided) points every iteration and the final score use.
    let sample: Vec<Vector3<f64>> = src.iter().step_by(stride).copied().collect();
    let mut t = *init;
    let mut max_d = params.max_correspondence_distance_m;
    let mut converged = false;
    let mut iterations = 0;
    let mut pairs: Vec<(Vector3<f64>, Vector3<f64>, Vector3<f64>)> =
        Vec::with_capacity(src.len() / stride + 1);
    for _ in 0..params.max_iterations {
        iterations += 1;
        let eye = viewpoint_source.map(|v| t * nalgebra::Point3::from(v));
        pairs.clear();
        let mut sq = 0.0;
        let md2 = (max_d * max_d) as f32;
        for p in &sample {
            let pt = t * nalgebra::Point3::from(*p);
            let q32 = [pt.x as f32, pt.y as f32, pt.z as f32];
            let found = target.tree.nearest_within(q32, md2).and_then(|(j, d2)| {
                let Some(e) = eye else { return Some((j, d2)) };
                let faces = |j: usize| {
                    let (p, n) = (target.points[j], target.normals[j]);
                    f64::from(n[0]) * (e.x - f64::from(p[0]))
                        + f64::from(n[1]) * (e.y - f64::from(p[1]))
                        + f64::from(n[2]) * (e.z - f64::from(p[2]))
                        > 0.0
                };
                if faces(j) {
                    return Some((j, d2));
                }
                let d = f64::from(d2).sqrt();
                let reach = d + params.back_face_slack_m;
                let reach2 = ((reach * reach) as f32).min(md2);
                (d <= params.back_face_slack_m)
                    .then(|| target.tree.nearest_within_where(q32, reach2, faces))
                    .flatten()
            });
            if let Some((j, d2)) = found {
                let q = crate::util::v64(target.points[j]);
                let n = if use_normals {
                    crate::util::v64(target.normals[j])
                } else {
                    Vector3::zeros()
                };
                sq += f64::from(d2);
                pairs.push((pt.coords, q, n));
            }
        }
        let needed = if params.method == IcpMethod::PointToPlane {
            6
        } else {
            3
        };
        if pairs.len() < needed {
            break;
        }
        let step = match params.method {
            IcpMethod::PointToPoint => kabsch(&pairs),
            IcpMethod::PointToPlane => point_to_plane_step(&pairs),
        };
        t = step * t;
        let rmse = (sq / pairs.len() as f64).sqrt();
        if params.adaptive_factor > 0.0 {
            max_d =
                (params.adaptive_factor * rmse).clamp(params.min_correspondence_distance_m, max_d);
        }
        if step.translation.vector.norm() < params.convergence_translation_m
            && step.rotation.angle() < params.convergence_rotation_rad
        {
            converged = true;
            break;
        }
    }
    let (fitness, inlier_rmse_m) = score(
        &sample,
        target,
        &t,
        params.inlier_distance_m,
        viewpoint_source,
    );
    Ok(IcpResult {
        transform: t,
        fitness,
        inlier_rmse_m,
        iterations,
        converged,
    })
}

/// The nearest target point to `q` within `max_dist2` (m²) whose normal faces `eye` (target
/// frame; any point when `eye` is `None` or the target has no normals): what [`score`] counts
/// as an inlier, so a point measured a little behind a thin wall's front face (nearer its back
/// face) still counts when it is within the inlier distance of the front face.
pub(crate) fn nearest_facing(
    target: &IcpTarget,
    q: [f32; 3],
    max_dist2: f32,
    eye: Option<&nalgebra::Point3<f64>>,
) -> Option<(usize, f32)> {
    match eye {
        Some(e) if target.normals.len() == target.points.len() => {
            let e = [e.x as f32, e.y as f32, e.z as f32];
            target.tree.nearest_within_where(q, max_dist2, |j| {
                let (p, n) = (target.points[j], target.normals[j]);
                n[0] * (e[0] - p[0]) + n[1] * (e[1] - p[1]) + n[2] * (e[2] - p[2]) > 0.0
            })
        }
        _ => target.tree.nearest_within(q, max_dist2),
    }
}

/// Fitness and inlier RMSE of `source` against `target` under `transform`.
pub(crate) fn score(
    src: &[Vector3<f64>],
    target: &IcpTarget,
    transform: &Isometry3<f64>,
    inlier_distance_m: f64,
    viewpoint_source: Option<Vector3<f64>>,
) -> (f64, f64) {
    let eye = viewpoint_source.map(|v| transform * nalgebra::Point3::from(v));
    let d2max = (inlier_distance_m * inlier_distance_m) as f32;
    let (mut n_in, mut sq) = (0usize, 0.0f64);
    for p in src {
        let pt = transform * nalgebra::Point3::from(*p);
        if let Some((_, d2)) = nearest_facing(
            target,
            [pt.x as f32, pt.y as f32, pt.z as f32],
            d2max,
            eye.as_ref(),
        ) {
            n_in += 1;
            sq += f64::from(d2);
        }
    }
    if n_in == 0 {
        return (0.0, f64::INFINITY);
    }
    (n_in as f64 / src.len() as f64, (sq / n_in as f64).sqrt())
}

/// The rigid transform minimising Σ‖R p + t − q‖² (Kabsch, via SVD).
fn kabsch(pairs: &[(Vector3<f64>, Vector3<f64>, Vector3<f64>)]) -> Isometry3<f64> {
    let n = pairs.len() as f64;
    let cp = pairs.iter().map(|x| x.0).sum::<Vector3<f64>>() / n;
    let cq = pairs.iter().map(|x| x.1).sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for (p, q, _) in pairs {
        h += (p - cp) * (q - cq).transpose();
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Isometry3::identity();
    };
    let mut v = v_t.transpose();
    if (v * u.transpose()).determinant() < 0.0 {
        let mut c = v.column_mut(2);
        c *= -1.0;
    }
    let r = v * u.transpose();
    let rot = UnitQuaternion::from_matrix(&r);
    let t = cq - rot * cp;
    Isometry3::from_parts(Translation3::from(t), rot)
}

/// One Gauss–Newton step of point-to-plane ICP (small-angle linearisation, lightly damped so
/// that symmetric, degenerate directions — a cylinder's spin — stay put).
fn point_to_plane_step(pairs: &[(Vector3<f64>, Vector3<f64>, Vector3<f64>)]) -> Isometry3<f64> {
    let mut a = Matrix6::zeros();
    let mut b = Vector6::zeros();
    for (p, q, n) in pairs {
        let c = p.cross(n);
        let j = Vector6::new(c.x, c.y, c.z, n.x, n.y, n.z);
        let r = (p - q).dot(n);
        a += j * j.transpose();
        b += j * r;
    }
    let damping = 1e-6 * a.trace() / 6.0 + 1e-12;
    for k in 0..6 {
        a[(k, k)] += damping;
    }
    let Some(x) = a.cholesky().map(|c| c.solve(&(-b))) else {
        return Isometry3::identity();
    };
    let rot = UnitQuaternion::from_scaled_axis(Vector3::new(x[0], x[1], x[2]));
    Isometry3::from_parts(Translation3::new(x[3], x[4], x[5]), rot)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ObjectModel;

    /// A box sampled every 2 mm (the source) and its 1 mm sampling as the target.
    fn cube_target() -> (ObjectModel, IcpTarget) {
        let m = ObjectModel::cuboid("b", [0.03, 0.02, 0.015], [0; 3], 0.002);
        let dense = ObjectModel::cuboid("b", [0.03, 0.02, 0.015], [0; 3], 0.001);
        let t = IcpTarget::new(dense.points, dense.normals);
        (m, t)
    }

    #[test]
    fn both_methods_recover_a_moderate_transform() {
        let (m, target) = cube_target();
        // Source = model points seen through the inverse: target-from-source = truth.
        let truth = Isometry3::from_parts(
            Translation3::new(0.004, -0.003, 0.002),
            UnitQuaternion::from_euler_angles(0.08, -0.05, 0.12),
        );
        // Source: the 2 mm grid jittered within each face (±0.9 mm), as a scan samples a surface
        // at no particular phase. (An unjittered grid against a grid target makes point-to-point
        // lock onto the lattice: a fixed point about 1 mm off.)
        let mut rng = crate::util::Rng::new(8);
        let src: Vec<[f32; 3]> = m
            .points
            .iter()
            .zip(&m.normals)
            .map(|(p, n)| {
                let mut p = crate::util::v64(*p);
                for d in 0..3 {
                    if n[d] == 0.0 {
                        p[d] += rng.range(-0.0009, 0.0009);
                    }
                }
                let q = truth.inverse() * nalgebra::Point3::from(p);
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .collect();
        for method in [IcpMethod::PointToPoint, IcpMethod::PointToPlane] {
            // Point-to-point creeps along the faces (small steps), so it may take many iterations.
            let params = IcpParams {
                method,
                max_iterations: 200,
                convergence_translation_m: 1e-7,
                convergence_rotation_rad: 1e-7,
                ..IcpParams::default()
            };
            let r = icp(&src, &target, &Isometry3::identity(), &params, None).unwrap();
            let err = truth.inverse() * r.transform;
            assert!(
                err.translation.vector.norm() < 2e-4,
                "{method:?}: {}",
                err.translation.vector.norm()
            );
            assert!(
                err.rotation.angle() < 2e-3,
                "{method:?}: {}",
                err.rotation.angle()
            );
            assert!(
                r.fitness > 0.99 && r.inlier_rmse_m < 5e-4,
                "{method:?} {r:?}"
            );
        }
    }

    #[test]
    fn depth_noise_through_a_thin_wall_does_not_pull_the_fit_toward_the_camera() {
        // A 3 mm wall (Tool Hang's stand column) seen face-on from +x, its front face measured
        // with 1.5 mm of depth noise: some points land behind the wall's middle, nearer its
        // back face. Dropping those pairs (no slack) leaves the points measured in front and
        // moves the fit toward the camera; pairing them with the front face does not.
        let wall = ObjectModel::cuboid("wall", [0.0015, 0.03, 0.03], [0; 3], 0.001);
        let target = IcpTarget::new(wall.points.clone(), wall.normals.clone());
        let mut rng = crate::util::Rng::new(11);
        let src: Vec<[f32; 3]> = (0..600)
            .map(|_| {
                let (y, z) = (rng.range(-0.028, 0.028), rng.range(-0.028, 0.028));
                [0.0015 + 0.0015 * rng.normal(), y, z].map(|v| v as f32)
            })
            .collect();
        let eye = Some(Vector3::new(1.0, 0.0, 0.0));
        let shift = |slack_m: f64| {
            let params = IcpParams {
                back_face_slack_m: slack_m,
                ..IcpParams::default()
            };
            let r = icp(&src, &target, &Isometry3::identity(), &params, eye).unwrap();
            // Target-from-source: the source moved by +x means the model sits at −x of it.
            -r.transform.translation.vector.x
        };
        let (dropped, paired) = (shift(0.0), shift(0.004));
        assert!(
            paired.abs() < 2e-4,
            "paired with the front face: {paired} m"
        );
        assert!(dropped > 4e-4, "back-face pairs dropped: {dropped} m");
    }

    #[test]
    fn errors_on_degenerate_input() {
        let (_, target) = cube_target();
        assert!(matches!(
            icp(
                &[[0.0; 3]; 2],
                &target,
                &Isometry3::identity(),
                &IcpParams::default(),
                None
            ),
            Err(PerceptionError::TooFewPoints { .. })
        ));
        let no_normals = IcpTarget::new(target.points.clone(), Vec::new());
        assert!(matches!(
            icp(
                &target.points,
                &no_normals,
                &Isometry3::identity(),
                &IcpParams::default(),
                None
            ),
            Err(PerceptionError::InvalidParameter { .. })
        ));
    }
}
