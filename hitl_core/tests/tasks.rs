//! Task files: every shipped file loads; sampling is deterministic, inside the regions and
//! overlap-free; success states pass and near misses fail exactly the condition they break;
//! bad files are rejected with the offending field named.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use hitl_core::collision::{Body, CollisionWorld};
use hitl_core::panda::{self, Panda};
use hitl_core::se3::{pose_from_xyz_rpy, Pose};
use hitl_core::task::{self, TaskDef, TaskError, WorldState, BUILTIN_TASK_FILES, TABLE};

fn tasks_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tasks")
}

#[test]
fn every_task_file_loads_and_is_shipped() {
    let mut on_disk: Vec<String> = std::fs::read_dir(tasks_dir())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.ends_with(".toml"))
        .collect();
    on_disk.sort();
    let mut shipped: Vec<String> = BUILTIN_TASK_FILES
        .iter()
        .map(|(f, _)| f.to_string())
        .collect();
    shipped.sort();
    assert_eq!(
        on_disk, shipped,
        "tasks/ and BUILTIN_TASK_FILES must list the same files"
    );
    for file in &on_disk {
        let t = TaskDef::from_file(tasks_dir().join(file)).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            format!("{}.toml", t.name),
            *file,
            "file name is the task name"
        );
        assert_eq!(task::builtin(&t.name).unwrap().unwrap(), t);
    }
    assert!(task::builtin("no_such_task").is_none());
}

#[test]
fn sampling_is_deterministic_inside_regions_and_overlap_free() {
    for (file, _) in BUILTIN_TASK_FILES {
        let t = TaskDef::from_file(tasks_dir().join(file)).unwrap();
        assert_eq!(
            t.sample_initial_poses(3).unwrap(),
            t.sample_initial_poses(3).unwrap()
        );
        assert_ne!(
            t.sample_initial_poses(3).unwrap(),
            t.sample_initial_poses(4).unwrap()
        );
        for seed in 0..200 {
            let poses = t.sample_initial_poses(seed).unwrap();
            assert_eq!(
                poses.len(),
                t.objects.len() + 1,
                "every object and the table"
            );
            for o in &t.objects {
                let p = poses[&o.name];
                if let Some(r) = &o.initial {
                    let v = p.translation.vector;
                    assert!(v.x >= r.x_m[0] && v.x <= r.x_m[1], "{} x {}", o.name, v.x);
                    assert!(v.y >= r.y_m[0] && v.y <= r.y_m[1], "{} y {}", o.name, v.y);
                    assert_eq!(v.z, r.z_m);
                } else {
                    assert_eq!(p, o.pose.unwrap().pose());
                }
            }
            // Overlap-free (coarse check; the sampler keeps xy footprints disjoint): no part's
            // centre lies inside a part of another object.
            let placed: Vec<(&str, Vec<(Pose, hitl_core::geometry::Shape)>)> = t
                .objects
                .iter()
                .map(|o| {
                    (
                        o.name.as_str(),
                        o.shapes()
                            .into_iter()
                            .map(|(lp, s)| (poses[&o.name] * lp, s))
                            .collect(),
                    )
                })
                .collect();
            for (i, (na, pa)) in placed.iter().enumerate() {
                for (nb, pb) in &placed[i + 1..] {
                    for (wa, sa) in pa {
                        for (wb, sb) in pb {
                            // Centres of each part are outside the other part.
                            let ca = nalgebra::Point3::from(wa.translation.vector);
                            let cb = nalgebra::Point3::from(wb.translation.vector);
                            assert!(
                                sb.signed_distance(&(wb.inverse() * ca)) > 0.0,
                                "{na} inside {nb} (seed {seed})"
                            );
                            assert!(
                                sa.signed_distance(&(wa.inverse() * cb)) > 0.0,
                                "{nb} inside {na} (seed {seed})"
                            );
                        }
                    }
                }
            }
        }
    }
}

fn square() -> TaskDef {
    task::builtin("square").unwrap().unwrap()
}

fn at(x: f64, y: f64, z: f64) -> Pose {
    pose_from_xyz_rpy([x, y, z], [0.0; 3])
}

