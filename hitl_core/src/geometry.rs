//! Collision primitives with closed-form signed distances, axis-aligned bounding boxes, and
//! sphere covers of primitives.
//!
//! Every shape is centred on its local origin; capsules and cylinders have their axis along
//! local z, as in URDF (`length` there is twice `half_length` here).

use nalgebra::{Isometry3, Point3, Vector3};

/// A sphere (centre in some frame, radius in metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sphere {
    /// Centre.
    pub center: Point3<f64>,
    /// Radius, metres.
    pub radius_m: f64,
}

impl Sphere {
    /// A sphere at `center` with radius `radius_m`.
    pub fn new(center: Point3<f64>, radius_m: f64) -> Self {
        Self { center, radius_m }
    }

    /// The same sphere with its centre mapped by `pose`.
    #[inline]
    pub fn transformed(&self, pose: &Isometry3<f64>) -> Self {
        Self {
            center: pose * self.center,
            radius_m: self.radius_m,
        }
    }

    /// Signed distance between the surfaces of two spheres (negative when they overlap).
    #[inline]
    pub fn distance_to_sphere(&self, other: &Sphere) -> f64 {
        (self.center - other.center).norm() - self.radius_m - other.radius_m
    }

    /// Its axis-aligned bounding box.
    #[inline]
    pub fn aabb(&self) -> Aabb {
        let r = Vector3::repeat(self.radius_m);
        Aabb {
            min: self.center - r,
            max: self.center + r,
        }
    }
}

/// A collision primitive in its own frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Sphere centred at the origin.
    Sphere {
        /// Radius, metres.
        radius_m: f64,
    },
    /// Capsule: the points within `radius_m` of the segment from `(0, 0, −half_length_m)` to
    /// `(0, 0, +half_length_m)`.
    Capsule {
        /// Radius, metres.
        radius_m: f64,
        /// Half the length of the axis segment (without the caps), metres.
        half_length_m: f64,
    },
    /// Box centred at the origin, faces perpendicular to the local axes.
    Cuboid {
        /// Half extents along x, y, z, metres.
        half_extents_m: Vector3<f64>,
    },
    /// Solid cylinder along local z, centred at the origin.
    Cylinder {
        /// Radius, metres.
        radius_m: f64,
        /// Half the height, metres.
        half_length_m: f64,
    },
}

/// Why a shape's dimensions were rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShapeError {
    /// A dimension is negative, zero where it must not be, or not finite.
    #[error("invalid {shape} dimensions {dims:?}: they must be finite, radii > 0, lengths >= 0")]
    InvalidDimensions {
        /// The kind of shape.
        shape: &'static str,
        /// The rejected dimensions.
        dims: Vec<f64>,
    },
    /// Covering the shape with spheres at the requested tolerance needs too many spheres.
    #[error(
        "covering a {shape} within {max_overshoot_m} m needs {needed} spheres, more than the limit {limit}"
    )]
    TooManySpheres {
        /// The kind of shape.
        shape: &'static str,
        /// The requested tolerance, metres.
        max_overshoot_m: f64,
        /// How many spheres it would take.
        needed: usize,
        /// The limit.
        limit: usize,
    },
}

