//! Object pose from a cluster: initial guesses from the centroid and principal axes with
//! several yaw hypotheses (so the guess need not be close), coarse ICP on each, fine ICP on the
//! best, and a visibility-aware coverage score.

use std::f64::consts::TAU;

use nalgebra::{
    Isometry3, Matrix2, Matrix3, Point3, Rotation3, SymmetricEigen, Translation3, UnitQuaternion,
    Vector3,
};

use crate::icp::{icp, IcpMethod, IcpParams, IcpTarget};
use crate::kdtree::KdTree;
use crate::model::{ObjectModel, Symmetry};
use crate::plane::Plane;
use crate::PerceptionError;

/// A model ready for pose estimation: the k-d tree and a few derived sizes, built once.
#[derive(Debug, Clone)]
pub struct PreparedModel {
    /// The model.
    pub model: ObjectModel,
    /// Its points as an ICP target.
    pub target: IcpTarget,
    /// The coarse ICP's target: for a model of more than [`COARSE_TARGET_MIN_POINTS`] points,
    /// one point per [`COARSE_TARGET_SPACING_M`] cell and normal octant (opposite faces of a
    /// thin part both stay); otherwise `None` (the coarse ICP uses `target`). A coarse
    /// correspondence search 1–3 cm off a dense model visits many points; a few of them
    /// gives the same alignment (the point-to-plane step uses the target's tangent planes),
    /// and the hypotheses are still scored against the full model.
    pub coarse_target: Option<IcpTarget>,
    /// Lowest z of the model points (the resting face), metres, model frame.
    pub z_min_m: f64,
    /// Largest distance of a model point from the z axis, metres.
    pub radius_xy_m: f64,
    /// Largest distance of a model point from the origin, metres.
    pub radius_m: f64,
    /// Angle of the model's principal horizontal axis from +x, radians.
    pub principal_yaw_rad: f64,
    /// The model's top-down footprint, for the yaw search of upright models without spin
    /// symmetry (`None` for spin-symmetric models).
    pub footprint: Option<Footprint>,
    /// Rotations about the model's z axis (quarter turns) that are not among its symmetries
    /// but map its points onto themselves within [`NEAR_SYMMETRY_MAX_MEAN_M`] on average, or
    /// map at least [`NEAR_SYMMETRY_MIN_FRACTION`] of them within it (the square nut's ring): a
    /// fit and its turn by one of them score alike on fitness (Tool Hang's wrench turned end
    /// for end: its rings are 35 and 30 mm across), so [`refine_pose`] fits both and keeps
    /// the one with the smaller two-way residual ([`two_way_residual`]).
    pub near_symmetries: Vec<UnitQuaternion<f64>>,
    /// Typical distance between neighbouring model points (median over a sample), metres:
    /// sizes the cells of the self-occlusion test ([`unoccluded_points`]).
    pub point_spacing_m: f64,
}

/// See [`PreparedModel::near_symmetries`], metres.
pub const NEAR_SYMMETRY_MAX_MEAN_M: f64 = 0.002;
/// Of several near-symmetries, the best turned fit is refined only if its two-way residual
/// before refining is at most this many times the fit's own ([`refine_pose`]).
pub const NEAR_SYMMETRY_REFINE_RATIO: f64 = 1.5;
/// A quarter turn that maps at least this fraction of the model's points within
/// [`NEAR_SYMMETRY_MAX_MEAN_M`] of the model is a near-symmetry too: the square nut's ring
/// (about three quarters of its surface) is 4-fold, only its handle tells the turns apart,
/// and a fit locked onto the ring at the wrong quarter turn scores as well on fitness.
pub const NEAR_SYMMETRY_MIN_FRACTION: f64 = 0.7;

fn near_symmetries(model: &ObjectModel, target: &IcpTarget) -> Vec<UnitQuaternion<f64>> {
    if model.symmetry.z_fold().is_none() || model.points.is_empty() {
        return Vec::new();
    }
    let stride = model.points.len().div_ceil(400).max(1);
    let mut out = Vec::new();
    for k in 1..4 {
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2 * k as f64);
        let m = *q.to_rotation_matrix().matrix();
        let known = model
            .symmetry
            .rotations
            .iter()
            .any(|r| (r - m).norm() < 1e-6);
        if known {
            continue;
        }
        let (mut sum, mut n, mut onto) = (0.0, 0usize, 0usize);
        for p in model.points.iter().step_by(stride) {
            let w = q * crate::util::v64(*p);
            let (_, d2) = target
                .tree
                .nearest([w.x as f32, w.y as f32, w.z as f32])
                .unwrap_or((0, 0.0));
            let d = f64::from(d2).sqrt();
            sum += d;
            n += 1;
            onto += usize::from(d <= NEAR_SYMMETRY_MAX_MEAN_M);
        }
        let n = n.max(1) as f64;
        if sum / n <= NEAR_SYMMETRY_MAX_MEAN_M || onto as f64 / n >= NEAR_SYMMETRY_MIN_FRACTION {
            out.push(q);
        }
    }
    out
}

/// Two-way truncated residual of a fit (`model_from_world`, the ICP's transform): the mean of
/// min(d, `tau_m`)² from the cluster's points to the model plus the mean from the model's
/// camera-facing points (above the removed band) to the cluster, m². Lower is better. Unlike
/// the fitness (cluster to model only, any distance under the inlier distance counts the
/// same) it sees a model part that sticks out where the cluster has none (the wrench's
/// larger ring at its smaller ring's end).
pub fn two_way_residual(
    cluster: &[[f32; 3]],
    cluster_tree: &KdTree,
    model: &PreparedModel,
    model_from_world: &Isometry3<f64>,
    camera_world: &Vector3<f64>,
    params: &PoseParams,
    tau_m: f64,
) -> f64 {
    let tau2 = tau_m * tau_m;
    let cs = cluster.len().div_ceil(400).max(1);
    let (mut fwd, mut nf) = (0.0, 0usize);
    for q in cluster.iter().step_by(cs) {
        let m = model_from_world * Point3::from(crate::util::v64(*q));
        // Truncated at τ: a search bounded by it gives the same sum, faster.
        let d2 = model
            .target
            .tree
            .nearest_within([m.x as f32, m.y as f32, m.z as f32], tau2 as f32)
            .map_or(tau2, |(_, d2)| f64::from(d2));
        fwd += d2.min(tau2);
        nf += 1;
    }
    let world_from_model = model_from_world.inverse();
    let (mut rev, mut nr) = (0.0, 0usize);
    for w in camera_facing_points(model, &world_from_model, camera_world, params, 800) {
        let d2 = cluster_tree
            .nearest_within([w.x as f32, w.y as f32, w.z as f32], tau2 as f32)
            .map_or(tau2, |(_, d2)| f64::from(d2));
        rev += d2.min(tau2);
        nr += 1;
    }
    fwd / nf.max(1) as f64 + rev / nr.max(1) as f64
}

/// Cell edge of [`Footprint`], metres.
pub const FOOTPRINT_CELL_M: f64 = 0.005;
/// Model points lower than this above the resting face are left out of the footprint (the
/// plane removal takes them away from the cluster), metres.
pub const FOOTPRINT_MIN_HEIGHT_M: f64 = 0.006;

/// A model's top-down footprint on a grid of [`FOOTPRINT_CELL_M`] cells (model x, y): the
/// cells its points (above [`FOOTPRINT_MIN_HEIGHT_M`]) fall in, and the same grown by one cell.
/// [`footprint_yaws`] scores a cluster against it at every yaw: the fraction of the cluster's
/// points inside the grown footprint times the fraction of the footprint they cover. An L, a
/// wrench or a stand with a column off its centre has one clear best yaw there even where
/// its principal axis is a poor guide (an L's is its diagonal, and shifts with what is seen).
#[derive(Debug, Clone)]
pub struct Footprint {
    lo: [f64; 2],
    width: usize,
    height: usize,
    cells: Vec<bool>,
    grown: Vec<bool>,
    /// Per cell: the highest model point over the resting face in it and its neighbours.
    top: Vec<f32>,
    cell_count: usize,
    /// Centroid of the footprint's cells, metres, model frame.
    centroid: [f64; 2],
}

