//! The arm under its controllers: joint targets, OSC twists, stale streams, determinism.

mod common;

use common::*;
use hitl_core::panda;
use sim_robot::controllers::ARM_DOF;

#[test]
fn arm_reaches_a_joint_target_within_velocity_and_position_limits() {
    let mut s = sim("stack_three", 1);
    let limits = s.controllers().limits().clone();
    let mut target = panda::READY;
    target[0] += 0.6;
    target[3] += 0.4;
    target[6] = 10.0; // beyond the limit: clamped.
    s.command_joint_positions(&target).unwrap();
    let period = s.config().control_period_s();
    let mut reached = false;
    for _ in 0..200 {
        let before = *s.world().q_arm();
        s.step();
        let q = *s.world().q_arm();
        for i in 0..ARM_DOF {
            let v = (q[i] - before[i]).abs() / period;
            assert!(
                v <= limits.velocity_rad_per_s[i] + 1e-9,
                "joint {i} at {v} rad/s"
            );
            assert!(q[i] >= limits.lower_rad[i] && q[i] <= limits.upper_rad[i]);
        }
        if (q[0] - target[0]).abs() < 1e-12 && (q[6] - limits.upper_rad[6]).abs() < 1e-12 {
            reached = true;
            break;
        }
    }
    assert!(reached, "not reached: {:?}", s.world().q_arm());
    assert_eq!(s.world().q_arm()[3], target[3]);
    // joint_states reports it.
    let js = s.joint_state();
    assert_eq!(js.position[0], target[0]);
}

#[test]
fn osc_twist_moves_the_ee_in_the_commanded_direction() {
    for dir in [
        [1.0, 0.0, 0.0],
        [0.0, -1.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.6, 0.0, -0.8],
    ] {
        let mut s = sim("stack_three", 1);
        use_osc(&mut s);
        let start = s.ee_pose_in_base();
        let speed = 0.05;
        let twist = [
            dir[0] * speed,
            dir[1] * speed,
            dir[2] * speed,
            0.0,
            0.0,
            0.0,
        ];
        stream_twist(&mut s, twist, 20); // 1 s
        let end = s.ee_pose_in_base();
        let d = end.translation.vector - start.translation.vector;
        let want = nalgebra::Vector3::from(dir);
        let cos = d.normalize().dot(&want);
        assert!(cos > 0.999, "direction {dir:?}: moved {d:?}");
        // 1 s at 5 cm/s less the acceleration ramp at the start.
        assert!((d.norm() - speed).abs() < 0.005, "moved {} m", d.norm());
        let rot = (end.rotation * start.rotation.inverse()).angle();
        assert!(rot < 0.005, "orientation drifted by {rot} rad");
    }
}

#[test]
fn osc_angular_twist_rotates_about_the_commanded_axis() {
    let mut s = sim("stack_three", 1);
    use_osc(&mut s);
    let start = s.ee_pose_in_base();
    stream_twist(&mut s, [0.0, 0.0, 0.0, 0.0, 0.0, 0.3], 20);
    let end = s.ee_pose_in_base();
    let r = end.rotation * start.rotation.inverse();
    let axis = r.axis().unwrap();
    assert!(axis.z > 0.999, "axis {axis:?}");
    assert!((r.angle() - 0.3).abs() < 0.03, "angle {}", r.angle());
    assert!((end.translation.vector - start.translation.vector).norm() < 0.002);
}

#[test]
fn a_stale_twist_stream_halts_the_arm_smoothly_within_0_1_s() {
    let mut s = sim("stack_three", 1);
    use_osc(&mut s);
    stream_twist(&mut s, [0.1, 0.0, 0.0, 0.0, 0.0, 0.0], 10);
    let moving: f64 = s
        .controllers()
        .osc_joint_velocities()
        .iter()
        .map(|v| v.abs())
        .sum();
    assert!(moving > 0.05, "moving before the stream stops");
    // The last command was stamped at t_last; it goes stale at t_last + 0.1 s.
    let t_last = s.time_s() - s.config().control_period_s();
    let stale_at = t_last + s.controllers().osc_params().stale_timeout_s;
    let mut speeds = Vec::new();
    while s.time_s() < stale_at + 0.1 + 1e-9 {
        let before = s.ee_pose_in_base();
        s.step();
        let after = s.ee_pose_in_base();
        speeds.push((after.translation.vector - before.translation.vector).norm());
    }
    // At rest now, and it stays there.
    assert!(s
        .controllers()
        .osc_joint_velocities()
        .iter()
        .all(|v| *v == 0.0));
    let rest = *s.world().q_arm();
    run(&mut s, 5);
    assert_eq!(*s.world().q_arm(), rest);
    // Smooth: the speed per control step never jumps from full to zero in one go.
    let full = 0.1 * s.config().control_period_s();
    assert!(
        speeds.iter().any(|v| *v > 0.1 * full && *v < 0.9 * full),
        "{speeds:?}"
    );
    // No command at all: the OSC holds the arm.
    let mut s = sim("stack_three", 1);
    use_osc(&mut s);
    let q0 = *s.world().q_arm();
    run(&mut s, 5);
    assert_eq!(*s.world().q_arm(), q0);
}

