//! Goal checks of every task: a success state passes, and for each success condition a
//! near-miss state fails exactly that condition (one test per condition, named for it). Each
//! test covers the task and its Broad variant, with fixtures where the sampler put them
//! (Coffee Broad on both sides of its mirror).

use std::f64::consts::PI;

use hitl_core::se3::{pose_from_xyz_rpy, Pose};
use hitl_core::task::{self, TaskDef, TaskError, WorldState, GRIPPER, TABLE};
use nalgebra::{Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

fn load(name: &str) -> TaskDef {
    task::builtin(name).unwrap().unwrap()
}

/// Fixture poses to test against: the fixed ones, or where the sampler put them over a few
/// seeds (for Broad variants), with the sampled state.
fn scenes(name: &str) -> Vec<(TaskDef, WorldState)> {
    let t = load(name);
    let seeds = if name.ends_with("_broad") { 0..8 } else { 0..1 };
    seeds
        .map(|seed| (t.clone(), t.sample_initial_state(seed).unwrap()))
        .collect()
}

fn at(x: f64, y: f64, z: f64) -> Pose {
    pose_from_xyz_rpy([x, y, z], [0.0; 3])
}

fn shift(p: &Pose, d: Vector3<f64>) -> Pose {
    Pose::from_parts(Translation3::from(p.translation.vector + d), p.rotation)
}

/// Asserts the condition at `(goal, condition)` is the check the test is about.
fn is_check(t: &TaskDef, goal: usize, cond: usize, check: &str) {
    assert_eq!(
        t.goals[goal].conditions[cond].check_name(),
        check,
        "{}: goals[{goal}].conditions[{cond}]",
        t.name
    );
}

/// Asserts that exactly the listed `(goal, condition)` pairs fail.
fn fails_exactly(t: &TaskDef, s: &WorldState, expected: &[(usize, usize)], ctx: &str) {
    let r = t.evaluate(s).unwrap_or_else(|e| panic!("{ctx}: {e}"));
    let mut got = Vec::new();
    for (g, res) in r.goals.iter().enumerate() {
        assert_eq!(res.literal, t.goals[g].literal);
        assert_eq!(res.holds, res.failed_conditions.is_empty());
        got.extend(res.failed_conditions.iter().map(|c| (g, *c)));
    }
    let descr: Vec<String> = got
        .iter()
        .map(|(g, c)| t.goals[*g].conditions[*c].describe())
        .collect();
    assert_eq!(got, expected, "{} {ctx}: failed {descr:?}", t.name);
    assert_eq!(r.success, expected.is_empty(), "{} {ctx}", t.name);
}

// ---------------------------------------------------------------- Stack Three

fn stacked(t: &TaskDef) -> WorldState {
    let z0 = t.table_top_z_m;
    let mut s = WorldState::default();
    s.poses.insert(TABLE.into(), t.table_pose());
    s.poses.insert("cube_b".into(), at(0.01, -0.02, z0 + 0.025));
    s.poses
        .insert("cube_a".into(), at(0.012, -0.018, z0 + 0.05 + 0.02));
    s.poses
        .insert("cube_c".into(), at(0.01, -0.02, z0 + 0.09 + 0.02));
    s.add_contact("cube_b", "cube_a");
    s.add_contact("cube_c", "cube_a");
    s.add_contact("cube_b", TABLE);
    s
}

#[test]
fn stack_three_success_state_passes() {
    let t = load("stack_three");
    fails_exactly(&t, &stacked(&t), &[], "stacked");
    // Both goals are attach literals whose GoodAttach holds at the stacked poses.
    let s = stacked(&t);
    assert!(t
        .good_attach("cube_a", &s.poses["cube_a"], "cube_b", &s)
        .unwrap());
    assert!(t
        .good_attach("cube_c", &s.poses["cube_c"], "cube_a", &s)
        .unwrap());
}

#[test]
fn stack_three_fails_when_cube_a_is_grasped() {
    let t = load("stack_three");
    is_check(&t, 0, 0, "not_grasped");
    let mut s = stacked(&t);
    s.set_held(Some("cube_a"));
    fails_exactly(&t, &s, &[(0, 0)], "A held");
}

#[test]
fn stack_three_fails_when_cube_a_is_not_above_table_plus_4cm() {
    let t = load("stack_three");
    is_check(&t, 0, 1, "height_above_table");
    let mut s = stacked(&t);
    s.poses
        .insert("cube_a".into(), at(0.0, 0.0, t.table_top_z_m + 0.0399));
    fails_exactly(&t, &s, &[(0, 1)], "A low");
}

#[test]
fn stack_three_fails_when_cube_a_does_not_touch_cube_b() {
    let t = load("stack_three");
    is_check(&t, 0, 2, "touching");
    let mut s = stacked(&t);
    s.contacts
        .remove(&("cube_a".to_string(), "cube_b".to_string()));
    fails_exactly(&t, &s, &[(0, 2)], "A apart from B");
}

#[test]
fn stack_three_fails_when_cube_c_is_grasped() {
    let t = load("stack_three");
    is_check(&t, 1, 0, "not_grasped");
    let mut s = stacked(&t);
    s.set_held(Some("cube_c"));
    fails_exactly(&t, &s, &[(1, 0)], "C held");
}

#[test]
fn stack_three_fails_when_cube_c_is_not_above_table_plus_8cm() {
    let t = load("stack_three");
    is_check(&t, 1, 1, "height_above_table");
    let mut s = stacked(&t);
    s.poses
        .insert("cube_c".into(), at(0.0, 0.0, t.table_top_z_m + 0.0799));
    fails_exactly(&t, &s, &[(1, 1)], "C low");
}

#[test]
fn stack_three_fails_when_cube_c_does_not_touch_cube_a() {
    let t = load("stack_three");
    is_check(&t, 1, 2, "touching");
    let mut s = stacked(&t);
    s.contacts
        .remove(&("cube_a".to_string(), "cube_c".to_string()));
    fails_exactly(&t, &s, &[(1, 2)], "C apart from A");
}

// ---------------------------------------------------------------- Square (+ Broad)

const SQUARE: [&str; 2] = ["square", "square_broad"];

/// The nut around the peg, resting on the table (offset within the 6.75 mm clearance).
fn nut_on_peg(t: &TaskDef, s: &WorldState, dx: f64, dy: f64, height: f64) -> WorldState {
    let peg = s.poses["square_peg"];
    let mut out = s.clone();
    let p = peg.translation.vector;
    out.poses.insert(
        "square_nut".into(),
        Pose::from_parts(
            Translation3::new(p.x + dx, p.y + dy, t.table_top_z_m + height),
            peg.rotation,
        ),
    );
    out
}

#[test]
fn square_success_state_passes() {
    for name in SQUARE {
        for (t, s) in scenes(name) {
            for (dx, dy) in [(0.0, 0.0), (0.005, -0.004), (0.029, 0.029), (-0.029, 0.0)] {
                let ok = nut_on_peg(&t, &s, dx, dy, 0.01);
                fails_exactly(&t, &ok, &[], "nut down the peg");
                let nut = ok.poses["square_nut"];
                assert!(t.good_attach("square_nut", &nut, "square_peg", &s).unwrap());
            }
        }
    }
}

#[test]
fn square_fails_when_the_nut_is_not_within_3cm_of_the_peg_in_x_and_y() {
    for name in SQUARE {
        for (t, s) in scenes(name) {
            is_check(&t, 0, 0, "xy_aligned");
            for (dx, dy) in [
                (0.031, 0.0),
                (-0.031, 0.0),
                (0.0, 0.031),
                (0.0, -0.031),
                (0.04, 0.04),
            ] {
                let miss = nut_on_peg(&t, &s, dx, dy, 0.01);
                fails_exactly(&t, &miss, &[(0, 0)], &format!("dx {dx} dy {dy}"));
                let nut = miss.poses["square_nut"];
                assert!(!t.good_attach("square_nut", &nut, "square_peg", &s).unwrap());
            }
        }
    }
}

#[test]
fn square_fails_when_the_nut_is_not_below_table_plus_5cm() {
    for name in SQUARE {
        for (t, s) in scenes(name) {
            is_check(&t, 0, 1, "height_below_table");
            // Resting on top of the peg's top instead of around it.
            fails_exactly(
                &t,
                &nut_on_peg(&t, &s, 0.0, 0.0, 0.051),
                &[(0, 1)],
                "nut high",
            );
            fails_exactly(
                &t,
                &nut_on_peg(&t, &s, 0.0, 0.0, 0.14),
                &[(0, 1)],
                "nut on top",
            );
        }
    }
}

// ---------------------------------------------------------------- Coffee (+ Broad)

const COFFEE: [&str; 2] = ["coffee", "coffee_broad"];
/// Machine-frame heights (see coffee.toml): holder floor top, lid bottom when closed.
const FLOOR_TOP_Z: f64 = 0.096;
const HOLDER_BOTTOM_Z: f64 = 0.092;
const LID_CLOSED_BOTTOM_Z: f64 = 0.148;
const POD_HALF_M: f64 = 0.0231;

/// The pod in the holder (its centre at `offset` from the holder axis in the machine's xy and
/// at machine-frame height `z`), the lid at `lid_rad`.
fn pod_in_holder(s: &WorldState, offset: [f64; 2], z: f64, lid_rad: f64) -> WorldState {
    let m = s.poses["coffee_machine"];
    let mut out = s.clone();
    let local = Point3::new(-0.045 + offset[0], offset[1], z);
    out.poses.insert(
        "coffee_pod".into(),
        Pose::from_parts(
            Translation3::from((m * local).coords),
            UnitQuaternion::identity(),
        ),
    );
    out.joints.insert("lid_hinge".into(), lid_rad);
    out
}

fn resting() -> f64 {
    FLOOR_TOP_Z + POD_HALF_M
}

#[test]
fn coffee_success_state_passes() {
    let mut sides = [0, 0];
    for name in COFFEE {
        let t = load(name);
        for seed in 0..8 {
            let sample = t.sample_initial(seed).unwrap();
            sides[usize::from(sample.mirrored)] += usize::from(name == "coffee_broad");
            let s = sample.state;
            for (offset, lid) in [
                ([0.0, 0.0], 0.0),
                ([0.0007, -0.0005], 0.0),
                ([0.0, 0.0], 0.25),
            ] {
                let ok = pod_in_holder(&s, offset, resting(), lid);
                fails_exactly(&t, &ok, &[], &format!("seed {seed} lid {lid}"));
                let pod = ok.poses["coffee_pod"];
                assert!(t
                    .good_attach("coffee_pod", &pod, "coffee_machine", &ok)
                    .unwrap());
                // GoodAttach includes closing the lid: with the lid still open it fails.
                let mut open = ok.clone();
                open.joints.insert("lid_hinge".into(), 2.0);
                assert!(!t
                    .good_attach("coffee_pod", &pod, "coffee_machine", &open)
                    .unwrap());
            }
        }
    }
    assert!(
        sides[0] > 0 && sides[1] > 0,
        "Coffee Broad covered both sides: {sides:?}"
    );
}

#[test]
fn coffee_fails_when_the_lid_is_not_closed_below_15_degrees() {
    for name in COFFEE {
        for (t, s) in scenes(name) {
            is_check(&t, 0, 0, "joint_below");
            for lid in [16f64.to_radians(), 1.0, 2.0943951023931953] {
                let miss = pod_in_holder(&s, [0.0, 0.0], resting(), lid);
                fails_exactly(&t, &miss, &[(0, 0)], &format!("lid {lid}"));
            }
        }
    }
}

#[test]
fn coffee_fails_when_the_pod_is_not_within_5_2mm_of_the_holder_axis() {
    for name in COFFEE {
        for (t, s) in scenes(name) {
            is_check(&t, 0, 1, "point_xy_distance_below");
            for k in 0..8 {
                let a = f64::from(k) * PI / 4.0;
                let miss = pod_in_holder(&s, [0.0053 * a.cos(), 0.0053 * a.sin()], resting(), 0.0);
                fails_exactly(&t, &miss, &[(0, 1)], &format!("offset at {a} rad"));
                let near = pod_in_holder(&s, [0.0051 * a.cos(), 0.0051 * a.sin()], resting(), 0.0);
                fails_exactly(&t, &near, &[], &format!("5.1 mm at {a} rad"));
            }
        }
    }
}

#[test]
fn coffee_fails_when_the_pod_bottom_is_not_above_the_holder_bottom() {
    for name in COFFEE {
        for (t, s) in scenes(name) {
            is_check(&t, 0, 2, "point_above");
            let z = HOLDER_BOTTOM_Z + POD_HALF_M - 0.001;
            fails_exactly(
                &t,
                &pod_in_holder(&s, [0.0, 0.0], z, 0.0),
                &[(0, 2)],
                "pod low",
            );
        }
    }
}

#[test]
fn coffee_fails_when_the_pod_top_is_not_below_the_lid() {
    for name in COFFEE {
        for (t, s) in scenes(name) {
            is_check(&t, 0, 3, "point_above");
            // Pod standing 1 mm proud of the closed lid's underside (not fully inserted).
            let z = LID_CLOSED_BOTTOM_Z - POD_HALF_M + 0.001;
            fails_exactly(
                &t,
                &pod_in_holder(&s, [0.0, 0.0], z, 0.0),
                &[(0, 3)],
                "pod high",
            );
            let z = LID_CLOSED_BOTTOM_Z - POD_HALF_M - 0.001;
            fails_exactly(
                &t,
                &pod_in_holder(&s, [0.0, 0.0], z, 0.0),
                &[],
                "pod just in",
            );
        }
    }
}

// ---------------------------------------------------------------- Three Piece (+ Broad)

const THREE_PIECE: [&str; 2] = ["three_piece_assembly", "three_piece_assembly_broad"];
/// Heights over the base frame: piece 1 standing in the hole, piece 2 on piece 1's knob.
const PIECE_1_OVER_BASE_M: f64 = 0.032;
const PIECE_2_OVER_BASE_M: f64 = 0.089;

/// Piece 1 in the base (xy offset `d1` from it), piece 2 on piece 1 (xy offset `d2` from it,
/// height `h2` over the base frame).
fn assembled(s: &WorldState, d1: [f64; 2], d2: [f64; 2], h2: f64) -> WorldState {
    let b = s.poses["base"];
    let bv = b.translation.vector;
    let mut out = s.clone();
    let p1 = Translation3::new(bv.x + d1[0], bv.y + d1[1], bv.z + PIECE_1_OVER_BASE_M);
    let p2 = Translation3::new(p1.x + d2[0], p1.y + d2[1], bv.z + h2);
    out.poses
        .insert("piece_1".into(), Pose::from_parts(p1, b.rotation));
    out.poses
        .insert("piece_2".into(), Pose::from_parts(p2, b.rotation));
    out
}

#[test]
fn three_piece_assembly_success_state_passes() {
    for name in THREE_PIECE {
        for (t, s) in scenes(name) {
            for (d1, d2) in [([0.0, 0.0], [0.0, 0.0]), ([0.005, -0.005], [-0.003, 0.002])] {
                let ok = assembled(&s, d1, d2, PIECE_2_OVER_BASE_M);
                fails_exactly(&t, &ok, &[], "assembled");
                assert!(t
                    .good_attach("piece_1", &ok.poses["piece_1"], "base", &ok)
                    .unwrap());
                assert!(t
                    .good_attach("piece_2", &ok.poses["piece_2"], "piece_1", &ok)
                    .unwrap());
            }
        }
    }
}

#[test]
fn three_piece_assembly_fails_when_piece_1_is_not_within_2cm_of_the_base() {
    for name in THREE_PIECE {
        for (t, s) in scenes(name) {
            is_check(&t, 0, 0, "xy_distance_below");
            // Piece 2 follows piece 1, so only piece 1's check fails.
            for d1 in [[0.021, 0.0], [0.0, -0.021], [0.015, 0.015]] {
                let miss = assembled(&s, d1, [0.0, 0.0], PIECE_2_OVER_BASE_M);
                fails_exactly(&t, &miss, &[(0, 0)], &format!("d1 {d1:?}"));
            }
        }
    }
}

#[test]
fn three_piece_assembly_fails_when_piece_1_is_grasped() {
    for name in THREE_PIECE {
        for (t, s) in scenes(name) {
            is_check(&t, 0, 1, "not_grasped");
            let mut miss = assembled(&s, [0.0; 2], [0.0; 2], PIECE_2_OVER_BASE_M);
            miss.set_held(Some("piece_1"));
            fails_exactly(&t, &miss, &[(0, 1)], "piece 1 held");
        }
    }
}

#[test]
fn three_piece_assembly_fails_when_piece_2_is_not_within_2cm_of_piece_1() {
    for name in THREE_PIECE {
        for (t, s) in scenes(name) {
            is_check(&t, 1, 0, "xy_distance_below");
            for d2 in [[0.021, 0.0], [-0.015, 0.015]] {
                let miss = assembled(&s, [0.0; 2], d2, PIECE_2_OVER_BASE_M);
                fails_exactly(&t, &miss, &[(1, 0)], &format!("d2 {d2:?}"));
            }
        }
    }
}

#[test]
fn three_piece_assembly_fails_when_piece_2_is_not_8cm_above_the_base() {
    for name in THREE_PIECE {
        for (t, s) in scenes(name) {
            is_check(&t, 1, 1, "relative_height_near");
            // Resting on the knob without going over it (0.123), or on the table (0.021).
            for h2 in [0.1001, 0.123, 0.0599, 0.021] {
                let miss = assembled(&s, [0.0; 2], [0.0; 2], h2);
                fails_exactly(&t, &miss, &[(1, 1)], &format!("h2 {h2}"));
            }
        }
    }
}

#[test]
fn three_piece_assembly_fails_when_piece_2_is_grasped() {
    for name in THREE_PIECE {
        for (t, s) in scenes(name) {
            is_check(&t, 1, 2, "not_grasped");
            let mut miss = assembled(&s, [0.0; 2], [0.0; 2], PIECE_2_OVER_BASE_M);
            miss.set_held(Some("piece_2"));
            fails_exactly(&t, &miss, &[(1, 2)], "piece 2 held");
        }
    }
}

// ---------------------------------------------------------------- Tool Hang (+ Broad)

const TOOL_HANG: [&str; 2] = ["tool_hang", "tool_hang_broad"];
/// Stand-frame position of the frame's corner with the rod down the column to the base.
const CORNER_IN_STAND: [f64; 3] = [0.0, 0.045, 0.01 + 0.17625];
/// Frame-frame position of the hole centre of a tool hanging on the arm: 7.65 cm out along
/// the arm (16 % in from the hook's end), 5.9 mm below the arm's axis (the ring's upper wall
/// resting on the arm, see `task_shapes.rs`).
const HOLE_IN_FRAME: [f64; 3] = [0.0765, 0.0, -0.0059];

/// The frame in the stand, turned by `yaw` about the rod, moved by `frame_offset` (stand
/// frame); the tool hanging with its hole centre at `hole` (frame frame).
fn hung(
    s: &WorldState,
    stand: Pose,
    yaw: f64,
    frame_offset: [f64; 3],
    hole: [f64; 3],
) -> WorldState {
    let mut out = s.clone();
    let c = CORNER_IN_STAND;
    let frame = stand
        * pose_from_xyz_rpy(
            [
                c[0] + frame_offset[0],
                c[1] + frame_offset[1],
                c[2] + frame_offset[2],
            ],
            [0.0, 0.0, yaw],
        );
    // Tool axes: its handle (x) points up from the origin to the hole, the hole's axis (z)
    // along the arm.
    let x = frame.rotation * Vector3::z();
    let z = frame.rotation * Vector3::x();
    let y = z.cross(&x);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        Matrix3::from_columns(&[x, y, z]),
    ));
    let hole_w = frame * Point3::from(hole);
    let origin = hole_w - rot * Vector3::new(0.094, 0.0, 0.0);
    out.poses.insert("stand".into(), stand);
    out.poses.insert("frame".into(), frame);
    out.poses.insert(
        "tool".into(),
        Pose::from_parts(Translation3::from(origin.coords), rot),
    );
    out
}

