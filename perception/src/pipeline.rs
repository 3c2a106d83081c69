//! The whole pipeline: decode + crop → RANSAC table plane → plane and workspace removal → voxel grid →
//! DBSCAN → colour statistics → gated association (colour, size, then ICP fit; Hungarian) →
//! pose per object, with per-stage timings.
//!
//! The plane is fitted on the full-resolution crop (RANSAC scores on a random sample, so it
//! costs the same whatever the cloud size) and the voxel grid runs only on what is left above
//! the table: downsampling the whole table first would cost more than everything else together.

use std::time::Instant;

use nalgebra::{Isometry3, Vector3};

use crate::cloud::CloudLayout;
use crate::color::ColorStats;
use crate::dbscan::{dbscan, DbscanParams};
use crate::model::ObjectModel;
use crate::plane::{fit_plane_ransac, remove_plane, PlaneFit, PlaneParams, PlanePrior};
use crate::pose::{
    coarse_fit_with, refine_pose, CoarseFit, PoseEstimate, PoseParams, PreparedModel,
};
use crate::voxel::{voxel_downsample, voxel_downsample_by_class, voxel_downsample_by_color};
use crate::workspace::{crop_pointcloud2_to_world, crop_to_world, Workspace};
use crate::{Cloud, PerceptionError};

/// What is known about the table in advance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TablePrior {
    /// Height of the table top, metres, world frame.
    pub top_z_m: f64,
    /// Centre of the table top (x, y), metres, world frame.
    pub center_xy_m: [f64; 2],
    /// Size of the table top (x, y), metres.
    pub size_xy_m: [f64; 2],
}

/// Which points may share a voxel of the object grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VoxelColors {
    /// Any: one voxel per cell, colours averaged ([`voxel_downsample`]).
    Mixed,
    /// Points in the same rg-chromaticity bin of this step ([`voxel_downsample_by_color`]).
    /// Noisy colours spread an object over neighbouring bins (more voxels, slower DBSCAN).
    Bins(f64),
    /// Points nearest the same model colour ([`voxel_downsample_by_class`] with the models'
    /// chromaticities): touching objects of different colours keep their own voxels, so no
    /// voxel of averaged colour bridges them in the colour-aware DBSCAN (Three Piece
    /// Assembly's base and piece 2), and one object's colour noise stays in one class.
    ModelClasses,
}

/// Pipeline parameters (defaults tuned for a 640×480 depth camera about 1 m from a tabletop).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PipelineParams {
    /// The workspace box starts this far under the table top, metres.
    pub workspace_below_m: f64,
    /// … and ends this far above it, metres.
    pub workspace_above_m: f64,
    /// … and is this much smaller than the table on each side, metres.
    pub workspace_edge_margin_m: f64,
    /// RANSAC settings (the prior is filled in from the table prior).
    pub plane: PlaneParams,
    /// Largest tilt of the table from horizontal, radians.
    pub plane_max_angle_rad: f64,
    /// Largest error of the table height prior, metres.
    pub plane_max_height_error_m: f64,
    /// Points less than this above the fitted plane are table, metres.
    pub object_min_height_m: f64,
    /// Voxel edge for the object points, metres.
    pub voxel_size_m: f64,
    /// Which points may share a voxel (see [`VoxelColors`]).
    pub voxel_colors: VoxelColors,
    /// Clustering.
    pub dbscan: DbscanParams,
    /// Largest rg-chromaticity distance between a cluster and a model colour.
    pub color_gate: f64,
    /// A cluster may extend at most this factor times the model's radius from its centroid.
    pub max_extent_ratio: f64,
    /// Clusters whose closest points are at most this far apart are joined into one when a
    /// model's colour gate takes both and the joined points still fit within that model's
    /// diameter (plus two voxels): a thin part seen through a gap (Tool Hang's lying frame,
    /// its rod partly hidden behind the wrench) is one object, not a small one and an
    /// unclaimed fragment. `0` disables it, metres.
    pub merge_gap_m: f64,
    /// A cluster whose height span over the table exceeds twice the model's height (upright
    /// models; its diameter otherwise) by more than this is not fitted with that model, and
    /// clusters are joined ([`PipelineParams::merge_gap_m`]) only while the span stays
    /// within the model's height plus this, metres.
    pub max_span_margin_m: f64,
    /// A (cluster, model) pair whose coarse ICP score trails the cluster's best pair, or the
    /// model's best pair (the same model on another cluster), by more than this (scores 0–1)
    /// gets no fine ICP and cannot be assigned: a part of an object that DBSCAN split off (the
    /// coffee machine's open lid) is not fitted with the whole object's model again.
    pub association_coarse_margin: f64,
    /// Pose estimation.
    pub pose: PoseParams,
    /// An estimate whose lowest point floats more than this above the table, with no point of
    /// another cluster (or noise) under it, is rejected: objects rest on the table or on
    /// something. `None` disables the check (e.g. to track objects held in the air), metres.
    pub support_gap_m: Option<f64>,
    /// Below this fitness the pose is withheld (status `Rejected`).
    pub min_fitness: f64,
    /// Below this coverage the pose is flagged `Occluded`.
    pub min_coverage: f64,
    /// Two touching objects of nearly one colour are one cluster (Tool Hang's moved stand
    /// and the lying frame): a model left without a cluster is fitted to the points of a
    /// cluster assigned to another model that lie farther than this from that model's fit
    /// (at least `dbscan.min_cluster_size` of them, within this model's gates), and kept
    /// only with a fit of at least `min_fitness` and `min_coverage`. `0` disables it, metres.
    pub shared_cluster_residual_m: f64,
}