impl Footprint {
    fn new(points: &[[f32; 3]], z_min_m: f64) -> Option<Self> {
        let xy: Vec<[f64; 3]> = points
            .iter()
            .filter(|p| f64::from(p[2]) - z_min_m >= FOOTPRINT_MIN_HEIGHT_M)
            .map(|p| [f64::from(p[0]), f64::from(p[1]), f64::from(p[2]) - z_min_m])
            .collect();
        if xy.is_empty() {
            return None;
        }
        let lo = [
            xy.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min) - 2.0 * FOOTPRINT_CELL_M,
            xy.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min) - 2.0 * FOOTPRINT_CELL_M,
        ];
        let hi = [
            xy.iter().map(|p| p[0]).fold(f64::NEG_INFINITY, f64::max),
            xy.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max),
        ];
        let width = ((hi[0] - lo[0]) / FOOTPRINT_CELL_M) as usize + 3;
        let height = ((hi[1] - lo[1]) / FOOTPRINT_CELL_M) as usize + 3;
        let mut cells = vec![false; width * height];
        let mut own_top = vec![0.0f32; width * height];
        for p in &xy {
            let i = ((p[0] - lo[0]) / FOOTPRINT_CELL_M) as usize;
            let j = ((p[1] - lo[1]) / FOOTPRINT_CELL_M) as usize;
            cells[j * width + i] = true;
            own_top[j * width + i] = own_top[j * width + i].max(p[2] as f32);
        }
        let mut grown = cells.clone();
        let mut top = own_top.clone();
        let (mut sx, mut sy, mut cell_count) = (0.0, 0.0, 0usize);
        for j in 0..height {
            for i in 0..width {
                if !cells[j * width + i] {
                    continue;
                }
                cell_count += 1;
                sx += lo[0] + (i as f64 + 0.5) * FOOTPRINT_CELL_M;
                sy += lo[1] + (j as f64 + 0.5) * FOOTPRINT_CELL_M;
                for dj in j.saturating_sub(1)..=(j + 1).min(height - 1) {
                    for di in i.saturating_sub(1)..=(i + 1).min(width - 1) {
                        grown[dj * width + di] = true;
                        top[dj * width + di] = top[dj * width + di].max(own_top[j * width + i]);
                    }
                }
            }
        }
        Some(Self {
            lo,
            width,
            height,
            cells,
            grown,
            top,
            cell_count,
            centroid: [sx / cell_count as f64, sy / cell_count as f64],
        })
    }

    fn cell(&self, p: [f64; 2]) -> Option<usize> {
        let i = ((p[0] - self.lo[0]) / FOOTPRINT_CELL_M).floor();
        let j = ((p[1] - self.lo[1]) / FOOTPRINT_CELL_M).floor();
        (i >= 0.0 && j >= 0.0 && (i as usize) < self.width && (j as usize) < self.height)
            .then(|| j as usize * self.width + i as usize)
    }
}

/// One yaw of the footprint search: (score, yaw, model origin relative to the centroid).
pub type FootprintYaw = (f64, f64, [f64; 2]);

/// The best yaws of `footprint` for the cluster points `pts` (table-frame x, y relative to
/// the cluster's centroid, and the height over the table; a point counts as inside where the
/// model reaches that high, within a cell, so a column stands where the model's column is): `steps` yaws over `period_rad`, the footprint's centroid put on
/// the cluster's and shifted by up to one cell each way; returns up to `count` (score, yaw,
/// model origin relative to the centroid) at least three steps apart, best first.
pub fn footprint_yaws(
    footprint: &Footprint,
    pts: &[[f64; 3]],
    period_rad: f64,
    steps: usize,
    count: usize,
) -> Vec<FootprintYaw> {
    let fc = footprint.centroid;
    footprint_yaws_placed(footprint, pts, period_rad, steps, count, |yaw| {
        let (s, c) = yaw.sin_cos();
        [-(c * fc[0] - s * fc[1]), -(s * fc[0] + c * fc[1])]
    })
}

/// [`footprint_yaws`] with the model origin (relative to the cluster's centroid) at each yaw
/// from `place` instead of the footprint's centroid on the cluster's: a large model's visible
/// part has its centroid several centimetres off its footprint's (toward the camera), more
/// than the one-cell shifts reach.
pub fn footprint_yaws_placed(
    footprint: &Footprint,
    pts: &[[f64; 3]],
    period_rad: f64,
    steps: usize,
    count: usize,
    place: impl Fn(f64) -> [f64; 2],
) -> Vec<FootprintYaw> {
    if pts.is_empty() || steps == 0 || count == 0 {
        return Vec::new();
    }
    let mut stamp = vec![usize::MAX; footprint.cells.len()];
    let mut eval = 0usize;
    let mut score_at = |yaw: f64, o: [f64; 2]| {
        eval += 1;
        let (s, c) = yaw.sin_cos();
        let (mut inside, mut covered) = (0usize, 0usize);
        for q in pts {
            let (x, y) = (q[0] - o[0], q[1] - o[1]);
            let Some(cell) = footprint.cell([c * x + s * y, -s * x + c * y]) else {
                continue;
            };
            if footprint.grown[cell] && q[2] <= f64::from(footprint.top[cell]) + FOOTPRINT_CELL_M {
                inside += 1;
            }
            if footprint.cells[cell] && stamp[cell] != eval {
                stamp[cell] = eval;
                covered += 1;
            }
        }
        inside as f64 / pts.len() as f64 * (covered as f64 / footprint.cell_count as f64).min(1.0)
    };
    // Every yaw with the model origin where `place` puts it …
    let mut best: Vec<FootprintYaw> = (0..steps)
        .map(|k| {
            let yaw = period_rad * k as f64 / steps as f64;
            let o = place(yaw);
            (score_at(yaw, o), yaw, o)
        })
        .collect();
    let mut order: Vec<usize> = (0..steps).collect();
    order.sort_by(|&a, &b| best[b].0.total_cmp(&best[a].0));
    let mut out: Vec<(usize, FootprintYaw)> = Vec::new();
    for i in order {
        let apart = out.iter().all(|(j, _)| {
            let d = i.abs_diff(*j);
            d.min(steps - d) >= 3
        });
        if apart {
            // … then the best few shifted by up to one cell each way (the visible part's
            // centroid is off the footprint's).
            let (_, yaw, base) = best[i];
            for dx in [-1.0, 0.0, 1.0] {
                for dy in [-1.0, 0.0, 1.0] {
                    let o = [
                        base[0] + dx * FOOTPRINT_CELL_M,
                        base[1] + dy * FOOTPRINT_CELL_M,
                    ];
                    let sc = score_at(yaw, o);
                    if sc > best[i].0 {
                        best[i] = (sc, yaw, o);
                    }
                }
            }
            out.push((i, best[i]));
            if out.len() == count {
                break;
            }
        }
    }
    out.sort_by(|a, b| b.1 .0.total_cmp(&a.1 .0));
    out.into_iter().map(|(_, b)| b).collect()
}

/// Models with more points than this get a thinned coarse ICP target
/// ([`PreparedModel::coarse_target`]): the coffee machine (about 19 000 points at 2.5 mm) does,
/// the nut, pegs, cubes and pod (under 4 000) do not.
pub const COARSE_TARGET_MIN_POINTS: usize = 4000;
/// Cell edge of the thinned coarse target, metres (nearly three times the task models' 2.5 mm
/// spacing: a flat face keeps about one point in eight).
pub const COARSE_TARGET_SPACING_M: f64 = 0.007;

/// One point per `spacing_m` cell and normal octant.
fn thinned(points: &[[f32; 3]], normals: &[[f32; 3]], spacing_m: f64) -> IcpTarget {
    let inv = (1.0 / spacing_m) as f32;
    let mut seen = std::collections::HashSet::new();
    let (mut pts, mut nrm) = (Vec::new(), Vec::new());
    for (p, n) in points.iter().zip(normals) {
        let cell = p.map(|v| (v * inv).floor() as i32);
        let octant =
            u8::from(n[0] >= 0.0) | u8::from(n[1] >= 0.0) << 1 | u8::from(n[2] >= 0.0) << 2;
        if seen.insert((cell, octant)) {
            pts.push(*p);
            nrm.push(*n);
        }
    }
    IcpTarget::new(pts, nrm)
}

