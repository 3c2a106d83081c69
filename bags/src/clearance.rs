//! The clearance between two objects' shapes: the δ of constraint learning.
//!
//! `hitl_core::geometry` has exact signed distances from a point to each primitive but no
//! shape-to-shape distance, so this module builds one from them, part pair by part pair:
//!
//! - **two boxes** (every part of the Square nut and peg, the Stack Three cubes, …): exact.
//!   Separated convex polytopes are closest at a vertex of one and the other's surface, or at
//!   a pair of edges, so the distance is the smallest of each box's 8 vertices' signed distance
//!   to the other box and the 144 edge-to-edge segment distances. Whether they overlap is the
//!   exact separating-axis test (`Obb::intersects` with no margin); overlapping boxes give a
//!   value ≤ 0 (the cover's, below, capped at 0);
//! - **any other pair**: one part is covered with spheres ([`Shape::cover_with_spheres`], a cover
//!   that contains the part and reaches at most [`COVER_TOLERANCE_M`] beyond it) and the value
//!   is the smallest `signed_distance(centre) − radius` to the other part: never above the true
//!   distance, at most the tolerance below it.
//!
//! So the clearance is never above the true distance and at most [`COVER_TOLERANCE_M`] below it
//! (exact for box pairs), and "clearance ≥ δ" never accepts objects closer than δ.

use hitl_core::geometry::{Obb, Shape, ShapeError, Sphere};
use hitl_core::se3::Pose;
use nalgebra::{Point3, Vector3};

/// The largest amount (m) by which [`ShapeCover::clearance_m`] may fall below the true
/// distance between the shapes (0 between two boxes).
pub const COVER_TOLERANCE_M: f64 = 0.001;

/// Most spheres a cover may have (the Square nut's five boxes need about 8000).
pub const MAX_COVER_SPHERES: usize = 200_000;

/// One part of the covered object.
#[derive(Debug, Clone)]
struct Part {
    pose: Pose,
    shape: Shape,
    /// Its spheres in [`ShapeCover::spheres`].
    spheres: std::ops::Range<usize>,
}

/// An object's shapes (each covered with spheres) in its own frame, ready for clearance
/// queries against another object placed anywhere.
#[derive(Debug, Clone)]
pub struct ShapeCover {
    parts: Vec<Part>,
    spheres: Vec<Sphere>,
    overshoot_m: f64,
}

impl ShapeCover {
    /// Takes `parts` (poses in the object frame and their shapes), each covered within
    /// [`COVER_TOLERANCE_M`].
    pub fn new(parts: &[(Pose, Shape)]) -> Result<Self, ShapeError> {
        let mut spheres = Vec::new();
        let mut overshoot_m = 0.0f64;
        let mut out = Vec::with_capacity(parts.len());
        for (pose, shape) in parts {
            let start = spheres.len();
            let left = MAX_COVER_SPHERES.saturating_sub(start);
            let over = shape.cover_with_spheres(pose, COVER_TOLERANCE_M, left, &mut spheres)?;
            overshoot_m = overshoot_m.max(over);
            out.push(Part {
                pose: *pose,
                shape: *shape,
                spheres: start..spheres.len(),
            });
        }
        Ok(Self {
            parts: out,
            spheres,
            overshoot_m,
        })
    }

    /// How many spheres the cover has.
    pub fn len(&self) -> usize {
        self.spheres.len()
    }

    /// Whether the object had no parts.
    pub fn is_empty(&self) -> bool {
        self.parts.is_empty()
    }

    /// The bound on how far the cover reaches beyond the shapes (≤ [`COVER_TOLERANCE_M`]).
    pub fn overshoot_m(&self) -> f64 {
        self.overshoot_m
    }

    /// The distance between this object placed at `pose` and `other` (its parts in its frame)
    /// placed at `other_pose`, both poses in the same frame: exact between boxes, otherwise
    /// a lower bound within [`Self::overshoot_m`]. At most 0 when they overlap; `+∞` when
    /// either has no parts.
    pub fn clearance_m(&self, pose: &Pose, other: &[(Pose, Shape)], other_pose: &Pose) -> f64 {
        let mut best = f64::INFINITY;
        for (other_part_pose, other_shape) in other {
            let b_pose = other_pose * other_part_pose;
            for part in &self.parts {
                let a_pose = pose * part.pose;
                let d = match (part.shape, *other_shape) {
                    (
                        Shape::Cuboid { half_extents_m: ha },
                        Shape::Cuboid { half_extents_m: hb },
                    ) => {
                        let (a, b) = (
                            Obb::of_shape(&part.shape, &a_pose),
                            Obb::of_shape(other_shape, &b_pose),
                        );
                        if a.intersects(&b, 0.0) {
                            self.cover_value(part, pose, other_shape, &b_pose, best)
                                .min(0.0)
                        } else {
                            box_box_distance(&a_pose, &ha, &b_pose, &hb)
                        }
                    }
                    _ => self.cover_value(part, pose, other_shape, &b_pose, best),
                };
                best = best.min(d);
            }
        }
        best
    }

