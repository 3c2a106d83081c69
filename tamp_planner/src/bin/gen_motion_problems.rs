//! Generates the motion planning problem sets checked in under `tamp_planner/problems/`:
//! `panda_scenes.json` (sets `tabletop`, `shelf`, `cage`) and `edge_cases.json` (an invalid
//! start, goals in collision, a start outside the joint limits and a provably unreachable goal).
//!
//! ```text
//! cargo run --release -p tamp_planner --bin gen_motion_problems -- \
//!     [--seed N] [--per-set N] [--out-dir tamp_planner/problems]
//! ```
//!
//! Scenes are drawn from a seeded ChaCha8 RNG. Starts and goals are collision-free IK solutions
//! for end-effector poses typical of each scene (pre-grasps above or beside objects on a table,
//! reaching into shelf compartments, reaching into a cage through its open side); each goal list
//! holds 1–3 distinct IK solutions of one pose. `valid` is what the collision checker says about
//! the start and every goal (and the joint limits). A candidate is kept only if RRT-Connect
//! (with a seed other than the bench's and a 2 s budget) solves it once; the number dropped is
//! printed.

use std::f64::consts::{FRAC_PI_2, PI};

use anyhow::{bail, Context, Result};
use hitl_core::ik::{IkParams, IkSolver};
use hitl_core::se3::Pose;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{rngs::ChaCha8Rng, RngExt, SeedableRng};
use tamp_planner::motion::problems::{
    build_world, write_problems, Obstacle, ObstacleShape, Problem, ProblemFile, ProblemSet,
};
use tamp_planner::motion::space::{distance, ArmConfig, ARM_DOF};
use tamp_planner::motion::{
    PandaMotion, RrtConnect, RrtConnectParams, ValidityChecker, BENCH_FINGER_OPENING_M,
};

/// A scene's frame: placed at `xy` with yaw `yaw` on the floor plane (z = 0).
#[derive(Clone, Copy)]
struct Frame {
    pose: Isometry3<f64>,
}

impl Frame {
    fn new(x: f64, y: f64, yaw: f64) -> Self {
        Self {
            pose: Isometry3::from_parts(
                Translation3::new(x, y, 0.0),
                UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
            ),
        }
    }

    fn yaw(&self) -> f64 {
        self.pose.rotation.euler_angles().2
    }

    fn at(&self, local: Isometry3<f64>) -> Isometry3<f64> {
        self.pose * local
    }
}

fn local(x: f64, y: f64, z: f64) -> Isometry3<f64> {
    Isometry3::translation(x, y, z)
}

fn obstacle(name: String, pose: Isometry3<f64>, shape: ObstacleShape) -> Obstacle {
    let t = pose.translation.vector;
    let q = pose.rotation;
    Obstacle {
        name,
        shape,
        center: [t.x, t.y, t.z],
        orientation_xyzw: [q.i, q.j, q.k, q.w],
    }
}

fn cuboid(name: impl Into<String>, pose: Isometry3<f64>, h: [f64; 3]) -> Obstacle {
    obstacle(
        name.into(),
        pose,
        ObstacleShape::Cuboid { half_extents_m: h },
    )
}

fn cylinder(name: impl Into<String>, pose: Isometry3<f64>, r: f64, len: f64) -> Obstacle {
    obstacle(
        name.into(),
        pose,
        ObstacleShape::Cylinder {
            radius_m: r,
            length_m: len,
        },
    )
}

/// A tool pose whose approach axis (TCP z) points down, turned by `yaw` about world z.
fn top_down(p: Vector3<f64>, yaw: f64) -> Pose {
    Isometry3::from_parts(
        Translation3::from(p),
        UnitQuaternion::from_euler_angles(0.0, 0.0, yaw)
            * UnitQuaternion::from_euler_angles(PI, 0.0, 0.0),
    )
}