impl PreparedModel {
    /// Prepares `model`.
    pub fn new(model: ObjectModel) -> Self {
        let target = IcpTarget::new(model.points.clone(), model.normals.clone());
        let coarse_target = (model.points.len() > COARSE_TARGET_MIN_POINTS
            && model.normals.len() == model.points.len())
        .then(|| thinned(&model.points, &model.normals, COARSE_TARGET_SPACING_M));
        let (lo, _) = model.bounds();
        let pts: Vec<Vector3<f64>> = model.points.iter().map(|p| crate::util::v64(*p)).collect();
        let radius_xy_m = pts.iter().map(|p| p.xy().norm()).fold(0.0, f64::max);
        let radius_m = pts.iter().map(|p| p.norm()).fold(0.0, f64::max);
        // The principal axis of what a camera above the table sees: the upward-facing
        // surface (all points when the model has no normals). Side and bottom faces the
        // camera never sees turn the axis of a flat object away from its cluster's (Tool
        // Hang's lying L-frame, whose grip is a cylinder under one leg, by 20–30°).
        let up: Vec<&Vector3<f64>> = pts
            .iter()
            .zip(&model.normals)
            .filter(|(_, n)| n[2] > 0.5)
            .map(|(p, _)| p)
            .collect();
        let principal_yaw_rad = if up.len() >= 3 {
            principal_yaw(up.iter().map(|p| [p.x, p.y]))
        } else {
            principal_yaw(pts.iter().map(|p| [p.x, p.y]))
        };
        let footprint = model
            .symmetry
            .z_fold()
            .and_then(|_| Footprint::new(&model.points, lo[2]));
        let near_symmetries = near_symmetries(&model, &target);
        let point_spacing_m = point_spacing(&model.points, &target.tree);
        Self {
            point_spacing_m,
            near_symmetries,
            model,
            target,
            coarse_target,
            z_min_m: lo[2],
            radius_xy_m,
            radius_m,
            principal_yaw_rad,
            footprint,
        }
    }
}

/// Median distance from a point to its nearest other point over about 200 of `points`
/// (`tree` built on them), metres; 0 for fewer than 2 points.
fn point_spacing(points: &[[f32; 3]], tree: &KdTree) -> f64 {
    if points.len() < 2 {
        return 0.0;
    }
    let stride = points.len().div_ceil(200).max(1);
    let d: Vec<f64> = (0..points.len())
        .step_by(stride)
        .filter_map(|i| {
            tree.nearest_within_where(points[i], f32::INFINITY, |j| {
                j != i && points[j] != points[i]
            })
            .map(|(_, d2)| f64::from(d2).sqrt())
        })
        .collect();
    crate::util::median(&d).unwrap_or(0.0)
}

/// Angle of the principal axis of 2-D points, radians in (−π/2, π/2].
fn principal_yaw(pts: impl Iterator<Item = [f64; 2]> + Clone) -> f64 {
    let n = pts.clone().count().max(1) as f64;
    let (sx, sy) = pts
        .clone()
        .fold((0.0, 0.0), |a, p| (a.0 + p[0], a.1 + p[1]));
    let (mx, my) = (sx / n, sy / n);
    let mut c = Matrix2::zeros();
    for p in pts {
        let d = nalgebra::Vector2::new(p[0] - mx, p[1] - my);
        c += d * d.transpose();
    }
    let e = SymmetricEigen::new(c);
    let v = e.eigenvectors.column(e.eigenvalues.imax());
    v[1].atan2(v[0])
}

/// Pose-estimation parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseParams {
    /// Objects rest upright on the table (model +z along the table normal): hypotheses vary
    /// only the yaw. Otherwise hypotheses come from the cluster's 3-D principal axes.
    pub upright: bool,
    /// Yaw hypotheses over a full turn (fewer for models with symmetry about z: a cube needs
    /// only a quarter turn, a cylinder one).
    pub yaw_hypotheses: usize,
    /// Yaw hypotheses over a full turn for models whose horizontal radius exceeds
    /// `large_model_radius_m`: the same yaw step moves a large model's far end further, out of
    /// the coarse ICP's reach. 2 (the principal axis both ways): such models get the
    /// footprint search's yaws too ([`footprint_yaws`]), which do better than a finer step
    /// (the coffee machine, radius 0.12 m, locked onto its half-turn from 4 principal-axis
    /// yaws; Tool Hang needed 8 of them, and 16 for its lying frame, before the search).
    pub yaw_hypotheses_large: usize,
    /// See `yaw_hypotheses_large`, metres.
    pub large_model_radius_m: f64,
    /// ICP run on every hypothesis (few iterations, few points).
    pub coarse: IcpParams,
    /// ICP run on the best hypotheses (all points, to convergence).
    pub fine: IcpParams,
    /// The fine ICP runs on the best `refine_top` coarse hypotheses whose coarse score is
    /// within `refine_margin` of the best (scores: fitness discounted by RMSE, 0–1) …
    pub refine_top: usize,
    /// … (see `refine_top`) …
    pub refine_margin: f64,
    /// … and goes on down the ranking, up to `refine_max` hypotheses, while the best fine
    /// fitness is below `good_fitness`.
    pub refine_max: usize,
    /// See `refine_max`.
    pub good_fitness: f64,
    /// Free objects (`upright == false`): the initial centre is pushed away from the camera by
    /// this fraction of the model's radius (the visible points' centroid is biased toward the
    /// camera). Upright objects align the centroid of the model's camera-facing points instead.
    pub center_bias_fraction: f64,
    /// Upright models without spin symmetry: yaws the footprint search ([`footprint_yaws`])
    /// scores over a symmetry period (0: no search) …
    pub footprint_yaw_steps: usize,
    /// … and how many of its best yaws become coarse hypotheses, besides the ones from the
    /// principal axis.
    pub footprint_hypotheses: usize,
    /// Model points within this distance of a cluster point count as seen, metres (coverage).
    pub coverage_distance_m: f64,
    /// Coverage checks at most this many model points (a regular stride).
    pub coverage_max_model_points: usize,
    /// Model points lower than this above the table are not expected to be seen (they were
    /// removed with the plane), metres.
    pub hidden_below_height_m: f64,
}

impl Default for PoseParams {
    fn default() -> Self {
        Self {
            upright: true,
            yaw_hypotheses: 4,
            yaw_hypotheses_large: 2,
            large_model_radius_m: 0.09,
            coarse: IcpParams {
                method: IcpMethod::PointToPlane,
                max_iterations: 12,
                // The fine stage refines what the coarse one converges to: a step under
                // 0.2 mm and 0.1° means the hypothesis has found its basin.
                convergence_translation_m: 2e-4,
                convergence_rotation_rad: 2e-3,
                max_correspondence_distance_m: 0.03,
                min_correspondence_distance_m: 0.006,
                max_source_points: 100,
                ..IcpParams::default()
            },
            fine: IcpParams {
                method: IcpMethod::PointToPlane,
                max_iterations: 15,
                convergence_translation_m: 5e-5,
                convergence_rotation_rad: 5e-5,
                max_correspondence_distance_m: 0.012,
                min_correspondence_distance_m: 0.003,
                max_source_points: 300,
                ..IcpParams::default()
            },
            refine_top: 2,
            refine_margin: 0.1,
            refine_max: 4,
            good_fitness: 0.85,
            center_bias_fraction: 0.4,
            footprint_yaw_steps: 36,
            footprint_hypotheses: 2,
            coverage_distance_m: 0.005,
            coverage_max_model_points: 800,
            hidden_below_height_m: 0.006,
        }
    }
}

/// A pose estimate with its quality figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseEstimate {
    /// World-from-model pose (canonical among the symmetric equivalents: most upright, then
    /// smallest yaw).
    pub world_from_model: Isometry3<f64>,
    /// Fraction of cluster points within the inlier distance of the model.
    pub fitness: f64,
    /// RMS distance of those inliers, metres.
    pub inlier_rmse_m: f64,
    /// Fraction of the model's camera-facing surface (above the removed band) that the cluster
    /// covers: low when the object is occluded or only partly in view.
    pub coverage: f64,
    /// Hypotheses tried.
    pub hypotheses: usize,
    /// Whether the fine ICP converged.
    pub converged: bool,
}

impl PoseEstimate {
    /// A 0–1 figure combining fitness, RMSE (relative to `inlier_distance_m`) and coverage.
    pub fn confidence(&self, inlier_distance_m: f64) -> f64 {
        let rel = self.inlier_rmse_m / inlier_distance_m;
        (self.fitness * self.coverage.min(1.0) / (1.0 + rel * rel)).clamp(0.0, 1.0)
    }
}

