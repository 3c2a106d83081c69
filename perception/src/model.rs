//! Object models: kind, dimensions, colour, surface sample points with outward normals, and
//! symmetry rotations; constructors for the tasks' shapes and loading from the bench's models
//! JSON + PLY files.
//!
//! Model frame (as in the bench format): metres; +z is the symmetry axis and the object rests
//! on its −z side; the origin is the bounding-box centre for boxes and cylinders. For the square
//! nut the origin is the centre of its hole (the ring's symmetry axis, and the nut frame of the
//! task definitions in `hitl_core`), not the bounding-box centre, which the handle shifts.

use std::collections::BTreeMap;
use std::f64::consts::{PI, TAU};
use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::kdtree::KdTree;
use crate::ply::{read_ply, write_ply};
use crate::PerceptionError;

/// A primitive solid, centred at its frame's origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// A box with the given half extents (x, y, z), metres.
    Box {
        /// Half extents, metres.
        half_extents_m: [f64; 3],
    },
    /// A cylinder along z.
    Cylinder {
        /// Radius, metres.
        radius_m: f64,
        /// Half of the height, metres.
        half_height_m: f64,
    },
}

impl Shape {
    /// Whether a point in the shape's frame lies strictly inside.
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        match *self {
            Shape::Box { half_extents_m: h } => {
                p.x.abs() < h[0] && p.y.abs() < h[1] && p.z.abs() < h[2]
            }
            Shape::Cylinder {
                radius_m,
                half_height_m,
            } => p.x * p.x + p.y * p.y < radius_m * radius_m && p.z.abs() < half_height_m,
        }
    }
}

/// A primitive placed in a model's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Part {
    /// The solid.
    pub shape: Shape,
    /// Its pose in the model frame.
    pub pose: Isometry3<f64>,
}

impl Part {
    /// A part at a translation (no rotation) in the model frame.
    pub fn at(shape: Shape, xyz_m: [f64; 3]) -> Self {
        Self {
            shape,
            pose: Isometry3::translation(xyz_m[0], xyz_m[1], xyz_m[2]),
        }
    }
}

/// The rotations that map a model onto itself.
#[derive(Debug, Clone, PartialEq)]
pub struct Symmetry {
    /// Discrete symmetry rotations (model frame), including the identity.
    pub rotations: Vec<Matrix3<f64>>,
    /// An axis (model frame) of continuous rotational symmetry (a cylinder's spin about +z), if
    /// any; combined with each discrete rotation.
    pub continuous_axis: Option<Vector3<f64>>,
}

impl Symmetry {
    /// No symmetry (the identity only).
    pub fn none() -> Self {
        Self {
            rotations: vec![Matrix3::identity()],
            continuous_axis: None,
        }
    }

    /// The 24 rotations of a cube (signed permutation matrices with determinant +1).
    pub fn cube_group() -> Vec<Matrix3<f64>> {
        let perms = [
            [0, 1, 2],
            [0, 2, 1],
            [1, 0, 2],
            [1, 2, 0],
            [2, 0, 1],
            [2, 1, 0],
        ];
        let mut out = Vec::with_capacity(24);
        for p in perms {
            for signs in 0..8u8 {
                let m = Matrix3::from_fn(|r, c| {
                    if p[r] == c {
                        if signs >> r & 1 == 1 {
                            -1.0
                        } else {
                            1.0
                        }
                    } else {
                        0.0
                    }
                });
                if m.determinant() > 0.0 {
                    out.push(m);
                }
            }
        }
        out
    }

    /// The symmetries of a box with half extents `h`: the cube-group rotations that permute
    /// only equal extents (24 for a cube, 8 for a square prism, 4 otherwise).
    pub fn for_box(h: [f64; 3]) -> Self {
        let tol = 1e-9 * h.iter().fold(0.0f64, |a, b| a.max(*b));
        let rotations = Self::cube_group()
            .into_iter()
            .filter(|m| {
                (0..3).all(|r| (0..3).all(|c| m[(r, c)] == 0.0 || (h[r] - h[c]).abs() <= tol))
            })
            .collect();
        Self {
            rotations,
            continuous_axis: None,
        }
    }

