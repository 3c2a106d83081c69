//! Collision queries: hand-checked Panda cases, and the pruned queries against brute force over
//! random configurations and scenes.

use std::sync::Arc;

use hitl_core::collision::{
    AllowedCollisionMatrix, Body, CollisionError, CollisionWorld, MeshPolicy, ObjectKind,
    RobotCollisionModel, SphereModelOptions,
};
use hitl_core::geometry::{Shape, Sphere};
use hitl_core::model::RobotModel;
use hitl_core::panda::{self, Panda};
use hitl_core::se3::{pose_from_xyz_rpy, Pose};
use nalgebra::{Isometry3, Translation3, Vector3};
use rand::{rngs::ChaCha8Rng, RngExt, SeedableRng};

fn setup() -> (Panda, CollisionWorld) {
    let p = Panda::load().unwrap();
    let world = CollisionWorld::new(Arc::new(p.collision.clone()));
    (p, world)
}

fn cuboid(hx: f64, hy: f64, hz: f64) -> Shape {
    Shape::Cuboid {
        half_extents_m: Vector3::new(hx, hy, hz),
    }
}

fn at(x: f64, y: f64, z: f64) -> Pose {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        nalgebra::UnitQuaternion::identity(),
    )
}

#[test]
fn ready_is_free_and_a_box_through_a_link_collides() {
    let (p, mut world) = setup();
    let mut s = world.scratch();
    let ready = p.configuration(&panda::READY, 0.04).unwrap();
    assert!(!world.in_collision(&ready, 0.0, &mut s).unwrap());
    let d = world.distance(&ready, &mut s).unwrap();
    println!(
        "ready: smallest self distance {:.4} m between {:?}",
        d.distance_m, d.pair
    );
    assert!(d.distance_m > 0.0);

    // A table whose top is the base plane: link0's sphere dips 3 cm below it, so the base
    // link must be allowed to touch the table.
    let table = world
        .add_object(
            "table",
            ObjectKind::Fixture,
            at(0.4, 0.0, -0.025),
            vec![(Pose::identity(), cuboid(0.6, 0.6, 0.025))],
        )
        .unwrap();
    let link0 = p.model.link_id("panda_link0").unwrap();
    assert_eq!(
        world.first_collision(&ready, 0.0, &mut s).unwrap(),
        Some((Body::Link(link0), Body::Object(table)))
    );
    world
        .set_allowed_contact(table, "panda_link0", true)
        .unwrap();
    assert!(!world.in_collision(&ready, 0.0, &mut s).unwrap());

    // A thin bar through link 4 (the elbow) at the ready configuration.
    let link4 = p.model.link_id("panda_link4").unwrap();
    let elbow = s.link_poses()[link4].translation.vector;
    let bar = world
        .add_object(
            "bar",
            ObjectKind::Movable,
            at(elbow.x, elbow.y, elbow.z),
            vec![(Pose::identity(), cuboid(0.01, 0.3, 0.01))],
        )
        .unwrap();
    let hit = world.first_collision(&ready, 0.0, &mut s).unwrap();
    assert!(
        matches!(hit, Some((Body::Link(_), Body::Object(o))) if o == bar),
        "{hit:?}"
    );
    let d = world.distance(&ready, &mut s).unwrap();
    assert!(
        d.distance_m < -0.03,
        "the bar passes through the elbow spheres: {d:?}"
    );
    // Moved 0.5 m to the side it is free, and the margin query sees it from the right distance.
    world
        .set_object_pose(bar, at(elbow.x, elbow.y + 0.7, elbow.z))
        .unwrap();
    assert!(!world.in_collision(&ready, 0.0, &mut s).unwrap());
    let d = world.distance(&ready, &mut s).unwrap();
    assert!(world
        .in_collision(&ready, d.distance_m + 1e-6, &mut s)
        .unwrap());
    assert!(!world
        .in_collision(&ready, d.distance_m - 1e-6, &mut s)
        .unwrap());
    assert!(matches!(
        world.set_object_pose(table, at(0.0, 0.0, 0.0)),
        Err(CollisionError::FixtureMoved(_))
    ));
}

