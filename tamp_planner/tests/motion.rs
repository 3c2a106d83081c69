//! Motion planning on the Panda against the checked-in problem sets (`problems/`): every
//! returned path is re-checked densely, starts and goals are exact, bad starts and goals are
//! reported, an unreachable goal ends within its budget, and planned paths time within the
//! Panda's limits. No DDS, no network.
//!
//! Budgets here are iteration counts (deterministic on any machine); the time budget is tested
//! only for the unreachable problem, where it must be what ends the search.

use std::time::Instant;

use tamp_planner::motion::problems::{build_world, parse_problems, Problem, ProblemFile};
use tamp_planner::motion::space::{distance, path_valid};
use tamp_planner::motion::timing::{time_parameterize, TimingLimits};
use tamp_planner::motion::{
    plan_and_simplify, ConfigError, PandaMotion, PlanError, RrtConnect, RrtConnectParams,
    SimplifyParams, ValidityChecker, BENCH_FINGER_OPENING_M,
};

/// Dense re-check resolution, radians (twice as fine as the planner's 1/32).
const RECHECK_RAD: f64 = 1.0 / 64.0;

fn setup() -> PandaMotion {
    PandaMotion::new(BENCH_FINGER_OPENING_M).expect("embedded Panda")
}

fn load(name: &str) -> ProblemFile {
    let path = format!("{}/problems/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    parse_problems(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn problem<'a>(file: &'a ProblemFile, set: &str, index: u64) -> &'a Problem {
    file.sets
        .iter()
        .find(|s| s.name == set)
        .and_then(|s| s.problems.iter().find(|p| p.index == index))
        .unwrap_or_else(|| panic!("no problem {set}/{index}"))
}

fn iteration_budget(seed: u64) -> RrtConnectParams {
    RrtConnectParams {
        max_iterations: 30_000,
        timeout_s: 600.0,
        seed,
        ..RrtConnectParams::default()
    }
}

#[test]
fn the_files_valid_flags_match_the_collision_checker() {
    let s = setup();
    for name in ["panda_scenes.json", "edge_cases.json"] {
        for set in &load(name).sets {
            for p in &set.problems {
                let world = build_world(s.robot.clone(), &p.obstacles).unwrap();
                let mut c = s.checker(&world, 0.0).unwrap();
                let ok = std::iter::once(&p.start)
                    .chain(&p.goals)
                    .all(|q| s.bounds.check(q).is_ok() && c.is_valid(q));
                assert_eq!(ok, p.valid, "{name} {}/{}", p.set, p.index);
            }
        }
    }
}

#[test]
fn the_scene_file_has_the_three_sets() {
    let f = load("panda_scenes.json");
    let names: Vec<&str> = f.sets.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["cage", "shelf", "tabletop"]);
    for s in &f.sets {
        assert!(s.problems.len() >= 30, "{}", s.name);
        assert!(s
            .problems
            .iter()
            .all(|p| p.valid && !p.obstacles.is_empty()));
    }
}

/// Plans and simplifies every problem of `set` and re-checks each path at 1/64 rad with the
/// plain (zero-clearance) check.
fn solve_set(set: &str) {
    let s = setup();
    let f = load("panda_scenes.json");
    let problems = &f.sets.iter().find(|x| x.name == set).unwrap().problems;
    let mut lengths = Vec::new();
    for p in problems {
        let world = build_world(s.robot.clone(), &p.obstacles).unwrap();
        let mut checker = s.checker(&world, 0.0).unwrap();
        let mut planner = RrtConnect::new(s.bounds, iteration_budget(p.index)).unwrap();
        let r = plan_and_simplify(
            &mut planner,
            &mut checker,
            &p.start,
            &p.goals,
            &SimplifyParams::default(),
        )
        .unwrap_or_else(|e| panic!("{set}/{}: {e}", p.index));
        assert_eq!(r.path.first(), Some(&p.start), "{set}/{}", p.index);
        assert_eq!(
            r.path.last(),
            Some(&p.goals[r.goal_index]),
            "{set}/{}",
            p.index
        );
        let mut verifier = s.checker(&world, 0.0).unwrap();
        assert!(
            path_valid(&mut verifier, &r.path, RECHECK_RAD),
            "{set}/{}: the simplified path collides when re-checked at 1/64 rad",
            p.index
        );
        assert!(r.simplify_stats.length_after_rad <= r.simplify_stats.length_before_rad + 1e-12);
        lengths.push(r.simplify_stats.length_after_rad);
    }
    assert_eq!(lengths.len(), problems.len());
}