    /// A cylinder's symmetries: spin about z, and the half-turn about x (upside down).
    pub fn cylinder() -> Self {
        Self {
            rotations: vec![Matrix3::identity(), rot_x(PI)],
            continuous_axis: Some(Vector3::z()),
        }
    }

    /// How many discrete rotations about +z (that keep +z fixed) the model has; `None` for a
    /// continuous spin about z.
    pub fn z_fold(&self) -> Option<usize> {
        if self
            .continuous_axis
            .is_some_and(|a| a.normalize().z.abs() > 1.0 - 1e-6)
        {
            return None;
        }
        Some(
            self.rotations
                .iter()
                .filter(|r| (*r * Vector3::z() - Vector3::z()).norm() < 1e-6)
                .count()
                .max(1),
        )
    }

    /// Symmetry-aware rotation error between an estimated and a true orientation (both
    /// world-from-model), radians: the smallest angle over all equivalent true orientations.
    pub fn rotation_error_rad(&self, estimate: &Matrix3<f64>, truth: &Matrix3<f64>) -> f64 {
        let ident = [Matrix3::identity()];
        let rots: &[Matrix3<f64>] = if self.rotations.is_empty() {
            &ident
        } else {
            &self.rotations
        };
        rots.iter()
            .map(|s| {
                let t = truth * s;
                match self.continuous_axis {
                    // Min over spins about the axis = the angle between the axes (swing part).
                    Some(a) => {
                        let a = a.normalize();
                        (t * a).dot(&(estimate * a)).clamp(-1.0, 1.0).acos()
                    }
                    None => Rotation3::from_matrix_unchecked(t.transpose() * estimate).angle(),
                }
            })
            .fold(f64::INFINITY, f64::min)
    }
}

/// A rotation about x by `a` radians.
pub fn rot_x(a: f64) -> Matrix3<f64> {
    *Rotation3::from_axis_angle(&Vector3::x_axis(), a).matrix()
}

/// A known object: what association and ICP need.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectModel {
    /// Model id (e.g. `cube_a`), as in the models JSON.
    pub id: String,
    /// Kind (`box`, `cylinder`, `pod`, `nut`, `peg`, `mug`, …).
    pub kind: String,
    /// Named dimensions, metres (e.g. `half_extents_m`, `radius_m`); descriptive only.
    pub dimensions: BTreeMap<String, Vec<f64>>,
    /// Colour, 0–255.
    pub color_rgb: [u8; 3],
    /// Surface sample points, model frame, metres.
    pub points: Vec<[f32; 3]>,
    /// Outward unit normals, one per point.
    pub normals: Vec<[f32; 3]>,
    /// Symmetry rotations.
    pub symmetry: Symmetry,
    /// The solid primitives (empty for a model loaded from a PLY); the renderer uses them.
    pub parts: Vec<Part>,
}

/// Default surface sampling spacing for the constructors, metres.
pub const DEFAULT_SAMPLE_SPACING_M: f64 = 0.0025;

impl ObjectModel {
    /// A model from primitives: samples their outer surface every `spacing_m` metres (faces
    /// hidden inside or against another part are dropped).
    pub fn from_parts(
        id: &str,
        kind: &str,
        parts: Vec<Part>,
        color_rgb: [u8; 3],
        symmetry: Symmetry,
        spacing_m: f64,
    ) -> Self {
        let mut points = Vec::new();
        let mut normals = Vec::new();
        for (k, part) in parts.iter().enumerate() {
            let mut local = Vec::new();
            sample_shape(&part.shape, spacing_m, &mut local);
            for (p, n) in local {
                let pw = part.pose * Point3::from(p);
                let nw = part.pose.rotation * n;
                let probe = pw + nw * 1e-4;
                let hidden = parts.iter().enumerate().any(|(j, o)| {
                    j != k && o.shape.contains(&o.pose.inverse_transform_point(&probe))
                });
                if !hidden {
                    points.push([pw.x as f32, pw.y as f32, pw.z as f32]);
                    normals.push([nw.x as f32, nw.y as f32, nw.z as f32]);
                }
            }
        }
        Self {
            id: id.into(),
            kind: kind.into(),
            dimensions: BTreeMap::new(),
            color_rgb,
            points,
            normals,
            symmetry,
            parts,
        }
    }