#[test]
fn sphere_obstacle_distance_is_hand_checked() {
    let (p, mut world) = setup();
    let mut s = world.scratch();
    let ready = p.configuration(&panda::READY, 0.04).unwrap();
    // link0's sphere: centre (0, 0, 0.05), radius 0.08. A 2 cm ball at (0.3, 0, 0.05) faces it
    // across 0.3 − 0.08 − 0.02 = 0.2 m; every other robot sphere is farther away.
    let ball = world
        .add_object(
            "ball",
            ObjectKind::Movable,
            at(0.3, 0.0, 0.05),
            vec![(Pose::identity(), Shape::Sphere { radius_m: 0.02 })],
        )
        .unwrap();
    let mut acm_all = AllowedCollisionMatrix::none(&p.model);
    for a in 0..p.model.links().len() {
        for b in 0..p.model.links().len() {
            acm_all.allow(a, b);
        }
    }
    // Without self-collision pairs the closest pair is link0 – ball.
    let no_self =
        RobotCollisionModel::new(p.model.clone(), acm_all, &SphereModelOptions::default()).unwrap();
    assert!(no_self.self_collision_pairs().is_empty());
    let mut w2 = CollisionWorld::new(Arc::new(no_self));
    w2.add_object(
        "ball",
        ObjectKind::Movable,
        at(0.3, 0.0, 0.05),
        vec![(Pose::identity(), Shape::Sphere { radius_m: 0.02 })],
    )
    .unwrap();
    let mut s2 = w2.scratch();
    let d = w2.distance(&ready, &mut s2).unwrap();
    assert!((d.distance_m - 0.2).abs() < 1e-12, "{d:?}");
    assert_eq!(
        d.pair.unwrap().0,
        Body::Link(p.model.link_id("panda_link0").unwrap())
    );
    // With the Panda's self-collision pairs, the ball is still 0.2 m away.
    let dist_ball = |w: &CollisionWorld, s: &mut hitl_core::collision::CollisionScratch| {
        w.distance(&ready, s).unwrap()
    };
    assert!(dist_ball(&world, &mut s).distance_m <= 0.2);
    assert_eq!(world.object_id("ball"), Some(ball));
}

#[test]
fn folded_arm_self_collides() {
    let (p, world) = setup();
    let mut s = world.scratch();
    // Shoulder forward (q2 = 1.0) with the elbow folded back (q4 = −3.0): the wrist comes down
    // onto the shoulder (link 6 into link 1).
    let folded = p
        .configuration(&[0.0, 1.0, 0.0, -3.0, 0.0, 0.0, 0.0], 0.04)
        .unwrap();
    let hit = world.first_collision(&folded, 0.0, &mut s).unwrap();
    let Some((Body::Link(a), Body::Link(b))) = hit else {
        panic!("expected self-collision, got {hit:?}")
    };
    assert!(p
        .collision
        .self_collision_pairs()
        .contains(&(a.min(b), a.max(b))));
    let d = world.distance(&folded, &mut s).unwrap();
    println!(
        "folded: {:.3} m between {:?}",
        d.distance_m,
        d.pair.map(|(a, b)| format!("{a:?}-{b:?}"))
    );
    assert!(d.distance_m < -0.05);
    let l1 = p.model.link_id("panda_link1").unwrap();
    let l6 = p.model.link_id("panda_link6").unwrap();
    assert_eq!(d.pair, Some((Body::Link(l1), Body::Link(l6))));
}