impl Shape {
    /// Checks that all dimensions are finite and sensible.
    pub fn validate(&self) -> Result<(), ShapeError> {
        let (name, dims, ok) = match *self {
            Shape::Sphere { radius_m } => ("sphere", vec![radius_m], radius_m > 0.0),
            Shape::Capsule {
                radius_m,
                half_length_m,
            } => (
                "capsule",
                vec![radius_m, half_length_m],
                radius_m > 0.0 && half_length_m >= 0.0,
            ),
            Shape::Cuboid { half_extents_m: h } => {
                ("box", vec![h.x, h.y, h.z], h.iter().all(|v| *v > 0.0))
            }
            Shape::Cylinder {
                radius_m,
                half_length_m,
            } => (
                "cylinder",
                vec![radius_m, half_length_m],
                radius_m > 0.0 && half_length_m > 0.0,
            ),
        };
        if ok && dims.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(ShapeError::InvalidDimensions { shape: name, dims })
        }
    }

    /// A short name of the kind of shape.
    pub fn kind_name(&self) -> &'static str {
        match self {
            Shape::Sphere { .. } => "sphere",
            Shape::Capsule { .. } => "capsule",
            Shape::Cuboid { .. } => "box",
            Shape::Cylinder { .. } => "cylinder",
        }
    }

    /// Exact signed distance from a point (in the shape's frame) to the surface: positive
    /// outside, negative inside.
    #[inline]
    pub fn signed_distance(&self, p: &Point3<f64>) -> f64 {
        match *self {
            Shape::Sphere { radius_m } => p.coords.norm() - radius_m,
            Shape::Capsule {
                radius_m,
                half_length_m,
            } => {
                let z = p.z.clamp(-half_length_m, half_length_m);
                Vector3::new(p.x, p.y, p.z - z).norm() - radius_m
            }
            Shape::Cuboid { half_extents_m: h } => {
                let q = p.coords.abs() - h;
                let outside = q.sup(&Vector3::zeros()).norm();
                let inside = q.x.max(q.y).max(q.z).min(0.0);
                outside + inside
            }
            Shape::Cylinder {
                radius_m,
                half_length_m,
            } => {
                let dr = (p.x * p.x + p.y * p.y).sqrt() - radius_m;
                let dz = p.z.abs() - half_length_m;
                let outside = (dr.max(0.0).powi(2) + dz.max(0.0).powi(2)).sqrt();
                outside + dr.max(dz).min(0.0)
            }
        }
    }

    /// The bounding box in the shape's own frame.
    pub fn local_aabb(&self) -> Aabb {
        let h = match *self {
            Shape::Sphere { radius_m } => Vector3::repeat(radius_m),
            Shape::Capsule {
                radius_m,
                half_length_m,
            } => Vector3::new(radius_m, radius_m, radius_m + half_length_m),
            Shape::Cuboid { half_extents_m } => half_extents_m,
            Shape::Cylinder {
                radius_m,
                half_length_m,
            } => Vector3::new(radius_m, radius_m, half_length_m),
        };
        Aabb {
            min: Point3::from(-h),
            max: Point3::from(h),
        }
    }

    /// The world-frame bounding box of the shape placed at `pose`.
    pub fn aabb(&self, pose: &Isometry3<f64>) -> Aabb {
        self.local_aabb().transformed(pose)
    }

    /// The support value of the shape placed at `pose` along `direction`: the largest
    /// `direction · p` over the shape's points `p` (exact for every primitive; `direction`
    /// need not be unit length). For example `-s.max_along(&pose, &-Vector3::z())` is the
    /// height of the shape's lowest point.
    pub fn max_along(&self, pose: &Isometry3<f64>, direction: &Vector3<f64>) -> f64 {
        let c = pose.translation.vector.dot(direction);
        let local = pose.rotation.inverse() * direction;
        match *self {
            Shape::Sphere { radius_m } => c + radius_m * direction.norm(),
            Shape::Capsule {
                radius_m,
                half_length_m,
            } => c + half_length_m * local.z.abs() + radius_m * direction.norm(),
            Shape::Cuboid { half_extents_m: h } => {
                c + h.x * local.x.abs() + h.y * local.y.abs() + h.z * local.z.abs()
            }
            Shape::Cylinder {
                radius_m,
                half_length_m,
            } => c + half_length_m * local.z.abs() + radius_m * local.x.hypot(local.y),
        }
    }

    /// Radius of the smallest origin-centred sphere that contains the shape.
    pub fn bounding_radius_m(&self) -> f64 {
        match *self {
            Shape::Sphere { radius_m } => radius_m,
            Shape::Capsule {
                radius_m,
                half_length_m,
            } => radius_m + half_length_m,
            Shape::Cuboid { half_extents_m } => half_extents_m.norm(),
            Shape::Cylinder {
                radius_m,
                half_length_m,
            } => radius_m.hypot(half_length_m),
        }
    }

    /// Appends spheres (in the frame that `pose` maps the shape into) whose union contains the
    /// shape and reaches at most `max_overshoot_m` beyond its surface. Returns the bound on the
    /// overshoot actually achieved (≤ `max_overshoot_m`; 0 for a sphere). At most `max_spheres`
    /// spheres are produced, otherwise [`ShapeError::TooManySpheres`].
    ///
    /// Capsules become a chain of equal spheres along the axis; boxes and cylinders a grid of
    /// spheres, one circumscribing each grid cell that meets the shape.
    pub fn cover_with_spheres(
        &self,
        pose: &Isometry3<f64>,
        max_overshoot_m: f64,
        max_spheres: usize,
        out: &mut Vec<Sphere>,
    ) -> Result<f64, ShapeError> {
        self.validate()?;
        let tol = max_overshoot_m.max(1e-6);
        let too_many = |needed: usize| ShapeError::TooManySpheres {
            shape: self.kind_name(),
            max_overshoot_m,
            needed,
            limit: max_spheres,
        };
        match *self {
            Shape::Sphere { radius_m } => {
                out.push(Sphere::new(pose * Point3::origin(), radius_m));
                Ok(0.0)
            }
            Shape::Capsule {
                radius_m: r,
                half_length_m: h,
            } => {
                // Spheres of radius r' = sqrt(r² + (s/2)²) at spacing s cover the capsule;
                // their overshoot is r' − r, so s/2 ≤ sqrt((r + tol)² − r²).
                let half_gap_max = ((r + tol).powi(2) - r * r).sqrt();
                let n_gaps = if h == 0.0 {
                    0
                } else {
                    (h / half_gap_max).ceil() as usize
                };
                if n_gaps + 1 > max_spheres {
                    return Err(too_many(n_gaps + 1));
                }
                let half_gap = if n_gaps == 0 { 0.0 } else { h / n_gaps as f64 };
                let radius = (r * r + half_gap * half_gap).sqrt();
                for i in 0..=n_gaps {
                    let z = if n_gaps == 0 {
                        0.0
                    } else {
                        -h + 2.0 * h * i as f64 / n_gaps as f64
                    };
                    out.push(Sphere::new(pose * Point3::new(0.0, 0.0, z), radius));
                }
                Ok(radius - r)
            }
            Shape::Cuboid { half_extents_m: h } => self.grid_cover(&h, pose, tol, max_spheres, out),
            Shape::Cylinder {
                radius_m: r,
                half_length_m: hz,
            } => self.grid_cover(&Vector3::new(r, r, hz), pose, tol, max_spheres, out),
        }
    }

    /// Covers the shape with the circumscribed spheres of the cells of a regular grid over its
    /// bounding box (half extents `bbox`) that meet the shape. Because the signed distance is
    /// 1-Lipschitz, a cell sphere of radius ρ centred at `c` reaches at most `sdf(c) + ρ` beyond
    /// the surface; the grid is refined until the largest such bound is within `tol`.
    fn grid_cover(
        &self,
        bbox: &Vector3<f64>,
        pose: &Isometry3<f64>,
        tol: f64,
        max_spheres: usize,
        out: &mut Vec<Sphere>,
    ) -> Result<f64, ShapeError> {
        let mut target = 2.0 * tol;
        loop {
            let mut counts = [1usize; 3];
            let mut half = Vector3::zeros();
            for i in 0..3 {
                counts[i] = ((2.0 * bbox[i]) / target).ceil().max(1.0) as usize;
                half[i] = bbox[i] / counts[i] as f64;
            }
            let rho = half.norm();
            let cells = counts[0]
                .saturating_mul(counts[1])
                .saturating_mul(counts[2]);
            let mut kept = Vec::new();
            let mut over = 0.0f64;
            if cells <= max_spheres.saturating_mul(2) {
                for ix in 0..counts[0] {
                    for iy in 0..counts[1] {
                        for iz in 0..counts[2] {
                            let c = cell_center(bbox, &half, [ix, iy, iz]);
                            if self.cell_meets(&c, &half) {
                                over = over.max(self.signed_distance(&c) + rho);
                                kept.push(c);
                            }
                        }
                    }
                }
            }
            if kept.len() > max_spheres || kept.is_empty() {
                let needed = if kept.is_empty() { cells } else { kept.len() };
                return Err(ShapeError::TooManySpheres {
                    shape: self.kind_name(),
                    max_overshoot_m: tol,
                    needed,
                    limit: max_spheres,
                });
            }
            if over <= tol {
                out.extend(kept.iter().map(|c| Sphere::new(pose * c, rho)));
                return Ok(over.max(0.0));
            }
            target *= 0.8;
        }
    }

    /// Whether the axis-aligned cell centred at `c` with half-size `half` meets the shape
    /// (exact for boxes and cylinders, whose grids are aligned with them).
    fn cell_meets(&self, c: &Point3<f64>, half: &Vector3<f64>) -> bool {
        match *self {
            Shape::Cylinder { radius_m, .. } => {
                let cx = (c.x.abs() - half.x).max(0.0);
                let cy = (c.y.abs() - half.y).max(0.0);
                cx * cx + cy * cy < radius_m * radius_m
            }
            _ => true,
        }
    }
}

