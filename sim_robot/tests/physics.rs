//! Contact, alignment and grasping: what makes the human steps real.

mod common;

use common::*;
use hitl_core::se3::{pose_from_xyz_rpy, Pose};
use sim_robot::world::penetration_depth;
use sim_robot::Simulator;

/// Deepest penetration between two objects' colliders now, m.
fn penetration(s: &Simulator, a: usize, b: usize) -> f64 {
    let w = s.world();
    let cs = &w.physics().colliders;
    let mut deepest: f64 = 0.0;
    for &ca in &w.objects()[a].colliders {
        for &cb in &w.objects()[b].colliders {
            let (x, y) = (&cs[ca], &cs[cb]);
            let d = penetration_depth(x.position(), x.shape(), y.position(), y.shape());
            deepest = deepest.max(f64::from(d));
        }
    }
    deepest
}

fn square_with_nut_at(x: f64, y: f64, z: f64, yaw: f64) -> (Simulator, usize, usize) {
    let mut s = sim("square", 3);
    let nut = s.world().object_index("square_nut").unwrap();
    let peg = s.world().object_index("square_peg").unwrap();
    s.world_mut()
        .set_object_pose(nut, &pose_from_xyz_rpy([x, y, z], [0.0, 0.0, yaw]));
    (s, nut, peg)
}

const PEG: [f64; 2] = [0.23, 0.10];
const PEG_TOP_Z: f64 = 0.95;

#[test]
fn a_nut_dropped_aligned_over_the_peg_slides_down_and_succeeds() {
    let (mut s, nut, peg) =
        square_with_nut_at(PEG[0] + 0.003, PEG[1] - 0.002, PEG_TOP_Z + 0.03, 0.05);
    assert!(!s.task_status().unwrap().report.success);
    let mut max_pen: f64 = 0.0;
    for _ in 0..40 {
        s.step();
        max_pen = max_pen.max(penetration(&s, nut, peg));
    }
    let p = s.world().object_pose(nut);
    assert!(
        p.translation.z < 0.82 + 0.02,
        "nut at z {}",
        p.translation.z
    );
    assert!(max_pen < 0.002, "nut and peg overlapped by {max_pen} m");
    let st = s.task_status().unwrap();
    assert!(st.report.success, "{st:?}");
    assert_eq!(st.holding(), vec!["Attached(square_nut, square_peg)"]);
    // And it rests there.
    let v = s.world().object_linvel(nut).norm();
    assert!(v < 0.01, "still moving at {v} m/s");
}

#[test]
fn a_nut_dropped_misaligned_over_the_peg_does_not_pass_through() {
    // The hole 12 mm off the peg axis: a wall lands on the peg top. The nut is not balanced
    // there (its handle pulls its centre of mass off the peg), so it then tips off beside the
    // peg; what must never happen is that it gets around the peg.
    for (dx, dy) in [(0.0, 0.012), (0.012, 0.0), (-0.011, -0.008)] {
        let (mut s, nut, peg) = square_with_nut_at(PEG[0] + dx, PEG[1] + dy, PEG_TOP_Z + 0.03, 0.0);
        let mut max_pen: f64 = 0.0;
        let mut landed_on_top = false;
        for _ in 0..60 {
            s.step();
            max_pen = max_pen.max(penetration(&s, nut, peg));
            let p = s.world().object_pose(nut).translation;
            if std::env::var("SIM_TRACE").is_ok() {
                eprintln!(
                    "{dx} {dy}: {:.4} {:.4} {:.4}",
                    p.x - PEG[0],
                    p.y - PEG[1],
                    p.z
                );
            }
            let touching_peg = s
                .world()
                .touching_pairs()
                .contains(&("square_nut".to_string(), "square_peg".to_string()));
            landed_on_top |= touching_peg && p.z > PEG_TOP_Z - 0.005;
            let around_peg = (p.x - PEG[0]).abs() < 0.007 && (p.y - PEG[1]).abs() < 0.007;
            assert!(
                !(around_peg && p.z < PEG_TOP_Z - 0.015),
                "offset ({dx}, {dy}): the nut went down the peg to z {}",
                p.z
            );
        }
        assert!(max_pen < 0.002, "offset ({dx}, {dy}): overlap {max_pen} m");
        // It came down on the peg's top face.
        assert!(
            landed_on_top,
            "offset ({dx}, {dy}): never bore on the peg top"
        );
        assert!(
            !s.task_status().unwrap().report.success,
            "offset ({dx}, {dy})"
        );
    }
}

