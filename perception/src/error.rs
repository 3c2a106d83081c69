//! The error type shared by every stage.

/// Everything that can go wrong in the perception library.
///
/// Each stage returns the variant that names its own failure, so a caller (the ROS node, the
/// bench) can tell bad input from "nothing to see here".
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum PerceptionError {
    /// The cloud has no points at all (width × height = 0 or an empty data buffer).
    #[error("the point cloud is empty")]
    EmptyCloud,
    /// Every point has a non-finite coordinate (no valid depth anywhere).
    #[error("all {points} points of the cloud are NaN/inf")]
    AllNan {
        /// Number of points in the cloud.
        points: usize,
    },
    /// A field the parser needs (`x`, `y` or `z`) is not described.
    #[error("the cloud has no field {field:?}")]
    MissingField {
        /// The missing field name.
        field: String,
    },
    /// The field layout does not fit the buffer description.
    #[error("wrong cloud layout: {reason}")]
    BadLayout {
        /// What is inconsistent (offset beyond `point_step`, data length mismatch, …).
        reason: String,
    },
    /// RANSAC found no plane that satisfies the prior and the minimum inlier count.
    #[error("no plane found: best candidate had {best_inliers} inliers, {min_inliers} required")]
    NoPlane {
        /// Inliers (on the scoring sample) of the best candidate that passed the prior.
        best_inliers: usize,
        /// Inliers required.
        min_inliers: usize,
    },
    /// A stage needs more points than it was given (e.g. ICP with fewer than 3 points).
    #[error("{stage} needs at least {needed} points, got {got}")]
    TooFewPoints {
        /// The stage.
        stage: &'static str,
        /// Points required.
        needed: usize,
        /// Points given.
        got: usize,
    },
    /// A parameter is out of range (e.g. a non-positive voxel size).
    #[error("invalid parameter {name}: {reason}")]
    InvalidParameter {
        /// Parameter name (with its unit suffix).
        name: &'static str,
        /// Why it is invalid.
        reason: String,
    },
    /// A PLY file could not be parsed.
    #[error("PLY {origin}: {reason}")]
    Ply {
        /// File name or `<buffer>`.
        origin: String,
        /// What is wrong.
        reason: String,
    },
    /// A models or scene JSON file is invalid.
    #[error("{origin}: {reason}")]
    Json {
        /// File name.
        origin: String,
        /// What is wrong.
        reason: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {reason}")]
    Io {
        /// The file.
        path: String,
        /// The OS error, as text (keeps the enum `Clone + PartialEq`).
        reason: String,
    },
}

impl PerceptionError {
    pub(crate) fn io(path: &std::path::Path, e: std::io::Error) -> Self {
        Self::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        }
    }
}
