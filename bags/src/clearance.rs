//! The clearance between two objects' shapes: the δ of constraint learning.
//!
//! `hitl_core::geometry` has exact signed distances from a point to each primitive but no
//! shape-to-shape distance. The clearance is computed from the two: one object is covered with
//! spheres ([`Shape::cover_with_spheres`], a cover that contains the shape and reaches at most
//! [`COVER_TOLERANCE_M`] beyond it), and the clearance is the smallest
//! `signed_distance(centre) − radius` of a cover sphere to a part of the other object. Because
//! the cover contains the object, that value is never above the true distance; because it
//! reaches at most the tolerance beyond the object, it is never more than the tolerance below
//! it (for separated objects; overlapping ones give a value ≤ 0 as long as the penetration is
//! deeper than the tolerance, and at most the tolerance otherwise). So "clearance ≥ δ" is a
//! conservative test: it never accepts objects closer than δ, and it accepts every pair at
//! least δ + [`COVER_TOLERANCE_M`] apart.

use hitl_core::geometry::{Shape, ShapeError, Sphere};
use hitl_core::se3::Pose;

/// The largest amount (m) by which [`ShapeCover::clearance_m`] may fall below the true
/// distance between the shapes.
pub const COVER_TOLERANCE_M: f64 = 0.001;

/// Most spheres a cover may have (the Square nut's five boxes need about 8000).
pub const MAX_COVER_SPHERES: usize = 200_000;

/// An object's shapes covered with spheres in its own frame, ready for clearance queries
/// against another object placed anywhere.
#[derive(Debug, Clone)]
pub struct ShapeCover {
    spheres: Vec<Sphere>,
    overshoot_m: f64,
}

impl ShapeCover {
    /// Covers `parts` (poses in the object frame and their shapes) within
    /// [`COVER_TOLERANCE_M`].
    pub fn new(parts: &[(Pose, Shape)]) -> Result<Self, ShapeError> {
        let mut spheres = Vec::new();
        let mut overshoot_m = 0.0f64;
        for (pose, shape) in parts {
            let left = MAX_COVER_SPHERES.saturating_sub(spheres.len());
            let over = shape.cover_with_spheres(pose, COVER_TOLERANCE_M, left, &mut spheres)?;
            overshoot_m = overshoot_m.max(over);
        }
        Ok(Self {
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
        self.spheres.is_empty()
    }

    /// The bound on how far the cover reaches beyond the shapes (≤ [`COVER_TOLERANCE_M`]).
    pub fn overshoot_m(&self) -> f64 {
        self.overshoot_m
    }

    /// A lower bound, within [`Self::overshoot_m`], of the distance between this object placed
    /// at `pose` and `other` (its parts in its frame) placed at `other_pose`, both poses in
    /// the same frame. Negative when they overlap; `+∞` when either has no parts.
    pub fn clearance_m(&self, pose: &Pose, other: &[(Pose, Shape)], other_pose: &Pose) -> f64 {
        let mut best = f64::INFINITY;
        for (part_pose, shape) in other {
            // The cover's spheres in the frame of the other object's part.
            let to_part = (other_pose * part_pose).inverse() * pose;
            let reach = shape.bounding_radius_m();
            for s in &self.spheres {
                let c = to_part * s.center;
                // Signed distance is at least |c| − bounding radius: skip spheres that cannot
                // beat the best so far.
                if c.coords.norm() - reach - s.radius_m >= best {
                    continue;
                }
                best = best.min(shape.signed_distance(&c) - s.radius_m);
            }
        }
        best
    }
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

    fn within(value: f64, truth: f64) -> bool {
        value <= truth + 1e-12 && value >= truth - COVER_TOLERANCE_M
    }

    #[test]
    fn boxes_face_to_face_and_edge_to_edge() {
        let a = vec![(Pose::identity(), cuboid(0.01, 0.02, 0.03))];
        let b = vec![(Pose::identity(), cuboid(0.05, 0.05, 0.05))];
        let cover = ShapeCover::new(&a).unwrap();
        assert!(cover.overshoot_m() <= COVER_TOLERANCE_M);
        // Faces 7 cm apart along x.
        let d = cover.clearance_m(&Pose::identity(), &b, &at([0.13, 0.0, 0.0], [0.0; 3]));
        assert!(within(d, 0.07), "{d}");
        // Edges: 3 cm apart in x and 4 cm in z: 5 cm.
        let d = cover.clearance_m(&Pose::identity(), &b, &at([0.09, 0.0, 0.12], [0.0; 3]));
        assert!(within(d, 0.05), "{d}");
        // The other object's part pose counts too (same placement, expressed by the part).
        let b_offset = vec![(at([0.09, 0.0, 0.12], [0.0; 3]), cuboid(0.05, 0.05, 0.05))];
        let d = cover.clearance_m(&Pose::identity(), &b_offset, &Pose::identity());
        assert!(within(d, 0.05), "{d}");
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
            assert!(within(d, truth), "dz {dz}: {d} vs {truth}");
        }
        // Around the peg, the clearance is the 6.75 mm side gap, whatever the height (origin
        // distances would say 0 here).
        let around = at([0.23, 0.10, 0.85], [0.0; 3]);
        let d = cover.clearance_m(&around, &peg, &peg_pose);
        assert!(within(d, 0.00675), "{d}");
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
        let mut seed = 12345u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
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
}
