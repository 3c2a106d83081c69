//! What the perception node publishes, without ROS types: one entry per task object (in the
//! task's order), then one per cluster no model claimed, with the statuses of
//! `hitl_tamp_msgs/ObjectState` and poses in the cloud's (robot base) frame.
//!
//! | pipeline result | reported |
//! |---|---|
//! | `detected` | `Visible`, the new pose; remembered |
//! | `occluded` (pose from a partial view) | `Occluded`, the remembered pose if there is one (younger than the hold time), else the partial-view pose |
//! | `rejected`, `missing` | `Occluded` with the remembered pose while it is younger than the hold time, else `Missing` |
//! | a cluster no model claims | `Unmatched`, named `unmatched_<k>` (k = 0, 1, … by cluster size), at its centroid |
//!
//! A `Missing` entry has the identity pose and confidence, fitness and RMSE 0. A one-shot
//! estimate (the node's service) uses a [`Reporter`] without memory (hold time 0), so it never
//! returns a stale pose.

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::pipeline::{Estimate, ObjectStatus};
use crate::task::TaskModels;

/// The statuses of `hitl_tamp_msgs/ObjectState`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ReportStatus {
    /// Seen in this observation; the pose is current.
    Visible,
    /// Not (fully) seen now; the pose is the last good estimate (or a partial view's).
    Occluded,
    /// Expected by the task but not found; the pose is meaningless.
    Missing,
    /// A cluster that matched no model.
    Unmatched,
}

/// One reported object.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportedObject {
    /// Task object name, or `unmatched_<k>`.
    pub name: String,
    /// Model kind id (the task object name, as `objects/ground_truth` gives it); empty for
    /// unmatched clusters.
    pub kind: String,
    /// Status.
    pub status: ReportStatus,
    /// Pose of the task's object frame in the cloud's frame (an unmatched cluster: its centroid,
    /// identity rotation).
    pub pose: Isometry3<f64>,
    /// Confidence, 0–1.
    pub confidence: f64,
    /// ICP fitness, 0–1.
    pub fitness: f64,
    /// ICP inlier RMSE, metres.
    pub inlier_rmse_m: f64,
    /// Mean colour of the matched cluster, each channel 0–1 (zeros when none).
    pub mean_rgb: [f32; 3],
    /// Time of the observation the pose comes from, s (the cloud stamp).
    pub observed_s: f64,
}

/// Turns pipeline estimates into reported objects, remembering the last good pose of each.
#[derive(Debug, Clone)]
pub struct Reporter {
    models: TaskModels,
    hold_s: f64,
    last: BTreeMap<String, ReportedObject>,
}

impl Reporter {
    /// A reporter for `models` that holds a pose as `Occluded` for at most `hold_s` seconds
    /// (0: no memory).
    pub fn new(models: TaskModels, hold_s: f64) -> Self {
        Self {
            models,
            hold_s,
            last: BTreeMap::new(),
        }
    }

    /// The task's models.
    pub fn models(&self) -> &TaskModels {
        &self.models
    }

    /// Forgets every remembered pose (e.g. after a scene reset).
    pub fn forget(&mut self) {
        self.last.clear();
    }