impl Default for PipelineParams {
    fn default() -> Self {
        Self {
            workspace_below_m: 0.03,
            workspace_above_m: 0.30,
            workspace_edge_margin_m: 0.01,
            plane: PlaneParams::default(),
            plane_max_angle_rad: 10f64.to_radians(),
            plane_max_height_error_m: 0.03,
            object_min_height_m: 0.005,
            voxel_size_m: 0.004,
            voxel_colors: VoxelColors::ModelClasses,
            dbscan: DbscanParams::default(),
            color_gate: 0.08,
            max_extent_ratio: 1.5,
            merge_gap_m: 0.03,
            max_span_margin_m: 0.02,
            association_coarse_margin: 0.15,
            pose: PoseParams::default(),
            support_gap_m: Some(0.015),
            min_fitness: 0.75,
            min_coverage: 0.3,
            shared_cluster_residual_m: 0.008,
        }
    }
}

/// What became of an object model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectStatus {
    /// Found, with a pose that fits well.
    Detected,
    /// Found, but only part of its visible surface is in the cloud: the pose is given and
    /// flagged (low confidence).
    Occluded,
    /// A cluster matched by colour, but the model does not fit it well enough (low fitness):
    /// no pose.
    Rejected,
    /// No cluster matched: no pose.
    Missing,
}

/// The result for one object model.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectEstimate {
    /// The model id.
    pub model_id: String,
    /// What became of it.
    pub status: ObjectStatus,
    /// World-from-model pose (`Detected` and `Occluded` only).
    pub world_from_model: Option<Isometry3<f64>>,
    /// ICP fit and coverage (absent for `Missing`).
    pub fit: Option<PoseEstimate>,
    /// 0–1, see [`PoseEstimate::confidence`]; 0 without a pose.
    pub confidence: f64,
    /// Index of the matched cluster in [`Estimate::clusters`].
    pub cluster: Option<usize>,
    /// rg-chromaticity distance between the cluster and the model colour.
    pub color_distance: Option<f64>,
}

/// One cluster above the table.
#[derive(Debug, Clone, PartialEq)]
pub struct ClusterInfo {
    /// Points (voxels) in the cluster.
    pub points: usize,
    /// Centroid, world frame, metres.
    pub centroid_world_m: [f64; 3],
    /// Colour statistics.
    pub color: ColorStats,
    /// The model it was assigned to, `None` if unmatched (an unknown object or clutter).
    pub model_id: Option<String>,
}

/// Milliseconds spent in each stage.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct StageTimes {
    /// Input: decoding the PointCloud2 buffer (when given one), transforming to the world frame
    /// and cropping to the workspace, in one fused pass.
    pub input_ms: f64,
    /// RANSAC plane fit and refinement.
    pub plane_ms: f64,
    /// Plane removal.
    pub segment_ms: f64,
    /// Voxel downsampling of the object points.
    pub voxel_ms: f64,
    /// DBSCAN.
    pub cluster_ms: f64,
    /// Colour statistics and gating.
    pub color_ms: f64,
    /// ICP (all hypotheses and candidate pairs) and assignment.
    pub pose_ms: f64,
    /// Everything.
    pub total_ms: f64,
}

/// Stage times by the wall clock and by this thread's CPU clock. They differ when the machine
/// is loaded (the thread waits for a core); the CPU figure is what the stage costs on one core.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct StageTimings {
    /// Wall-clock milliseconds.
    pub wall: StageTimes,
    /// Thread CPU milliseconds.
    pub cpu: StageTimes,
}

impl StageTimings {
    fn set(&mut self, field: impl Fn(&mut StageTimes) -> &mut f64, (wall, cpu): (f64, f64)) {
        *field(&mut self.wall) = wall;
        *field(&mut self.cpu) = cpu;
    }
}

/// A point in time on both clocks.
#[derive(Clone, Copy)]
struct Stamp {
    wall: Instant,
    cpu_ns: i128,
}

impl Stamp {
    fn now() -> Self {
        let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
        Self {
            wall: Instant::now(),
            cpu_ns: i128::from(t.tv_sec) * 1_000_000_000 + i128::from(t.tv_nsec),
        }
    }

    /// (wall ms, cpu ms) since `self`.
    fn elapsed(&self) -> (f64, f64) {
        let now = Self::now();
        (
            now.wall.duration_since(self.wall).as_secs_f64() * 1e3,
            (now.cpu_ns - self.cpu_ns) as f64 * 1e-6,
        )
    }
}

/// How many points each stage kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct StageCounts {
    /// Input points (including NaN).
    pub input: usize,
    /// Inside the workspace box.
    pub cropped: usize,
    /// Above the table plane.
    pub above_table: usize,
    /// After the voxel grid.
    pub voxels: usize,
    /// Clusters found.
    pub clusters: usize,
    /// (Cluster, model) pairs that passed the colour and size gates (ICP runs).
    pub candidate_pairs: usize,
}

/// The pipeline's output.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Point counts per stage.
    pub counts: StageCounts,
    /// One entry per model, in the order of the models given to [`Pipeline::new`].
    pub objects: Vec<ObjectEstimate>,
    /// All clusters, largest first.
    pub clusters: Vec<ClusterInfo>,
    /// The table plane.
    pub plane: PlaneFit,
    /// Stage timings.
    pub timings: StageTimings,
}

/// The pipeline with its prepared models.
#[derive(Debug, Clone)]
pub struct Pipeline {
    /// Parameters.
    pub params: PipelineParams,
    models: Vec<PreparedModel>,
    /// The distinct model colours' rg chromaticities (voxel colour classes).
    model_chromaticities: Vec<[f32; 2]>,
    /// Per model: a nominal world pose tried as one more coarse hypothesis.
    priors: Vec<Option<Isometry3<f64>>>,
    /// Per model: its height (z extent of its points), metres.
    model_heights_m: Vec<f64>,
}

