//! Task files: every shipped file loads; sampling is deterministic, inside the regions (the
//! mirrored ones included) and free of overlaps between objects; scenes populate a collision
//! world the robot starts free in; Broad variants keep their base task's objects and goals;
//! bad files are rejected with the file and the offending field named.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use hitl_core::collision::{Body, CollisionWorld};
use hitl_core::geometry::Shape;
use hitl_core::panda::{self, Panda};
use hitl_core::se3::{pose_from_xyz_rpy, Pose};
use hitl_core::task::{self, ObjectDef, ObjectRole, TaskDef, TaskError, BUILTIN_TASK_FILES, TABLE};
use nalgebra::{Point3, UnitQuaternion, Vector3};

fn tasks_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tasks")
}

fn all_tasks() -> Vec<TaskDef> {
    BUILTIN_TASK_FILES
        .iter()
        .map(|(file, _)| {
            TaskDef::from_file(tasks_dir().join(file)).unwrap_or_else(|e| panic!("{e}"))
        })
        .collect()
}

/// The tasks issue 3 asks for, by file name.
const EXPECTED: [&str; 9] = [
    "coffee",
    "coffee_broad",
    "square",
    "square_broad",
    "stack_three",
    "three_piece_assembly",
    "three_piece_assembly_broad",
    "tool_hang",
    "tool_hang_broad",
];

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
    let expected: Vec<String> = EXPECTED.iter().map(|n| format!("{n}.toml")).collect();
    assert_eq!(on_disk, expected);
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
fn attach_actions_are_the_goal_literals() {
    let pairs =
        |n: &str| -> Vec<(String, String)> { task::builtin(n).unwrap().unwrap().attachments() };
    let p = |a: &str, b: &str| (a.to_string(), b.to_string());
    assert_eq!(
        pairs("stack_three"),
        [p("cube_a", "cube_b"), p("cube_c", "cube_a")]
    );
    for n in ["square", "square_broad"] {
        assert_eq!(pairs(n), [p("square_nut", "square_peg")]);
    }
    for n in ["coffee", "coffee_broad"] {
        assert_eq!(pairs(n), [p("coffee_pod", "coffee_machine")]);
    }
    for n in ["three_piece_assembly", "three_piece_assembly_broad"] {
        assert_eq!(pairs(n), [p("piece_1", "base"), p("piece_2", "piece_1")]);
    }
    for n in ["tool_hang", "tool_hang_broad"] {
        assert_eq!(pairs(n), [p("frame", "stand"), p("tool", "frame")]);
    }
    let tool_hang = task::builtin("tool_hang").unwrap().unwrap();
    assert_eq!(tool_hang.horizon_steps, Some(1000));
}

#[test]
fn broad_variants_keep_the_objects_and_goals_of_their_task() {
    // One file per task duplicates the geometry; this keeps the copies identical.
    for (base, broad) in [
        ("square", "square_broad"),
        ("coffee", "coffee_broad"),
        ("three_piece_assembly", "three_piece_assembly_broad"),
        ("tool_hang", "tool_hang_broad"),
    ] {
        let a = task::builtin(base).unwrap().unwrap();
        let b = task::builtin(broad).unwrap().unwrap();
        assert_eq!(a.goals, b.goals, "{broad}: goals");
        assert_eq!(a.table, b.table);
        assert_eq!(a.table_top_z_m, b.table_top_z_m);
        assert_eq!(a.robot_base, b.robot_base);
        for ob in &b.objects {
            let oa = a
                .object(&ob.name)
                .unwrap_or_else(|| panic!("{broad}: {} not in {base}", ob.name));
            let strip = |o: &ObjectDef| ObjectDef {
                pose: None,
                initial: None,
                ..o.clone()
            };
            assert_eq!(strip(oa), strip(ob), "{broad}: {} differs", ob.name);
            // Broad regions are at least as wide as the base task's (a fixed pose: width 0).
            let rb = ob
                .initial
                .unwrap_or_else(|| panic!("{broad}: {} is not sampled", ob.name));
            let span = |r: [f64; 2]| r[1] - r[0];
            let (sx, sy, syaw) = oa.initial.map_or((0.0, 0.0, 0.0), |r| {
                (span(r.x_m), span(r.y_m), span(r.yaw_rad))
            });
            assert!(
                span(rb.x_m) >= sx && span(rb.y_m) >= sy,
                "{broad}: {} region",
                ob.name
            );
            assert!(span(rb.yaw_rad) >= syaw, "{broad}: {} yaw", ob.name);
            assert!(
                span(rb.x_m) + span(rb.y_m) + span(rb.yaw_rad) > sx + sy + syaw,
                "{broad}: {} does not spread wider",
                ob.name
            );
        }
    }
}