    /// A box of half extents `half_extents_m` (x, y, z), metres.
    pub fn cuboid(id: &str, half_extents_m: [f64; 3], color_rgb: [u8; 3], spacing_m: f64) -> Self {
        let mut m = Self::from_parts(
            id,
            "box",
            vec![Part::at(Shape::Box { half_extents_m }, [0.0; 3])],
            color_rgb,
            Symmetry::for_box(half_extents_m),
            spacing_m,
        );
        m.dimensions
            .insert("half_extents_m".into(), half_extents_m.to_vec());
        m
    }

    /// A cube of half size `half_size_m` (24 symmetry rotations).
    pub fn cube(id: &str, half_size_m: f64, color_rgb: [u8; 3], spacing_m: f64) -> Self {
        Self::cuboid(id, [half_size_m; 3], color_rgb, spacing_m)
    }

    /// A cylinder along z (spin symmetry plus the upside-down half-turn).
    pub fn cylinder(
        id: &str,
        radius_m: f64,
        half_height_m: f64,
        color_rgb: [u8; 3],
        spacing_m: f64,
    ) -> Self {
        let mut m = Self::from_parts(
            id,
            "cylinder",
            vec![Part::at(
                Shape::Cylinder {
                    radius_m,
                    half_height_m,
                },
                [0.0; 3],
            )],
            color_rgb,
            Symmetry::cylinder(),
            spacing_m,
        );
        m.dimensions.insert("radius_m".into(), vec![radius_m]);
        m.dimensions
            .insert("half_height_m".into(), vec![half_height_m]);
        m
    }

    /// The Coffee task's pod: a cylinder of radius 0.0243 m and half-height 0.0231 m.
    pub fn pod(id: &str, color_rgb: [u8; 3], spacing_m: f64) -> Self {
        let mut m = Self::cylinder(id, 0.0243, 0.0231, color_rgb, spacing_m);
        m.kind = "pod".into();
        m
    }

    /// The Square task's nut: four walls around a square hole of inner half-width 0.02275 m,
    /// 0.02 m thick (tall), walls 0.01 m wide, and a 0.02 m wide handle along +x reaching
    /// 0.079 m from the hole centre (the model origin). With the handle the nut maps onto
    /// itself only under the identity and the half-turn about x (upside down); without it
    /// (`with_handle = false`, the ring alone) it has the square's 4 turns about z, times 2.
    pub fn square_nut(id: &str, color_rgb: [u8; 3], with_handle: bool, spacing_m: f64) -> Self {
        let inner = 0.02275;
        let wall = 0.01;
        let half_t = 0.01;
        let outer = inner + wall;
        let mid = inner + 0.5 * wall;
        let mut parts = vec![
            Part::at(
                Shape::Box {
                    half_extents_m: [0.5 * wall, outer, half_t],
                },
                [mid, 0.0, 0.0],
            ),
            Part::at(
                Shape::Box {
                    half_extents_m: [0.5 * wall, outer, half_t],
                },
                [-mid, 0.0, 0.0],
            ),
            Part::at(
                Shape::Box {
                    half_extents_m: [outer, 0.5 * wall, half_t],
                },
                [0.0, mid, 0.0],
            ),
            Part::at(
                Shape::Box {
                    half_extents_m: [outer, 0.5 * wall, half_t],
                },
                [0.0, -mid, 0.0],
            ),
        ];
        let symmetry = if with_handle {
            let reach = 0.079;
            let half_len = 0.5 * (reach - outer);
            parts.push(Part::at(
                Shape::Box {
                    half_extents_m: [half_len, 0.01, half_t],
                },
                [outer + half_len, 0.0, 0.0],
            ));
            Symmetry {
                rotations: vec![Matrix3::identity(), rot_x(PI)],
                continuous_axis: None,
            }
        } else {
            Symmetry::for_box([outer, outer, half_t])
        };
        let mut m = Self::from_parts(id, "nut", parts, color_rgb, symmetry, spacing_m);
        m.dimensions.insert("hole_half_width_m".into(), vec![inner]);
        m.dimensions
            .insert("thickness_m".into(), vec![2.0 * half_t]);
        m.dimensions.insert("wall_width_m".into(), vec![wall]);
        if with_handle {
            m.dimensions.insert("handle_reach_m".into(), vec![0.079]);
        }
        m
    }