fn tool_hang_scenes() -> Vec<(TaskDef, WorldState, Pose)> {
    TOOL_HANG
        .iter()
        .flat_map(|n| scenes(n))
        .map(|(t, s)| {
            let stand = s.poses["stand"];
            (t, s, stand)
        })
        .collect()
}

#[test]
fn tool_hang_success_state_passes() {
    for (t, s, stand) in tool_hang_scenes() {
        for yaw in [0.0, 1.0, -2.5] {
            let ok = hung(&s, stand, yaw, [0.0; 3], HOLE_IN_FRAME);
            fails_exactly(&t, &ok, &[], &format!("yaw {yaw}"));
            // The site geometry behind it: the hole is 5.9 mm from the hook line, 16 % in.
            let hole = t.point("tool.hole", &ok).unwrap();
            let corner = t.point("frame.corner", &ok).unwrap();
            assert!(((hole - corner).norm() - 0.0765f64.hypot(0.0059)).abs() < 1e-9);
            assert!(t
                .good_attach("frame", &ok.poses["frame"], "stand", &ok)
                .unwrap());
            assert!(t
                .good_attach("tool", &ok.poses["tool"], "frame", &ok)
                .unwrap());
        }
        // The rod may lean within the column's 2.25 mm clearance and still count.
        let lean = hung(&s, stand, 0.3, [0.002, -0.002, 0.0], HOLE_IN_FRAME);
        fails_exactly(&t, &lean, &[], "rod off-centre in the cavity");
    }
}

