//! The bench's scene format: a scene JSON naming a binary little-endian PLY (x, y, z float32 +
//! red, green, blue uchar, camera OpenCV frame, metres; `width × height` points in row order for
//! an organised cloud, NaN where depth is missing), the intrinsics, `T_world_camera` (row-major
//! 4×4), the table and the ground-truth objects (used only for scoring).

use std::path::{Path, PathBuf};

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::ply::{read_ply, write_ply};
use crate::render::Intrinsics;
use crate::util::{isometry_from_matrix, isometry_from_xyz_quat};
use crate::{Cloud, PerceptionError};

/// `files` of a scene JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneFiles {
    /// The cloud, relative to the scene JSON's folder.
    pub ply: String,
}

/// `table` of a scene JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneTable {
    /// Table top height, metres, world frame.
    pub top_z_world: f64,
    /// Table top size (x, y[, thickness]), metres.
    pub size: Vec<f64>,
    /// Table top centre (x, y), metres; the origin when absent.
    #[serde(default)]
    pub center_xy_world: [f64; 2],
}

/// One ground-truth object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneObject {
    /// The model id (a key of the models JSON).
    pub model_id: String,
    /// Colour, 0–255.
    pub color: [f64; 3],
    /// Position, metres, world frame.
    pub position_world: [f64; 3],
    /// Orientation (x, y, z, w), world frame.
    pub quaternion_xyzw_world: [f64; 4],
    /// Fraction of the object's image footprint that is not occluded (optional; written by the
    /// synthetic renderer; the bench counts objects below 0.5 as occluded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub visible_fraction: Option<f64>,
}

impl SceneObject {
    /// The ground-truth world-from-model pose.
    pub fn pose(&self) -> Isometry3<f64> {
        isometry_from_xyz_quat(self.position_world, self.quaternion_xyzw_world)
    }
}

/// A scene JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneFile {
    /// Referenced files.
    pub files: SceneFiles,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
    /// World-from-camera, row-major 4×4.
    #[serde(rename = "T_world_camera")]
    pub t_world_camera: [[f64; 4]; 4],
    /// The table.
    pub table: SceneTable,
    /// Ground truth.
    pub objects: Vec<SceneObject>,
    /// Task name, if known (informative).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task: Option<String>,
    /// Generator seed, if any (informative).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
}

impl SceneFile {
    /// The camera pose.
    pub fn world_from_camera(&self) -> Isometry3<f64> {
        isometry_from_matrix(&self.t_world_camera)
    }
}

/// Reads a scene JSON and its cloud. The cloud is organised (`height` rows) when the PLY has
/// exactly `width × height` points, unorganised otherwise.
///
/// # Errors
/// [`PerceptionError::Io`], [`PerceptionError::Json`], [`PerceptionError::Ply`].
pub fn load_scene(path: &Path) -> Result<(SceneFile, Cloud), PerceptionError> {
    let text = std::fs::read_to_string(path).map_err(|e| PerceptionError::io(path, e))?;
    let scene: SceneFile = serde_json::from_str(&text).map_err(|e| PerceptionError::Json {
        origin: path.display().to_string(),
        reason: e.to_string(),
    })?;
    if scene.table.size.len() < 2 {
        return Err(PerceptionError::Json {
            origin: path.display().to_string(),
            reason: "table.size needs at least x and y".into(),
        });
    }
    let ply = read_ply(
        &path
            .parent()
            .unwrap_or(Path::new("."))
            .join(&scene.files.ply),
    )?;
    let n = ply.points.len();
    let mut cloud = Cloud::with_capacity(n);
    let colors = ply.colors.unwrap_or_default();
    cloud.has_color = !colors.is_empty();
    for (i, p) in ply.points.iter().enumerate() {
        cloud.push(*p, colors.get(i).copied().unwrap_or([0; 3]));
    }
    let (w, h) = (scene.intrinsics.width, scene.intrinsics.height);
    if w * h == n && h > 1 {
        cloud.width = w;
        cloud.height = h;
    }
    Ok((scene, cloud))
}

/// Writes `scene` as `<dir>/<name>.json` and `cloud` as `<dir>/<name>.ply` (setting
/// `scene.files.ply`). Returns the JSON path.
///
/// # Errors
/// [`PerceptionError::Io`].
pub fn save_scene(
    dir: &Path,
    name: &str,
    scene: &mut SceneFile,
    cloud: &Cloud,
) -> Result<PathBuf, PerceptionError> {
    std::fs::create_dir_all(dir).map_err(|e| PerceptionError::io(dir, e))?;
    let ply_name = format!("{name}.ply");
    let points: Vec<[f32; 3]> = (0..cloud.len()).map(|i| cloud.point(i)).collect();
    let colors: Vec<[u8; 3]> = (0..cloud.len()).map(|i| cloud.color(i)).collect();
    write_ply(&dir.join(&ply_name), &points, None, Some(&colors))?;
    scene.files.ply = ply_name;
    let path = dir.join(format!("{name}.json"));
    let text = serde_json::to_string_pretty(scene).map_err(|e| PerceptionError::Json {
        origin: path.display().to_string(),
        reason: e.to_string(),
    })?;
    std::fs::write(&path, text).map_err(|e| PerceptionError::io(&path, e))?;
    Ok(path)
}