    /// Axis-aligned bounds of the sample points in the model frame: (min, max), metres.
    pub fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in &self.points {
            for d in 0..3 {
                lo[d] = lo[d].min(f64::from(p[d]));
                hi[d] = hi[d].max(f64::from(p[d]));
            }
        }
        (lo, hi)
    }

    /// Checks that every listed symmetry rotation maps the sample points onto themselves within
    /// `tolerance_m`; returns the largest deviation found, metres.
    pub fn symmetry_deviation_m(&self) -> f64 {
        let tree = KdTree::build(&self.points);
        let mut worst = 0.0f64;
        for r in &self.symmetry.rotations {
            for p in &self.points {
                let q = r * crate::util::v64(*p);
                let (_, d2) = tree
                    .nearest([q.x as f32, q.y as f32, q.z as f32])
                    .unwrap_or((0, 0.0));
                worst = worst.max(f64::from(d2).sqrt());
            }
        }
        worst
    }
}

fn sample_shape(shape: &Shape, s: f64, out: &mut Vec<(Vector3<f64>, Vector3<f64>)>) {
    match *shape {
        Shape::Box { half_extents_m: h } => {
            for axis in 0..3 {
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                let nu = ((2.0 * h[u] / s).round() as usize).max(1);
                let nv = ((2.0 * h[v] / s).round() as usize).max(1);
                for sign in [-1.0, 1.0] {
                    for i in 0..nu {
                        for j in 0..nv {
                            let mut p = Vector3::zeros();
                            p[axis] = sign * h[axis];
                            p[u] = -h[u] + (i as f64 + 0.5) * 2.0 * h[u] / nu as f64;
                            p[v] = -h[v] + (j as f64 + 0.5) * 2.0 * h[v] / nv as f64;
                            let mut n = Vector3::zeros();
                            n[axis] = sign;
                            out.push((p, n));
                        }
                    }
                }
            }
        }
        Shape::Cylinder {
            radius_m: r,
            half_height_m: hh,
        } => {
            let nt = ((TAU * r / s).round() as usize).max(6);
            let nz = ((2.0 * hh / s).round() as usize).max(1);
            for i in 0..nt {
                let a = TAU * (i as f64 + 0.5) / nt as f64;
                let n = Vector3::new(a.cos(), a.sin(), 0.0);
                for j in 0..nz {
                    let z = -hh + (j as f64 + 0.5) * 2.0 * hh / nz as f64;
                    out.push((Vector3::new(r * n.x, r * n.y, z), n));
                }
            }
            let nr = ((r / s).round() as usize).max(1);
            for sign in [-1.0, 1.0] {
                for k in 0..nr {
                    let rk = (k as f64 + 0.5) * r / nr as f64;
                    let m = ((TAU * rk / s).round() as usize).max(1);
                    for i in 0..m {
                        let a = TAU * (i as f64 + 0.5 * (k % 2) as f64) / m as f64;
                        out.push((
                            Vector3::new(rk * a.cos(), rk * a.sin(), sign * hh),
                            Vector3::new(0.0, 0.0, sign),
                        ));
                    }
                }
            }
        }
    }
}

