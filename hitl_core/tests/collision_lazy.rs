//! `first_collision` transforms spheres lazily (link by link, stopping at the first hit); it
//! must return exactly what a full `update` followed by `first_collision_updated` returns, and
//! a scratch left partly stale by it must not leak into later queries.

use std::sync::Arc;

use hitl_core::collision::{Body, CollisionWorld, ObjectKind};
use hitl_core::geometry::Shape;
use hitl_core::panda::{self, Panda};
use hitl_core::se3::{pose_from_xyz_rpy, Pose};
use nalgebra::Vector3;
use rand::{rngs::ChaCha8Rng, RngExt, SeedableRng};

#[test]
fn lazy_first_collision_matches_the_full_update() {
    let p = Panda::load().unwrap();
    let mut world = CollisionWorld::new(Arc::new(p.collision.clone()));
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for i in 0..8 {
        let pose = pose_from_xyz_rpy(
            [
                rng.random_range(-0.7..0.7),
                rng.random_range(-0.7..0.7),
                rng.random_range(0.0..1.1),
            ],
            [
                rng.random_range(-3.0..3.0),
                0.3,
                rng.random_range(-3.0..3.0),
            ],
        );
        let shape = if i % 2 == 0 {
            Shape::Cuboid {
                half_extents_m: Vector3::new(0.08, 0.05, 0.1),
            }
        } else {
            Shape::Cylinder {
                radius_m: 0.06,
                half_length_m: 0.1,
            }
        };
        world
            .add_object(
                &format!("o{i}"),
                ObjectKind::Fixture,
                pose,
                vec![(Pose::identity(), shape)],
            )
            .unwrap();
    }
    let rod = world
        .add_object(
            "rod",
            ObjectKind::Movable,
            Pose::identity(),
            vec![(
                Pose::identity(),
                Shape::Capsule {
                    radius_m: 0.015,
                    half_length_m: 0.2,
                },
            )],
        )
        .unwrap();
    world
        .attach(
            rod,
            panda::TCP_LINK,
            pose_from_xyz_rpy([0.0, 0.0, 0.0], [std::f64::consts::FRAC_PI_2, 0.0, 0.0]),
            &[panda::HAND_LINK, "panda_leftfinger", "panda_rightfinger"],
            0.003,
            256,
        )
        .unwrap();
    let (lo, hi) = (p.arm.lower_limits().to_vec(), p.arm.upper_limits().to_vec());
    let mut lazy = world.scratch();
    let mut full = world.scratch();
    // [free, environment, self, held]
    let mut kinds = [0usize; 4];
    for _ in 0..600 {
        let arm: Vec<f64> = (0..7).map(|i| rng.random_range(lo[i]..=hi[i])).collect();
        let q = p.configuration(&arm, rng.random_range(0.0..=0.04)).unwrap();
        world.update(&q, &mut full).unwrap();
        for margin in [0.0, 0.02, -0.01] {
            let got = world.first_collision(&q, margin, &mut lazy).unwrap();
            let want = world.first_collision_updated(margin, &full);
            assert_eq!(got, want, "margin {margin}, q {q:?}");
            assert_eq!(
                lazy.link_poses(),
                full.link_poses(),
                "FK is always complete"
            );
            kinds[match got {
                None => 0,
                Some((Body::Held(_), _) | (_, Body::Held(_))) => 3,
                Some((Body::Link(_), Body::Object(_))) => 1,
                Some((Body::Link(_), Body::Link(_))) => 2,
                Some(other) => panic!("unexpected pair {other:?}"),
            }] += 1;
        }
        // A scratch left partial by a hit is fully refreshed by `update`.
        world.update(&q, &mut lazy).unwrap();
        assert_eq!(lazy.robot_spheres(), full.robot_spheres());
        assert_eq!(lazy.held_spheres(), full.held_spheres());
    }
    println!("free / environment / self / held: {kinds:?}");
    assert!(
        kinds.iter().all(|&k| k > 10),
        "every kind of result should occur: {kinds:?}"
    );
}