#[test]
fn tool_hang_fails_when_the_stand_is_not_within_10_degrees_of_vertical() {
    for (t, s, stand) in tool_hang_scenes() {
        is_check(&t, 0, 0, "tilt_below");
        // The whole assembly tipped 11 degrees about x or y: only the stand check fails.
        for rpy in [
            [11f64.to_radians(), 0.0, 0.0],
            [0.0, -11f64.to_radians(), 0.0],
        ] {
            let tipped = stand * pose_from_xyz_rpy([0.0; 3], rpy);
            let miss = hung(&s, tipped, 0.0, [0.0; 3], HOLE_IN_FRAME);
            fails_exactly(&t, &miss, &[(0, 0)], &format!("tipped {rpy:?}"));
        }
        let slight = stand * pose_from_xyz_rpy([0.0; 3], [9f64.to_radians(), 0.0, 0.0]);
        fails_exactly(
            &t,
            &hung(&s, slight, 0.0, [0.0; 3], HOLE_IN_FRAME),
            &[],
            "9 deg",
        );
    }
}

#[test]
fn tool_hang_fails_when_the_frame_tip_is_not_within_5cm_of_the_stand_base() {
    for (t, s, stand) in tool_hang_scenes() {
        is_check(&t, 0, 1, "point_distance_below");
        // Rod only partly down the column: 3 cm up puts the tip 5.7 cm from the base centre.
        let miss = hung(&s, stand, 0.0, [0.0, 0.0, 0.03], HOLE_IN_FRAME);
        fails_exactly(&t, &miss, &[(0, 1)], "tip 3 cm up");
        let ok = hung(&s, stand, 0.0, [0.0, 0.0, 0.015], HOLE_IN_FRAME);
        fails_exactly(&t, &ok, &[], "tip 1.5 cm up");
    }
}