/// A tool pose approaching horizontally along heading `heading` (TCP z = (cos, sin, 0) tilted
/// down by `pitch`), rolled by `roll` about the approach axis.
fn horizontal(p: Vector3<f64>, heading: f64, pitch: f64, roll: f64) -> Pose {
    Isometry3::from_parts(
        Translation3::from(p),
        UnitQuaternion::from_euler_angles(0.0, 0.0, heading)
            * UnitQuaternion::from_euler_angles(0.0, FRAC_PI_2 + pitch, 0.0)
            * UnitQuaternion::from_euler_angles(0.0, 0.0, roll),
    )
}

struct Generator {
    setup: PandaMotion,
    rng: ChaCha8Rng,
    dropped_unsolved: usize,
    dropped_no_ik: usize,
}

/// A candidate scene: obstacles and two pose samplers (start, goal).
struct Scene {
    obstacles: Vec<Obstacle>,
    start_poses: Vec<Pose>,
    goal_poses: Vec<Pose>,
}

impl Generator {
    fn u(&mut self, lo: f64, hi: f64) -> f64 {
        self.rng.random_range(lo..hi)
    }

    /// Collision-free IK solutions for `pose` in `obstacles`, pairwise ≥ 0.3 rad apart.
    fn ik(&mut self, obstacles: &[Obstacle], pose: &Pose, max: usize) -> Result<Vec<ArmConfig>> {
        let world = build_world(self.setup.robot.clone(), obstacles)?;
        let mut checker = self.setup.checker(&world, 0.0)?;
        let arm = &self.setup.panda.arm;
        let mut out: Vec<ArmConfig> = Vec::new();
        let mut solver = IkSolver::new(
            arm,
            IkParams {
                max_attempts: 30,
                rng_seed: self.rng.random(),
                ..IkParams::default()
            },
        )?;
        let mut seed = vec![0.0; ARM_DOF];
        for _ in 0..(3 * max) {
            solver.random_configuration(&mut seed);
            let sol = solver.solve_filtered(pose, &seed, |q| {
                let mut a = [0.0; ARM_DOF];
                a.copy_from_slice(q);
                checker.is_valid(&a) && out.iter().all(|o| distance(o, &a) > 0.3)
            });
            if let Ok(s) = sol {
                let mut a = [0.0; ARM_DOF];
                a.copy_from_slice(&s.q);
                out.push(a);
                if out.len() >= max {
                    break;
                }
            }
        }
        Ok(out)
    }

    fn tabletop(&mut self) -> Scene {
        let h = self.u(-0.05, 0.12); // table top height
        let depth = self.u(0.6, 0.8);
        let width = self.u(1.0, 1.4);
        let x0 = self.u(0.22, 0.3);
        let f = Frame::new(0.0, self.u(-0.1, 0.1), self.u(-0.25, 0.25));
        let mut obstacles = vec![cuboid(
            "table",
            f.at(local(x0 + depth / 2.0, 0.0, h - 0.02)),
            [depth / 2.0, width / 2.0, 0.02],
        )];
        let n = self.rng.random_range(5..=9);
        let mut placed: Vec<(f64, f64, f64)> = Vec::new(); // x, y, top
        let mut tries = 0;
        while placed.len() < n && tries < 200 {
            tries += 1;
            let x = self.u(x0 + 0.1, x0 + depth.min(0.6));
            let y = self.u(-0.45, 0.45);
            if placed
                .iter()
                .any(|(px, py, _)| (px - x).hypot(py - y) < 0.14)
            {
                continue;
            }
            let yaw = self.u(-PI, PI);
            let k = placed.len();
            let (o, top) = match self.rng.random_range(0..3) {
                0 => {
                    let hz = self.u(0.03, 0.1);
                    let he = [self.u(0.02, 0.05), self.u(0.02, 0.05), hz];
                    let pose = f
                        .at(local(x, y, h + hz) * UnitQuaternion::from_euler_angles(0.0, 0.0, yaw));
                    (cuboid(format!("box{k}"), pose, he), h + 2.0 * hz)
                }
                1 => {
                    let len = self.u(0.08, 0.25);
                    let r = self.u(0.02, 0.045);
                    (
                        cylinder(format!("can{k}"), f.at(local(x, y, h + len / 2.0)), r, len),
                        h + len,
                    )
                }
                _ => {
                    let r = self.u(0.03, 0.05);
                    (
                        obstacle(
                            format!("ball{k}"),
                            f.at(local(x, y, h + r)),
                            ObstacleShape::Sphere { radius_m: r },
                        ),
                        h + 2.0 * r,
                    )
                }
            };
            obstacles.push(o);
            placed.push((x, y, top));
        }
        let mut poses = Vec::new();
        for &(x, y, top) in &placed {
            // Above the object, or beside it (towards the robot) at a low height.
            let above = f
                .at(local(x, y, top + self.u(0.03, 0.08)))
                .translation
                .vector;
            poses.push(top_down(above, self.u(-PI, PI)));
            let heading = f.yaw() + y.atan2(x) + self.u(-0.3, 0.3);
            let back = self.u(0.1, 0.14);
            let side = f
                .at(local(
                    x - back * heading.cos(),
                    y - back * heading.sin(),
                    h + self.u(0.05, 0.1),
                ))
                .translation
                .vector;
            let roll = if self.rng.random_bool(0.5) {
                0.0
            } else {
                FRAC_PI_2
            };
            poses.push(horizontal(side, heading, self.u(0.0, 0.3), roll));
        }
        Scene {
            obstacles,
            start_poses: poses.clone(),
            goal_poses: poses,
        }
    }

