//! Object geometry beyond single primitives: sites (named frames), tubes (hollow cylinders as a
//! ring of boxes), grids (patterns of equal cubes, merged into few boxes) and revolute joints
//! carrying a child link (e.g. a hinged lid).

use nalgebra::{Point3, Translation3, Unit, UnitQuaternion, Vector3};
use serde::Deserialize;

use super::{PartDef, PoseSpec};
use crate::geometry::Shape;
use crate::se3::{pose_from_xyz_rpy, Pose};

/// A named frame on an object (or on a joint's link), like a MuJoCo site: the reference
/// points that success conditions measure (`coffee_machine.holder_axis`, `frame.tip`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiteDef {
    /// Name, unique within its object (links included); no `.`.
    pub name: String,
    /// Position in the object (or link) frame, metres.
    #[serde(default)]
    pub xyz: [f64; 3],
    /// Orientation in the object (or link) frame, radians.
    #[serde(default)]
    pub rpy: [f64; 3],
}

impl SiteDef {
    /// The site's pose in its object (or link) frame.
    pub fn pose(&self) -> Pose {
        pose_from_xyz_rpy(self.xyz, self.rpy)
    }
}

/// A hollow cylinder (cup wall, wrench ring) along the tube's local z, approximated by
/// `segments` boxes in a ring. Each box's inner face lies at `inner_radius_m` from the axis
/// (so the free bore is a regular polygon whose inscribed circle has that radius; its corners
/// reach `inner_radius_m / cos(π / segments)`), its outer face at `outer_radius_m`, and boxes
/// are wide enough that neighbours overlap: the wall has no gaps.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TubeDef {
    /// Distance from the axis to each box's inner face, metres.
    pub inner_radius_m: f64,
    /// Distance from the axis to each box's outer face, metres.
    pub outer_radius_m: f64,
    /// Half the tube's length along its axis, metres.
    pub half_length_m: f64,
    /// Number of boxes (at least 3).
    pub segments: u32,
    /// Angle of the first box's centre about the axis, radians.
    #[serde(default)]
    pub phase_rad: f64,
    /// Position of the tube's centre in the object frame.
    #[serde(default)]
    pub xyz: [f64; 3],
    /// Orientation of the tube in the object frame (its axis is the rotated z).
    #[serde(default)]
    pub rpy: [f64; 3],
}

impl TubeDef {
    pub(crate) fn validate(&self) -> Result<(), String> {
        let dims = [self.inner_radius_m, self.outer_radius_m, self.half_length_m];
        if !dims.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(format!(
                "radii and half_length_m must be finite and > 0, got {dims:?}"
            ));
        }
        if self.inner_radius_m >= self.outer_radius_m {
            return Err(format!(
                "inner_radius_m {} must be below outer_radius_m {}",
                self.inner_radius_m, self.outer_radius_m
            ));
        }
        if self.segments < 3 {
            return Err(format!("segments {} must be at least 3", self.segments));
        }
        if !self.phase_rad.is_finite() || !super::finite(&self.xyz) || !super::finite(&self.rpy) {
            return Err("phase_rad, xyz and rpy must be finite".into());
        }
        Ok(())
    }

    /// The boxes, at poses in the object frame.
    pub fn boxes(&self) -> Vec<(Pose, Shape)> {
        let frame = pose_from_xyz_rpy(self.xyz, self.rpy);
        let n = f64::from(self.segments);
        let half_width = self.outer_radius_m * (std::f64::consts::PI / n).tan();
        let half_radial = 0.5 * (self.outer_radius_m - self.inner_radius_m);
        let mid = 0.5 * (self.outer_radius_m + self.inner_radius_m);
        (0..self.segments)
            .map(|k| {
                let phi = self.phase_rad + 2.0 * std::f64::consts::PI * f64::from(k) / n;
                let local = Pose::from_parts(
                    Translation3::new(mid * phi.cos(), mid * phi.sin(), 0.0),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), phi),
                );
                (
                    frame * local,
                    Shape::Cuboid {
                        half_extents_m: Vector3::new(half_radial, half_width, self.half_length_m),
                    },
                )
            })
            .collect()
    }
}