#[test]
fn tool_hang_fails_when_the_frame_is_not_between_the_stand_walls() {
    for (t, s, stand) in tool_hang_scenes() {
        is_check(&t, 0, 2, "line_separates");
        // Rod standing beside the column, outside its walls (tip still near the base).
        for off in [[0.011, 0.0, 0.0], [-0.011, 0.0, 0.0], [0.0, -0.011, 0.0]] {
            let miss = hung(&s, stand, 0.0, off, HOLE_IN_FRAME);
            fails_exactly(&t, &miss, &[(0, 2)], &format!("offset {off:?}"));
        }
    }
}

#[test]
fn tool_hang_fails_when_the_gripper_touches_the_tool() {
    for (t, s, stand) in tool_hang_scenes() {
        is_check(&t, 1, 0, "not_touching");
        let mut miss = hung(&s, stand, 0.0, [0.0; 3], HOLE_IN_FRAME);
        miss.add_contact(GRIPPER, "tool");
        fails_exactly(&t, &miss, &[(1, 0)], "gripper on the tool");
        // Other contacts of the gripper do not matter.
        let mut ok = hung(&s, stand, 0.0, [0.0; 3], HOLE_IN_FRAME);
        ok.add_contact(GRIPPER, "frame");
        fails_exactly(&t, &ok, &[], "gripper on the frame");
    }
}