    fn shelf(&mut self) -> Scene {
        let dist = self.u(0.6, 0.75);
        let dir = self.u(-0.6, 0.6);
        let f = Frame::new(dist * dir.cos(), dist * dir.sin(), dir + self.u(-0.2, 0.2));
        let w = self.u(0.7, 0.9) / 2.0; // half width (local y)
        let d = self.u(0.3, 0.36) / 2.0; // half depth (local x)
        let t = 0.01; // half board thickness
        let z0 = self.u(0.0, 0.15);
        let gap = self.u(0.28, 0.34);
        let levels = 3;
        let top = z0 + levels as f64 * gap;
        let mut obstacles = Vec::new();
        for i in 0..=levels {
            obstacles.push(cuboid(
                format!("board{i}"),
                f.at(local(0.0, 0.0, z0 + i as f64 * gap)),
                [d, w, t],
            ));
        }
        let mid = (z0 + top) / 2.0;
        let half_h = (top - z0) / 2.0 + t;
        obstacles.push(cuboid(
            "side_left",
            f.at(local(0.0, w + t, mid)),
            [d, t, half_h],
        ));
        obstacles.push(cuboid(
            "side_right",
            f.at(local(0.0, -w - t, mid)),
            [d, t, half_h],
        ));
        obstacles.push(cuboid(
            "back",
            f.at(local(d + t, 0.0, mid)),
            [t, w + 2.0 * t, half_h],
        ));
        // A few cans standing at the back of the compartments.
        for k in 0..self.rng.random_range(0..=4) {
            let level = self.rng.random_range(0..levels);
            let len = self.u(0.08, 0.16);
            let pose = f.at(local(
                self.u(0.02, d - 0.05),
                self.u(-w + 0.05, w - 0.05),
                z0 + level as f64 * gap + t + len / 2.0,
            ));
            obstacles.push(cylinder(format!("can{k}"), pose, self.u(0.02, 0.035), len));
        }
        // Poses reaching into the compartments from the front (the robot side, local −x).
        let mut poses = Vec::new();
        for level in 0..levels {
            for _ in 0..3 {
                let p = f
                    .at(local(
                        -d + self.u(0.06, 0.16),
                        self.u(-w + 0.12, w - 0.12),
                        z0 + level as f64 * gap + self.u(0.09, gap - 0.1),
                    ))
                    .translation
                    .vector;
                let roll = if self.rng.random_bool(0.5) {
                    0.0
                } else {
                    FRAC_PI_2
                };
                poses.push(horizontal(
                    p,
                    f.yaw() + self.u(-0.25, 0.25),
                    self.u(-0.1, 0.2),
                    roll,
                ));
            }
        }
        Scene {
            obstacles,
            start_poses: poses.clone(),
            goal_poses: poses,
        }
    }