impl Pipeline {
    /// Prepares the models (k-d trees) once.
    pub fn new(models: Vec<ObjectModel>, params: PipelineParams) -> Self {
        let mut model_chromaticities: Vec<[f32; 2]> = Vec::new();
        for m in &models {
            if let Some(c) = crate::color::chromaticity(m.color_rgb) {
                if !model_chromaticities.contains(&c) {
                    model_chromaticities.push(c);
                }
            }
        }
        let model_heights_m = models
            .iter()
            .map(|m| {
                let (lo, hi) = m.bounds();
                hi[2] - lo[2]
            })
            .collect();
        Self {
            params,
            model_heights_m,
            models: models.into_iter().map(PreparedModel::new).collect(),
            model_chromaticities,
            priors: Vec::new(),
        }
    }

    /// Nominal world-from-model poses, one per model in order (`None`: none), each tried as
    /// one more coarse hypothesis for that model ([`crate::task::TaskModels::priors`]: the
    /// fixtures' poses from the task file). Only a hypothesis: the estimate is the ICP result
    /// on the cluster, scored like any other, so a fixture that has moved is fitted (or
    /// rejected) from the data.
    #[must_use]
    pub fn with_priors(mut self, priors: Vec<Option<Isometry3<f64>>>) -> Self {
        self.priors = priors;
        self
    }

    /// The prepared models.
    pub fn models(&self) -> &[PreparedModel] {
        &self.models
    }

    /// The workspace box over `table`.
    pub fn workspace(&self, table: &TablePrior) -> Workspace {
        let p = &self.params;
        Workspace::above_table(
            table.center_xy_m,
            table.size_xy_m,
            table.top_z_m,
            p.workspace_below_m,
            p.workspace_above_m,
            p.workspace_edge_margin_m,
        )
    }

    /// Runs the pipeline on a PointCloud2-style buffer (camera frame). Decoding, transform and
    /// crop are fused ([`crop_pointcloud2_to_world`]); `input_ms` covers all three.
    ///
    /// # Errors
    /// As [`crate::cloud::parse_pointcloud2`] and [`Pipeline::estimate`].
    pub fn estimate_pointcloud2(
        &self,
        layout: &CloudLayout,
        data: &[u8],
        world_from_camera: &Isometry3<f64>,
        table: &TablePrior,
    ) -> Result<Estimate, PerceptionError> {
        self.estimate_pointcloud2_from(
            layout,
            data,
            world_from_camera,
            &world_from_camera.translation.vector,
            table,
        )
    }

    /// Runs the pipeline on a PointCloud2-style buffer whose points are in any frame (e.g. a
    /// robot base frame, as a simulator or a driver with TF applied publishes them):
    /// `world_from_cloud` maps them to the world frame of the table prior, and
    /// `viewpoint_world_m` is where the sensor was, in the world frame (the pose stage needs
    /// it to know which surfaces face the camera).
    ///
    /// # Errors
    /// As [`Pipeline::estimate_pointcloud2`].
    pub fn estimate_pointcloud2_from(
        &self,
        layout: &CloudLayout,
        data: &[u8],
        world_from_cloud: &Isometry3<f64>,
        viewpoint_world_m: &Vector3<f64>,
        table: &TablePrior,
    ) -> Result<Estimate, PerceptionError> {
        let start = Stamp::now();
        let world =
            crop_pointcloud2_to_world(layout, data, world_from_cloud, &self.workspace(table))?;
        let input = layout.width as usize * layout.height as usize;
        self.estimate_world(world, input, viewpoint_world_m, table, start)
    }

    /// Estimates every model's pose from a camera-frame cloud.
    ///
    /// # Errors
    /// [`PerceptionError::EmptyCloud`], [`PerceptionError::AllNan`], [`PerceptionError::NoPlane`]
    /// (also when nothing is left inside the workspace).
    pub fn estimate(
        &self,
        cloud: &Cloud,
        world_from_camera: &Isometry3<f64>,
        table: &TablePrior,
    ) -> Result<Estimate, PerceptionError> {
        self.estimate_from(
            cloud,
            world_from_camera,
            &world_from_camera.translation.vector,
            table,
        )
    }

    /// Estimates every model's pose from a cloud in any frame: `world_from_cloud` maps it to
    /// the world frame, `viewpoint_world_m` is the sensor's position in the world frame (see
    /// [`Pipeline::estimate_pointcloud2_from`]).
    ///
    /// # Errors
    /// As [`Pipeline::estimate`].
    pub fn estimate_from(
        &self,
        cloud: &Cloud,
        world_from_cloud: &Isometry3<f64>,
        viewpoint_world_m: &Vector3<f64>,
        table: &TablePrior,
    ) -> Result<Estimate, PerceptionError> {
        let start = Stamp::now();
        let world = crop_to_world(cloud, world_from_cloud, &self.workspace(table))?;
        self.estimate_world(world, cloud.len(), viewpoint_world_m, table, start)
    }