fn cell_center(h: &Vector3<f64>, cell_half: &Vector3<f64>, idx: [usize; 3]) -> Point3<f64> {
    Point3::new(
        -h.x + cell_half.x * (2 * idx[0] + 1) as f64,
        -h.y + cell_half.y * (2 * idx[1] + 1) as f64,
        -h.z + cell_half.z * (2 * idx[2] + 1) as f64,
    )
}

/// An axis-aligned bounding box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// Lowest corner.
    pub min: Point3<f64>,
    /// Highest corner.
    pub max: Point3<f64>,
}

impl Aabb {
    /// The empty box (contains nothing; merging anything into it gives that thing's box).
    pub fn empty() -> Self {
        Self {
            min: Point3::from(Vector3::repeat(f64::INFINITY)),
            max: Point3::from(Vector3::repeat(f64::NEG_INFINITY)),
        }
    }

    /// Whether two boxes, each grown by `margin_m` / 2 on every side, overlap (touching counts).
    #[inline]
    pub fn intersects(&self, other: &Aabb, margin_m: f64) -> bool {
        self.min.x <= other.max.x + margin_m
            && other.min.x <= self.max.x + margin_m
            && self.min.y <= other.max.y + margin_m
            && other.min.y <= self.max.y + margin_m
            && self.min.z <= other.max.z + margin_m
            && other.min.z <= self.max.z + margin_m
    }