#[test]
fn held_object_moves_with_the_hand() {
    let (p, mut world) = setup();
    let mut s = world.scratch();
    // Fingers at 0.02 m each: their pads are 3.8 cm apart, so a 4 cm cube is squeezed by 1 mm.
    let ready = p.configuration(&panda::READY, 0.02).unwrap();
    world.update(&ready, &mut s).unwrap();
    let tcp = s.link_poses()[p.model.link_id(panda::TCP_LINK).unwrap()];
    let cube = world
        .add_object(
            "cube",
            ObjectKind::Movable,
            tcp,
            vec![(Pose::identity(), cuboid(0.02, 0.02, 0.02))],
        )
        .unwrap();
    let hit = world.first_collision(&ready, 0.0, &mut s).unwrap();
    assert!(
        matches!(hit, Some((Body::Link(_), Body::Object(o))) if o == cube),
        "{hit:?}"
    );

    let touch = [
        panda::HAND_LINK,
        panda::FINGER_LINKS[0],
        panda::FINGER_LINKS[1],
    ];
    world
        .attach(cube, panda::TCP_LINK, Pose::identity(), &touch, 0.005, 512)
        .unwrap();
    assert!(!world.in_collision(&ready, 0.0, &mut s).unwrap());
    let (held, over) = world.held().unwrap();
    assert_eq!(held, cube);
    assert!(matches!(
        world.set_object_pose(cube, tcp),
        Err(CollisionError::Attachment(_))
    ));
    assert!((0.0..=0.005).contains(&over), "{over}");

    // A post under the TCP: 0.05 − 0.02 − 0.015 = 0.015 m below the cube; the cover reaches
    // at most `over` beyond the cube.
    let (x, y, z) = (tcp.translation.x, tcp.translation.y, tcp.translation.z);
    let post = world
        .add_object(
            "post",
            ObjectKind::Movable,
            at(x, y, z - 0.05),
            vec![(Pose::identity(), cuboid(0.03, 0.03, 0.015))],
        )
        .unwrap();
    let d = world.distance(&ready, &mut s).unwrap();
    assert_eq!(d.pair, Some((Body::Held(cube), Body::Object(post))));
    assert!(
        d.distance_m >= 0.015 - over - 1e-12 && d.distance_m <= 0.015 + 1e-12,
        "{d:?}"
    );
    assert!(!world.in_collision(&ready, 0.0, &mut s).unwrap());
    assert!(world.in_collision(&ready, 0.02, &mut s).unwrap());
    // Raised 2 cm, the post cuts into the cube (not the robot).
    world.set_object_pose(post, at(x, y, z - 0.03)).unwrap();
    assert_eq!(
        world.first_collision(&ready, 0.0, &mut s).unwrap(),
        Some((Body::Held(cube), Body::Object(post)))
    );
    world.remove_object(post).unwrap();

    // Moving the arm carries the cube 10 cm lower (IK) into a post whose top is 11.5 cm below
    // the TCP; at the ready configuration the cube clears it.
    let lower = tcp * at(0.0, 0.0, 0.10); // TCP z points down
    let mut ik = hitl_core::IkSolver::new(&p.arm, hitl_core::IkParams::default()).unwrap();
    let sol = ik.solve(&lower, &panda::READY).unwrap();
    let q_low = p.configuration(&sol.q, 0.02).unwrap();
    let low_post = world
        .add_object(
            "low_post",
            ObjectKind::Fixture,
            at(x, y, z - 0.13),
            vec![(Pose::identity(), cuboid(0.03, 0.03, 0.015))],
        )
        .unwrap();
    assert!(!world.in_collision(&ready, 0.0, &mut s).unwrap());
    assert_eq!(
        world.first_collision(&q_low, 0.0, &mut s).unwrap(),
        Some((Body::Held(cube), Body::Object(low_post)))
    );

    // Detached, the cube is an environment object again where the hand left it.
    assert_eq!(world.detach(tcp).unwrap(), cube);
    assert!(world.held().is_none());
    assert!(
        world.in_collision(&ready, 0.0, &mut s).unwrap(),
        "fingers squeeze the released cube"
    );
    assert!(matches!(
        world.detach(tcp),
        Err(CollisionError::Attachment(_))
    ));
}

/// Brute-force distance over every checked pair, from the public view of the model and the
/// scene the test built.
fn brute_distance(
    p: &Panda,
    world: &CollisionWorld,
    s: &hitl_core::collision::CollisionScratch,
    scene: &[(Pose, Shape)],
) -> f64 {
    let model = world.robot();
    let mut best = f64::INFINITY;
    let mut offsets = Vec::new();
    let mut k = 0;
    for l in 0..p.model.links().len() {
        let n = model.link_spheres(l).len();
        offsets.push((k, k + n));
        k += n;
    }
    let spheres = s.robot_spheres();
    let sdf = |pose: &Pose, shape: &Shape, sp: &Sphere| {
        shape.signed_distance(&(pose.inverse() * sp.center)) - sp.radius_m
    };
    for sp in spheres {
        for (pose, shape) in scene {
            best = best.min(sdf(pose, shape, sp));
        }
    }
    for &(a, b) in model.self_collision_pairs() {
        for sa in &spheres[offsets[a].0..offsets[a].1] {
            for sb in &spheres[offsets[b].0..offsets[b].1] {
                best = best.min(sa.distance_to_sphere(sb));
            }
        }
    }
    let touch: Vec<usize> = [
        "panda_hand",
        "panda_leftfinger",
        "panda_rightfinger",
        "panda_hand_tcp",
    ]
    .iter()
    .map(|n| p.model.link_id(n).unwrap())
    .collect();
    for sh in s.held_spheres() {
        for (pose, shape) in scene {
            best = best.min(sdf(pose, shape, sh));
        }
        for l in 0..p.model.links().len() {
            if touch.contains(&l) {
                continue;
            }
            for sl in &spheres[offsets[l].0..offsets[l].1] {
                best = best.min(sl.distance_to_sphere(sh));
            }
        }
    }
    best
}