#[test]
fn tabletop_paths_are_collision_free_with_exact_ends() {
    solve_set("tabletop");
}

#[test]
fn shelf_paths_are_collision_free_with_exact_ends() {
    solve_set("shelf");
}

#[test]
fn cage_paths_are_collision_free_with_exact_ends() {
    solve_set("cage");
}

#[test]
fn raw_rrt_paths_are_collision_free_too() {
    let s = setup();
    let f = load("panda_scenes.json");
    for set in &f.sets {
        for p in set.problems.iter().take(8) {
            let world = build_world(s.robot.clone(), &p.obstacles).unwrap();
            let mut checker = s.checker(&world, 0.0).unwrap();
            let mut planner = RrtConnect::new(s.bounds, iteration_budget(7)).unwrap();
            let plan = planner.plan(&mut checker, &p.start, &p.goals).unwrap();
            assert!(
                path_valid(
                    &mut s.checker(&world, 0.0).unwrap(),
                    &plan.path,
                    RECHECK_RAD
                ),
                "{}/{}",
                p.set,
                p.index
            );
            assert_eq!(plan.path[0], p.start);
            assert_eq!(*plan.path.last().unwrap(), p.goals[plan.goal_index]);
        }
    }
}

#[test]
fn the_same_seed_gives_the_same_path() {
    let s = setup();
    let f = load("panda_scenes.json");
    let p = problem(&f, "shelf", 3);
    let world = build_world(s.robot.clone(), &p.obstacles).unwrap();
    let run = |seed| {
        let mut checker = s.checker(&world, 0.0).unwrap();
        let mut planner = RrtConnect::new(s.bounds, iteration_budget(seed)).unwrap();
        plan_and_simplify(
            &mut planner,
            &mut checker,
            &p.start,
            &p.goals,
            &SimplifyParams {
                seed,
                ..SimplifyParams::default()
            },
        )
        .unwrap()
    };
    let (a, b) = (run(11), run(11));
    assert_eq!(a.path, b.path);
    assert_eq!(a.plan_stats.iterations, b.plan_stats.iterations);
    assert_eq!(a.plan_stats.collision_checks, b.plan_stats.collision_checks);
}

fn plan_edge(index: u64, params: RrtConnectParams) -> Result<(), PlanError> {
    let s = setup();
    let f = load("edge_cases.json");
    let p = problem(&f, "edge", index);
    let world = build_world(s.robot.clone(), &p.obstacles).unwrap();
    let mut checker = s.checker(&world, 0.0).unwrap();
    let mut planner = RrtConnect::new(s.bounds, params).unwrap();
    planner.plan(&mut checker, &p.start, &p.goals).map(|_| ())
}

#[test]
fn a_start_in_collision_is_reported_as_such() {
    assert_eq!(
        plan_edge(0, RrtConnectParams::default()),
        Err(PlanError::InvalidStart(ConfigError::InCollision))
    );
}

#[test]
fn goals_in_collision_are_reported() {
    assert_eq!(
        plan_edge(1, RrtConnectParams::default()),
        Err(PlanError::AllGoalsInCollision { count: 2 })
    );
}

#[test]
fn a_start_outside_the_limits_names_the_joint() {
    match plan_edge(2, RrtConnectParams::default()) {
        Err(PlanError::InvalidStart(ConfigError::OutOfBounds { joint: 3, .. })) => {}
        other => panic!("expected joint 4 out of bounds, got {other:?}"),
    }
}