/// The hypothesis score: fitness, discounted for a large RMSE.
fn hypothesis_score(fitness: f64, rmse_m: f64, inlier_distance_m: f64) -> f64 {
    fitness * (1.0 - 0.5 * (rmse_m / inlier_distance_m).min(1.0))
}

/// Initial world-from-model guesses for `cluster`.
pub fn initial_hypotheses(
    cluster: &[Vector3<f64>],
    model: &PreparedModel,
    table: &Plane,
    camera_world: &Vector3<f64>,
    params: &PoseParams,
) -> Vec<Isometry3<f64>> {
    let n = cluster.len().max(1) as f64;
    let c = cluster.iter().sum::<Vector3<f64>>() / n;
    let up = table.normal;
    let align = UnitQuaternion::rotation_between(&Vector3::z(), &up)
        .unwrap_or_else(UnitQuaternion::identity);
    // Table-plane axes.
    let ex = align * Vector3::x();
    let ey = align * Vector3::y();
    let fold = model.model.symmetry.z_fold();
    // At least two hypotheses per symmetry period (a square footprint's principal axis is
    // arbitrary), one for a spin-symmetric model.
    let per_turn = if model.radius_xy_m > params.large_model_radius_m {
        params.yaw_hypotheses_large
    } else {
        params.yaw_hypotheses
    };
    let k = match fold {
        None => 1,
        Some(f) => per_turn.div_ceil(f).max(2),
    };
    let period = TAU / fold.unwrap_or(1) as f64;
    let mut out = Vec::new();
    if params.upright {
        let on_table = c - up * (up.dot(&c) + table.offset_m);
        let yaw0 = principal_yaw(cluster.iter().map(|p| [(p - c).dot(&ex), (p - c).dot(&ey)]))
            - model.principal_yaw_rad;
        for i in 0..k {
            let yaw = yaw0 + period * i as f64 / k as f64;
            out.push(place_upright(&c, model, table, camera_world, params, yaw));
        }
        // The footprint search where the principal-axis yaws leave gaps wider than 45° (a
        // cube's or square peg's quarter-turn period is already sampled every 45°).
        let gap_rad = period / k as f64;
        if let Some(fp) = model
            .footprint
            .as_ref()
            .filter(|_| gap_rad > std::f64::consts::FRAC_PI_4 + 1e-9)
        {
            let steps = params
                .footprint_yaw_steps
                .div_ceil(fold.unwrap_or(1).max(1));
            // Models with a thinned coarse target (the coffee machine; Tool Hang's models,
            // tuned on the plain search, have none).
            let large = model.coarse_target.is_some();
            // The covered fraction needs about as many points as the footprint has cells: a
            // large model's (the coffee machine's 2 000) would otherwise be capped near
            // 120 / 2 000 at every yaw and leave the score flat.
            let sample = if large {
                fp.cell_count.clamp(120, 2000)
            } else {
                120
            };
            let stride = cluster.len().div_ceil(sample).max(1);
            let pts2: Vec<[f64; 3]> = cluster
                .iter()
                .step_by(stride)
                .map(|p| {
                    [
                        (p - c).dot(&ex),
                        (p - c).dot(&ey),
                        up.dot(p) + table.offset_m,
                    ]
                })
                .collect();
            let centred = footprint_yaws(fp, &pts2, period, steps, params.footprint_hypotheses);
            let found = if large {
                // Large models: also the visible part's centroid (as for the principal-axis
                // yaws) on the cluster's; the best of both searches, yaws apart.
                // The visible part's centroid moves smoothly with the yaw: computed (from 500
                // model points) at every other yaw of the search and interpolated between.
                let knots = steps.div_ceil(2).max(1);
                let offsets: Vec<[f64; 2]> = (0..knots)
                    .map(|j| {
                        let yaw = period * j as f64 / knots as f64;
                        let rot = align * UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
                        let seen = visible_centroid(
                            model,
                            &rot,
                            &(on_table - up * model.z_min_m),
                            camera_world,
                            params,
                            500,
                        );
                        [-seen.dot(&ex), -seen.dot(&ey)]
                    })
                    .collect();
                let placed = footprint_yaws_placed(
                    fp,
                    &pts2,
                    period,
                    steps,
                    params.footprint_hypotheses,
                    |yaw| {
                        let x = (yaw / period).rem_euclid(1.0) * knots as f64;
                        let j = (x.floor() as usize).min(knots - 1);
                        let (a, b, t) = (offsets[j], offsets[(j + 1) % knots], x - j as f64);
                        [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]
                    },
                );
                let mut all: Vec<FootprintYaw> = placed.into_iter().chain(centred).collect();
                all.sort_by(|a, b| b.0.total_cmp(&a.0));
                let min_apart = 2.5 * period / steps.max(1) as f64;
                let mut kept: Vec<FootprintYaw> = Vec::new();
                for f in all {
                    let apart = kept.iter().all(|k| {
                        let d = (f.1 - k.1).rem_euclid(period);
                        d.min(period - d) >= min_apart
                    });
                    if apart && kept.len() < params.footprint_hypotheses {
                        kept.push(f);
                    }
                }
                kept
            } else {
                centred
            };
            for (_, yaw, o) in found {
                let rot = align * UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
                let center = on_table + ex * o[0] + ey * o[1] + up * (-model.z_min_m);
                out.push(Isometry3::from_parts(Translation3::from(center), rot));
            }
        }
    } else {
        let mut cov = Matrix3::zeros();
        for p in cluster {
            cov += (p - c) * (p - c).transpose();
        }
        let e = SymmetricEigen::new(cov);
        let mut idx = [0usize, 1, 2];
        idx.sort_by(|&a, &b| e.eigenvalues[b].total_cmp(&e.eigenvalues[a]));
        let cluster_axes = Matrix3::from_columns(&[
            e.eigenvectors.column(idx[0]).into_owned(),
            e.eigenvectors.column(idx[1]).into_owned(),
            e.eigenvectors.column(idx[2]).into_owned(),
        ]);
        let mpts: Vec<Vector3<f64>> = model
            .model
            .points
            .iter()
            .map(|p| crate::util::v64(*p))
            .collect();
        let mc = mpts.iter().sum::<Vector3<f64>>() / mpts.len().max(1) as f64;
        let mut mcov = Matrix3::zeros();
        for p in &mpts {
            mcov += (p - mc) * (p - mc).transpose();
        }
        let me = SymmetricEigen::new(mcov);
        let mut midx = [0usize, 1, 2];
        midx.sort_by(|&a, &b| me.eigenvalues[b].total_cmp(&me.eigenvalues[a]));
        let model_axes = Matrix3::from_columns(&[
            me.eigenvectors.column(midx[0]).into_owned(),
            me.eigenvectors.column(midx[1]).into_owned(),
            me.eigenvectors.column(midx[2]).into_owned(),
        ]);
        let view = (c - camera_world)
            .try_normalize(1e-9)
            .unwrap_or_else(Vector3::zeros);
        let center_hint = c + view * params.center_bias_fraction * model.radius_m;
        for signs in [
            [1.0, 1.0, 1.0],
            [-1.0, -1.0, 1.0],
            [-1.0, 1.0, -1.0],
            [1.0, -1.0, -1.0],
        ] {
            let s = Matrix3::from_diagonal(&Vector3::from(signs));
            let mut ca = cluster_axes * s;
            if ca.determinant() * model_axes.determinant() < 0.0 {
                let mut col = ca.column_mut(2);
                col *= -1.0;
            }
            for i in 0..k.min(4) {
                let spin = Rotation3::from_axis_angle(
                    &nalgebra::Unit::new_normalize(ca.column(2).into_owned()),
                    period * i as f64 / k.min(4) as f64,
                );
                let r = spin.matrix() * ca * model_axes.transpose();
                let rot = UnitQuaternion::from_matrix(&r);
                // Place the model's centroid at the biased cluster centroid.
                let t = center_hint - rot * mc;
                out.push(Isometry3::from_parts(Translation3::from(t), rot));
            }
        }
    }
    out
}

