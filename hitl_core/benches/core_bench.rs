//! Timing of the hot paths of `hitl_core` on the Panda: forward kinematics, Jacobian, IK,
//! collision queries, and per task: sampling an initial state, evaluating the goals, and a
//! collision check in the task's scene. Prints medians (and 90th percentiles); asserts nothing about speed.
//!
//! Run: `cargo bench -p hitl_core --bench core_bench` (release profile).

use std::hint::black_box;
use std::sync::Arc;
use std::time::Instant;

use hitl_core::collision::{CollisionWorld, ObjectKind};
use hitl_core::geometry::Shape;
use hitl_core::ik::{IkParams, IkSolver};
use hitl_core::panda::{self, Panda};
use hitl_core::se3::{pose_from_xyz_rpy, Pose};
use nalgebra::{Isometry3, Matrix6xX, Vector3};
use rand::{rngs::ChaCha8Rng, RngExt, SeedableRng};

/// Median and 90th percentile of `samples` (nanoseconds).
fn stats(mut samples: Vec<f64>) -> (f64, f64) {
    samples.sort_by(|a, b| a.total_cmp(b));
    let at = |f: f64| samples[((samples.len() - 1) as f64 * f).round() as usize];
    (at(0.5), at(0.9))
}

/// Times `f` in batches of `batch` calls over `n_samples` batches; per-call nanoseconds.
fn time_batches(n_samples: usize, batch: usize, mut f: impl FnMut(usize)) -> (f64, f64) {
    let mut samples = Vec::with_capacity(n_samples);
    let mut k = 0;
    for _ in 0..n_samples {
        let t = Instant::now();
        for _ in 0..batch {
            f(k);
            k += 1;
        }
        samples.push(t.elapsed().as_nanos() as f64 / batch as f64);
    }
    stats(samples)
}

fn report(name: &str, (median, p90): (f64, f64)) {
    println!(
        "{name:<48} median {:>10.1} ns   p90 {:>10.1} ns",
        median, p90
    );
}

fn random_arm(rng: &mut ChaCha8Rng, p: &Panda) -> Vec<f64> {
    (0..7)
        .map(|i| rng.random_range(p.arm.lower_limits()[i]..=p.arm.upper_limits()[i]))
        .collect()
}

fn cuboid(x: f64, y: f64, z: f64) -> Shape {
    Shape::Cuboid {
        half_extents_m: Vector3::new(x, y, z),
    }
}