    /// Joins clusters that one model's colour gate takes and whose points lie within
    /// `merge_gap_m` of each other, while the joined points fit within that model's diameter
    /// (see [`PipelineParams::merge_gap_m`]); the other clusters are returned unchanged.
    fn merge_split_clusters(
        &self,
        clusters: &[Vec<usize>],
        cloud: &Cloud,
        table: &crate::plane::Plane,
    ) -> Vec<Vec<usize>> {
        let p = &self.params;
        let mut groups: Vec<Vec<usize>> = clusters.to_vec();
        if p.merge_gap_m <= 0.0 || groups.len() < 2 {
            return groups;
        }
        let pt = |i: usize| crate::util::v64(cloud.point(i));
        let colour_models = |g: &[usize]| -> Vec<usize> {
            let stats = ColorStats::from_colors(g.iter().map(|&i| cloud.color(i)));
            self.models
                .iter()
                .enumerate()
                .filter(|(_, m)| f64::from(stats.distance_to(m.model.color_rgb)) <= p.color_gate)
                .map(|(mi, _)| mi)
                .collect()
        };
        let bounds = |g: &[usize]| {
            let mut lo = Vector3::repeat(f64::INFINITY);
            let mut hi = Vector3::repeat(f64::NEG_INFINITY);
            for &i in g {
                let q = pt(i);
                lo = lo.inf(&q);
                hi = hi.sup(&q);
            }
            (lo, hi)
        };
        // Diameter by two sweeps (farthest from the first point, then farthest from that):
        // within a factor of the true one, exact for elongated sets.
        let diameter = |g: &[usize]| {
            let far = |from: Vector3<f64>| {
                g.iter()
                    .map(|&i| pt(i))
                    .max_by(|a, b| {
                        (a - from)
                            .norm_squared()
                            .total_cmp(&(b - from).norm_squared())
                    })
                    .unwrap_or(from)
            };
            let a = far(pt(g[0]));
            (far(a) - a).norm()
        };
        let gap2 = p.merge_gap_m * p.merge_gap_m;
        'outer: loop {
            let models: Vec<Vec<usize>> = groups.iter().map(|g| colour_models(g)).collect();
            let boxes: Vec<_> = groups.iter().map(|g| bounds(g)).collect();
            for a in 0..groups.len() {
                for b in a + 1..groups.len() {
                    let shared: Vec<usize> = models[a]
                        .iter()
                        .filter(|m| models[b].contains(m))
                        .copied()
                        .collect();
                    if shared.is_empty() {
                        continue;
                    }
                    let ((alo, ahi), (blo, bhi)) = (boxes[a], boxes[b]);
                    let box_gap = (blo - ahi).sup(&(alo - bhi)).sup(&Vector3::zeros());
                    if box_gap.norm_squared() > gap2 {
                        continue;
                    }
                    let close = groups[a].iter().any(|&i| {
                        let q = pt(i);
                        groups[b]
                            .iter()
                            .any(|&j| (pt(j) - q).norm_squared() <= gap2)
                    });
                    if !close {
                        continue;
                    }
                    let joined: Vec<usize> = groups[a].iter().chain(&groups[b]).copied().collect();
                    let d = diameter(&joined);
                    let span = height_span(joined.iter().map(|&i| cloud.point(i)), table);
                    if shared.iter().any(|&mi| {
                        d <= 2.0 * self.models[mi].radius_m + 2.0 * p.voxel_size_m
                            && span
                                <= model_span(
                                    &self.models[mi],
                                    self.model_heights_m[mi],
                                    p.pose.upright,
                                ) + p.max_span_margin_m
                    }) {
                        groups[a] = joined;
                        groups.swap_remove(b);
                        continue 'outer;
                    }
                }
            }
            break;
        }
        groups
    }

    fn estimate_world(
        &self,
        world: Cloud,
        input_points: usize,
        camera: &Vector3<f64>,
        table: &TablePrior,
        start: Stamp,
    ) -> Result<Estimate, PerceptionError> {
        let p = &self.params;
        let mut tm = StageTimings::default();
        tm.set(|s| &mut s.input_ms, start.elapsed());

        let t = Stamp::now();
        let mut plane_params = p.plane;
        plane_params.prior = Some(PlanePrior {
            point: Some(Vector3::new(
                table.center_xy_m[0],
                table.center_xy_m[1],
                table.top_z_m,
            )),
            ..PlanePrior::horizontal_table(
                table.top_z_m,
                p.plane_max_angle_rad,
                p.plane_max_height_error_m,
            )
        });
        let plane = match fit_plane_ransac(&world, &plane_params) {
            Err(PerceptionError::TooFewPoints { .. }) => {
                return Err(PerceptionError::NoPlane {
                    best_inliers: 0,
                    min_inliers: 3,
                })
            }
            other => other?,
        };
        tm.set(|s| &mut s.plane_ms, t.elapsed());

        let t = Stamp::now();
        let above = remove_plane(
            &world,
            &plane.plane,
            p.object_min_height_m,
            p.workspace_above_m,
        );
        tm.set(|s| &mut s.segment_ms, t.elapsed());

        let t = Stamp::now();
        let objects_cloud = match p.voxel_colors {
            VoxelColors::Mixed => voxel_downsample(&above, p.voxel_size_m)?,
            VoxelColors::Bins(bin) => voxel_downsample_by_color(&above, p.voxel_size_m, bin)?,
            VoxelColors::ModelClasses => {
                voxel_downsample_by_class(&above, p.voxel_size_m, &self.model_chromaticities)?
            }
        };
        tm.set(|s| &mut s.voxel_ms, t.elapsed());

        let t = Stamp::now();
        let clustering = dbscan(&objects_cloud, &p.dbscan)?;
        tm.set(|s| &mut s.cluster_ms, t.elapsed());

        let t = Stamp::now();
        let groups = self.merge_split_clusters(&clustering.clusters, &objects_cloud, &plane.plane);
        let mut labels: Vec<Option<usize>> = clustering.labels.iter().map(|_| None).collect();
        for (gi, g) in groups.iter().enumerate() {
            for &i in g {
                labels[i] = Some(gi);
            }
        }
        let cluster_pts: Vec<Vec<[f32; 3]>> = groups
            .iter()
            .map(|c| c.iter().map(|&i| objects_cloud.point(i)).collect())
            .collect();
        let mut clusters: Vec<ClusterInfo> = groups
            .iter()
            .zip(&cluster_pts)
            .map(|(idx, pts)| {
                let n = pts.len() as f64;
                let c = pts.iter().fold([0.0; 3], |a, q| {
                    [
                        a[0] + f64::from(q[0]),
                        a[1] + f64::from(q[1]),
                        a[2] + f64::from(q[2]),
                    ]
                });
                ClusterInfo {
                    points: pts.len(),
                    centroid_world_m: c.map(|v| v / n),
                    color: ColorStats::from_colors(idx.iter().map(|&i| objects_cloud.color(i))),
                    model_id: None,
                }
            })
            .collect();
        // Gates: colour, then size.
        let model_spans: Vec<f64> = self
            .models
            .iter()
            .zip(&self.model_heights_m)
            .map(|(m, &h)| model_span(m, h, p.pose.upright))
            .collect();
        let mut gated: Vec<(usize, usize, f64)> = Vec::new();
        for (ci, info) in clusters.iter().enumerate() {
            let extent = cluster_pts[ci]
                .iter()
                .map(|q| {
                    let d = [
                        f64::from(q[0]) - info.centroid_world_m[0],
                        f64::from(q[1]) - info.centroid_world_m[1],
                        f64::from(q[2]) - info.centroid_world_m[2],
                    ];
                    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
                })
                .fold(0.0, f64::max);
            // Height span of the cluster over the table: an upright model cannot explain a
            // cluster more than twice its height (Tool Hang's 2.5 cm lying frame and the 17 cm
            // stand, both of nearly one colour, need no fit of each other's model); a cluster
            // somewhat taller may be the object with a part the model lacks (the coffee
            // machine's open lid, when it touches).
            let span = height_span(cluster_pts[ci].iter().copied(), &plane.plane);
            for (mi, m) in self.models.iter().enumerate() {
                let cd = f64::from(info.color.distance_to(m.model.color_rgb));
                let model_span = model_spans[mi];
                if cd <= p.color_gate
                    && extent <= p.max_extent_ratio * m.radius_m + p.voxel_size_m
                    && span <= 2.0 * model_span + p.max_span_margin_m
                {
                    gated.push((ci, mi, cd));
                }
            }
        }
        tm.set(|s| &mut s.color_ms, t.elapsed());

        // Coarse ICP on every gated pair; pairs far behind the best coarse score for their
        // cluster are dropped (e.g. the round peg's model on the square peg's cluster); fine
        // ICP on the rest; the cost combines colour and fit; Hungarian picks the pairs.
        let t = Stamp::now();
        let inlier_d = p.pose.fine.inlier_distance_m;
        // A model with a cluster that only it can claim (colour, size and height gates) and
        // that has at least twice another cluster's points has its object there: its fit on
        // the smaller one could only win by leaving the larger one to nobody (Tool Hang's
        // stand model on the lying frame's cluster, 2.5 ms of coarse ICP that the coarse
        // margins below then dropped; a fragment of the coffee machine split from its body).
        let sizes: Vec<usize> = cluster_pts.iter().map(Vec::len).collect();
        let skip = pairs_left_to_a_larger_exclusive_cluster(&gated, &sizes);
        let coarse: Vec<Option<CoarseFit>> = gated
            .iter()
            .zip(&skip)
            .map(|(&(ci, mi, _), &skip)| {
                if skip {
                    return None;
                }
                coarse_fit_with(
                    &cluster_pts[ci],
                    &self.models[mi],
                    &plane.plane,
                    camera,
                    &p.pose,
                    self.priors.get(mi).copied().flatten().as_slice(),
                )
                .ok()
            })
            .collect();
        let mut best_coarse = vec![0.0f64; clusters.len()];
        for (k, &(ci, _, _)) in gated.iter().enumerate() {
            if let Some(c) = &coarse[k] {
                best_coarse[ci] = best_coarse[ci].max(c.best_score());
            }
        }
        let mut fits: Vec<Option<PoseEstimate>> = vec![None; gated.len()];
        let mut cost = vec![vec![f64::INFINITY; self.models.len()]; clusters.len()];
        for (k, &(ci, mi, cd)) in gated.iter().enumerate() {
            let Some(c) = &coarse[k] else { continue };
            // The model's best elsewhere counts only from clusters at least half this one's
            // size: a fragment (the coffee machine's 50-point drip tray) fits perfectly and
            // must not drop the machine's body cluster whose open lid, touching it, costs
            // fitness.
            let n = cluster_pts[ci].len();
            let best_elsewhere = gated
                .iter()
                .zip(&coarse)
                .filter(|((cj, mj, _), _)| *mj == mi && 2 * cluster_pts[*cj].len() >= n)
                .filter_map(|(_, c)| c.as_ref().map(CoarseFit::best_score))
                .fold(0.0f64, f64::max);
            if c.best_score() < best_coarse[ci] - p.association_coarse_margin
                || c.best_score() < best_elsewhere - p.association_coarse_margin
            {
                continue;
            }
            let fit = refine_pose(
                &cluster_pts[ci],
                &self.models[mi],
                c,
                &plane.plane,
                camera,
                &p.pose,
            )
            .ok();
            let fit = fit.filter(|f| {
                p.support_gap_m.is_none_or(|gap| {
                    supported(
                        f,
                        &self.models[mi],
                        &plane.plane,
                        &objects_cloud,
                        &labels,
                        ci,
                        gap,
                    )
                })
            });
            if let Some(f) = &fit {
                cost[ci][mi] = cd / p.color_gate
                    + 2.0 * (1.0 - f.fitness)
                    + (f.inlier_rmse_m / inlier_d).min(2.0)
                    + (1.0 - f.coverage.min(1.0));
            }
            fits[k] = fit;
        }
        let assignment = crate::associate::hungarian(&cost);
        let mut objects: Vec<ObjectEstimate> = self
            .models
            .iter()
            .map(|m| ObjectEstimate {
                model_id: m.model.id.clone(),
                status: ObjectStatus::Missing,
                world_from_model: None,
                fit: None,
                confidence: 0.0,
                cluster: None,
                color_distance: None,
            })
            .collect();
        for (ci, mi) in assignment.iter().enumerate() {
            let Some(mi) = *mi else { continue };
            let k = gated
                .iter()
                .position(|&(c, m, _)| c == ci && m == mi)
                .expect("assigned pairs are gated");
            let (fit, cd) = (fits[k], gated[k].2);
            let o = &mut objects[mi];
            o.cluster = Some(ci);
            o.color_distance = Some(cd);
            o.fit = fit;
            clusters[ci].model_id = Some(o.model_id.clone());
            if let Some(f) = fit {
                if f.fitness < p.min_fitness {
                    o.status = ObjectStatus::Rejected;
                } else {
                    o.status = if f.coverage < p.min_coverage {
                        ObjectStatus::Occluded
                    } else {
                        ObjectStatus::Detected
                    };
                    o.world_from_model = Some(f.world_from_model);
                    o.confidence = f.confidence(inlier_d);
                }
            }
        }
        if p.shared_cluster_residual_m > 0.0 {
            self.fit_models_left_in_shared_clusters(
                &mut objects,
                &cluster_pts,
                &clusters,
                &model_spans,
                &plane.plane,
                camera,
                &objects_cloud,
                &labels,
            );
        }
        tm.set(|s| &mut s.pose_ms, t.elapsed());
        tm.set(|s| &mut s.total_ms, start.elapsed());
        let counts = StageCounts {
            input: input_points,
            cropped: world.len(),
            above_table: above.len(),
            voxels: objects_cloud.len(),
            clusters: clusters.len(),
            candidate_pairs: gated.len(),
        };
        Ok(Estimate {
            counts,
            objects,
            clusters,
            plane,
            timings: tm,
        })
    }
}