/// An upright hypothesis at `yaw` (about the table normal, from the table-aligned frame) for a
/// cluster with centroid `centroid`: the model resting on the table, placed where the centroid
/// of the part the camera would see (rotated model points facing the camera, above the
/// removed table band) lands on the cluster's centroid — the visible points' centroid is
/// biased toward the camera by an amount that depends on the shape and the yaw.
pub(crate) fn place_upright(
    centroid: &Vector3<f64>,
    model: &PreparedModel,
    table: &Plane,
    camera_world: &Vector3<f64>,
    params: &PoseParams,
    yaw: f64,
) -> Isometry3<f64> {
    let up = table.normal;
    let align = UnitQuaternion::rotation_between(&Vector3::z(), &up)
        .unwrap_or_else(UnitQuaternion::identity);
    let on_table = centroid - up * (up.dot(centroid) + table.offset_m);
    let rot = align * UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
    let seen = visible_centroid(
        model,
        &rot,
        &(on_table - up * model.z_min_m),
        camera_world,
        params,
        1000,
    );
    let shift = seen - up * seen.dot(&up);
    let center = on_table - shift + up * (-model.z_min_m);
    Isometry3::from_parts(Translation3::from(center), rot)
}

/// World positions (at `world_from_model`) of the model points that face the camera and lie
/// above the table band the plane removal takes away, from about `max_points` evenly strided
/// model points.
fn camera_facing_points<'a>(
    model: &'a PreparedModel,
    world_from_model: &'a Isometry3<f64>,
    camera_world: &'a Vector3<f64>,
    params: &'a PoseParams,
    max_points: usize,
) -> impl Iterator<Item = Point3<f64>> + 'a {
    camera_facing_points_slant(model, world_from_model, camera_world, params, max_points)
        .map(|(w, _)| w)
}

/// [`camera_facing_points`] with the cosine of the angle between each point's normal and its
/// line of sight.
fn camera_facing_points_slant<'a>(
    model: &'a PreparedModel,
    world_from_model: &'a Isometry3<f64>,
    camera_world: &'a Vector3<f64>,
    params: &'a PoseParams,
    max_points: usize,
) -> impl Iterator<Item = (Point3<f64>, f64)> + 'a {
    let stride = model.model.points.len().div_ceil(max_points).max(1);
    model
        .model
        .points
        .iter()
        .zip(&model.model.normals)
        .step_by(stride)
        .filter_map(move |(p, nrm)| {
            let pv = crate::util::v64(*p);
            if pv.z - model.z_min_m < params.hidden_below_height_m {
                return None;
            }
            let w = world_from_model * Point3::from(pv);
            let to_camera = camera_world - w.coords;
            let cos = (world_from_model.rotation * crate::util::v64(*nrm)).dot(&to_camera)
                / to_camera.norm().max(1e-9);
            (cos > 0.0).then_some((w, cos))
        })
}

/// The model points of [`camera_facing_points`] that no other part of the model hides from
/// the camera: the points are projected through the camera onto cells 2 point spacings across
/// (at the model's distance; the spacing of the strided points), and a point is kept when it
/// is at most 1 + tan θ cells deeper than the nearest point in its cell (θ between its normal
/// and the line of sight: a slanted surface spans that much depth within a cell). The coffee
/// machine's body hides much of its base plate and holder at some yaws: without this the
/// centroid of what the camera sees, which places the hypotheses, was 4–7 cm off there.
pub(crate) fn unoccluded_points(
    model: &PreparedModel,
    world_from_model: &Isometry3<f64>,
    camera_world: &Vector3<f64>,
    params: &PoseParams,
    max_points: usize,
) -> Vec<Point3<f64>> {
    let pts: Vec<(Point3<f64>, f64)> =
        camera_facing_points_slant(model, world_from_model, camera_world, params, max_points)
            .collect();
    let stride = model.model.points.len().div_ceil(max_points.max(1)).max(1);
    let cell_m = 2.0 * model.point_spacing_m * (stride as f64).sqrt();
    let to_model = world_from_model.translation.vector - camera_world;
    let (Some(f), true) = (to_model.try_normalize(1e-9), cell_m > 0.0 && pts.len() > 1) else {
        return pts.into_iter().map(|(w, _)| w).collect();
    };
    let e1 = f
        .cross(&Vector3::z())
        .try_normalize(1e-9)
        .unwrap_or_else(|| f.cross(&Vector3::x()).normalize());
    let e2 = f.cross(&e1);
    let cell = cell_m / to_model.norm();
    let proj: Vec<(f64, f64, f64)> = pts
        .iter()
        .map(|(w, _)| {
            let d = w.coords - camera_world;
            let z = d.dot(&f).max(1e-6);
            (d.dot(&e1) / z / cell, d.dot(&e2) / z / cell, z)
        })
        .collect();
    let (u0, v0) = proj.iter().fold((f64::INFINITY, f64::INFINITY), |a, p| {
        (a.0.min(p.0), a.1.min(p.1))
    });
    let (u1, v1) = proj
        .iter()
        .fold((f64::NEG_INFINITY, f64::NEG_INFINITY), |a, p| {
            (a.0.max(p.0), a.1.max(p.1))
        });
    let w = ((u1 - u0).floor() as usize + 1).min(512);
    let h = ((v1 - v0).floor() as usize + 1).min(512);
    let index = |p: &(f64, f64, f64)| {
        let i = ((p.0 - u0).floor() as usize).min(w - 1);
        let j = ((p.1 - v0).floor() as usize).min(h - 1);
        j * w + i
    };
    let mut nearest = vec![f64::INFINITY; w * h];
    for p in &proj {
        let k = index(p);
        nearest[k] = nearest[k].min(p.2);
    }
    // A surface seen at a slant spans more depth within a cell: tan θ cells more (θ between
    // its normal and the line of sight, counted up to 72°).
    pts.into_iter()
        .zip(&proj)
        .filter(|((_, cos), p)| {
            let tan = (1.0 - cos * cos).max(0.0).sqrt() / cos.max(0.3);
            p.2 <= nearest[index(p)] + cell_m * (1.0 + tan)
        })
        .map(|((w, _), _)| w)
        .collect()
}

/// Mean of the model points (rotated by `rot`, relative to the origin) that face the camera
/// when the model's origin is at `origin_world`, lie above the table band the plane removal
/// takes away and are not hidden by the model itself ([`unoccluded_points`], from about
/// `max_points` model points); the origin when none are.
fn visible_centroid(
    model: &PreparedModel,
    rot: &UnitQuaternion<f64>,
    origin_world: &Vector3<f64>,
    camera_world: &Vector3<f64>,
    params: &PoseParams,
    max_points: usize,
) -> Vector3<f64> {
    let (mut sum, mut n) = (Vector3::zeros(), 0usize);
    let world_from_model = Isometry3::from_parts(Translation3::from(*origin_world), *rot);
    for w in unoccluded_points(model, &world_from_model, camera_world, params, max_points) {
        sum += w.coords - origin_world;
        n += 1;
    }
    if n == 0 {
        Vector3::zeros()
    } else {
        sum / n as f64
    }
}

/// The coarse stage's outcome: every hypothesis after a short ICP, best first.
#[derive(Debug, Clone, PartialEq)]
pub struct CoarseFit {
    /// (score, ICP result) per hypothesis, best score first. The score is the fitness
    /// discounted by the RMSE (0–1).
    pub ranked: Vec<(f64, crate::icp::IcpResult)>,
}

impl CoarseFit {
    /// The best coarse score (0 when there is none).
    pub fn best_score(&self) -> f64 {
        self.ranked.first().map_or(0.0, |c| c.0)
    }
}

fn check_cluster(cluster: &[[f32; 3]]) -> Result<(), PerceptionError> {
    if cluster.len() < 6 {
        return Err(PerceptionError::TooFewPoints {
            stage: "pose estimation",
            needed: 6,
            got: cluster.len(),
        });
    }
    Ok(())
}

/// Coarse stage: builds the hypotheses ([`initial_hypotheses`]) and runs the coarse ICP on each.
///
/// # Errors
/// [`PerceptionError::TooFewPoints`] for fewer than 6 points.
pub fn coarse_fit(
    cluster: &[[f32; 3]],
    model: &PreparedModel,
    table: &Plane,
    camera_world: &Vector3<f64>,
    params: &PoseParams,
) -> Result<CoarseFit, PerceptionError> {
    coarse_fit_with(cluster, model, table, camera_world, params, &[])
}