    fn cage(&mut self) -> Scene {
        let dist = self.u(0.5, 0.62);
        let dir = self.u(-0.5, 0.5);
        let f = Frame::new(dist * dir.cos(), dist * dir.sin(), dir + self.u(-0.2, 0.2));
        let hx = self.u(0.36, 0.44) / 2.0; // half depth (local x, away from the robot)
        let hy = self.u(0.4, 0.5) / 2.0; // half width
        let z0 = self.u(0.05, 0.25);
        let height = self.u(0.35, 0.45);
        let t = 0.01;
        let r = 0.012; // bar radius
        let mid = z0 + height / 2.0;
        let mut obstacles = vec![
            cuboid("floor", f.at(local(0.0, 0.0, z0)), [hx, hy, t]),
            cuboid("roof", f.at(local(0.0, 0.0, z0 + height)), [hx, hy, t]),
            cuboid("back", f.at(local(hx, 0.0, mid)), [t, hy, height / 2.0]),
        ];
        // Side walls of vertical bars 0.08–0.1 m apart, with a rail half way up.
        for (side, y) in [("left", hy), ("right", -hy)] {
            let n = self.rng.random_range(4..=5);
            for i in 0..n {
                let x = -hx + (i as f64 + 0.5) * (2.0 * hx) / n as f64;
                obstacles.push(cylinder(
                    format!("{side}_bar{i}"),
                    f.at(local(x, y, mid)),
                    r,
                    height,
                ));
            }
            obstacles.push(cylinder(
                format!("{side}_rail"),
                f.at(local(0.0, y, mid) * UnitQuaternion::from_euler_angles(0.0, FRAC_PI_2, 0.0)),
                r,
                2.0 * hx,
            ));
        }
        // The open front: two corner posts and a lintel lowering the opening.
        let lintel = self.u(0.04, 0.1);
        for (i, y) in [hy, -hy].into_iter().enumerate() {
            obstacles.push(cylinder(
                format!("post{i}"),
                f.at(local(-hx, y, mid)),
                r,
                height,
            ));
        }
        obstacles.push(cuboid(
            "lintel",
            f.at(local(-hx, 0.0, z0 + height - lintel / 2.0)),
            [t, hy, lintel / 2.0],
        ));
        // Goals inside, reached through the front; starts outside: above the roof or beside.
        let mut goals = Vec::new();
        for _ in 0..6 {
            let p = f
                .at(local(
                    self.u(-hx + 0.08, hx - 0.12),
                    self.u(-hy + 0.1, hy - 0.1),
                    z0 + self.u(0.1, (height - lintel - 0.06).max(0.12)),
                ))
                .translation
                .vector;
            let roll = if self.rng.random_bool(0.5) {
                0.0
            } else {
                FRAC_PI_2
            };
            goals.push(horizontal(
                p,
                f.yaw() + self.u(-0.3, 0.3),
                self.u(-0.1, 0.3),
                roll,
            ));
        }
        let mut starts = Vec::new();
        for _ in 0..4 {
            let above = f
                .at(local(
                    self.u(-hx, hx),
                    self.u(-hy, hy),
                    z0 + height + self.u(0.12, 0.25),
                ))
                .translation
                .vector;
            starts.push(top_down(above, self.u(-PI, PI)));
            let s = self.u(-1.0, 1.0).signum();
            let beside = f
                .at(local(
                    self.u(-hx - 0.1, 0.0),
                    s * (hy + self.u(0.15, 0.25)),
                    z0 + self.u(0.05, height),
                ))
                .translation
                .vector;
            starts.push(top_down(beside, self.u(-PI, PI)));
        }
        Scene {
            obstacles,
            start_poses: starts,
            goal_poses: goals,
        }
    }