#[test]
fn commands_to_the_inactive_controller_are_ignored() {
    let mut s = sim("stack_three", 1);
    let q0 = *s.world().q_arm();
    assert!(s
        .command_twist(&[0.1, 0.0, 0.0, 0.0, 0.0, 0.0], 0.0)
        .is_err());
    run(&mut s, 5);
    assert_eq!(*s.world().q_arm(), q0);
    use_osc(&mut s);
    let mut q = q0;
    q[0] += 0.5;
    assert!(s.command_joint_positions(&q).is_err());
    run(&mut s, 5);
    assert_eq!(*s.world().q_arm(), q0);
}

/// Bits of everything the simulator reports about its state.
fn fingerprint(s: &sim_robot::Simulator) -> Vec<u64> {
    let mut out: Vec<u64> = s
        .joint_state()
        .position
        .iter()
        .map(|v| v.to_bits())
        .collect();
    for o in s.objects(true) {
        let t = o.pose_in_base.translation.vector;
        let q = o.pose_in_base.rotation.coords;
        out.extend(t.iter().chain(q.iter()).map(|v| v.to_bits()));
    }
    out
}

fn scripted_episode(seed: u64) -> Vec<Vec<u64>> {
    let mut s = sim_robot::Simulator::builtin(
        sim_robot::SimConfig::default(),
        "stack_three",
        seed,
        sim_robot::NoiseLevel::L2,
    )
    .unwrap();
    let mut trace = Vec::new();
    // A cube dropped on another one, so that contact dynamics are part of the trajectory.
    let a = s.world().object_index("cube_a").unwrap();
    let b = s.world().object_index("cube_b").unwrap();
    let mut p = s.world().object_pose(b);
    p.translation.vector += nalgebra::Vector3::new(0.012, -0.008, 0.12);
    s.world_mut().set_object_pose(a, &p);
    // Joint motion, then OSC twists with a gap (a halt), gripper closing and opening.
    let mut q = panda::READY;
    q[1] += 0.3;
    q[3] += 0.3;
    s.command_joint_positions(&q).unwrap();
    for _ in 0..15 {
        s.step();
        trace.push(fingerprint(&s));
    }
    use_osc(&mut s);
    for k in 0..40 {
        if k % 10 < 6 {
            let t = s.time_s();
            s.command_twist(&[0.03, -0.02, -0.04, 0.0, 0.1, 0.2], t)
                .unwrap();
        }
        if k == 20 {
            s.command_gripper(&[1.0]).unwrap();
        }
        if k == 30 {
            s.command_gripper(&[-1.0]).unwrap();
        }
        s.step();
        trace.push(fingerprint(&s));
    }
    trace
}

#[test]
fn same_seed_and_commands_give_the_same_trajectory_bit_for_bit() {
    let a = scripted_episode(11);
    let b = scripted_episode(11);
    assert_eq!(a, b);
    let c = scripted_episode(12);
    assert_ne!(a, c, "another seed gives another scene");
}

#[test]
fn osc_respects_joint_limits_and_stays_finite_at_the_edge_of_the_workspace() {
    // Reach far out and up for 8 s: the arm runs into its singular stretched pose and its
    // joint limits; the OSC damps and stops joints, never leaving the limits.
    let mut s = sim("stack_three", 1);
    use_osc(&mut s);
    let limits = s.controllers().limits().clone();
    let mut damped_or_limited = false;
    for _ in 0..160 {
        let t = s.time_s();
        s.command_twist(&[0.3, 0.1, 0.3, 0.0, 0.0, 0.5], t).unwrap();
        s.step();
        for (i, q) in s.world().q_arm().iter().enumerate() {
            assert!(q.is_finite());
            assert!(
                *q >= limits.lower_rad[i] && *q <= limits.upper_rad[i],
                "joint {i} at {q} outside [{}, {}]",
                limits.lower_rad[i],
                limits.upper_rad[i]
            );
        }
        let st = s.controllers().osc_status();
        damped_or_limited |= st.damped || st.at_limit;
    }
    assert!(
        damped_or_limited,
        "the stretch reached neither a singularity nor a limit"
    );
}