#[test]
fn sampling_is_deterministic_per_seed() {
    for t in all_tasks() {
        assert_eq!(
            t.sample_initial(3).unwrap(),
            t.sample_initial(3).unwrap(),
            "{}",
            t.name
        );
        assert_ne!(
            t.sample_initial_state(3).unwrap(),
            t.sample_initial_state(4).unwrap(),
            "{}",
            t.name
        );
        assert_eq!(
            t.sample_initial_poses(11).unwrap(),
            t.sample_initial_state(11).unwrap().poses
        );
        // A fresh parse of the same text gives the same samples (no hidden state).
        let again = task::builtin(&t.name).unwrap().unwrap();
        assert_eq!(
            again.sample_initial(27).unwrap(),
            t.sample_initial(27).unwrap()
        );
    }
}

/// The angle `yaw` such that `rotation = Rz(yaw) · base`, checked to be a pure z rotation.
fn yaw_of(rotation: &UnitQuaternion<f64>, base: &UnitQuaternion<f64>) -> f64 {
    let rz = rotation * base.inverse();
    let (axis, angle) = rz
        .axis_angle()
        .map_or((Vector3::z_axis(), 0.0), |(a, ang)| (a, ang));
    if angle.abs() > 1e-9 {
        assert!(
            axis.z.abs() > 1.0 - 1e-9,
            "not a rotation about z: {axis:?}"
        );
    }
    angle * axis.z.signum()
}

fn angle_in(yaw: f64, range: [f64; 2]) -> bool {
    // Compare on the circle: some yaw + 2πk lies in the range.
    let tau = std::f64::consts::TAU;
    (-2..=2).any(|k| {
        let y = yaw + tau * f64::from(k);
        y >= range[0] - 1e-9 && y <= range[1] + 1e-9
    })
}

#[test]
fn sampled_states_lie_in_their_regions() {
    for t in all_tasks() {
        let mut mirrored = 0;
        let n = 300;
        for seed in 0..n {
            let s = t.sample_initial(seed).unwrap();
            mirrored += usize::from(s.mirrored);
            let poses = &s.state.poses;
            assert_eq!(
                poses.len(),
                t.objects.len() + 1,
                "every object and the table"
            );
            assert_eq!(poses[TABLE], t.table_pose());
            assert_eq!(s.state.joints, t.initial_joint_positions());
            assert!(s.state.grasped.is_empty() && s.state.contacts.is_empty());
            for o in &t.objects {
                let p = poses[&o.name];
                match t.region(o, s.mirrored) {
                    Some(r) => {
                        let v = p.translation.vector;
                        let ctx = format!("{} {} seed {seed}", t.name, o.name);
                        assert!(v.x >= r.x_m[0] && v.x <= r.x_m[1], "{ctx}: x {}", v.x);
                        assert!(v.y >= r.y_m[0] && v.y <= r.y_m[1], "{ctx}: y {}", v.y);
                        assert_eq!(v.z, r.z_m, "{ctx}");
                        let yaw = yaw_of(&p.rotation, &r.base_rotation());
                        assert!(
                            angle_in(yaw, r.yaw_rad),
                            "{ctx}: yaw {yaw} not in {:?}",
                            r.yaw_rad
                        );
                    }
                    None => assert_eq!(p, o.pose.unwrap().pose()),
                }
            }
        }
        match &t.mirror_y {
            None => assert_eq!(mirrored, 0, "{}", t.name),
            Some(m) => {
                // 300 fair draws: within ±4.5 σ of half.
                let expect = m.probability * n as f64;
                let sigma = (n as f64 * m.probability * (1.0 - m.probability)).sqrt();
                assert!(
                    (mirrored as f64 - expect).abs() < 4.5 * sigma,
                    "{}: {mirrored}/{n} mirrored",
                    t.name
                );
            }
        }
    }
}