#[test]
fn a_free_goal_among_colliding_ones_is_the_one_reached() {
    let s = setup();
    let f = load("edge_cases.json");
    let p = problem(&f, "edge", 1); // both goals collide with the pillar
    let world = build_world(s.robot.clone(), &p.obstacles).unwrap();
    let mut checker = s.checker(&world, 0.0).unwrap();
    let mut free = p.goals[0];
    free[0] = -0.8; // the mirror image, away from the pillar
    assert!(checker.is_valid(&free));
    let goals = [p.goals[0], free, p.goals[1]];
    let mut planner = RrtConnect::new(s.bounds, iteration_budget(0)).unwrap();
    let plan = planner.plan(&mut checker, &p.start, &goals).unwrap();
    assert_eq!(plan.goal_index, 1);
    assert_eq!(plan.stats.goals_in_collision, 2);
    assert_eq!(*plan.path.last().unwrap(), free);
}

/// The unreachable problem's claim: with |q2| < 0.56 rad the arm always touches the plate, so
/// no path joins its start (q2 > 0.9) and goal (q2 < −0.9).
#[test]
fn the_unreachable_problem_is_really_unreachable() {
    use rand::{rngs::ChaCha8Rng, RngExt, SeedableRng};
    let s = setup();
    let f = load("edge_cases.json");
    let p = problem(&f, "edge", 3);
    assert!(p.valid);
    assert!(p.start[1] > 0.9 && p.goals.iter().all(|g| g[1] < -0.9));
    let world = build_world(s.robot.clone(), &p.obstacles).unwrap();
    let mut checker = s.checker(&world, 0.0).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let b = s.bounds;
    for _ in 0..5000 {
        let mut q = [0.0; 7];
        for (j, v) in q.iter_mut().enumerate() {
            *v = rng.random_range(b.lower[j]..b.upper[j]);
        }
        q[1] = rng.random_range(-0.56..0.56);
        assert!(!checker.is_valid(&q), "{q:?} passes under the plate");
    }
}

#[test]
fn an_unreachable_goal_ends_within_its_time_budget() {
    let budget_s = 0.2;
    let t = Instant::now();
    let r = plan_edge(
        3,
        RrtConnectParams {
            timeout_s: budget_s,
            max_iterations: u64::MAX,
            ..RrtConnectParams::default()
        },
    );
    let elapsed = t.elapsed().as_secs_f64();
    match r {
        Err(PlanError::NotSolved {
            reason: tamp_planner::motion::rrt::BudgetExhausted::Time,
            stats,
        }) => {
            assert!(stats.elapsed_s >= budget_s);
            assert!(stats.iterations > 0);
        }
        other => panic!("expected the time budget to end the search, got {other:?}"),
    }
    // One iteration takes well under a millisecond; a second of slack covers a loaded machine
    // and the setup (loading the Panda, building the world).
    assert!(elapsed < budget_s + 1.0, "took {elapsed} s");
}

#[test]
fn an_unreachable_goal_ends_at_its_iteration_budget() {
    match plan_edge(
        3,
        RrtConnectParams {
            timeout_s: 600.0,
            max_iterations: 300,
            ..RrtConnectParams::default()
        },
    ) {
        Err(PlanError::NotSolved {
            reason: tamp_planner::motion::rrt::BudgetExhausted::Iterations,
            stats,
        }) => assert_eq!(stats.iterations, 300),
        other => panic!("expected the iteration budget to end the search, got {other:?}"),
    }
}

