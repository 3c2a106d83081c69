//! Scoring estimates against ground truth (symmetry-aware), as the bench and the end-to-end
//! tests do; [`evaluate_task_scene`] runs the pipeline on a task scene rendered elsewhere (the
//! simulator) and scores every task object.

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Vector3};
use serde::Serialize;

use crate::model::ObjectModel;
use crate::pipeline::{Estimate, ObjectStatus, Pipeline};
use crate::render::{render, DepthNoise, Intrinsics, RenderObject, RenderScene};
use crate::scene::SceneObject;
use crate::task::TaskModels;
use crate::{Cloud, PerceptionError};

/// The paper's L1 pose-noise level: 5 mm …
pub const L1_TRANSLATION_M: f64 = 0.005;
/// … and 5°.
pub const L1_ROTATION_RAD: f64 = 5.0 * std::f64::consts::PI / 180.0;
/// Ground-truth objects with a smaller visible fraction count as occluded.
pub const OCCLUDED_BELOW_VISIBLE_FRACTION: f64 = 0.5;
/// In [`visible_fractions`], a pixel where the scene's own cloud is this much nearer than the
/// rendered object counts as hidden by something the render lacks (the robot, a joint link),
/// metres: well above the depth noise (3σ ≈ 8 mm at 1.2 m).
pub const HIDDEN_BY_UNMODELLED_M: f64 = 0.02;

/// How one ground-truth object was estimated.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ObjectScore {
    /// Model id.
    pub model_id: String,
    /// Pipeline status (`missing` if the model is not in the pipeline at all).
    pub status: ObjectStatus,
    /// Translation error, metres (with a pose only).
    pub translation_error_m: Option<f64>,
    /// Symmetry-aware rotation error, radians (with a pose only).
    pub rotation_error_rad: Option<f64>,
    /// Both errors within L1.
    pub within_l1: bool,
    /// Whether the ground truth marks the object as occluded.
    pub occluded: bool,
}

/// Scores `estimate` against the ground truth `truth` using the models' symmetries.
/// Objects without a pose (missing, rejected) are never within L1.
pub fn score(
    estimate: &Estimate,
    truth: &[SceneObject],
    models: &[ObjectModel],
) -> Vec<ObjectScore> {
    truth
        .iter()
        .map(|t| {
            let occluded = t
                .visible_fraction
                .is_some_and(|v| v < OCCLUDED_BELOW_VISIBLE_FRACTION);
            let est = estimate.objects.iter().find(|o| o.model_id == t.model_id);
            let model = models.iter().find(|m| m.id == t.model_id);
            let (mut te, mut re) = (None, None);
            if let (Some(e), Some(m)) = (est, model) {
                if let Some(p) = e.world_from_model {
                    let gt = t.pose();
                    te = Some((p.translation.vector - gt.translation.vector).norm());
                    re = Some(m.symmetry.rotation_error_rad(
                        p.rotation.to_rotation_matrix().matrix(),
                        gt.rotation.to_rotation_matrix().matrix(),
                    ));
                }
            }
            ObjectScore {
                model_id: t.model_id.clone(),
                status: est.map_or(ObjectStatus::Missing, |e| e.status),
                translation_error_m: te,
                rotation_error_rad: re,
                within_l1: te.is_some_and(|v| v <= L1_TRANSLATION_M)
                    && re.is_some_and(|v| v <= L1_ROTATION_RAD),
                occluded,
            }
        })
        .collect()
}

/// Models the pipeline reports with a pose that are not in the ground truth.
pub fn false_positives(estimate: &Estimate, truth: &[SceneObject]) -> Vec<String> {
    estimate
        .objects
        .iter()
        .filter(|o| o.world_from_model.is_some() && !truth.iter().any(|t| t.model_id == o.model_id))
        .map(|o| o.model_id.clone())
        .collect()
}

/// A rendered task scene with its ground truth, as a simulator gives it: an organised cloud in
/// some frame (a robot base frame), that frame's pose, the camera, and the true object poses.
#[derive(Debug, Clone, Copy)]
pub struct TaskScene<'a> {
    /// The cloud, frame `world_from_cloud`.
    pub cloud: &'a Cloud,
    /// Pose of the cloud's frame in the world.
    pub world_from_cloud: Isometry3<f64>,
    /// The camera's optical frame in the world (OpenCV axes); its position is the viewpoint.
    pub world_from_camera: Isometry3<f64>,
    /// Vertical field of view, rad (square pixels, centred principal point).
    pub fov_y_rad: f64,
    /// True world poses of the task's objects (task object frames), by object name.
    pub truth_world: &'a BTreeMap<String, Isometry3<f64>>,
}