/// A pattern of equal cubes (like a Lego brick), as in the three-piece assembly. `layers[0]`
/// is the bottom layer; each layer lists its rows from +y to −y, each row its cells from −x
/// to +x, `#` for a cube and `.` for a hole. The pattern is centred on the grid's frame: cell
/// (layer l, row r, column c) is the cube of half-size `unit_half_m` centred at
/// `2·unit_half_m · (c − (columns − 1)/2, (rows − 1)/2 − r, l − (layers − 1)/2)`.
/// [`GridDef::boxes`] merges the cubes into few boxes covering exactly the same cells.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridDef {
    /// Half the edge of one cube, metres.
    pub unit_half_m: f64,
    /// Layers, bottom first; rows, +y first; cells, −x first (`#` solid, `.` empty).
    pub layers: Vec<Vec<String>>,
    /// Position of the pattern's centre in the object frame.
    #[serde(default)]
    pub xyz: [f64; 3],
    /// Orientation of the pattern in the object frame.
    #[serde(default)]
    pub rpy: [f64; 3],
}

impl GridDef {
    pub(crate) fn validate(&self) -> Result<(), String> {
        if !(self.unit_half_m.is_finite() && self.unit_half_m > 0.0) {
            return Err(format!("unit_half_m {} must be > 0", self.unit_half_m));
        }
        if !super::finite(&self.xyz) || !super::finite(&self.rpy) {
            return Err("xyz and rpy must be finite".into());
        }
        let rows = self.layers.first().map_or(0, Vec::len);
        let cols = self
            .layers
            .first()
            .and_then(|l| l.first())
            .map_or(0, |r| r.chars().count());
        if rows == 0 || cols == 0 {
            return Err("layers must hold at least one non-empty row".into());
        }
        for (l, layer) in self.layers.iter().enumerate() {
            if layer.len() != rows {
                return Err(format!(
                    "layers[{l}] has {} rows, layers[0] has {rows}",
                    layer.len()
                ));
            }
            for (r, row) in layer.iter().enumerate() {
                if row.chars().count() != cols {
                    return Err(format!(
                        "layers[{l}][{r}] {row:?} has {} cells, expected {cols}",
                        row.chars().count()
                    ));
                }
                if let Some(c) = row.chars().find(|c| *c != '#' && *c != '.') {
                    return Err(format!(
                        "layers[{l}][{r}] {row:?}: {c:?} is neither '#' nor '.'"
                    ));
                }
            }
        }
        if self.cells().is_empty() {
            return Err("the pattern has no '#' cell".into());
        }
        Ok(())
    }

    fn dims(&self) -> (usize, usize, usize) {
        let rows = self.layers.first().map_or(0, Vec::len);
        let cols = self
            .layers
            .first()
            .and_then(|l| l.first())
            .map_or(0, |r| r.chars().count());
        (self.layers.len(), rows, cols)
    }

    fn filled(&self, l: usize, r: usize, c: usize) -> bool {
        self.layers[l][r].chars().nth(c) == Some('#')
    }

    /// The solid cells as `[layer, row, column]`.
    pub fn cells(&self) -> Vec<[usize; 3]> {
        let (nl, nr, nc) = self.dims();
        let mut out = Vec::new();
        for l in 0..nl {
            for r in 0..nr {
                for c in 0..nc {
                    if self.layers[l]
                        .get(r)
                        .is_some_and(|row| row.chars().nth(c) == Some('#'))
                    {
                        out.push([l, r, c]);
                    }
                }
            }
        }
        out
    }

    /// Centre of a cell in the grid's own frame.
    pub fn cell_center(&self, layer: usize, row: usize, col: usize) -> Point3<f64> {
        let (nl, nr, nc) = self.dims();
        let u = 2.0 * self.unit_half_m;
        Point3::new(
            u * (col as f64 - (nc as f64 - 1.0) / 2.0),
            u * ((nr as f64 - 1.0) / 2.0 - row as f64),
            u * (layer as f64 - (nl as f64 - 1.0) / 2.0),
        )
    }