#[test]
fn coffee_broad_mirrors_pod_and_machine_together() {
    let t = task::builtin("coffee_broad").unwrap().unwrap();
    let (mut left, mut right) = (0, 0);
    for seed in 0..200 {
        let s = t.sample_initial(seed).unwrap();
        let pod = s.state.poses["coffee_pod"].translation.vector;
        let machine = s.state.poses["coffee_machine"].translation.vector;
        // Unmirrored: pod on the left (+y), machine on the right; mirrored: the reverse.
        if s.mirrored {
            assert!(pod.y < 0.0 && machine.y > 0.0, "seed {seed}");
            right += 1;
        } else {
            assert!(pod.y > 0.0 && machine.y < 0.0, "seed {seed}");
            left += 1;
        }
    }
    assert!(left > 60 && right > 60, "{left} / {right}");
}

/// Points inside a shape (local frame): a grid over its bounding box, kept where inside.
fn inner_points(s: &Shape) -> Vec<Point3<f64>> {
    let bb = s.local_aabb();
    let n = 6;
    let mut out = vec![Point3::origin()];
    for i in 0..=n {
        for j in 0..=n {
            for k in 0..=n {
                let f = |a: f64, b: f64, t: usize| a + (b - a) * (t as f64 / n as f64);
                let p = Point3::new(
                    f(bb.min.x, bb.max.x, i),
                    f(bb.min.y, bb.max.y, j),
                    f(bb.min.z, bb.max.z, k),
                );
                // Strictly inside (surface points of touching parts would count as overlap).
                if s.signed_distance(&p) < -1e-6 {
                    out.push(p);
                }
            }
        }
    }
    out
}

/// Whether any sampled inner point of `a` lies inside `b` (both world-placed shape lists).
fn interpenetrate(a: &[(Pose, Shape)], b: &[(Pose, Shape)]) -> bool {
    a.iter().any(|(pa, sa)| {
        inner_points(sa).iter().any(|p| {
            let w = pa * p;
            b.iter()
                .any(|(pb, sb)| sb.signed_distance(&(pb.inverse() * w)) < 0.0)
        })
    })
}