/// One entry of the models JSON (see [`load_models_json`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ModelEntry {
    /// Kind (`box`, `cylinder`, `pod`, `nut`, `mug`, …).
    pub kind: String,
    /// Named dimensions, metres (numbers or arrays of numbers).
    #[serde(default)]
    pub dimensions: BTreeMap<String, serde_json::Value>,
    /// Colour: three numbers, 0–255 integers (or 0–1 if any is fractional).
    pub color: Vec<f64>,
    /// The surface PLY, relative to the JSON file's folder.
    pub file: String,
    /// Symmetry rotations, each a row-major 3×3 matrix.
    #[serde(default)]
    pub symmetry_rotations: Vec<[[f64; 3]; 3]>,
    /// Optional axis of continuous symmetry (model frame), e.g. `[0, 0, 1]` for a cylinder's spin.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub continuous_symmetry_axis: Option<[f64; 3]>,
}

fn json_err(path: &Path, reason: impl Into<String>) -> PerceptionError {
    PerceptionError::Json {
        origin: path.display().to_string(),
        reason: reason.into(),
    }
}

/// Loads the bench's models JSON: an object mapping each model id to a [`ModelEntry`] (`kind`,
/// `dimensions`, `color`, `file`, `symmetry_rotations`; a top-level `{"models": {…}}` wrapper
/// is accepted too). Each PLY holds the surface points `x y z`, normals `nx ny nz` (estimated
/// from neighbours when absent; oriented away from the origin, which is wrong on concave
/// parts) and optionally `red green blue`, in the model frame. Models are returned sorted by id.
///
/// # Errors
/// [`PerceptionError::Io`], [`PerceptionError::Json`] (bad JSON, bad colour, non-rotation
/// matrix, empty PLY), [`PerceptionError::Ply`].
pub fn load_models_json(path: &Path) -> Result<Vec<ObjectModel>, PerceptionError> {
    let text = std::fs::read_to_string(path).map_err(|e| PerceptionError::io(path, e))?;
    let mut value: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| json_err(path, e.to_string()))?;
    if let Some(inner) = value
        .get_mut("models")
        .filter(|v| v.is_object())
        .map(serde_json::Value::take)
    {
        value = inner;
    }
    let entries: BTreeMap<String, ModelEntry> =
        serde_json::from_value(value).map_err(|e| json_err(path, e.to_string()))?;
    if entries.is_empty() {
        // Nothing to match clusters against: every estimate would be empty, silently.
        return Err(json_err(
            path,
            "no models: the file must map at least one model id to a model",
        ));
    }
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut out = Vec::with_capacity(entries.len());
    for (id, e) in entries {
        out.push(model_from_entry(&id, &e, dir, path)?);
    }
    Ok(out)
}