    /// Boxes (poses in the object frame) whose union is exactly the solid cells: greedy
    /// rectangles per layer (widest run first, then as many equal rows as follow), then equal
    /// rectangles in consecutive layers merged into one box.
    pub fn boxes(&self) -> Vec<(Pose, Shape)> {
        let (nl, nr, nc) = self.dims();
        // (layer, row, col, rows, cols)
        let mut rects: Vec<(usize, usize, usize, usize, usize)> = Vec::new();
        for l in 0..nl {
            let mut used = vec![vec![false; nc]; nr];
            for r in 0..nr {
                for c in 0..nc {
                    if used[r][c] || !self.filled(l, r, c) {
                        continue;
                    }
                    let mut w = 1;
                    while c + w < nc && self.filled(l, r, c + w) && !used[r][c + w] {
                        w += 1;
                    }
                    let mut h = 1;
                    while r + h < nr
                        && (c..c + w).all(|cc| self.filled(l, r + h, cc) && !used[r + h][cc])
                    {
                        h += 1;
                    }
                    for row in used.iter_mut().skip(r).take(h) {
                        for cell in row.iter_mut().skip(c).take(w) {
                            *cell = true;
                        }
                    }
                    rects.push((l, r, c, h, w));
                }
            }
        }
        // Merge identical rectangles of consecutive layers: (first layer, depth, r, c, h, w).
        let mut blocks: Vec<(usize, usize, usize, usize, usize, usize)> = Vec::new();
        for (l, r, c, h, w) in rects {
            if let Some(b) = blocks
                .iter_mut()
                .find(|b| b.0 + b.1 == l && (b.2, b.3, b.4, b.5) == (r, c, h, w))
            {
                b.1 += 1;
            } else {
                blocks.push((l, 1, r, c, h, w));
            }
        }
        let frame = pose_from_xyz_rpy(self.xyz, self.rpy);
        let u = self.unit_half_m;
        blocks
            .into_iter()
            .map(|(l, d, r, c, h, w)| {
                let lo = self.cell_center(l, r + h - 1, c);
                let hi = self.cell_center(l + d - 1, r, c + w - 1);
                let centre = nalgebra::center(&lo, &hi);
                (
                    frame
                        * Pose::from_parts(
                            Translation3::from(centre.coords),
                            UnitQuaternion::identity(),
                        ),
                    Shape::Cuboid {
                        half_extents_m: Vector3::new(u * w as f64, u * h as f64, u * d as f64),
                    },
                )
            })
            .collect()
    }
}

/// The kind of a joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JointKind {
    /// Rotation about `axis` (radians).
    #[default]
    Revolute,
}

/// A joint of an articulated object and the link it carries (e.g. the coffee machine's lid on
/// its hinge). The link frame is `origin · Rot(axis, q)` in the object frame, `q` the joint
/// position; its parts and sites are given in the link frame. The joint position is part of
/// the scene state ([`super::WorldState::joints`], keyed by the joint's name, which is unique in
/// the task).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointDef {
    /// Joint name, unique within the task (the key of its position in the state).
    pub name: String,
    /// Name of the link it carries (e.g. `lid`), unique within the object.
    pub link: String,
    /// Joint kind (only `revolute` so far).
    #[serde(default)]
    pub kind: JointKind,
    /// Joint frame in the object frame at q = 0.
    pub origin: PoseSpec,
    /// Rotation axis in the joint frame (normalised on use).
    pub axis: [f64; 3],
    /// Position limits `[low, high]`, radians.
    pub range_rad: [f64; 2],
    /// Position at the start of an episode, radians.
    pub initial_rad: f64,
    /// Colour of the link (the object's colour if absent).
    #[serde(default)]
    pub rgba: Option<[f64; 4]>,
    /// Mass of the link, kilograms (for physics).
    #[serde(default)]
    pub mass_kg: Option<f64>,
    /// The link's primitives, in the link frame.
    #[serde(default)]
    pub parts: Vec<PartDef>,
    /// The link's sites, in the link frame.
    #[serde(default)]
    pub sites: Vec<SiteDef>,
}

impl JointDef {
    /// The unit rotation axis (joint frame). Validation guarantees a non-zero axis.
    pub fn axis_unit(&self) -> Unit<Vector3<f64>> {
        Unit::new_normalize(Vector3::from(self.axis))
    }

    /// The link frame in the object frame at joint position `q_rad`.
    pub fn link_pose(&self, q_rad: f64) -> Pose {
        self.origin.pose()
            * Pose::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&self.axis_unit(), q_rad),
            )
    }

    /// The link's shapes at poses in the link frame.
    pub fn shapes(&self) -> Vec<(Pose, Shape)> {
        self.parts.iter().map(PartDef::placed).collect()
    }
}