/// [`coarse_fit`] with `extra` world-from-model hypotheses besides the generated ones (a
/// fixture's nominal pose from the task file): each is tried and ranked like the others, so a
/// wrong one only costs its ICP.
///
/// # Errors
/// As [`coarse_fit`].
pub fn coarse_fit_with(
    cluster: &[[f32; 3]],
    model: &PreparedModel,
    table: &Plane,
    camera_world: &Vector3<f64>,
    params: &PoseParams,
    extra: &[Isometry3<f64>],
) -> Result<CoarseFit, PerceptionError> {
    check_cluster(cluster)?;
    let pts: Vec<Vector3<f64>> = cluster.iter().map(|p| crate::util::v64(*p)).collect();
    let mut hyps: Vec<Isometry3<f64>> = Vec::new();
    // Hypotheses this close to an earlier one (the footprint search often finds the
    // principal-axis yaw again, a fixture's nominal pose is often where it is) would end in
    // its basin: one coarse ICP each is enough.
    for h in initial_hypotheses(&pts, model, table, camera_world, params)
        .into_iter()
        .chain(extra.iter().copied())
    {
        let near = hyps.iter().any(|k| {
            (k.translation.vector - h.translation.vector).norm() <= DUPLICATE_HYPOTHESIS_M
                && model.model.symmetry.rotation_error_rad(
                    k.rotation.to_rotation_matrix().matrix(),
                    h.rotation.to_rotation_matrix().matrix(),
                ) <= DUPLICATE_HYPOTHESIS_RAD
        });
        if !near {
            hyps.push(h);
        }
    }
    // The points ICP scores (finite, strided as `icp` strides them), for rescoring a fit made
    // on the thinned target against the full model.
    let finite: Vec<Vector3<f64>> = pts
        .iter()
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .copied()
        .collect();
    let stride = if params.coarse.max_source_points > 0 {
        finite
            .len()
            .div_ceil(params.coarse.max_source_points)
            .max(1)
    } else {
        1
    };
    let sample: Vec<Vector3<f64>> = finite.into_iter().step_by(stride).collect();
    let mut ranked = Vec::with_capacity(hyps.len());
    for h in &hyps {
        let mut r = icp(
            cluster,
            model.coarse_target.as_ref().unwrap_or(&model.target),
            &h.inverse(),
            &params.coarse,
            Some(*camera_world),
        )?;
        if model.coarse_target.is_some() {
            (r.fitness, r.inlier_rmse_m) = crate::icp::score(
                &sample,
                &model.target,
                &r.transform,
                params.coarse.inlier_distance_m,
                Some(*camera_world),
            );
        }
        ranked.push((
            hypothesis_score(r.fitness, r.inlier_rmse_m, params.coarse.inlier_distance_m),
            r,
        ));
    }
    ranked.sort_by(|a, b| b.0.total_cmp(&a.0));
    Ok(CoarseFit { ranked })
}

/// Fine stage: full ICP from the best coarse hypotheses (`refine_top`, within
/// `refine_margin`), then the canonical pose and the coverage.
///
/// # Errors
/// [`PerceptionError::TooFewPoints`] for fewer than 6 points or no hypothesis.
pub fn refine_pose(
    cluster: &[[f32; 3]],
    model: &PreparedModel,
    coarse: &CoarseFit,
    table: &Plane,
    camera_world: &Vector3<f64>,
    params: &PoseParams,
) -> Result<PoseEstimate, PerceptionError> {
    check_cluster(cluster)?;
    let top_score = coarse.best_score();
    let mut best: Option<(f64, crate::icp::IcpResult)> = None;
    // World-from-model starts already refined: a coarse result in the same basin as one of
    // them (several hypotheses often converge to one pose) would give the same fine fit.
    let mut refined: Vec<Isometry3<f64>> = Vec::new();
    for (score, c) in &coarse.ranked {
        let n = refined.len();
        if n >= params.refine_max.max(1) {
            break;
        }
        let close = *score >= top_score - params.refine_margin;
        let unsatisfied = best.is_none_or(|(_, b)| b.fitness < params.good_fitness);
        if n > 0 && !(close && n < params.refine_top) && !unsatisfied {
            break;
        }
        // The near-symmetry check below refines the best fit turned by each near-symmetry:
        // a start that is a refined one turned so is that basin too.
        let start = c.transform.inverse();
        let seen = refined.iter().any(|t| {
            std::iter::once(UnitQuaternion::identity())
                .chain(model.near_symmetries.iter().copied())
                .any(|q| same_basin(&(t * q), &start, &model.model.symmetry))
        });
        if seen {
            continue;
        }
        refined.push(start);
        let r = icp(
            cluster,
            &model.target,
            &c.transform,
            &params.fine,
            Some(*camera_world),
        )?;
        let s = hypothesis_score(r.fitness, r.inlier_rmse_m, params.fine.inlier_distance_m);
        if best.is_none_or(|(bs, _)| s > bs) {
            best = Some((s, r));
        }
    }
    let Some((_, mut r)) = best else {
        return Err(PerceptionError::TooFewPoints {
            stage: "pose estimation",
            needed: 1,
            got: 0,
        });
    };
    if !model.near_symmetries.is_empty() {
        // The fit turned by each near-symmetry, refined; the smallest two-way residual wins.
        let tree = KdTree::build(cluster);
        let tau = params.fine.inlier_distance_m;
        let mut best_res = two_way_residual(
            cluster,
            &tree,
            model,
            &r.transform,
            camera_world,
            params,
            tau,
        );
        // With several (the nut's three quarter turns, which map its ring exactly onto itself,
        // so a turned fit is aligned but for the handle), only the turn whose residual is the
        // smallest before refining is refined, and only if that residual is within
        // `NEAR_SYMMETRY_REFINE_RATIO` of the fit's own: a handle seen where the fit has none
        // costs the turn far more.
        let turned = |s: &UnitQuaternion<f64>| {
            Isometry3::from_parts(Translation3::identity(), s.inverse()) * r.transform
        };
        let candidates: Vec<Isometry3<f64>> = if model.near_symmetries.len() == 1 {
            vec![turned(&model.near_symmetries[0])]
        } else {
            model
                .near_symmetries
                .iter()
                .map(|s| {
                    let t = turned(s);
                    let res =
                        two_way_residual(cluster, &tree, model, &t, camera_world, params, tau);
                    (res, t)
                })
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .filter(|(res, _)| *res <= NEAR_SYMMETRY_REFINE_RATIO * best_res)
                .map(|(_, t)| t)
                .into_iter()
                .collect()
        };
        for init in candidates {
            let alt = icp(
                cluster,
                &model.target,
                &init,
                &params.fine,
                Some(*camera_world),
            )?;
            let res = two_way_residual(
                cluster,
                &tree,
                model,
                &alt.transform,
                camera_world,
                params,
                tau,
            );
            if res < best_res {
                (best_res, r) = (res, alt);
            }
        }
    }
    let world_from_model =
        canonical_pose(&r.transform.inverse(), &model.model.symmetry, &table.normal);
    let coverage = coverage(
        cluster,
        &model.model,
        &world_from_model,
        table,
        camera_world,
        params,
    );
    Ok(PoseEstimate {
        world_from_model,
        fitness: r.fitness,
        inlier_rmse_m: r.inlier_rmse_m,
        coverage,
        hypotheses: coarse.ranked.len(),
        converged: r.converged,
    })
}

/// Hypotheses this close to an earlier one get no coarse ICP of their own ([`coarse_fit_with`]):
/// metres (the coarse ICP's final correspondence distance) …
pub const DUPLICATE_HYPOTHESIS_M: f64 = 0.006;
/// … and radians (5°, half the footprint search's yaw step).
pub const DUPLICATE_HYPOTHESIS_RAD: f64 = 0.087;

/// Coarse results this close (world-from-model, symmetry-aware; or one of them turned by a
/// near-symmetry of the model) are one basin to the fine stage: metres …
pub const SAME_BASIN_TRANSLATION_M: f64 = 0.003;
/// … and radians (3°).
pub const SAME_BASIN_ROTATION_RAD: f64 = 0.052;

fn same_basin(a: &Isometry3<f64>, b: &Isometry3<f64>, symmetry: &Symmetry) -> bool {
    (a.translation.vector - b.translation.vector).norm() <= SAME_BASIN_TRANSLATION_M
        && symmetry.rotation_error_rad(
            a.rotation.to_rotation_matrix().matrix(),
            b.rotation.to_rotation_matrix().matrix(),
        ) <= SAME_BASIN_ROTATION_RAD
}