impl Pipeline {
    /// See [`PipelineParams::shared_cluster_residual_m`]: each model still `Missing` is tried
    /// on what the fitted models leave of their clusters.
    #[allow(clippy::too_many_arguments)] // The per-frame state of `estimate_world`, read only.
    fn fit_models_left_in_shared_clusters(
        &self,
        objects: &mut [ObjectEstimate],
        cluster_pts: &[Vec<[f32; 3]>],
        clusters: &[ClusterInfo],
        model_spans: &[f64],
        table: &crate::plane::Plane,
        camera: &Vector3<f64>,
        cloud: &Cloud,
        labels: &[Option<usize>],
    ) {
        let p = &self.params;
        let d2 = (p.shared_cluster_residual_m * p.shared_cluster_residual_m) as f32;
        for mi in 0..self.models.len() {
            if objects[mi].status != ObjectStatus::Missing {
                continue;
            }
            let m = &self.models[mi];
            let mut best: Option<(PoseEstimate, usize, f64)> = None;
            for (mj, other) in objects.iter().enumerate() {
                let (Some(ci), Some(pose)) = (other.cluster, other.world_from_model) else {
                    continue;
                };
                let cd = f64::from(clusters[ci].color.distance_to(m.model.color_rgb));
                if mj == mi || cd > p.color_gate {
                    continue;
                }
                // The cluster's points the other model's fit does not explain.
                let model_from_world = pose.inverse();
                let rest: Vec<[f32; 3]> = cluster_pts[ci]
                    .iter()
                    .copied()
                    .filter(|q| {
                        let l = model_from_world * nalgebra::Point3::from(crate::util::v64(*q));
                        self.models[mj]
                            .target
                            .tree
                            .nearest_within([l.x as f32, l.y as f32, l.z as f32], d2)
                            .is_none()
                    })
                    .collect();
                if rest.len() < p.dbscan.min_cluster_size.max(6) {
                    continue;
                }
                let n = rest.len() as f64;
                let c = rest
                    .iter()
                    .fold(Vector3::zeros(), |a, q| a + crate::util::v64(*q))
                    / n;
                let extent = rest
                    .iter()
                    .map(|q| (crate::util::v64(*q) - c).norm())
                    .fold(0.0, f64::max);
                let span = height_span(rest.iter().copied(), table);
                if extent > p.max_extent_ratio * m.radius_m + p.voxel_size_m
                    || span > 2.0 * model_spans[mi] + p.max_span_margin_m
                {
                    continue;
                }
                let prior = self.priors.get(mi).copied().flatten();
                let Ok(coarse) =
                    coarse_fit_with(&rest, m, table, camera, &p.pose, prior.as_slice())
                else {
                    continue;
                };
                let Ok(fit) = refine_pose(&rest, m, &coarse, table, camera, &p.pose) else {
                    continue;
                };
                // Each point of the cluster within twice the residual distance of this fit
                // goes to the nearer of the two fits (where the objects touch both are near),
                // and this model's fit is refined on its share; twice.
                let near = |model: &PreparedModel, world_from_model: &Isometry3<f64>, q, d2| {
                    let l =
                        world_from_model.inverse() * nalgebra::Point3::from(crate::util::v64(q));
                    model
                        .target
                        .tree
                        .nearest_within([l.x as f32, l.y as f32, l.z as f32], d2)
                        .map_or(f32::INFINITY, |(_, d)| d)
                };
                let mut fit = fit;
                for _ in 0..2 {
                    let share: Vec<[f32; 3]> = cluster_pts[ci]
                        .iter()
                        .copied()
                        .filter(|&q| {
                            let own = near(m, &fit.world_from_model, q, 4.0 * d2);
                            own.is_finite() && own < near(&self.models[mj], &pose, q, 4.0 * d2)
                        })
                        .collect();
                    let start = CoarseFit {
                        ranked: vec![(
                            1.0,
                            crate::icp::IcpResult {
                                transform: fit.world_from_model.inverse(),
                                fitness: fit.fitness,
                                inlier_rmse_m: fit.inlier_rmse_m,
                                iterations: 0,
                                converged: fit.converged,
                            },
                        )],
                    };
                    match refine_pose(&share, m, &start, table, camera, &p.pose) {
                        Ok(f) => fit = f,
                        Err(_) => break,
                    }
                }
                let supported = p
                    .support_gap_m
                    .is_none_or(|gap| supported(&fit, m, table, cloud, labels, usize::MAX, gap));
                if supported
                    && fit.fitness >= p.min_fitness
                    && fit.coverage >= p.min_coverage
                    && best.is_none_or(|(b, _, _)| fit.fitness > b.fitness)
                {
                    best = Some((fit, ci, cd));
                }
            }
            if let Some((fit, ci, cd)) = best {
                let o = &mut objects[mi];
                o.status = ObjectStatus::Detected;
                o.world_from_model = Some(fit.world_from_model);
                o.confidence = fit.confidence(p.pose.fine.inlier_distance_m);
                o.fit = Some(fit);
                o.cluster = Some(ci);
                o.color_distance = Some(cd);
            }
        }
    }
}