    /// The smallest `signed_distance − radius` of `part`'s cover spheres (object at `pose`) to
    /// `shape` at `shape_pose`; spheres that cannot beat `best` are skipped.
    fn cover_value(
        &self,
        part: &Part,
        pose: &Pose,
        shape: &Shape,
        shape_pose: &Pose,
        best: f64,
    ) -> f64 {
        let to_part = shape_pose.inverse() * pose;
        let reach = shape.bounding_radius_m();
        let mut value = f64::INFINITY;
        for s in &self.spheres[part.spheres.clone()] {
            let c = to_part * s.center;
            // Signed distance is at least |c| − bounding radius.
            if c.coords.norm() - reach - s.radius_m >= best.min(value) {
                continue;
            }
            value = value.min(shape.signed_distance(&c) - s.radius_m);
        }
        value
    }
}

/// The 8 corners of a box with half extents `h` at `pose`.
fn corners(pose: &Pose, h: &Vector3<f64>) -> [Point3<f64>; 8] {
    std::array::from_fn(|i| {
        let s = |bit: usize| if i & bit == 0 { -1.0 } else { 1.0 };
        pose * Point3::new(s(1) * h.x, s(2) * h.y, s(4) * h.z)
    })
}

/// The 12 edges of a box, as corner index pairs (corners differing in one bit).
const EDGES: [(usize, usize); 12] = [
    (0, 1),
    (2, 3),
    (4, 5),
    (6, 7),
    (0, 2),
    (1, 3),
    (4, 6),
    (5, 7),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
];

/// The distance between two boxes that do not overlap.
fn box_box_distance(pa: &Pose, ha: &Vector3<f64>, pb: &Pose, hb: &Vector3<f64>) -> f64 {
    let (ca, cb) = (corners(pa, ha), corners(pb, hb));
    let (sa, sb) = (
        Shape::Cuboid {
            half_extents_m: *ha,
        },
        Shape::Cuboid {
            half_extents_m: *hb,
        },
    );
    let (ia, ib) = (pa.inverse(), pb.inverse());
    let mut d = f64::INFINITY;
    for p in &ca {
        d = d.min(sb.signed_distance(&(ib * p)));
    }
    for p in &cb {
        d = d.min(sa.signed_distance(&(ia * p)));
    }
    for &(i, j) in &EDGES {
        for &(k, l) in &EDGES {
            d = d.min(segment_distance(&ca[i], &ca[j], &cb[k], &cb[l]));
        }
    }
    d
}