#[test]
fn pruned_queries_agree_with_brute_force() {
    let (p, mut world) = setup();
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let mut scene = Vec::new();
    for i in 0..12 {
        let pose = pose_from_xyz_rpy(
            [
                rng.random_range(-0.7..0.7),
                rng.random_range(-0.7..0.7),
                rng.random_range(0.0..1.1),
            ],
            [
                rng.random_range(-3.0..3.0),
                rng.random_range(-1.5..1.5),
                rng.random_range(-3.0..3.0),
            ],
        );
        let a = rng.random_range(0.01..0.12);
        let b = rng.random_range(0.01..0.12);
        let shape = match i % 4 {
            0 => cuboid(a, b, rng.random_range(0.01..0.12)),
            1 => Shape::Cylinder {
                radius_m: a,
                half_length_m: b,
            },
            2 => Shape::Capsule {
                radius_m: a,
                half_length_m: b,
            },
            _ => Shape::Sphere { radius_m: a },
        };
        world
            .add_object(
                &format!("o{i}"),
                ObjectKind::Movable,
                pose,
                vec![(Pose::identity(), shape)],
            )
            .unwrap();
        scene.push((pose, shape));
    }
    // A held rod sticking out of the hand, so it can reach the arm.
    let rod = world
        .add_object(
            "rod",
            ObjectKind::Movable,
            Pose::identity(),
            vec![(
                Pose::identity(),
                Shape::Capsule {
                    radius_m: 0.015,
                    half_length_m: 0.15,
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
    let mut s = world.scratch();
    let (lo, hi) = (p.arm.lower_limits().to_vec(), p.arm.upper_limits().to_vec());
    let (mut colliding, mut n) = (0, 0);
    for _ in 0..400 {
        let arm: Vec<f64> = (0..7).map(|i| rng.random_range(lo[i]..=hi[i])).collect();
        let q = p.configuration(&arm, rng.random_range(0.0..=0.04)).unwrap();
        let d = world.distance(&q, &mut s).unwrap();
        let brute = brute_distance(&p, &world, &s, &scene);
        assert!(
            (d.distance_m - brute).abs() < 1e-12,
            "pruned {} vs brute {brute}: {:?}",
            d.distance_m,
            d.pair
        );
        for margin in [0.0, 0.02, -0.01] {
            let hit = world.in_collision(&q, margin, &mut s).unwrap();
            assert_eq!(
                hit,
                brute < margin,
                "margin {margin}: distance {brute}, hit {hit}"
            );
        }
        colliding += usize::from(brute < 0.0);
        n += 1;
    }
    println!("brute-force agreement on {n} configurations ({colliding} colliding)");
    assert!(
        colliding > 20 && colliding < n - 20,
        "test scenes should mix free and colliding cases"
    );
}

#[test]
fn mesh_geometry_and_bad_world_input_are_reported() {
    let urdf = r#"<robot name="m"><link name="a"><collision><geometry><mesh filename="package://x/a.stl"/></geometry></collision>
        <collision><geometry><capsule radius="0.05" length="0.2"/></geometry></collision></link></robot>"#;
    let model = RobotModel::from_urdf_str(urdf).unwrap();
    let acm = AllowedCollisionMatrix::with_adjacent(&model);
    let e = RobotCollisionModel::new(model.clone(), acm.clone(), &SphereModelOptions::default())
        .unwrap_err();
    assert!(
        matches!(&e, CollisionError::MeshGeometry { link, filename } if link == "a" && filename.ends_with("a.stl")),
        "{e}"
    );
    let opts = SphereModelOptions {
        meshes: MeshPolicy::Skip,
        max_overshoot_m: 0.002,
        ..Default::default()
    };
    let rc = RobotCollisionModel::new(model, acm, &opts).unwrap();
    // The capsule became a chain of spheres within 2 mm.
    assert!(rc.link_spheres(0).len() > 2 && rc.max_overshoot_m() <= 0.002);

    let (_, mut world) = setup();
    let part = vec![(Pose::identity(), cuboid(0.1, 0.1, 0.1))];
    world
        .add_object("x", ObjectKind::Fixture, Pose::identity(), part.clone())
        .unwrap();
    assert!(matches!(
        world.add_object("x", ObjectKind::Fixture, Pose::identity(), part.clone()),
        Err(CollisionError::DuplicateObject(_))
    ));
    assert!(matches!(
        world.add_object("y", ObjectKind::Fixture, Pose::identity(), vec![]),
        Err(CollisionError::EmptyObject(_))
    ));
    assert!(matches!(
        world.add_object(
            "z",
            ObjectKind::Fixture,
            Pose::identity(),
            vec![(Pose::identity(), cuboid(-0.1, 0.1, 0.1))]
        ),
        Err(CollisionError::Shape { .. })
    ));
    let x = world.object_id("x").unwrap();
    assert!(matches!(
        world.attach(x, "panda_hand", Pose::identity(), &[], 0.005, 100),
        Err(CollisionError::FixtureMoved(_))
    ));
    assert!(matches!(
        world.set_allowed_contact(x, "nope", true),
        Err(CollisionError::UnknownLink(_))
    ));
}