/// Estimates the pose of `model` from its cluster (world-frame points): [`coarse_fit`] then
/// [`refine_pose`].
///
/// # Errors
/// [`PerceptionError::TooFewPoints`] for fewer than 6 points.
pub fn estimate_pose(
    cluster: &[[f32; 3]],
    model: &PreparedModel,
    table: &Plane,
    camera_world: &Vector3<f64>,
    params: &PoseParams,
) -> Result<PoseEstimate, PerceptionError> {
    let coarse = coarse_fit(cluster, model, table, camera_world, params)?;
    refine_pose(cluster, model, &coarse, table, camera_world, params)
}

/// Among `pose · S` for the symmetry rotations S, the one whose +z is most aligned with `up`,
/// then the one with the smallest rotation angle (so a cube is reported upright with |yaw| ≤ 45°).
pub fn canonical_pose(
    pose: &Isometry3<f64>,
    symmetry: &Symmetry,
    up: &Vector3<f64>,
) -> Isometry3<f64> {
    let r = pose.rotation.to_rotation_matrix();
    let mut best = (f64::NEG_INFINITY, f64::INFINITY, *pose);
    for s in &symmetry.rotations {
        let rs = r.matrix() * s;
        let upness = (rs * Vector3::z()).dot(up);
        let rot = UnitQuaternion::from_matrix(&rs);
        let angle = rot.angle();
        let better = upness > best.0 + 1e-6 || ((upness - best.0).abs() <= 1e-6 && angle < best.1);
        if better {
            best = (upness, angle, Isometry3::from_parts(pose.translation, rot));
        }
    }
    best.2
}