/// The distance between the segments `p1 q1` and `p2 q2` (closest points by clamped
/// parameters, as in Ericson's Real-Time Collision Detection §5.1.9).
fn segment_distance(p1: &Point3<f64>, q1: &Point3<f64>, p2: &Point3<f64>, q2: &Point3<f64>) -> f64 {
    let d1 = q1 - p1;
    let d2 = q2 - p2;
    let r = p1 - p2;
    let a = d1.dot(&d1);
    let e = d2.dot(&d2);
    let f = d2.dot(&r);
    let eps = 1e-18;
    let (s, t) = if a <= eps && e <= eps {
        (0.0, 0.0)
    } else if a <= eps {
        (0.0, (f / e).clamp(0.0, 1.0))
    } else {
        let c = d1.dot(&r);
        if e <= eps {
            ((-c / a).clamp(0.0, 1.0), 0.0)
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s = if denom > eps {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t = (b * s + f) / e;
            if t < 0.0 {
                t = 0.0;
                s = (-c / a).clamp(0.0, 1.0);
            } else if t > 1.0 {
                t = 1.0;
                s = ((b - c) / a).clamp(0.0, 1.0);
            }
            (s, t)
        }
    };
    ((p1 + d1 * s) - (p2 + d2 * t)).norm()
}

#[cfg(test)]
mod tests {
    use super::*;
    use hitl_core::se3::pose_from_xyz_rpy;
    use nalgebra::{Point3, Vector3};

    fn cuboid(hx: f64, hy: f64, hz: f64) -> Shape {
        Shape::Cuboid {
            half_extents_m: Vector3::new(hx, hy, hz),
        }
    }

    fn at(xyz: [f64; 3], rpy: [f64; 3]) -> Pose {
        pose_from_xyz_rpy(xyz, rpy)
    }

    fn exact(value: f64, truth: f64) -> bool {
        (value - truth).abs() < 1e-12
    }

    #[test]
    fn boxes_face_to_face_and_edge_to_edge() {
        let a = vec![(Pose::identity(), cuboid(0.01, 0.02, 0.03))];
        let b = vec![(Pose::identity(), cuboid(0.05, 0.05, 0.05))];
        let cover = ShapeCover::new(&a).unwrap();
        assert!(cover.overshoot_m() <= COVER_TOLERANCE_M);
        // Faces 7 cm apart along x.
        let d = cover.clearance_m(&Pose::identity(), &b, &at([0.13, 0.0, 0.0], [0.0; 3]));
        assert!(exact(d, 0.07), "{d}");
        // Edges: 3 cm apart in x and 4 cm in z: 5 cm.
        let d = cover.clearance_m(&Pose::identity(), &b, &at([0.09, 0.0, 0.12], [0.0; 3]));
        assert!(exact(d, 0.05), "{d}");
        // The other object's part pose counts too (same placement, expressed by the part).
        let b_offset = vec![(at([0.09, 0.0, 0.12], [0.0; 3]), cuboid(0.05, 0.05, 0.05))];
        let d = cover.clearance_m(&Pose::identity(), &b_offset, &Pose::identity());
        assert!(exact(d, 0.05), "{d}");
        // Crossed edges: a box turned 45° about x under one turned 45° about y, edge across edge;
        // each edge reaches 0.01·√2 from its box's centre towards the other.
        let r = std::f64::consts::FRAC_PI_4;
        let unit = vec![(Pose::identity(), cuboid(0.01, 0.01, 0.01))];
        let c = ShapeCover::new(&unit).unwrap();
        let lower = at([0.0, 0.0, 0.0], [r, 0.0, 0.0]);
        let upper = at([0.0, 0.0, 0.05], [0.0, r, 0.0]);
        let d = c.clearance_m(&lower, &unit, &upper);
        assert!(exact(d, 0.05 - 2.0 * 0.01 * 2f64.sqrt()), "{d}");
        // Overlapping boxes.
        let d = cover.clearance_m(&Pose::identity(), &b, &at([0.03, 0.0, 0.0], [0.0; 3]));
        assert!(d < 0.0, "{d}");
    }

    #[test]
    fn square_nut_above_the_peg_is_the_diagonal_to_the_hole_edge() {
        // The Square task's nut centred over the peg: the nearest points are the peg's top
        // edge and the inner bottom edge of the nut's wall, 6.75 mm apart sideways.
        let task = hitl_core::task::builtin("square").unwrap().unwrap();
        let nut = task.object("square_nut").unwrap().shapes();
        let peg = task.object("square_peg").unwrap().shapes();
        let cover = ShapeCover::new(&nut).unwrap();
        assert!(cover.len() > 100 && cover.len() < MAX_COVER_SPHERES);
        let peg_pose = at([0.23, 0.10, 0.85], [0.0; 3]);
        for dz in [0.0, 0.01, 0.05, 0.12] {
            // Nut bottom (origin − 0.01) dz above the peg top (0.95).
            let nut_pose = at([0.23, 0.10, 0.95 + 0.01 + dz], [0.0; 3]);
            let truth = dz.hypot(0.02275 - 0.016);
            let d = cover.clearance_m(&nut_pose, &peg, &peg_pose);
            assert!(exact(d, truth), "dz {dz}: {d} vs {truth}");
        }
        // Around the peg, the clearance is the 6.75 mm side gap, whatever the height (origin
        // distances would say 0 here).
        let around = at([0.23, 0.10, 0.85], [0.0; 3]);
        let d = cover.clearance_m(&around, &peg, &peg_pose);
        assert!(exact(d, 0.00675), "{d}");
        // Shifted 1 cm sideways, a wall cuts into the peg.
        let cut = at([0.24, 0.10, 0.85], [0.0; 3]);
        assert!(cover.clearance_m(&cut, &peg, &peg_pose) < 0.0);
    }

    #[test]
    fn clearance_never_exceeds_the_distance_of_any_point_inside() {
        // Random placements of a box against a cylinder, a capsule and a sphere: every point
        // inside the box is at least the clearance from the other shape.
        let a = vec![(
            at([0.01, 0.0, 0.0], [0.2, 0.0, 0.0]),
            cuboid(0.02, 0.01, 0.03),
        )];
        let cover = ShapeCover::new(&a).unwrap();
        let others = [
            Shape::Cylinder {
                radius_m: 0.03,
                half_length_m: 0.05,
            },
            Shape::Capsule {
                radius_m: 0.02,
                half_length_m: 0.04,
            },
            Shape::Sphere { radius_m: 0.025 },
        ];
        let mut next = centred_uniform(12345u64);
        for k in 0..60 {
            let shape = others[k % 3];
            let pose = at(
                [next() * 0.3, next() * 0.3, next() * 0.3],
                [next() * 6.0, next() * 6.0, next() * 6.0],
            );
            let other = vec![(Pose::identity(), shape)];
            let d = cover.clearance_m(&pose, &other, &Pose::identity());
            let mut closest = f64::INFINITY;
            for _ in 0..4000 {
                let local = Point3::new(next() * 0.04, next() * 0.02, next() * 0.06);
                if a[0].1.signed_distance(&local) > 0.0 {
                    continue;
                }
                let p = pose * (a[0].0 * local);
                closest = closest.min(shape.signed_distance(&p));
            }
            assert!(d <= closest + 1e-12, "{k}: {d} > {closest}");
            // Points inside reach within a few mm of the nearest point of the box.
            if closest > 0.0 {
                assert!(d >= closest - 0.01, "{k}: {d} vs {closest}");
            }
        }
        assert_eq!(
            ShapeCover::new(&[])
                .unwrap()
                .clearance_m(&Pose::identity(), &a, &Pose::identity()),
            f64::INFINITY
        );
    }

    /// A seeded generator of numbers uniform in [-0.5, 0.5) (a 64-bit LCG: no dependency).
    fn centred_uniform(mut seed: u64) -> impl FnMut() -> f64 {
        move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        }
    }

    #[test]
    fn exact_box_distance_lies_between_the_cover_bound_and_every_inside_point() {
        // Random placements of two boxes: the exact value is at least the sphere cover's
        // lower bound, at most that plus the tolerance, and never above the distance of a
        // point inside; overlapping pairs give at most 0.
        let a = vec![(
            at([0.0, 0.01, 0.0], [0.0, 0.3, 0.0]),
            cuboid(0.03, 0.01, 0.02),
        )];
        let hb = cuboid(0.02, 0.04, 0.01);
        let cover = ShapeCover::new(&a).unwrap();
        let mut next = centred_uniform(777u64);
        let (mut apart, mut overlapping) = (0, 0);
        let other = vec![(Pose::identity(), hb)];
        for k in 0..200 {
            let pose = at(
                [next() * 0.2, next() * 0.2, next() * 0.2],
                [next() * 6.0, next() * 6.0, next() * 6.0],
            );
            let d = cover.clearance_m(&pose, &other, &Pose::identity());
            let bound = cover.cover_value(
                &cover.parts[0],
                &pose,
                &hb,
                &Pose::identity(),
                f64::INFINITY,
            );
            let mut closest = f64::INFINITY;
            for _ in 0..3000 {
                let local = Point3::new(next() * 0.06, next() * 0.02, next() * 0.04);
                let p = pose * (a[0].0 * local);
                closest = closest.min(hb.signed_distance(&p));
            }
            assert!(d <= closest + 1e-12, "{k}: {d} > {closest}");
            if d > 0.0 {
                apart += 1;
                assert!(
                    d >= bound - 1e-12 && d <= bound + COVER_TOLERANCE_M + 1e-12,
                    "{k}: {d} vs cover {bound}"
                );
            } else {
                overlapping += 1;
                assert!(bound <= COVER_TOLERANCE_M, "{k}: overlap but cover {bound}");
            }
        }
        assert!(
            apart > 50 && overlapping > 5,
            "{apart} apart, {overlapping} overlapping"
        );
    }
}
