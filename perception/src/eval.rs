//! Scoring estimates against ground truth (symmetry-aware), as the bench and the end-to-end
//! tests do.

use serde::Serialize;

use crate::model::ObjectModel;
use crate::pipeline::{Estimate, ObjectStatus};
use crate::scene::SceneObject;

/// The paper's L1 pose-noise level: 5 mm …
pub const L1_TRANSLATION_M: f64 = 0.005;
/// … and 5°.
pub const L1_ROTATION_RAD: f64 = 5.0 * std::f64::consts::PI / 180.0;
/// Ground-truth objects with a smaller visible fraction count as occluded.
pub const OCCLUDED_BELOW_VISIBLE_FRACTION: f64 = 0.5;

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