/// Fraction of the model's camera-facing points (above the removed table band) that have a
/// cluster point within `coverage_distance_m`.
fn coverage(
    cluster: &[[f32; 3]],
    model: &ObjectModel,
    pose: &Isometry3<f64>,
    table: &Plane,
    camera_world: &Vector3<f64>,
    params: &PoseParams,
) -> f64 {
    let tree = KdTree::build(cluster);
    let d2 = (params.coverage_distance_m * params.coverage_distance_m) as f32;
    let (mut expected, mut seen) = (0usize, 0usize);
    let stride = model
        .points
        .len()
        .div_ceil(params.coverage_max_model_points.max(1))
        .max(1);
    for (p, n) in model.points.iter().zip(&model.normals).step_by(stride) {
        let pw = pose * Point3::from(crate::util::v64(*p));
        let nw = pose.rotation * crate::util::v64(*n);
        let to_cam = camera_world - pw.coords;
        if nw.dot(&to_cam) <= 0.1 * to_cam.norm() {
            continue;
        }
        let pw32 = [pw.x as f32, pw.y as f32, pw.z as f32];
        if table.signed_distance(pw32) < params.hidden_below_height_m {
            continue;
        }
        expected += 1;
        if tree.nearest_within(pw32, d2).is_some() {
            seen += 1;
        }
    }
    if expected == 0 {
        0.0
    } else {
        seen as f64 / expected as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::pose_xyz_yaw;

    /// Camera-facing model points (a crude visibility model: normal toward the camera) in the
    /// world, with a little noise.
    fn visible_points(
        model: &ObjectModel,
        pose: &Isometry3<f64>,
        cam: &Vector3<f64>,
        seed: u64,
    ) -> Vec<[f32; 3]> {
        let mut rng = crate::util::Rng::new(seed);
        model
            .points
            .iter()
            .zip(&model.normals)
            .filter_map(|(p, n)| {
                let pw = pose * Point3::from(crate::util::v64(*p));
                let nw = pose.rotation * crate::util::v64(*n);
                (nw.dot(&(cam - pw.coords)) > 0.2 * (cam - pw.coords).norm() && pw.z > 0.806).then(
                    || {
                        [
                            pw.x + 0.0005 * rng.normal(),
                            pw.y + 0.0005 * rng.normal(),
                            pw.z + 0.0005 * rng.normal(),
                        ]
                        .map(|v| v as f32)
                    },
                )
            })
            .collect()
    }

    #[test]
    fn recovers_the_nut_from_any_yaw() {
        let nut = PreparedModel::new(ObjectModel::square_nut("nut", [0; 3], true, 0.002));
        let table = Plane::from_point_normal(Vector3::new(0.0, 0.0, 0.8), Vector3::z());
        let cam = Vector3::new(0.6, 0.0, 1.4);
        for (i, yaw) in [0.3, 1.9, 3.5, 5.2, -2.8].into_iter().enumerate() {
            let truth = pose_xyz_yaw([-0.1, 0.15, 0.81], yaw);
            let cluster = visible_points(&nut.model, &truth, &cam, i as u64);
            let est = estimate_pose(&cluster, &nut, &table, &cam, &PoseParams::default()).unwrap();
            let dt = (est.world_from_model.translation.vector - truth.translation.vector).norm();
            let dr = nut.model.symmetry.rotation_error_rad(
                est.world_from_model.rotation.to_rotation_matrix().matrix(),
                truth.rotation.to_rotation_matrix().matrix(),
            );
            assert!(dt < 0.002 && dr < 0.03, "yaw {yaw}: {dt} m, {dr} rad");
            assert!(est.fitness > 0.95 && est.coverage > 0.6, "{est:?}");
        }
    }

    #[test]
    fn large_models_get_a_thinned_coarse_target_with_both_faces_of_thin_parts() {
        // A 10 x 10 cm plate 3 mm thick sampled at 1 mm: both big faces share every 7 mm cell.
        let mut plate = ObjectModel::cuboid("plate", [0.05, 0.05, 0.0015], [0; 3], 0.001);
        assert!(plate.points.len() > COARSE_TARGET_MIN_POINTS);
        // Faces at z = 2 and 5 mm: in the same 7 mm cells.
        for p in &mut plate.points {
            p[2] += 0.0035;
        }
        let prepared = PreparedModel::new(plate.clone());
        let coarse = prepared.coarse_target.as_ref().expect("a thinned target");
        assert!(
            coarse.points.len() * 10 < plate.points.len(),
            "{}",
            coarse.points.len()
        );
        let up = coarse.normals.iter().filter(|n| n[2] > 0.9).count();
        let down = coarse.normals.iter().filter(|n| n[2] < -0.9).count();
        // Each face keeps about one point per cell (15 x 15 cells): without the octant in the
        // key the faces would share those cells.
        assert!(up >= 200 && down >= 200, "{up} {down}");
        // A small model keeps its full target for the coarse stage.
        let cube = ObjectModel::cuboid("cube", [0.02; 3], [0; 3], 0.0025);
        assert!(cube.points.len() <= COARSE_TARGET_MIN_POINTS);
        assert!(PreparedModel::new(cube).coarse_target.is_none());
    }

    #[test]
    fn free_orientation_from_a_far_guess() {
        // A box lying on its side, tilted: upright = false uses the 3-D principal axes.
        let model = PreparedModel::new(ObjectModel::cuboid("b", [0.04, 0.02, 0.01], [0; 3], 0.002));
        let table = Plane::from_point_normal(Vector3::new(0.0, 0.0, 0.0), Vector3::z());
        let cam = Vector3::new(0.5, 0.2, 0.6);
        let truth = Isometry3::from_parts(
            Translation3::new(0.05, -0.02, 0.1),
            UnitQuaternion::from_euler_angles(0.9, -0.4, 2.2),
        );
        let mut rng = crate::util::Rng::new(3);
        let cluster: Vec<[f32; 3]> = model
            .model
            .points
            .iter()
            .zip(&model.model.normals)
            .filter_map(|(p, n)| {
                let pw = truth * Point3::from(crate::util::v64(*p));
                ((truth.rotation * crate::util::v64(*n)).dot(&(cam - pw.coords)) > 0.0)
                    .then(|| [pw.x + 0.0003 * rng.normal(), pw.y, pw.z].map(|v| v as f32))
            })
            .collect();
        let params = PoseParams {
            upright: false,
            hidden_below_height_m: -1.0,
            ..PoseParams::default()
        };
        let est = estimate_pose(&cluster, &model, &table, &cam, &params).unwrap();
        let dt = (est.world_from_model.translation.vector - truth.translation.vector).norm();
        let dr = model.model.symmetry.rotation_error_rad(
            est.world_from_model.rotation.to_rotation_matrix().matrix(),
            truth.rotation.to_rotation_matrix().matrix(),
        );
        assert!(dt < 0.002 && dr < 0.03, "{dt} m, {dr} rad");
    }

    #[test]
    fn the_nut_ring_quarter_turns_are_near_symmetries_and_the_ring_alone_has_none() {
        // With its handle the nut has 2 symmetries; its quarter turns map the ring (about three
        // quarters of the points) onto itself, so they are checked after the fine fit.
        let nut = PreparedModel::new(ObjectModel::square_nut("nut", [0; 3], true, 0.0025));
        assert_eq!(nut.model.symmetry.rotations.len(), 2);
        assert_eq!(nut.near_symmetries.len(), 3);
        // The ring alone: its quarter turns are symmetries, nothing is left to check.
        let ring = PreparedModel::new(ObjectModel::square_nut("ring", [0; 3], false, 0.0025));
        assert!(ring.near_symmetries.is_empty());
        // A 4 x 2 cm box's quarter turn maps well under 70 % of it onto itself.
        let slab = PreparedModel::new(ObjectModel::cuboid(
            "slab",
            [0.04, 0.02, 0.01],
            [0; 3],
            0.0025,
        ));
        assert!(slab.near_symmetries.is_empty());
    }

    #[test]
    fn points_behind_a_column_are_not_counted_as_seen() {
        // A 20 cm plate with a 13 cm tall column across its middle, seen from 1 m in front
        // (+x) and 65 cm above it (the simulator's camera): the plate behind the column faces
        // the camera but is hidden.
        use crate::model::{Part, Shape};
        let parts = vec![
            Part::at(
                Shape::Box {
                    half_extents_m: [0.1, 0.1, 0.005],
                },
                [0.0, 0.0, 0.005],
            ),
            Part::at(
                Shape::Box {
                    half_extents_m: [0.02, 0.1, 0.06],
                },
                [0.0, 0.0, 0.07],
            ),
        ];
        let model = PreparedModel::new(ObjectModel::from_parts(
            "m",
            "test",
            parts,
            [0; 3],
            Symmetry::none(),
            0.0025,
        ));
        assert!((model.point_spacing_m - 0.0025).abs() < 0.001);
        let pose = Isometry3::translation(0.0, 0.0, 0.8);
        let cam = Vector3::new(1.0, 0.0, 1.45);
        let params = PoseParams {
            hidden_below_height_m: 0.0,
            ..PoseParams::default()
        };
        let plate_top = |w: &Point3<f64>, far: bool| {
            (w.z - 0.81).abs() < 1e-3 && if far { w.x < -0.03 } else { w.x > 0.03 }
        };
        let facing: Vec<Point3<f64>> =
            camera_facing_points(&model, &pose, &cam, &params, 4000).collect();
        let seen = unoccluded_points(&model, &pose, &cam, &params, 4000);
        let count = |v: &[Point3<f64>], far| v.iter().filter(|w| plate_top(w, far)).count();
        assert!(count(&facing, true) > 300, "{}", count(&facing, true));
        assert_eq!(count(&seen, true), 0);
        assert_eq!(count(&seen, false), count(&facing, false));
        // The column's front face stays.
        let front = |v: &[Point3<f64>]| v.iter().filter(|w| (w.x - 0.02).abs() < 1e-3).count();
        assert_eq!(front(&seen), front(&facing));
    }

    fn tool_hang_model(name: &str) -> PreparedModel {
        let task = hitl_core::task::builtin("tool_hang").unwrap().unwrap();
        let models = crate::task::default_task_models(&task).unwrap();
        let o = models.objects.iter().find(|o| o.name == name).unwrap();
        PreparedModel::new(o.model.clone())
    }

    fn resting(model: &PreparedModel, x: f64, y: f64, yaw: f64) -> Isometry3<f64> {
        pose_xyz_yaw([x, y, 0.8 - model.z_min_m], yaw)
    }

    #[test]
    fn the_footprint_search_finds_the_yaw_of_a_lying_l() {
        let frame = tool_hang_model("frame");
        let fp = frame
            .footprint
            .as_ref()
            .expect("no spin symmetry: a footprint");
        let cam = Vector3::new(0.9, 0.0, 1.5);
        for (i, yaw) in [-1.1, -0.9, 0.4, 2.5].into_iter().enumerate() {
            let truth = resting(&frame, -0.05, -0.24, yaw);
            let cluster = visible_points(&frame.model, &truth, &cam, i as u64);
            let n = cluster.len() as f64;
            let c = cluster
                .iter()
                .map(|p| crate::util::v64(*p))
                .sum::<Vector3<f64>>()
                / n;
            let pts: Vec<[f64; 3]> = cluster
                .iter()
                .map(|p| {
                    [
                        f64::from(p[0]) - c.x,
                        f64::from(p[1]) - c.y,
                        f64::from(p[2]) - 0.8,
                    ]
                })
                .collect();
            let best = footprint_yaws(fp, &pts, TAU, 36, 2);
            let err = |a: f64| {
                (a - yaw + 3.0 * std::f64::consts::PI).rem_euclid(TAU) - std::f64::consts::PI
            };
            assert!(err(best[0].1).abs() < 0.1, "yaw {yaw}: best {:?}", best);
            // The origin it proposes is within a cell or two of the truth.
            let o = Vector3::new(c.x + best[0].2[0], c.y + best[0].2[1], 0.0);
            let t = truth.translation.vector;
            assert!(
                (o.xy() - t.xy()).norm() < 0.012,
                "yaw {yaw}: {o:?} vs {t:?}"
            );
            // And the whole estimate is within L1.
            let table = Plane::from_point_normal(Vector3::new(0.0, 0.0, 0.8), Vector3::z());
            let est =
                estimate_pose(&cluster, &frame, &table, &cam, &PoseParams::default()).unwrap();
            let dt = (est.world_from_model.translation.vector - t).norm();
            let dr = frame.model.symmetry.rotation_error_rad(
                est.world_from_model.rotation.to_rotation_matrix().matrix(),
                truth.rotation.to_rotation_matrix().matrix(),
            );
            assert!(
                dt < 0.005 && dr < 5f64.to_radians(),
                "yaw {yaw}: {dt} m, {dr} rad"
            );
        }
    }

    #[test]
    fn the_wrench_turned_end_for_end_is_told_apart_by_its_rings() {
        let tool = tool_hang_model("tool");
        // Its half-turn about z maps the handle onto itself and the rings nearly so.
        assert_eq!(tool.near_symmetries.len(), 1, "{:?}", tool.near_symmetries);
        let half = tool.near_symmetries[0];
        assert!((half.angle() - std::f64::consts::PI).abs() < 1e-9);
        // A symmetric model has none beyond its symmetries.
        let cube = PreparedModel::new(ObjectModel::cube("c", 0.02, [0; 3], 0.0025));
        assert!(cube.near_symmetries.is_empty());
        let table = Plane::from_point_normal(Vector3::new(0.0, 0.0, 0.8), Vector3::z());
        let cam = Vector3::new(0.9, 0.0, 1.5);
        let params = PoseParams::default();
        for (i, yaw) in [-1.9, 0.7].into_iter().enumerate() {
            let truth = resting(&tool, 0.04, -0.2, yaw);
            let cluster = visible_points(&tool.model, &truth, &cam, 10 + i as u64);
            let tree = KdTree::build(&cluster);
            let turned = truth * Isometry3::from_parts(Translation3::identity(), half);
            let right = two_way_residual(
                &cluster,
                &tree,
                &tool,
                &truth.inverse(),
                &cam,
                &params,
                0.004,
            );
            let wrong = two_way_residual(
                &cluster,
                &tree,
                &tool,
                &turned.inverse(),
                &cam,
                &params,
                0.004,
            );
            assert!(right < 0.8 * wrong, "yaw {yaw}: {right} vs {wrong}");
            // The fine stage started from the turned pose alone ends at the true one.
            let start = icp(
                &cluster,
                &tool.target,
                &turned.inverse(),
                &params.fine,
                Some(cam),
            )
            .unwrap();
            let coarse = CoarseFit {
                ranked: vec![(1.0, start)],
            };
            let est = refine_pose(&cluster, &tool, &coarse, &table, &cam, &params).unwrap();
            let dr = tool.model.symmetry.rotation_error_rad(
                est.world_from_model.rotation.to_rotation_matrix().matrix(),
                truth.rotation.to_rotation_matrix().matrix(),
            );
            assert!(dr < 5f64.to_radians(), "yaw {yaw}: {dr} rad");
        }
    }
}