    /// The smallest box containing both.
    pub fn merged(&self, other: &Aabb) -> Aabb {
        Aabb {
            min: self.min.inf(&other.min),
            max: self.max.sup(&other.max),
        }
    }

    /// The box containing this box after mapping it by `pose`.
    pub fn transformed(&self, pose: &Isometry3<f64>) -> Aabb {
        let center = pose * nalgebra::center(&self.min, &self.max);
        let half = (self.max - self.min) * 0.5;
        let rot = pose.rotation.to_rotation_matrix();
        let abs = rot.matrix().abs();
        let ext = abs * half;
        Aabb {
            min: center - ext,
            max: center + ext,
        }
    }

    /// Lower bound on the distance between a point and any point of the box (0 inside).
    #[inline]
    pub fn distance_to_point(&self, p: &Point3<f64>) -> f64 {
        let d = (self.min - p).sup(&(p - self.max)).sup(&Vector3::zeros());
        d.norm()
    }
}

/// An oriented box: a centre, an orientation and half extents (world frame). Used as a
/// conservative stand-in for a placed shape (its local bounding box) in overlap tests, e.g.
/// when sampling object placements; exact for boxes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obb {
    /// Centre.
    pub center: Point3<f64>,
    /// Orientation (columns are the box axes in the world).
    pub axes: nalgebra::Matrix3<f64>,
    /// Half extents along the box axes, metres.
    pub half_extents_m: Vector3<f64>,
}

impl Obb {
    /// The oriented bounding box of `shape` placed at `pose` (its local AABB, moved).
    pub fn of_shape(shape: &Shape, pose: &Isometry3<f64>) -> Self {
        let bb = shape.local_aabb();
        let local_center = nalgebra::center(&bb.min, &bb.max);
        Self {
            center: pose * local_center,
            axes: *pose.rotation.to_rotation_matrix().matrix(),
            half_extents_m: (bb.max - bb.min) * 0.5,
        }
    }