#[test]
fn tool_hang_fails_when_the_hole_is_not_within_6_75mm_of_the_hook_line() {
    for (t, s, stand) in tool_hang_scenes() {
        is_check(&t, 1, 1, "point_near_line");
        for hole in [
            [0.0765, 0.0, -0.0068],
            [0.0765, 0.0068, 0.0],
            [0.0765, -0.005, 0.005],
        ] {
            let miss = hung(&s, stand, 0.0, [0.0; 3], hole);
            fails_exactly(&t, &miss, &[(1, 1)], &format!("hole {hole:?}"));
        }
    }
}

#[test]
fn tool_hang_fails_when_the_tool_is_not_inserted_5_to_100_percent_along_the_hook() {
    for (t, s, stand) in tool_hang_scenes() {
        is_check(&t, 1, 2, "point_along_segment");
        // 4 % in from the hook's end, and just past the corner.
        let end = 0.09125;
        for x in [end * 0.96, end * 1.2, -0.001] {
            let miss = hung(&s, stand, 0.0, [0.0; 3], [x, 0.0, -0.006]);
            fails_exactly(&t, &miss, &[(1, 2)], &format!("hole at x {x}"));
        }
        let ok = hung(&s, stand, 0.0, [0.0; 3], [end * 0.94, 0.0, -0.006]);
        fails_exactly(&t, &ok, &[], "6 % in");
    }
}