/// Per gated (cluster, model, colour distance) pair: whether the model has another gated
/// cluster that no other model claims and that has at least twice this cluster's points
/// (`sizes`, per cluster). See the comment where [`Pipeline`] uses it.
fn pairs_left_to_a_larger_exclusive_cluster(
    gated: &[(usize, usize, f64)],
    sizes: &[usize],
) -> Vec<bool> {
    let claimants = |ci: usize| gated.iter().filter(|g| g.0 == ci).count();
    gated
        .iter()
        .map(|&(ci, mi, _)| {
            gated.iter().any(|&(cj, mj, _)| {
                mj == mi && cj != ci && sizes[cj] >= 2 * sizes[ci] && claimants(cj) == 1
            })
        })
        .collect()
}

/// Whether the estimate rests on the table (lowest point within `gap_m`) or on something: a
/// point outside cluster `own` under the object's footprint, just below its lowest point.
/// Height span of `points` over `table` (highest minus lowest signed distance), metres.
fn height_span(points: impl Iterator<Item = [f32; 3]>, table: &crate::plane::Plane) -> f64 {
    let (lo, hi) = points.fold((f64::INFINITY, f64::NEG_INFINITY), |a, q| {
        let h = table.signed_distance(q);
        (a.0.min(h), a.1.max(h))
    });
    (hi - lo).max(0.0)
}

