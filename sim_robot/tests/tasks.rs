//! Every shipped task in the simulator: it loads, settles, is not solved at the start; the
//! Coffee machine's hinged lid and its success check.

mod common;

use common::*;
use hitl_core::se3::Pose;
use hitl_core::task::{ObjectRole, BUILTIN_TASK_FILES};

#[test]
fn every_shipped_task_loads_settles_and_is_not_solved_at_the_start() {
    for (file, _) in BUILTIN_TASK_FILES {
        let name = file.trim_end_matches(".toml");
        for seed in 0..3 {
            let mut s = sim(name, seed);
            let start: Vec<Pose> = (0..s.world().objects().len())
                .map(|i| s.world().object_pose(i))
                .collect();
            assert!(
                !s.task_status().unwrap().report.success,
                "{name} seed {seed} is solved at the start"
            );
            run(&mut s, 20);
            for (i, o) in s.world().objects().iter().enumerate() {
                if o.role != ObjectRole::Movable {
                    continue;
                }
                let moved = (s.world().object_pose(i).translation.vector
                    - start[i].translation.vector)
                    .norm();
                let v = s.world().object_linvel(i).norm();
                assert!(
                    moved < 0.01 && v < 0.02,
                    "{name} seed {seed}: {} moved {moved} m, at {v} m/s after 1 s",
                    o.name
                );
            }
            // Articulated links stay where they started (the lid rests on its open stop).
            let joints = s.world().joint_positions();
            for o in s.task().objects.iter() {
                for j in &o.joints {
                    let q = joints[&j.name];
                    assert!(
                        (q - j.initial_rad).abs() < 0.02,
                        "{name}: {} at {q} rad, started at {}",
                        j.name,
                        j.initial_rad
                    );
                }
            }
        }
    }
}

#[test]
fn coffee_succeeds_with_the_pod_in_the_holder_and_the_lid_closed() {
    let mut s = sim("coffee", 1);
    let machine = s.world().object_index("coffee_machine").unwrap();
    let pod = s.world().object_index("coffee_pod").unwrap();
    // Holder axis at (-0.045, 0, 0.12) in the machine frame, floor top at z 0.096.
    let m = s.world().object_pose(machine);
    let seat = m * Pose::translation(-0.045, 0.0, 0.096 + 0.0231 + 0.0005);
    s.world_mut().set_object_pose(pod, &seat);
    run(&mut s, 10);
    let st = s.task_status().unwrap();
    assert!(!st.report.success, "the lid is still open");
    assert_eq!(st.report.goals[0].failed_conditions, vec![0], "{st:?}");
    // The pod sits in the holder (0.7 mm radial clearance): it stays on the axis.
    let p = s.world().object_pose(pod).translation.vector;
    let axis = (m * Pose::translation(-0.045, 0.0, 0.12))
        .translation
        .vector;
    assert!(
        (p - axis).xy().norm() < 0.001,
        "pod {} m off the axis",
        (p - axis).xy().norm()
    );
    // Close the lid onto it.
    assert!(s.world_mut().set_joint_position("lid_hinge", 0.05));
    run(&mut s, 10);
    let q = s.world().joint_positions()["lid_hinge"];
    assert!(q < 0.2617, "lid at {q} rad");
    let st = s.task_status().unwrap();
    assert!(st.report.success, "{st:?}");
}

#[test]
fn joint_state_reports_the_lid_hinge_after_the_robot_joints() {
    // Square has no articulated fixture: the robot's 9 joints only.
    assert!(sim("square", 0).joint_state().fixture_joints.is_empty());
    let mut s = sim("coffee", 2);
    let js = s.joint_state();
    assert_eq!(js.fixture_joints.len(), 1);
    let lid = &js.fixture_joints[0];
    assert_eq!(lid.name, "lid_hinge");
    assert_eq!(lid.position_rad, s.world().joint_positions()["lid_hinge"]);
    assert_eq!(lid.velocity_rad_per_s, 0.0);
    // Put half-closed, the lid moves in the next step (it falls or swings); its velocity is
    // the change over the period.
    assert!(s.world_mut().set_joint_position("lid_hinge", 0.6));
    let before = s.world().joint_positions()["lid_hinge"];
    s.step();
    let after = s.world().joint_positions()["lid_hinge"];
    let lid = s.joint_state().fixture_joints[0].clone();
    assert_eq!(lid.position_rad, after);
    let period_s = 1.0 / s.config().control_rate_hz;
    assert!(
        (lid.velocity_rad_per_s - (after - before) / period_s).abs() < 1e-9,
        "{lid:?}, from {before}"
    );
}