    /// Draws scenes of `kind` until `count` problems are kept.
    fn set(&mut self, kind: &str, count: usize) -> Result<ProblemSet> {
        let mut problems = Vec::new();
        let mut attempts = 0;
        while problems.len() < count {
            attempts += 1;
            if attempts > 50 * count {
                bail!(
                    "{kind}: only {} problems after {attempts} scenes",
                    problems.len()
                );
            }
            let scene = match kind {
                "tabletop" => self.tabletop(),
                "shelf" => self.shelf(),
                "cage" => self.cage(),
                _ => unreachable!("known kinds only"),
            };
            let si = self.rng.random_range(0..scene.start_poses.len());
            let mut gi = self.rng.random_range(0..scene.goal_poses.len());
            if kind != "cage" && gi == si {
                gi = (gi + 1) % scene.goal_poses.len();
            }
            let start = self.ik(&scene.obstacles, &scene.start_poses[si], 1)?;
            let max_goals = self.rng.random_range(1..=3);
            let goals = self.ik(&scene.obstacles, &scene.goal_poses[gi], max_goals)?;
            let (Some(&start), false) = (start.first(), goals.is_empty()) else {
                self.dropped_no_ik += 1;
                continue;
            };
            if goals.iter().all(|g| distance(g, &start) < 0.5) {
                continue; // too easy
            }
            let p = Problem {
                set: kind.to_string(),
                index: problems.len() as u64,
                start,
                goals,
                obstacles: scene.obstacles,
                valid: true,
            };
            if !self.honest_valid(&p)? {
                bail!("{kind}: IK returned a configuration the checker rejects");
            }
            if !self.solvable(&p)? {
                self.dropped_unsolved += 1;
                continue;
            }
            problems.push(p);
        }
        Ok(ProblemSet {
            name: kind.to_string(),
            problems,
        })
    }

    /// Whether the start and every goal are within the limits and collision-free.
    fn honest_valid(&self, p: &Problem) -> Result<bool> {
        let world = build_world(self.setup.robot.clone(), &p.obstacles)?;
        let mut checker = self.setup.checker(&world, 0.0)?;
        let b = &self.setup.bounds;
        Ok(std::iter::once(&p.start)
            .chain(&p.goals)
            .all(|q| b.check(q).is_ok() && checker.is_valid(q)))
    }

    fn solvable(&self, p: &Problem) -> Result<bool> {
        let world = build_world(self.setup.robot.clone(), &p.obstacles)?;
        let mut checker = self.setup.checker(&world, 0.0)?;
        let mut planner = RrtConnect::new(
            self.setup.bounds,
            RrtConnectParams {
                timeout_s: 2.0,
                seed: 0x0005_eed0_f9e4,
                ..RrtConnectParams::default()
            },
        )?;
        Ok(planner.plan(&mut checker, &p.start, &p.goals).is_ok())
    }