    /// The report for `estimate` (from [`crate::pipeline::Pipeline`] built on
    /// `self.models().models()`), for a cloud stamped `stamp_s` whose frame is
    /// `world_from_cloud`. Unmatched clusters are included when `unmatched` is set.
    pub fn report(
        &mut self,
        estimate: &Estimate,
        world_from_cloud: &Isometry3<f64>,
        stamp_s: f64,
        unmatched: bool,
    ) -> Vec<ReportedObject> {
        let cloud_from_world = world_from_cloud.inverse();
        let mut out = Vec::with_capacity(self.models.objects.len());
        for o in &self.models.objects {
            let est = estimate.objects.iter().find(|e| e.model_id == o.name);
            let rgb = est
                .and_then(|e| e.cluster)
                .and_then(|c| estimate.clusters.get(c))
                .map_or([0.0; 3], |c| c.color.mean_rgb);
            let held = self
                .last
                .get(&o.name)
                .filter(|l| stamp_s - l.observed_s <= self.hold_s && stamp_s >= l.observed_s)
                .cloned();
            let current = est.and_then(|e| {
                let pose = e.world_from_model?;
                let fit = e.fit?;
                Some(ReportedObject {
                    name: o.name.clone(),
                    kind: o.name.clone(),
                    status: ReportStatus::Visible,
                    pose: cloud_from_world * o.object_pose(&pose),
                    confidence: e.confidence,
                    fitness: fit.fitness,
                    inlier_rmse_m: fit.inlier_rmse_m,
                    mean_rgb: rgb,
                    observed_s: stamp_s,
                })
            });
            let status = est.map_or(ObjectStatus::Missing, |e| e.status);
            let reported = match (status, current, held) {
                (ObjectStatus::Detected, Some(c), _) => {
                    self.last.insert(o.name.clone(), c.clone());
                    c
                }
                (_, _, Some(h)) => ReportedObject {
                    status: ReportStatus::Occluded,
                    ..h
                },
                (ObjectStatus::Occluded, Some(c), None) => ReportedObject {
                    status: ReportStatus::Occluded,
                    ..c
                },
                _ => ReportedObject {
                    name: o.name.clone(),
                    kind: o.name.clone(),
                    status: ReportStatus::Missing,
                    pose: Isometry3::identity(),
                    confidence: 0.0,
                    fitness: 0.0,
                    inlier_rmse_m: 0.0,
                    mean_rgb: [0.0; 3],
                    observed_s: stamp_s,
                },
            };
            out.push(reported);
        }
        if unmatched {
            for (k, c) in estimate
                .clusters
                .iter()
                .filter(|c| c.model_id.is_none())
                .enumerate()
            {
                let centroid =
                    cloud_from_world * nalgebra::Point3::from(Vector3::from(c.centroid_world_m));
                out.push(ReportedObject {
                    name: format!("unmatched_{k}"),
                    kind: String::new(),
                    status: ReportStatus::Unmatched,
                    pose: Isometry3::from_parts(
                        Translation3::from(centroid.coords),
                        UnitQuaternion::identity(),
                    ),
                    confidence: 0.0,
                    fitness: 0.0,
                    inlier_rmse_m: 0.0,
                    mean_rgb: c.color.mean_rgb,
                    observed_s: stamp_s,
                });
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::color::ColorStats;
    use crate::pipeline::{ClusterInfo, ObjectEstimate, StageCounts, StageTimings};
    use crate::plane::{Plane, PlaneFit};
    use crate::pose::PoseEstimate;
    use crate::task::default_task_models;

    fn estimate(statuses: &[(&str, ObjectStatus, f64)], extra_clusters: usize) -> Estimate {
        let mut clusters = Vec::new();
        let objects = statuses
            .iter()
            .map(|&(name, status, x)| {
                let pose = Isometry3::translation(x, 0.1, 0.83);
                let posed = matches!(status, ObjectStatus::Detected | ObjectStatus::Occluded);
                clusters.push(ClusterInfo {
                    points: 100,
                    centroid_world_m: [x, 0.1, 0.83],
                    color: ColorStats::from_colors([[204, 153, 26]]),
                    model_id: Some(name.to_string()),
                });
                ObjectEstimate {
                    model_id: name.to_string(),
                    status,
                    world_from_model: posed.then_some(pose),
                    fit: (status != ObjectStatus::Missing).then_some(PoseEstimate {
                        world_from_model: pose,
                        fitness: 0.9,
                        inlier_rmse_m: 0.001,
                        coverage: 0.8,
                        hypotheses: 4,
                        converged: true,
                    }),
                    confidence: if posed { 0.7 } else { 0.0 },
                    cluster: Some(clusters.len() - 1),
                    color_distance: Some(0.01),
                }
            })
            .collect();
        for _ in 0..extra_clusters {
            clusters.push(ClusterInfo {
                points: 50,
                centroid_world_m: [0.0, -0.2, 0.9],
                color: ColorStats::from_colors([[217, 217, 222]]),
                model_id: None,
            });
        }
        Estimate {
            counts: StageCounts::default(),
            objects,
            clusters,
            plane: PlaneFit {
                plane: Plane {
                    normal: Vector3::z(),
                    offset_m: -0.82,
                },
                inlier_fraction: 1.0,
                rmse_m: 0.0,
                iterations: 0,
            },
            timings: StageTimings::default(),
        }
    }

    #[test]
    fn statuses_follow_the_table_and_poses_are_in_the_cloud_frame() {
        let task = hitl_core::task::builtin("square").unwrap().unwrap();
        let models = default_task_models(&task).unwrap();
        let world_from_base = models.world_from_base;
        let mut r = Reporter::new(models, 5.0);
        use ObjectStatus as S;
        let e = estimate(
            &[
                ("square_peg", S::Detected, 0.23),
                ("round_peg", S::Occluded, 0.23),
                ("square_nut", S::Missing, 0.0),
            ],
            1,
        );
        let out = r.report(&e, &world_from_base, 10.0, true);
        assert_eq!(out.len(), 4);
        assert_eq!(out[0].status, ReportStatus::Visible);
        // World x 0.23 is base x 0.79 (base at x = −0.56), z 0.83 → 0.01.
        assert!((out[0].pose.translation.x - 0.79).abs() < 1e-12);
        assert!((out[0].pose.translation.z - 0.01).abs() < 1e-12);
        assert!((out[0].mean_rgb[0] - 0.8).abs() < 1e-6);
        assert_eq!(out[1].status, ReportStatus::Occluded);
        assert_eq!(out[1].confidence, 0.7);
        assert_eq!(out[2].status, ReportStatus::Missing);
        assert_eq!((out[2].confidence, out[2].fitness), (0.0, 0.0));
        assert_eq!(out[3].status, ReportStatus::Unmatched);
        assert_eq!(out[3].name, "unmatched_0");
        assert!((out[3].pose.translation.x - 0.56).abs() < 1e-12);
        // The peg, lost next: held as occluded with its last pose, within the hold time only.
        let lost = estimate(
            &[
                ("square_peg", S::Rejected, 0.3),
                ("round_peg", S::Missing, 0.0),
                ("square_nut", S::Missing, 0.0),
            ],
            0,
        );
        let out = r.report(&lost, &world_from_base, 14.0, false);
        assert_eq!(out.len(), 3);
        assert_eq!(out[0].status, ReportStatus::Occluded);
        assert!((out[0].pose.translation.x - 0.79).abs() < 1e-12);
        assert_eq!(out[0].observed_s, 10.0);
        // A partial view never became the remembered pose.
        assert_eq!(out[1].status, ReportStatus::Missing);
        let out = r.report(&lost, &world_from_base, 15.5, false);
        assert_eq!(out[0].status, ReportStatus::Missing);
        // Without memory, nothing is held.
        let mut fresh = Reporter::new(r.models().clone(), 0.0);
        fresh.report(&e, &world_from_base, 10.0, false);
        let out = fresh.report(&lost, &world_from_base, 10.5, false);
        assert_eq!(out[0].status, ReportStatus::Missing);
    }
}