    /// Whether the two boxes come closer than `margin_m` along every separating axis of the
    /// separating-axis theorem (15 axes). With `margin_m = 0` this is the exact overlap test
    /// for boxes (touching counts as overlap); a positive margin also rejects boxes that are
    /// apart by less than about the margin.
    pub fn intersects(&self, other: &Obb, margin_m: f64) -> bool {
        let a = &self.axes;
        let b = &other.axes;
        let ha = &self.half_extents_m;
        let hb = &other.half_extents_m;
        // Rotation of b in a's frame and the centre offset in a's frame.
        let r = a.transpose() * b;
        let t = a.transpose() * (other.center - self.center);
        let abs_r = r.abs().add_scalar(1e-12);
        for i in 0..3 {
            let rb = hb.x * abs_r[(i, 0)] + hb.y * abs_r[(i, 1)] + hb.z * abs_r[(i, 2)];
            if t[i].abs() > ha[i] + rb + margin_m {
                return false;
            }
        }
        for j in 0..3 {
            let ra = ha.x * abs_r[(0, j)] + ha.y * abs_r[(1, j)] + ha.z * abs_r[(2, j)];
            let tj = t.x * r[(0, j)] + t.y * r[(1, j)] + t.z * r[(2, j)];
            if tj.abs() > ra + hb[j] + margin_m {
                return false;
            }
        }
        for i in 0..3 {
            let (i1, i2) = ((i + 1) % 3, (i + 2) % 3);
            for j in 0..3 {
                let (j1, j2) = ((j + 1) % 3, (j + 2) % 3);
                // Axis a_i × b_j (not normalised: its length is sqrt(1 − r_ij²)).
                let ra = ha[i1] * abs_r[(i2, j)] + ha[i2] * abs_r[(i1, j)];
                let rb = hb[j1] * abs_r[(i, j2)] + hb[j2] * abs_r[(i, j1)];
                let tl = (t[i2] * r[(i1, j)] - t[i1] * r[(i2, j)]).abs();
                let len = (1.0 - r[(i, j)] * r[(i, j)]).max(0.0).sqrt();
                if tl > ra + rb + margin_m * len {
                    return false;
                }
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::pose_from_xyz_rpy;

    fn shapes() -> Vec<Shape> {
        vec![
            Shape::Sphere { radius_m: 0.05 },
            Shape::Capsule {
                radius_m: 0.03,
                half_length_m: 0.1,
            },
            Shape::Cuboid {
                half_extents_m: Vector3::new(0.1, 0.02, 0.05),
            },
            Shape::Cylinder {
                radius_m: 0.04,
                half_length_m: 0.06,
            },
        ]
    }

    #[test]
    fn max_along_is_the_support_value() {
        // The support value bounds every inside point and is reached by surface points:
        // compare with the largest projection of many points on or inside the shape.
        let pose = pose_from_xyz_rpy([0.1, -0.2, 0.3], [0.4, -0.7, 1.1]);
        let dirs = [
            Vector3::new(0.0, 0.0, -1.0),
            Vector3::new(0.3, -0.5, 0.8),
            Vector3::new(-2.0, 1.0, 0.5),
        ];
        for s in shapes() {
            let cloud: Vec<Point3<f64>> = points(200_000, 0.2)
                .into_iter()
                .filter(|p| s.signed_distance(p) <= 0.0)
                .map(|p| pose * p)
                .collect();
            assert!(cloud.len() > 1000, "{}", s.kind_name());
            for d in &dirs {
                let best = cloud
                    .iter()
                    .map(|p| p.coords.dot(d))
                    .fold(f64::MIN, f64::max);
                let support = s.max_along(&pose, d);
                assert!(best <= support + 1e-12, "{} {d:?}", s.kind_name());
                assert!(
                    support - best < 0.03 * d.norm(),
                    "{} {d:?}: {support} vs {best}",
                    s.kind_name()
                );
            }
        }
    }

    #[test]
    fn obb_overlap_agrees_with_point_sampling() {
        // Random box pairs: when the test says "apart", no point of one box lies in the other;
        // when it says "overlap" at margin 0, a dense sample finds a shared point in most cases
        // (SAT is exact for boxes; sampling can miss thin overlaps, so only count those).
        let pts = points(20_000, 1.0);
        let mut seen_overlap = 0;
        let mut confirmed = 0;
        for k in 0..300 {
            let p = &pts[k * 13 % pts.len()];
            let q = &pts[(k * 29 + 7) % pts.len()];
            let ha = Vector3::new(
                0.05 + 0.05 * p.x.abs(),
                0.03 + 0.04 * p.y.abs(),
                0.02 + 0.06 * p.z.abs(),
            );
            let hb = Vector3::new(
                0.04 + 0.05 * q.z.abs(),
                0.05 + 0.03 * q.x.abs(),
                0.03 + 0.05 * q.y.abs(),
            );
            let pa = pose_from_xyz_rpy([0.0; 3], [p.x * 3.0, p.y * 3.0, p.z * 3.0]);
            let pb = pose_from_xyz_rpy(
                [0.2 * q.x, 0.2 * q.y, 0.2 * q.z],
                [q.y * 3.0, q.z * 3.0, q.x * 3.0],
            );
            let a = Shape::Cuboid { half_extents_m: ha };
            let b = Shape::Cuboid { half_extents_m: hb };
            let oa = Obb::of_shape(&a, &pa);
            let ob = Obb::of_shape(&b, &pb);
            assert_eq!(
                oa.intersects(&ob, 0.0),
                ob.intersects(&oa, 0.0),
                "symmetric"
            );
            // Points of a inside b?
            let shared = pts.iter().any(|u| {
                let local = Point3::from(u.coords.component_mul(&ha));
                let w = pa * local;
                b.signed_distance(&(pb.inverse() * w)) < 0.0
            });
            if oa.intersects(&ob, 0.0) {
                seen_overlap += 1;
                confirmed += usize::from(shared);
            } else {
                assert!(
                    !shared,
                    "pair {k}: SAT says apart but a point of a lies in b"
                );
            }
            // A margin only ever adds overlaps.
            assert!(!oa.intersects(&ob, 0.0) || oa.intersects(&ob, 0.01));
        }
        assert!(
            seen_overlap > 30 && seen_overlap < 270,
            "{seen_overlap} overlaps: vary the cases"
        );
        assert!(
            confirmed * 10 >= seen_overlap * 8,
            "{confirmed}/{seen_overlap} confirmed"
        );
        // Hand cases: two unit cubes 2.001 apart along x are apart; rotated 45° about z, the
        // second reaches sqrt(2) towards the first, so at 2.3 they overlap.
        let cube = Shape::Cuboid {
            half_extents_m: Vector3::repeat(1.0),
        };
        let o0 = Obb::of_shape(&cube, &Isometry3::identity());
        let apart = Obb::of_shape(&cube, &pose_from_xyz_rpy([2.001, 0.0, 0.0], [0.0; 3]));
        assert!(!o0.intersects(&apart, 0.0));
        assert!(o0.intersects(&apart, 0.002));
        let turned = Obb::of_shape(
            &cube,
            &pose_from_xyz_rpy([2.3, 0.0, 0.0], [0.0, 0.0, std::f64::consts::FRAC_PI_4]),
        );
        assert!(o0.intersects(&turned, 0.0));
        let turned_far = Obb::of_shape(
            &cube,
            &pose_from_xyz_rpy([2.42, 0.0, 0.0], [0.0, 0.0, std::f64::consts::FRAC_PI_4]),
        );
        assert!(!o0.intersects(&turned_far, 0.0));
        // Edge-to-edge: both rotated 45° about different axes (only a cross axis separates).
        let e1 = Obb::of_shape(
            &cube,
            &pose_from_xyz_rpy([0.0; 3], [std::f64::consts::FRAC_PI_4, 0.0, 0.0]),
        );
        let e2 = Obb::of_shape(
            &cube,
            &pose_from_xyz_rpy([0.0, 2.0, 2.0], [0.0, std::f64::consts::FRAC_PI_4, 0.0]),
        );
        let shared = pts.iter().any(|u| {
            let w = pose_from_xyz_rpy([0.0; 3], [std::f64::consts::FRAC_PI_4, 0.0, 0.0]) * *u;
            cube.signed_distance(
                &(pose_from_xyz_rpy([0.0, 2.0, 2.0], [0.0, std::f64::consts::FRAC_PI_4, 0.0])
                    .inverse()
                    * w),
            ) < 0.0
        });
        assert_eq!(e1.intersects(&e2, 0.0), shared);
    }

    /// Deterministic pseudo-random points in a cube (splitmix64), so the test needs no RNG.
    fn points(n: usize, half: f64) -> Vec<Point3<f64>> {
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            s = s.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = s;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        (0..n)
            .map(|_| Point3::new(next() * half, next() * half, next() * half))
            .collect()
    }

    #[test]
    fn signed_distances_hand_checked() {
        let b = Shape::Cuboid {
            half_extents_m: Vector3::new(0.1, 0.2, 0.3),
        };
        assert!((b.signed_distance(&Point3::new(0.3, 0.0, 0.0)) - 0.2).abs() < 1e-12);
        assert!((b.signed_distance(&Point3::new(0.0, 0.0, 0.0)) + 0.1).abs() < 1e-12);
        assert!((b.signed_distance(&Point3::new(0.4, 0.6, 0.3)) - 0.5).abs() < 1e-12);
        let c = Shape::Cylinder {
            radius_m: 0.1,
            half_length_m: 0.2,
        };
        assert!((c.signed_distance(&Point3::new(0.3, 0.0, 0.0)) - 0.2).abs() < 1e-12);
        assert!((c.signed_distance(&Point3::new(0.0, 0.0, 0.5)) - 0.3).abs() < 1e-12);
        assert!((c.signed_distance(&Point3::new(0.0, 0.05, 0.0)) + 0.05).abs() < 1e-12);
        assert!((c.signed_distance(&Point3::new(0.4, 0.0, 0.6)) - 0.5).abs() < 1e-12);
        let k = Shape::Capsule {
            radius_m: 0.1,
            half_length_m: 0.2,
        };
        assert!((k.signed_distance(&Point3::new(0.0, 0.0, 0.5)) - 0.2).abs() < 1e-12);
        assert!((k.signed_distance(&Point3::new(0.3, 0.0, 0.1)) - 0.2).abs() < 1e-12);
    }

    #[test]
    fn aabb_contains_shape_samples() {
        let pose = pose_from_xyz_rpy([0.3, -0.2, 0.5], [0.4, -0.7, 1.1]);
        for s in shapes() {
            let bb = s.aabb(&pose);
            for p in points(4000, 0.2) {
                if s.signed_distance(&p) <= 0.0 {
                    let w = pose * p;
                    assert!(
                        bb.distance_to_point(&w) < 1e-12,
                        "{s:?} point {w} outside {bb:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn sphere_covers_contain_the_shape_within_the_tolerance() {
        let pose = pose_from_xyz_rpy([0.1, 0.2, 0.3], [0.2, 0.3, -0.4]);
        let inv = pose.inverse();
        for s in shapes() {
            let mut cover = Vec::new();
            let tol = 0.01;
            let over = s
                .cover_with_spheres(&pose, tol, 10_000, &mut cover)
                .unwrap();
            assert!(over <= tol + 1e-12, "{s:?}: overshoot {over}");
            for p in points(20_000, 0.2) {
                let w = pose * p;
                let in_cover = cover
                    .iter()
                    .any(|c| (c.center - w).norm() <= c.radius_m + 1e-12);
                let d = s.signed_distance(&p);
                if d <= 0.0 {
                    assert!(in_cover, "{s:?}: shape point {p} not covered");
                }
                if in_cover {
                    assert!(
                        d <= over + 1e-9,
                        "{s:?}: cover reaches {d} m beyond the shape"
                    );
                }
            }
            // The cover spheres' centres map back inside the shape's bounding box.
            for c in &cover {
                assert!(s.local_aabb().distance_to_point(&(inv * c.center)) < 1e-9);
            }
        }
        let mut out = Vec::new();
        let big = Shape::Cuboid {
            half_extents_m: Vector3::new(1.0, 1.0, 1.0),
        };
        assert!(matches!(
            big.cover_with_spheres(&pose, 0.001, 100, &mut out),
            Err(ShapeError::TooManySpheres { .. })
        ));
        assert!(Shape::Sphere { radius_m: -1.0 }.validate().is_err());
        assert!(Shape::Cuboid {
            half_extents_m: Vector3::new(0.1, f64::NAN, 0.1)
        }
        .validate()
        .is_err());
    }
}