#[test]
fn square_success_and_near_misses() {
    let t = square();
    let peg = t
        .object("square_peg")
        .unwrap()
        .pose
        .unwrap()
        .pose()
        .translation
        .vector;
    let table = t.table_top_z_m;
    let state = |dx: f64, dy: f64, height: f64| WorldState {
        poses: BTreeMap::from([
            (
                "square_nut".to_string(),
                at(peg.x + dx, peg.y + dy, table + height),
            ),
            ("square_peg".to_string(), at(peg.x, peg.y, peg.z)),
        ]),
        ..WorldState::default()
    };
    let report = t.evaluate(&state(0.005, -0.004, 0.01)).unwrap();
    assert!(report.success, "{report:?}");
    assert_eq!(report.goals[0].literal, "Attached(square_nut, square_peg)");
    // Each near miss fails exactly its own condition.
    for (dx, dy, h, failed) in [
        (0.031, 0.0, 0.01, vec![0]),
        (0.0, -0.031, 0.01, vec![0]),
        (0.029, 0.029, 0.01, vec![]),
        (0.0, 0.0, 0.051, vec![1]),
        (0.04, 0.0, 0.06, vec![0, 1]),
    ] {
        let r = t.evaluate(&state(dx, dy, h)).unwrap();
        assert_eq!(
            r.goals[0].failed_conditions, failed,
            "dx {dx} dy {dy} h {h}"
        );
        assert_eq!(r.success, failed.is_empty());
    }
    // A state without the nut is an error, not a failure.
    let e = t.evaluate(&WorldState::default()).unwrap_err();
    assert!(
        matches!(&e, TaskError::MissingState { what, .. } if what.contains("square_nut")),
        "{e}"
    );
}

#[test]
fn stack_three_success_and_near_misses() {
    let t = task::builtin("stack_three").unwrap().unwrap();
    let z0 = t.table_top_z_m;
    let stacked = || {
        let mut s = WorldState {
            poses: BTreeMap::from([
                ("cube_b".to_string(), at(0.0, 0.0, z0 + 0.025)),
                ("cube_a".to_string(), at(0.0, 0.0, z0 + 0.05 + 0.02)),
                ("cube_c".to_string(), at(0.0, 0.0, z0 + 0.09 + 0.02)),
            ]),
            ..WorldState::default()
        };
        s.add_contact("cube_b", "cube_a");
        s.add_contact("cube_c", "cube_a");
        s.add_contact("cube_b", TABLE);
        s
    };
    assert!(t.evaluate(&stacked()).unwrap().success);
    // Near misses, each breaking one condition of one literal.
    let mut held_a = stacked();
    held_a.grasped.insert("cube_a".into());
    let mut low_a = stacked();
    low_a
        .poses
        .insert("cube_a".into(), at(0.0, 0.0, z0 + 0.039));
    let mut apart = stacked();
    apart
        .contacts
        .remove(&("cube_a".to_string(), "cube_b".to_string()));
    let mut held_c = stacked();
    held_c.grasped.insert("cube_c".into());
    let mut low_c = stacked();
    low_c
        .poses
        .insert("cube_c".into(), at(0.0, 0.0, z0 + 0.079));
    let mut c_off = stacked();
    c_off
        .contacts
        .remove(&("cube_a".to_string(), "cube_c".to_string()));
    for (name, state, goal, cond) in [
        ("A grasped", held_a, 0, 0),
        ("A low", low_a, 0, 1),
        ("A not on B", apart, 0, 2),
        ("C grasped", held_c, 1, 0),
        ("C low", low_c, 1, 1),
        ("C not on A", c_off, 1, 2),
    ] {
        let r = t.evaluate(&state).unwrap();
        assert!(!r.success, "{name}");
        for (g, res) in r.goals.iter().enumerate() {
            let expect: Vec<usize> = if g == goal { vec![cond] } else { vec![] };
            assert_eq!(res.failed_conditions, expect, "{name}: goal {g}");
        }
    }
}