// ---------------------------------------------------------------- GoodAttach

#[test]
fn good_attach_checks_one_literal_at_a_hypothetical_pose() {
    let t = load("tool_hang");
    let s = t.sample_initial_state(5).unwrap();
    let stand = s.poses["stand"];
    let ok = hung(&s, stand, 0.0, [0.0; 3], HOLE_IN_FRAME);
    // The frame assembled is GoodAttach(frame, ·, stand) although the tool still lies on the
    // table in `s` (the other literal is not part of it).
    assert!(t
        .good_attach("frame", &ok.poses["frame"], "stand", &s)
        .unwrap());
    assert!(!t.evaluate(&s).unwrap().success);
    let lifted = shift(&ok.poses["frame"], Vector3::new(0.0, 0.0, 0.05));
    assert!(!t.good_attach("frame", &lifted, "stand", &s).unwrap());
    // Only the task's Attached literals can be asked for.
    let e = t.good_attach("stand", &stand, "frame", &s).unwrap_err();
    assert!(
        matches!(&e, TaskError::NoSuchGoal { literal, .. } if literal == "Attached(stand, frame)"),
        "{e}"
    );
    // Every condition of every task describes itself.
    for (file, _) in task::BUILTIN_TASK_FILES {
        let t = load(file.trim_end_matches(".toml"));
        for g in &t.goals {
            for c in &g.conditions {
                assert!(c.describe().len() > 8, "{}", c.check_name());
            }
        }
    }
}