/// The largest height span over the table a cluster of `model` may have: its height
/// `height_m` when objects stand upright, its diameter otherwise, metres.
fn model_span(model: &PreparedModel, height_m: f64, upright: bool) -> f64 {
    if upright {
        height_m
    } else {
        2.0 * model.radius_m
    }
}

fn supported(
    fit: &PoseEstimate,
    model: &PreparedModel,
    table: &crate::plane::Plane,
    cloud: &Cloud,
    labels: &[Option<usize>],
    own: usize,
    gap_m: f64,
) -> bool {
    let pose = &fit.world_from_model;
    let stride = model.model.points.len().div_ceil(500).max(1);
    let bottom = model
        .model
        .points
        .iter()
        .step_by(stride)
        .map(|p| {
            let w = pose * nalgebra::Point3::from(crate::util::v64(*p));
            table.signed_distance([w.x as f32, w.y as f32, w.z as f32])
        })
        .fold(f64::INFINITY, f64::min);
    if bottom <= gap_m {
        return true;
    }
    let c = pose.translation.vector;
    let n = table.normal;
    let r2 = model.radius_xy_m * model.radius_xy_m;
    (0..cloud.len()).any(|i| {
        if labels[i] == Some(own) {
            return false;
        }
        let q = cloud.point(i);
        let h = table.signed_distance(q);
        let d = crate::util::v64(q) - c;
        let horizontal = d - n * d.dot(&n);
        h <= bottom + 0.5 * gap_m && h >= bottom - 2.0 * gap_m && horizontal.norm_squared() <= r2
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plane::Plane;

    /// Points every 4 mm along x from `x0` to `x1` (a 4 mm square rod's top, 10 mm over the
    /// table at z = 0.8).
    fn rod(cloud: &mut Cloud, x0: f64, x1: f64, y: f64, rgb: [u8; 3]) -> Vec<usize> {
        let mut idx = Vec::new();
        let mut x = x0;
        while x <= x1 + 1e-9 {
            for dy in [0.0, 0.004] {
                idx.push(cloud.len());
                cloud.push([x as f32, (y + dy) as f32, 0.81], rgb);
            }
            x += 0.004;
        }
        idx
    }

    #[test]
    fn two_touching_objects_of_one_colour_in_one_cluster_are_both_found() {
        use crate::model::{pose_xyz_yaw, Part, Shape};
        use crate::render::{look_at, render, DepthNoise, Intrinsics, RenderObject, RenderScene};
        let rgb = [180, 140, 70];
        let tower = [0.03, 0.03, 0.08];
        let slab = [0.03, 0.015, 0.015];
        let object = |label: &str, half: [f64; 3], pose| RenderObject {
            label: label.into(),
            parts: vec![Part::at(
                Shape::Box {
                    half_extents_m: half,
                },
                [0.0; 3],
            )],
            pose_world: pose,
            color_rgb: rgb,
        };
        // The slab lies against the tower's +x face; a noise-free render, seen from where
        // both objects show two side faces.
        let truth = [
            pose_xyz_yaw([0.0, 0.0, 0.88], 0.2),
            pose_xyz_yaw([0.0, 0.0, 0.815], 0.2) * Isometry3::translation(0.06, 0.0, 0.0),
        ];
        let scene = RenderScene {
            table_top_z_m: 0.8,
            table_center_xy_m: [0.0, 0.0],
            table_size_xy_m: [0.8, 0.8],
            table_thickness_m: 0.05,
            table_color_rgb: [190, 180, 150],
            floor_z_m: None,
            floor_color_rgb: [0; 3],
            objects: vec![
                object("tower", tower, truth[0]),
                object("slab", slab, truth[1]),
            ],
            light_direction_world: Vector3::new(0.3, 0.2, 1.0),
            ambient: 0.5,
        };
        let camera = look_at([0.7, 0.6, 1.4], [0.0, 0.0, 0.8]);
        let out = render(
            &scene,
            &Intrinsics::from_fovy(320, 240, 0.9),
            &camera,
            &DepthNoise::none(),
            1,
        );
        let models = vec![
            ObjectModel::cuboid("tower", tower, rgb, 0.0025),
            ObjectModel::cuboid("slab", slab, rgb, 0.0025),
        ];
        let table = TablePrior {
            top_z_m: 0.8,
            center_xy_m: [0.0, 0.0],
            size_xy_m: [0.8, 0.8],
        };
        let run = |params: PipelineParams| {
            Pipeline::new(models.clone(), params)
                .estimate(&out.cloud, &camera, &table)
                .unwrap()
        };
        let est = run(PipelineParams::default());
        assert_eq!(est.clusters.len(), 1, "one cluster: {:?}", est.clusters);
        assert_eq!(est.objects[1].cluster, Some(0));
        for (o, t) in est.objects.iter().zip(&truth) {
            assert_eq!(o.status, ObjectStatus::Detected, "{o:?}");
            let p = o.world_from_model.unwrap();
            let dt = (p.translation.vector - t.translation.vector).norm();
            assert!(dt < 0.003, "{}: {dt} m", o.model_id);
        }
        // Without the second pass the slab has no cluster of its own.
        let est = run(PipelineParams {
            shared_cluster_residual_m: 0.0,
            ..PipelineParams::default()
        });
        assert_eq!(est.objects[0].status, ObjectStatus::Detected);
        assert_eq!(est.objects[1].status, ObjectStatus::Missing);
    }

    #[test]
    fn a_model_is_not_fitted_to_a_small_cluster_when_a_large_one_is_its_alone() {
        // Clusters 0 (1 000 points), 1 (400), 2 (600); models 0 and 1.
        let sizes = [1000, 400, 600];
        // Model 0 on clusters 0 and 1, model 1 on cluster 1: cluster 0 is model 0's alone.
        let gated = [(0, 0, 0.0), (1, 0, 0.0), (1, 1, 0.0)];
        assert_eq!(
            pairs_left_to_a_larger_exclusive_cluster(&gated, &sizes),
            [false, true, false]
        );
        // Model 1 may claim cluster 0 too: model 0's fit on cluster 1 stays.
        let gated = [(0, 0, 0.0), (0, 1, 0.0), (1, 0, 0.0), (1, 1, 0.0)];
        assert_eq!(
            pairs_left_to_a_larger_exclusive_cluster(&gated, &sizes),
            [false; 4]
        );
        // Not twice the points (600 vs 400): both stay.
        let gated = [(2, 0, 0.0), (1, 0, 0.0)];
        assert_eq!(
            pairs_left_to_a_larger_exclusive_cluster(&gated, &sizes),
            [false, false]
        );
    }

    #[test]
    fn clusters_split_by_a_gap_are_joined_only_when_one_model_fits_them_all() {
        let rgb = [190, 150, 80];
        let rod_model = ObjectModel::cuboid("rod", [0.09, 0.004, 0.004], rgb, 0.0025);
        let grey = ObjectModel::cuboid("grey", [0.09, 0.004, 0.004], [150, 150, 150], 0.0025);
        let pipeline = Pipeline::new(vec![rod_model, grey], PipelineParams::default());
        let table = Plane::from_point_normal(Vector3::new(0.0, 0.0, 0.8), Vector3::z());
        let mut cloud = Cloud::with_capacity(0);
        // One 18 cm rod seen through a 2 cm gap: two pieces.
        let a = rod(&mut cloud, 0.0, 0.12, 0.0, rgb);
        let b = rod(&mut cloud, 0.14, 0.176, 0.0, rgb);
        // Another piece of that colour 2.4 cm beyond its end: joined it would be longer than
        // the model (its diameter is the 18 cm rod's), so it stays apart.
        let c = rod(&mut cloud, 0.2, 0.3, 0.0, rgb);
        // A grey piece across the first gap: no model takes both colours.
        let d = rod(&mut cloud, 0.124, 0.136, 0.0, [150, 150, 150]);
        let groups = pipeline.merge_split_clusters(
            &[a.clone(), b.clone(), c.clone(), d.clone()],
            &cloud,
            &table,
        );
        assert_eq!(groups.len(), 3, "{groups:?}");
        let mut ab: Vec<usize> = a.iter().chain(&b).copied().collect();
        ab.sort_unstable();
        let mut sorted: Vec<Vec<usize>> = groups
            .into_iter()
            .map(|mut g| {
                g.sort_unstable();
                g
            })
            .collect();
        sorted.sort();
        assert!(sorted.contains(&ab));
        assert!(sorted.contains(&c));
        assert!(sorted.contains(&d));
        // With the gap wider than `merge_gap_m` nothing is joined.
        let mut far = Cloud::with_capacity(0);
        let a = rod(&mut far, 0.0, 0.10, 0.0, rgb);
        let b = rod(&mut far, 0.14, 0.176, 0.0, rgb);
        let groups = pipeline.merge_split_clusters(&[a, b], &far, &table);
        assert_eq!(groups.len(), 2);
    }
}