#[test]
fn tasks_populate_a_collision_world_the_robot_starts_free_in() {
    let p = Panda::load().unwrap();
    let ready = p.configuration(&panda::READY, 0.04).unwrap();
    let mut ik = hitl_core::IkSolver::new(&p.arm, hitl_core::IkParams::default()).unwrap();
    let target = pose_from_xyz_rpy([0.45, -0.3, -0.03], [std::f64::consts::PI, 0.0, 0.0]);
    let into_table = ik.solve(&target, &panda::READY).unwrap().q;
    for (file, _) in BUILTIN_TASK_FILES {
        let t = TaskDef::from_file(tasks_dir().join(file)).unwrap();
        for seed in 0..20 {
            let mut world = CollisionWorld::new(Arc::new(p.collision.clone()));
            let ids = t
                .add_to_world(&mut world, &t.sample_initial_poses(seed).unwrap())
                .unwrap();
            world
                .set_allowed_contact(ids[TABLE], panda::BASE_LINK, true)
                .unwrap();
            let mut s = world.scratch();
            let hit = world.first_collision(&ready, 0.0, &mut s).unwrap();
            assert_eq!(hit, None, "{} seed {seed}", t.name);
            // Reaching 3 cm into the table top (TCP pointing down, base frame) hits the table.
            let hit_q = p.configuration(&into_table, 0.04).unwrap();
            let hit = world.first_collision(&hit_q, 0.0, &mut s).unwrap();
            assert_eq!(
                hit.map(|(_, b)| b),
                Some(Body::Object(ids[TABLE])),
                "{}",
                t.name
            );
        }
    }
}

fn broken(edit: impl Fn(&str) -> String) -> TaskError {
    let text = edit(BUILTIN_TASK_FILES[1].1);
    TaskDef::from_toml_str(&text, "edited.toml").expect_err("the edited file must be rejected")
}

#[test]
fn bad_task_files_name_the_problem() {
    let cases: Vec<(&str, TaskError, &str)> = vec![
        (
            "unknown key",
            broken(|s| s.replace("role = \"fixture\"", "role = \"fixture\"\nmass_kg = 1.0")),
            "mass_kg",
        ),
        (
            "missing key",
            broken(|s| s.replace("table_top_z_m = 0.82\n", "")),
            "table_top_z_m",
        ),
        (
            "bad role",
            broken(|s| s.replacen("role = \"fixture\"", "role = \"static\"", 1)),
            "static",
        ),
        (
            "duplicate name",
            broken(|s| s.replace("name = \"round_peg\"", "name = \"square_peg\"")),
            "duplicate",
        ),
        (
            "reserved name",
            broken(|s| s.replace("name = \"round_peg\"", "name = \"table\"")),
            "reserved",
        ),
        (
            "inverted region",
            broken(|s| s.replace("x_m = [-0.115, -0.11]", "x_m = [-0.11, -0.115]")),
            "initial.x_m",
        ),
        (
            "unknown object",
            broken(|s| s.replace("target = \"square_peg\"", "target = \"peg\"")),
            "\"peg\"",
        ),
        (
            "fixture without pose",
            broken(|s| s.replace("pose = { xyz = [0.23, -0.10, 0.85] }", "")),
            "fixed pose",
        ),
        (
            "pose and region",
            broken(|s| {
                s.replace(
                    "initial = {",
                    "pose = { xyz = [0.0, 0.0, 0.9] }\ninitial = {",
                )
            }),
            "not both",
        ),
        (
            "zero tolerance",
            broken(|s| s.replace("tolerance_m = 0.03", "tolerance_m = 0.0")),
            "tolerance_m",
        ),
        (
            "bad shape",
            broken(|s| {
                s.replace(
                    "radius_m = 0.02, half_length_m = 0.1",
                    "radius_m = -0.02, half_length_m = 0.1",
                )
            }),
            "cylinder",
        ),
        (
            "bad colour",
            broken(|s| {
                s.replacen(
                    "rgba = [0.6, 0.6, 0.6, 1.0]",
                    "rgba = [0.6, 0.6, 1.6, 1.0]",
                    1,
                )
            }),
            "rgba",
        ),
        (
            "unknown check",
            broken(|s| s.replace("check = \"height_below_table\"", "check = \"below\"")),
            "below",
        ),
        (
            "toml syntax",
            broken(|s| s.replace("[table]", "[table")),
            "edited.toml",
        ),
    ];
    for (what, err, needle) in cases {
        let msg = err.to_string();
        assert!(
            msg.contains(needle),
            "{what}: {msg:?} should mention {needle:?}"
        );
        println!("{what}: {msg}");
    }
    let e = TaskDef::from_file("/nonexistent/task.toml").unwrap_err();
    assert!(matches!(e, TaskError::Io { .. }), "{e}");
}