// ---------------------------------------------------------------- placements

/// Every goal's `placement` (the planner's default hand-off) is consistent with the goal: each
/// attached placement, chained from the fixture (piece 2 on piece 1 in the base, the tool on
/// the frame in the stand), makes every goal hold, and the pre-attach placement is apart from
/// the attached one along the given approach.
#[test]
fn attach_placements_satisfy_their_goals() {
    for name in [
        "three_piece_assembly",
        "three_piece_assembly_broad",
        "tool_hang",
        "tool_hang_broad",
    ] {
        for (t, s) in scenes(name) {
            let pairs = t.attachments();
            let first = t.attach_placements(&pairs[0].0, &pairs[0].1).unwrap();
            let second = t.attach_placements(&pairs[1].0, &pairs[1].1).unwrap();
            assert_eq!(first.len(), 4, "{name}");
            for a in &first {
                for b in &second {
                    let mut ok = s.clone();
                    let target = s.poses[&pairs[0].1];
                    let p0 = target * a.attached;
                    ok.poses.insert(pairs[0].0.clone(), p0);
                    ok.poses.insert(pairs[1].0.clone(), p0 * b.attached);
                    let report = t.evaluate(&ok).unwrap();
                    assert!(report.success, "{name}: {report:?}");
                    for pl in [a, b] {
                        let d = pl.pre_attach.translation.vector - pl.attached.translation.vector;
                        assert!(d.norm() > 0.05, "{name}: approach {d:?}");
                        assert!(pl.pre_attach.rotation.angle_to(&pl.attached.rotation) < 1e-12);
                    }
                }
            }
        }
    }
    // Tasks without placements have none.
    let sq = load("square");
    assert!(sq.attach_placements("square_nut", "square_peg").is_none());
}

#[test]
fn a_placement_must_name_points_of_its_goals_objects() {
    let text = task::BUILTIN_TASK_FILES
        .iter()
        .find(|(f, _)| *f == "tool_hang.toml")
        .unwrap()
        .1;
    let bad = text.replace(
        "placement = { point = \"frame.tip\"",
        "placement = { point = \"tool.hole\"",
    );
    let e = TaskDef::from_toml_str(&bad, "edited.toml").unwrap_err();
    assert!(
        e.to_string().contains("placement.point") && e.to_string().contains("\"frame\""),
        "{e}"
    );
    let bad = text.replace(
        "approach_m = [0.0, 0.0, 0.21], turns = 4",
        "approach_m = [0.0, 0.0, 0.21], turns = 0",
    );
    let e = TaskDef::from_toml_str(&bad, "edited.toml").unwrap_err();
    assert!(e.to_string().contains("placement.turns"), "{e}");
}