#[test]
fn planned_paths_time_within_the_panda_limits() {
    let s = setup();
    let f = load("panda_scenes.json");
    let limits = TimingLimits::panda(&s.panda.arm, 1.0, 1.0).unwrap();
    for (set, index) in [("shelf", 0), ("cage", 1), ("tabletop", 2)] {
        let p = problem(&f, set, index);
        let world = build_world(s.robot.clone(), &p.obstacles).unwrap();
        let mut checker = s.checker(&world, 0.0).unwrap();
        let mut planner = RrtConnect::new(s.bounds, iteration_budget(0)).unwrap();
        let r = plan_and_simplify(
            &mut planner,
            &mut checker,
            &p.start,
            &p.goals,
            &SimplifyParams::default(),
        )
        .unwrap();
        let tr = time_parameterize(&r.path, &s.joint_names(), &limits, 20.0).unwrap();
        assert_eq!(tr.joint_names[0], "panda_joint1");
        assert_eq!(tr.points[0].positions, p.start.to_vec());
        let last = tr.points.last().unwrap();
        assert_eq!(last.positions, p.goals[r.goal_index].to_vec());
        assert!(last.velocities.iter().all(|v| *v == 0.0));
        let tol = 1e-9;
        for w in tr.points.windows(2) {
            let dt = w[1].time_from_start_s - w[0].time_from_start_s;
            assert!(dt > 0.0 && dt <= 0.05 + 1e-12);
            for j in 0..7 {
                let (v, a) = (
                    limits.velocity_rad_per_s[j],
                    limits.acceleration_rad_per_s2[j],
                );
                assert!(w[1].velocities[j].abs() <= v * (1.0 + tol));
                assert!(w[1].accelerations[j].abs() <= a * (1.0 + tol));
                let dv = (w[1].velocities[j] - w[0].velocities[j]).abs();
                assert!(dv <= a * dt * (1.0 + 1e-6) + tol, "{set}: joint {j}");
            }
            // Samples stay on the collision-checked path: each lies on one of its segments.
            let q: [f64; 7] = w[1].positions.clone().try_into().unwrap();
            let on_path = r.path.windows(2).any(|s| {
                let (d_as, d_sb, d_ab) = (
                    distance(&s[0], &q),
                    distance(&q, &s[1]),
                    distance(&s[0], &s[1]),
                );
                (d_as + d_sb - d_ab).abs() < 1e-9
            });
            assert!(on_path, "{set}: sample off the path");
        }
    }
}

/// The checker takes the world as it is, held object included: plans with a cube in the hand
/// stay clear of the scene with the cube.
#[test]
fn paths_with_a_held_object_are_collision_free_with_it() {
    use hitl_core::collision::ObjectKind;
    use hitl_core::geometry::Shape;
    use hitl_core::panda;
    use hitl_core::se3::Pose;
    let s = setup();
    let f = load("panda_scenes.json");
    let mut tested = 0;
    for p in &f
        .sets
        .iter()
        .find(|x| x.name == "tabletop")
        .unwrap()
        .problems
    {
        let mut world = build_world(s.robot.clone(), &p.obstacles).unwrap();
        let cube = world
            .add_object(
                "held_cube",
                ObjectKind::Movable,
                Pose::identity(),
                vec![(
                    Pose::identity(),
                    Shape::Cuboid {
                        half_extents_m: nalgebra::Vector3::new(0.02, 0.02, 0.02),
                    },
                )],
            )
            .unwrap();
        let touch = [
            panda::HAND_LINK,
            panda::FINGER_LINKS[0],
            panda::FINGER_LINKS[1],
        ];
        world
            .attach(cube, panda::TCP_LINK, Pose::identity(), &touch, 0.005, 512)
            .unwrap();
        let mut checker = s.checker(&world, 0.0).unwrap();
        if !checker.is_valid(&p.start) || !p.goals.iter().any(|g| checker.is_valid(g)) {
            continue; // the cube hits the scene at the start or at every goal
        }
        let mut planner = RrtConnect::new(s.bounds, iteration_budget(p.index)).unwrap();
        let r = plan_and_simplify(
            &mut planner,
            &mut checker,
            &p.start,
            &p.goals,
            &SimplifyParams::default(),
        )
        .unwrap_or_else(|e| panic!("tabletop/{} holding a cube: {e}", p.index));
        let mut verifier = s.checker(&world, 0.0).unwrap();
        assert!(
            path_valid(&mut verifier, &r.path, RECHECK_RAD),
            "tabletop/{} holding a cube",
            p.index
        );
        tested += 1;
        if tested == 10 {
            break;
        }
    }
    assert!(
        tested >= 5,
        "only {tested} problems are valid with the cube"
    );
}