/// The arm holding the nut by its handle, the hole above the peg offset by (dx, dy).
fn held_nut_over_peg(dx: f64, dy: f64) -> (Simulator, usize) {
    let mut s = sim("square", 3);
    let nut = s.world().object_index("square_nut").unwrap();
    // The nut turned by π, so that its handle (0.0327 … 0.079 m along its +x) points at the
    // robot; grip the handle near its end (7 cm from the hole centre) with the fingers closing
    // across it. Nearer the hole, the wrist (5 cm in radius about the flange axis) would meet
    // the peg top before the nut reached the table.
    let hole = [PEG[0] + dx, PEG[1] + dy, PEG_TOP_Z + 0.02];
    let tcp = top_down([hole[0] - 0.07, hole[1], hole[2]], 0.0);
    let q = ik(&s, &tcp);
    s.world_mut().teleport_robot(&q, 0.01);
    s.world_mut().set_object_pose(
        nut,
        &pose_from_xyz_rpy(hole, [0.0, 0.0, std::f64::consts::PI]),
    );
    s.command_gripper(&[1.0]).unwrap();
    s.world_mut().force_grasp(nut);
    use_osc(&mut s);
    (s, nut)
}

#[test]
fn a_held_nut_only_goes_down_the_peg_when_aligned() {
    // Misaligned by 1.2 cm: the arm stops with the nut on the peg top.
    let (mut s, nut) = held_nut_over_peg(0.012, 0.0);
    for _ in 0..40 {
        stream_twist(&mut s, [0.0, 0.0, -0.05, 0.0, 0.0, 0.0], 1);
        if std::env::var("SIM_TRACE").is_ok() {
            let p = s.world().object_pose(nut);
            eprintln!(
                "held nut z {:.4} tcp z {:.4} held {:?}",
                p.translation.z,
                s.world().tcp_pose().translation.z,
                s.world().held().map(|g| g.object)
            );
        }
    }
    let z = s.world().object_pose(nut).translation.z;
    assert!(
        z > PEG_TOP_Z + 0.0089,
        "the misaligned nut went down to z {z}"
    );
    assert!(s.world().held().is_some());
    // Aligned within the clearance: it goes down to the table, and once released it is on.
    let (mut s, nut) = held_nut_over_peg(0.003, -0.002);
    for _ in 0..90 {
        let t = s.time_s();
        s.command_twist(&[0.0, 0.0, -0.05, 0.0, 0.0, 0.0], t)
            .unwrap();
        let r = s.step();
        if std::env::var("SIM_TRACE").is_ok() {
            eprintln!(
                "aligned: z {:.4} blocked {:?}",
                s.world().object_pose(nut).translation.z,
                r.arm_blocked_by
            );
        }
    }
    let z = s.world().object_pose(nut).translation.z;
    assert!(z < 0.82 + 0.015, "the aligned nut stopped at z {z}");
    s.command_gripper(&[-1.0]).unwrap();
    stream_twist(&mut s, [0.0, 0.0, 0.05, 0.0, 0.0, 0.0], 20);
    assert!(s.world().held().is_none());
    let st = s.task_status().unwrap();
    assert!(st.report.success, "{st:?}");
}