fn model_from_entry(
    id: &str,
    e: &ModelEntry,
    dir: &Path,
    path: &Path,
) -> Result<ObjectModel, PerceptionError> {
    if e.color.len() != 3 || e.color.iter().any(|c| !(0.0..=255.0).contains(c)) {
        return Err(json_err(
            path,
            format!("model {id}: color must be three numbers in 0–255 or 0–1"),
        ));
    }
    let fractional = e.color.iter().any(|c| c.fract() != 0.0);
    let scale = if fractional { 255.0 } else { 1.0 };
    let color_rgb = [0, 1, 2].map(|k| (e.color[k] * scale).round().clamp(0.0, 255.0) as u8);
    let mut rotations = Vec::new();
    for (k, m) in e.symmetry_rotations.iter().enumerate() {
        let r = Matrix3::from_fn(|i, j| m[i][j]);
        if (r.transpose() * r - Matrix3::identity()).norm() > 1e-4 || r.determinant() < 0.0 {
            return Err(json_err(
                path,
                format!("model {id}: symmetry_rotations[{k}] is not a rotation"),
            ));
        }
        rotations.push(r);
    }
    if !rotations
        .iter()
        .any(|r| (r - Matrix3::identity()).norm() < 1e-6)
    {
        rotations.insert(0, Matrix3::identity());
    }
    let ply = read_ply(&dir.join(&e.file))?;
    let finite: Vec<usize> = (0..ply.points.len())
        .filter(|&i| ply.points[i].iter().all(|v| v.is_finite()))
        .collect();
    if finite.is_empty() {
        return Err(json_err(
            path,
            format!("model {id}: {} has no finite points", e.file),
        ));
    }
    let points: Vec<[f32; 3]> = finite.iter().map(|&i| ply.points[i]).collect();
    let normals = match &ply.normals {
        Some(n) => finite.iter().map(|&i| normalize3(n[i])).collect(),
        None => estimate_normals(&points),
    };
    let dimensions = e
        .dimensions
        .iter()
        .map(|(k, v)| {
            let nums = match v {
                serde_json::Value::Number(n) => n.as_f64().into_iter().collect(),
                serde_json::Value::Array(a) => {
                    a.iter().filter_map(serde_json::Value::as_f64).collect()
                }
                _ => Vec::new(),
            };
            (k.clone(), nums)
        })
        .collect();
    Ok(ObjectModel {
        id: id.to_owned(),
        kind: e.kind.clone(),
        dimensions,
        color_rgb,
        points,
        normals,
        symmetry: Symmetry {
            rotations,
            continuous_axis: e
                .continuous_symmetry_axis
                .map(|a| Vector3::from(a).normalize()),
        },
        parts: Vec::new(),
    })
}

fn normalize3(n: [f32; 3]) -> [f32; 3] {
    let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    if l > 0.0 {
        n.map(|v| v / l)
    } else {
        [0.0, 0.0, 1.0]
    }
}

/// Estimates normals by PCA over neighbours (radius: 2.5 × the median nearest-neighbour
/// spacing), oriented away from the origin.
pub fn estimate_normals(points: &[[f32; 3]]) -> Vec<[f32; 3]> {
    let tree = KdTree::build(points);
    let mut nn: Vec<f32> = points
        .iter()
        .enumerate()
        .filter_map(|(i, p)| {
            let mut v = Vec::new();
            tree.within_radius(*p, 0.01, &mut v);
            v.iter()
                .filter(|&&j| j != i)
                .map(|&j| dist(points[j], *p))
                .reduce(f32::min)
        })
        .collect();
    nn.sort_by(f32::total_cmp);
    let radius = nn.get(nn.len() / 2).copied().unwrap_or(0.003) * 2.5;
    let mut idx = Vec::new();
    points
        .iter()
        .map(|p| {
            idx.clear();
            tree.within_radius(*p, radius, &mut idx);
            let pts: Vec<Vector3<f64>> = idx.iter().map(|&j| crate::util::v64(points[j])).collect();
            let c = pts.iter().sum::<Vector3<f64>>() / pts.len().max(1) as f64;
            let cov = pts
                .iter()
                .fold(Matrix3::zeros(), |a, v| a + (v - c) * (v - c).transpose());
            let e = nalgebra::SymmetricEigen::new(cov);
            let mut n: Vector3<f64> = e.eigenvectors.column(e.eigenvalues.imin()).into_owned();
            if n.dot(&crate::util::v64(*p)) < 0.0 {
                n = -n;
            }
            [n.x as f32, n.y as f32, n.z as f32]
        })
        .collect()
}