/// How one task object was estimated in a [`TaskScene`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TaskObjectScore {
    /// Object name.
    pub name: String,
    /// Whether it is a fixture.
    pub fixture: bool,
    /// Pipeline status.
    pub status: ObjectStatus,
    /// Visible fraction in the scene (visible pixels / unoccluded footprint pixels, from a
    /// noise-free render of the task's models at their true poses; 0 when out of view).
    pub visible_fraction: f64,
    /// Counted as occluded (visible fraction below [`OCCLUDED_BELOW_VISIBLE_FRACTION`]).
    pub occluded: bool,
    /// Translation error, metres (with a pose only).
    pub translation_error_m: Option<f64>,
    /// Symmetry-aware rotation error, radians (with a pose only).
    pub rotation_error_rad: Option<f64>,
    /// Both errors within L1.
    pub within_l1: bool,
    /// ICP fitness (when fitted).
    pub fitness: Option<f64>,
    /// ICP inlier RMSE, metres (when fitted).
    pub inlier_rmse_m: Option<f64>,
    /// Confidence, 0–1.
    pub confidence: f64,
}

/// The pipeline's estimate of a task scene and its scores.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskSceneResult {
    /// What the pipeline returned (model poses in the world frame).
    pub estimate: Estimate,
    /// One score per task object, in the task's order.
    pub objects: Vec<TaskObjectScore>,
}

/// The flat-lit scene of the task's table and `objects` that [`visible_fractions`] renders
/// silhouettes from.
fn silhouette_scene(models: &TaskModels, objects: Vec<RenderObject>) -> RenderScene {
    RenderScene {
        table_top_z_m: models.table.top_z_m,
        table_center_xy_m: models.table.center_xy_m,
        table_size_xy_m: models.table.size_xy_m,
        table_thickness_m: 0.05,
        table_color_rgb: [191, 178, 153],
        floor_z_m: None,
        floor_color_rgb: [0; 3],
        objects,
        light_direction_world: Vector3::z(),
        ambient: 1.0,
    }
}

/// Visible fraction of each task object (in `models.objects` order) seen from the scene's
/// camera, by a noise-free render of the table and the models at their true poses: the pixels
/// where the object is the nearest surface over the pixels whose ray hits it at all. When the
/// scene's cloud is organised on the same pixel grid, a pixel where that cloud is more than
/// [`HIDDEN_BY_UNMODELLED_M`] nearer than the rendered object counts as hidden too (by what
/// the render lacks: the robot, the coffee machine's lid); a pixel without a return there
/// (dropout, grazing angle) does not.
pub fn visible_fractions(models: &TaskModels, scene: &TaskScene<'_>) -> Vec<f64> {
    let objects: Vec<RenderObject> = models
        .objects
        .iter()
        .map(|o| RenderObject {
            label: o.name.clone(),
            parts: o.model.parts.clone(),
            pose_world: scene
                .truth_world
                .get(&o.name)
                .map_or(Isometry3::translation(0.0, 0.0, -100.0), |p| {
                    o.model_pose(p)
                }),
            color_rgb: o.model.color_rgb,
        })
        .collect();
    let render_scene = silhouette_scene(models, objects);
    let intrinsics = Intrinsics::from_fovy(scene.cloud.width, scene.cloud.height, scene.fov_y_rad);
    let out = render(
        &render_scene,
        &intrinsics,
        &scene.world_from_camera,
        &DepthNoise::none(),
        0,
    );
    let mut visible = out.visible_pixels.clone();
    let cloud = scene.cloud;
    if cloud.len() == out.cloud.len() && cloud.width * cloud.height == cloud.len() {
        let camera_from_cloud = scene.world_from_camera.inverse() * scene.world_from_cloud;
        for (i, k) in out.pixel_objects.iter().enumerate() {
            let Some(k) = *k else { continue };
            if !cloud.is_finite(i) {
                continue;
            }
            let seen = camera_from_cloud * nalgebra::Point3::from(crate::util::v64(cloud.point(i)));
            if seen.z < f64::from(out.cloud.point(i)[2]) - HIDDEN_BY_UNMODELLED_M {
                visible[k] -= 1;
            }
        }
    }
    (0..models.objects.len())
        .map(|k| {
            let f = out.footprint_pixels[k];
            if f == 0 {
                0.0
            } else {
                visible[k] as f64 / f as f64
            }
        })
        .collect()
}