#[test]
fn a_grasped_cube_lifts_with_the_hand_and_falls_when_released() {
    let mut s = sim("stack_three", 5);
    let a = s.world().object_index("cube_a").unwrap();
    let p = s.world().object_pose(a);
    let yaw = p.rotation.euler_angles().2;
    let c = p.translation.vector;
    // Above the cube, open; then down to grasp height with the joint controller.
    let above = ik(&s, &top_down([c.x, c.y, c.z + 0.1], yaw));
    move_joints(&mut s, &above, 200);
    let at = ik(&s, &top_down([c.x, c.y, c.z], yaw));
    move_joints(&mut s, &at, 200);
    assert!(s.world().held().is_none(), "open fingers do not grasp");
    s.command_gripper(&[1.0]).unwrap();
    run(&mut s, 10);
    let g = s.world().held().expect("the closed fingers grasp the cube");
    assert_eq!(g.object, a);
    // 2 cm half-size: the fingers stop at the cube's faces (within the tolerances).
    assert!(
        (g.finger_m - 0.02).abs() < 0.0025,
        "finger at {}",
        g.finger_m
    );
    assert!(s
        .task_status()
        .unwrap()
        .report
        .goals
        .iter()
        .all(|g| !g.holds));
    // Lift 10 cm.
    use_osc(&mut s);
    let z0 = s.world().object_pose(a).translation.z;
    let tcp0 = s.world().tcp_pose().translation.z;
    stream_twist(&mut s, [0.0, 0.0, 0.1, 0.0, 0.0, 0.0], 20);
    let z1 = s.world().object_pose(a).translation.z;
    let tcp1 = s.world().tcp_pose().translation.z;
    assert!(z1 - z0 > 0.08, "cube lifted by {}", z1 - z0);
    assert!(
        ((z1 - z0) - (tcp1 - tcp0)).abs() < 1e-4,
        "the cube moves with the hand"
    );
    // Release: it falls back to the table and rests.
    s.command_gripper(&[-1.0]).unwrap();
    stream_twist(&mut s, [0.0; 6], 1);
    run(&mut s, 30);
    assert!(s.world().held().is_none());
    let z2 = s.world().object_pose(a).translation.z;
    assert!((z2 - 0.82).abs() < 0.003, "cube at z {z2} after the fall");
    assert!(s.world().object_linvel(a).norm() < 0.01);
}

#[test]
fn one_finger_or_the_outside_of_a_finger_does_not_grasp() {
    let mut s = sim("stack_three", 5);
    let a = s.world().object_index("cube_a").unwrap();
    let p = s.world().object_pose(a);
    let yaw = p.rotation.euler_angles().2;
    let c = p.translation.vector;
    // The hand 3.5 cm to the side along its closing axis: only the left finger's outside
    // face can touch the cube.
    let y_hand = nalgebra::Vector3::new(-yaw.sin(), yaw.cos(), 0.0);
    let off = c - y_hand * 0.035;
    let above = ik(&s, &top_down([off.x, off.y, c.z + 0.1], yaw));
    move_joints(&mut s, &above, 200);
    let at = ik(&s, &top_down([off.x, off.y, c.z], yaw));
    move_joints(&mut s, &at, 200);
    s.command_gripper(&[1.0]).unwrap();
    run(&mut s, 10);
    assert!(s.world().held().is_none());
}

#[test]
fn stacking_success_is_detected_for_a_scripted_success_state() {
    let mut s = sim("stack_three", 2);
    let a = s.world().object_index("cube_a").unwrap();
    let b = s.world().object_index("cube_b").unwrap();
    let c = s.world().object_index("cube_c").unwrap();
    let pb = s.world().object_pose(b).translation.vector;
    // B half 0.025 on the table at 0.825; A (half 0.02) on B at 0.87; C on A at 0.91.
    s.world_mut()
        .set_object_pose(a, &Pose::translation(pb.x, pb.y, 0.8 + 0.05 + 0.02));
    s.world_mut()
        .set_object_pose(c, &Pose::translation(pb.x, pb.y, 0.8 + 0.05 + 0.04 + 0.02));
    run(&mut s, 10);
    let st = s.task_status().unwrap();
    assert!(st.report.success, "{st:?}");
    // Take C away: the second literal fails, the first still holds.
    s.world_mut()
        .set_object_pose(c, &Pose::translation(pb.x + 0.2, pb.y, 0.82));
    run(&mut s, 2);
    let st = s.task_status().unwrap();
    assert!(!st.report.success);
    // The first goal (A on B) still holds, the second (C on A) does not.
    let first = s.task().goals[0].literal.clone();
    assert_eq!(st.holding(), vec![first.as_str()]);
}