fn dist(a: [f32; 3], b: [f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Writes models in the bench's format: `<dir>/<file_name>` (the JSON) and one
/// `<dir>/<id>.ply` per model (x y z nx ny nz red green blue, binary little-endian).
///
/// # Errors
/// [`PerceptionError::Io`] on write failures.
pub fn save_models_json(
    models: &[ObjectModel],
    dir: &Path,
    file_name: &str,
) -> Result<std::path::PathBuf, PerceptionError> {
    std::fs::create_dir_all(dir).map_err(|e| PerceptionError::io(dir, e))?;
    let mut map = BTreeMap::new();
    for m in models {
        let file = format!("{}.ply", m.id);
        let colors = vec![m.color_rgb; m.points.len()];
        write_ply(&dir.join(&file), &m.points, Some(&m.normals), Some(&colors))?;
        map.insert(
            m.id.clone(),
            ModelEntry {
                kind: m.kind.clone(),
                dimensions: m
                    .dimensions
                    .iter()
                    .map(|(k, v)| (k.clone(), serde_json::json!(v)))
                    .collect(),
                color: m.color_rgb.iter().map(|&c| f64::from(c)).collect(),
                file,
                symmetry_rotations: m
                    .symmetry
                    .rotations
                    .iter()
                    .map(|r| std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)])))
                    .collect(),
                continuous_symmetry_axis: m.symmetry.continuous_axis.map(|a| [a.x, a.y, a.z]),
            },
        );
    }
    let path = dir.join(file_name);
    let text = serde_json::to_string_pretty(&map).map_err(|e| json_err(&path, e.to_string()))?;
    std::fs::write(&path, text).map_err(|e| PerceptionError::io(&path, e))?;
    Ok(path)
}