/// Runs `pipeline` (built from `models.models()`, in that order) on a task scene and scores
/// every task object against the truth (symmetry-aware, in the model frames).
///
/// # Errors
/// The pipeline's errors.
pub fn evaluate_task_scene(
    pipeline: &Pipeline,
    models: &TaskModels,
    scene: &TaskScene<'_>,
) -> Result<TaskSceneResult, PerceptionError> {
    let estimate = pipeline.estimate_from(
        scene.cloud,
        &scene.world_from_cloud,
        &scene.world_from_camera.translation.vector,
        &models.table,
    )?;
    let visible = visible_fractions(models, scene);
    let objects = models
        .objects
        .iter()
        .zip(visible)
        .map(|(o, visible_fraction)| {
            let est = estimate.objects.iter().find(|e| e.model_id == o.name);
            let truth = scene.truth_world.get(&o.name).map(|p| o.model_pose(p));
            let (mut te, mut re) = (None, None);
            if let (Some(p), Some(gt)) = (est.and_then(|e| e.world_from_model), truth) {
                te = Some((p.translation.vector - gt.translation.vector).norm());
                re = Some(o.model.symmetry.rotation_error_rad(
                    p.rotation.to_rotation_matrix().matrix(),
                    gt.rotation.to_rotation_matrix().matrix(),
                ));
            }
            let fit = est.and_then(|e| e.fit);
            TaskObjectScore {
                name: o.name.clone(),
                fixture: o.role == hitl_core::task::ObjectRole::Fixture,
                status: est.map_or(ObjectStatus::Missing, |e| e.status),
                visible_fraction,
                occluded: visible_fraction < OCCLUDED_BELOW_VISIBLE_FRACTION,
                translation_error_m: te,
                rotation_error_rad: re,
                within_l1: te.is_some_and(|v| v <= L1_TRANSLATION_M)
                    && re.is_some_and(|v| v <= L1_ROTATION_RAD),
                fitness: fit.map(|f| f.fitness),
                inlier_rmse_m: fit.map(|f| f.inlier_rmse_m),
                confidence: est.map_or(0.0, |e| e.confidence),
            }
        })
        .collect();
    Ok(TaskSceneResult { estimate, objects })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{pose_xyz_yaw, Part, Shape};

    #[test]
    fn what_the_scene_cloud_shows_in_front_of_an_object_hides_it() {
        // Stack Three's cubes; a wall the models lack (as the robot is) stands in front of
        // cube A in the "simulator's" cloud.
        let task = hitl_core::task::builtin("stack_three").unwrap().unwrap();
        let models = crate::task::default_task_models(&task).unwrap();
        let mut truth = BTreeMap::new();
        for (k, o) in models.objects.iter().enumerate() {
            let y = -0.1 + 0.1 * k as f64;
            truth.insert(o.name.clone(), pose_xyz_yaw([0.0, y, 0.82], 0.0));
        }
        let camera = crate::render::look_at([1.0, 0.0, 1.45], [0.0, 0.0, 0.8]);
        let fov_y_rad = 0.8;
        let render_with = |wall: bool| {
            let mut objects: Vec<RenderObject> = models
                .objects
                .iter()
                .map(|o| RenderObject {
                    label: o.name.clone(),
                    parts: o.model.parts.clone(),
                    pose_world: o.model_pose(&truth[&o.name]),
                    color_rgb: o.model.color_rgb,
                })
                .collect();
            if wall {
                // Halfway between the camera and cube A (y = −0.1): a 6 cm wide slab.
                objects.push(RenderObject {
                    label: "wall".into(),
                    parts: vec![Part::at(
                        Shape::Box {
                            half_extents_m: [0.005, 0.03, 0.1],
                        },
                        [0.0; 3],
                    )],
                    pose_world: pose_xyz_yaw([0.5, -0.05, 1.14], 0.0),
                    color_rgb: [50, 50, 50],
                });
            }
            let scene = silhouette_scene(&models, objects);
            let intrinsics = Intrinsics::from_fovy(160, 120, fov_y_rad);
            render(&scene, &intrinsics, &camera, &DepthNoise::none(), 0).cloud
        };
        let fractions = |cloud: &Cloud| {
            let scene = TaskScene {
                cloud,
                world_from_cloud: camera,
                world_from_camera: camera,
                fov_y_rad,
                truth_world: &truth,
            };
            visible_fractions(&models, &scene)
        };
        let clear = fractions(&render_with(false));
        let hidden = fractions(&render_with(true));
        assert!(clear.iter().all(|&f| f > 0.95), "{clear:?}");
        assert!(hidden[0] < 0.5, "{hidden:?}");
        assert!(hidden[1] > 0.95 && hidden[2] > 0.95, "{hidden:?}");
    }
}