#[test]
fn the_hand_stops_on_the_table_instead_of_passing_through() {
    let mut s = sim("stack_three", 5);
    // Somewhere free of cubes (they are within 0.1 + 0.025 of the centre).
    let q = ik(&s, &top_down([0.05, 0.2, 0.9], 0.0));
    move_joints(&mut s, &q, 200);
    use_osc(&mut s);
    stream_twist(&mut s, [0.0, 0.0, -0.1, 0.0, 0.0, 0.0], 30);
    // Fingertips 0.009 below the TCP: the TCP stops about that far above the table top.
    let z = s.world().tcp_pose().translation.z;
    assert!(z > 0.8 + 0.006 && z < 0.8 + 0.012, "TCP at {z}");
}

/// Tool Hang: the arm holding the upright frame by its grip (top down, across the arm) with
/// the rod's tip 2 cm over the stand's column, off its axis by (`dx`, `dy`) and tilted by
/// `tilt_rad` about the world x axis.
fn held_frame_over_column(dx: f64, dy: f64, tilt_rad: f64) -> (Simulator, usize, usize) {
    let mut s = sim("tool_hang", 0);
    let frame = s.world().object_index("frame").unwrap();
    let stand = s.world().object_index("stand").unwrap();
    let axis = s.world().object_pose(stand) * nalgebra::Point3::new(0.0, 0.045, 0.17);
    let tilt = nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Vector3::x_axis(), tilt_rad);
    // The frame's arm along world −x (towards the robot), the tip 0.17625 below the corner.
    let rot = tilt
        * nalgebra::UnitQuaternion::from_axis_angle(
            &nalgebra::Vector3::z_axis(),
            std::f64::consts::PI,
        );
    let tip = nalgebra::Vector3::new(axis.x + dx, axis.y + dy, axis.z + 0.02);
    let corner = tip + rot * nalgebra::Vector3::new(0.0, 0.0, 0.17625);
    let pose = Pose::from_parts(nalgebra::Translation3::from(corner), rot);
    let grip = pose * nalgebra::Point3::new(0.0375, 0.0, 0.0);
    let tcp = top_down([grip.x, grip.y, grip.z], std::f64::consts::FRAC_PI_2);
    let q = ik(&s, &tcp);
    s.world_mut().teleport_robot(&q, 0.0127);
    s.world_mut().set_object_pose(frame, &pose);
    s.command_gripper(&[1.0]).unwrap();
    s.world_mut().force_grasp(frame);
    use_osc(&mut s);
    (s, frame, stand)
}

/// Regression (Tool Hang, the frame's rod on the column's rim, 3 mm off): parry's box–box
/// contact reported no contact for the tilted rod's tip sunk into the top of the column's
/// wall (its lowest corner in the bore), so the arm's contact check let it sink 3 mm in, and
/// the depth then seen blocked every motion of the arm, the lift off the rim included. The
/// rod must stop on the rim within the contact tolerance, and a lift must then be made.
#[test]
fn a_held_frame_on_the_column_rim_stops_there_and_lifts_off() {
    for (dx, dy, tilt) in [
        (-0.002, 0.0045, 0.03),
        (0.0, 0.005, -0.05),
        (0.0045, -0.004, 0.04),
    ] {
        let (mut s, frame, stand) = held_frame_over_column(dx, dy, tilt);
        let tip = |s: &Simulator| {
            (s.world().object_pose(frame) * nalgebra::Point3::new(0.0, 0.0, -0.17625)).z
        };
        let mut deepest: f64 = 0.0;
        for _ in 0..40 {
            stream_twist(&mut s, [0.0, 0.0, -0.05, 0.0, 0.0, 0.0], 1);
            deepest = deepest.max(penetration(&s, frame, stand));
        }
        let resting = tip(&s);
        assert!(
            resting > 0.97 - 0.003,
            "({dx}, {dy}, {tilt}): the rod went into the column, tip at z {resting}"
        );
        assert!(
            deepest < 0.0011,
            "({dx}, {dy}, {tilt}): the rod sank {deepest} m into the stand"
        );
        assert!(s.world().held().is_some());
        stream_twist(&mut s, [0.0, 0.0, 0.05, 0.0, 0.0, 0.0], 10);
        let lifted = tip(&s) - resting;
        assert!(
            lifted > 0.01,
            "({dx}, {dy}, {tilt}): the lift off the rim was blocked ({lifted} m)"
        );
    }
}