/// A pose from a position (metres) and a yaw about world z (radians).
pub fn pose_xyz_yaw(xyz_m: [f64; 3], yaw_rad: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(xyz_m[0], xyz_m[1], xyz_m[2]),
        UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn symmetry_groups_have_the_right_sizes_and_hold() {
        assert_eq!(Symmetry::cube_group().len(), 24);
        let cube = ObjectModel::cube("c", 0.02, [255, 0, 0], 0.002);
        assert_eq!(cube.symmetry.rotations.len(), 24);
        assert!(cube.symmetry_deviation_m() < 1e-6);
        assert_eq!(cube.symmetry.z_fold(), Some(4));
        let prism = ObjectModel::cuboid("p", [0.016, 0.016, 0.065], [0; 3], 0.002);
        assert_eq!(prism.symmetry.rotations.len(), 8);
        assert!(prism.symmetry_deviation_m() < 1e-6);
        let slab = ObjectModel::cuboid("s", [0.01, 0.02, 0.03], [0; 3], 0.002);
        assert_eq!(slab.symmetry.rotations.len(), 4);
        assert_eq!(slab.symmetry.z_fold(), Some(2));
        let nut = ObjectModel::square_nut("n", [0; 3], true, 0.002);
        assert_eq!(nut.symmetry.rotations.len(), 2);
        assert!(nut.symmetry_deviation_m() < 1e-6);
        let ring = ObjectModel::square_nut("r", [0; 3], false, 0.002);
        assert_eq!(ring.symmetry.rotations.len(), 8);
        assert_eq!(ring.symmetry.z_fold(), Some(4));
        assert!(ring.symmetry_deviation_m() < 1e-6);
        let pod = ObjectModel::pod("pod", [0; 3], 0.002);
        assert_eq!(pod.symmetry.z_fold(), None);
    }

    #[test]
    fn nut_geometry_matches_the_task_facts() {
        let nut = ObjectModel::square_nut("n", [0; 3], true, 0.001);
        let (lo, hi) = nut.bounds();
        assert!((hi[0] - 0.079).abs() < 1e-6, "handle reach {}", hi[0]);
        assert!((lo[0] + 0.03275).abs() < 1e-6 && (hi[1] - 0.03275).abs() < 1e-6);
        assert!((hi[2] - 0.01).abs() < 1e-6 && (lo[2] + 0.01).abs() < 1e-6);
        // The hole is empty: no surface points strictly inside |x|, |y| < 0.02275.
        assert!(!nut
            .points
            .iter()
            .any(|p| p[0].abs() < 0.0227 && p[1].abs() < 0.0227 && p[2].abs() < 0.0099));
        // Hidden faces are dropped: no point lies inside the solid.
        for (p, n) in nut.points.iter().zip(&nut.normals) {
            let probe = Point3::new(
                f64::from(p[0] - 1e-4 * n[0]),
                f64::from(p[1] - 1e-4 * n[1]),
                f64::from(p[2] - 1e-4 * n[2]),
            );
            assert!(nut.parts.iter().any(|part| part
                .shape
                .contains(&part.pose.inverse_transform_point(&probe))));
        }
    }

    #[test]
    fn symmetric_rotation_error() {
        let cube = Symmetry::for_box([0.02; 3]);
        let truth = *Rotation3::from_euler_angles(0.1, -0.2, 0.7).matrix();
        let equivalent = truth * Symmetry::cube_group()[13];
        assert!(cube.rotation_error_rad(&equivalent, &truth) < 1e-9);
        let off = *Rotation3::from_euler_angles(0.0, 0.0, 0.05).matrix() * truth;
        assert!((cube.rotation_error_rad(&off, &truth) - 0.05).abs() < 1e-9);
        let cyl = Symmetry::cylinder();
        let spun = truth * *Rotation3::from_euler_angles(0.0, 0.0, 2.0).matrix();
        assert!(cyl.rotation_error_rad(&spun, &truth) < 1e-7);
        let tilted = truth * rot_x(0.1);
        assert!((cyl.rotation_error_rad(&tilted, &truth) - 0.1).abs() < 1e-7);
        assert!((Symmetry::none().rotation_error_rad(&spun, &truth) - 2.0).abs() < 1e-9);
    }

    #[test]
    fn models_json_round_trip() {
        let dir = std::env::temp_dir().join(format!("perc-models-{}", std::process::id()));
        let models = vec![
            ObjectModel::cube("cube_a", 0.02, [200, 20, 20], 0.004),
            ObjectModel::pod("pod", [120, 70, 30], 0.004),
        ];
        let path = save_models_json(&models, &dir, "models.json").unwrap();
        let loaded = load_models_json(&path).unwrap();
        assert_eq!(loaded.len(), 2);
        assert_eq!(loaded[0].id, "cube_a");
        assert_eq!(loaded[0].points, models[0].points);
        assert_eq!(loaded[0].symmetry.rotations.len(), 24);
        assert_eq!(loaded[1].symmetry.continuous_axis, Some(Vector3::z()));
        assert_eq!(loaded[1].color_rgb, [120, 70, 30]);
        // Bad rotation matrix → Json error naming the model.
        let bad = r#"{"x": {"kind": "box", "color": [1, 2, 3], "file": "cube_a.ply", "symmetry_rotations": [[[2,0,0],[0,1,0],[0,0,1]]]}}"#;
        std::fs::write(dir.join("bad.json"), bad).unwrap();
        assert!(matches!(
            load_models_json(&dir.join("bad.json")),
            Err(PerceptionError::Json { .. })
        ));
        // No model at all (issue 15: `{}` gave an empty pipeline and exit 0).
        for empty in ["{}", r#"{"models": {}}"#] {
            std::fs::write(dir.join("empty.json"), empty).unwrap();
            let e = load_models_json(&dir.join("empty.json")).unwrap_err();
            assert!(e.to_string().contains("no models"), "{e}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn estimated_normals_of_a_cube_point_outward() {
        let cube = ObjectModel::cube("c", 0.02, [0; 3], 0.002);
        let est = estimate_normals(&cube.points);
        let good = est
            .iter()
            .zip(&cube.normals)
            .filter(|(a, b)| a[0] * b[0] + a[1] * b[1] + a[2] * b[2] > 0.9)
            .count();
        assert!(
            good as f64 > 0.85 * cube.points.len() as f64,
            "{good}/{}",
            cube.points.len()
        );
    }
}