    /// Hand-made problems for the tests.
    fn edge_cases(&mut self) -> Result<ProblemSet> {
        let mut problems = Vec::new();
        let table = cuboid("table", local(0.6, 0.0, -0.02), [0.3, 0.6, 0.02]);
        let ready = hitl_core::panda::READY;
        let reach = {
            let mut q = ready;
            q[0] = 0.8;
            q
        };
        // 0: the start's hand is inside a box.
        let tcp = self.setup.panda.arm.forward(&ready)?;
        let t = tcp.translation.vector;
        problems.push(Problem {
            set: "edge".into(),
            index: 0,
            start: ready,
            goals: vec![reach],
            obstacles: vec![
                table.clone(),
                cuboid("box_around_hand", local(t.x, t.y, t.z), [0.05, 0.05, 0.05]),
            ],
            valid: false,
        });
        // 1: every goal is in collision (a pillar through the goal's hand).
        let tcp = self.setup.panda.arm.forward(&reach)?;
        let t = tcp.translation.vector;
        let mut reach2 = reach;
        reach2[6] = 0.0;
        problems.push(Problem {
            set: "edge".into(),
            index: 1,
            start: ready,
            goals: vec![reach, reach2],
            obstacles: vec![
                table.clone(),
                cylinder("pillar", local(t.x, t.y, 0.5), 0.06, 1.0),
            ],
            valid: false,
        });
        // 2: the start is outside the datasheet limits (joint 4 above −0.0698 rad).
        let mut out = ready;
        out[3] = 0.05;
        problems.push(Problem {
            set: "edge".into(),
            index: 2,
            start: out,
            goals: vec![reach],
            obstacles: vec![table],
            valid: false,
        });
        // 3: unreachable. A plate at z 0.60–0.62 over the robot: with |q2| < 0.56 rad the
        // upper arm (link 3's sphere 0.06 m below its origin, radius 0.05) always reaches into
        // it, so no path joins q2 > 0.56 to q2 < −0.56. Start and goal are free on either side.
        let plate = cuboid("plate", local(0.0, 0.0, 0.61), [1.2, 1.2, 0.01]);
        let world = build_world(self.setup.robot.clone(), std::slice::from_ref(&plate))?;
        let mut checker = self.setup.checker(&world, 0.0)?;
        let b = self.setup.bounds;
        let mut free = |sign: f64, rng: &mut ChaCha8Rng| -> Result<ArmConfig> {
            for _ in 0..100_000 {
                let mut q = [0.0; ARM_DOF];
                for (j, v) in q.iter_mut().enumerate() {
                    *v = rng.random_range(b.lower[j]..b.upper[j]);
                }
                q[1] = sign * rng.random_range(0.9..1.6);
                if checker.is_valid(&q) {
                    return Ok(q);
                }
            }
            bail!("no free configuration under the plate");
        };
        let start = free(1.0, &mut self.rng)?;
        let goal = free(-1.0, &mut self.rng)?;
        problems.push(Problem {
            set: "edge".into(),
            index: 3,
            start,
            goals: vec![goal],
            obstacles: vec![plate],
            valid: true,
        });
        for p in &problems {
            if self.honest_valid(p)? != p.valid {
                bail!("edge case {} is not what it claims", p.index);
            }
        }
        Ok(ProblemSet {
            name: "edge".into(),
            problems,
        })
    }
}

fn main() -> Result<()> {
    let mut seed = 2024u64;
    let mut per_set = 40usize;
    let mut out_dir = String::from("tamp_planner/problems");
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut v = || args.next().with_context(|| format!("{a} needs a value"));
        match a.as_str() {
            "--seed" => seed = v()?.parse()?,
            "--per-set" => per_set = v()?.parse()?,
            "--out-dir" => out_dir = v()?,
            other => bail!("unknown argument {other:?}"),
        }
    }
    let mut g = Generator {
        setup: PandaMotion::new(BENCH_FINGER_OPENING_M)?,
        rng: ChaCha8Rng::seed_from_u64(seed),
        dropped_unsolved: 0,
        dropped_no_ik: 0,
    };
    let mut sets = Vec::new();
    for kind in ["cage", "shelf", "tabletop"] {
        let s = g.set(kind, per_set)?;
        eprintln!("{kind}: {} problems", s.problems.len());
        sets.push(s);
    }
    eprintln!(
        "dropped: {} candidates without IK solutions, {} not solved within 2 s",
        g.dropped_no_ik, g.dropped_unsolved
    );
    let path = format!("{out_dir}/panda_scenes.json");
    std::fs::write(&path, write_problems(&ProblemFile { sets }))
        .with_context(|| format!("writing {path}"))?;
    let edge = g.edge_cases()?;
    let path = format!("{out_dir}/edge_cases.json");
    std::fs::write(&path, write_problems(&ProblemFile { sets: vec![edge] }))
        .with_context(|| format!("writing {path}"))?;
    Ok(())
}