fn main() {
    // `cargo bench` passes `--bench`; accept and ignore arguments.
    let p = Panda::load().expect("embedded Panda description");
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let configs: Vec<Vec<f64>> = (0..1024)
        .map(|_| p.configuration(&random_arm(&mut rng, &p), 0.04).unwrap())
        .collect();
    let arms: Vec<Vec<f64>> = configs.iter().map(|q| q[..7].to_vec()).collect();
    println!(
        "hitl_core bench (Panda: {} links, {} spheres, {} self pairs)",
        p.model.links().len(),
        p.collision.sphere_count(),
        p.collision.self_collision_pairs().len()
    );

    let mut poses = vec![Isometry3::identity(); p.model.links().len()];
    report(
        "FK, all 13 link poses (RobotModel)",
        time_batches(201, 1000, |k| {
            p.model
                .link_poses_into(black_box(&configs[k % 1024]), &mut poses)
                .unwrap();
            black_box(&poses);
        }),
    );
    report(
        "FK, TCP pose (KinematicChain::forward)",
        time_batches(201, 1000, |k| {
            black_box(p.arm.forward(black_box(&arms[k % 1024])).unwrap());
        }),
    );
    let mut jac = Matrix6xX::zeros(7);
    report(
        "Jacobian 6x7 at the TCP",
        time_batches(201, 1000, |k| {
            black_box(
                p.arm
                    .jacobian_into(black_box(&arms[k % 1024]), &mut jac)
                    .unwrap(),
            );
        }),
    );

    // IK: cold starts from the middle of the joint ranges, and warm starts 0.1 rad away.
    let mut solver = IkSolver::new(
        &p.arm,
        IkParams {
            rng_seed: 3,
            ..IkParams::default()
        },
    )
    .unwrap();
    let mid = p.model.mid_configuration()[..7].to_vec();
    for (label, warm) in [
        ("IK cold start (mid-range seed)", false),
        ("IK warm start (seed 0.1 rad off)", true),
    ] {
        let mut times = Vec::new();
        let mut ok = 0;
        let mut iters = 0;
        let n = 1000;
        for arm in arms.iter().take(n) {
            let target = p.arm.forward(arm).unwrap();
            let seed: Vec<f64> = if warm {
                arm.iter()
                    .map(|v| v + rng.random_range(-0.1..=0.1))
                    .collect()
            } else {
                mid.clone()
            };
            let t = Instant::now();
            let r = solver.solve(&target, &seed);
            times.push(t.elapsed().as_nanos() as f64);
            if let Ok(sol) = r {
                ok += 1;
                iters += sol.iterations;
            }
        }
        report(label, stats(times));
        println!(
            "{:<48} {ok}/{n} solved, mean {:.1} iterations",
            "",
            iters as f64 / ok.max(1) as f64
        );
    }

    // Collision: a table-top scene like the paper's tasks (table, two pegs, a machine-sized
    // box, four cubes), robot base on the table.
    let mut world = CollisionWorld::new(Arc::new(p.collision.clone()));
    let at = |x: f64, y: f64, z: f64| pose_from_xyz_rpy([x, y, z], [0.0, 0.0, 0.0]);
    let table = world
        .add_object(
            "table",
            ObjectKind::Fixture,
            at(0.5, 0.0, -0.025),
            vec![(Pose::identity(), cuboid(0.6, 0.8, 0.025))],
        )
        .unwrap();
    world
        .set_allowed_contact(table, "panda_link0", true)
        .unwrap();
    world
        .add_object(
            "square_peg",
            ObjectKind::Fixture,
            at(0.55, 0.1, 0.1),
            vec![(Pose::identity(), cuboid(0.016, 0.016, 0.1))],
        )
        .unwrap();
    world
        .add_object(
            "round_peg",
            ObjectKind::Fixture,
            at(0.55, -0.1, 0.1),
            vec![(
                Pose::identity(),
                Shape::Cylinder {
                    radius_m: 0.02,
                    half_length_m: 0.1,
                },
            )],
        )
        .unwrap();
    world
        .add_object(
            "machine",
            ObjectKind::Fixture,
            at(0.45, -0.35, 0.15),
            vec![
                (Pose::identity(), cuboid(0.08, 0.08, 0.15)),
                (
                    at(0.0, 0.1, 0.1),
                    Shape::Cylinder {
                        radius_m: 0.03,
                        half_length_m: 0.03,
                    },
                ),
            ],
        )
        .unwrap();
    for i in 0..4 {
        world
            .add_object(
                &format!("cube{i}"),
                ObjectKind::Movable,
                at(0.35 + 0.08 * i as f64, 0.3, 0.02),
                vec![(Pose::identity(), cuboid(0.02, 0.02, 0.02))],
            )
            .unwrap();
    }
    let mut s = world.scratch();
    let free: Vec<usize> = (0..1024)
        .filter(|&k| !world.in_collision(&configs[k], 0.0, &mut s).unwrap())
        .collect();
    println!(
        "random configurations collision-free in this scene: {}/1024",
        free.len()
    );
    report(
        "collision check, random configurations",
        time_batches(201, 1000, |k| {
            black_box(
                world
                    .in_collision(black_box(&configs[k % 1024]), 0.0, &mut s)
                    .unwrap(),
            );
        }),
    );
    report(
        "collision check, collision-free configurations",
        time_batches(201, 1000, |k| {
            black_box(
                world
                    .in_collision(black_box(&configs[free[k % free.len()]]), 0.0, &mut s)
                    .unwrap(),
            );
        }),
    );
    report(
        "distance query, random configurations",
        time_batches(101, 200, |k| {
            black_box(
                world
                    .distance(black_box(&configs[k % 1024]), &mut s)
                    .unwrap(),
            );
        }),
    );
    // Holding a cube at the TCP.
    let cube = world.object_id("cube0").unwrap();
    world
        .attach(
            cube,
            panda::TCP_LINK,
            Pose::identity(),
            &[
                panda::HAND_LINK,
                panda::FINGER_LINKS[0],
                panda::FINGER_LINKS[1],
            ],
            0.005,
            512,
        )
        .unwrap();
    let mut s = world.scratch();
    println!("held 4 cm cube covered by {} spheres", {
        world.update(&configs[0], &mut s).unwrap();
        s.held_spheres().len()
    });
    report(
        "collision check holding a cube, random configs",
        time_batches(201, 1000, |k| {
            black_box(
                world
                    .in_collision(black_box(&configs[k % 1024]), 0.0, &mut s)
                    .unwrap(),
            );
        }),
    );

    // Tasks: initial-state sampling, goal evaluation and a collision check in each scene.
    for (file, text) in hitl_core::task::BUILTIN_TASK_FILES {
        let t = hitl_core::task::TaskDef::from_toml_str(text, file).unwrap();
        report(
            &format!("{}: sample initial state", t.name),
            time_batches(51, 20, |k| {
                black_box(t.sample_initial(black_box(k as u64)).unwrap());
            }),
        );
        let state = t.sample_initial_state(0).unwrap();
        report(
            &format!("{}: evaluate goals", t.name),
            time_batches(51, 200, |_| {
                black_box(t.evaluate(black_box(&state)).unwrap());
            }),
        );
        let mut world = CollisionWorld::new(Arc::new(p.collision.clone()));
        let ids = t.add_state_to_world(&mut world, &state).unwrap();
        world
            .set_allowed_contact(ids[hitl_core::task::TABLE], panda::BASE_LINK, true)
            .unwrap();
        let mut s = world.scratch();
        report(
            &format!("{}: collision check, random configs", t.name),
            time_batches(101, 1000, |k| {
                black_box(
                    world
                        .in_collision(black_box(&configs[k % 1024]), 0.0, &mut s)
                        .unwrap(),
                );
            }),
        );
    }
}