#[test]
fn sampled_objects_are_collision_free_and_rest_on_the_table() {
    for t in all_tasks() {
        for seed in 0..60 {
            let s = t.sample_initial_state(seed).unwrap();
            let placed: Vec<(&ObjectDef, Vec<(Pose, Shape)>)> = t
                .objects
                .iter()
                .map(|o| {
                    let pose = s.poses[&o.name];
                    let shapes = o
                        .shapes_at(&s.joints)
                        .into_iter()
                        .map(|(lp, sh)| (pose * lp, sh))
                        .collect();
                    (o, shapes)
                })
                .collect();
            for (i, (oa, pa)) in placed.iter().enumerate() {
                for (ob, pb) in &placed[i + 1..] {
                    assert!(
                        !interpenetrate(pa, pb) && !interpenetrate(pb, pa),
                        "{}: {} and {} overlap (seed {seed})",
                        t.name,
                        oa.name,
                        ob.name
                    );
                }
                if oa.role == ObjectRole::Movable {
                    // Exact lowest point: on the table, at most 2 mm above it (a drop).
                    let low = oa.lowest_z_m(&s.poses[&oa.name], &s.joints);
                    let gap = low - t.table_top_z_m;
                    assert!(
                        (-1e-9..=0.002).contains(&gap),
                        "{} {}: lowest point {gap} m from the table (seed {seed})",
                        t.name,
                        oa.name
                    );
                }
            }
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
    for t in all_tasks() {
        for seed in 0..20 {
            let mut world = CollisionWorld::new(Arc::new(p.collision.clone()));
            let state = t.sample_initial_state(seed).unwrap();
            let ids = t.add_state_to_world(&mut world, &state).unwrap();
            assert_eq!(ids.len(), t.objects.len() + 1);
            world
                .set_allowed_contact(ids[TABLE], panda::BASE_LINK, true)
                .unwrap();
            let mut s = world.scratch();
            let hit = world.first_collision(&ready, 0.0, &mut s).unwrap();
            assert_eq!(hit, None, "{} seed {seed}", t.name);
            // Reaching 3 cm into the table top (TCP pointing down, base frame) hits the table
            // (objects that happen to stand there are exempted so that the table is found).
            for (name, id) in &ids {
                if name != TABLE {
                    for l in p.model.links() {
                        world.set_allowed_contact(*id, &l.name, true).unwrap();
                    }
                }
            }
            let hit_q = p.configuration(&into_table, 0.04).unwrap();
            let hit = world.first_collision(&hit_q, 0.0, &mut s).unwrap();
            assert_eq!(
                hit.map(|(_, b)| b),
                Some(Body::Object(ids[TABLE])),
                "{}",
                t.name
            );
            // add_to_world (poses only) puts joints at their initial positions: the same world.
            let mut w2 = CollisionWorld::new(Arc::new(p.collision.clone()));
            t.add_to_world(&mut w2, &state.poses).unwrap();
            for (name, id) in &ids {
                assert_eq!(
                    w2.object_pose(w2.object_id(name).unwrap()).unwrap(),
                    world.object_pose(*id).unwrap()
                );
            }
        }
    }
}

#[test]
fn the_lid_is_in_the_collision_world_at_the_state_angle() {
    // A point just above the holder is inside the closed lid and outside the open one.
    let t = task::builtin("coffee").unwrap().unwrap();
    let p = Panda::load().unwrap();
    let machine = t.object("coffee_machine").unwrap();
    let m_pose = machine.pose.unwrap().pose();
    let probe = m_pose * Point3::new(-0.045, 0.0, 0.153);
    let inside = |q: f64| {
        let mut state = t.sample_initial_state(0).unwrap();
        state.joints.insert("lid_hinge".into(), q);
        let mut world = CollisionWorld::new(Arc::new(p.collision.clone()));
        t.add_state_to_world(&mut world, &state).unwrap();
        let shapes = machine.shapes_at(&state.joints);
        shapes
            .iter()
            .any(|(lp, s)| s.signed_distance(&((m_pose * lp).inverse() * probe)) < 0.0)
    };
    assert!(inside(0.0));
    assert!(!inside(2.0943951023931953));
    let mut state = t.sample_initial_state(0).unwrap();
    state.joints.clear();
    let mut world = CollisionWorld::new(Arc::new(p.collision.clone()));
    let e = t.add_state_to_world(&mut world, &state).unwrap_err();
    assert!(
        matches!(&e, TaskError::MissingState { what, .. } if what.contains("lid_hinge")),
        "{e}"
    );
}

fn broken_in(file: &str, edit: impl Fn(&str) -> String) -> TaskError {
    let text = BUILTIN_TASK_FILES
        .iter()
        .find(|(f, _)| *f == file)
        .unwrap()
        .1;
    let edited = edit(text);
    assert_ne!(edited, text, "the edit must change {file}");
    TaskDef::from_toml_str(&edited, "edited.toml").expect_err("the edited file must be rejected")
}

fn broken(edit: impl Fn(&str) -> String) -> TaskError {
    broken_in("square.toml", edit)
}

#[test]
fn bad_task_files_name_the_file_and_the_problem() {
    let cases: Vec<(&str, TaskError, &str)> = vec![
        (
            "unknown key",
            broken(|s| s.replace("role = \"fixture\"", "role = \"fixture\"\nweight = 1.0")),
            "weight",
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
            "\"square_peg\".name: duplicate",
        ),
        (
            "reserved name",
            broken(|s| s.replace("name = \"round_peg\"", "name = \"table\"")),
            "reserved",
        ),
        (
            "reserved gripper",
            broken(|s| s.replace("name = \"round_peg\"", "name = \"gripper\"")),
            "\"gripper\".name",
        ),
        (
            "dotted name",
            broken(|s| s.replace("name = \"round_peg\"", "name = \"round.peg\"")),
            "\"round.peg\".name",
        ),
        (
            "inverted region",
            broken(|s| s.replace("x_m = [-0.115, -0.11]", "x_m = [-0.11, -0.115]")),
            "\"square_nut\".initial.x_m",
        ),
        (
            "below the table",
            broken(|s| s.replace("z_m = 0.83,", "z_m = 0.825,")),
            "\"square_nut\".initial.z_m",
        ),
        (
            "unknown object",
            broken(|s| s.replace("target = \"square_peg\"", "target = \"peg\"")),
            "conditions[0]: unknown object \"peg\"",
        ),
        (
            "fixture without pose",
            broken(|s| s.replace("pose = { xyz = [0.23, -0.10, 0.85] }", "")),
            "\"round_peg\".pose",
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
            "conditions[0].tolerance_m",
        ),
        (
            "bad shape",
            broken(|s| {
                s.replace(
                    "radius_m = 0.02, half_length_m = 0.1",
                    "radius_m = -0.02, half_length_m = 0.1",
                )
            }),
            "\"round_peg\".parts[0]",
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
            "\"square_peg\".rgba",
        ),
        (
            "bad mass",
            broken(|s| s.replace("mass_kg = 0.07", "mass_kg = -0.07")),
            "\"square_nut\".mass_kg",
        ),
        (
            "unknown check",
            broken(|s| s.replace("check = \"height_below_table\"", "check = \"below\"")),
            "below",
        ),
        (
            "toml syntax",
            broken(|s| s.replace("[table]", "[table")),
            "line",
        ),
        (
            "literal syntax",
            broken(|s| {
                s.replace(
                    "literal = \"Attached(square_nut, square_peg)\"",
                    "literal = \"Attached square_nut\"",
                )
            }),
            "goals[0] \"Attached square_nut\".literal",
        ),
        (
            "literal object",
            broken(|s| {
                s.replace(
                    "literal = \"Attached(square_nut, square_peg)\"",
                    "literal = \"Attached(square_nut, peg)\"",
                )
            }),
            "unknown object \"peg\"",
        ),
        (
            "attached arity",
            broken(|s| {
                s.replace(
                    "literal = \"Attached(square_nut, square_peg)\"",
                    "literal = \"Attached(square_nut)\"",
                )
            }),
            "Attached takes two",
        ),
        (
            "unknown site",
            broken_in("coffee.toml", |s| {
                s.replace(
                    "b = \"coffee_machine.holder_axis\"",
                    "b = \"coffee_machine.axis\"",
                )
            }),
            "conditions[1]: \"coffee_machine.axis\": \"coffee_machine\" has no site \"axis\"",
        ),
        (
            "bad point",
            broken_in("coffee.toml", |s| {
                s.replace(
                    "b = \"coffee_machine.holder_axis\"",
                    "b = \"coffee_machine.holder.axis\"",
                )
            }),
            "conditions[1]",
        ),
        (
            "unknown joint",
            broken_in("coffee.toml", |s| {
                s.replace("joint = \"lid_hinge\"", "joint = \"hinge\"")
            }),
            "conditions[0].joint: \"coffee_machine\" has no joint \"hinge\"",
        ),
        (
            "joint start outside its range",
            broken_in("coffee.toml", |s| {
                s.replace("initial_rad = 2.0943951023931953", "initial_rad = 2.5")
            }),
            "joints[0] \"lid_hinge\".initial_rad",
        ),
        (
            "zero joint axis",
            broken_in("coffee.toml", |s| {
                s.replace("axis = [0.0, 1.0, 0.0]", "axis = [0.0, 0.0, 0.0]")
            }),
            "joints[0] \"lid_hinge\".axis",
        ),
        (
            "duplicate site",
            broken_in("coffee.toml", |s| {
                s.replace("name = \"holder_bottom\"", "name = \"holder_axis\"")
            }),
            "duplicate site",
        ),
        (
            "tube radii",
            broken_in("coffee.toml", |s| {
                s.replace(
                    "inner_radius_m = 0.025, outer_radius_m = 0.0295",
                    "inner_radius_m = 0.03, outer_radius_m = 0.0295",
                )
            }),
            "\"coffee_machine\".tubes[0]: inner_radius_m 0.03 must be below",
        ),
        (
            "tube segments",
            broken_in("coffee.toml", |s| {
                s.replace("segments = 16", "segments = 2")
            }),
            "tubes[0]: segments 2",
        ),
        (
            "mirror probability",
            broken_in("coffee_broad.toml", |s| {
                s.replace("probability = 0.5", "probability = 1.5")
            }),
            "mirror_y.probability",
        ),
        (
            "mirror of a fixed object",
            broken_in("coffee.toml", |s| {
                s.replace("[[objects]]\nname = \"coffee_machine\"", "[mirror_y]\nprobability = 0.5\nobjects = [\"coffee_machine\"]\n\n[[objects]]\nname = \"coffee_machine\"")
            }),
            "mirror_y.objects[0]: \"coffee_machine\" has no `initial` region",
        ),
        (
            "ragged grid",
            broken_in("three_piece_assembly.toml", |s| {
                s.replacen("\"#...#\",", "\"#..#\",", 1)
            }),
            "\"base\".grids[0]: layers[0][1] \"#..#\" has 4 cells",
        ),
        (
            "grid character",
            broken_in("three_piece_assembly.toml", |s| {
                s.replacen("\"#...#\",", "\"#.x.#\",", 1)
            }),
            "neither '#' nor '.'",
        ),
        (
            "empty line pairs",
            broken_in("tool_hang.toml", |s| {
                s.replace("pairs = [[\"stand.wall_0\", \"stand.wall_2\"], [\"stand.wall_1\", \"stand.wall_3\"]]", "pairs = []")
            }),
            "conditions[2].pairs",
        ),
        (
            "segment fractions",
            broken_in("tool_hang.toml", |s| {
                s.replace(
                    "min_fraction = 0.05, max_fraction = 1.0",
                    "min_fraction = 0.5, max_fraction = 0.2",
                )
            }),
            "conditions[2].min_fraction",
        ),
    ];
    for (what, err, needle) in cases {
        let msg = err.to_string();
        assert!(
            msg.contains(needle),
            "{what}: {msg:?} should mention {needle:?}"
        );
        assert!(
            msg.contains("edited.toml"),
            "{what}: {msg:?} should name the file"
        );
        println!("{what}: {msg}");
    }
    let e = TaskDef::from_file("/nonexistent/task.toml").unwrap_err();
    assert!(matches!(e, TaskError::Io { .. }), "{e}");
    // Validating a task built in memory names the field too.
    let mut t = task::builtin("square").unwrap().unwrap();
    t.objects[0].rgba[0] = 2.0;
    let e = t.validate().unwrap_err();
    assert!(
        matches!(&e, TaskError::Invalid { field, .. } if field.contains("rgba")),
        "{e}"
    );
}

#[test]
fn missing_state_is_an_error_not_a_failure() {
    let t = task::builtin("coffee").unwrap().unwrap();
    let mut s = t.sample_initial_state(0).unwrap();
    s.joints.clear();
    let e = t.evaluate(&s).unwrap_err();
    assert!(
        matches!(&e, TaskError::MissingState { what, .. } if what.contains("lid_hinge")),
        "{e}"
    );
    let e = t.evaluate(&Default::default()).unwrap_err();
    assert!(matches!(&e, TaskError::MissingState { .. }), "{e}");
    let poses: BTreeMap<String, Pose> = BTreeMap::new();
    let p = Panda::load().unwrap();
    let mut world = CollisionWorld::new(Arc::new(p.collision.clone()));
    assert!(matches!(
        t.add_to_world(&mut world, &poses),
        Err(TaskError::MissingState { .. })
    ));
}
